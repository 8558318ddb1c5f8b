//! Fixed-layout payloads exchanged over iceoryx2 shared memory by the swarm
//! runtime (world-server, agent-proc, trainer). docs/DESIGN.md section 2.
//!
//! Every payload is `#[repr(C)]` plain old data (bytemuck `Pod`), made of
//! fixed-size arrays only: no `Vec`, `String` or pointer crosses a process
//! boundary. A sample is a *slice of per-world rows* (`[Row]`, one row per
//! world instance, `K <= MAX_WORLDS` rows) plus a *user header* that stamps it
//! (episode, step, round, sender). With the `ipc` feature the types also
//! derive iceoryx2's `ZeroCopySend`; without it this module has no iceoryx2
//! dependency, so the world and the network can use the row types freely.
//!
//! Sizes are fixed maxima; a run uses the first `agents` entries of each
//! array and leaves the rest zero. A sensor packet is a slice of
//! [`SenseItem`]s of variable length: only what the agent senses.

use bytemuck::{Pod, Zeroable};
#[cfg(feature = "ipc")]
use iceoryx2::prelude::ZeroCopySend;

/// Maximum number of agents in one world of the swarm (N). The simulator
/// itself (`world_server`) has its own, much larger bound.
pub const MAX_SWARM_AGENTS: usize = 256;
/// Maximum number of obstacles in one world.
pub const MAX_OBSTACLES: usize = 16;
/// Maximum number of world instances served at once (K).
pub const MAX_WORLDS: usize = 128;
/// Maximum of worlds x agents (K * N) in one swarm: bounds the shared memory
/// of the per-agent sensor packets and of the transitions.
pub const MAX_SWARM_AGENT_WORLDS: usize = 8192;
/// Width of one GNN layer message per world (H).
pub const MSG_WIDTH: usize = 16;
/// Width of the constant every message carries (a goal: 2).
pub const BEACON_WIDTH: usize = 2;
/// Maximum number of message rounds per step (GNN layers exchanged).
pub const MAX_ROUNDS: usize = 8;
/// Maximum number of `f32` parameters in one weight blob.
pub const MAX_WEIGHTS: usize = 1 << 22;

/// Sensor packet flag: this is the first step of an episode (the world was reset).
pub const SENSES_EPISODE_START: u32 = 1;
/// Sensor packet flag: the world server is shutting down; agents exit cleanly.
pub const SENSES_SHUTDOWN: u32 = 2;
/// Sensor packet flag: assigned goals may change at every step (Coverage,
/// Formation, Line), so a neighbour's goal (its message beacon) is valid for
/// one step only; without it a beacon holds for the whole episode (Target).
pub const SENSES_GOALS_PER_STEP: u32 = 4;
/// Sensor packet flag: the world counts this agent as dead (it missed a
/// deadline); nobody senses it until it answers again, so it is handed no
/// other agent and must act alone to rejoin.
pub const SENSES_REJOIN: u32 = 8;

/// Sensed item kind: the receiving agent itself (its state and assigned goal).
pub const SENSE_SELF: u32 = 0;
/// Sensed item kind: another agent within the sensing radius.
pub const SENSE_AGENT: u32 = 1;
/// Sensed item kind: a goal entity within the sensing radius.
pub const SENSE_GOAL: u32 = 2;
/// Sensed item kind: an obstacle within the sensing radius.
pub const SENSE_OBSTACLE: u32 = 3;

/// Action kind: an action for the step named in the header.
pub const ACTION_ACT: u32 = 0;
/// Action kind: "I am here" (sent by a starting or restarted agent process).
pub const ACTION_JOIN: u32 = 1;

/// Transition flag: the last step of the episode (a time limit, not a terminal state).
pub const TRANSITION_LAST_STEP: u32 = 1;

/// The discrete no-op action the world applies for an agent that did not answer.
pub const NOOP_ACTION: u32 = 0;

macro_rules! pod {
    ($(#[$m:meta])* pub struct $name:ident { $($(#[$fm:meta])* pub $f:ident : $t:ty),* $(,)? }) => {
        $(#[$m])*
        #[repr(C)]
        #[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
        #[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
        pub struct $name { $($(#[$fm])* pub $f: $t),* }

        impl Default for $name {
            fn default() -> Self {
                Zeroable::zeroed()
            }
        }
    };
}

pod! {
    /// Header of one agent's sensor packet (world -> that agent, every step).
    pub struct SensesHeader {
        /// Episode counter, from 1.
        pub episode: u64,
        /// Monotonic-clock time (ns, system wide) just before the packets were sent.
        pub publish_ns: u64,
        /// Weight version the agents must use for this episode (0: any / their own).
        pub weights_version: u64,
        /// Step within the episode, from 0.
        pub step: u32,
        /// The receiving agent's index.
        pub agent: u32,
        /// Agents per world (N).
        pub agents: u32,
        /// World instances (K).
        pub worlds: u32,
        /// `SENSES_*` bit flags.
        pub flags: u32,
        /// Sensing radius rho the items were selected with.
        pub sensing_radius: f32,
    }
}

pod! {
    /// One thing an agent is handed in its sensor packet: itself (`SENSE_SELF`,
    /// with its assigned goal) or an agent, goal entity or obstacle within rho.
    /// A packet's items are ordered by world, and within a world: self, agents,
    /// goals, obstacles, each by ascending index.
    pub struct SenseItem {
        /// `SENSE_*` kind.
        pub kind: u32,
        /// World instance.
        pub world: u32,
        /// Index of the agent, goal entity or obstacle within the world.
        pub index: u32,
        /// `SENSE_AGENT`: the generation of that agent's message board (its
        /// process's incarnation: a restarted process writes a new board); zero otherwise.
        pub gen: u32,
        /// Position.
        pub pos: [f32; 2],
        /// Velocity (zero for goals and obstacles).
        pub vel: [f32; 2],
        /// `SENSE_SELF`: the agent's assigned goal; zero otherwise (another
        /// agent's goal is not sensed: it arrives over that agent's messages).
        pub goal: [f32; 2],
    }
}

pod! {
    /// One value of an agent's message board (agent -> the agents that sense it):
    /// its message of one round for one world, stamped with the step and round.
    pub struct BoardSlot {
        /// Episode of the step (0: never written).
        pub episode: u64,
        /// Step within the episode.
        pub step: u32,
        /// Message round (GNN layer) within the step, from 0.
        pub round: u32,
        /// The message.
        pub row: MessageRow,
    }
}

pod! {
    /// One world's message of one agent for one round: `h_i^l`, plus the
    /// sender's per-episode constant (its goal) that every message carries.
    pub struct MessageRow {
        /// The message vector `[H]`.
        pub h: [f32; MSG_WIDTH],
        /// The sender's beacon in this world (constant within an episode).
        pub beacon: [f32; BEACON_WIDTH],
    }
}

pod! {
    /// What an agent is waiting for, on its message board: written just before it
    /// sleeps, so that of the agents it waits for only the last to write wakes it.
    pub struct WaitSlot {
        /// Episode of the step it waits in (0: not waiting yet).
        pub episode: u64,
        /// Step.
        pub step: u32,
        /// Round it waits for.
        pub round: u32,
        /// Nonzero: it waits for beacons (any message of the senders): wake it on every write.
        pub beacons: u32,
        /// Padding, zero.
        pub _pad: u32,
        /// The agents whose message it still misses, one bit per agent index.
        pub missing: [u64; MAX_SWARM_AGENTS / 64],
    }
}

pod! {
    /// Header of one agent's actions for one step (agent -> world), or of a join.
    pub struct ActionHeader {
        /// Episode of the step answered.
        pub episode: u64,
        /// Weight version used to act.
        pub weights_version: u64,
        /// Monotonic-clock time (ns) when the agent finished each message round
        /// (had its neighbours' messages or gave up on them); first `rounds` used.
        pub round_done_ns: [u64; MAX_ROUNDS],
        /// Monotonic-clock time (ns) just before the action was sent.
        pub sent_ns: u64,
        /// Step answered.
        pub step: u32,
        /// Agent index.
        pub agent: u32,
        /// `ACTION_*` kind.
        pub kind: u32,
        /// Number of message rounds the agent ran.
        pub rounds: u32,
        /// Neighbour messages that did not arrive before the deadline (summed over rounds).
        pub missing_messages: u32,
        /// Generation of the sender's message board (see [`SenseItem::gen`]).
        pub board_gen: u32,
    }
}

pod! {
    /// One world's action of one agent.
    pub struct ActionRow {
        /// Discrete action (0 no-op, 1 +x, 2 -x, 3 +y, 4 -y).
        pub action: u32,
        /// Log-probability of that action under the policy that chose it.
        pub logp: f32,
    }
}

pod! {
    /// Header of one step's transition (world -> trainer).
    pub struct TransitionHeader {
        /// Episode.
        pub episode: u64,
        /// Running transition counter, from 0 (detects lost samples).
        pub seq: u64,
        /// Weight version the agents were asked to use.
        pub weights_version: u64,
        /// Step within the episode.
        pub step: u32,
        /// Agents per world.
        pub agents: u32,
        /// Obstacles per world.
        pub obstacles: u32,
        /// World instances (slice length).
        pub worlds: u32,
        /// `TRANSITION_*` flags.
        pub flags: u32,
        /// Padding, zero.
        pub _pad: u32,
        /// With `TRANSITION_LAST_STEP`: the finished episode's task metrics (means
        /// over the K worlds; the same as on `world/metrics`, which a reader can miss
        /// once the world server has exited); zero otherwise.
        pub metrics: EpisodeMetrics,
    }
}

pod! {
    /// One world's transition for one step: what the agents did and the reward
    /// that followed (the trainer's mirror of the worlds has the states).
    pub struct TransitionRow {
        /// Actions applied `[N]` (no-op for an agent that did not answer).
        pub action: [u32; MAX_SWARM_AGENTS],
        /// Log-probabilities reported with them `[N]` (0 where `acted` is 0).
        pub logp: [f32; MAX_SWARM_AGENTS],
        /// Per-agent reward after the step `[N]`.
        pub reward: [f32; MAX_SWARM_AGENTS],
        /// 1 if the agent's own action was applied, 0 if the world filled a no-op.
        pub acted: [u8; MAX_SWARM_AGENTS],
    }
}

pod! {
    /// Task metrics of one finished episode, averaged over the K worlds (world -> anyone).
    pub struct EpisodeMetrics {
        /// Episode.
        pub episode: u64,
        /// Team return: mean over agents of the episode sum of shared rewards.
        pub reward: f32,
        /// Mean over agents of the fraction of the episode needed to reach the goal.
        pub time_fraction: f32,
        /// Collisions per episode (#col).
        pub collisions: f32,
        /// Percent of the K worlds' episodes in which every agent reached its goal
        /// (S, 0..100: the unit of `world_server::MetricsSummary::s`).
        pub success_percent: f32,
        /// Agents per world.
        pub agents: u32,
        /// Worlds.
        pub worlds: u32,
        /// Agent-steps filled with a no-op because the agent did not answer.
        pub noop_fills: u32,
        /// Padding, zero.
        pub _pad: u32,
    }
}

pod! {
    /// Header of a weight blob (trainer -> agents); the payload is `[f32]` of length `len`.
    pub struct WeightsHeader {
        /// Weight version, increasing from 1.
        pub version: u64,
        /// Number of parameters.
        pub len: u64,
        /// FNV-1a hash of the parameter bytes (see [`weights_checksum`]).
        pub checksum: u64,
    }
}

/// FNV-1a 64-bit hash of the bytes of `params`; detects a torn or mismatched blob.
pub fn weights_checksum(params: &[f32]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytemuck::cast_slice::<f32, u8>(params) {
        h ^= *b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_have_the_expected_fixed_sizes() {
        assert_eq!(core::mem::size_of::<SenseItem>(), 40);
        assert_eq!(core::mem::size_of::<MessageRow>(), (MSG_WIDTH + BEACON_WIDTH) * 4);
        assert_eq!(core::mem::size_of::<BoardSlot>(), 16 + (MSG_WIDTH + BEACON_WIDTH) * 4);
        assert_eq!(core::mem::size_of::<ActionRow>(), 8);
        assert_eq!(core::mem::size_of::<SensesHeader>(), 8 * 3 + 4 * 6);
        // No hidden padding anywhere: Pod would refuse to derive otherwise, and
        // the byte view of a default value is all zeros.
        let t = TransitionRow::default();
        assert!(bytemuck::bytes_of(&t).iter().all(|&b| b == 0));
    }

    #[test]
    fn checksum_detects_a_changed_parameter() {
        let a = vec![0.5f32; 100];
        let mut b = a.clone();
        assert_eq!(weights_checksum(&a), weights_checksum(&b));
        b[37] = 0.5000001;
        assert_ne!(weights_checksum(&a), weights_checksum(&b));
    }
}
