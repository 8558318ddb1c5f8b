//! Line (the EMP baseline's scenario, docs/REFERENCE.md "Coverage,
//! Formation, Line"): the agents spread evenly on the segment between two
//! landmarks.
//!
//! - Agents of radius [`AGENT_RADIUS`] (0.03, smaller than in the other tasks).
//! - Landmark 0 at `s * U[-0.25,0.25]^2`, landmark 1 at distance
//!   [`LINE_LENGTH`] in a uniformly random direction; goal entity k (a slot)
//!   at fraction `k / (N - 1)` from one to the other (N = 1: the midpoint).
//! - Assignment, reward, T and success as Formation's.

use super::formation::clipped_mean_distance_reward;
use super::{Assignment, Scenario, StepOutcome};
use crate::metrics::{EpisodeMetrics, EpisodeProgress};
use crate::seeding::WorldRng;
use crate::spawn::{uniform2, GoalSpawn};
use rand::Rng;

/// Radius of the agents in Line (EMP's Line scenario).
pub const AGENT_RADIUS: f32 = 0.03;
/// Distance between the two landmarks.
pub const LINE_LENGTH: f32 = 1.25;

/// The Line task.
#[derive(Clone, Copy, Debug, Default)]
pub struct Line;

impl Scenario for Line {
    fn agent_radius(&self) -> f32 {
        AGENT_RADIUS
    }

    fn landmarks(&self) -> usize {
        2
    }

    fn reset(&self, goals: &mut GoalSpawn<'_>, rng: &mut WorldRng) {
        let (x0, y0) = uniform2(rng, 0.25 * goals.scale);
        let a = rng.random_range(0.0f32..std::f32::consts::TAU);
        let (x1, y1) = (x0 + LINE_LENGTH * a.cos(), y0 + LINE_LENGTH * a.sin());
        goals.landmarks[0] = [x0, y0];
        goals.landmarks[1] = [x1, y1];
        let n = goals.goal_x.len();
        for k in 0..n {
            let f = if n == 1 { 0.5 } else { k as f32 / (n - 1) as f32 };
            goals.goal_x[k] = x0 + f * (x1 - x0);
            goals.goal_y[k] = y0 + f * (y1 - y0);
        }
    }

    fn assignment(&self) -> Assignment {
        Assignment::EveryStep
    }

    fn team_reward(&self, s: &StepOutcome<'_>) -> f32 {
        clipped_mean_distance_reward(s)
    }

    fn episode_metrics(&self, ep: &EpisodeProgress<'_>) -> EpisodeMetrics {
        ep.metrics(ep.completion_time(), ep.completed())
    }
}
