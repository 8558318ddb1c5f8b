//! Target, the paper's main task (docs/REFERENCE.md "Target"): each agent
//! goes to its own goal.
//!
//! - Goals at `0.8 s * U[-1,1]^2`, rejected when overlapping an obstacle or an
//!   earlier goal (after the obstacles and agents, [`crate::spawn`]).
//! - Goal i belongs to agent i for the whole episode.
//! - Reward of agent i: `+5` within 0.05 of its goal, else minus the distance
//!   to it; minus the collision penalty (5) per other agent closer than the
//!   contact distance and once when overlapping any obstacle. The team reward
//!   is the sum over agents.
//! - T: mean over agents of (first step within 0.05 of its goal) / episode
//!   length, 1 if never; success: every agent reached its goal at some step.

use super::{Assignment, Scenario, StepOutcome};
use crate::metrics::{EpisodeMetrics, EpisodeProgress};
use crate::physics::{AGENT_RADIUS, GOAL_DIST};
use crate::seeding::WorldRng;
use crate::spawn::GoalSpawn;

/// Reward of an agent within [`GOAL_DIST`] of its goal.
pub const GOAL_REWARD: f32 = 5.0;

/// The Target task.
#[derive(Clone, Copy, Debug, Default)]
pub struct Target;

impl Scenario for Target {
    fn agent_radius(&self) -> f32 {
        AGENT_RADIUS
    }

    fn landmarks(&self) -> usize {
        0
    }

    fn reset(&self, goals: &mut GoalSpawn<'_>, rng: &mut WorldRng) {
        goals.place_apart(rng, 0.8 * goals.scale);
    }

    fn assignment(&self) -> Assignment {
        Assignment::Own
    }

    fn collision_penalty(&self) -> f32 {
        crate::physics::COLLISION_PENALTY
    }

    fn team_reward(&self, s: &StepOutcome<'_>) -> f32 {
        let mut team = 0.0f32;
        for (i, &d) in s.dist.iter().enumerate() {
            team += if d < GOAL_DIST { GOAL_REWARD } else { -d } - s.penalty_of(i);
        }
        team
    }

    fn episode_metrics(&self, ep: &EpisodeProgress<'_>) -> EpisodeMetrics {
        ep.metrics(ep.mean_reach_time(), ep.all_reached())
    }
}
