//! Value-decomposition mixers of the QMIX and VDN baselines: the team value `Q_tot` of a
//! state from the agents' chosen-action values, forward and backward.
//!
//! QMIX (hypernetworks, the authors' `QMixer` with 2-layer hypernets), per sample with
//! state `s [S]` and agent values `q [N]`:
//! - `W1 = |hyper_w1(s)|` as `[N, E]`, `hyper_w1 = Linear(S, Hy) - ReLU - Linear(Hy, N E)`;
//! - `b1 = hyper_b1(s) [E]`, `hyper_b1 = Linear(S, E)`;
//! - `hid = ELU(q W1 + b1) [E]`;
//! - `w2 = |hyper_w2(s)| [E]`, `hyper_w2 = Linear(S, Hy) - ReLU - Linear(Hy, E)`;
//! - `b2 = hyper_b2(s)`, `hyper_b2 = Linear(S, Hy) - ReLU - Linear(Hy, 1)`;
//! - `Q_tot = hid . w2 + b2`.
//!
//! The absolute values keep `dQ_tot / dq_i >= 0` (monotonic mixing). Init: orthogonal
//! gain 1, zero biases (the authors' `init_` without a gain). `|x|`'s derivative at 0 is
//! taken as 0 (PyTorch's `sign`). The state gets no gradient.
//!
//! VDN: `Q_tot = sum_i q_i` ([`vdn_fwd`], [`vdn_bwd`]).
//!
//! Shapes: B samples, row-major: `q [B, N]`, `s [B, S]`, `Q_tot [B]`.

use crate::gnn::wb_mut;
use crate::layout::{Init, ParamLayout};
use crate::ops::{self, view};
use crate::scratch::grow;
use faer::Accum;

/// The QMIX mixer's architecture and parameter offsets.
#[derive(Clone, Debug)]
pub struct QMixer {
    n: usize,
    s: usize,
    hy: usize,
    e: usize,
    o_w1a: usize,
    o_w1b: usize,
    o_w2a: usize,
    o_w2b: usize,
    o_b1: usize,
    o_b2a: usize,
    o_b2b: usize,
}

/// Activations of one mixer pass (grows to the largest batch, then allocates nothing).
#[derive(Default, Debug)]
pub struct QMixerCache {
    b: usize,
    q: Vec<f32>,
    s: Vec<f32>,
    /// `[B, Hy]` ReLU outputs of the three 2-layer hypernets' first layers.
    h_w1: Vec<f32>,
    h_w2: Vec<f32>,
    h_b2: Vec<f32>,
    /// `[B, N E]` hyper_w1 output before `|.|`.
    w1raw: Vec<f32>,
    /// `[B, E]` hyper_w2 output before `|.|`.
    w2raw: Vec<f32>,
    /// `[B, E]` b1.
    b1: Vec<f32>,
    /// `[B]` b2.
    b2: Vec<f32>,
    /// `[B, E]` ELU output.
    hid: Vec<f32>,
    /// `[B]` Q_tot.
    out: Vec<f32>,
    // backward scratch
    d_hid: Vec<f32>,
    d_w1: Vec<f32>,
    d_w2: Vec<f32>,
    d_b2: Vec<f32>,
    d_h: Vec<f32>,
}

impl QMixerCache {
    /// `[B]` team values of the last forward pass.
    pub fn out(&self) -> &[f32] {
        &self.out[..self.b]
    }
}

impl QMixer {
    /// Adds the mixer's tensors (names start with `prefix`) to `layout`: `n` agents, state
    /// width `s`, hypernet hidden width `hy` (authors: 64), mixing width `e` (authors: 32).
    pub fn new(prefix: &str, n: usize, s: usize, hy: usize, e: usize, layout: &mut ParamLayout) -> Self {
        let p = |x: &str| format!("{prefix}{x}");
        let mut lin = |name: &str, dout: usize, din: usize| {
            let o = layout.add(p(&format!("{name}.weight")), &[dout, din], Init::Orthogonal(1.0));
            layout.add(p(&format!("{name}.bias")), &[dout], Init::Zeros);
            o
        };
        let o_w1a = lin("hyper_w1.0", hy, s);
        let o_w1b = lin("hyper_w1.2", n * e, hy);
        let o_w2a = lin("hyper_w2.0", hy, s);
        let o_w2b = lin("hyper_w2.2", e, hy);
        let o_b1 = lin("hyper_b1", e, s);
        let o_b2a = lin("hyper_b2.0", hy, s);
        let o_b2b = lin("hyper_b2.2", 1, hy);
        QMixer { n, s, hy, e, o_w1a, o_w1b, o_w2a, o_w2b, o_b1, o_b2a, o_b2b }
    }

    /// Agents mixed.
    pub fn agents(&self) -> usize {
        self.n
    }

    /// State width.
    pub fn state_dim(&self) -> usize {
        self.s
    }

    fn w<'a>(&self, params: &'a [f32], o: usize, dout: usize, din: usize) -> (&'a [f32], &'a [f32]) {
        params[o..o + dout * din + dout].split_at(dout * din)
    }

    /// Forward over `b` samples: `q [B, N]`, `s [B, S]`; result in [`QMixerCache::out`].
    pub fn forward(&self, params: &[f32], c: &mut QMixerCache, q: &[f32], s: &[f32], b: usize) {
        crate::fpmode::note_compute();
        let (n, sd, hy, e) = (self.n, self.s, self.hy, self.e);
        assert!(q.len() == b * n && s.len() == b * sd, "QMixer::forward: q [B, N] and s [B, S] lengths");
        c.b = b;
        grow(&mut c.q, b * n).copy_from_slice(q);
        grow(&mut c.s, b * sd).copy_from_slice(s);
        let sv = view(&c.s, sd, b);
        // Two-layer hypernets: ReLU(Linear(s)) -> Linear.
        let two = |o1: usize, o2: usize, dout: usize, h: &mut Vec<f32>, out: &mut Vec<f32>| {
            let (w, bias) = self.w(params, o1, hy, sd);
            let h = grow(h, b * hy);
            ops::linear_fwd(sv, w, Some(bias), h);
            ops::relu_fwd(h);
            let (w, bias) = self.w(params, o2, dout, hy);
            ops::linear_fwd(view(h, hy, b), w, Some(bias), grow(out, b * dout));
        };
        two(self.o_w1a, self.o_w1b, n * e, &mut c.h_w1, &mut c.w1raw);
        two(self.o_w2a, self.o_w2b, e, &mut c.h_w2, &mut c.w2raw);
        two(self.o_b2a, self.o_b2b, 1, &mut c.h_b2, &mut c.b2);
        let (w, bias) = self.w(params, self.o_b1, e, sd);
        ops::linear_fwd(sv, w, Some(bias), grow(&mut c.b1, b * e));
        // hid = ELU(q |W1| + b1); Q_tot = hid . |w2| + b2.
        let hid = grow(&mut c.hid, b * e);
        for r in 0..b {
            let hr = &mut hid[r * e..(r + 1) * e];
            hr.copy_from_slice(&c.b1[r * e..(r + 1) * e]);
            for i in 0..n {
                let qi = c.q[r * n + i];
                let w1 = &c.w1raw[(r * n + i) * e..(r * n + i + 1) * e];
                for (h, &w) in hr.iter_mut().zip(w1) {
                    *h += qi * w.abs();
                }
            }
        }
        ops::elu_fwd(hid);
        let out = grow(&mut c.out, b);
        for r in 0..b {
            let (hr, w2) = (&c.hid[r * e..(r + 1) * e], &c.w2raw[r * e..(r + 1) * e]);
            out[r] = hr.iter().zip(w2).map(|(h, w)| h * w.abs()).sum::<f32>() + c.b2[r];
        }
        ops::flops_add(b * e * (2 * n + 4));
    }

    /// Backward of the last forward with this cache from `dout [B]` (the gradient with
    /// respect to `Q_tot`): accumulates the parameter gradient into `grads`, writes the
    /// gradient with respect to the agent values into `dq [B, N]`.
    pub fn backward(&self, params: &[f32], c: &mut QMixerCache, dout: &[f32], grads: &mut [f32], dq: &mut [f32]) {
        crate::fpmode::note_compute();
        let (n, sd, hy, e, b) = (self.n, self.s, self.hy, self.e, c.b);
        assert!(dout.len() == b && dq.len() == b * n, "QMixer::backward: dout [B] and dq [B, N] lengths");
        let sgn = |w: f32| {
            if w > 0.0 {
                1.0
            } else if w < 0.0 {
                -1.0
            } else {
                0.0
            }
        };
        // Output layer: d hid = dQ |w2|; d w2raw = dQ hid sign(w2raw); d b2 = dQ.
        let d_hid = grow(&mut c.d_hid, b * e);
        let d_w2 = grow(&mut c.d_w2, b * e);
        for r in 0..b {
            let (hr, w2) = (&c.hid[r * e..(r + 1) * e], &c.w2raw[r * e..(r + 1) * e]);
            for k in 0..e {
                d_hid[r * e + k] = dout[r] * w2[k].abs();
                d_w2[r * e + k] = dout[r] * hr[k] * sgn(w2[k]);
            }
        }
        grow(&mut c.d_b2, b).copy_from_slice(dout);
        // ELU backward (from its output): d pre = d b1.
        ops::elu_bwd(&mut c.d_hid[..b * e], &c.hid[..b * e]);
        // d W1raw[i, k] = d pre_k q_i sign(W1raw); d q_i = sum_k d pre_k |W1raw[i, k]|.
        let d_w1 = grow(&mut c.d_w1, b * n * e);
        for r in 0..b {
            let dp = &c.d_hid[r * e..(r + 1) * e];
            for i in 0..n {
                let row = r * n + i;
                let w1 = &c.w1raw[row * e..(row + 1) * e];
                let qi = c.q[row];
                let mut acc = 0.0;
                for k in 0..e {
                    d_w1[row * e + k] = dp[k] * qi * sgn(w1[k]);
                    acc += dp[k] * w1[k].abs();
                }
                dq[row] = acc;
            }
        }
        ops::flops_add(b * e * (4 * n + 6));
        let sv = view(&c.s, sd, b);
        // hyper_b1: Linear(S, E).
        {
            let (dw, db) = wb_mut(grads, self.o_b1, e * sd, e);
            ops::linear_bwd(sv, self.w(params, self.o_b1, e, sd).0, view(&c.d_hid, e, b), dw, Some(db), None);
        }
        // The two-layer hypernets: Linear(Hy, dout) back to the ReLU, then Linear(S, Hy).
        let mut two = |o1: usize, o2: usize, dout_w: usize, h: &[f32], dy: &[f32]| {
            let dh = grow(&mut c.d_h, b * hy);
            {
                let (dw, db) = wb_mut(grads, o2, dout_w * hy, dout_w);
                ops::linear_bwd(
                    view(h, hy, b),
                    self.w(params, o2, dout_w, hy).0,
                    view(dy, dout_w, b),
                    dw,
                    Some(db),
                    Some((dh, Accum::Replace)),
                );
            }
            ops::relu_bwd(dh, &h[..b * hy]);
            let (dw, db) = wb_mut(grads, o1, hy * sd, hy);
            ops::linear_bwd(sv, self.w(params, o1, hy, sd).0, view(dh, hy, b), dw, Some(db), None);
        };
        two(self.o_w1a, self.o_w1b, n * e, &c.h_w1, &c.d_w1[..b * n * e]);
        two(self.o_w2a, self.o_w2b, e, &c.h_w2, &c.d_w2[..b * e]);
        two(self.o_b2a, self.o_b2b, 1, &c.h_b2, &c.d_b2[..b]);
    }
}

/// VDN's `Q_tot [B] = sum_i q [B, N]`.
pub fn vdn_fwd(q: &[f32], n: usize, out: &mut [f32]) {
    for (o, r) in out.iter_mut().zip(q.chunks_exact(n)) {
        *o = r.iter().sum();
    }
}

/// VDN's backward: `dq [B, N] = dout [B]` broadcast over the agents.
pub fn vdn_bwd(dout: &[f32], n: usize, dq: &mut [f32]) {
    for (d, r) in dout.iter().zip(dq.chunks_exact_mut(n)) {
        r.fill(*d);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::testutil::{dot, fd_check_kinked, fd_check_tensors, rand_vec};
    use rand::SeedableRng;

    #[test]
    fn qmix_backward_matches_finite_differences() {
        // Entry-wise checks take the best of three step sizes: with 7 samples, the ReLUs of
        // the hypernets and the |.| of their outputs put a kink within 1e-3 of some entry.
        let (n, sd, hy, e, b) = (3, 4, 5, 6, 7);
        let mut layout = ParamLayout::new();
        let mix = QMixer::new("mixer.", n, sd, hy, e, &mut layout);
        let mut params = vec![0.0; layout.len()];
        layout.init(&mut params, &mut rand_pcg::Pcg64Mcg::seed_from_u64(21));
        for (p, r) in params.iter_mut().zip(rand_vec(layout.len(), 2)) {
            *p += 0.2 * r; // non-zero biases
        }
        let mut q = rand_vec(b * n, 3);
        let s = rand_vec(b * sd, 4);
        let c = rand_vec(b, 5);
        let mut cache = QMixerCache::default();
        mix.forward(&params, &mut cache, &q, &s, b);
        let mut grads = vec![0.0; layout.len()];
        let mut dq = vec![0.0; b * n];
        mix.backward(&params, &mut cache, &c, &mut grads, &mut dq);
        let mut c2 = QMixerCache::default();
        let mut loss = |p: &[f32], q: &[f32]| {
            mix.forward(p, &mut c2, q, &s, b);
            dot(c2.out(), &c)
        };
        let q0 = q.clone();
        fd_check_kinked("qmix params", &mut params, &grads, 0..layout.len(), 1e-3, 5e-3, |p| loss(p, &q0));
        fd_check_tensors("qmix tensors", &layout, &mut params, &grads, 1e-2, 2e-3, |p| loss(p, &q0));
        let p0 = params.clone();
        fd_check_kinked("qmix agent values", &mut q, &dq, 0..b * n, 1e-3, 5e-3, |q| loss(&p0, q));
    }

    #[test]
    fn qmix_is_monotonic_in_every_agent_value() {
        let (n, sd, b) = (3, 4, 16);
        let mut layout = ParamLayout::new();
        let mix = QMixer::new("", n, sd, 8, 5, &mut layout);
        let mut params = vec![0.0; layout.len()];
        layout.init(&mut params, &mut rand_pcg::Pcg64Mcg::seed_from_u64(6));
        let (q, s) = (rand_vec(b * n, 7), rand_vec(b * sd, 8));
        let mut cache = QMixerCache::default();
        mix.forward(&params, &mut cache, &q, &s, b);
        let mut dq = vec![0.0; b * n];
        mix.backward(&params, &mut cache, &vec![1.0; b], &mut vec![0.0; layout.len()], &mut dq);
        assert!(dq.iter().all(|&d| d >= 0.0), "{dq:?}");
        assert!(dq.iter().any(|&d| d > 0.0));
    }

    #[test]
    fn vdn_sums_and_broadcasts() {
        let q = [1.0f32, 2.0, 3.0, -1.0, 0.5, 0.5];
        let mut out = [0.0; 2];
        vdn_fwd(&q, 3, &mut out);
        assert_eq!(out, [6.0, 0.0]);
        let mut dq = [0.0; 6];
        vdn_bwd(&[2.0, -1.0], 3, &mut dq);
        assert_eq!(dq, [2.0, 2.0, 2.0, -1.0, -1.0, -1.0]);
    }
}
