//! Per-agent observation vectors: the local observation and the baselines'
//! global and neighbourhood modes (paper section 4).
//!
//! - Local (6): `[v_i (2), p_i (2), g_i - p_i (2)]`, `g_i` the assigned goal.
//! - Global: local, then `p - p_i` of the other agents (N - 1, by index), of
//!   the goal entities other than i's assigned one (N - 1, by index), and of
//!   the obstacles (M_max slots, zero beyond this episode's count).
//!   Width `6 + 2 (2 (N - 1) + M_max)`.
//! - Global without goals (`GlobalNoGoals`): the same without the goal entities, width
//!   `6 + 2 (N - 1 + M_max)`: the authors' navigation scenario's global observation.
//! - Neighbourhood: local, then `p - p_i` of the entities among those same
//!   others closer than `nbd_dist`, nearest first, at most
//!   `max_nbd_entities`, zero padded. Width `6 + 2 max_nbd_entities`.

use crate::vec_env::{ObsMode, VecEnv};
use shm_types::LOCAL_OBS_DIM;

impl VecEnv {
    /// Width of one agent's observation in `mode`.
    pub fn obs_dim(&self, mode: ObsMode) -> usize {
        match mode {
            ObsMode::Local => LOCAL_OBS_DIM,
            ObsMode::Global => LOCAL_OBS_DIM + 2 * (2 * (self.n - 1) + self.m_max),
            ObsMode::GlobalNoGoals => LOCAL_OBS_DIM + 2 * (self.n - 1 + self.m_max),
            ObsMode::Neighbourhood => LOCAL_OBS_DIM + 2 * self.cfg.max_nbd_entities,
        }
    }

    /// Local observations of all agents, `out`: `[K * N * 6]`.
    pub fn local_obs(&self, out: &mut [f32]) {
        self.obs(crate::ObsMode::Local, out)
    }

    /// Observations of all agents in `mode`, `out`: `[K * N * obs_dim(mode)]`.
    ///
    /// # Panics
    /// If `out` has the wrong length.
    pub fn obs(&self, mode: ObsMode, out: &mut [f32]) {
        let dim = self.obs_dim(mode);
        let n = self.n;
        assert_eq!(out.len(), self.k * n * dim, "VecEnv::obs: out must have worlds * agents * {dim} entries");
        let st = &self.st;
        let goals = mode != ObsMode::GlobalNoGoals;
        for w in 0..self.k {
            let a0 = w * n;
            let (o0, m) = (w * self.m_max, st.n_obs[w] as usize);
            for i in 0..n {
                let r = a0 + i;
                let o = &mut out[r * dim..(r + 1) * dim];
                let (pix, piy) = (st.px[r], st.py[r]);
                o[..LOCAL_OBS_DIM].copy_from_slice(&[st.vx[r], st.vy[r], pix, piy, st.gx[r] - pix, st.gy[r] - piy]);
                if mode == ObsMode::Local {
                    continue;
                }
                let own = st.assign[r] as usize;
                // The "other entities": agents j != i, goal entities k != own (unless
                // GlobalNoGoals), obstacles.
                let others = (0..n)
                    .filter(|&j| j != i)
                    .map(|j| (st.px[a0 + j], st.py[a0 + j]))
                    .chain((0..n).filter(|&k| goals && k != own).map(|k| (st.tx[a0 + k], st.ty[a0 + k])))
                    .chain((0..m).map(|q| (st.ox[o0 + q], st.oy[o0 + q])));
                let rest = &mut o[LOCAL_OBS_DIM..];
                rest.fill(0.0);
                match mode {
                    ObsMode::Global | ObsMode::GlobalNoGoals => {
                        for (slot, (x, y)) in others.enumerate() {
                            rest[2 * slot] = x - pix;
                            rest[2 * slot + 1] = y - piy;
                        }
                    }
                    ObsMode::Neighbourhood => {
                        let cap = self.cfg.max_nbd_entities;
                        let lim2 = self.cfg.nbd_dist * self.cfg.nbd_dist;
                        let mut kept = 0usize;
                        let d2_of =
                            |rest: &[f32], s: usize| rest[2 * s] * rest[2 * s] + rest[2 * s + 1] * rest[2 * s + 1];
                        for (x, y) in others {
                            let (dx, dy) = (x - pix, y - piy);
                            let d2 = dx * dx + dy * dy;
                            if d2 >= lim2 || cap == 0 {
                                continue;
                            }
                            // Insertion into the sorted kept list (stable for ties).
                            let mut s = if kept < cap {
                                kept += 1;
                                kept - 1
                            } else if d2 < d2_of(rest, cap - 1) {
                                cap - 1
                            } else {
                                continue;
                            };
                            while s > 0 && d2_of(rest, s - 1) > d2 {
                                rest[2 * s] = rest[2 * s - 2];
                                rest[2 * s + 1] = rest[2 * s - 1];
                                s -= 1;
                            }
                            rest[2 * s] = dx;
                            rest[2 * s + 1] = dy;
                        }
                    }
                    ObsMode::Local => unreachable!(),
                }
            }
        }
    }
}
