#!/usr/bin/env bash
# Table II analogue: single-car time trial on expressway. SAC and TD3 (stage 1, cpu preset) vs
# the built-in AI and the QSS lap. Usage: experiments/table2_time_trial.sh [minutes] [preset]
# A rerun refuses the runs already in runs/table2; OVERWRITE=1 replaces them. N_STEP=n: n-step
# critic targets (the preset's 3 since 2026-12-25; N_STEP=1 reruns the published table as it ran).
set -euo pipefail
cd "$(dirname "$0")/.."
. experiments/venv.sh .
OW=$([ "${OVERWRITE:-0}" = 1 ] && echo --overwrite || true)  # OVERWRITE=1 replaces earlier runs
MIN=${1:-30}; PRESET=${2:-cpu}
for algo in sac td3; do
  gtsjax train --preset "$PRESET" --algo "$algo" --out "runs/table2/$algo" --minutes "$MIN" --no-progress $OW ${N_STEP:+--n-step "$N_STEP"}
  gtsjax eval "runs/table2/$algo" --json > "runs/table2/$algo.eval.json"
done
python experiments/summarise.py table2 runs/table2
