# Sourced by the set-up-and-run scripts (experiments/*.sh, benchmarks/*.sh, tests/run.sh) from the
# repository root: creates .venv there if it is missing (with $PYTHON, default python3; needs
# Python >= 3.11), activates it and installs the checkout with its pinned dependencies (the
# direct ones in pyproject.toml, every other one in constraints.txt).
# Usage: . experiments/venv.sh SPEC   (SPEC: "." or ".[test]"; always given, since a sourced file
# without arguments sees the calling script's own positional arguments)
# An install that finds everything in place is a quick no-op, so every script runs it.
if [ ! -x .venv/bin/python ]; then
  "${PYTHON:-python3}" -m venv .venv
fi
. .venv/bin/activate
python -m pip install -q --upgrade pip >/dev/null
python -m pip install -q -c constraints.txt -e "$1"  # every transitive version pinned too
