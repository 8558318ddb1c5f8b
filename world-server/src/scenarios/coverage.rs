//! Coverage: N agents cover N goals, any agent may take any goal
//! (docs/REFERENCE.md "Coverage, Formation, Line").
//!
//! - Goals spawned as Target's: `0.8 s * U[-1,1]^2`, rejected when
//!   overlapping an obstacle or an earlier goal.
//! - Agents matched to goals by a linear sum assignment on distance,
//!   re-solved after every step.
//! - Team reward: minus the mean assigned distance, minus the collision
//!   penalty per collision event of the step (the events Target penalises),
//!   1 per event as in the multi-agent particle environment's spread task
//!   (Target's 5 outweighs the mean assigned distance, about 0.5, tenfold).
//!   The trainer trains Coverage without the penalty by default and reports
//!   this reward (trainer/README.md, "Coverage").
//! - T: first step at which every assigned distance is below 0.05, / episode
//!   length (1 if never); success: that happened.

use super::{Assignment, Scenario, StepOutcome};
use crate::metrics::{EpisodeMetrics, EpisodeProgress};
use crate::physics::AGENT_RADIUS;
use crate::seeding::WorldRng;
use crate::spawn::GoalSpawn;

/// Coverage's penalty per collision event.
pub const COVERAGE_COLLISION_PENALTY: f32 = 1.0;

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

    fn collision_penalty(&self) -> f32 {
        COVERAGE_COLLISION_PENALTY
    }

    fn team_reward(&self, s: &StepOutcome<'_>) -> f32 {
        let n = s.dist.len() as f32;
        -s.dist.iter().sum::<f32>() / n - s.total_penalty()
    }

    fn episode_metrics(&self, ep: &EpisodeProgress<'_>) -> EpisodeMetrics {
        ep.metrics(ep.completion_time(), ep.completed())
    }
}
