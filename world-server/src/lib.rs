//! The simulated world of InforMARL: K parallel 2D multi-agent particle
//! worlds with the authors' physics, the four tasks, observations, the
//! paper's agent-entity graph, metrics, replay and rendering.
//!
//! Modules:
//! - [`config`]: [`EnvConfig`], [`Task`], [`ConfigError`].
//! - [`physics`]: constants, soft contacts, integration (docs/REFERENCE.md).
//! - [`vec_env`]: [`VecEnv`], the K worlds (struct of arrays), step and reset.
//! - [`scenarios`]: the tasks, one [`scenarios::Scenario`] per file (spawn of
//!   goals and landmarks, assignment, reward, T and success).
//! - [`spawn`]: episode starts (obstacles, agents, then the task's goals).
//!   [`contacts`]: the per-step contact pass.
//! - [`graph_build`]: the agent-entity graph into `shm_types::GraphBatch`.
//! - [`obs`]: local / global / neighbourhood observations.
//! - [`shield`]: the one-step contact shield for greedy actions (Target), from
//!   what an agent senses; the same function in process and in an agent process.
//! - [`metrics`]: [`EpisodeMetrics`], [`MetricsSummary`]. [`seeding`]: per-(seed, world, episode) streams.
//! - [`grid`]: the spatial grid. [`replay`]: replaying recorded episodes.
//! - [`render`]: GIF rendering of frames. [`bench`](mod@bench): throughput measurement.

#![warn(missing_docs)]

pub mod bench;
pub mod config;
pub mod contacts;
pub mod graph_build;
pub mod grid;
pub mod metrics;
pub mod obs;
pub mod physics;
pub mod render;
pub mod replay;
pub mod scenarios;
pub mod seeding;
pub mod shield;
pub mod spawn;
pub mod vec_env;

pub use config::{parse_obstacles, ConfigError, EnvConfig, MarginShape, Task, MAX_COLLISION_MARGIN};
pub use metrics::{EpisodeMetrics, MetricsSummary};
pub use vec_env::{ObsMode, VecEnv, WorldInit, WorldView};

/// `VecEnv` must be `Send`: the trainer runs one per thread.
const _: fn() = || {
    fn assert_send<T: Send>() {}
    assert_send::<VecEnv>();
};
