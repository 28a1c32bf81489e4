#!/usr/bin/env bash
# Set up (venv + pinned install) and run the main job on the default track with the CPU preset.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
. .venv/bin/activate
python -m pip install -q --upgrade pip >/dev/null
python -m pip install -q -e .
OUT=${OUT:-runs/main}
if python -c "import gtsjax.rl.train" 2>/dev/null; then
  gtsjax train --preset cpu --track expressway --out "$OUT" "$@"
  gtsjax eval "$OUT" --json
else
  gtsjax demo --track expressway
fi
