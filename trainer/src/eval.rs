//! Greedy evaluation: the paper's table columns over a number of episodes.

use crate::model::Model;
use crate::rollout::Collector;
use world_server::{EnvConfig, MetricsSummary};

/// Offset between training and evaluation world seeds, so that evaluation
/// episodes are never training episodes.
pub const EVAL_SEED_OFFSET: u64 = 0x00E7_A100_0000;

/// Runs `episodes` greedy episodes (one per world, in parallel) and reports their means.
pub fn evaluate(
    model: &Model,
    env: &EnvConfig,
    episodes: usize,
    seed: u64,
    threads: usize,
) -> Result<MetricsSummary, String> {
    let _flush = policy::fpmode::FlushGuard::new();
    let mut col = Collector::new(env, seed.wrapping_add(EVAL_SEED_OFFSET), episodes, model)?;
    let ro = col.collect(model, seed, env.episode_len, false, true, threads);
    Ok(MetricsSummary::from_episodes(&ro.episodes))
}
