#!/usr/bin/env bash
# Fig. 4/5 analogue: Agent1 (2 stages), Agent2 (3 stages, c = 0.005), Agent3 (3 stages, stage 3
# c = 0.01), each evaluated 10 times in setting A (5 cars 50 m apart) and B (200 m apart).
# Usage: [SEED=s] [MINUTES=m] experiments/fig45_agents.sh [total_transitions] [preset]
# Runs go to runs/fig45 (seed 0) or runs/fig45_seed<s>. The agents share their first stages
# (`gtsjax train --fork-from`: a fork has the bits of a run of its own, tests/test_train.py):
# Agent1 trains to 1/3 of the transitions, where Agent2's stage 1 ends (Agent1's goes on to 1/2),
# and Agent2 is forked from it there; Agent2 trains to 2/3, where stage 3 starts, and Agent3 is
# forked from it there; each then trains the rest on its own (6 of the 9 thirds in all). The
# sweep is longer than a session, so it resumes: a run already there continues from its
# checkpoint (same arguments needed), a finished run is neither trained nor evaluated again, a
# run killed before its first checkpoint starts again (a fork missing from its folder is made
# while its source's last chunk is one the fork would have run, else the run trains from
# scratch). MINUTES=m:
# no training starts or goes on after m minutes of this invocation's wall time (a soft limit:
# start-up, the chunk in flight and the evaluations of a run that finished in time still
# complete); the checkpoint is saved, rerun the same command to go on. OVERWRITE=1 starts the
# whole sweep afresh: the old runs/fig45* folder is moved aside (to <folder>.replaced-<time>), not
# deleted; rerun without OVERWRITE=1 to continue the new one. N_STEP=n: n-step critic targets (the
# preset's 3 since 2026-12-25; N_STEP=1 reruns, or resumes, a sweep of before, docs/results.md).
set -euo pipefail
cd "$(dirname "$0")/.."
. experiments/venv.sh .
N=${1:-1500000}; PRESET=${2:-cpu}; SEED=${SEED:-0}
[[ $N =~ ^[1-9][0-9]*$ ]] || { echo "fig45: total_transitions=$N: expected a positive integer (e.g. 1500000)" >&2; exit 2; }
ROOT=runs/fig45$([ "$SEED" = 0 ] || echo "_seed$SEED")
NSTEP=(${N_STEP:+--n-step "$N_STEP"})  # every run and fork of the sweep alike
AT2=$((N / 3)); FORK_AT=$((2 * (N / 3)))  # where Agent2's stages 2 and 3 start (gtsjax train's split)
AGAIN="rerun the same command$([ "${OVERWRITE:-0}" = 1 ] && echo ' without OVERWRITE=1' || true) to go on"
# saved DIR [FIELD]: the transitions (or another integer FIELD, e.g. stage_index: the stage its
# last chunk ran with, from 0) saved in a run's checkpoint, 0 without one, from the file's header.
saved() {
  python -c "import sys; from pathlib import Path; from gtsjax.rl.checkpoint import CheckpointError, read_metadata
p, k = Path(sys.argv[1]) / 'checkpoint.safetensors', sys.argv[2]
try: print(int(read_metadata(p).get(k, 0)) if p.exists() else 0)
except (CheckpointError, TypeError, ValueError) as e: sys.exit(f'fig45: {p}: cannot read its {k} ({e})')" "$1" "${2:-transitions}"
}
# The first transition of the last chunk in a run's checkpoint (-1 without one).
last_chunk() {
  python -c "import sys; from pathlib import Path; from gtsjax.rl.checkpoint import CheckpointError, read_metadata
p = Path(sys.argv[1]) / 'checkpoint.safetensors'
try: m = read_metadata(p) if p.exists() else None; c = m and m['config']; print(-1 if m is None else m['transitions'] - c['chunk_steps'] * c['n_sims'] * c['n_egos'])
except (CheckpointError, KeyError, TypeError, ValueError) as e: sys.exit(f'fig45: {p}: cannot read its transitions and chunk size ({e})')" "$1"
}
# fork AGENT SOURCE AT: makes $ROOT/AGENT a fork of $ROOT/SOURCE's checkpoint (trains nothing).
fork() {
  local ow=; [ -e "$ROOT/$1" ] && ow=--overwrite  # a folder left without a checkpoint
  gtsjax train --preset "$PRESET" --curriculum "$1" --total-steps "$N" --seed "$SEED" \
    --out "$ROOT/$1" --no-progress --fork-from "$ROOT/$2" --stop-at "$3" $ow ${NSTEP[@]+"${NSTEP[@]}"}
}
END=
if [ -n "${MINUTES:-}" ]; then
  END=$(python -c "import math, sys, time; m = float(sys.argv[1])
sys.exit(1) if not (math.isfinite(m) and m > 0) else print(time.time() + 60 * m)" "$MINUTES" 2>/dev/null) || { echo "fig45: MINUTES=$MINUTES: expected a number of minutes > 0" >&2; exit 2; }
fi
if [ "${OVERWRITE:-0}" = 1 ] && [ -e "$ROOT" ]; then
  aside=$ROOT.replaced-$(date +%Y%m%d-%H%M%S)
  mv "$ROOT" "$aside"; echo "fig45: OVERWRITE=1: the earlier sweep moved to $aside"
fi
# train AGENT TARGET [gtsjax train options]: trains $ROOT/AGENT until its checkpoint holds at least
# TARGET transitions (the whole run's N unless --stop-at says less); exits the script (0) when
# MINUTES run out first.
train() {
  local agent=$1 target=$2; shift 2
  local out=$ROOT/$agent mode= have=0 limit=()
  if [ -f "$out/checkpoint.safetensors" ]; then mode=--resume
  elif [ -e "$out" ]; then mode=--overwrite; fi  # killed before its first checkpoint: nothing to keep
  if [ "$mode" = --resume ]; then have=$(saved "$out"); fi  # a bad checkpoint: one line, exit
  if [ "$mode" = --resume ] && [ "$have" -ge "$target" ]; then return 0; fi
  if [ -n "$END" ]; then
    left=$(python -c "import sys, time; print(max(0.0, (float(sys.argv[1]) - time.time()) / 60))" "$END")
    if python -c "import sys; sys.exit(float(sys.argv[1]) > 0.5)" "$left"; then
      echo "fig45: MINUTES spent before $agent; $AGAIN"; exit 0
    fi
    limit=(--minutes "$left")
  fi
  gtsjax train --preset "$PRESET" --curriculum "$agent" --total-steps "$N" --seed "$SEED" \
    --out "$out" --no-progress $mode ${limit[@]+"${limit[@]}"} ${NSTEP[@]+"${NSTEP[@]}"} "$@"
  got=$(saved "$out")
  if [ "$got" -lt "$target" ]; then
    echo "fig45: $agent stopped at $got of $target transitions; $AGAIN"; exit 0
  fi
}
evaluate() {
  local agent=$1 sc f
  for sc in A B; do
    f=$ROOT/$agent.$sc.json
    # An evaluation newer than the checkpoint is of this policy: kept.
    if [ -s "$f" ] && [ "$f" -nt "$ROOT/$agent/checkpoint.safetensors" ]; then continue; fi
    gtsjax eval "$ROOT/$agent" --scenario "$sc" --runs 10 --json > "$f.part"
    mv "$f.part" "$f"  # a failed or killed eval leaves no half file under the final name
  done
}
# Agent1's last chunk began within Agent2's stage 1: Agent2 can be forked. (The helpers run
# outside the `if`, whose test would swallow their failure.)
lc1=$(last_chunk "$ROOT/agent1")
if [ ! -f "$ROOT/agent2/checkpoint.safetensors" ] && [ "$lc1" -lt "$AT2" ]; then
  train agent1 "$AT2" --stop-at "$AT2"
  fork agent2 agent1 "$AT2"
fi
train agent1 "$N"
evaluate agent1
# Agent2's stage 3 is its third stage (index 2): not run yet, Agent3 can be forked.
si2=$(saved "$ROOT/agent2" stage_index)
if [ ! -f "$ROOT/agent3/checkpoint.safetensors" ] && [ "$si2" -le 1 ]; then
  train agent2 "$FORK_AT" --stop-at "$FORK_AT"
  fork agent3 agent2 "$FORK_AT"
fi
train agent2 "$N"
evaluate agent2
train agent3 "$N"
evaluate agent3
python experiments/summarise.py fig45 "$ROOT"
python experiments/plot_fig45.py "$ROOT" --out "$ROOT/overtaking_metrics.png"
