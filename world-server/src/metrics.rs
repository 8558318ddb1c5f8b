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

/// The paper's table row: means of [`EpisodeMetrics`] over episodes. The one
/// summary of episodes in the project (evaluation, training logs, the swarm's
/// report); one unit per field, S in percent.
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct MetricsSummary {
    /// Mean team return per episode.
    pub reward: f32,
    /// Mean fraction of the episode each agent took to first reach its goal (1 if never).
    #[serde(rename = "T")]
    pub t: f32,
    /// Mean collisions (#col) per episode.
    pub col: f32,
    /// Percent of episodes in which the task was completed (S%).
    #[serde(rename = "S")]
    pub s: f32,
    /// Episodes summarised.
    pub episodes: usize,
}

impl MetricsSummary {
    /// Means over a set of finished episodes (all zero when empty).
    pub fn from_episodes(eps: &[EpisodeMetrics]) -> Self {
        let n = eps.len().max(1) as f32;
        MetricsSummary {
            reward: eps.iter().map(|e| e.reward).sum::<f32>() / n,
            t: eps.iter().map(|e| e.t).sum::<f32>() / n,
            col: eps.iter().map(|e| e.col).sum::<f32>() / n,
            s: 100.0 * eps.iter().filter(|e| e.success).count() as f32 / n,
            episodes: eps.len(),
        }
    }

    /// Collisions per agent per episode (#col / N), as the paper's transfer table.
    pub fn col_per_agent(&self, agents: usize) -> f32 {
        self.col / agents.max(1) as f32
    }

    /// The header of [`MetricsSummary::row`].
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_summary_averages_each_field_and_gives_s_in_percent() {
        let e = |reward, t, col, success| EpisodeMetrics { reward, t, col, success };
        let m = MetricsSummary::from_episodes(&[e(10.0, 0.4, 2.0, true), e(20.0, 1.0, 4.0, false)]);
        assert_eq!((m.reward, m.t, m.col, m.s, m.episodes), (15.0, 0.7, 3.0, 50.0, 2));
        assert_eq!(m.col_per_agent(3), 1.0);
        assert_eq!(MetricsSummary::from_episodes(&[]), MetricsSummary::default());
        let j = serde_json::to_value(m).unwrap();
        assert_eq!(j["S"], 50.0);
        assert!((j["T"].as_f64().unwrap() - 0.7).abs() < 1e-6);
    }
}
