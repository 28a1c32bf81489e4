#!/usr/bin/env bash
# Learning benchmark (issue 4): stage-1 training with the cpu preset for N minutes per seed,
# then evaluation. Usage: benchmarks/learning.sh [minutes] [seeds...]
# Each run's metrics.csv gives the wall-clock time to the first completed lap (eval_lap_s first
# non-empty) and to beating the AI; benchmarks/summarise_learning.py prints the table.
# Environment (each unset: the cpu preset's value): C_W=<weight> sets the stage-1 wall-contact
# weight c_w of Eq. (1) (preset 0.02, paper 0.005); C_W_AFTER=<N:W> switches to c_w = W after N
# transitions; TARGET_ENTROPY=<H> sets SAC's entropy target (preset -4; -2 is the usual -act_dim;
# H_STEER,H_THROTTLE gives each action its own temperature);
# LR_END=<lr> decays SAC's learning rate linearly to lr over the preset's total steps (preset:
# constant); GREEDY=<N> lets N of the 16 cars act with the deterministic policy (preset 4);
# WALL_MARGIN=<m> charges the wall penalty also within m metres of a wall (preset 0.2; 0: the paper's);
# BATCH=<B> sets the transitions per gradient update (preset 256);
# TOTAL_STEPS=<N> the transitions at which a run stops if the time has not run out (preset 2,000,000;
# a run longer than 30 minutes needs more); STOP_AT=<N> stops each run (saved) after the chunk that reaches
# N transitions (--stop-at; retrains a run to the same bits whatever the machine's load, given minutes
# enough: the time limit still applies); N_STEP=<n> sums n rewards into each critic target (preset 3 since 2026-12-25; 1 before);
# MATMUL_DTYPE=bfloat16 runs the learner's wide products in mixed precision (preset float32);
# WALL_FRICTION=<mu> sets the wall contact's scrape friction (the car's 0.15); SUBSTEPS=<n> the physics
# substeps per step (the env's 5; every section of docs/results.md before session 12 ran 10); OUT=<dir> the output folder
# (default runs/learning); SNAPSHOTS=1 keeps the policy of every training evaluation (--keep-snapshots) and evaluates the mean of the last 10 (seedN.avg.eval.json); SEQUENTIAL=1 runs the seeds one after another, each alone on the
# machine (default: all at once); OVERWRITE=1 replaces runs already in $OUT (otherwise refused).
set -euo pipefail
cd "$(dirname "$0")/.."
. experiments/venv.sh .
OW=$([ "${OVERWRITE:-0}" = 1 ] && echo --overwrite || true)  # OVERWRITE=1 replaces earlier runs
MIN=${1:-30}; shift || true
SEEDS=${*:-0 1 2}
OUT=${OUT:-runs/learning}
mkdir -p "$OUT"
# Every seed's folder checked before any run starts or any log is rewritten (gtsjax train would
# refuse too, but only after its log had been truncated).
for s in $SEEDS; do
  if [ -z "$OW" ] && { [ -f "$OUT/seed$s" ] || { [ -d "$OUT/seed$s" ] && [ -n "$(ls -A "$OUT/seed$s" | grep -vx '.train.lock')" ]; }; }; then
    echo "learning.sh: $OUT/seed$s holds a run; OVERWRITE=1 replaces it, OUT=<dir> writes elsewhere" >&2
    exit 1
  fi
done
for s in $SEEDS; do
  rm -f "$OUT/seed$s.eval.json" "$OUT/seed$s.best_clean.eval.json" "$OUT/seed$s.avg.eval.json"  # the replaced run's, if any
  gtsjax train --preset cpu --track expressway --out "$OUT/seed$s" --seed "$s" ${C_W:+--c-w "$C_W"} ${C_W_AFTER:+--c-w-after "$C_W_AFTER"} ${TARGET_ENTROPY:+--target-entropy="$TARGET_ENTROPY"} \
    ${LR_END:+--lr-end "$LR_END"} ${GREEDY:+--greedy-egos "$GREEDY"} ${WALL_FRICTION:+--wall-friction "$WALL_FRICTION"} \
    ${WALL_MARGIN:+--wall-margin "$WALL_MARGIN"} ${MATMUL_DTYPE:+--matmul-dtype "$MATMUL_DTYPE"} ${SUBSTEPS:+--substeps "$SUBSTEPS"} ${BATCH:+--batch-size "$BATCH"} ${TOTAL_STEPS:+--total-steps "$TOTAL_STEPS"} ${STOP_AT:+--stop-at "$STOP_AT"} ${N_STEP:+--n-step "$N_STEP"} \
    $([ "${SNAPSHOTS:-0}" = 1 ] && echo --keep-snapshots || true) --minutes "$MIN" --no-progress $OW > "$OUT/seed$s.log" 2>&1 &
  if [ -n "${SEQUENTIAL:-}" ]; then wait $! || failed=1; else pids="${pids:-} $!"; fi
done
# A failed run (e.g. its folder already held one) must not let the old run's files be evaluated.
for p in ${pids:-}; do wait "$p" || failed=1; done
if [ -n "${failed:-}" ]; then
  echo "learning.sh: a training run failed; see $OUT/seed*.log" >&2
  exit 1
fi
for s in $SEEDS; do
  gtsjax eval "$OUT/seed$s" --json > "$OUT/seed$s.eval.json"
  # The snapshot of the fastest clean training-evaluation lap, re-evaluated from 4 other starts.
  b="$OUT/seed$s/policy_best_clean.safetensors"
  if [ -f "$b" ]; then gtsjax eval "$b" --json > "$OUT/seed$s.best_clean.eval.json"; fi
  # With SNAPSHOTS=1: the mean of the last 10 snapshots (as experiments/main.sh), evaluated.
  avg=$(bash experiments/lib/average_snapshots.sh "$OUT/seed$s" 10)
  if [ -n "$avg" ]; then echo "$avg" > "$OUT/seed$s.avg.eval.json"; fi
done
python benchmarks/summarise_learning.py "$OUT"
