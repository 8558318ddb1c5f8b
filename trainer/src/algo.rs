//! The algorithm seam: what a training algorithm gives the run loop
//! ([`crate::run`]), so that MAPPO and the baselines to come are peers.
//!
//! The run loop owns everything that is the same for every algorithm: the run
//! folder, `spec.json`, `metrics.jsonl` (one [`crate::run::MetricsLine`] per
//! iteration, common fields plus the algorithm's own [`AlgoStats`]), when to
//! checkpoint, evaluate and stop, resume and `--init-from`, progress output,
//! and the final table. An [`Algorithm`] owns what it learns with: its
//! networks and optimiser state, its collectors and buffers, one iteration of
//! collecting and learning, its checkpoint format and its greedy policy.
//!
//! Adding an algorithm: a module with a config (in [`crate::run::RunSpec`]),
//! a type implementing [`Algorithm`], an [`AlgoStats`] variant with its fixed
//! metric names, and a case in [`start`]; `trainer train --model` selects it.

use crate::mappo::{Mappo, MappoStats};
use crate::offpolicy::{OffPolicy, OffPolicyStats};
use crate::run::{RunOptions, RunSpec, TrainError};
use serde::{Deserialize, Serialize};
use std::path::Path;
use world_server::{EnvConfig, EpisodeMetrics, MetricsSummary};

/// Which algorithm a run trains with.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AlgorithmKind {
    /// (Recurrent) MAPPO: InforMARL with the GNN, or the RMAPPO baselines with flat observations.
    #[default]
    Mappo,
    /// MADDPG (MLP; [`crate::offpolicy`]).
    Maddpg,
    /// MATD3 (MLP).
    Matd3,
    /// QMIX (MLP; the authors' `mqmix`).
    Qmix,
    /// VDN (MLP; the authors' `mvdn`).
    Vdn,
    /// Recurrent MADDPG (GRU actors and critics over whole episodes).
    Rmaddpg,
    /// Recurrent MATD3.
    Rmatd3,
    /// Recurrent QMIX (the authors' `qmix`).
    Rqmix,
    /// Recurrent VDN (the authors' `vdn`).
    Rvdn,
}

/// The algorithm's own statistics of one iteration, flattened into its metrics
/// line (each variant's field names are fixed).
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
#[serde(untagged)]
pub enum AlgoStats {
    /// MAPPO's update statistics.
    Mappo(MappoStats),
    /// The off-policy baselines' statistics.
    OffPolicy(OffPolicyStats),
}

impl Default for AlgoStats {
    fn default() -> Self {
        AlgoStats::Mappo(MappoStats::default())
    }
}

impl AlgoStats {
    /// MAPPO's statistics, when these are MAPPO's.
    pub fn mappo(&self) -> Option<&MappoStats> {
        match self {
            AlgoStats::Mappo(s) => Some(s),
            AlgoStats::OffPolicy(_) => None,
        }
    }
}

/// What one iteration did, for the metrics line.
pub struct IterationReport {
    /// Agents per world in this iteration's rollout.
    pub agents: usize,
    /// Environment steps (world steps) collected in this iteration.
    pub env_steps: u64,
    /// Seconds spent collecting.
    pub rollout_s: f64,
    /// Seconds spent learning.
    pub update_s: f64,
    /// The episodes that ended during this iteration's collection.
    pub episodes: Vec<EpisodeMetrics>,
    /// The algorithm's own statistics.
    pub stats: AlgoStats,
}

/// A training algorithm, as the run loop drives it.
pub trait Algorithm {
    /// Short name, as in `trainer train --model`.
    fn name(&self) -> &'static str;

    /// Collects experience and learns from it once; `iteration` counts from 0.
    fn iterate(&mut self, iteration: u64) -> Result<IterationReport, TrainError>;

    /// Environment steps one iteration collects (the budget is counted in these).
    fn env_steps_per_iteration(&self) -> u64;

    /// Greedy evaluation of the current policy over `episodes` fresh episodes of `env`.
    fn evaluate(&self, env: &EnvConfig, episodes: usize, seed: u64, threads: usize) -> Result<MetricsSummary, String>;

    /// Writes the checkpoint of `iteration` into run folder `out`: everything a
    /// bit-for-bit resume needs.
    fn save(&self, out: &Path, iteration: u64, env_steps: u64) -> Result<(), TrainError>;

    /// Ends the run: stops collector processes and reports what the user should know.
    fn finish(&mut self) {}

    /// The MAPPO-family network, when this algorithm trains one (evaluation
    /// from Rust, tests).
    fn model(&self) -> Option<&crate::model::Model> {
        None
    }
}

/// A new, resumed or initialised algorithm for `spec`, and the iteration it starts at.
pub fn start(spec: &RunSpec, opts: &RunOptions) -> Result<(Box<dyn Algorithm>, u64), TrainError> {
    match spec.algorithm {
        AlgorithmKind::Mappo => {
            let (a, it) = Mappo::start(spec, opts)?;
            Ok((Box::new(a), it))
        }
        _ => {
            let (a, it) = OffPolicy::start(spec, opts)?;
            Ok((Box::new(a), it))
        }
    }
}
