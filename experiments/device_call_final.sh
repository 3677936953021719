#!/usr/bin/env bash
# KEPT AS THE RECORD of the 2026-12-12 call it ran. Its 14 parallel compile processes made every
# compile 3-4x slower and no timing phase finished (experiments/BENCHMARKS.md): for the timings
# it was meant to take, use experiments/device_call_perf.sh (one compile at a time).
# One device call (2026-12-12, session 2), GPU phases one at a time, compiles overlapped:
#   t=0    precompile (parallel CPU processes, persistent cache) of the env-step timings, the
#          training bench and the Rejax side-by-side; AutoExpectRL on hopper starts
#   then   ExpectRL + DR on hopper3 (compiles while the first run executes)
#   then   env step cost (5 envs x 2 solver settings x N in 1, 400, 4096)
#   then   Rejax side by side; then the training bench (hopper3 table + update variants); ant3
# Each phase writes its JSON as it goes; everything is packed into $OUT/results.tar.gz.
set -u
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
export JAX_COMPILATION_CACHE_DIR=/tmp/jaxcache JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=0
START=$SECONDS; DEADLINE=$((START + ${BUDGET_S:-560}))
left() { echo $((DEADLINE - SECONDS)); }
stamp() { echo "== $* [t=$((SECONDS - START))]"; }
R=/tmp/res; mkdir -p $R
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee $R/gpu.txt
quiet() { grep -v -i -E "warp|deprecat|warnings.warn|^\s*$"; }
pack() { (cd /tmp && tar czf "$OUT/results.tar.gz" --exclude='*/checkpoints' --exclude='*/params' res learn_* 2>/dev/null); }
trap pack EXIT
STEPS=${STEPS:-200000}
COMMON="num_envs=100 chunk_steps=10000 progress=false tensorboard=false ckpt_every=0 overwrite=true"

stamp "precompile workers start"
python3 experiments/env_solver_probe.py --skip-deviation --scan-steps 10 --repeats 1 --precompile 7 \
  --wait-file /tmp/go_env --out $R/env_step.json > $R/env_step.log 2>&1 & PE=$!
python3 experiments/rejax_compare.py --seeds 40 --steps ${RJ_STEPS:-30000} --num-envs 100 --precompile 2 \
  --wait-file /tmp/go_rejax --out $R/rejax.json > $R/rejax.log 2>&1 & PR=$!
python3 experiments/bench.py --envs hopper3 --runs 1,10,40,200 --num-envs 1,10,100 --iters 10 \
  --variant update_unroll=5 --variant fused_adam=true --variant update_unroll=5,fused_adam=true --variant-only-runs 40,200 --variant-only-num-envs 100 \
  --precompile 5 --wait-file /tmp/go_bench --out $R/bench_hopper3.json > $R/bench_hopper3.log 2>&1 & PB=$!

stamp "1. AutoExpectRL hopper, 2 seeds, $STEPS steps"
timeout 300 python3 -m expectjax.run env=hopper algo=auto seeds=2 steps=$STEPS $COMMON out=/tmp/learn_auto > $R/auto.log 2>&1 & PA=$!
while [ ! -s /tmp/learn_auto/metrics.jsonl ] && kill -0 $PA 2>/dev/null; do sleep 2; done
stamp "2. ExpectRL + DR hopper3 (compiling while 1. runs)"
timeout 300 python3 -m expectjax.run env=hopper3 algo=expectrl alpha=0.3 dr=true seeds=2 steps=$STEPS $COMMON out=/tmp/learn_dr > $R/dr.log 2>&1 & PD=$!
wait $PA; stamp "1. done"; quiet < $R/auto.log | tail -12
wait $PD; stamp "2. done"; quiet < $R/dr.log | tail -12
pack

stamp "3. env step cost"; touch /tmp/go_env
( sleep $(( $(left) - 200 > 30 ? 130 : 60 )); kill $PE 2>/dev/null ) & wait $PE; quiet < $R/env_step.log | tail -16; pack
stamp "4. rejax side by side"; touch /tmp/go_rejax
( sleep 90; kill $PR 2>/dev/null ) & wait $PR; quiet < $R/rejax.log | tail -8; pack
stamp "5. training bench hopper3"; touch /tmp/go_bench
( sleep $(( $(left) - 10 )); kill $PB 2>/dev/null ) & wait $PB; quiet < $R/bench_hopper3.log | tail -26; pack
stamp "done"
