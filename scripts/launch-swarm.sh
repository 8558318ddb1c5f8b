#!/usr/bin/env bash
# Starts a world server and N agent processes over iceoryx2 shared memory,
# runs E episodes, prints the task metrics and the decentralisation latency,
# stops everything and leaves no shared-memory files behind.
#
#   scripts/launch-swarm.sh --agents N --episodes E [--checkpoint C] [--json]
#                           [--worlds K] [--seed S] [--greedy] [--obstacles M|A..B]
#                           [--round-sync auto|barrier|neighbours] [--run NAME] [--toy] [--bin-dir DIR]
#
# Without --checkpoint the agents act with a freshly initialised policy
# (policy::init_params for --seed, what the trainer starts from); C may be a
# checkpoint file or a trainer run folder. Timeouts grow with N.
# --toy uses the toy world and toy brain built into agent-proc (no policy needed).
# Binaries come from --bin-dir (default: ${CARGO_TARGET_DIR:-target}/release).
set -euo pipefail

usage() { sed -n '2,15p' "$0" | sed 's/^# \{0,1\}//'; exit "${1:-2}"; }

ROOT="$(cd "$(dirname "$0")/.." && pwd)"
AGENTS="" EPISODES="" CHECKPOINT="" JSON=0 WORLDS=1 RUN="swarm$$" TOY=0 SEED=0 GREEDY=0 OBSTACLES=3 SYNC=auto
BIN_DIR="${CARGO_TARGET_DIR:-$ROOT/target}/release"
while [ $# -gt 0 ]; do
  case "$1" in
    --agents) AGENTS="${2:-}"; shift 2 ;;
    --episodes) EPISODES="${2:-}"; shift 2 ;;
    --checkpoint) CHECKPOINT="${2:-}"; shift 2 ;;
    --worlds) WORLDS="${2:-}"; shift 2 ;;
    --run) RUN="${2:-}"; shift 2 ;;
    --bin-dir) BIN_DIR="${2:-}"; shift 2 ;;
    --seed) SEED="${2:-}"; shift 2 ;;
    --obstacles) OBSTACLES="${2:-}"; shift 2 ;;
    --round-sync) SYNC="${2:-}"; shift 2 ;;
    --greedy) GREEDY=1; shift ;;
    --json) JSON=1; shift ;;
    --toy) TOY=1; shift ;;
    -h|--help) usage 0 ;;
    *) echo "launch-swarm: unknown argument $1" >&2; usage 2 ;;
  esac
done
is_int() { [[ "$1" =~ ^[0-9]+$ ]]; }
is_int "$AGENTS" && [ "$AGENTS" -ge 1 ] && [ "$AGENTS" -le 64 ] || { echo "launch-swarm: --agents must be 1..64, got '$AGENTS'" >&2; exit 2; }
is_int "$EPISODES" && [ "$EPISODES" -ge 1 ] || { echo "launch-swarm: --episodes must be >= 1, got '$EPISODES'" >&2; exit 2; }
is_int "$WORLDS" && [ "$WORLDS" -ge 1 ] || { echo "launch-swarm: --worlds must be >= 1, got '$WORLDS'" >&2; exit 2; }
[[ "$RUN" =~ ^[A-Za-z0-9_-]{1,32}$ ]] || { echo "launch-swarm: --run must be 1..32 of [A-Za-z0-9_-], got '$RUN'" >&2; exit 2; }
is_int "$SEED" || { echo "launch-swarm: --seed must be a non-negative integer, got '$SEED'" >&2; exit 2; }
[ -z "$CHECKPOINT" ] || [ -e "$CHECKPOINT" ] || { echo "launch-swarm: --checkpoint $CHECKPOINT: no such file or folder" >&2; exit 2; }
# Start-up and per-step deadlines grow with N (65 processes start at once on 2 cores).
JOIN_S=$((30 + AGENTS / 2))
STEP_MS=$((250 + 5 * AGENTS))
MSG_MS=$((100 + 3 * AGENTS))
AGENT_BIN="$BIN_DIR/agent-proc"
[ -x "$AGENT_BIN" ] || { echo "launch-swarm: $AGENT_BIN not found (cargo build --release -p agent-proc)" >&2; exit 2; }

FMT=(); [ "$JSON" = 1 ] && FMT=(--json)
if [ "$TOY" = 1 ]; then
  WORLD_CMD=("$AGENT_BIN" toy-world --run "$RUN" --agents "$AGENTS" --worlds "$WORLDS" --episodes "$EPISODES"
             --join-timeout-s "$JOIN_S" --step-deadline-ms "$STEP_MS" "${FMT[@]}")
  AGENT_EXTRA=(--toy)
else
  WORLD_BIN="$BIN_DIR/world-server"
  [ -x "$WORLD_BIN" ] || { echo "launch-swarm: $WORLD_BIN not found (cargo build --release -p world-server)" >&2; exit 2; }
  WORLD_CMD=("$WORLD_BIN" serve --run "$RUN" --task target --agents "$AGENTS" --worlds "$WORLDS" --episodes "$EPISODES"
             --seed "$SEED" --obstacles "$OBSTACLES" --round-sync "$SYNC"
             --join-timeout-s "$JOIN_S" --step-deadline-ms "$STEP_MS" "${FMT[@]}")
  AGENT_EXTRA=(--seed "$SEED")
  [ -n "$CHECKPOINT" ] && AGENT_EXTRA+=(--checkpoint "$CHECKPOINT")
  [ "$GREEDY" = 1 ] && AGENT_EXTRA+=(--greedy)
fi

TMP="$(mktemp -d)"
PIDS=()
cleanup() {
  for p in "${PIDS[@]}"; do kill -TERM "$p" 2>/dev/null || true; done
  sleep 0.5
  for p in "${PIDS[@]}"; do kill -KILL "$p" 2>/dev/null || true; done
  "$AGENT_BIN" cleanup --run "$RUN" 2>/dev/null || true
  rm -rf "$TMP"
}
trap cleanup EXIT
trap 'exit 130' INT TERM

"${WORLD_CMD[@]}" >"$TMP/world.out" 2>"$TMP/world.err" &
WORLD_PID=$!
PIDS+=("$WORLD_PID")
for ((i = 0; i < AGENTS; i++)); do
  "$AGENT_BIN" --run "$RUN" --agent "$i" --startup-timeout-s "$JOIN_S" --message-deadline-ms "$MSG_MS" \
    "${AGENT_EXTRA[@]}" 2>"$TMP/agent$i.err" &
  PIDS+=("$!")
done

status=0
wait "$WORLD_PID" || status=$?
# Agents leave on the world's shutdown frame; give them a few seconds.
for p in "${PIDS[@]:1}"; do
  for _ in $(seq 50); do kill -0 "$p" 2>/dev/null || break; sleep 0.1; done
  kill -0 "$p" 2>/dev/null && { echo "launch-swarm: agent pid $p did not exit; stopping it" >&2; kill -TERM "$p" || true; }
  wait "$p" 2>/dev/null || true
done
PIDS=()
"$AGENT_BIN" cleanup --run "$RUN" 2>/dev/null || echo "launch-swarm: cleanup of run $RUN failed" >&2

if [ "$status" -ne 0 ]; then
  echo "launch-swarm: world server failed (status $status):" >&2
  cat "$TMP/world.err" >&2
  exit "$status"
fi
grep -h "world:" "$TMP/world.err" >&2 || true
cat "$TMP/world.out"
left=$(ls -a /dev/shm 2>/dev/null | grep -c "^iox2_informarl_${RUN}_" || true)
if [ "$left" != 0 ]; then
  echo "launch-swarm: $left shared-memory files of run $RUN left behind" >&2
  exit 1
fi
