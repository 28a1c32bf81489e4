#!/usr/bin/env bash
# Learning benchmark (issue 4): stage-1 training with the cpu preset for N minutes per seed,
# then evaluation. Usage: benchmarks/learning.sh [minutes] [seeds...]
# Each run's metrics.csv gives the wall-clock time to the first completed lap (eval_lap_s first
# non-empty) and to beating the AI; benchmarks/summarise_learning.py prints the table.
set -euo pipefail
cd "$(dirname "$0")/.."
. .venv/bin/activate
MIN=${1:-30}; shift || true
SEEDS=${*:-0 1 2}
for s in $SEEDS; do
  gtsjax train --preset cpu --track expressway --out "runs/learning/seed$s" --seed "$s" \
    --minutes "$MIN" --no-progress > "runs/learning/seed$s.log" 2>&1 &
done
wait
for s in $SEEDS; do gtsjax eval "runs/learning/seed$s" --json > "runs/learning/seed$s.eval.json"; done
python benchmarks/summarise_learning.py runs/learning
