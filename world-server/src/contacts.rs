//! The contact pass of one world: from the current positions, the soft
//! contact force on every agent (applied at the next step) and this step's
//! overlap counts (for rewards and #col). One pass serves both because the
//! reference computes rewards from the positions after a step and contact
//! forces from the positions at the start of the next one: the same positions.

use crate::config::MarginShape;
use crate::physics::{contact_force, contact_range, ENTITY_RADIUS};
use crate::vec_env::{Scratch, State};

/// Worlds with at most this many candidate pairs `N * (N + M)` are checked
/// pair by pair; larger ones go through the spatial grid.
pub const BRUTE_FORCE_PAIRS: usize = 256;

/// Cell budget of the contact grid: contacts are short range (0.14), so
/// many small cells pay off in spread-out worlds.
pub const CONTACT_CELLS_PER_POINT: usize = 16;

/// Fills `st.cfx/cfy` for world `w`'s agents and `sc.col_a` (other agents
/// closer than the contact distance), `sc.col_o` (touching any obstacle), and
/// the same within the contact distance plus `margin`, weighted by `shape`, in
/// `sc.pen_a`, `sc.pen_o` (what the reward penalises; equal to the former when
/// `margin` is 0).
#[allow(clippy::too_many_arguments)]
pub(crate) fn contact_pass(
    st: &mut State,
    sc: &mut Scratch,
    w: usize,
    n: usize,
    m_max: usize,
    ra: f32,
    margin: f32,
    shape: MarginShape,
) {
    let a0 = w * n;
    let m = st.n_obs[w] as usize;
    let o0 = w * m_max;
    let px = &st.px[a0..a0 + n];
    let py = &st.py[a0..a0 + n];
    let ox = &st.ox[o0..o0 + m];
    let oy = &st.oy[o0..o0 + m];
    let cfx = &mut st.cfx[a0..a0 + n];
    let cfy = &mut st.cfy[a0..a0 + n];
    let col_a = &mut sc.col_a[..n];
    let col_o = &mut sc.col_o[..n];
    let pen_a = &mut sc.pen_a[..n];
    let pen_o = &mut sc.pen_o[..n];
    cfx.fill(0.0);
    cfy.fill(0.0);
    col_a.fill(0);
    col_o.fill(false);
    pen_a.fill(0.0);
    pen_o.fill(0.0);
    let mut cols = Counts { col_a, col_o, pen_a, pen_o, margin, shape };

    let dmin_aa = 2.0 * ra;
    let dmin_ao = ra + ENTITY_RADIUS;
    let (range_aa, range_ao) = (contact_range(dmin_aa), contact_range(dmin_ao));
    let (r2_aa, r2_ao) = (range_aa * range_aa, range_ao * range_ao);

    if n * (n + m) <= BRUTE_FORCE_PAIRS {
        // Reference order: for each agent a, pairs (a, b > a) then its obstacles.
        for i in 0..n {
            let (pix, piy) = (px[i], py[i]);
            for j in i + 1..n {
                let (dx, dy) = (pix - px[j], piy - py[j]);
                let d2 = dx * dx + dy * dy;
                if d2 < r2_aa {
                    agent_pair(i, j, dx, dy, d2, dmin_aa, cfx, cfy, &mut cols);
                }
            }
            for o in 0..m {
                let (dx, dy) = (pix - ox[o], piy - oy[o]);
                let d2 = dx * dx + dy * dy;
                if d2 < r2_ao {
                    obstacle_pair(i, dx, dy, d2, dmin_ao, cfx, cfy, &mut cols);
                }
            }
        }
        return;
    }
    // Grid over agents (0..n) and obstacles (n..n+m), cells >= the contact range.
    sc.ex.clear();
    sc.ey.clear();
    sc.ex.extend_from_slice(px);
    sc.ex.extend_from_slice(ox);
    sc.ey.extend_from_slice(py);
    sc.ey.extend_from_slice(oy);
    sc.grid.build_capped(&sc.ex, &sc.ey, range_aa.max(range_ao), CONTACT_CELLS_PER_POINT);
    for i in 0..n {
        let (pix, piy) = (px[i], py[i]);
        // Branch-free test first (in-range pairs are rare), dispatch after.
        let r2_max = r2_aa.max(r2_ao);
        let (ex, ey) = (&sc.ex[..n + m], &sc.ey[..n + m]);
        for row in sc.grid.near(pix, piy) {
            for &e in row {
                let e = e as usize;
                let (dx, dy) = (pix - ex[e], piy - ey[e]);
                let d2 = dx * dx + dy * dy;
                // Each agent pair once (e > i), every obstacle; one rarely-true test.
                let wanted = (d2 < r2_max) as u8 & ((e >= n) as u8 | (e > i) as u8);
                if wanted != 0 {
                    if e < n {
                        if d2 < r2_aa {
                            agent_pair(i, e, dx, dy, d2, dmin_aa, cfx, cfy, &mut cols);
                        }
                    } else if d2 < r2_ao {
                        obstacle_pair(i, dx, dy, d2, dmin_ao, cfx, cfy, &mut cols);
                    }
                }
            }
        }
    }
}

/// This step's overlap counts: contacts (#col) and penalised ones (contact + margin,
/// weighted by the margin's shape).
struct Counts<'a> {
    col_a: &'a mut [u32],
    col_o: &'a mut [bool],
    pen_a: &'a mut [f32],
    pen_o: &'a mut [f32],
    margin: f32,
    shape: MarginShape,
}

/// Agents i < j within contact range (`delta = p_i - p_j`): i gets +f, j gets -f (unit masses).
#[inline]
#[allow(clippy::too_many_arguments)]
fn agent_pair(
    i: usize,
    j: usize,
    dx: f32,
    dy: f32,
    d2: f32,
    dmin: f32,
    cfx: &mut [f32],
    cfy: &mut [f32],
    c: &mut Counts,
) {
    let d = d2.sqrt();
    if d < dmin {
        c.col_a[i] += 1;
        c.col_a[j] += 1;
    }
    let wgt = c.shape.weight(d, dmin, c.margin);
    c.pen_a[i] += wgt;
    c.pen_a[j] += wgt;
    let (fx, fy) = contact_force(dx, dy, d, dmin);
    cfx[i] += fx;
    cfy[i] += fy;
    cfx[j] -= fx;
    cfy[j] -= fy;
}

/// Agent i within contact range of an obstacle (`delta = p_i - p_o`): only the agent moves.
#[inline]
#[allow(clippy::too_many_arguments)]
fn obstacle_pair(i: usize, dx: f32, dy: f32, d2: f32, dmin: f32, cfx: &mut [f32], cfy: &mut [f32], c: &mut Counts) {
    let d = d2.sqrt();
    if d < dmin {
        c.col_o[i] = true;
    }
    c.pen_o[i] = c.pen_o[i].max(c.shape.weight(d, dmin, c.margin));
    let (fx, fy) = contact_force(dx, dy, d, dmin);
    cfx[i] += fx;
    cfy[i] += fy;
}
