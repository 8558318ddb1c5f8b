//! Greedy evaluation: the paper's table columns over a number of episodes.

use crate::model::Model;
use crate::rollout::Collector;
use serde::{Deserialize, Serialize};
use world_server::{EnvConfig, EpisodeMetrics};

/// Offset between training and evaluation world seeds, so that evaluation
/// episodes are never training episodes.
pub const EVAL_SEED_OFFSET: u64 = 0x00E7_A100_0000;

/// The paper's table row (means over episodes).
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct EvalReport {
    /// Mean team return per episode.
    pub reward: f32,
    /// Mean fraction of the episode each agent took to first reach its goal (1 if never).
    #[serde(rename = "T")]
    pub t: f32,
    /// Mean collisions per episode (docs/REFERENCE.md's count).
    pub col: f32,
    /// Percent of episodes in which every agent reached its goal.
    #[serde(rename = "S")]
    pub s: f32,
    /// Episodes evaluated.
    pub episodes: usize,
}

impl EvalReport {
    /// Means over a set of finished episodes.
    pub fn from_episodes(eps: &[EpisodeMetrics]) -> Self {
        let n = eps.len().max(1) as f32;
        EvalReport {
            reward: eps.iter().map(|e| e.reward).sum::<f32>() / n,
            t: eps.iter().map(|e| e.t).sum::<f32>() / n,
            col: eps.iter().map(|e| e.col).sum::<f32>() / n,
            s: 100.0 * eps.iter().filter(|e| e.success).count() as f32 / n,
            episodes: eps.len(),
        }
    }

    /// The header of [`EvalReport::row`].
    pub fn header() -> String {
        format!("{:<22} {:>10} {:>6} {:>7} {:>6} {:>9}", "setting", "reward", "T", "#col", "S%", "episodes")
    }

    /// One line of the table.
    pub fn row(&self, label: &str) -> String {
        format!(
            "{:<22} {:>10.2} {:>6.2} {:>7.2} {:>6.1} {:>9}",
            label, self.reward, self.t, self.col, self.s, self.episodes
        )
    }
}

/// Runs `episodes` greedy episodes (one per world, in parallel) and reports their means.
pub fn evaluate(
    model: &Model,
    env: &EnvConfig,
    episodes: usize,
    seed: u64,
    threads: usize,
) -> Result<EvalReport, String> {
    let _flush = policy::fpmode::FlushGuard::new();
    let mut col = Collector::new(env, seed.wrapping_add(EVAL_SEED_OFFSET), episodes, model)?;
    let ro = col.collect(model, seed, env.episode_len, false, true, threads);
    Ok(EvalReport::from_episodes(&ro.episodes))
}
