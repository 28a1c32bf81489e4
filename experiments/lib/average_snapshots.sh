#!/usr/bin/env bash
# Usage: experiments/lib/average_snapshots.sh RUN_DIR K
# Writes RUN_DIR/policy_avg.safetensors, the mean of the last K policy snapshots (fewer if the run
# kept fewer; `gtsjax train --keep-snapshots`), afresh each time, and prints its `gtsjax eval --json`;
# prints nothing for a run without snapshots. Shared by experiments/main.sh and benchmarks/learning.sh
# (a helper, not a run script: it runs in their environment, gtsjax on PATH, so it sets up no venv).
set -euo pipefail
run=$1 k=$2
shopt -s nullglob
snaps=("$run"/snapshots/policy_[0-9]*.safetensors)
shopt -u nullglob
n=${#snaps[@]}
[ "$n" -gt 0 ] || exit 0
rm -f "$run/policy_avg.safetensors"
gtsjax average "$run" --last $(( n < k ? n : k )) --out "$run/policy_avg.safetensors" > /dev/null
gtsjax eval "$run/policy_avg.safetensors" --json
