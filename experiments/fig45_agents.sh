#!/usr/bin/env bash
# Fig. 4/5 analogue: Agent1 (2 stages), Agent2 (3 stages, c = 0.005), Agent3 (3 stages, stage 3
# c = 0.01), each evaluated 10 times in setting A (5 cars 50 m apart) and B (200 m apart).
# Usage: experiments/fig45_agents.sh [total_transitions] [preset]
# A rerun refuses the runs already in runs/fig45; OVERWRITE=1 replaces them.
set -euo pipefail
cd "$(dirname "$0")/.."
. .venv/bin/activate
OW=$([ "${OVERWRITE:-0}" = 1 ] && echo --overwrite || true)  # OVERWRITE=1 replaces earlier runs
N=${1:-1500000}; PRESET=${2:-cpu}
for agent in agent1 agent2 agent3; do
  gtsjax train --preset "$PRESET" --curriculum "$agent" --total-steps "$N" --out "runs/fig45/$agent" --no-progress $OW
  for sc in A B; do
    gtsjax eval "runs/fig45/$agent" --scenario "$sc" --runs 10 --json > "runs/fig45/$agent.$sc.json"
  done
done
python experiments/summarise.py fig45 runs/fig45
