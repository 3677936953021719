#!/usr/bin/env bash
# The device calls still owed to the throughput and foundation issues, one program compiling at
# a time (parallel compile processes made every compile 3-4x slower: BENCHMARKS.md).
#   bash experiments/device_call_perf.sh bench    # ~9 min: bench before/after the update options, Rejax side by side, command buffers
#   bash experiments/device_call_perf.sh envstep  # ~9 min: env step cost of hopper, walker2d, humanoidstandup
#   BUDGET_S=480 bash experiments/device_call_perf.sh owed   # envstep at 1 / 4096 envs, then bench's pair
#   BUDGET_S=280 bash experiments/device_call_perf.sh ant  # ~4 min: ant3 naive and R=40 x 100 envs
#   BUDGET_S=280 bash experiments/device_call_perf.sh update  # ~4 min: the update alone, R x options, then command buffers
#   BUDGET_S=280 bash experiments/device_call_perf.sh envstep --envs hopper,walker2d  # extra arguments go to the phase's
#                                                     # first script (argparse keeps an option's last value)
# JSON lands in $OUT as each row finishes (a cut call keeps what it measured). No --precompile:
# on 2026-12-12 (H200) 3 workers did not finish 12 env-step programs in 250 s, so nothing was
# timed, and the workers outlived the timeout and slowed the next phase (now they die with it).
set -u
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
export PYTHONUNBUFFERED=1
START=$SECONDS; DEADLINE=$((START + ${BUDGET_S:-560}))
left() { echo $((DEADLINE - SECONDS)); }
quiet() { grep -v -i -E "warp|deprecat|warnings.warn|UserWarning|copier|^\s*$"; }
# run RESERVE_S TAIL_LINES SCRIPT ARGS...: SCRIPT under a limit that leaves RESERVE_S of the budget
# to the phases after it, its output filtered to the last TAIL_LINES lines
run() { local reserve=$1 lines=$2 script=$3; shift 3
  timeout $(( $(left) - reserve )) python3 "experiments/$script" "$@" 2>&1 | quiet | tail -"$lines"; }
ENVSTEP=(env_solver_probe.py --skip-deviation --envs hopper,walker2d,humanoidstandup --scan-steps 10 --repeats 2
         --out "$OUT/env_step.json")
HOPPER40=(bench.py --envs hopper3 --runs 40 --num-envs 100 --iters 20)
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$OUT/gpu.txt"
PHASE=${1:-bench}; shift $(( $# > 0 ? 1 : 0 ))
case "$PHASE" in
  bench)
    # naive, then (R=40, num_envs=100) plain and with each option, then R=200 at 100 envs
    run 220 14 "${HOPPER40[@]}" --runs 40,200 --variant update_unroll=5 --variant fused_adam=true \
      --variant update_unroll=5,fused_adam=true --variant-only-runs 40 --variant-only-num-envs 100 --out "$OUT/bench.json" "$@"
    run 60 8 rejax_compare.py --seeds 40 --steps 10000 --num-envs 100 --out "$OUT/rejax.json"
    # XLA:GPU command buffers (CUDA graphs) for while loops and conditionals: fewer kernel launches,
    # same program; the R=40 x 100 base row again, in its own process (XLA_FLAGS is read at start)
    XLA_FLAGS="${XLA_FLAGS:-} --xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL" \
      run 5 4 "${HOPPER40[@]}" --skip-naive --out "$OUT/bench_cmdbuf.json" ;;
  envstep)
    run 5 24 "${ENVSTEP[@]}" "$@" ;;
  owed)
    # one call for both issues when only one is to be had: env step cost (1 and 4096 envs), then
    # the naive row and R=40 x 100 plain and with both update options
    run 200 10 "${ENVSTEP[@]}" --num-envs 1,4096 "$@"
    run 5 6 "${HOPPER40[@]}" --variant update_unroll=5,fused_adam=true --out "$OUT/bench.json" ;;
  update)
    # the learning half of an iteration alone (compiles in seconds: no MJX in the timed program)
    UPD=(update_probe.py --runs 1,40,200 --variant base --variant update_unroll=5 --variant fused_adam=true
         --variant update_unroll=5,fused_adam=true)
    run 70 16 "${UPD[@]}" --out "$OUT/update.json" "$@"
    XLA_FLAGS="${XLA_FLAGS:-} --xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL" \
      run 5 8 update_probe.py --runs 40,200 --variant base --variant update_unroll=5,fused_adam=true --label cmdbuf \
      --out "$OUT/update_cmdbuf.json" ;;
  ant)
    run 5 6 bench.py --envs ant3 --runs 40 --num-envs 100 --iters 10 --out "$OUT/bench_ant.json" "$@" ;;
  *) echo "usage: $0 bench|envstep|owed|ant|update" >&2; exit 2 ;;
esac
