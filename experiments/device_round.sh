#!/usr/bin/env bash
# One device call, most valuable first (partial results still come back if the call is cut):
# a learning run, the training throughput table (naive baseline in the same call), env step cost.
#   bash experiments/device_round.sh [SOLVER_IT] [LS_IT] [STEPS]
set -u
IT=${1:-4}; LS=${2:-8}; STEPS=${3:-200000}
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$OUT/gpu.txt"
quiet() { grep -v -i -E "warp|deprecat|warnings.warn"; }

echo "== 1. learning: ExpectRL alpha 0.3, 4 seeds, hopper, $STEPS steps, num_envs 100, solver it=$IT ls=$LS"
python3 -m expectjax.run env=hopper algo=expectrl alpha=0.3 seeds=4 steps="$STEPS" num_envs=100 chunk_steps=10000 \
  solver_iterations="$IT" ls_iterations="$LS" progress=false tensorboard=false ckpt_every=0 out=/tmp/learn overwrite=true 2>&1 | quiet | tail -12
cp /tmp/learn/metrics.jsonl "$OUT/learn_metrics.jsonl" 2>/dev/null
cp /tmp/learn/summary.json "$OUT/learn_summary.json" 2>/dev/null

echo "== 2. training throughput (naive R=1 num_envs=1 in the same call)"
python3 experiments/bench.py --envs hopper3 --runs 40 --num-envs 100 --iters 10 --solver-iterations "$IT" --ls-iterations "$LS" --out "$OUT/bench.json" 2>&1 | quiet

echo "== 3. env step cost (hopper3): XML settings vs it=$IT ls=$LS"
python3 - <<PY 2>&1 | quiet
import json, sys, os
sys.path.insert(0, "experiments")
from env_solver_probe import timing
rows = []
for it, ls in [($IT, $LS), (100, 50)]:
    rows += timing("hopper3", it, ls, num_envs=[1, 4096], scan_steps=20, repeats=2)
    json.dump(rows, open(os.environ["OUT"] + "/env_step.json", "w"), indent=1)
PY
