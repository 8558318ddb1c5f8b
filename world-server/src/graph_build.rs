//! Building the paper's agent-entity graph of one world (docs/DESIGN.md section 1)
//! into a [`GraphBatch`].
//!
//! Agent i senses entity j (another agent, any goal entity, an obstacle) when
//! `|p_j - p_i|^2 < rho^2`. Agent-agent edges therefore appear both ways; goals
//! and obstacles only send. Edge features are relative to the receiver:
//! `[v_j - v_i, p_j - p_i, g_j - p_i]` with `v_j = 0`, `g_j = p_j` for goal
//! entities and obstacles, and for an agent j `g_j` its assigned goal (Target:
//! its own goal; other tasks: this step's assignment). Edge distance `|p_j - p_i|`.
//! The rule is [`shm_types::edge`]'s, the one the agent processes apply.
//!
//! Small worlds test every (receiver, entity) pair; larger ones take the
//! candidates from a grid with cells of width rho, so the cost follows the
//! number of sensed pairs. Per receiver, a branch-free pass selects the
//! sensed entities of every receiver, then exact-length extends write the
//! world's edges. Edge order
//! within a receiver: brute force = other agents, goal entities, obstacles by
//! index; grid = by cell. Both give the same edge set.

use crate::vec_env::{Scratch, State};
use shm_types::edge::{edge_features, senses, squared_distance, static_entity};
use shm_types::graph::NOT_AGENT;
use shm_types::{GraphBatch, TYPE_AGENT, TYPE_GOAL, TYPE_OBSTACLE};

/// Worlds with at most this many candidate (receiver, entity) pairs
/// `N * (2N + M)` are scanned pair by pair.
pub const BRUTE_FORCE_PAIRS: usize = 1024;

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
    let p = 2 * n + m;
    let Scratch { ex, ey, ent, d2, sel, sel_r, sel_d2, grid, .. } = sc;

    // Entity table P = 2N + M: agents, goal entities, obstacles.
    ex.clear();
    ey.clear();
    ent.clear();
    ex.extend_from_slice(&st.px[a0..a0 + n]);
    ex.extend_from_slice(&st.tx[a0..a0 + n]);
    ex.extend_from_slice(&st.ox[o0..o0 + m]);
    ey.extend_from_slice(&st.py[a0..a0 + n]);
    ey.extend_from_slice(&st.ty[a0..a0 + n]);
    ey.extend_from_slice(&st.oy[o0..o0 + m]);
    ent.extend((a0..a0 + n).map(|r| [st.vx[r], st.vy[r], st.px[r], st.py[r], st.gx[r], st.gy[r]]));
    ent.extend((n..p).map(|e| static_entity([ex[e], ey[e]])));
    d2.resize(p, 0.0);
    // Worst case every receiver senses every other entity.
    sel.resize(n * p, 0);
    sel_r.resize(n * p, 0);
    sel_d2.resize(n * p, 0.0);
    // Local slices keep pointers and lengths in registers in the hot loops.
    let (ex, ey, ent, d2) = (&ex[..p], &ey[..p], &ent[..p], &mut d2[..p]);
    let (sel, sel_r, sel_d2) = (&mut sel[..n * p], &mut sel_r[..n * p], &mut sel_d2[..n * p]);
    let base = a0 as u32;
    let (n32, n2) = (n as u32, 2 * n as u32);
    let first_edge = out.dist.len() as u32;

    let brute = n * p <= BRUTE_FORCE_PAIRS;
    if !brute {
        grid.build(ex, ey, rho);
    }
    // Pass 1, all receivers: select the sensed entities without
    // data-dependent branches (entity, receiver, squared distance).
    let mut cnt = 0usize;
    for i in 0..n {
        let (pix, piy) = (ex[i], ey[i]);
        if brute {
            for e in 0..p {
                d2[e] = squared_distance([pix, piy], [ex[e], ey[e]]);
            }
            d2[i] = f32::INFINITY;
            for (e, &q) in d2.iter().enumerate() {
                sel[cnt] = e as u32;
                sel_r[cnt] = i as u32;
                sel_d2[cnt] = q;
                cnt += senses(q, rho) as usize;
            }
        } else {
            for row in grid.near(pix, piy) {
                for &e in row {
                    let q = squared_distance([pix, piy], [ex[e as usize], ey[e as usize]]);
                    sel[cnt] = e;
                    sel_r[cnt] = i as u32;
                    sel_d2[cnt] = q;
                    cnt += (senses(q, rho) & (e as usize != i)) as usize;
                }
            }
        }
        out.offsets.push(first_edge + cnt as u32);
    }
    // Pass 2: write the world's edges, one exact-length extend per array.
    let (sel, sel_r) = (&sel[..cnt], &sel_r[..cnt]);
    out.src_agent.extend(sel.iter().map(|&e| if e < n32 { base + e } else { NOT_AGENT }));
    out.src_type.extend(sel.iter().map(|&e| {
        if e < n32 {
            TYPE_AGENT
        } else if e < n2 {
            TYPE_GOAL
        } else {
            TYPE_OBSTACLE
        }
    }));
    out.feat.extend(sel.iter().zip(sel_r).map(|(&e, &i)| edge_features(&ent[i as usize], &ent[e as usize])));
    out.dist.extend(sel_d2[..cnt].iter().map(|q| q.sqrt()));
}
