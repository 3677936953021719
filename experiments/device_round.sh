#!/usr/bin/env bash
# One device call: env step cost at several solver settings, the training throughput table
# (naive baseline in the same call), and the learning runs the issues ask for. Every figure
# lands under $OUT (JSON, JSONL, PNG); the table is printed last. Usage on the device machine:
#   bash experiments/device_round.sh [SOLVER_IT] [LS_IT] [STEPS]
set -u
IT=${1:-4}; LS=${2:-8}; STEPS=${3:-300000}
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$OUT/gpu.txt"
quiet() { grep -v -i -E "warp|deprecat|warnings.warn"; }

echo "== 1. env step cost (hopper3), XML settings vs it=$IT ls=$LS"
python3 - <<EOF 2>&1 | quiet
import json, sys, os
sys.path.insert(0, "experiments")
from env_solver_probe import timing
rows = []
for it, ls in [(100, 50), ($IT, $LS)]:
    rows += timing("hopper3", it, ls, num_envs=[1, 400, 4096], scan_steps=20, repeats=2)
json.dump(rows, open(os.environ["OUT"] + "/env_step.json", "w"), indent=1)
EOF

echo "== 2. training throughput"
python3 experiments/bench.py --envs hopper3 --runs 40 --num-envs 100 --iters 10 --out "$OUT/bench_xml.json" 2>&1 | quiet
python3 experiments/bench.py --envs hopper3 --runs 40 --num-envs 100 --iters 10 --solver-iterations "$IT" --ls-iterations "$LS" --out "$OUT/bench_it.json" 2>&1 | quiet

echo "== 3. learning: ExpectRL alpha 0.3, 4 seeds, hopper, $STEPS steps, num_envs 100"
python3 -m expectjax.run env=hopper algo=expectrl alpha=0.3 seeds=4 steps="$STEPS" num_envs=100 \
  solver_iterations="$IT" ls_iterations="$LS" progress=false tensorboard=false ckpt_every=0 out=/tmp/learn overwrite=true 2>&1 | quiet | tail -15
cp /tmp/learn/metrics.jsonl "$OUT/learn_metrics.jsonl" 2>/dev/null
cp /tmp/learn/summary.json "$OUT/learn_summary.json" 2>/dev/null
