# Sourced by the set-up-and-run scripts (experiments/*.sh, benchmarks/*.sh, tests/run.sh) from the
# repository root: creates .venv there if it is missing (with $PYTHON, default python3; needs
# Python >= 3.11), activates it and installs the checkout with its pinned dependencies (the
# direct ones in pyproject.toml, every other one in constraints.txt).
# Usage: . experiments/venv.sh SPEC   (SPEC: "." or ".[test]"; always given, since a sourced file
# without arguments sees the calling script's own positional arguments)
# The install runs when .venv is new or pyproject.toml, constraints.txt or SPEC changed since the
# last one (a stamp in .venv; the package is editable, so code changes need none): a later run
# needs no network and does not touch a .venv that another script is using.
if [ ! -e .venv ]; then
  "${PYTHON:-python3}" -m venv .venv || { echo "venv.sh: could not create .venv with ${PYTHON:-python3} -m venv (on Debian: apt-get install python3-venv)" >&2; return 2; }
fi
if [ ! -f .venv/bin/activate ] || ! .venv/bin/python -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null; then
  echo "venv.sh: .venv is not a Python >= 3.11 venv (made by an older python, or half-made): remove it and rerun, with PYTHON=python3.11 (or newer) if python3 is older" >&2
  return 2
fi
. .venv/bin/activate
# cksum (POSIX, also on macOS): a change detector, not a security check.
_gtsjax_want="$(cat pyproject.toml constraints.txt | cksum | tr ' ' '-') $1"
_gtsjax_stamp=".venv/gtsjax-installed"
# ".[test]" installs everything "." needs, so a venv stamped for it serves "." as well.
if [ "$(cat "$_gtsjax_stamp" 2>/dev/null)" != "$_gtsjax_want" ] \
   && ! { [ "$1" = . ] && [ "$(cat "$_gtsjax_stamp" 2>/dev/null)" = "${_gtsjax_want% *} .[test]" ]; }; then
  python -m pip install -q pip==26.3.1 >/dev/null
  python -m pip install -q -c constraints.txt -e "$1"
  echo "$_gtsjax_want" > "$_gtsjax_stamp"
fi
unset _gtsjax_want _gtsjax_stamp
