#![warn(missing_docs)]
//! The contract every part of the system shares.
//!
//! - [`consts`]: sizes and codes fixed by the task definition (observation
//!   width, entity types, actions) that the world, the network and the agent
//!   processes must agree on.
//! - [`graph`]: the batched agent-entity graph the world builds and the
//!   network consumes in-process (training, evaluation). It holds `Vec`s and
//!   never crosses a process boundary.
//! - [`edge`]: the edge rule of that graph (who senses whom, the edge
//!   features and distance), used by everyone who builds edges.
//! - [`payload`]: the fixed-layout `#[repr(C)]` payloads exchanged over
//!   iceoryx2 between world-server, agent-proc and trainer (the iceoryx2
//!   `ZeroCopySend` derive only with the `ipc` feature).
//! - [`payload_names`]: their service names under the run prefix `informarl/{run}/`.

pub mod consts;
pub mod edge;
pub mod graph;
pub mod payload;
pub mod payload_names;

pub use consts::*;
pub use graph::GraphBatch;
