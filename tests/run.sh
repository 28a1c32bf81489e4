#!/usr/bin/env bash
# Set up (venv + pinned install) and run the test suite. Used by the README and by .ci/run.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
. .venv/bin/activate
python -m pip install -q --upgrade pip >/dev/null
python -m pip install -q -e ".[test]"
exec python -m pytest -q -n "${GTSJAX_TEST_WORKERS:-2}" "$@"
