//! The contract every part of the system shares.
//!
//! - [`consts`]: sizes and codes fixed by the task definition (observation
//!   width, entity types, actions) that the world, the network and the agent
//!   processes must agree on.
//! - [`graph`]: the batched agent-entity graph the world builds and the
//!   network consumes in-process (training, evaluation). It holds `Vec`s and
//!   never crosses a process boundary.
//!
//! The fixed-layout `#[repr(C)]` payloads exchanged over iceoryx2 between
//! world-server, agent-proc and trainer are added by the swarm runtime.

pub mod consts;
pub mod graph;

pub use consts::*;
pub use graph::GraphBatch;
