#![warn(missing_docs)]
//! The swarm runtime: real processes exchanging zero-copy shared memory over
//! iceoryx2 (docs/DESIGN.md section 2).
//!
//! - [`world::run_world_server`]: the world server's step loop over a [`world::WorldSim`].
//! - [`agent::run_agent`]: one agent process's decentralised loop over an [`agent::AgentBrain`].
//! - [`collector::Collector`]: the trainer's client (transitions in, weights out).
//! - [`services`]: the services of a run and their limits; [`runtime`]: run
//!   prefix, node liveness, clock, signals; [`sensing`]: who senses whom.
//! - [`toy`]: a toy world and brain for tests and benchmarks; [`bench`]: the
//!   latency benchmark (bare fan-out cycle vs. a whole step).
//!
//! All loops are generic over the iceoryx2 service type: `ipc::Service`
//! between processes, `local::Service` for roles as threads in tests.
//! Every wait blocks on an iceoryx2 event listener with a deadline; nothing spins.

pub mod agent;
pub mod bench;
pub mod collector;
pub mod runtime;
pub mod sensing;
pub mod services;
pub mod stats;
pub mod toy;
pub mod world;

pub use agent::{run_agent, AgentBrain, AgentConfig, AgentError, AgentExit, AgentReport, Inbox, StepCtx};
pub use collector::{Collector, CollectorError};
pub use runtime::Run;
pub use world::{run_world_server, RoundSync, ServeReport, WorldConfig, WorldError, WorldSim};
