#!/usr/bin/env bash
# Set up (venv + pinned install) and run the test suite. Used by the README and by .ci/run.
set -euo pipefail
cd "$(dirname "$0")/.."
. experiments/venv.sh ".[test]"
# Independent MCAP reader for tests/test_logging.py (pinned by tests/js/package-lock.json).
if command -v npm >/dev/null 2>&1 && [ ! -d tests/js/node_modules/@mcap/core ]; then
  (cd tests/js && npm ci --no-audit --no-fund --silent) || echo "run.sh: npm ci failed; the @mcap/core test will be skipped" >&2
fi
# Headless browser for tests/test_replay_browser.py: Debian's chromium (never `playwright install`).
if [ ! -x /usr/bin/chromium ] && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
  apt-get install -y -q chromium >/dev/null 2>&1 \
    || { apt-get update -q >/dev/null && apt-get install -y -q chromium >/dev/null; } \
    || echo "run.sh: chromium not installed; the browser test will be skipped" >&2
fi
exec python -m pytest -q -n "${GTSJAX_TEST_WORKERS:-2}" "$@"
