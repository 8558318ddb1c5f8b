//! The agent process of the swarm runtime: [`brain::PolicyBrain`], the
//! InforMARL actor evaluated decentralised (`policy::decentral`) as a
//! `swarm::AgentBrain`. The binary `agent-proc` serves one agent index with it.

#![warn(missing_docs)]

pub mod brain;

pub use brain::{PolicyBrain, Weights};
