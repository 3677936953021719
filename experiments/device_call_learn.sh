#!/usr/bin/env bash
# One device call (2026-12-12, session 2): the learning runs and the 1000-point evaluation.
#   1. ExpectRL alpha 0.3, 4 seeds, hopper, 300k steps (alone on the GPU: its wall time is clean)
#   2. the 1000-point x 30-episode hopper3 grid of run 0's policy (alone), timed twice
#   3. in parallel (GPU shared, timings not clean): AutoExpectRL on hopper; ExpectRL + DR on
#      hopper3; the run of 1. at the XML's solver settings (100 / 50), for the fast-vs-XML comparison
# Everything lands in $OUT/results.tar.gz (+ log); a deadline keeps the call inside 600 s.
set -u
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
START=$SECONDS; DEADLINE=$((START + ${BUDGET_S:-560}))
left() { echo $((DEADLINE - SECONDS)); }
R=/tmp/res; mkdir -p $R
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee $R/gpu.txt
quiet() { grep -v -i -E "warp|deprecat|warnings.warn|^\s*$"; }
COMMON="num_envs=100 chunk_steps=10000 progress=false tensorboard=false ckpt_every=0 overwrite=true"
pack() { (cd /tmp && tar czf "$OUT/results.tar.gz" --exclude='*/checkpoints' res learn_* 2>/dev/null); }
trap pack EXIT

echo "== 1. expectrl hopper alpha 0.3 seeds 4 300k [t=$((SECONDS-START))]"
timeout $(left) python3 -m expectjax.run env=hopper algo=expectrl alpha=0.3 seeds=4 steps=${STEPS:-300000} $COMMON out=/tmp/learn_expectrl 2>&1 | quiet | tail -25
pack
echo "== 2. eval 1000 x 30 hopper3 grid, run 0's policy [t=$((SECONDS-START))]"
P=$(ls /tmp/learn_expectrl/params/run0_*.msgpack 2>/dev/null | head -1)
timeout $(( $(left) < 200 ? $(left) : 200 )) python3 experiments/bench.py --envs hopper3 --skip-train --eval --eval-params "$P" \
  --eval-chunk ${EVAL_CHUNK:-30000} --eval-repeats 2 --out $R/eval_bench.json 2>&1 | quiet | tail -5
pack
echo "== 3. parallel: auto hopper, DR hopper3, XML-solver hopper [t=$((SECONDS-START))]"
T=$(left)
timeout $((T-15)) python3 -m expectjax.run env=hopper algo=auto seeds=2 steps=${STEPS:-300000} $COMMON out=/tmp/learn_auto > $R/auto.log 2>&1 &
timeout $((T-15)) python3 -m expectjax.run env=hopper3 algo=expectrl alpha=0.3 dr=true seeds=2 steps=${STEPS:-300000} $COMMON out=/tmp/learn_dr > $R/dr.log 2>&1 &
timeout $((T-15)) python3 -m expectjax.run env=hopper algo=expectrl alpha=0.3 seeds=4 steps=${STEPS:-300000} solver_iterations=100 ls_iterations=50 $COMMON out=/tmp/learn_xml > $R/xml.log 2>&1 &
wait
for f in auto dr xml; do echo "-- $f"; quiet < $R/$f.log | tail -8; done
echo "== done [t=$((SECONDS-START))]"
