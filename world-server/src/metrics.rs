//! Evaluation metrics (docs/REFERENCE.md "Metrics"): [`EpisodeMetrics`] of
//! one episode, [`MetricsSummary`] the paper's table row over episodes (the
//! one summary type of the project: evaluation, training logs, the swarm's
//! report).
//!
//! Every task counts two of them the same way:
//! - `reward`: team return, the sum over steps of the shared team reward
//!   (= the mean over agents of what each received);
//! - `col`: sum over agents of (steps overlapping any obstacle) + (number of
//!   (step, other agent) overlaps); an agent-agent contact counts twice.
//!
//! `t` (T) and `success` follow the task's rule, in its scenario file
//! ([`crate::scenarios`]), from the bookkeeping in [`EpisodeProgress`]: Target
//! takes each agent's first reach of its own goal, the assignment tasks the
//! first step at which every agent was at its assigned goal at once.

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

/// What a world recorded of its episode so far: the input of a task's
/// [`crate::scenarios::Scenario::episode_metrics`].
#[derive(Clone, Copy, Debug)]
pub struct EpisodeProgress<'a> {
    /// Team return so far.
    pub reward: f32,
    /// Collisions so far (#col).
    pub col: u32,
    /// Per agent: the first step (1-based) at which it was within [`GOAL_DIST`](crate::physics::GOAL_DIST)
    /// of its assigned goal, 0 if not yet `[N]`.
    pub first_reach: &'a [u32],
    /// The first step (1-based) at which every agent was within [`GOAL_DIST`](crate::physics::GOAL_DIST)
    /// of its assigned goal at once, 0 if not yet.
    pub complete: u32,
    /// Steps per episode.
    pub episode_len: usize,
}

impl EpisodeProgress<'_> {
    /// `step / episode_len` (at most 1), or 1 for step 0 (never).
    pub fn time_fraction(&self, step: u32) -> f32 {
        if step == 0 {
            1.0
        } else {
            (step as f32 / self.episode_len as f32).min(1.0)
        }
    }

    /// Mean over agents of the time fraction of each one's first reach (Target's T).
    pub fn mean_reach_time(&self) -> f32 {
        self.first_reach.iter().map(|&s| self.time_fraction(s)).sum::<f32>() / self.first_reach.len() as f32
    }

    /// Whether every agent reached its goal at some step (Target's success).
    pub fn all_reached(&self) -> bool {
        self.first_reach.iter().all(|&s| s > 0)
    }

    /// The time fraction of the first step with every agent at its goal (the assignment tasks' T).
    pub fn completion_time(&self) -> f32 {
        self.time_fraction(self.complete)
    }

    /// Whether every agent was at its goal at the same step (the assignment tasks' success).
    pub fn completed(&self) -> bool {
        self.complete > 0
    }

    /// The episode's metrics with T `t` and `success` by the task's rule.
    pub fn metrics(&self, t: f32, success: bool) -> EpisodeMetrics {
        EpisodeMetrics { reward: self.reward, t, col: self.col as f32, success }
    }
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
    fn per_agent_reach_and_completion_at_once_are_different_rules() {
        // Agent 0 reached at step 5, agent 1 at step 10, never both at once.
        let ep = EpisodeProgress { reward: -3.0, col: 2, first_reach: &[5, 10], complete: 0, episode_len: 25 };
        assert_eq!((ep.mean_reach_time(), ep.all_reached()), ((0.2 + 0.4) / 2.0, true));
        assert_eq!((ep.completion_time(), ep.completed()), (1.0, false));
        let one_missing = EpisodeProgress { first_reach: &[5, 0], complete: 0, ..ep };
        assert_eq!((one_missing.mean_reach_time(), one_missing.all_reached()), ((0.2 + 1.0) / 2.0, false));
        let at_once = EpisodeProgress { complete: 30, ..ep };
        assert_eq!((at_once.completion_time(), at_once.completed()), (1.0, true), "past the episode length: 1");
        let m = ep.metrics(0.5, true);
        assert_eq!(m, EpisodeMetrics { reward: -3.0, t: 0.5, col: 2.0, success: true });
    }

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
