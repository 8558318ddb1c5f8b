//! Episode starts: where entities are placed, per task (docs/REFERENCE.md).
//!
//! All tasks place obstacles first at `0.8 s * U[-1,1]^2` (they may overlap
//! each other) and agents at `s * U[-1,1]^2`, rejecting an agent that
//! overlaps an obstacle or an earlier agent (`s` = `spawn_scale`, 1 in the
//! paper). Then the goal entities:
//! - Target, Coverage: goals at `0.8 s * U[-1,1]^2`, rejected if overlapping
//!   an obstacle or an earlier goal.
//! - Formation: landmark at `s * U[-0.5,0.5]^2`; slot k at angle `2 pi k / N`
//!   on the circle of radius 0.5 around it.
//! - Line: landmark 0 at `s * U[-0.25,0.25]^2`, landmark 1 at distance 1.25 in
//!   a uniformly random direction; slots evenly spaced from one to the other
//!   (N = 1: the midpoint).
//!
//! Rejection sampling gives up after [`MAX_TRIES`] draws for one entity and
//! keeps the last draw (counted in `VecEnv::spawn_overlaps`): the authors'
//! loop would never end in very crowded configs.

use crate::config::{EnvConfig, Task};
use crate::grid::Bins;
use crate::physics::ENTITY_RADIUS;
use crate::seeding::WorldRng;
use crate::vec_env::State;
use rand::Rng;

/// Draws per entity before rejection sampling accepts an overlapping spot.
pub const MAX_TRIES: usize = 1000;
/// Formation polygon radius.
pub const FORMATION_RADIUS: f32 = 0.5;
/// Line length between the two landmarks.
pub const LINE_LENGTH: f32 = 1.25;

#[inline]
fn uniform2(rng: &mut WorldRng, half: f32) -> (f32, f32) {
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

/// Places all entities of world `w` for a new episode; velocities zero.
/// Returns how many entities were accepted overlapping after `MAX_TRIES`.
/// `bins` (obstacles, agents, goals) is scratch memory.
#[allow(clippy::too_many_arguments)]
pub(crate) fn spawn_world(
    st: &mut State,
    bins: &mut [Bins; 3],
    cfg: &EnvConfig,
    w: usize,
    n: usize,
    m_max: usize,
    ra: f32,
    rng: &mut WorldRng,
) -> u32 {
    let s = cfg.spawn_scale;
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
    let (d_ao, d_aa, d_gg) = (ra + ENTITY_RADIUS, 2.0 * ra, 2.0 * ENTITY_RADIUS);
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
    match cfg.task {
        Task::Target | Task::Coverage => {
            for k in 0..n {
                let (x, y, forced) = {
                    let (tx, ty) = (&st.tx[a0..a0 + k], &st.ty[a0..a0 + k]);
                    sample(rng, 0.8 * s, |x, y| {
                        if use_bins {
                            bo.any_within(x, y, d_gg) || bg.any_within(x, y, d_gg)
                        } else {
                            overlaps(x, y, ox, oy, d_gg) || overlaps(x, y, tx, ty, d_gg)
                        }
                    })
                };
                overlaps_left += forced as u32;
                if use_bins {
                    bg.insert(x, y);
                }
                st.tx[a0 + k] = x;
                st.ty[a0 + k] = y;
            }
        }
        Task::Formation => {
            let (cx, cy) = uniform2(rng, 0.5 * s);
            st.lm[2 * w] = [cx, cy];
            for k in 0..n {
                let a = std::f32::consts::TAU * k as f32 / n as f32;
                st.tx[a0 + k] = cx + FORMATION_RADIUS * a.cos();
                st.ty[a0 + k] = cy + FORMATION_RADIUS * a.sin();
            }
        }
        Task::Line => {
            let (x0, y0) = uniform2(rng, 0.25 * s);
            let a = rng.random_range(0.0f32..std::f32::consts::TAU);
            let (x1, y1) = (x0 + LINE_LENGTH * a.cos(), y0 + LINE_LENGTH * a.sin());
            st.lm[2 * w] = [x0, y0];
            st.lm[2 * w + 1] = [x1, y1];
            for k in 0..n {
                let f = if n == 1 { 0.5 } else { k as f32 / (n - 1) as f32 };
                st.tx[a0 + k] = x0 + f * (x1 - x0);
                st.ty[a0 + k] = y0 + f * (y1 - y0);
            }
        }
    }
    overlaps_left
}
