#!/usr/bin/env bash
# The GPU benchmark suite, one phase per invocation, one program compiling at a time.
#
#   OUT=FOLDER [BUDGET_S=SECONDS] bash experiments/probes/gpu_suite.sh PHASE [ARGS...]
#   make gpu-bench OUT=FOLDER [PHASE=bench] [BUDGET_S=SECONDS]
#
# PHASE:
#   bench    training throughput: the naive row, hopper3 R = 40 and 200 x 100 env slots, R = 40
#            with each update option (update_unroll=1: the plain program, the GPU default being
#            update_unroll=5; fused_adam=true, both, flat_update=true,
#            compute_dtype=bfloat16, gradient_steps=20 batch_size=500); R = 40 x 1 env slot with
#            and without batched_resets=true; then Rejax's TD3 side by side (needs rejax:
#            experiments/probes/rejax_compare.py); then the R = 40 row again with XLA:GPU command
#            buffers for loops and conditionals
#   update   the update alone (experiments/probes/update_probe.py): R in {1, 40, 200} x the update
#            options (update_unroll, fused_adam, flat_update, compute_dtype), then R in {40, 200}
#            with command buffers (compiles in seconds: no MJX)
#   envstep  env step cost of hopper, walker2d, humanoidstandup at 1 / 400 / 4096 envs, shipped
#            solver settings vs the XML's (experiments/probes/env_solver_probe.py)
#   ant      ant3 training throughput: the naive row and R = 40 x 100 env slots
#
# OUT (required): the folder that receives the results, one JSON per step of the phase, written
# as each row finishes, so a phase that is cut keeps what it measured; gpu.txt names the card.
# BUDGET_S (optional): a time limit for the whole phase in seconds; each step gets a share of
# what is left. Default: no limit.
# ARGS go to the phase's first script (argparse keeps an option's last value), e.g.
#   OUT=out bash experiments/probes/gpu_suite.sh envstep --envs humanoidstandup
set -u
PY=${PY:-python}
HERE=$(cd "$(dirname "$0")" && pwd)
usage="usage: OUT=FOLDER [BUDGET_S=SECONDS] bash experiments/probes/gpu_suite.sh bench|update|envstep|ant [ARGS...]"

if [ $# -lt 1 ]; then echo "gpu_suite.sh: no phase given; $usage" >&2; exit 2; fi
PHASE=$1; shift
case "$PHASE" in
  bench|update|envstep|ant) ;;
  *) echo "gpu_suite.sh: unknown phase '$PHASE'; accepted: bench, update, envstep, ant" >&2; exit 2 ;;
esac
if [ -z "${OUT:-}" ]; then
  echo "gpu_suite.sh: OUT is not set; set OUT=FOLDER, the folder that receives the JSON results" >&2; exit 2
fi
BUDGET_S=${BUDGET_S:-}
if [ -n "$BUDGET_S" ] && ! [[ "$BUDGET_S" =~ ^[1-9][0-9]*$ ]]; then
  echo "gpu_suite.sh: BUDGET_S='$BUDGET_S' is not a positive whole number of seconds (leave it unset for no limit)" >&2; exit 2
fi
mkdir -p "$OUT" || { echo "gpu_suite.sh: cannot create OUT='$OUT'" >&2; exit 2; }
export PYTHONUNBUFFERED=1
DEADLINE=${BUDGET_S:+$((SECONDS + BUDGET_S))}

# Another process holding the card (a training that is still running or was not ended: JAX
# preallocates most of the memory) turns every row into CUDA out-of-memory or a slowed
# timing. held_mib: MiB the card's compute processes hold (0 without nvidia-smi); the suite's
# own rows run one after another, so whatever holds memory between them is someone else.
# MAX_HELD_MIB (default 1024): what may be held before a row is refused.
NVIDIA_SMI=${NVIDIA_SMI:-nvidia-smi}
MAX_HELD_MIB=${MAX_HELD_MIB:-1024}
held_mib() { command -v "$NVIDIA_SMI" >/dev/null || { echo 0; return; }
  "$NVIDIA_SMI" --query-compute-apps=pid,used_memory --format=csv,noheader,nounits 2>/dev/null |
    awk -F', *' '$2 ~ /^[0-9]+$/ {s += $2} END {print s + 0}'; }
held_by() { "$NVIDIA_SMI" --query-compute-apps=pid,process_name,used_memory --format=csv,noheader 2>/dev/null | tr '\n' ';'; }
card_free() { local h; h=$(held_mib); [ "$h" -le "$MAX_HELD_MIB" ] && return 0
  echo "gpu_suite.sh: the card is held by other processes ($h MiB: $(held_by)); $1 (end them, e.g. experiments/gpu_campaign.sh stop, or wait)" >&2
  return 1; }

# step PERCENT SCRIPT ARGS...: SCRIPT with PERCENT % of the time left (all of it without a budget),
# not run (said on stderr, no result file) while another process holds the card
step() { local pct=$1 script=$2; shift 2
  card_free "$script not run" || return 0
  if [ -z "$DEADLINE" ]; then "$PY" "$HERE/$script" "$@"; return; fi
  local limit=$(( (DEADLINE - SECONDS) * pct / 100 ))
  if [ "$limit" -le 0 ]; then echo "gpu_suite.sh: budget spent, $script not run" >&2; return 0; fi
  timeout "$limit" "$PY" "$HERE/$script" "$@"; }
CMDBUF="--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL"
HOPPER40=(bench.py --envs hopper3 --runs 40 --num-envs 100 --iters 20)

if command -v "$NVIDIA_SMI" >/dev/null; then
  "$NVIDIA_SMI" --query-gpu=name,memory.total --format=csv,noheader | tee "$OUT/gpu.txt"
fi
card_free "no row of the suite was run" || exit 3
case "$PHASE" in
  bench)
    step 60 "${HOPPER40[@]}" --runs 40,200 --variant update_unroll=1 --variant fused_adam=true \
      --variant update_unroll=5,fused_adam=true --variant flat_update=true --variant compute_dtype=bfloat16 \
      --variant gradient_steps=20,batch_size=500 --variant-only-runs 40 --variant-only-num-envs 100 \
      --out "$OUT/bench.json" "$@"
    # the paper's one-slot sequencing batched over runs, with and without batched resets
    step 30 bench.py --envs hopper3 --runs 40 --num-envs 1 --iters 8 --skip-naive --variant batched_resets=true \
      --out "$OUT/bench_resets.json"
    step 75 rejax_compare.py --seeds 40 --steps 10000 --num-envs 100 --out "$OUT/rejax.json"
    # command buffers (CUDA graphs): fewer kernel launches, same program; its own process,
    # since XLA_FLAGS is read when jax starts
    XLA_FLAGS="${XLA_FLAGS:-} $CMDBUF" step 100 "${HOPPER40[@]}" --skip-naive --out "$OUT/bench_cmdbuf.json" ;;
  update)
    step 75 update_probe.py --runs 40,200,1 --variant base --variant update_unroll=5 --variant fused_adam=true \
      --variant update_unroll=5,fused_adam=true --variant flat_update=true --variant flat_update=true,update_unroll=5 \
      --variant compute_dtype=bfloat16 --variant compute_dtype=bfloat16,flat_update=true \
      --variant gradient_steps=20,batch_size=500 --variant gradient_steps=50,batch_size=200 --out "$OUT/update.json" "$@"
    XLA_FLAGS="${XLA_FLAGS:-} $CMDBUF" step 100 update_probe.py --runs 40,200 --variant base \
      --variant update_unroll=5,fused_adam=true --label cmdbuf --out "$OUT/update_cmdbuf.json" ;;
  envstep)
    step 100 env_solver_probe.py --skip-deviation --envs hopper,walker2d,humanoidstandup --scan-steps 10 \
      --repeats 2 --out "$OUT/env_step.json" "$@" ;;
  ant)
    step 100 bench.py --envs ant3 --runs 40 --num-envs 100 --iters 10 --out "$OUT/bench_ant.json" "$@" ;;
esac
