//! The MLP/GRU stack shared by every network of the project:
//! `LN -> Linear(hidden), act, LN -> Linear(hidden), act, LN -> [GRU(hidden) -> LN] -> Linear(out)`,
//! `act` tanh (MAPPO's actor and critic) or ReLU (the off-policy baselines' networks,
//! [`Activation`]).
//!
//! Shapes: rows R = T * B, time-major (row `t * B + b`), B sequences per step,
//! `din` input width, H = `hidden`, G = 3 H GRU gate width (r, z, n as PyTorch).
//! The GRU runs through time over the T steps; the state of sequence `b` is zeroed
//! before step `t` when `reset[t * (B / group) + b / group]` (a flag per `group` rows).

use crate::gnn::wb_mut;
use crate::layout::{Init, ParamLayout};
use crate::ops::{self, flops_add, sigmoid, view};
use crate::scratch::{grow, zeroed};
use faer::Accum;

/// Tanh gain of the hidden layers (authors' code: `calculate_gain('tanh')`).
pub const HIDDEN_GAIN: f32 = 5.0 / 3.0;

/// The activation after each of the two hidden linear layers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Activation {
    /// tanh, orthogonal init gain 5/3 (MAPPO, InforMARL).
    Tanh,
    /// ReLU, orthogonal init gain sqrt 2 (the off-policy baselines' `MLPBase`).
    Relu,
}

impl Activation {
    /// PyTorch's `calculate_gain` of the activation (the hidden layers' init gain).
    pub fn gain(self) -> f32 {
        match self {
            Activation::Tanh => HIDDEN_GAIN,
            Activation::Relu => std::f32::consts::SQRT_2,
        }
    }

    /// In place on pre-activations.
    fn fwd(self, x: &mut [f32]) {
        match self {
            Activation::Tanh => ops::tanh_fwd(x),
            Activation::Relu => ops::relu_fwd(x),
        }
    }

    /// `dy *= act'(.)`, from the activation's output `y`.
    fn bwd(self, dy: &mut [f32], y: &[f32]) {
        match self {
            Activation::Tanh => ops::tanh_bwd(dy, y),
            Activation::Relu => ops::relu_bwd(dy, y),
        }
    }
}

/// Architecture and parameter offsets of one MLP/GRU stack with an output head.
#[derive(Clone, Debug)]
pub struct Trunk {
    pub(crate) din: usize,
    pub(crate) hid: usize,
    pub(crate) dout: usize,
    pub(crate) recurrent: bool,
    pub(crate) act: Activation,
    pub(crate) o_g0: usize,
    pub(crate) o_w1: usize,
    pub(crate) o_g1: usize,
    pub(crate) o_w2: usize,
    pub(crate) o_g2: usize,
    /// GRU `weight_ih [G, H]`, `bias_ih`, `weight_hh [G, H]`, `bias_hh`, adjacent.
    pub(crate) o_wih: usize,
    pub(crate) o_whh: usize,
    pub(crate) o_g3: usize,
    pub(crate) o_wo: usize,
}

/// Activations of one trunk pass (grows to the largest batch, then allocates nothing).
#[derive(Default, Debug)]
pub struct TrunkCache {
    rows: usize,
    din: usize,
    out_width: usize,
    t: usize,
    b: usize,
    group: usize,
    reset: Vec<bool>,
    /// `[R, din]` input.
    pub(crate) z: Vec<f32>,
    x0: Vec<f32>,
    xh0: Vec<f32>,
    rs0: Vec<f32>,
    a1: Vec<f32>,
    x1: Vec<f32>,
    xh1: Vec<f32>,
    rs1: Vec<f32>,
    a2: Vec<f32>,
    x2: Vec<f32>,
    xh2: Vec<f32>,
    rs2: Vec<f32>,
    /// `[R, G]` input projections `W_ih x + b_ih`.
    gi: Vec<f32>,
    /// `[R, G]` recurrent projections `W_hh h + b_hh`.
    gh: Vec<f32>,
    /// `[R, G]` gate values r, z, n.
    gates: Vec<f32>,
    /// `[R, H]` previous state fed to each step (after resets).
    hp: Vec<f32>,
    /// `[R, H]` GRU outputs.
    hs: Vec<f32>,
    x3: Vec<f32>,
    xh3: Vec<f32>,
    rs3: Vec<f32>,
    /// `[R, dout]` head output.
    pub(crate) out: Vec<f32>,
    /// `[B, H]` state after the last step.
    h_last: Vec<f32>,
    /// Valid length of `h_last` (0 when not recurrent).
    h_len: usize,
    // backward scratch
    /// Gain and bias gradients of the LayerNorms when the parameter gradient is not wanted.
    sink: Vec<f32>,
    d1: Vec<f32>,
    d2: Vec<f32>,
    dgi: Vec<f32>,
    dgh: Vec<f32>,
    carry: Vec<f32>,
    /// `[R, din]` input gradient after [`Trunk::backward`].
    pub(crate) dz: Vec<f32>,
}

impl TrunkCache {
    /// `[B, H]` recurrent state after the last step (empty when not recurrent).
    pub fn h_last(&self) -> &[f32] {
        &self.h_last[..self.h_len]
    }

    /// Makes room for an `[rows, din]` input and returns it to be filled before [`Trunk::forward`].
    pub fn input(&mut self, rows: usize, din: usize) -> &mut [f32] {
        grow(&mut self.z, rows * din)
    }

    /// `[R, dout]` head output of the last forward pass.
    pub fn out(&self) -> &[f32] {
        &self.out[..self.rows * self.out_width]
    }

    /// `[R, H]` GRU state after each step of the last forward pass (row `t * B + b`:
    /// sequence b after step t; empty when not recurrent). Feeding row `t * B + b` as
    /// `h0` of a one-step pass continues sequence b from step t.
    pub fn states(&self) -> &[f32] {
        if self.h_len == 0 {
            &[]
        } else {
            &self.hs[..self.rows * (self.h_len / self.b)]
        }
    }

    /// `[R, din]` gradient with respect to the input after [`Trunk::backward`] or
    /// [`Trunk::backward_input`].
    pub fn dz(&self) -> &[f32] {
        &self.dz[..self.rows * self.din]
    }
}

impl Trunk {
    /// Adds the trunk's tensors (names start with `prefix`) to `layout`; tanh hidden layers.
    pub fn new(
        prefix: &str,
        din: usize,
        hid: usize,
        dout: usize,
        out_gain: f32,
        recurrent: bool,
        layout: &mut ParamLayout,
    ) -> Self {
        Self::with_activation(prefix, din, hid, dout, out_gain, recurrent, Activation::Tanh, layout)
    }

    /// [`Trunk::new`] with the hidden layers' activation `act` (their init gain is `act`'s).
    #[allow(clippy::too_many_arguments)]
    pub fn with_activation(
        prefix: &str,
        din: usize,
        hid: usize,
        dout: usize,
        out_gain: f32,
        recurrent: bool,
        act: Activation,
        layout: &mut ParamLayout,
    ) -> Self {
        let p = |s: &str| format!("{prefix}{s}");
        let hidden_gain = act.gain();
        let o_g0 = layout.add(p("base.norm0.weight"), &[din], Init::Ones);
        layout.add(p("base.norm0.bias"), &[din], Init::Zeros);
        let o_w1 = layout.add(p("base.fc1.weight"), &[hid, din], Init::Orthogonal(hidden_gain));
        layout.add(p("base.fc1.bias"), &[hid], Init::Zeros);
        let o_g1 = layout.add(p("base.norm1.weight"), &[hid], Init::Ones);
        layout.add(p("base.norm1.bias"), &[hid], Init::Zeros);
        let o_w2 = layout.add(p("base.fc2.weight"), &[hid, hid], Init::Orthogonal(hidden_gain));
        layout.add(p("base.fc2.bias"), &[hid], Init::Zeros);
        let o_g2 = layout.add(p("base.norm2.weight"), &[hid], Init::Ones);
        layout.add(p("base.norm2.bias"), &[hid], Init::Zeros);
        let (mut o_wih, mut o_whh, mut o_g3) = (0, 0, 0);
        if recurrent {
            o_wih = layout.add(p("rnn.weight_ih"), &[3 * hid, hid], Init::Orthogonal(1.0));
            layout.add(p("rnn.bias_ih"), &[3 * hid], Init::Zeros);
            o_whh = layout.add(p("rnn.weight_hh"), &[3 * hid, hid], Init::Orthogonal(1.0));
            layout.add(p("rnn.bias_hh"), &[3 * hid], Init::Zeros);
            o_g3 = layout.add(p("rnn.norm.weight"), &[hid], Init::Ones);
            layout.add(p("rnn.norm.bias"), &[hid], Init::Zeros);
        }
        let o_wo = layout.add(p("head.weight"), &[dout, hid], Init::Orthogonal(out_gain));
        layout.add(p("head.bias"), &[dout], Init::Zeros);
        Trunk { din, hid, dout, recurrent, act, o_g0, o_w1, o_g1, o_w2, o_g2, o_wih, o_whh, o_g3, o_wo }
    }

    /// Input width.
    pub fn din(&self) -> usize {
        self.din
    }

    /// Hidden width (and GRU state width).
    pub fn hidden(&self) -> usize {
        self.hid
    }

    /// Output width of the head.
    pub fn dout(&self) -> usize {
        self.dout
    }

    /// Whether a GRU sits between the MLP and the head.
    pub fn recurrent(&self) -> bool {
        self.recurrent
    }

    /// The hidden layers' activation.
    pub fn activation(&self) -> Activation {
        self.act
    }

    /// Forward over `t` steps of `b` sequences; the input `[t * b, din]` must already be in
    /// `c.z` (see [`TrunkCache::input`]). `reset` has one flag per `group` rows of a step;
    /// `h0 [b, hidden]` is the state before step 0 (ignored when not recurrent).
    #[allow(clippy::too_many_arguments)]
    pub fn forward(
        &self,
        params: &[f32],
        c: &mut TrunkCache,
        t: usize,
        b: usize,
        reset: &[bool],
        group: usize,
        h0: &[f32],
    ) {
        let (din, hid, rows) = (self.din, self.hid, t * b);
        let pr = |o: usize, n: usize| &params[o..o + n];
        c.rows = rows;
        c.din = din;
        c.out_width = self.dout;
        c.t = t;
        c.b = b;
        c.group = group;
        c.reset.clear();
        c.reset.extend_from_slice(reset);
        assert!(group > 0 && b / group * group == b && reset.len() == t * (b / group), "trunk: reset flags shape");
        c.h_len = if self.recurrent { b * hid } else { 0 };
        let (x0, xh0, rs0) = (grow(&mut c.x0, rows * din), grow(&mut c.xh0, rows * din), grow(&mut c.rs0, rows));
        ops::layernorm_fwd(&c.z, din, pr(self.o_g0, din), pr(self.o_g0 + din, din), x0, xh0, rs0);
        let a1 = grow(&mut c.a1, rows * hid);
        ops::linear_fwd(view(&c.x0, din, rows), pr(self.o_w1, hid * din), Some(pr(self.o_w1 + hid * din, hid)), a1);
        self.act.fwd(a1);
        let (x1, xh1, rs1) = (grow(&mut c.x1, rows * hid), grow(&mut c.xh1, rows * hid), grow(&mut c.rs1, rows));
        ops::layernorm_fwd(&c.a1, hid, pr(self.o_g1, hid), pr(self.o_g1 + hid, hid), x1, xh1, rs1);
        let a2 = grow(&mut c.a2, rows * hid);
        ops::linear_fwd(view(&c.x1, hid, rows), pr(self.o_w2, hid * hid), Some(pr(self.o_w2 + hid * hid, hid)), a2);
        self.act.fwd(a2);
        let (x2, xh2, rs2) = (grow(&mut c.x2, rows * hid), grow(&mut c.xh2, rows * hid), grow(&mut c.rs2, rows));
        ops::layernorm_fwd(&c.a2, hid, pr(self.o_g2, hid), pr(self.o_g2 + hid, hid), x2, xh2, rs2);
        let head_in: &[f32] = if self.recurrent {
            crate::with_avx2!(self.gru_fwd(params, c, h0));
            let (x3, xh3, rs3) = (grow(&mut c.x3, rows * hid), grow(&mut c.xh3, rows * hid), grow(&mut c.rs3, rows));
            ops::layernorm_fwd(&c.hs, hid, pr(self.o_g3, hid), pr(self.o_g3 + hid, hid), x3, xh3, rs3);
            &c.x3
        } else {
            &c.x2
        };
        let out = grow(&mut c.out, rows * self.dout);
        ops::linear_fwd(
            view(head_in, hid, rows),
            pr(self.o_wo, self.dout * hid),
            Some(pr(self.o_wo + self.dout * hid, self.dout)),
            out,
        );
    }

    /// True when the state of row `bb` (of `b` per step, one flag per `group`) is zeroed
    /// before step `tt`.
    #[inline]
    fn is_reset(reset: &[bool], b: usize, group: usize, tt: usize, bb: usize) -> bool {
        reset[tt * (b / group) + bb / group]
    }

    /// GRU through time (PyTorch equations) from `c.x2`, state `h0 [B, H]`.
    #[inline(always)]
    fn gru_fwd(&self, params: &[f32], c: &mut TrunkCache, h0: &[f32]) {
        let (hid, rows, t, b) = (self.hid, c.rows, c.t, c.b);
        let g = 3 * hid;
        assert_eq!(h0.len(), b * hid, "recurrent state h0 length: expected [{b}, {hid}]");
        let wih = &params[self.o_wih..self.o_wih + g * hid];
        let bih = &params[self.o_wih + g * hid..self.o_wih + g * hid + g];
        let whh = &params[self.o_whh..self.o_whh + g * hid];
        let bhh = &params[self.o_whh + g * hid..self.o_whh + g * hid + g];
        let gi = grow(&mut c.gi, rows * g);
        ops::linear_fwd(view(&c.x2, hid, rows), wih, Some(bih), gi);
        grow(&mut c.gh, rows * g);
        grow(&mut c.gates, rows * g);
        grow(&mut c.hp, rows * hid);
        grow(&mut c.hs, rows * hid);
        for tt in 0..t {
            let r0 = tt * b;
            for bb in 0..b {
                let reset = Self::is_reset(&c.reset, b, c.group, tt, bb);
                let dst = &mut c.hp[(r0 + bb) * hid..(r0 + bb + 1) * hid];
                if reset {
                    dst.fill(0.0);
                } else if tt == 0 {
                    dst.copy_from_slice(&h0[bb * hid..(bb + 1) * hid]);
                } else {
                    dst.copy_from_slice(&c.hs[(r0 - b + bb) * hid..(r0 - b + bb + 1) * hid]);
                }
            }
            ops::linear_fwd(view(&c.hp[r0 * hid..], hid, b), whh, Some(bhh), &mut c.gh[r0 * g..(r0 + b) * g]);
            for row in r0..r0 + b {
                let (gir, ghr) = (&c.gi[row * g..(row + 1) * g], &c.gh[row * g..(row + 1) * g]);
                let gates = &mut c.gates[row * g..(row + 1) * g];
                let hp = &c.hp[row * hid..(row + 1) * hid];
                let hs = &mut c.hs[row * hid..(row + 1) * hid];
                // Per-gate slices of exactly `hid` elements: no bounds checks, so the loop
                // vectorises whole (indexing `gir[hid + j]` kept part of it scalar).
                let (gr, gz, gn) = (&gir[..hid], &gir[hid..2 * hid], &gir[2 * hid..3 * hid]);
                let (hr, hz, hn) = (&ghr[..hid], &ghr[hid..2 * hid], &ghr[2 * hid..3 * hid]);
                let (ra, rest) = gates.split_at_mut(hid);
                let (za, na) = rest.split_at_mut(hid);
                let na = &mut na[..hid];
                for j in 0..hid {
                    let r = sigmoid(gr[j] + hr[j]);
                    let z = sigmoid(gz[j] + hz[j]);
                    let n = crate::ops::tanh(gn[j] + r * hn[j]);
                    ra[j] = r;
                    za[j] = z;
                    na[j] = n;
                    hs[j] = (1.0 - z) * n + z * hp[j];
                }
            }
        }
        flops_add(rows * hid * 40);
        let last = grow(&mut c.h_last, b * hid);
        if t > 0 {
            last.copy_from_slice(&c.hs[(rows - b) * hid..rows * hid]);
        } else {
            last.copy_from_slice(h0);
        }
    }

    /// Backward from `dout [R, dout]`; accumulates into `grads`, leaves the input gradient
    /// `[R, din]` in `c.dz`.
    pub fn backward(&self, params: &[f32], c: &mut TrunkCache, dout: &[f32], grads: &mut [f32]) {
        self.backward_opt(params, c, dout, Some(grads));
    }

    /// The input gradient `[R, din]` only (in [`TrunkCache::dz`]): the backward of a network
    /// whose parameters are held fixed (a critic differentiated with respect to its
    /// action input), without the weight-gradient products.
    pub fn backward_input(&self, params: &[f32], c: &mut TrunkCache, dout: &[f32]) {
        self.backward_opt(params, c, dout, None);
    }

    fn backward_opt(&self, params: &[f32], c: &mut TrunkCache, dout: &[f32], mut grads: Option<&mut [f32]>) {
        let (din, hid, rows, dn) = (self.din, self.hid, c.rows, self.dout);
        assert_eq!(dout.len(), rows * dn, "trunk backward: output gradient length");
        let pr = |o: usize, n: usize| &params[o..o + n];
        let head_in: &[f32] = if self.recurrent { &c.x3 } else { &c.x2 };
        let d1 = grow(&mut c.d1, rows * hid);
        lin_bwd(
            view(head_in, hid, rows),
            pr(self.o_wo, dn * hid),
            view(dout, dn, rows),
            &mut grads,
            self.o_wo,
            Some((d1, Accum::Replace)),
        );
        // c.d1 = d(x2) after this block
        if self.recurrent {
            let dhs = grow(&mut c.d2, rows * hid);
            let (dg, db) = ln_grads(&mut grads, &mut c.sink, self.o_g3, hid);
            ops::layernorm_bwd(&c.d1[..rows * hid], hid, pr(self.o_g3, hid), &c.xh3, &c.rs3[..rows], dhs, dg, db);
            crate::with_avx2!(self.gru_bwd(params, c, &mut grads));
        }
        let da2 = grow(&mut c.d2, rows * hid);
        {
            let (dg, db) = ln_grads(&mut grads, &mut c.sink, self.o_g2, hid);
            ops::layernorm_bwd(&c.d1[..rows * hid], hid, pr(self.o_g2, hid), &c.xh2, &c.rs2[..rows], da2, dg, db);
        }
        self.act.bwd(da2, &c.a2[..rows * hid]);
        let dx1 = grow(&mut c.d1, rows * hid);
        lin_bwd(
            view(&c.x1, hid, rows),
            pr(self.o_w2, hid * hid),
            view(&c.d2, hid, rows),
            &mut grads,
            self.o_w2,
            Some((dx1, Accum::Replace)),
        );
        let da1 = grow(&mut c.d2, rows * hid);
        {
            let (dg, db) = ln_grads(&mut grads, &mut c.sink, self.o_g1, hid);
            ops::layernorm_bwd(&c.d1[..rows * hid], hid, pr(self.o_g1, hid), &c.xh1, &c.rs1[..rows], da1, dg, db);
        }
        self.act.bwd(da1, &c.a1[..rows * hid]);
        let dx0 = grow(&mut c.d1, rows * din);
        lin_bwd(
            view(&c.x0, din, rows),
            pr(self.o_w1, hid * din),
            view(&c.d2, hid, rows),
            &mut grads,
            self.o_w1,
            Some((dx0, Accum::Replace)),
        );
        let dz = grow(&mut c.dz, rows * din);
        let (dg, db) = ln_grads(&mut grads, &mut c.sink, self.o_g0, din);
        ops::layernorm_bwd(&c.d1[..rows * din], din, pr(self.o_g0, din), &c.xh0, &c.rs0[..rows], dz, dg, db);
    }

    /// GRU backward through time: reads `c.d2 = dL/dhs [R, H]`, writes `c.d1 = dL/dx2 [R, H]`.
    #[inline(always)]
    fn gru_bwd(&self, params: &[f32], c: &mut TrunkCache, grads: &mut Option<&mut [f32]>) {
        let (hid, rows, t, b) = (self.hid, c.rows, c.t, c.b);
        let g = 3 * hid;
        let wih = &params[self.o_wih..self.o_wih + g * hid];
        let whh = &params[self.o_whh..self.o_whh + g * hid];
        let dgi = grow(&mut c.dgi, rows * g);
        let dgh = grow(&mut c.dgh, rows * g);
        let carry = zeroed(&mut c.carry, b * hid);
        for tt in (0..t).rev() {
            let r0 = tt * b;
            for bb in 0..b {
                let row = r0 + bb;
                let gates = &c.gates[row * g..(row + 1) * g];
                let ghr = &c.gh[row * g..(row + 1) * g];
                let hp = &c.hp[row * hid..(row + 1) * hid];
                let dhs = &c.d2[row * hid..(row + 1) * hid];
                let cr = &mut carry[bb * hid..(bb + 1) * hid];
                let (dgir, dghr) = (&mut dgi[row * g..(row + 1) * g], &mut dgh[row * g..(row + 1) * g]);
                // (exact-length slices as in the forward pass)
                let (ga, gb, gc) = (&gates[..hid], &gates[hid..2 * hid], &gates[2 * hid..3 * hid]);
                let hn = &ghr[2 * hid..3 * hid];
                let (dir, rest) = dgir.split_at_mut(hid);
                let (diz, din_) = rest.split_at_mut(hid);
                let din_ = &mut din_[..hid];
                let (dhr, rest) = dghr.split_at_mut(hid);
                let (dhz, dhn) = rest.split_at_mut(hid);
                let dhn = &mut dhn[..hid];
                for j in 0..hid {
                    let (r, z, n) = (ga[j], gb[j], gc[j]);
                    let dh = dhs[j] + cr[j];
                    let dn = dh * (1.0 - z);
                    let dzv = dh * (hp[j] - n);
                    cr[j] = dh * z; // direct path to h_{t-1}
                    let dan = dn * (1.0 - n * n);
                    let dr = dan * hn[j];
                    let dar = dr * r * (1.0 - r);
                    let daz = dzv * z * (1.0 - z);
                    dir[j] = dar;
                    diz[j] = daz;
                    din_[j] = dan;
                    dhr[j] = dar;
                    dhz[j] = daz;
                    dhn[j] = dan * r;
                }
            }
            // carry += dgh_t W_hh; rows whose state was reset do not reach h_{t-1}.
            ops::linear_dx(whh, hid, view(&dgh[r0 * g..(r0 + b) * g], g, b), carry, Accum::Add);
            for bb in 0..b {
                if Self::is_reset(&c.reset, b, c.group, tt, bb) {
                    carry[bb * hid..(bb + 1) * hid].fill(0.0);
                }
            }
        }
        flops_add(rows * hid * 25);
        lin_bwd(view(&c.hp, hid, rows), whh, view(&c.dgh, g, rows), grads, self.o_whh, None);
        let dx2 = grow(&mut c.d1, rows * hid);
        lin_bwd(view(&c.x2, hid, rows), wih, view(&c.dgi, g, rows), grads, self.o_wih, Some((dx2, Accum::Replace)));
    }
}

/// A linear layer's backward with its weight `[dout, din]` and bias at offset `o` of
/// `grads` (accumulated when given) and the input gradient `dx` (when given).
fn lin_bwd(
    x: faer::MatRef<'_, f32>,
    w: &[f32],
    dy: faer::MatRef<'_, f32>,
    grads: &mut Option<&mut [f32]>,
    o: usize,
    dx: Option<(&mut [f32], Accum)>,
) {
    let (din, dout) = (x.nrows(), dy.nrows());
    match grads {
        Some(g) => {
            let (dw, db) = wb_mut(g, o, dout * din, dout);
            ops::linear_bwd(x, w, dy, dw, Some(db), dx);
        }
        None => {
            if let Some((dx, acc)) = dx {
                ops::linear_dx(w, din, dy, dx, acc);
            }
        }
    }
}

/// Where a LayerNorm of width `w` at offset `o` accumulates its gain and bias gradients:
/// `grads`, or (not wanted) a zeroed scratch.
fn ln_grads<'a>(
    grads: &'a mut Option<&mut [f32]>,
    sink: &'a mut Vec<f32>,
    o: usize,
    w: usize,
) -> (&'a mut [f32], &'a mut [f32]) {
    match grads {
        Some(g) => wb_mut(g, o, w, w),
        None => crate::scratch::zeroed(sink, 2 * w).split_at_mut(w),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::testutil::{dot, fd_check, fd_check_tensors, rand_vec};
    use rand::SeedableRng;

    fn check(recurrent: bool, seed: u64) {
        check_act(recurrent, Activation::Tanh, seed)
    }

    fn check_act(recurrent: bool, act: Activation, seed: u64) {
        let (din, hid, dout, t, b, group) = (5, 6, 3, 4, 4, 2);
        let mut layout = ParamLayout::new();
        let trunk = Trunk::with_activation("", din, hid, dout, 1.0, recurrent, act, &mut layout);
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
        let mut params = vec![0.0; layout.len()];
        layout.init(&mut params, &mut rng);
        for (p, r) in params.iter_mut().zip(rand_vec(layout.len(), seed + 1)) {
            *p += 0.1 * r;
        }
        let rows = t * b;
        let mut z = rand_vec(rows * din, seed + 2);
        // one flag per group of 2 rows; a reset inside the sequence and one at its start
        let reset: Vec<bool> = (0..t * (b / group)).map(|k| k == 0 || k == 5).collect();
        let h0 = if recurrent { rand_vec(b * hid, seed + 3) } else { vec![] };
        let c = rand_vec(rows * dout, seed + 4);
        let mut cache = TrunkCache::default();
        cache.input(rows, din).copy_from_slice(&z);
        trunk.forward(&params, &mut cache, t, b, &reset, group, &h0);
        let mut grads = vec![0.0; layout.len()];
        trunk.backward(&params, &mut cache, &c, &mut grads);
        let dz = cache.dz[..rows * din].to_vec();
        let mut c2 = TrunkCache::default();
        let mut loss = |p: &[f32], z: &[f32]| {
            c2.input(rows, din).copy_from_slice(z);
            trunk.forward(p, &mut c2, t, b, &reset, group, &h0);
            dot(&c2.out[..rows * dout], &c)
        };
        let z0 = z.clone();
        fd_check("trunk params", &mut params, &grads, 0..layout.len(), 1e-3, 5e-3, |p| loss(p, &z0));
        fd_check_tensors("trunk tensors", &layout, &mut params, &grads, 1e-2, 2e-3, |p| loss(p, &z0));
        let p0 = params.clone();
        fd_check("trunk input", &mut z, &dz, 0..rows * din, 1e-3, 5e-3, |z| loss(&p0, z));
        // The input-only backward gives the same input gradient.
        let mut c3 = TrunkCache::default();
        c3.input(rows, din).copy_from_slice(&z);
        trunk.forward(&p0, &mut c3, t, b, &reset, group, &h0);
        trunk.backward_input(&p0, &mut c3, &c);
        assert_eq!(c3.dz(), &dz[..]);
    }

    #[test]
    fn relu_trunks_backward_matches_finite_differences() {
        // ReLU kinks: the entry-wise tolerance holds away from them (random inputs rarely sit on one).
        check_act(true, Activation::Relu, 31);
        check_act(false, Activation::Relu, 32);
    }

    #[test]
    fn a_one_step_pass_from_a_stored_state_continues_the_sequence() {
        // Row t * B + b of `states()` fed as h0 with the input of step t + 1 gives the
        // output the whole sequence gave at step t + 1 (the recurrent critic's branch).
        let (din, hid, dout, t, b) = (3, 5, 2, 4, 3);
        let mut layout = ParamLayout::new();
        let trunk = Trunk::with_activation("", din, hid, dout, 1.0, true, Activation::Relu, &mut layout);
        let mut params = vec![0.0; layout.len()];
        layout.init(&mut params, &mut rand_pcg::Pcg64Mcg::seed_from_u64(9));
        let z = rand_vec(t * b * din, 10);
        let mut reset = vec![false; t * b];
        reset[..b].fill(true);
        let mut full = TrunkCache::default();
        full.input(t * b, din).copy_from_slice(&z);
        trunk.forward(&params, &mut full, t, b, &reset, 1, &vec![0.0; b * hid]);
        let rows = (t - 1) * b;
        let mut step = TrunkCache::default();
        step.input(rows, din).copy_from_slice(&z[b * din..]);
        let h0 = full.states()[..rows * hid].to_vec();
        trunk.forward(&params, &mut step, 1, rows, &vec![false; rows], 1, &h0);
        for (a, e) in step.out().iter().zip(&full.out()[b * dout..]) {
            assert!((a - e).abs() < 1e-6, "{a} vs {e}");
        }
    }

    #[test]
    fn gru_trunk_backward_through_time_matches_finite_differences() {
        check(true, 21);
    }

    #[test]
    fn feed_forward_trunk_backward_matches_finite_differences() {
        check(false, 22);
    }

    #[test]
    fn reset_zeroes_the_state_before_its_step() {
        // With a reset at step 0, h0 must not matter.
        let (din, hid, t, b) = (3, 4, 2, 2);
        let mut layout = ParamLayout::new();
        let trunk = Trunk::new("", din, hid, 2, 1.0, true, &mut layout);
        let mut params = vec![0.0; layout.len()];
        layout.init(&mut params, &mut rand_pcg::Pcg64Mcg::seed_from_u64(5));
        let z = rand_vec(t * b * din, 6);
        let run = |h0: &[f32], reset: &[bool]| {
            let mut c = TrunkCache::default();
            c.input(t * b, din).copy_from_slice(&z);
            trunk.forward(&params, &mut c, t, b, reset, 1, h0);
            c.out[..t * b * 2].to_vec()
        };
        let (ha, hb) = (rand_vec(b * hid, 7), rand_vec(b * hid, 8));
        assert_eq!(run(&ha, &[true, true, false, false]), run(&hb, &[true, true, false, false]));
        assert_ne!(run(&ha, &[false; 4]), run(&hb, &[false; 4]));
    }
}
