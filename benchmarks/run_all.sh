#!/usr/bin/env bash
# All CPU benchmarks; results go to benchmarks/results/<name>.json and are copied into
# docs/benchmarks.md by hand with the machine they ran on. Run on an otherwise idle machine.
set -euo pipefail
cd "$(dirname "$0")/.."
. experiments/venv.sh .
mkdir -p benchmarks/results
lscpu | grep -E "Model name|^CPU\(s\)" > benchmarks/results/machine.txt || true
gtsjax bench sim --json | tee benchmarks/results/sim.json
gtsjax bench sac --json | tee benchmarks/results/sac.json
gtsjax bench fuzz --json --car-steps 1e6 | tee benchmarks/results/fuzz.json
