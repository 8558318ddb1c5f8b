//! Formation (the EMP baseline's scenario, docs/REFERENCE.md "Coverage,
//! Formation, Line"): the agents form a regular N-gon around one landmark.
//!
//! - Landmark at `s * U[-0.5,0.5]^2`; goal entity k (a slot) at angle
//!   `2 pi k / N` on the circle of radius [`FORMATION_RADIUS`] around it.
//! - Agents matched to slots by a linear sum assignment, re-solved after
//!   every step.
//! - Team reward: `-mean(clip(assigned distance, 0, 2))`; no collision
//!   penalty (as EMP), collisions still count in #col.
//! - T: first step at which every assigned distance is below 0.05, / episode
//!   length (1 if never); success: that happened.

use super::{Assignment, Scenario, StepOutcome};
use crate::metrics::{EpisodeMetrics, EpisodeProgress};
use crate::physics::AGENT_RADIUS;
use crate::seeding::WorldRng;
use crate::spawn::{uniform2, GoalSpawn};

/// Radius of the polygon of slots around the landmark.
pub const FORMATION_RADIUS: f32 = 0.5;

/// The Formation task.
#[derive(Clone, Copy, Debug, Default)]
pub struct Formation;

/// `-mean(clip(d, 0, 2))` over the assigned distances (Formation and Line).
pub(crate) fn clipped_mean_distance_reward(s: &StepOutcome<'_>) -> f32 {
    let n = s.dist.len() as f32;
    -s.dist.iter().map(|d| d.clamp(0.0, 2.0)).sum::<f32>() / n
}

impl Scenario for Formation {
    fn agent_radius(&self) -> f32 {
        AGENT_RADIUS
    }

    fn landmarks(&self) -> usize {
        1
    }

    fn reset(&self, goals: &mut GoalSpawn<'_>, rng: &mut WorldRng) {
        let (cx, cy) = uniform2(rng, 0.5 * goals.scale);
        goals.landmarks[0] = [cx, cy];
        let n = goals.goal_x.len();
        for k in 0..n {
            let a = std::f32::consts::TAU * k as f32 / n as f32;
            goals.goal_x[k] = cx + FORMATION_RADIUS * a.cos();
            goals.goal_y[k] = cy + FORMATION_RADIUS * a.sin();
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
