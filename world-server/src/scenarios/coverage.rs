//! Coverage: N agents cover N goals, any agent may take any goal
//! (docs/REFERENCE.md "Coverage, Formation, Line").
//!
//! - Goals spawned as Target's: `0.8 s * U[-1,1]^2`, rejected when
//!   overlapping an obstacle or an earlier goal.
//! - Agents matched to goals by a linear sum assignment on distance,
//!   re-solved after every step.
//! - Team reward: minus the mean assigned distance, minus the collision
//!   penalty per collision event of the step (the events Target penalises).
//! - T: first step at which every assigned distance is below 0.05, / episode
//!   length (1 if never); success: that happened.

use super::{Assignment, Scenario, StepOutcome};
use crate::metrics::{EpisodeMetrics, EpisodeProgress};
use crate::physics::AGENT_RADIUS;
use crate::seeding::WorldRng;
use crate::spawn::GoalSpawn;

/// The Coverage task.
#[derive(Clone, Copy, Debug, Default)]
pub struct Coverage;

impl Scenario for Coverage {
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
        Assignment::EveryStep
    }

    fn team_reward(&self, s: &StepOutcome<'_>) -> f32 {
        let n = s.dist.len() as f32;
        -s.dist.iter().sum::<f32>() / n - s.collision_penalty * s.collisions as f32
    }

    fn episode_metrics(&self, ep: &EpisodeProgress<'_>) -> EpisodeMetrics {
        ep.metrics(ep.completion_time(), ep.completed())
    }
}
