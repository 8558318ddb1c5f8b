//! Evaluation metrics of one episode (docs/REFERENCE.md "Evaluation metrics").
//!
//! - `reward`: team return, the sum over steps of the shared team reward
//!   (= the mean over agents of what each received).
//! - `t`: Target: mean over agents of (first step within 0.05 of its goal) /
//!   episode_len, 1 if never. Coverage, Formation, Line: first step at which
//!   every agent is within 0.05 of its assigned goal, / episode_len, 1 if never.
//! - `col`: sum over agents of (steps overlapping any obstacle) + (number of
//!   (step, other agent) overlaps); an agent-agent contact counts twice.
//! - `success`: Target: every agent reached its goal at some step;
//!   other tasks: every assigned distance was < 0.05 at the same step.

use serde::{Deserialize, Serialize};

/// Metrics of one episode (so far).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EpisodeMetrics {
    /// Team return (sum over steps of the shared reward).
    pub reward: f32,
    /// Time-to-goal fraction in `[0, 1]`, 1 when not reached.
    pub t: f32,
    /// Collision count #col.
    pub col: f32,
    /// Whether the task was completed.
    pub success: bool,
}

/// Means of metrics over episodes, with the success rate as a fraction.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MetricsSummary {
    /// Number of episodes.
    pub episodes: usize,
    /// Mean team return.
    pub reward: f32,
    /// Mean T.
    pub t: f32,
    /// Mean #col.
    pub col: f32,
    /// Fraction of successful episodes (S% / 100).
    pub success_rate: f32,
}

impl MetricsSummary {
    /// Averages `episodes` (all zero when empty).
    pub fn from_episodes(episodes: &[EpisodeMetrics]) -> Self {
        let k = episodes.len();
        if k == 0 {
            return Self::default();
        }
        let mean = |f: &dyn Fn(&EpisodeMetrics) -> f32| episodes.iter().map(f).sum::<f32>() / k as f32;
        MetricsSummary {
            episodes: k,
            reward: mean(&|e| e.reward),
            t: mean(&|e| e.t),
            col: mean(&|e| e.col),
            success_rate: mean(&|e| e.success as u8 as f32),
        }
    }
}
