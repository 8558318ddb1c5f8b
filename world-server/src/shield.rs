//! A one-step contact shield for greedy actions (Target): an agent's most
//! likely action, unless that action is predicted to bring it into contact
//! with something it senses, in which case its most likely action that is not.
//!
//! Decentralised: an agent applies it with what it senses (its own position,
//! velocity and goal; the positions and velocities of the agents and the
//! positions of the obstacles within its sensing radius), the actions the
//! sensed agents announce, and what it remembers of its own episode
//! ([`ShieldMemory`]), in process
//! ([`crate::VecEnv`] worlds, `trainer eval --shield`) and in its own process
//! (`agent-proc --shield`) alike, through this one function.
//!
//! The prediction is the world's own integrator ([`physics::integrate_one`])
//! without contact forces: the agent's next position under each of the five
//! actions, and every sensed agent's next position under the action it
//! announced for this step (its own greedy action before its shield: in a
//! swarm, one more message round, [`Surroundings::intents`]), or the no-op
//! where none is known.
//! The rules, for a candidate action that moves the agent closer to an entity
//! (a move away from it is always allowed, so an agent already in contact can leave):
//! - **agents:** forbidden when the predicted distance falls below the contact
//!   distance plus [`ShieldConfig::agent_margin`];
//!   - waived on the final approach: within [`ShieldConfig::goal_zone`] of its
//!     goal and not yet on it, a move that brings the agent closer to its goal is
//!     allowed (a goal may lie next to another agent's);
//!   - waived in crowds: farther than `goal_zone` from its goal, with more than
//!     [`ShieldConfig::crowd_count`] agents within [`ShieldConfig::crowd_radius`]
//!     (a one-step rule stalls agents that must pass through a crowd);
//!   - waived for the rest of the episode once the shield has changed the
//!     agent's action on [`ShieldConfig::patience`] steps (an agent held back
//!     that often is likely stuck behind others);
//! - **obstacles:** within `goal_zone` of its goal only, forbidden when the
//!   predicted distance falls below the contact distance (en route the policy's
//!   own avoidance is kept: forbidding contact there stalls agents behind obstacles).
//!
//! When every action is forbidden the agent takes the one that keeps the largest
//! predicted clearance to everything it senses. The defaults are the measured
//! choice of trainer/SCALING.md ("A contact shield").

use crate::physics::{self, ACCEL, ACTION_DIRS, GOAL_DIST, MASS};
use crate::WorldView;
use serde::{Deserialize, Serialize};
use shm_types::edge::{senses, squared_distance};
use shm_types::NUM_ACTIONS;

/// The shield's settings (see the module documentation for the rules).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ShieldConfig {
    /// Added to the agent-agent contact distance below which a closing move is
    /// forbidden (negative: a graze of that depth is tolerated).
    pub agent_margin: f32,
    /// Distance to the agent's own goal within which the obstacle rule and the
    /// final-approach waiver apply.
    pub goal_zone: f32,
    /// Radius of the crowd count.
    pub crowd_radius: f32,
    /// En route, the agent rule stands down with more than this many agents within `crowd_radius`.
    pub crowd_count: usize,
    /// The agent rule stands down for the rest of the episode once the shield has
    /// changed the agent's action on this many steps of it (0: never).
    pub patience: u32,
}

impl Default for ShieldConfig {
    fn default() -> Self {
        ShieldConfig { agent_margin: 0.0, goal_zone: 0.15, crowd_radius: 0.55, crowd_count: 3, patience: 4 }
    }
}

impl ShieldConfig {
    /// Checks the settings: finite, `goal_zone` and `crowd_radius` positive,
    /// `agent_margin` above minus the contact distance of two agents.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.goal_zone.is_finite() && self.goal_zone > 0.0) {
            return Err(format!("shield goal_zone must be positive, got {}", self.goal_zone));
        }
        if !(self.crowd_radius.is_finite() && self.crowd_radius > 0.0) {
            return Err(format!("shield crowd_radius must be positive, got {}", self.crowd_radius));
        }
        if !(self.agent_margin.is_finite() && self.agent_margin > -2.0 * physics::AGENT_RADIUS) {
            return Err(format!(
                "shield agent_margin must be finite and above -{}, got {}",
                2.0 * physics::AGENT_RADIUS,
                self.agent_margin
            ));
        }
        Ok(())
    }

    /// [`ShieldConfig::validate`], and that `env` is a Target world: the shield
    /// reads each agent's own goal and Target's radii.
    pub fn validate_for(&self, env: &crate::EnvConfig) -> Result<(), String> {
        if env.task != crate::Task::Target {
            return Err(format!(
                "the contact shield is for the target task (its own goals and radii), not {}",
                env.task.name()
            ));
        }
        self.validate()
    }
}

/// The settings' names in [`ShieldConfig`]'s text form (`name=value,...`).
pub const SHIELD_SETTINGS: [&str; 5] = ["agent_margin", "goal_zone", "crowd_radius", "crowd_count", "patience"];

impl std::str::FromStr for ShieldConfig {
    type Err = String;

    /// Settings as comma-separated `name=value` pairs over the defaults, e.g.
    /// `goal_zone=0.2,patience=6` (names: [`SHIELD_SETTINGS`]); validated
    /// ([`ShieldConfig::validate`]). An empty string is the defaults.
    fn from_str(text: &str) -> Result<Self, String> {
        let mut c = ShieldConfig::default();
        for pair in text.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let (name, value) = pair.split_once('=').ok_or_else(|| {
                format!("shield setting `{pair}`: expected name=value (names: {})", SHIELD_SETTINGS.join(", "))
            })?;
            let (name, value) = (name.trim(), value.trim());
            let bad = |what: &str| format!("shield setting {name}: `{value}` is not {what}");
            match name {
                "agent_margin" => c.agent_margin = value.parse().map_err(|_| bad("a number"))?,
                "goal_zone" => c.goal_zone = value.parse().map_err(|_| bad("a number"))?,
                "crowd_radius" => c.crowd_radius = value.parse().map_err(|_| bad("a number"))?,
                "crowd_count" => c.crowd_count = value.parse().map_err(|_| bad("a whole number"))?,
                "patience" => c.patience = value.parse().map_err(|_| bad("a whole number"))?,
                _ => return Err(format!("unknown shield setting `{name}` (names: {})", SHIELD_SETTINGS.join(", "))),
            }
        }
        c.validate()?;
        Ok(c)
    }
}

impl std::fmt::Display for ShieldConfig {
    /// The text form [`std::str::FromStr`] reads: every setting, in [`SHIELD_SETTINGS`] order.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "agent_margin={},goal_zone={},crowd_radius={},crowd_count={},patience={}",
            self.agent_margin, self.goal_zone, self.crowd_radius, self.crowd_count, self.patience
        )
    }
}

/// A moving body as sensed: position and velocity.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Body {
    /// Position.
    pub pos: [f32; 2],
    /// Velocity.
    pub vel: [f32; 2],
}

/// What one agent senses, for the shield.
#[derive(Clone, Copy, Debug)]
pub struct Surroundings<'a> {
    /// The agent itself.
    pub me: Body,
    /// Its own goal.
    pub goal: [f32; 2],
    /// The other agents it senses.
    pub agents: &'a [Body],
    /// The action each sensed agent announced for this step (`intents[k]` is
    /// `agents[k]`'s): its greedy action before its own shield. Empty, or `None`
    /// for one agent (its announcement did not arrive), or a value that is no
    /// action: predicted as the no-op.
    pub intents: &'a [Option<u8>],
    /// The obstacles it senses.
    pub obstacles: &'a [[f32; 2]],
    /// Agent radius.
    pub agent_radius: f32,
    /// Obstacle radius.
    pub obstacle_radius: f32,
}

fn dist(a: [f32; 2], b: [f32; 2]) -> f32 {
    ((a[0] - b[0]) * (a[0] - b[0]) + (a[1] - b[1]) * (a[1] - b[1])).sqrt()
}

/// The force of action `a` (`physics::ACTION_DIRS`).
fn force(a: usize) -> [f32; 2] {
    [ACTION_DIRS[a][0] * ACCEL * MASS, ACTION_DIRS[a][1] * ACCEL * MASS]
}

/// Next position of a body under the world's integrator with force `f` and no contact.
fn predict(b: Body, f: [f32; 2]) -> [f32; 2] {
    let (mut p, mut v) = (b.pos, b.vel);
    physics::integrate_one(&mut p, &mut v, f);
    p
}

/// What the shield remembers of one agent within an episode: on how many steps
/// it changed the agent's action ([`ShieldConfig::patience`]). One per agent and
/// world; [`ShieldMemory::default`] at every episode's start.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ShieldMemory {
    overridden: u32,
}

impl ShieldMemory {
    /// Steps of this episode on which the shield changed the agent's action.
    pub fn overridden(&self) -> u32 {
        self.overridden
    }
}

/// The action the shield lets the agent take: the most likely of `logits`
/// (`[NUM_ACTIONS]`; the first on ties, as `shm_types::argmax`) that
/// breaks no rule, else the one with the largest predicted clearance. `mem` is
/// the agent's memory of this episode, which the call updates.
pub fn shielded_action(cfg: &ShieldConfig, s: &Surroundings<'_>, logits: &[f32], mem: &mut ShieldMemory) -> usize {
    let (a, changed) = choose(cfg, s, logits, mem.overridden);
    mem.overridden = mem.overridden.saturating_add(u32::from(changed));
    a
}

/// [`shielded_action`] for an agent whose action the shield has changed on
/// `overridden` steps: the action, and whether it is not the most likely one.
fn choose(cfg: &ShieldConfig, s: &Surroundings<'_>, logits: &[f32], overridden: u32) -> (usize, bool) {
    debug_assert_eq!(logits.len(), NUM_ACTIONS);
    let mut order: [usize; NUM_ACTIONS] = std::array::from_fn(|a| a);
    // Stable: equal logits keep index order, so the first choice is the argmax.
    order.sort_by(|&a, &b| logits[b].partial_cmp(&logits[a]).unwrap_or(std::cmp::Ordering::Equal));
    let gd = dist(s.me.pos, s.goal);
    let near = gd < cfg.goal_zone;
    let on_goal = gd < GOAL_DIST;
    let r2 = cfg.crowd_radius * cfg.crowd_radius;
    let crowd = s.agents.iter().filter(|b| squared_distance(s.me.pos, b.pos) < r2).count();
    let patient = cfg.patience == 0 || overridden < cfg.patience;
    let agent_rule = patient && (near || crowd <= cfg.crowd_count);
    let d_agents = 2.0 * s.agent_radius;
    let d_obst = s.agent_radius + s.obstacle_radius;
    // Where each sensed agent will be: under its announced action, else (none, or
    // not an action) the no-op.
    let next = |k: usize| {
        let a = s.intents.get(k).copied().flatten().map_or(0, usize::from);
        predict(s.agents[k], force(if a < NUM_ACTIONS { a } else { 0 }))
    };
    let (mut best, mut best_clear) = (order[0], f32::NEG_INFINITY);
    for &a in &order {
        let q = predict(s.me, force(a));
        let approach = near && !on_goal && dist(q, s.goal) < gd;
        let mut ok = true;
        let mut clear = f32::INFINITY;
        for (k, b) in s.agents.iter().enumerate() {
            let (d0, d1) = (dist(s.me.pos, b.pos), dist(q, next(k)));
            clear = clear.min(d1 - d_agents);
            if agent_rule && !approach && d1 < d0 && d1 < d_agents + cfg.agent_margin {
                ok = false;
            }
        }
        for &o in s.obstacles {
            let (d0, d1) = (dist(s.me.pos, o), dist(q, o));
            clear = clear.min(d1 - d_obst);
            if near && d1 < d0 && d1 < d_obst {
                ok = false;
            }
        }
        if ok {
            return (a, a != order[0]);
        }
        if clear > best_clear {
            (best, best_clear) = (a, clear);
        }
    }
    (best, best != order[0])
}

/// Reusable buffers for [`shielded_action_in`] and [`shielded_actions`].
#[derive(Clone, Debug, Default)]
pub struct ShieldScratch {
    agents: Vec<Body>,
    intents: Vec<Option<u8>>,
    obstacles: Vec<[f32; 2]>,
    /// One world's greedy actions `[N]` ([`shielded_actions`]).
    greedy: Vec<u8>,
}

/// The shield's actions `out` `[W * N]` for every agent of every world of `env`,
/// from their logits `[W * N * NUM_ACTIONS]`: each agent predicts the agents it
/// senses under their greedy actions ([`shm_types::argmax`], as a swarm's agents
/// announce them) and remembers its episode in its entry of `memory` `[W * N]`,
/// which this call resets at its world's first step. What `trainer eval --shield`
/// (and Python's `VecEnv.shield`) takes.
pub fn shielded_actions(
    cfg: &ShieldConfig,
    env: &crate::VecEnv,
    logits: &[f32],
    memory: &mut [ShieldMemory],
    scratch: &mut ShieldScratch,
    out: &mut [u8],
) {
    let n = env.agents();
    debug_assert!(
        logits.len() == env.worlds() * n * NUM_ACTIONS && memory.len() == env.worlds() * n && out.len() == memory.len()
    );
    let mut greedy = std::mem::take(&mut scratch.greedy);
    for w in 0..env.worlds() {
        let rows = w * n..(w + 1) * n;
        if env.steps_done(w) == 0 {
            memory[rows.clone()].fill(ShieldMemory::default());
        }
        let world = &logits[w * n * NUM_ACTIONS..(w + 1) * n * NUM_ACTIONS];
        greedy.clear();
        greedy.extend(world.chunks_exact(NUM_ACTIONS).map(|z| shm_types::argmax(z) as u8));
        let view = env.world(w);
        for (i, r) in rows.enumerate() {
            let z = &world[i * NUM_ACTIONS..(i + 1) * NUM_ACTIONS];
            out[r] = shielded_action_in(cfg, &view, i, z, &greedy, &mut memory[r], scratch) as u8;
        }
    }
    scratch.greedy = greedy;
}

/// [`shielded_action`] for agent `i` of a world as [`crate::VecEnv::world`] shows it, with its memory `mem`:
/// the agents and obstacles within its sensing radius (the sensing rule of
/// `shm_types::edge::senses`, which is also what a swarm agent is handed), and
/// the sensed agents' entries of `intents` (`[N]`, every agent's greedy action
/// of this step, as a swarm's agents announce them).
pub fn shielded_action_in(
    cfg: &ShieldConfig,
    view: &WorldView<'_>,
    i: usize,
    logits: &[f32],
    intents: &[u8],
    mem: &mut ShieldMemory,
    scratch: &mut ShieldScratch,
) -> usize {
    let me = [view.pos_x[i], view.pos_y[i]];
    let rho = view.sensing_radius;
    scratch.agents.clear();
    scratch.intents.clear();
    scratch.obstacles.clear();
    for j in (0..view.pos_x.len()).filter(|&j| j != i) {
        let p = [view.pos_x[j], view.pos_y[j]];
        if senses(squared_distance(me, p), rho) {
            scratch.agents.push(Body { pos: p, vel: [view.vel_x[j], view.vel_y[j]] });
            scratch.intents.push(intents.get(j).copied());
        }
    }
    for (&x, &y) in view.obstacle_x.iter().zip(view.obstacle_y) {
        if senses(squared_distance(me, [x, y]), rho) {
            scratch.obstacles.push([x, y]);
        }
    }
    let s = Surroundings {
        me: Body { pos: me, vel: [view.vel_x[i], view.vel_y[i]] },
        goal: [view.goal_x[i], view.goal_y[i]],
        agents: &scratch.agents,
        intents: &scratch.intents,
        obstacles: &scratch.obstacles,
        agent_radius: view.agent_radius,
        obstacle_radius: view.entity_radius,
    };
    shielded_action(cfg, &s, logits, mem)
}

#[cfg(test)]
mod tests {
    use super::*;

    const R: f32 = physics::AGENT_RADIUS;

    fn at(pos: [f32; 2], goal: [f32; 2], agents: &[Body], obstacles: &[[f32; 2]], logits: &[f32]) -> usize {
        let s = Surroundings {
            me: Body { pos, vel: [0.0, 0.0] },
            goal,
            agents,
            intents: &[],
            obstacles,
            agent_radius: R,
            obstacle_radius: physics::ENTITY_RADIUS,
        };
        shielded_action(&ShieldConfig::default(), &s, logits, &mut ShieldMemory::default())
    }

    /// Logits preferring `a`, then `b`, then the rest.
    fn prefer(a: usize, b: usize) -> [f32; NUM_ACTIONS] {
        let mut z = [0.0; NUM_ACTIONS];
        z[a] = 2.0;
        z[b] = 1.0;
        z
    }

    #[test]
    fn free_space_keeps_the_greedy_action() {
        let z = [0.1, -0.3, 0.7, 0.2, 0.0];
        assert_eq!(at([0.0, 0.0], [0.8, 0.8], &[], &[], &z), 2);
        // Ties: the first, as argmax.
        assert_eq!(at([0.0, 0.0], [0.8, 0.8], &[], &[], &[0.5, 0.5, 0.5, 0.5, 0.5]), 0);
    }

    #[test]
    fn a_move_into_a_sensed_agent_is_replaced_by_the_next_likely_safe_one() {
        // A neighbour 0.13 to the right: +x (action 1) would close to 0.08, below the contact distance 0.1; +y is safe.
        let nbr = [Body { pos: [0.13, 0.0], vel: [0.0, 0.0] }];
        assert_eq!(at([0.0, 0.0], [0.8, 0.8], &nbr, &[], &prefer(1, 3)), 3);
        // Without the neighbour, +x stands.
        assert_eq!(at([0.0, 0.0], [0.8, 0.8], &[], &[], &prefer(1, 3)), 1);
        // A neighbour moving away is predicted where it will be: +x is safe again.
        let leaving = [Body { pos: [0.13, 0.0], vel: [1.0, 0.0] }];
        assert_eq!(at([0.0, 0.0], [0.8, 0.8], &leaving, &[], &prefer(1, 3)), 1);
    }

    #[test]
    fn a_neighbour_is_predicted_under_its_announced_action() {
        let with = |nbr: [f32; 2], intent: Option<u8>| {
            let agents = [Body { pos: nbr, vel: [0.0, 0.0] }];
            let intents = [intent];
            let s = Surroundings {
                me: Body { pos: [0.0, 0.0], vel: [0.0, 0.0] },
                goal: [0.8, 0.8],
                agents: &agents,
                intents: &intents,
                obstacles: &[],
                agent_radius: R,
                obstacle_radius: physics::ENTITY_RADIUS,
            };
            shielded_action(&ShieldConfig::default(), &s, &prefer(1, 3), &mut ShieldMemory::default())
        };
        // 0.18 to the right: if it stays, +x ends 0.13 apart (allowed); if it moves
        // towards the agent (-x, action 2) they end 0.08 apart: forbidden.
        assert_eq!(with([0.18, 0.0], None), 1);
        assert_eq!(with([0.18, 0.0], Some(0)), 1);
        assert_eq!(with([0.18, 0.0], Some(2)), 3);
        // 0.13 to the right: staying, +x ends 0.08 apart (forbidden); moving away
        // (+x, action 1), 0.13: allowed.
        assert_eq!(with([0.13, 0.0], None), 3);
        assert_eq!(with([0.13, 0.0], Some(1)), 1);
    }

    #[test]
    fn moving_away_is_allowed_even_in_contact() {
        // Already overlapping the neighbour at +x: -x moves away and stands.
        let nbr = [Body { pos: [0.08, 0.0], vel: [0.0, 0.0] }];
        assert_eq!(at([0.0, 0.0], [-0.8, 0.0], &nbr, &[], &prefer(2, 0)), 2);
    }

    #[test]
    fn the_final_approach_to_the_goal_is_waived_but_not_drifting_on_it() {
        // 0.1 from the goal (inside the zone), a neighbour parked just past it:
        // the move towards the goal is allowed although it closes in on the neighbour.
        let nbr = [Body { pos: [0.13, 0.0], vel: [0.0, 0.0] }];
        assert_eq!(at([0.0, 0.0], [0.1, 0.0], &nbr, &[], &prefer(1, 3)), 1);
        // On the goal already (0.04 away), the same move is forbidden.
        assert_eq!(at([0.0, 0.0], [0.04, 0.0], &nbr, &[], &prefer(1, 3)), 3);
    }

    #[test]
    fn obstacles_count_near_the_goal_only() {
        let obst = [[0.13, 0.0]];
        // Near the goal: +x into the obstacle is forbidden.
        assert_eq!(at([0.0, 0.0], [0.0, 0.1], &[], &obst, &prefer(1, 3)), 3);
        // En route, the policy keeps its own avoidance.
        assert_eq!(at([0.0, 0.0], [0.8, 0.8], &[], &obst, &prefer(1, 3)), 1);
    }

    #[test]
    fn the_agent_rule_stands_down_in_a_crowd_en_route() {
        let cfg = ShieldConfig::default();
        // The one in the way, then others behind, all within the crowd radius.
        let mut crowd = vec![Body { pos: [0.13, 0.0], vel: [0.0, 0.0] }];
        for k in 0..cfg.crowd_count {
            let y = -0.3 + 0.1 * k as f32;
            crowd.push(Body { pos: [-0.3, y], vel: [0.0, 0.0] });
            assert!(0.09 + y * y < cfg.crowd_radius * cfg.crowd_radius);
        }
        // crowd_count + 1 agents within the radius: the rule stands down en route.
        assert_eq!(at([0.0, 0.0], [0.8, 0.8], &crowd, &[], &prefer(1, 3)), 1);
        // One fewer: it applies.
        assert_eq!(at([0.0, 0.0], [0.8, 0.8], &crowd[..cfg.crowd_count], &[], &prefer(1, 3)), 3);
        // Near the goal it applies in a crowd too (but for the final approach).
        assert_eq!(at([0.0, 0.0], [0.0, -0.1], &crowd, &[], &prefer(1, 3)), 3);
    }

    #[test]
    fn the_agent_rule_stands_down_after_patience_overridden_steps() {
        let cfg = ShieldConfig::default();
        let nbr = [Body { pos: [0.13, 0.0], vel: [0.0, 0.0] }];
        let obst = [[0.0, 0.13]];
        let s = |obstacles| Surroundings {
            me: Body { pos: [0.0, 0.0], vel: [0.0, 0.0] },
            goal: [0.8, 0.8],
            agents: &nbr,
            intents: &[],
            obstacles,
            agent_radius: R,
            obstacle_radius: physics::ENTITY_RADIUS,
        };
        let mut mem = ShieldMemory::default();
        // A step the shield does not change does not count.
        assert_eq!(shielded_action(&cfg, &s(&[]), &prefer(3, 1), &mut mem), 3);
        assert_eq!(mem.overridden(), 0);
        // Held back from +x `patience` times, then let through.
        for k in 1..=cfg.patience {
            assert_eq!(shielded_action(&cfg, &s(&[]), &prefer(1, 3), &mut mem), 3);
            assert_eq!(mem.overridden(), k);
        }
        assert_eq!(shielded_action(&cfg, &s(&[]), &prefer(1, 3), &mut mem), 1);
        // The obstacle rule stays: near the goal, +y into the obstacle is still refused.
        let near = Surroundings { goal: [0.0, 0.1], ..s(&obst) };
        assert_eq!(shielded_action(&cfg, &near, &prefer(3, 1), &mut mem), 1);
        // patience 0: never stands down.
        let never = ShieldConfig { patience: 0, ..cfg };
        let mut mem = ShieldMemory::default();
        for _ in 0..10 {
            assert_eq!(shielded_action(&never, &s(&[]), &prefer(1, 3), &mut mem), 3);
        }
    }

    #[test]
    fn boxed_in_takes_the_largest_clearance() {
        // On its goal (where the crowd rule does not stand the agent rule down),
        // four neighbours 0.14 away closing in at speed 1 from all sides: every action
        // ends closer than 0.1 to one of them; the no-op keeps the most room.
        let nbr: Vec<Body> = [
            ([0.14, 0.0], [-1.0, 0.0]),
            ([-0.14, 0.0], [1.0, 0.0]),
            ([0.0, 0.14], [0.0, -1.0]),
            ([0.0, -0.14], [0.0, 1.0]),
        ]
        .iter()
        .map(|&(pos, vel)| Body { pos, vel })
        .collect();
        assert_eq!(at([0.0, 0.0], [0.01, 0.0], &nbr, &[], &prefer(1, 3)), 0);
    }

    #[test]
    fn the_prediction_is_the_worlds_step_without_contacts() {
        // Action +y from a moving start: the world's integrator, damping and all.
        let b = Body { pos: [0.1, -0.2], vel: [0.4, 0.3] };
        let q = predict(b, [0.0, ACCEL * MASS]);
        let v = [0.4 * (1.0 - physics::DAMPING), 0.3 * (1.0 - physics::DAMPING) + ACCEL * physics::DT];
        assert!((q[0] - (0.1 + v[0] * physics::DT)).abs() < 1e-6 && (q[1] - (-0.2 + v[1] * physics::DT)).abs() < 1e-6);
    }

    #[test]
    fn bad_settings_are_refused() {
        assert!(ShieldConfig::default().validate().is_ok());
        for bad in [
            ShieldConfig { goal_zone: 0.0, ..Default::default() },
            ShieldConfig { crowd_radius: f32::NAN, ..Default::default() },
            ShieldConfig { agent_margin: -0.2, ..Default::default() },
        ] {
            assert!(bad.validate().is_err(), "{bad:?}");
        }
    }

    #[test]
    fn settings_read_from_text_over_the_defaults_and_print_back() {
        let d = ShieldConfig::default();
        assert_eq!("".parse::<ShieldConfig>().unwrap(), d);
        let c: ShieldConfig = " goal_zone = 0.2, patience=6 ,".parse().unwrap();
        assert_eq!(c, ShieldConfig { goal_zone: 0.2, patience: 6, ..d });
        let all = ShieldConfig { agent_margin: 0.01, goal_zone: 0.3, crowd_radius: 0.5, crowd_count: 2, patience: 0 };
        assert_eq!(all.to_string().parse::<ShieldConfig>().unwrap(), all);
        for (text, says) in [
            ("goal_zone", "expected name=value"),
            ("zone=0.2", "unknown shield setting `zone`"),
            ("patience=-1", "not a whole number"),
            ("crowd_radius=wide", "not a number"),
            ("goal_zone=0", "goal_zone must be positive"),
        ] {
            let e = text.parse::<ShieldConfig>().unwrap_err();
            assert!(e.contains(says), "{text}: {e}");
        }
    }
}
