//! Building the paper's agent-entity graph of one world (DESIGN.md section 1)
//! into a [`GraphBatch`].
//!
//! Agent i senses entity j (another agent, any goal entity, an obstacle) when
//! `|p_j - p_i| < rho`. Agent-agent edges therefore appear both ways; goals
//! and obstacles only send. Edge features are relative to the receiver:
//! `[v_j - v_i, p_j - p_i, g_j - p_i]` with `v_j = 0`, `g_j = p_j` for goal
//! entities and obstacles, and for an agent j `g_j` its assigned goal (Target:
//! its own goal; other tasks: this step's assignment). Edge distance `|p_j - p_i|`.
//!
//! Small worlds are scanned pair by pair; larger ones use a grid with cells of
//! width rho, so the cost follows the number of sensed pairs. Edge order
//! within a receiver: brute force = other agents, goals, obstacles by index;
//! grid = by cell. Both give the same edge set.

use crate::grid::Grid;
use crate::vec_env::{Scratch, State};
use shm_types::graph::NOT_AGENT;
use shm_types::{GraphBatch, TYPE_AGENT, TYPE_GOAL, TYPE_OBSTACLE};

/// Worlds with at most this many candidate (receiver, entity) pairs
/// `N * (2N + M)` are scanned pair by pair.
pub const BRUTE_FORCE_PAIRS: usize = 512;

/// Appends world `w`'s N receivers (in agent order) to `out`.
pub(crate) fn build_world(
    st: &State,
    sc: &mut Scratch,
    w: usize,
    n: usize,
    m_max: usize,
    rho: f32,
    out: &mut GraphBatch,
) {
    let a0 = w * n;
    let m = st.n_obs[w] as usize;
    let o0 = w * m_max;
    let (px, py) = (&st.px[a0..a0 + n], &st.py[a0..a0 + n]);
    let (vx, vy) = (&st.vx[a0..a0 + n], &st.vy[a0..a0 + n]);
    let (gx, gy) = (&st.gx[a0..a0 + n], &st.gy[a0..a0 + n]);
    let (tx, ty) = (&st.tx[a0..a0 + n], &st.ty[a0..a0 + n]);
    let (ox, oy) = (&st.ox[o0..o0 + m], &st.oy[o0..o0 + m]);
    let r2 = rho * rho;
    let base = a0 as u32;

    // Entity e: 0..n agents, n..2n goal entities, 2n..2n+m obstacles.
    let emit = |out: &mut GraphBatch, i: usize, e: usize| {
        let (pix, piy, vix, viy) = (px[i], py[i], vx[i], vy[i]);
        let (x, y, src, typ, v, g) = if e < n {
            (
                px[e],
                py[e],
                base + e as u32,
                TYPE_AGENT,
                (vx[e], vy[e]),
                (gx[e], gy[e]),
            )
        } else if e < 2 * n {
            let k = e - n;
            (
                tx[k],
                ty[k],
                NOT_AGENT,
                TYPE_GOAL,
                (0.0, 0.0),
                (tx[k], ty[k]),
            )
        } else {
            let o = e - 2 * n;
            (
                ox[o],
                oy[o],
                NOT_AGENT,
                TYPE_OBSTACLE,
                (0.0, 0.0),
                (ox[o], oy[o]),
            )
        };
        let (dx, dy) = (x - pix, y - piy);
        let d2 = dx * dx + dy * dy;
        if d2 < r2 {
            out.push_edge(
                src,
                typ,
                [v.0 - vix, v.1 - viy, dx, dy, g.0 - pix, g.1 - piy],
                d2.sqrt(),
            );
        }
    };

    if n * (2 * n + m) <= BRUTE_FORCE_PAIRS {
        for i in 0..n {
            for e in (0..2 * n + m).filter(|&e| e != i) {
                emit(out, i, e);
            }
            out.end_receiver();
        }
        return;
    }
    let Scratch { ex, ey, grid, .. } = sc;
    ex.clear();
    ey.clear();
    for xs in [px, tx, ox] {
        ex.extend_from_slice(xs);
    }
    for ys in [py, ty, oy] {
        ey.extend_from_slice(ys);
    }
    let grid: &mut Grid = grid;
    grid.build(ex, ey, rho);
    for i in 0..n {
        grid.for_each_near(px[i], py[i], |e| {
            if e as usize != i {
                emit(out, i, e as usize);
            }
        });
        out.end_receiver();
    }
}
