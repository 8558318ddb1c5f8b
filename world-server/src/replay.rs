//! Replaying a recorded Target episode (`world-server/tests/fixtures/`):
//! an initial world and per-step actions in, per-step agent states, rewards,
//! cumulative collision counts and `reached` flags out.
//!
//! [`run`] steps in f64 with the worlds' physics kernels (what the binary
//! prints); [`run_f32`] steps the f32 training worlds ([`VecEnv`]).

use crate::config::{parse_json, read_text, ConfigError, EnvConfig, Task};
use crate::vec_env::{VecEnv, WorldInit};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// One agent of a replay input.
#[derive(Clone, Debug, Deserialize, Serialize)]
pub struct ReplayAgent {
    /// Position.
    pub pos: [f64; 2],
    /// Velocity.
    pub vel: [f64; 2],
    /// Its goal.
    pub goal: [f64; 2],
}

/// One obstacle of a replay input.
#[derive(Clone, Debug, Deserialize, Serialize)]
pub struct ReplayObstacle {
    /// Position.
    pub pos: [f64; 2],
}

/// A replay input file (`*.input.json`).
#[derive(Clone, Debug, Deserialize, Serialize)]
pub struct ReplayInput {
    /// Scenario; only `target` is defined for replays.
    pub scenario: Task,
    /// Agents `[N]`, N >= 1.
    pub agents: Vec<ReplayAgent>,
    /// Obstacles `[M]`.
    pub obstacles: Vec<ReplayObstacle>,
    /// Actions `[T][N]`, each in 0..5.
    pub actions: Vec<Vec<u8>>,
}

/// The state after one replayed step.
#[derive(Clone, Debug, Default, PartialEq, Deserialize, Serialize)]
pub struct ReplayStep {
    /// Agent positions `[N]`.
    pub pos: Vec<[f64; 2]>,
    /// Agent velocities `[N]`.
    pub vel: Vec<[f64; 2]>,
    /// Reward each agent received (the shared team reward) `[N]`.
    pub reward: Vec<f64>,
    /// Cumulative agent-agent overlaps per agent `[N]`.
    pub agent_collisions: Vec<u32>,
    /// Cumulative steps on an obstacle per agent `[N]`.
    pub obstacle_collisions: Vec<u32>,
    /// Whether each agent has reached its goal at some step so far `[N]`.
    pub reached: Vec<bool>,
}

/// A replay output (`*.expected.json` layout).
#[derive(Clone, Debug, Default, PartialEq, Deserialize, Serialize)]
pub struct ReplayOutput {
    /// One entry per action row.
    pub steps: Vec<ReplayStep>,
}

fn finite2(field: String, v: [f64; 2]) -> Result<[f32; 2], ConfigError> {
    let out = [v[0] as f32, v[1] as f32];
    if out.iter().all(|x| x.is_finite()) {
        Ok(out)
    } else {
        Err(ConfigError::new(field, format!("must be finite (in f32), got [{}, {}]", v[0], v[1])))
    }
}

impl ReplayInput {
    /// Parses and validates replay JSON text.
    pub fn from_json_str(text: &str) -> Result<Self, ConfigError> {
        let input: ReplayInput = parse_json(text)?;
        input.validate()?;
        Ok(input)
    }

    /// Reads, parses and validates a replay file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        Self::from_json_str(&read_text(path)?)
    }

    /// Checks counts, finiteness and action ranges; names the bad field.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.scenario != Task::Target {
            return Err(ConfigError::new(
                "scenario",
                format!("replay supports only `target`, got `{}`", self.scenario),
            ));
        }
        if self.agents.is_empty() {
            return Err(ConfigError::new("agents", "must contain at least 1 agent, got 0"));
        }
        self.world_init()?;
        let n = self.agents.len();
        for (t, row) in self.actions.iter().enumerate() {
            if row.len() != n {
                return Err(ConfigError::new(
                    format!("actions[{t}]"),
                    format!("expected {n} actions (one per agent), got {}", row.len()),
                ));
            }
            if let Some(i) = row.iter().position(|&a| a as usize >= shm_types::NUM_ACTIONS) {
                return Err(ConfigError::new(
                    format!("actions[{t}][{i}]"),
                    format!("action {} out of range 0..=4", row[i]),
                ));
            }
        }
        Ok(())
    }

    /// The initial world as `f32` state.
    pub fn world_init(&self) -> Result<WorldInit, ConfigError> {
        let mut init = WorldInit::default();
        for (i, a) in self.agents.iter().enumerate() {
            init.pos.push(finite2(format!("agents[{i}].pos"), a.pos)?);
            init.vel.push(finite2(format!("agents[{i}].vel"), a.vel)?);
            init.goals.push(finite2(format!("agents[{i}].goal"), a.goal)?);
        }
        for (o, ob) in self.obstacles.iter().enumerate() {
            init.obstacles.push(finite2(format!("obstacles[{o}].pos"), ob.pos)?);
        }
        Ok(init)
    }
}

/// Replays `input` in f64 with the same physics kernels as the worlds
/// ([`crate::physics`], generic over the float type) and records every
/// step. This is what `world-server replay` prints: over 25 steps of dense
/// contacts, f32 storage drifts from the authors' f64 environment by more
/// than the check's 1e-4 in a few percent of random episodes (see the
/// `reference_sim` test); f64 does not.
pub fn run(input: &ReplayInput) -> Result<ReplayOutput, ConfigError> {
    input.validate()?;
    let mut world = ExactWorld::new(input);
    let mut out = ReplayOutput::default();
    for actions in &input.actions {
        out.steps.push(world.step(actions));
    }
    Ok(out)
}

/// One Target world in f64, stepped as docs/REFERENCE.md says (pairs a < b over
/// agents then obstacles, contact forces from the start-of-step positions).
struct ExactWorld {
    p: Vec<[f64; 2]>,
    v: Vec<[f64; 2]>,
    goals: Vec<[f64; 2]>,
    obstacles: Vec<[f64; 2]>,
    agent_cols: Vec<u32>,
    obst_cols: Vec<u32>,
    reached: Vec<bool>,
}

impl ExactWorld {
    fn new(input: &ReplayInput) -> Self {
        let n = input.agents.len();
        ExactWorld {
            p: input.agents.iter().map(|a| a.pos).collect(),
            v: input.agents.iter().map(|a| a.vel).collect(),
            goals: input.agents.iter().map(|a| a.goal).collect(),
            obstacles: input.obstacles.iter().map(|o| o.pos).collect(),
            agent_cols: vec![0; n],
            obst_cols: vec![0; n],
            reached: vec![false; n],
        }
    }

    fn step(&mut self, actions: &[u8]) -> ReplayStep {
        use crate::physics::{contact_force, exact, integrate_one, ACTION_DIRS};
        let n = self.p.len();
        let ra = exact::AGENT_RADIUS;
        let (dmin_aa, dmin_ao) = (2.0 * ra, ra + exact::ENTITY_RADIUS);
        let mut f: Vec<[f64; 2]> = actions
            .iter()
            .map(|&a| {
                let u = ACTION_DIRS[a as usize];
                [exact::MASS * exact::ACCEL * u[0] as f64, exact::MASS * exact::ACCEL * u[1] as f64]
            })
            .collect();
        for a in 0..n {
            for b in a + 1..n {
                let (dx, dy) = (self.p[a][0] - self.p[b][0], self.p[a][1] - self.p[b][1]);
                let (fx, fy) = contact_force(dx, dy, (dx * dx + dy * dy).sqrt(), dmin_aa);
                f[a] = [f[a][0] + fx, f[a][1] + fy];
                f[b] = [f[b][0] - fx, f[b][1] - fy];
            }
            for o in &self.obstacles {
                let (dx, dy) = (self.p[a][0] - o[0], self.p[a][1] - o[1]);
                let (fx, fy) = contact_force(dx, dy, (dx * dx + dy * dy).sqrt(), dmin_ao);
                f[a] = [f[a][0] + fx, f[a][1] + fy];
            }
        }
        for ((p, v), &fi) in self.p.iter_mut().zip(self.v.iter_mut()).zip(&f) {
            integrate_one(p, v, fi);
        }
        let dist = |a: [f64; 2], b: [f64; 2]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
        let mut team = 0.0;
        for i in 0..n {
            let d = dist(self.p[i], self.goals[i]);
            let close = d < exact::GOAL_DIST;
            self.reached[i] |= close;
            let mut r = if close { exact::GOAL_REWARD } else { -d };
            for j in (0..n).filter(|&j| j != i) {
                if dist(self.p[i], self.p[j]) < dmin_aa {
                    self.agent_cols[i] += 1;
                    r -= exact::COLLISION_PENALTY;
                }
            }
            if self.obstacles.iter().any(|&o| dist(self.p[i], o) < dmin_ao) {
                self.obst_cols[i] += 1;
                r -= exact::COLLISION_PENALTY;
            }
            team += r;
        }
        ReplayStep {
            pos: self.p.clone(),
            vel: self.v.clone(),
            reward: vec![team; n],
            agent_collisions: self.agent_cols.clone(),
            obstacle_collisions: self.obst_cols.clone(),
            reached: self.reached.clone(),
        }
    }
}

/// Replays `input` in a one-world f32 [`VecEnv`] (the training worlds) and
/// records every step; used to check the worlds against recorded episodes.
pub fn run_f32(input: &ReplayInput) -> Result<ReplayOutput, ConfigError> {
    input.validate()?;
    let n = input.agents.len();
    let cfg =
        EnvConfig { episode_len: input.actions.len().max(1), ..EnvConfig::new(Task::Target, n, input.obstacles.len()) };
    let mut env = VecEnv::new(&cfg, 0, 0, 1)?;
    env.set_world(0, &input.world_init()?)?;
    let mut rewards = vec![0.0f32; n];
    let mut out = ReplayOutput::default();
    for actions in &input.actions {
        env.step(actions, &mut rewards);
        let v = env.world(0);
        out.steps.push(ReplayStep {
            pos: (0..n).map(|i| [v.pos_x[i] as f64, v.pos_y[i] as f64]).collect(),
            vel: (0..n).map(|i| [v.vel_x[i] as f64, v.vel_y[i] as f64]).collect(),
            reward: rewards.iter().map(|&r| r as f64).collect(),
            agent_collisions: env.agent_collisions(0).to_vec(),
            obstacle_collisions: env.obstacle_collisions(0).to_vec(),
            reached: env.first_reach(0).iter().map(|&s| s > 0).collect(),
        });
    }
    Ok(out)
}

/// Tolerances of the replay check (fixture README).
pub const POS_TOL: f64 = 1e-4;
/// Reward tolerance.
pub const REWARD_TOL: f64 = 1e-3;

/// Compares `got` with `expected`: positions and velocities within
/// [`POS_TOL`], rewards within [`REWARD_TOL`], counts and flags exactly.
/// Returns every mismatch (empty = match).
pub fn compare(got: &ReplayOutput, expected: &ReplayOutput) -> Vec<String> {
    let mut bad = Vec::new();
    if got.steps.len() != expected.steps.len() {
        bad.push(format!("step count {} vs expected {}", got.steps.len(), expected.steps.len()));
    }
    for (t, (g, e)) in got.steps.iter().zip(&expected.steps).enumerate() {
        let close2 = |name: &str, a: &[[f64; 2]], b: &[[f64; 2]], bad: &mut Vec<String>| {
            if a.len() != b.len() {
                bad.push(format!("step {t} {name}: {} entries vs {}", a.len(), b.len()));
            }
            for (i, (x, y)) in a.iter().zip(b).enumerate() {
                if (x[0] - y[0]).abs() > POS_TOL || (x[1] - y[1]).abs() > POS_TOL {
                    bad.push(format!("step {t} {name}[{i}]: {x:?} vs {y:?}"));
                }
            }
        };
        close2("pos", &g.pos, &e.pos, &mut bad);
        close2("vel", &g.vel, &e.vel, &mut bad);
        if g.reward.len() != e.reward.len() || g.reward.iter().zip(&e.reward).any(|(a, b)| (a - b).abs() > REWARD_TOL) {
            bad.push(format!("step {t} reward: {:?} vs {:?}", g.reward, e.reward));
        }
        if g.agent_collisions != e.agent_collisions {
            bad.push(format!("step {t} agent_collisions: {:?} vs {:?}", g.agent_collisions, e.agent_collisions));
        }
        if g.obstacle_collisions != e.obstacle_collisions {
            bad.push(format!(
                "step {t} obstacle_collisions: {:?} vs {:?}",
                g.obstacle_collisions, e.obstacle_collisions
            ));
        }
        if g.reached != e.reached {
            bad.push(format!("step {t} reached: {:?} vs {:?}", g.reached, e.reached));
        }
    }
    bad
}
