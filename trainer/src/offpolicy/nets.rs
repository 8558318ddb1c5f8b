//! A stack of `count` ReLU trunks of one architecture in one flat parameter
//! buffer: one network shared by every agent (`count` 1) or one per agent
//! (`count` N), with their target copy and Adam state.
//!
//! Inputs are agent-major blocks of `b` rows: block `j` (rows `j * b .. (j + 1) * b`)
//! goes through trunk `j` when there is one per block, all blocks through trunk 0
//! in one pass when it is shared.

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
}

impl Stack {
    /// `count` trunks `din -> 64 ReLU -> 64 ReLU -> dout` (LayerNorms as [`Trunk`]),
    /// output gain `out_gain`, tensors named `{prefix}{j}.`, initialised from `seed`.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        prefix: &str,
        count: usize,
        din: usize,
        hidden: usize,
        dout: usize,
        out_gain: f32,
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
                false,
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

    /// Output width.
    pub fn dout(&self) -> usize {
        self.trunks[0].dout()
    }

    /// Whether one trunk serves every block.
    pub fn shared(&self) -> bool {
        self.trunks.len() == 1
    }

    /// Forward of `blocks` blocks of `b` rows `x [blocks * b, din]` with the online
    /// (`target` false) or target parameters.
    pub fn forward(&self, target: bool, c: &mut StackCache, x: &[f32], blocks: usize, b: usize) {
        let p = if target { &self.target } else { &self.params };
        let din = self.din();
        assert_eq!(x.len(), blocks * b * din, "Stack::forward: input length");
        c.b = b;
        c.blocks = blocks;
        let passes = if self.shared() { 1 } else { blocks };
        assert!(self.shared() || blocks == self.trunks.len(), "Stack::forward: one block per network");
        c.caches.resize_with(passes.max(c.caches.len()), TrunkCache::default);
        let rows = if self.shared() { blocks * b } else { b };
        for j in 0..passes {
            let cache = &mut c.caches[j];
            cache.input(rows, din).copy_from_slice(&x[j * rows * din..(j + 1) * rows * din]);
            self.trunks[j].forward(p, cache, 1, rows, &vec![false; rows], 1, &[]);
        }
    }

    /// `[b, dout]` output of block `j` of the last pass.
    pub fn out<'a>(&self, c: &'a StackCache, j: usize) -> &'a [f32] {
        let (b, d) = (c.b, self.dout());
        if self.shared() {
            &c.caches[0].out()[j * b * d..(j + 1) * b * d]
        } else {
            c.caches[j].out()
        }
    }

    /// Backward of the last online pass from `dout [blocks * b, dout]`: accumulates the
    /// parameter gradient into `grads` when given, else only the input gradient
    /// (then read by [`Stack::dx`]).
    pub fn backward(&self, c: &mut StackCache, dout: &[f32], grads: Option<&mut [f32]>) {
        let (b, d) = (c.b, self.dout());
        let passes = if self.shared() { 1 } else { c.blocks };
        let rows = if self.shared() { c.blocks * b } else { b };
        let mut grads = grads;
        for j in 0..passes {
            let dj = &dout[j * rows * d..(j + 1) * rows * d];
            match grads.as_deref_mut() {
                Some(g) => self.trunks[j].backward(&self.params, &mut c.caches[j], dj, g),
                None => self.trunks[j].backward_input(&self.params, &mut c.caches[j], dj),
            }
        }
    }

    /// `[b, din]` input gradient of block `j` after [`Stack::backward`].
    pub fn dx<'a>(&self, c: &'a StackCache, j: usize) -> &'a [f32] {
        let (b, d) = (c.b, self.din());
        if self.shared() {
            &c.caches[0].dz()[j * b * d..(j + 1) * b * d]
        } else {
            c.caches[j].dz()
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
