//! The transport seam: what the world, agent and trainer loops need from
//! whatever carries their data ("publish this, wait for those with a
//! deadline"). [`crate::iox::Iox2`] implements it over iceoryx2 shared memory
//! (one host, zero copy); the loops know nothing else of the transport, so a
//! second one (e.g. a network transport) is one more implementation of these
//! four traits. The zenoh bridge (`crate::bridge`) instead extends the
//! iceoryx2 transport across hosts: the loops still see iceoryx2 on every host.
//!
//! Waits block on the transport (no spinning) and always take a timeout; a
//! wake-up may be spurious, so callers re-check what they wait for.

use core::time::Duration;

use shm_types::payload::*;

/// The shape of a run, fixed by the world server and read by everyone else.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RunShape {
    /// Agents per world (N).
    pub agents: usize,
    /// World instances (K).
    pub worlds: usize,
    /// Steps per episode (T).
    pub episode_len: usize,
}

/// What a transport knows of a peer's process.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Liveness {
    /// Its process is running.
    Alive,
    /// Its process died without cleaning up (e.g. SIGKILL).
    Dead,
    /// No such process (never started, or exited cleanly).
    Absent,
}

impl Liveness {
    /// `"alive"`, `"dead"` or `"absent"`.
    pub fn as_str(self) -> &'static str {
        match self {
            Liveness::Alive => "alive",
            Liveness::Dead => "dead",
            Liveness::Absent => "absent",
        }
    }
}

/// Why a port could not be opened.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum OpenError {
    /// The world server's services do not exist (yet): try again later.
    NotYet(String),
    /// Opening cannot succeed (bad settings, a broken run).
    Fatal(String),
}

impl core::fmt::Display for OpenError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            OpenError::NotYet(m) | OpenError::Fatal(m) => f.write_str(m),
        }
    }
}

impl From<String> for OpenError {
    /// A plain error message is fatal (e.g. an invalid service name).
    fn from(m: String) -> Self {
        OpenError::Fatal(m)
    }
}

/// A transport: opens the world's, an agent's and the trainer's ports of run `run`.
pub trait Transport {
    /// The world server's port.
    type World: WorldPort;
    /// One agent's port.
    type Agent: AgentPort;
    /// The trainer's port.
    type Trainer: TrainerPort;
    /// Creates the services of run `run` with this shape (the world server does this first).
    fn world(&self, run: &str, shape: RunShape) -> Result<Self::World, String>;
    /// Opens agent `agent`'s port of the running swarm `run`.
    fn agent(&self, run: &str, agent: usize) -> Result<Self::Agent, OpenError>;
    /// Opens the trainer's port of the running swarm `run`.
    fn trainer(&self, run: &str) -> Result<Self::Trainer, OpenError>;
}

/// The world server's side.
pub trait WorldPort {
    /// Sends agent `agent` its sensor packet (header and items) and wakes it.
    fn send_senses(&mut self, agent: usize, header: &SensesHeader, items: &[SenseItem]) -> Result<(), String>;
    /// Hands every action or join that arrived since the last call to `f`.
    fn drain_actions(&mut self, f: &mut dyn FnMut(&ActionHeader, &[ActionRow])) -> Result<(), String>;
    /// The newest weights version that arrived since the last call.
    fn drain_weights(&mut self) -> Result<Option<u64>, String>;
    /// Sends one step's transition (the rows filled by `fill`, K of them) and wakes the trainer.
    fn send_transition(
        &mut self,
        header: &TransitionHeader,
        fill: &mut dyn FnMut(&mut [TransitionRow]),
    ) -> Result<(), String>;
    /// Sends a finished episode's metrics and wakes the trainer.
    fn send_metrics(&mut self, metrics: &EpisodeMetrics) -> Result<(), String>;
    /// Blocks until something may have arrived for the world, at most `timeout`.
    fn wait(&mut self, timeout: Duration) -> Result<(), String>;
    /// What is known of agent `agent`'s process (a dead one's leftovers are cleaned).
    fn agent_liveness(&mut self, agent: usize) -> Liveness;
}

/// One agent's side.
pub trait AgentPort {
    /// The run's shape.
    fn shape(&self) -> RunShape;
    /// Hands the newest sensor packet that arrived since the last call, if any, to `f`
    /// (older ones are dropped). Returns whether there was one.
    fn take_senses(&mut self, f: &mut dyn FnMut(&SensesHeader, &[SenseItem])) -> Result<bool, String>;
    /// Writes this agent's message of a round for every world (`slots[w]`, stamped).
    fn write_messages(&mut self, slots: &[BoardSlot]) -> Result<(), String>;
    /// Wakes those of the agents `to` (they sense this agent) that wait for this
    /// agent's message of `round` of step `(episode, step)` and have nothing
    /// else to wait for (a transport may wake more, never fewer).
    fn notify(&mut self, to: &[u16], episode: u64, step: u32, round: usize) -> Result<(), String>;
    /// Says, just before waiting, what this agent still misses of `round` of
    /// step `(episode, step)` (`beacons`: any message of theirs will do).
    /// Afterwards the caller checks its inputs once more before it sleeps.
    fn announce_wait(&mut self, _episode: u64, _step: u32, _round: usize, _beacons: bool, _missing: &[u16]) {}
    /// The latest message of agent `from` (board generation `gen`, as the world
    /// says) for world `world` in the board slot of rounds with parity
    /// `round % 2` (stamped: the caller checks step and round).
    fn read_message(&mut self, from: usize, gen: u32, world: usize, round: usize) -> Result<BoardSlot, String>;
    /// The generation of this agent's own board (sent with every action).
    fn generation(&self) -> u32;
    /// Opens, ahead of need, whatever reaching each other agent takes (so that
    /// meeting a neighbour for the first time costs a step nothing). Best effort.
    fn open_peers(&mut self) {}
    /// Sends this agent's actions (or a join) and wakes the world.
    fn send_action(&mut self, header: &ActionHeader, rows: &[ActionRow]) -> Result<(), String>;
    /// The newest weights newer than `have` that arrived, copied into `buf`.
    fn take_weights(&mut self, have: u64, buf: &mut Vec<f32>) -> Result<Option<WeightsHeader>, String>;
    /// Blocks until woken or `timeout`; true if woken.
    fn wait(&mut self, timeout: Duration) -> Result<bool, String>;
    /// What is known of the world server's process.
    fn world_liveness(&mut self) -> Liveness;
}

/// The trainer's side.
pub trait TrainerPort {
    /// The run's shape.
    fn shape(&self) -> RunShape;
    /// Sends weights (header and the flat parameters) and wakes the world and the agents.
    fn send_weights(&mut self, header: &WeightsHeader, params: &[f32]) -> Result<(), String>;
    /// Hands the next transition that arrived, if any, to `f`. Returns whether there was one.
    fn take_transition(&mut self, f: &mut dyn FnMut(&TransitionHeader, &[TransitionRow])) -> Result<bool, String>;
    /// The next episode metrics that arrived, if any.
    fn take_metrics(&mut self) -> Result<Option<EpisodeMetrics>, String>;
    /// Blocks until woken or `timeout` (and lets late readers of the weights catch up).
    fn wait(&mut self, timeout: Duration) -> Result<(), String>;
}
