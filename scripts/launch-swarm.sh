#!/usr/bin/env bash
# Starts a world server (`swarm serve`) and N agent processes over iceoryx2
# shared memory, runs E episodes, prints the task metrics and the
# decentralisation latency, stops everything and leaves no shared-memory files.
#
#   scripts/launch-swarm.sh --agents N --episodes E [--task target|coverage|formation|line]
#                           [--checkpoint C] [--json] [--worlds K] [--seed S] [--greedy [--shield [--shield-settings S]]]
#                           [--obstacles M|A..B] [--spawn-scale X] [--run NAME] [--toy]
#                           [--hosts H | --layout "h0:0-3 h1:4-6"] [--bin-dir DIR]
#
# Without --checkpoint the agents act with a freshly initialised policy
# (policy::init_params for --seed, what the trainer starts from); C may be a
# checkpoint file or a trainer run folder. Deadlines and start-up timeouts grow with N.
# --toy uses the toy world and toy brain built into agent-proc (no policy needed).
# --shield (Target, with --greedy): every agent passes its greedy action through the
# contact shield with what it senses (agent-proc --shield; trainer eval --shield in process);
# --shield-settings S its settings as name=value pairs (agent-proc --shield-settings).
# Many hosts: --layout says which agents run on which host (the first host also runs
# the world server); --hosts H splits the agents into H equal blocks. Each host is
# simulated on this machine (its own shared-memory domain, INFORMARL_HOST=tag) and
# joined to the others by a `swarm bridge` over zenoh on loopback TCP; the JSON report
# then also has `hosts` and `bridge_rtt_us` (the bridges' round trip, p50).
# Binaries come from --bin-dir (default: ${CARGO_TARGET_DIR:-target}/release).
set -euo pipefail

usage() { sed -n '2,23p' "$0" | sed 's/^# \{0,1\}//'; exit "${1:-2}"; }

ROOT="$(cd "$(dirname "$0")/.." && pwd)"
AGENTS="" EPISODES="" CHECKPOINT="" JSON=0 WORLDS=1 RUN="swarm$$" TOY=0 SEED=0 GREEDY=0 SHIELD=0 SHIELD_SETTINGS="" OBSTACLES=3
TASK=target HOSTS=1 LAYOUT="" SPAWN=""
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
    --spawn-scale) SPAWN="${2:-}"; shift 2 ;;
    --task) TASK="${2:-}"; shift 2 ;;
    --hosts) HOSTS="${2:-}"; shift 2 ;;
    --layout) LAYOUT="${2:-}"; shift 2 ;;
    --greedy) GREEDY=1; shift ;;
    --shield) SHIELD=1; shift ;;
    --shield-settings) SHIELD_SETTINGS="${2:-}"; shift 2 ;;
    --json) JSON=1; shift ;;
    --toy) TOY=1; shift ;;
    -h|--help) usage 0 ;;
    *) echo "launch-swarm: unknown argument $1" >&2; usage 2 ;;
  esac
done
is_int() { [[ "$1" =~ ^[0-9]+$ ]]; }
is_int "$AGENTS" && [ "$AGENTS" -ge 1 ] && [ "$AGENTS" -le 256 ] || { echo "launch-swarm: --agents must be 1..256, got '$AGENTS'" >&2; exit 2; }
is_int "$EPISODES" && [ "$EPISODES" -ge 1 ] || { echo "launch-swarm: --episodes must be >= 1, got '$EPISODES'" >&2; exit 2; }
is_int "$WORLDS" && [ "$WORLDS" -ge 1 ] || { echo "launch-swarm: --worlds must be >= 1, got '$WORLDS'" >&2; exit 2; }
[[ "$RUN" =~ ^[A-Za-z0-9_-]{1,32}$ ]] || { echo "launch-swarm: --run must be 1..32 of [A-Za-z0-9_-], got '$RUN'" >&2; exit 2; }
is_int "$SEED" || { echo "launch-swarm: --seed must be a non-negative integer, got '$SEED'" >&2; exit 2; }
[[ "$TASK" =~ ^(target|coverage|formation|line)$ ]] || { echo "launch-swarm: --task must be target, coverage, formation or line, got '$TASK'" >&2; exit 2; }
is_int "$HOSTS" && [ "$HOSTS" -ge 1 ] && [ "$HOSTS" -le "$AGENTS" ] || { echo "launch-swarm: --hosts must be 1..N, got '$HOSTS'" >&2; exit 2; }
[ -z "$CHECKPOINT" ] || [ -e "$CHECKPOINT" ] || { echo "launch-swarm: --checkpoint $CHECKPOINT: no such file or folder" >&2; exit 2; }
if [ "$TOY" = 1 ] && { [ "$HOSTS" != 1 ] || [ -n "$LAYOUT" ]; }; then echo "launch-swarm: --toy runs on one host" >&2; exit 2; fi
if [ "$SHIELD" = 1 ] && { [ "$GREEDY" != 1 ] || [ "$TASK" != target ] || [ "$TOY" = 1 ]; }; then
  echo "launch-swarm: --shield needs --greedy and the target task (and no --toy)" >&2; exit 2
fi
if [ -n "$SHIELD_SETTINGS" ] && [ "$SHIELD" != 1 ]; then echo "launch-swarm: --shield-settings needs --shield" >&2; exit 2; fi

# Layout: "tag:ranges" per host; the first host runs the world server.
if [ -z "$LAYOUT" ]; then
  LAYOUT=""
  for ((h = 0; h < HOSTS; h++)); do
    a=$((h * AGENTS / HOSTS)); b=$(((h + 1) * AGENTS / HOSTS - 1))
    LAYOUT+="h$h:$a-$b "
  done
fi
read -r -a HOST_SPECS <<<"$LAYOUT"
NH=${#HOST_SPECS[@]}
declare -a HOST_TAG HOST_AGENTS AGENT_HOST
for ((h = 0; h < NH; h++)); do
  spec="${HOST_SPECS[$h]}"
  [[ "$spec" =~ ^([a-z0-9]{1,8}):([0-9,-]+)$ ]] || { echo "launch-swarm: --layout entry '$spec' is not tag:ranges (e.g. h1:4-6,9)" >&2; exit 2; }
  HOST_TAG[$h]="${BASH_REMATCH[1]}"; HOST_AGENTS[$h]="${BASH_REMATCH[2]}"
  IFS=',' read -r -a parts <<<"${HOST_AGENTS[$h]}"
  for p in "${parts[@]}"; do
    if [[ "$p" =~ ^([0-9]+)-([0-9]+)$ ]]; then lo=${BASH_REMATCH[1]}; hi=${BASH_REMATCH[2]}; else lo=$p; hi=$p; fi
    for ((i = lo; i <= hi; i++)); do
      [ "$i" -lt "$AGENTS" ] || { echo "launch-swarm: --layout names agent $i of $AGENTS" >&2; exit 2; }
      [ -z "${AGENT_HOST[$i]:-}" ] || { echo "launch-swarm: agent $i is on two hosts" >&2; exit 2; }
      AGENT_HOST[$i]=$h
    done
  done
done
for ((i = 0; i < AGENTS; i++)); do
  [ -n "${AGENT_HOST[$i]:-}" ] || { echo "launch-swarm: --layout places no host for agent $i" >&2; exit 2; }
done

# Start-up and per-step deadlines grow with N (N + 1 processes start at once on 2 cores).
JOIN_S=$((30 + AGENTS / 2))
STEP_MS=$((250 + 5 * AGENTS))
MSG_MS=$((100 + 3 * AGENTS))
if [ "$NH" -gt 1 ]; then STEP_MS=$((STEP_MS + 500)); MSG_MS=$((MSG_MS + 300)); fi
AGENT_BIN="$BIN_DIR/agent-proc"
SWARM_BIN="$BIN_DIR/swarm"
[ -x "$AGENT_BIN" ] || { echo "launch-swarm: $AGENT_BIN not found (cargo build --release -p agent-proc)" >&2; exit 2; }
[ -x "$SWARM_BIN" ] || { echo "launch-swarm: $SWARM_BIN not found (cargo build --release -p swarm)" >&2; exit 2; }

FMT=(); [ "$JSON" = 1 ] && FMT=(--json)
if [ "$TOY" = 1 ]; then
  WORLD_CMD=("$AGENT_BIN" toy-world --run "$RUN" --agents "$AGENTS" --worlds "$WORLDS" --episodes "$EPISODES"
             --join-timeout-s "$JOIN_S" --step-deadline-ms "$STEP_MS" "${FMT[@]}")
  AGENT_EXTRA=(--toy)
else
  WORLD_CMD=("$SWARM_BIN" serve --run "$RUN" --task "$TASK" --agents "$AGENTS" --worlds "$WORLDS" --episodes "$EPISODES"
             --seed "$SEED" --obstacles "$OBSTACLES" --join-timeout-s "$JOIN_S" --step-deadline-ms "$STEP_MS" "${FMT[@]}")
  [ -n "$SPAWN" ] && WORLD_CMD+=(--spawn-scale "$SPAWN")
  AGENT_EXTRA=(--seed "$SEED")
  [ -n "$CHECKPOINT" ] && AGENT_EXTRA+=(--checkpoint "$CHECKPOINT")
  [ "$GREEDY" = 1 ] && AGENT_EXTRA+=(--greedy)
  [ "$SHIELD" = 1 ] && AGENT_EXTRA+=(--shield)
  [ -n "$SHIELD_SETTINGS" ] && AGENT_EXTRA+=(--shield-settings "$SHIELD_SETTINGS")
fi

TMP="$(mktemp -d)"
PIDS=() AGENT_PIDS=()
tag_env() { if [ "$NH" -gt 1 ]; then echo "INFORMARL_HOST=${HOST_TAG[$1]}"; else echo "INFORMARL_HOST="; fi; }
cleanup_all() {
  for ((h = 0; h < NH; h++)); do env "$(tag_env "$h")" "$SWARM_BIN" cleanup --run "$RUN" 2>/dev/null || true; done
}
cleanup() {
  for p in "${PIDS[@]}"; do kill -TERM "$p" 2>/dev/null || true; done
  sleep 0.5
  for p in "${PIDS[@]}"; do kill -KILL "$p" 2>/dev/null || true; done
  cleanup_all
  rm -rf "$TMP"
}
trap cleanup EXIT
trap 'exit 130' INT TERM

# Zenoh: every host's bridge listens on its own loopback port and connects to the earlier hosts'.
PORT=$((17000 + ($$ % 20000)))
BRIDGE_PIDS=()
env "$(tag_env 0)" "${WORLD_CMD[@]}" >"$TMP/world.out" 2>"$TMP/world.err" &
WORLD_PID=$!
PIDS+=("$WORLD_PID")
echo "launch-swarm: host ${HOST_TAG[0]}: world server (pid $WORLD_PID), agents ${HOST_AGENTS[0]}" >&2
if [ "$NH" -gt 1 ]; then
  for ((h = 0; h < NH; h++)); do
    CONNECT=()
    for ((g = 0; g < h; g++)); do CONNECT+=("tcp/127.0.0.1:$((PORT + g))"); done
    BARGS=(bridge --run "$RUN" --local "${HOST_AGENTS[$h]}" --agents "$AGENTS" --worlds "$WORLDS"
           --listen "tcp/127.0.0.1:$((PORT + h))" --json)
    [ "${#CONNECT[@]}" -gt 0 ] && BARGS+=(--connect "$(IFS=,; echo "${CONNECT[*]}")")
    [ "$h" = 0 ] && BARGS+=(--world-host)
    env "$(tag_env "$h")" "$SWARM_BIN" "${BARGS[@]}" >"$TMP/bridge$h.out" 2>"$TMP/bridge$h.err" &
    BRIDGE_PIDS+=("$!"); PIDS+=("$!")
    [ "$h" = 0 ] || echo "launch-swarm: host ${HOST_TAG[$h]}: agents ${HOST_AGENTS[$h]}" >&2
    echo "launch-swarm: host ${HOST_TAG[$h]}: bridge (pid $!) on tcp/127.0.0.1:$((PORT + h))" >&2
  done
fi
for ((i = 0; i < AGENTS; i++)); do
  env "$(tag_env "${AGENT_HOST[$i]}")" "$AGENT_BIN" --run "$RUN" --agent "$i" --startup-timeout-s "$JOIN_S" \
    --message-deadline-ms "$MSG_MS" "${AGENT_EXTRA[@]}" 2>"$TMP/agent$i.err" &
  PIDS+=("$!")
  AGENT_PIDS+=("$!")
done
# An agent refused its arguments (say, bad --shield-settings) exits at once: report it
# rather than let the world server wait out its join deadline.
sleep 0.3
for ((i = 0; i < AGENTS; i++)); do
  p="${AGENT_PIDS[$i]}"
  if ! kill -0 "$p" 2>/dev/null; then
    st=0; wait "$p" || st=$?
    if [ "$st" -ne 0 ]; then
      echo "launch-swarm: agent $i exited at start (status $st):" >&2
      cat "$TMP/agent$i.err" >&2
      exit 2
    fi
  fi
done

status=0
wait "$WORLD_PID" || status=$?
# Agents leave on the world's shutdown packet, bridges once the world has gone.
for p in "${PIDS[@]:1}"; do
  for _ in $(seq 100); do kill -0 "$p" 2>/dev/null || break; sleep 0.1; done
  kill -0 "$p" 2>/dev/null && { echo "launch-swarm: pid $p did not exit; stopping it" >&2; kill -TERM "$p" || true; }
  wait "$p" 2>/dev/null || true
done
PIDS=()
cleanup_all

if [ "$status" -ne 0 ]; then
  echo "launch-swarm: world server failed (status $status):" >&2
  cat "$TMP/world.err" >&2
  exit "$status"
fi
grep -h "world:" "$TMP/world.err" >&2 || true
# The JSON names what the agents did beyond the policy, as trainer eval --json does:
# the shield's settings in effect, as agent 0 printed them; and the hosts.
EXTRA=""
if [ "$JSON" = 1 ] && [ "$NH" -gt 1 ]; then
  RTT=$(grep -o '"rtt_us":{[^}]*}' "$TMP/bridge0.out" | grep -o '"p50":[0-9.e+-]*' | cut -d: -f2 || true)
  EXTRA=",\"hosts\":$NH,\"bridge_rtt_us\":${RTT:-null}"
fi
if [ "$JSON" = 1 ] && [ "$SHIELD" = 1 ]; then
  SET=$(sed -n 's/^agent-proc 0: contact shield //p' "$TMP/agent0.err" | head -n 1)
  EXTRA="$EXTRA,\"shield\":true,\"shield_settings\":\"$SET\""
fi
if [ -n "$EXTRA" ]; then
  sed "s/}\$/$EXTRA}/" "$TMP/world.out"
else
  cat "$TMP/world.out"
  [ "$NH" -gt 1 ] && cat "$TMP"/bridge*.err >&2
fi
left=$(ls -a /dev/shm 2>/dev/null | grep -c "^iox2_informarl_${RUN}_" || true)
if [ "$left" != 0 ]; then
  echo "launch-swarm: $left shared-memory files of run $RUN left behind" >&2
  exit 1
fi
