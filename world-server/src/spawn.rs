//! Episode starts: where entities are placed (docs/REFERENCE.md).
//!
//! Every task places obstacles first at `0.8 s * U[-1,1]^2` (they may overlap
//! each other) and agents at `s * U[-1,1]^2`, rejecting an agent that
//! overlaps an obstacle or an earlier agent (`s` = `spawn_scale`, 1 in the
//! paper). Then the task's [`Scenario::reset`] places the goal entities and
//! landmarks through a [`GoalSpawn`] (the tasks' own files say where).
//!
//! Rejection sampling gives up after [`MAX_TRIES`] draws for one entity and
//! keeps the last draw (counted in `VecEnv::spawn_overlaps`): the authors'
//! loop would never end in very crowded configs.

use crate::config::EnvConfig;
use crate::grid::Bins;
use crate::physics::ENTITY_RADIUS;
use crate::scenarios::Scenario;
use crate::seeding::WorldRng;
use crate::vec_env::State;
use rand::Rng;

/// Draws per entity before rejection sampling accepts an overlapping spot.
pub const MAX_TRIES: usize = 1000;

/// A point uniform in `half * [-1, 1]^2` (x drawn first, then y).
#[inline]
pub fn uniform2(rng: &mut WorldRng, half: f32) -> (f32, f32) {
    let x = rng.random_range(-1.0f32..1.0) * half;
    let y = rng.random_range(-1.0f32..1.0) * half;
    (x, y)
}

#[inline]
fn overlaps(x: f32, y: f32, xs: &[f32], ys: &[f32], dmin: f32) -> bool {
    let d2 = dmin * dmin;
    xs.iter().zip(ys).any(|(&a, &b)| (a - x) * (a - x) + (b - y) * (b - y) < d2)
}

/// Worlds with more than this many agents plus obstacles check overlaps
/// through [`Bins`] instead of against every placed entity.
pub const BRUTE_FORCE_ENTITIES: usize = 24;

/// Rejection-samples a point with `draw` until `bad` is false or `MAX_TRIES`
/// draws were made; returns the point and whether it had to be accepted bad.
#[inline]
fn sample(rng: &mut WorldRng, half: f32, bad: impl Fn(f32, f32) -> bool) -> (f32, f32, bool) {
    let mut tries = 0;
    loop {
        let (x, y) = uniform2(rng, half);
        tries += 1;
        if !bad(x, y) {
            return (x, y, false);
        }
        if tries >= MAX_TRIES {
            return (x, y, true);
        }
    }
}

/// Where a [`Scenario::reset`] puts one world's goal entities and landmarks,
/// after the obstacles and agents of the episode were placed.
pub struct GoalSpawn<'a> {
    /// Spawn box scale `s` ([`EnvConfig::spawn_scale`]).
    pub scale: f32,
    /// The goal entities' x coordinates `[N]`, to be set.
    pub goal_x: &'a mut [f32],
    /// The goal entities' y coordinates `[N]`, to be set.
    pub goal_y: &'a mut [f32],
    /// The world's landmarks `[Scenario::landmarks()]`, to be set.
    pub landmarks: &'a mut [[f32; 2]],
    obstacle_x: &'a [f32],
    obstacle_y: &'a [f32],
    obstacle_bins: &'a Bins,
    goal_bins: &'a mut Bins,
    use_bins: bool,
    overlaps: u32,
}

impl GoalSpawn<'_> {
    /// Places every goal entity by rejection sampling at `half * U[-1,1]^2`,
    /// rejecting a draw that overlaps an obstacle or an earlier goal (Target's
    /// and Coverage's goals, with `half = 0.8 s`).
    pub fn place_apart(&mut self, rng: &mut WorldRng, half: f32) {
        let d_gg = 2.0 * ENTITY_RADIUS;
        let (ox, oy, bo, use_bins) = (self.obstacle_x, self.obstacle_y, self.obstacle_bins, self.use_bins);
        for k in 0..self.goal_x.len() {
            let (x, y, forced) = {
                let (tx, ty) = (&self.goal_x[..k], &self.goal_y[..k]);
                let bg = &*self.goal_bins;
                sample(rng, half, |x, y| {
                    if use_bins {
                        bo.any_within(x, y, d_gg) || bg.any_within(x, y, d_gg)
                    } else {
                        overlaps(x, y, ox, oy, d_gg) || overlaps(x, y, tx, ty, d_gg)
                    }
                })
            };
            self.overlaps += forced as u32;
            if use_bins {
                self.goal_bins.insert(x, y);
            }
            self.goal_x[k] = x;
            self.goal_y[k] = y;
        }
    }
}

/// Places all entities of world `w` for a new episode; velocities zero.
/// Returns how many entities were accepted overlapping after `MAX_TRIES`.
/// `bins` (obstacles, agents, goals) is scratch memory.
#[allow(clippy::too_many_arguments)]
pub(crate) fn spawn_world(
    st: &mut State,
    bins: &mut [Bins; 3],
    cfg: &EnvConfig,
    scenario: &dyn Scenario,
    w: usize,
    n: usize,
    m_max: usize,
    rng: &mut WorldRng,
) -> u32 {
    let ra = scenario.agent_radius();
    let s = cfg.spawn_scale_of(w);
    let m = if cfg.obstacles_min == cfg.obstacles_max {
        cfg.obstacles_min
    } else {
        rng.random_range(cfg.obstacles_min..=cfg.obstacles_max)
    };
    let (a0, o0) = (w * n, w * m_max);
    let mut overlaps_left = 0u32;
    let use_bins = n + m > BRUTE_FORCE_ENTITIES;
    let [bo, ba, bg] = bins;
    let cap = 4 * (n + m) + 64;
    if use_bins {
        bo.reset(s, 2.0 * ENTITY_RADIUS, cap);
        ba.reset(s, 2.0 * ENTITY_RADIUS, cap);
        bg.reset(s, 2.0 * ENTITY_RADIUS, cap);
    }
    st.n_obs[w] = m as u32;
    for o in 0..m {
        let (x, y) = uniform2(rng, 0.8 * s);
        st.ox[o0 + o] = x;
        st.oy[o0 + o] = y;
        if use_bins {
            bo.insert(x, y);
        }
    }
    let (ox, oy) = (&st.ox[o0..o0 + m], &st.oy[o0..o0 + m]);
    let (d_ao, d_aa) = (ra + ENTITY_RADIUS, 2.0 * ra);
    for i in 0..n {
        let (x, y, forced) = {
            let (px, py) = (&st.px[a0..a0 + i], &st.py[a0..a0 + i]);
            sample(rng, s, |x, y| {
                if use_bins {
                    bo.any_within(x, y, d_ao) || ba.any_within(x, y, d_aa)
                } else {
                    overlaps(x, y, ox, oy, d_ao) || overlaps(x, y, px, py, d_aa)
                }
            })
        };
        overlaps_left += forced as u32;
        if use_bins {
            ba.insert(x, y);
        }
        st.px[a0 + i] = x;
        st.py[a0 + i] = y;
        st.vx[a0 + i] = 0.0;
        st.vy[a0 + i] = 0.0;
    }
    let nl = scenario.landmarks();
    let mut goals = GoalSpawn {
        scale: s,
        goal_x: &mut st.tx[a0..a0 + n],
        goal_y: &mut st.ty[a0..a0 + n],
        landmarks: &mut st.lm[w * nl..(w + 1) * nl],
        obstacle_x: ox,
        obstacle_y: oy,
        obstacle_bins: bo,
        goal_bins: bg,
        use_bins,
        overlaps: overlaps_left,
    };
    scenario.reset(&mut goals, rng);
    goals.overlaps
}
