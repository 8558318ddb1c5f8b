#!/usr/bin/env bash
# The main job on built-in defaults: builds the workspace, trains InforMARL on the
# Target task with the transfer recipe (`--preset transfer`: the mean in layer 0,
# obstacles drawn from 0..10 per episode, near misses penalised in training, 2M
# env-steps with 3 agents, then a refinement of 2.5M with 7 that also learns the contact
# shield's changes near goals and lets an agent finish its approach beside a parked
# neighbour without a near-miss charge; trainer/SCALING.md), prints
# its evaluation table, then evaluates the same policy with 3, 7, 10 and 15 agents
# (obstacles 0..10, 100 greedy episodes each), and finally plays 20 episodes with
# 15 agents both in process and as a swarm (one agent process each over iceoryx2
# shared memory) and prints both results and the swarm's decentralisation latency;
# then the same evaluations and swarm with the contact shield (`--shield`).
#
#   scripts/main.sh [TRAINER_TRAIN_ARGS...]    e.g. --preset paper (the authors' settings, 2M env-steps),
#                                              or --refine-env-steps 0 (the recipe's first stage alone)
#
# Extra arguments go to `trainer train` (see `trainer train --help`); without a
# `--preset` the transfer preset is used. The run lands in runs/main-<date>-<time>/.
# SWARM_AGENTS=N changes the swarm's agent count (default 15).
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --workspace
BIN="${CARGO_TARGET_DIR:-target}/release"
OUT="runs/main-$(date +%Y%m%d-%H%M%S)"
PRESET=(--preset transfer)
for a in "$@"; do
    case "$a" in --preset | --preset=*) PRESET=() ;; esac
done
"$BIN/trainer" train --task target --out "$OUT" "${PRESET[@]}" "$@"
# One evaluation per agent count, one JSON summary each; extra arguments (--shield) go to `trainer eval`.
agents_table() {
    printf '%-8s %s\n' "agents" "summary"
    for m in 3 7 10 15; do
        printf '%-8s %s\n' "$m" "$("$BIN/trainer" eval --checkpoint "$OUT" --agents "$m" --obstacles 0..10 --json "$@")"
    done
}
# The same 20 episodes in process and as a swarm; extra arguments (--shield) go to both.
# `trainer eval --seed S` plays episode 1 of worlds 0..E-1 of the run seeded S + 0xE7A1000000
# (trainer::eval::EVAL_SEED_OFFSET);
# the swarm with 20 worlds, one episode each, and that seed plays the same episodes.
swarm_pair() {
    printf '%-12s %s\n' "in-process" "$("$BIN/trainer" eval --checkpoint "$OUT" --agents "$SWARM_AGENTS" --obstacles 0..10 --episodes 20 --seed 1 --json "$@")"
    scripts/launch-swarm.sh --agents "$SWARM_AGENTS" --obstacles 0..10 --worlds 20 --episodes 1 --greedy "$@" \
        --seed $((0xE7A1000000 + 1)) --checkpoint "$OUT" --bin-dir "$BIN"
}
echo
echo "the same policy with more agents than it was trained with (obstacles drawn from 0..10, 100 greedy episodes each):"
agents_table
echo
echo "the same, each greedy action through the contact shield (trainer eval --shield; trainer/SCALING.md, \"A contact shield\"):"
agents_table --shield
SWARM_AGENTS="${SWARM_AGENTS:-15}"
echo
echo "the same 20 episodes with $SWARM_AGENTS agents, in process and as a swarm (a world server + $SWARM_AGENTS agent processes):"
swarm_pair
echo
echo "the same 20 episodes with the contact shield, in process and as a swarm (each agent process shields its own action with what it senses):"
swarm_pair --shield
