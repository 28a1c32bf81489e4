#!/usr/bin/env bash
# Set up (venv + pinned install) and run the main job on the default track with the CPU preset.
set -euo pipefail
cd "$(dirname "$0")/.."
. experiments/venv.sh .
OW=$([ "${OVERWRITE:-0}" = 1 ] && echo --overwrite || true)  # OVERWRITE=1 replaces earlier runs
OUT=${OUT:-runs/main}
MINUTES=${MINUTES:-30}
# Stage-1 SAC (racing reward, no opponents) with the CPU preset for $MINUTES minutes of training,
# then the evaluation: best flying lap against the built-in AI and the QSS lap. A second run into
# the same $OUT is refused (nothing lost): OVERWRITE=1 replaces it, --resume continues it.
# --keep-snapshots: the policy of every training evaluation (~0.37 MB each, ~46 MB in 30 minutes),
# for the average below. AVERAGE=<K> averages the last K instead of 10.
AVERAGE=${AVERAGE:-10}
case "$AVERAGE" in ''|*[!0-9]*|0) echo "main.sh: AVERAGE=$AVERAGE: expected a count >= 1" >&2; exit 2;; esac
gtsjax train --preset cpu --track expressway --out "$OUT" --minutes "$MINUTES" --keep-snapshots $OW "$@"
gtsjax eval "$OUT" --json
# The mean of the last $AVERAGE snapshots' actor parameters (fewer if the run kept fewer),
# evaluated from the same starts: the policy to use (docs/results.md, session 34: from 16 starts
# it drove 85 % of its laps clean where the final policies drove 40 %). Rewritten each time; a
# run without snapshots (one saved before this job kept them) skips it.
bash experiments/lib/average_snapshots.sh "$OUT" "$AVERAGE"
# The snapshot of the fastest clean lap of the training evaluations (if one was driven), evaluated
# from other starts: the policy that the learning target is about (docs/results.md).
if [ -f "$OUT/policy_best_clean.safetensors" ]; then
  gtsjax eval "$OUT/policy_best_clean.safetensors" --json
fi
