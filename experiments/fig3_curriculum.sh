#!/usr/bin/env bash
# Fig. 3 analogue: curriculum SAC (stage 1 -> stage 2, Agent1) vs standard SAC (overtaking reward
# from scratch), same budget; then both final policies in settings A and B (10 runs each, the
# paper's four metrics); printed as a table of each run's training (second half against first)
# and one of the A/B metrics, and plotted. Usage: [SEED=s] experiments/fig3_curriculum.sh [total_transitions] [preset]
# Runs go to runs/fig3 (seed 0) or runs/fig3_seed<s>. A rerun refuses the runs already there;
# OVERWRITE=1 replaces them. N_STEP=n: n-step critic targets (the preset's 3 since 2026-12-25;
# N_STEP=1 reruns the published seeds as they ran, docs/results.md).
set -euo pipefail
cd "$(dirname "$0")/.."
. experiments/venv.sh .
OW=$([ "${OVERWRITE:-0}" = 1 ] && echo --overwrite || true)  # OVERWRITE=1 replaces earlier runs
N=${1:-1000000}; PRESET=${2:-cpu}; SEED=${SEED:-0}
ROOT=runs/fig3$([ "$SEED" = 0 ] || echo "_seed$SEED")
gtsjax train --preset "$PRESET" --curriculum agent1 --total-steps "$N" --seed "$SEED" --out "$ROOT/curriculum" --no-progress $OW ${N_STEP:+--n-step "$N_STEP"}
gtsjax train --preset "$PRESET" --curriculum standard --total-steps "$N" --seed "$SEED" --out "$ROOT/standard" --no-progress $OW ${N_STEP:+--n-step "$N_STEP"}
python experiments/plot_curves.py "$ROOT/curriculum" "$ROOT/standard" --smooth 4 --ai 92.81 --out "$ROOT/learning_curves.png"  # AI lap: docs/results.md
for run in curriculum standard; do
  for sc in A B; do
    gtsjax eval "$ROOT/$run" --scenario "$sc" --runs 10 --json > "$ROOT/$run.$sc.json"
  done
done
python experiments/summarise.py fig3 "$ROOT"  # training halves, then the A/B table
python experiments/plot_fig45.py "$ROOT" --out "$ROOT/overtaking_metrics.png"  # the A/B table as a plot
