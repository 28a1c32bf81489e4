#!/usr/bin/env bash
# Fig. 3 analogue: curriculum SAC (stage 1 -> stage 2, Agent1) vs standard SAC (overtaking reward
# from scratch), same budget. Usage: experiments/fig3_curriculum.sh [total_transitions] [preset]
# A rerun refuses the runs already in runs/fig3; OVERWRITE=1 replaces them.
set -euo pipefail
cd "$(dirname "$0")/.."
. .venv/bin/activate
OW=$([ "${OVERWRITE:-0}" = 1 ] && echo --overwrite || true)  # OVERWRITE=1 replaces earlier runs
N=${1:-1000000}; PRESET=${2:-cpu}
gtsjax train --preset "$PRESET" --curriculum agent1 --total-steps "$N" --out runs/fig3/curriculum --no-progress $OW
gtsjax train --preset "$PRESET" --curriculum standard --total-steps "$N" --out runs/fig3/standard --no-progress $OW
python experiments/plot_curves.py runs/fig3/curriculum runs/fig3/standard --out runs/fig3/learning_curves.png
