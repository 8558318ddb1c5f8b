#!/usr/bin/env bash
# The main job on built-in defaults: builds the workspace, trains InforMARL on the
# Target task (3 agents, 3 obstacles, the authors' MAPPO settings) and prints the
# evaluation table, then runs the trained policy as a swarm (world-server and one
# agent-proc per agent over iceoryx2 shared memory, 20 greedy episodes) and prints
# its metrics and decentralisation latency.
#
#   scripts/main.sh [TRAINER_TRAIN_ARGS...]    e.g. --preset fast --stop-at-success 99 --eval-every 5
#
# Extra arguments go to `trainer train` (see `trainer train --help`); the run lands
# in runs/main-<date>-<time>/.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --workspace
BIN="${CARGO_TARGET_DIR:-target}/release"
OUT="runs/main-$(date +%Y%m%d-%H%M%S)"
"$BIN/trainer" train --task target --out "$OUT" "$@"
# The swarm serves the run's agents and obstacles (spec.json: env).
field() { grep -o "\"$1\": *[0-9]*" "$OUT/spec.json" | head -1 | grep -o '[0-9]*$'; }
AGENTS="$(field agents)"
OBSTACLES="$(field obstacles_min)..$(field obstacles_max)"
echo
echo "running the trained policy as a swarm: world-server + $AGENTS agent processes, 20 greedy episodes"
scripts/launch-swarm.sh --agents "$AGENTS" --obstacles "$OBSTACLES" --episodes 20 --greedy --checkpoint "$OUT" --bin-dir "$BIN"
