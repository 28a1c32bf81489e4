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
gtsjax train --preset cpu --track expressway --out "$OUT" --minutes "$MINUTES" $OW "$@"
gtsjax eval "$OUT" --json
# The snapshot of the fastest clean lap of the training evaluations (if one was driven), evaluated
# from other starts: the policy that the learning target is about (docs/results.md).
if [ -f "$OUT/policy_best_clean.safetensors" ]; then
  gtsjax eval "$OUT/policy_best_clean.safetensors" --json
fi
