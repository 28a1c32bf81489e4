# Sourced by the set-up-and-run scripts (experiments/*.sh, benchmarks/*.sh, tests/run.sh) from the
# repository root: creates .venv there if it is missing (with $PYTHON, default python3; needs
# Python >= 3.11), activates it and installs the checkout with its pinned dependencies (the
# direct ones in pyproject.toml, every other one in constraints.txt).
# Usage: . experiments/venv.sh SPEC   (SPEC: "." or ".[test]"; always given, since a sourced file
# without arguments sees the calling script's own positional arguments)
# The install runs when .venv is new or pyproject.toml, constraints.txt or SPEC changed since the
# last one (a stamp in .venv; the package is editable, so code changes need none): a later run
# needs no network and does not touch a .venv that another script is using.
_gtsjax_new_enough='import sys; sys.exit(sys.version_info < (3, 11))'
if [ ! -e .venv ]; then
  "${PYTHON:-python3}" -c "$_gtsjax_new_enough" 2>/dev/null || { echo "venv.sh: ${PYTHON:-python3} is not Python >= 3.11 (jax 0.10 needs it): set PYTHON=python3.11 or newer" >&2; return 2; }
  "${PYTHON:-python3}" -m venv .venv || { echo "venv.sh: could not create .venv with ${PYTHON:-python3} -m venv (on Debian: apt-get install python3-venv)" >&2; return 2; }
fi
if [ ! -f .venv/bin/activate ] || ! .venv/bin/python -c "$_gtsjax_new_enough" 2>/dev/null; then
  echo "venv.sh: .venv is not a Python >= 3.11 venv (made by an older python, or half-made): remove it and rerun, with PYTHON=python3.11 (or newer) if python3 is older" >&2
  return 2
fi
. .venv/bin/activate
# cksum (POSIX, also on macOS): a change detector, not a security check.
_gtsjax_pip=pip==26.3.1
_gtsjax_want="$(cat pyproject.toml constraints.txt | cksum | tr ' ' '-')-$_gtsjax_pip $1"
_gtsjax_stamp=".venv/gtsjax-installed"
# ".[test]" installs everything "." needs, so a venv stamped for it serves "." as well.
_gtsjax_have="$(cat "$_gtsjax_stamp" 2>/dev/null || true)"
if [ "$_gtsjax_have" != "$_gtsjax_want" ] && ! { [ "$1" = . ] && [ "$_gtsjax_have" = "${_gtsjax_want% *} .[test]" ]; }; then
  # Checked here, not left to the caller's `set -e` (which ignores a failure inside an && list).
  { python -m pip install -q "$_gtsjax_pip" >/dev/null && python -m pip install -q -c constraints.txt -e "$1"; } \
    || { echo "venv.sh: pip install of $1 failed (above); .venv is left as it was stamped" >&2; return 1; }
  echo "$_gtsjax_want" > "$_gtsjax_stamp"
fi
unset _gtsjax_new_enough _gtsjax_pip _gtsjax_want _gtsjax_stamp _gtsjax_have
