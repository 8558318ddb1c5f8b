//! The contact pass of one world: from the current positions, the soft
//! contact force on every agent (applied at the next step) and this step's
//! overlap counts (for rewards and #col). One pass serves both because the
//! reference computes rewards from the positions after a step and contact
//! forces from the positions at the start of the next one: the same positions.

use crate::physics::{contact_force, contact_range, ENTITY_RADIUS};
use crate::vec_env::{Scratch, State};

/// Worlds with at most this many candidate pairs `N * (N + M)` are checked
/// pair by pair; larger ones go through the spatial grid.
pub const BRUTE_FORCE_PAIRS: usize = 256;

/// Fills `st.cfx/cfy` for world `w`'s agents and `sc.col_a` (other agents
/// closer than the contact distance), `sc.col_o` (touching any obstacle).
pub(crate) fn contact_pass(
    st: &mut State,
    sc: &mut Scratch,
    w: usize,
    n: usize,
    m_max: usize,
    ra: f32,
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
    cfx.fill(0.0);
    cfy.fill(0.0);
    col_a.fill(0);
    col_o.fill(false);

    let dmin_aa = 2.0 * ra;
    let dmin_ao = ra + ENTITY_RADIUS;
    let (range_aa, range_ao) = (contact_range(dmin_aa), contact_range(dmin_ao));
    let (r2_aa, r2_ao) = (range_aa * range_aa, range_ao * range_ao);

    // Pair (i, j) of agents, i < j: i gets +f, j gets -f (unit masses).
    let agent_pair = |i: usize, j: usize, cfx: &mut [f32], cfy: &mut [f32], col_a: &mut [u32]| {
        let (dx, dy) = (px[i] - px[j], py[i] - py[j]);
        let d2 = dx * dx + dy * dy;
        if d2 >= r2_aa {
            return;
        }
        let d = d2.sqrt();
        if d < dmin_aa {
            col_a[i] += 1;
            col_a[j] += 1;
        }
        let (fx, fy) = contact_force(dx, dy, d, dmin_aa);
        cfx[i] += fx;
        cfy[i] += fy;
        cfx[j] -= fx;
        cfy[j] -= fy;
    };
    // Agent i and obstacle o: only the agent moves.
    let obstacle_pair =
        |i: usize, o: usize, cfx: &mut [f32], cfy: &mut [f32], col_o: &mut [bool]| {
            let (dx, dy) = (px[i] - ox[o], py[i] - oy[o]);
            let d2 = dx * dx + dy * dy;
            if d2 >= r2_ao {
                return;
            }
            let d = d2.sqrt();
            if d < dmin_ao {
                col_o[i] = true;
            }
            let (fx, fy) = contact_force(dx, dy, d, dmin_ao);
            cfx[i] += fx;
            cfy[i] += fy;
        };

    if n * (n + m) <= BRUTE_FORCE_PAIRS {
        // Reference order: for each agent a, pairs (a, b > a) then its obstacles.
        for i in 0..n {
            for j in i + 1..n {
                agent_pair(i, j, cfx, cfy, col_a);
            }
            for o in 0..m {
                obstacle_pair(i, o, cfx, cfy, col_o);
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
    sc.grid.build(&sc.ex, &sc.ey, range_aa.max(range_ao));
    for i in 0..n {
        sc.grid.for_each_near(px[i], py[i], |e| {
            let e = e as usize;
            if e < n {
                if e > i {
                    agent_pair(i, e, cfx, cfy, col_a);
                }
            } else {
                obstacle_pair(i, e - n, cfx, cfy, col_o);
            }
        });
    }
}
