//! A stack of `count` ReLU trunks of one architecture in one flat parameter
//! buffer: one network shared by every agent (`count` 1) or one per agent
//! (`count` N), with their target copy and Adam state.
//!
//! Inputs are `t` steps (1 for the MLP variants) of agent-major blocks of `b`
//! rows, `[t, blocks, b, din]`: block `j` goes through trunk `j` when there is one
//! per block, all blocks through trunk 0 in one pass when it is shared. Recurrent
//! trunks (a GRU after the MLP) start every sequence from a zero state at step 0.

use policy::layout::ParamLayout;
use policy::optim::{clip_grad_norm, Adam};
use policy::trunk::{Activation, Trunk, TrunkCache};
use rand::SeedableRng;
use std::ops::Range;

/// `count` trunks, their parameters, targets and optimiser state.
pub struct Stack {
    /// The trunks (absolute offsets into `params`).
    pub trunks: Vec<Trunk>,
    /// Parameter range of each trunk (gradient clipping per network).
    pub ranges: Vec<Range<usize>>,
    /// Names and shapes of all tensors.
    pub layout: ParamLayout,
    /// Online parameters.
    pub params: Vec<f32>,
    /// Target parameters.
    pub target: Vec<f32>,
    /// Adam over `params`.
    pub adam: Adam,
}

/// Scratch of one pass of a [`Stack`] (one cache per trunk).
#[derive(Default)]
pub struct StackCache {
    caches: Vec<TrunkCache>,
    /// Rows per block of the last pass.
    b: usize,
    /// Blocks of the last pass.
    blocks: usize,
    /// Steps of the last pass.
    t: usize,
    /// Gather scratch (per-agent networks over several steps).
    tmp: Vec<f32>,
}

impl Stack {
    /// `count` trunks `din -> 64 ReLU -> 64 ReLU [-> GRU(64)] -> dout` (LayerNorms as
    /// [`Trunk`]), output gain `out_gain`, tensors named `{prefix}{j}.`, initialised from `seed`.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        prefix: &str,
        count: usize,
        din: usize,
        hidden: usize,
        dout: usize,
        out_gain: f32,
        recurrent: bool,
        lr: f32,
        eps: f32,
        seed: u64,
    ) -> Self {
        let mut layout = ParamLayout::new();
        let (mut trunks, mut ranges) = (Vec::new(), Vec::new());
        for j in 0..count {
            let start = layout.len();
            trunks.push(Trunk::with_activation(
                &format!("{prefix}{j}."),
                din,
                hidden,
                dout,
                out_gain,
                recurrent,
                Activation::Relu,
                &mut layout,
            ));
            ranges.push(start..layout.len());
        }
        let mut params = vec![0.0; layout.len()];
        layout.init(&mut params, &mut rand_pcg::Pcg64Mcg::seed_from_u64(seed));
        let adam = Adam::new(params.len(), lr, eps);
        Stack { trunks, ranges, target: params.clone(), params, layout, adam }
    }

    /// Input width.
    pub fn din(&self) -> usize {
        self.trunks[0].din()
    }

    /// Whether the trunks carry a GRU state.
    pub fn recurrent(&self) -> bool {
        self.trunks[0].recurrent()
    }

    /// Recurrent state width.
    pub fn hidden(&self) -> usize {
        self.trunks[0].hidden()
    }

    /// Output width.
    pub fn dout(&self) -> usize {
        self.trunks[0].dout()
    }

    /// Whether one trunk serves every block.
    pub fn shared(&self) -> bool {
        self.trunks.len() == 1
    }

    /// Network passes of an input of `blocks` blocks: 1 when shared, else one per block.
    pub fn passes(&self, blocks: usize) -> usize {
        if self.shared() {
            1
        } else {
            blocks
        }
    }

    /// Forward of `t` steps of `blocks` blocks of `b` rows, `x [t, blocks, b, din]`, with
    /// the online (`target` false) or target parameters.
    pub fn forward(&self, target: bool, c: &mut StackCache, x: &[f32], t: usize, blocks: usize, b: usize) {
        self.pass(target, c, x, t, blocks, b, None);
    }

    /// [`Stack::forward`] (`h0` None: `t` steps of every sequence from a zero state), or
    /// (`h0` Some) each of the `t * seqs` rows one step from its own state `h0[pass]`.
    #[allow(clippy::too_many_arguments)]
    fn pass(
        &self,
        target: bool,
        c: &mut StackCache,
        x: &[f32],
        t: usize,
        blocks: usize,
        b: usize,
        h0: Option<&[Vec<f32>]>,
    ) {
        let p = if target { &self.target } else { &self.params };
        let (din, hid) = (self.din(), self.trunks[0].hidden());
        assert_eq!(x.len(), t * blocks * b * din, "Stack::forward: input length");
        assert!(self.shared() || blocks == self.trunks.len(), "Stack::forward: one block per network");
        c.b = b;
        c.blocks = blocks;
        c.t = t;
        let passes = self.passes(blocks);
        c.caches.resize_with(passes.max(c.caches.len()), TrunkCache::default);
        let seqs = if self.shared() { blocks * b } else { b };
        // Trunk steps and sequences: t steps of `seqs`, or one step of `t * seqs`.
        let (steps, rows_per_step, reset, zero) = match h0 {
            None => {
                let mut reset = vec![false; t * seqs];
                reset[..seqs].fill(true);
                (t, seqs, reset, vec![0.0f32; if self.recurrent() { seqs * hid } else { 0 }])
            }
            Some(h) => {
                assert!(self.recurrent(), "Stack::forward_from: recurrent trunks only");
                assert_eq!(h.len(), passes, "Stack::forward_from: one state buffer per network pass");
                (1, t * seqs, vec![false; t * seqs], Vec::new())
            }
        };
        for j in 0..passes {
            let state: &[f32] = match h0 {
                None => &zero,
                Some(h) => {
                    assert_eq!(h[j].len(), t * seqs * hid, "Stack::forward_from: state length");
                    &h[j]
                }
            };
            let cache = &mut c.caches[j];
            let z = cache.input(t * seqs, din);
            if self.shared() {
                z.copy_from_slice(x);
            } else {
                for tt in 0..t {
                    let src = ((tt * blocks + j) * b) * din;
                    z[tt * b * din..(tt + 1) * b * din].copy_from_slice(&x[src..src + b * din]);
                }
            }
            self.trunks[j].forward(p, cache, steps, rows_per_step, &reset, 1, state);
        }
    }

    /// One step of recurrent trunks from the states `h [blocks, b, hidden]` (updated in
    /// place; zero them where an episode starts), online parameters, `x [blocks, b, din]`;
    /// outputs as after [`Stack::forward`] with one step.
    pub fn forward_step(&self, c: &mut StackCache, x: &[f32], blocks: usize, b: usize, h: &mut [f32]) {
        let hid = self.trunks[0].hidden();
        assert!(self.recurrent() && h.len() == blocks * b * hid, "Stack::forward_step: recurrent states");
        // One step of every row from its own state is `pass` with t = 1 and given states;
        // the states after it are written back in place.
        let passes = self.passes(blocks);
        let per = h.len() / passes;
        let h0: Vec<Vec<f32>> = h.chunks(per).map(<[f32]>::to_vec).collect();
        self.pass(false, c, x, 1, blocks, b, Some(&h0));
        for (j, hj) in h.chunks_mut(per).enumerate() {
            hj.copy_from_slice(c.caches[j].h_last());
        }
    }

    /// GRU states of network pass `j` (0 when shared) of the last recurrent
    /// [`Stack::forward`] of `t` steps, shifted one step: `[t, seqs, hidden]` (`seqs` =
    /// `blocks * b` rows when shared, `b` per network), row `tt` the state *before* step
    /// `tt` (zero at step 0). The `h0` of [`Stack::forward_from`] that continues every
    /// sequence of that pass at every step.
    pub fn states_before(&self, c: &StackCache, j: usize) -> Vec<f32> {
        let after = c.caches[j].states();
        let step = after.len() / c.t.max(1);
        let mut h = vec![0.0f32; after.len()];
        h[step..].copy_from_slice(&after[..after.len() - step]);
        h
    }

    /// GRU states of pass `j` of the last recurrent [`Stack::forward`], `[t, seqs,
    /// hidden]`, row `tt` the state *after* step `tt` (as [`Stack::states_before`]).
    pub fn states_after<'a>(&self, c: &'a StackCache, j: usize) -> &'a [f32] {
        c.caches[j].states()
    }

    /// One GRU step of every row of `x [t, blocks, b, din]` from its own state: row
    /// `(tt, j, r)` starts from row `(tt, r)` (per network) or `(tt, j, r)` (shared) of
    /// `h0[pass]`, laid out as [`Stack::states_before`]. Each row is its own one-step
    /// sequence, so the output at `tt` depends on step `tt`'s input and the given state
    /// only; outputs, [`Stack::backward`] and input gradients read as after a `t`-step
    /// [`Stack::forward`] (`out_at`, `dx_at`); no gradient flows into the states.
    #[allow(clippy::too_many_arguments)]
    pub fn forward_from(
        &self,
        target: bool,
        c: &mut StackCache,
        x: &[f32],
        t: usize,
        blocks: usize,
        b: usize,
        h0: &[Vec<f32>],
    ) {
        self.pass(target, c, x, t, blocks, b, Some(h0));
    }

    /// `[b, dout]` output of block `j` of the last (one-step) pass.
    pub fn out<'a>(&self, c: &'a StackCache, j: usize) -> &'a [f32] {
        self.out_at(c, 0, j)
    }

    /// `[b, dout]` output of block `j` at step `tt` of the last pass.
    pub fn out_at<'a>(&self, c: &'a StackCache, tt: usize, j: usize) -> &'a [f32] {
        let (b, d) = (c.b, self.dout());
        if self.shared() {
            let o = (tt * c.blocks + j) * b * d;
            &c.caches[0].out()[o..o + b * d]
        } else {
            &c.caches[j].out()[tt * b * d..(tt + 1) * b * d]
        }
    }

    /// Backward of the last online pass from `dout [t, blocks, b, dout]`: accumulates the
    /// parameter gradient into `grads` when given, else only the input gradient
    /// (then read by [`Stack::dx`]).
    pub fn backward(&self, c: &mut StackCache, dout: &[f32], grads: Option<&mut [f32]>) {
        let (b, d, t, blocks) = (c.b, self.dout(), c.t, c.blocks);
        assert_eq!(dout.len(), t * blocks * b * d, "Stack::backward: output gradient length");
        let mut grads = grads;
        if self.shared() {
            match grads.as_deref_mut() {
                Some(g) => self.trunks[0].backward(&self.params, &mut c.caches[0], dout, g),
                None => self.trunks[0].backward_input(&self.params, &mut c.caches[0], dout),
            }
            return;
        }
        for j in 0..blocks {
            c.tmp.resize(t * b * d, 0.0);
            for tt in 0..t {
                let src = ((tt * blocks + j) * b) * d;
                c.tmp[tt * b * d..(tt + 1) * b * d].copy_from_slice(&dout[src..src + b * d]);
            }
            match grads.as_deref_mut() {
                Some(g) => self.trunks[j].backward(&self.params, &mut c.caches[j], &c.tmp, g),
                None => self.trunks[j].backward_input(&self.params, &mut c.caches[j], &c.tmp),
            }
        }
    }

    /// `[b, din]` input gradient of block `j` (one-step pass) after [`Stack::backward`].
    pub fn dx<'a>(&self, c: &'a StackCache, j: usize) -> &'a [f32] {
        self.dx_at(c, 0, j)
    }

    /// `[b, din]` input gradient of block `j` at step `tt` after [`Stack::backward`].
    pub fn dx_at<'a>(&self, c: &'a StackCache, tt: usize, j: usize) -> &'a [f32] {
        let (b, d) = (c.b, self.din());
        if self.shared() {
            let o = (tt * c.blocks + j) * b * d;
            &c.caches[0].dz()[o..o + b * d]
        } else {
            &c.caches[j].dz()[tt * b * d..(tt + 1) * b * d]
        }
    }

    /// Clips each network's gradient to norm `max` (the authors: one optimiser per
    /// agent network), then one Adam step; returns the largest norm before clipping.
    pub fn step(&mut self, grads: &mut [f32], max: f32) -> f32 {
        let mut worst = 0.0f32;
        for r in &self.ranges {
            worst = worst.max(clip_grad_norm(&mut grads[r.clone()], max));
        }
        self.adam.step(&mut self.params, grads);
        worst
    }

    /// `target <- tau params + (1 - tau) target`.
    pub fn soft_update(&mut self, tau: f32) {
        for (t, &p) in self.target.iter_mut().zip(&self.params) {
            *t = tau * p + (1.0 - tau) * *t;
        }
    }

    /// `target <- params`.
    pub fn hard_update(&mut self) {
        self.target.copy_from_slice(&self.params);
    }
}
