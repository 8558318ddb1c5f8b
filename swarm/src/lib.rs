#![warn(missing_docs)]
//! The swarm runtime: one process per agent, the world playing the sensors,
//! GNN messages between agents that sense each other (docs/DESIGN.md sections
//! 2 and 5).
//!
//! - [`world::run_world_server`]: the world server's step loop over a [`world::WorldSim`]
//!   ([`sim::VecEnvSim`]: the simulator's `VecEnv`, every task).
//! - [`agent::run_agent`]: one agent process's decentralised loop over an [`agent::AgentBrain`].
//! - [`trainer_link::TrainerLink`]: the trainer's client (transitions in, weights out).
//! - [`transport`]: the seam the loops are written over; [`iox`]: its iceoryx2
//!   implementation (shared memory on one host); [`bridge`]: iceoryx2 swarms
//!   on several hosts joined over zenoh (only traffic that crosses hosts).
//! - [`runtime`]: run prefix, node liveness, clock, signals; [`sensing`]: who
//!   senses whom, the sensor packets.
//! - [`toy`]: a toy world and brain for tests and benchmarks; [`bench`]: the
//!   latency benchmark (bare fan-out cycle vs. a whole step).
//!
//! Every wait blocks on the transport with a deadline; nothing spins.

pub mod agent;
pub mod bench;
pub mod bridge;
pub mod iox;
pub mod runtime;
pub mod sensing;
pub mod sim;
pub mod stats;
pub mod toy;
pub mod trainer_link;
pub mod transport;
pub mod world;

pub use agent::{run_agent, AgentBrain, AgentConfig, AgentError, AgentExit, AgentReport, Inbox, StepCtx};
pub use iox::Iox2;
pub use runtime::Run;
pub use trainer_link::{TrainerLink, TrainerLinkError};
pub use transport::{Liveness, RunShape, Transport};
pub use world::{run_world_server, ServeReport, WorldConfig, WorldError, WorldSim};

/// The iceoryx2 transport between processes of one host.
pub type Ipc = Iox2<iceoryx2::prelude::ipc::Service>;
/// The iceoryx2 transport between threads of one process (tests).
pub type Local = Iox2<iceoryx2::prelude::local::Service>;
