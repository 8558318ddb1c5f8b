//! The tasks, one [`Scenario`] per file: everything that differs between
//! them (in the manner of VMAS's scenario files: `make_world`, `reset`,
//! `reward`, `done`).
//!
//! | piece | trait method | who calls it |
//! | --- | --- | --- |
//! | agent radius | [`Scenario::agent_radius`] | spawn, contacts, [`crate::WorldView`] |
//! | landmarks per world | [`Scenario::landmarks`] | `VecEnv` sizes its landmark state `K * landmarks()` |
//! | goal entities and landmarks of a new episode | [`Scenario::reset`] | [`crate::spawn`], after the obstacles and agents |
//! | agent-to-goal matching | [`Scenario::assignment`] | `VecEnv` at the episode start and after every step |
//! | team reward of a step | [`Scenario::team_reward`] (with [`Scenario::collision_penalty`]) | `VecEnv::step`, once per world |
//! | T and success | [`Scenario::episode_metrics`] | `VecEnv::episode_metrics` |
//!
//! What every task shares is not here: the physics ([`crate::physics`],
//! [`crate::contacts`]), the obstacle and agent spawn ([`crate::spawn`]), the
//! observations and the graph (they read each agent's assigned goal), the
//! collision counts and the reach bookkeeping ([`crate::metrics::EpisodeProgress`]).
//!
//! A [`crate::Task`] (the name in configs and on the command line) maps to its
//! scenario with [`crate::Task::scenario`]. Scenarios are stateless; what a
//! run configures comes in through the arguments (spawn scale, collision
//! penalty, episode length). `VecEnv` calls them once per world, never per
//! agent, so the hot loop stays a loop over arrays.

pub mod coverage;
pub mod formation;
pub mod line;
pub mod target;

use crate::config::Task;
use crate::metrics::{EpisodeMetrics, EpisodeProgress};
use crate::seeding::WorldRng;
use crate::spawn::GoalSpawn;

/// How agents are matched to goal entities (the goal each agent observes and
/// is scored against).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Assignment {
    /// Agent i's goal is goal entity i for the whole episode.
    Own,
    /// A linear sum assignment of agents to goal entities by distance
    /// (crate `lsap`, the JV algorithm scipy uses), solved at the episode
    /// start and again after every step.
    EveryStep,
}

/// What one world's step produced, after the physics and the assignment:
/// the input of [`Scenario::team_reward`]. Slices are `[N]`, in agent order.
#[derive(Clone, Copy, Debug)]
pub struct StepOutcome<'a> {
    /// Distance of each agent to its assigned goal entity.
    pub dist: &'a [f32],
    /// Penalised agent-agent events of each agent this step: the number of other
    /// agents closer than the contact distance plus the config's collision margin
    /// (0 in the paper), each near miss weighted by [`crate::MarginShape::weight`].
    pub agent_penalty: &'a [f32],
    /// Whether each agent overlaps any obstacle this step, 1 or 0 (with a margin:
    /// the largest weight over the obstacles).
    pub obstacle_penalty: &'a [f32],
    /// Penalised events of the step: the sum over agents of both of the above.
    pub penalised: f32,
    /// Reward per collision event: the config's [`crate::EnvConfig::collision_penalty`],
    /// else the task's own [`Scenario::collision_penalty`].
    pub collision_penalty: f32,
    /// Reward per obstacle event: the config's [`crate::EnvConfig::obstacle_penalty`], else
    /// `collision_penalty`.
    pub obstacle_collision_penalty: f32,
}

impl StepOutcome<'_> {
    /// What agent `i` pays for its collision events this step. With one penalty for
    /// agents and obstacles this is the expression rewards always used (runs stay bit-identical).
    #[inline]
    pub fn penalty_of(&self, i: usize) -> f32 {
        let (cp, op) = (self.collision_penalty, self.obstacle_collision_penalty);
        let (pa, po) = (self.agent_penalty[i], self.obstacle_penalty[i]);
        if op == cp {
            cp * (pa + po)
        } else {
            cp * pa + op * po
        }
    }

    /// What all agents pay for their collision events this step (the same rule).
    pub fn total_penalty(&self) -> f32 {
        let (cp, op) = (self.collision_penalty, self.obstacle_collision_penalty);
        if op == cp {
            cp * self.penalised
        } else {
            cp * self.agent_penalty.iter().sum::<f32>() + op * self.obstacle_penalty.iter().sum::<f32>()
        }
    }
}

/// One task's rules. Implementations are unit structs in this module's files.
pub trait Scenario: std::fmt::Debug + Sync {
    /// Radius of the agents (contacts, spawn spacing, drawing).
    fn agent_radius(&self) -> f32;

    /// Landmarks per world: points that define the goal entities but are not
    /// graph entities (drawn by the renderer, in [`crate::WorldView::landmarks`]).
    fn landmarks(&self) -> usize;

    /// Places the goal entities (all N of them) and the landmarks of a new
    /// episode, drawing from `rng` after the obstacles and agents were placed.
    /// The draws must stay in the same order: a world's episodes are
    /// reproducible from (seed, world, episode) only.
    fn reset(&self, goals: &mut GoalSpawn<'_>, rng: &mut WorldRng);

    /// How agents are matched to goal entities.
    fn assignment(&self) -> Assignment;

    /// The task's penalty per collision event (used unless a config sets its own;
    /// 0 for tasks whose reward has no collision term).
    fn collision_penalty(&self) -> f32 {
        0.0
    }

    /// The team reward of a step (every agent receives it).
    fn team_reward(&self, step: &StepOutcome<'_>) -> f32;

    /// The metrics of the episode so far: reward and #col as every task
    /// counts them, T and success by this task's rule.
    fn episode_metrics(&self, ep: &EpisodeProgress<'_>) -> EpisodeMetrics;
}

impl Task {
    /// The rules of this task.
    pub fn scenario(self) -> &'static dyn Scenario {
        match self {
            Task::Target => &target::Target,
            Task::Coverage => &coverage::Coverage,
            Task::Formation => &formation::Formation,
            Task::Line => &line::Line,
        }
    }
}
