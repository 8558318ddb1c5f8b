//! The graph network over one [`GraphBatch`]: layer 0 (EmbedConv) and L UniMP /
//! TransformerConv layers, batched over all receivers of all world instances,
//! forward and backward next to each other (docs/DESIGN.md section 1).
//!
//! Shapes: R receivers (agents of all instances), E edges, D = C = `gnn_hidden`,
//! H heads, HC = H * C, de edge-feature width, d0 = 6 + type_embed + de layer-0 input,
//! PW = 3 HC + C stacked query/key/value/skip outputs. Goals and obstacles have no
//! incoming edges: their state at every layer is a 2-row table `ht [2, C]`
//! (row 0 goal, row 1 obstacle) that depends on the weights only.

use crate::config::{EdgeFeatures, EntityState0, Layer0Agg, ModelConfig};
use crate::layout::{Init, ParamLayout};
use crate::ops::{self, flops_add, view};
use crate::scratch::{grow, grow_u32, zeroed};
use faer::Accum;
use shm_types::graph::NOT_AGENT;
use shm_types::{GraphBatch, EDGE_FEAT_DIM, NUM_ENTITY_TYPES, TYPE_AGENT};

/// Calls `$body!(C, H, DE)` with the compile-time shape of `$gnn`'s attention layers: the
/// default shapes (16 channels, 3 heads, edge width 1 or 3) get their own instance, any
/// other shape the general one (all 0, read at run time; [`Gnn::dims`]).
macro_rules! for_conv_shape {
    ($gnn:expr, $body:ident) => {
        match ($gnn.hid, $gnn.heads, $gnn.de()) {
            (16, 3, 1) => $body!(16, 3, 1),
            (16, 3, 3) => $body!(16, 3, 3),
            _ => $body!(0, 0, 0),
        }
    };
}

/// Number of non-agent entity types with a state table row (goal, obstacle).
pub const ENTITY_ROWS: usize = 2;

/// Offsets of one TransformerConv layer's parameters.
#[derive(Clone, Debug)]
pub(crate) struct ConvOffsets {
    /// Stacked `[query; key; value; skip]` weights `[PW, D]`.
    pub w: usize,
    /// Stacked biases `[PW]` (directly after `w`).
    pub b: usize,
    /// Edge projection `[HC, de]`, no bias.
    pub we: usize,
}

/// Architecture and parameter offsets of one GNN (the actor and the critic each own one).
#[derive(Clone, Debug)]
pub struct Gnn {
    pub(crate) hid: usize,
    pub(crate) heads: usize,
    pub(crate) emb: usize,
    pub(crate) d0: usize,
    pub(crate) edge_features: EdgeFeatures,
    pub(crate) layer0_agg: Layer0Agg,
    pub(crate) o_emb: usize,
    pub(crate) o_w1: usize,
    pub(crate) o_b1: usize,
    pub(crate) o_g1: usize,
    pub(crate) o_be1: usize,
    pub(crate) o_w2: usize,
    pub(crate) o_b2: usize,
    pub(crate) o_g2: usize,
    pub(crate) o_be2: usize,
    pub(crate) o_state0: Option<usize>,
    /// Layer-0 attention-pooling vector `[C]` (Layer0Agg::Attention only).
    pub(crate) o_attn0: Option<usize>,
    pub(crate) convs: Vec<ConvOffsets>,
}

/// Per-layer activations of one TransformerConv layer.
#[derive(Default, Debug)]
struct ConvCache {
    /// `[R, PW]` agents' stacked projections.
    p: Vec<f32>,
    /// `[2, PW]` entity rows' stacked projections.
    pt: Vec<f32>,
    /// `[E, H]` attention weights.
    att: Vec<f32>,
    /// `[R, C]` output `h^l` of the agents.
    out: Vec<f32>,
    /// `[2, C]` output `h^l` of goal / obstacle.
    out_t: Vec<f32>,
}

/// Activations and scratch of one GNN pass (grows to the largest batch, then allocates nothing).
#[derive(Default, Debug)]
pub struct GnnCache {
    r: usize,
    e: usize,
    hid: usize,
    offsets: Vec<u32>,
    recv: Vec<u32>,
    src: Vec<u32>,
    ty: Vec<u8>,
    /// `[E, de]` edge features.
    ef: Vec<f32>,
    /// `[E, d0]` layer-0 inputs.
    u: Vec<f32>,
    r1: Vec<f32>,
    xh1: Vec<f32>,
    rs1: Vec<f32>,
    n1: Vec<f32>,
    r2: Vec<f32>,
    xh2: Vec<f32>,
    rs2: Vec<f32>,
    m: Vec<f32>,
    /// `[E]` layer-0 attention-pooling weights (Layer0Agg::Attention).
    a0: Vec<f32>,
    /// `[R, C]` layer-0 output of the agents.
    h0: Vec<f32>,
    /// `[2, C]` layer-0 state of goal / obstacle.
    h0t: Vec<f32>,
    convs: Vec<ConvCache>,
    /// Per-receiver scratch of the attention layers' forward pass.
    rx: Vec<f32>,
    // backward scratch
    dh: Vec<f32>,
    dht: Vec<f32>,
    dh2: Vec<f32>,
    dht2: Vec<f32>,
    dp: Vec<f32>,
    dpt: Vec<f32>,
    dbuf: Vec<f32>,
    dkv: Vec<f32>,
    de1: Vec<f32>,
    de2: Vec<f32>,
    du: Vec<f32>,
    dw0: Vec<f32>,
}

impl GnnCache {
    /// The agents' final states `x_agg = h^L`, `[R, gnn_hidden]`, after [`Gnn::forward`].
    pub fn out(&self, gnn: &Gnn) -> &[f32] {
        let n = self.r * gnn.hid;
        match self.convs.len() {
            0 => &self.h0[..n],
            l => &self.convs[l - 1].out[..n],
        }
    }

    /// The agents' states after layer `l` of the last forward pass, `[R, gnn_hidden]`:
    /// `l = 0` the layer-0 sum, `1..=L` the attention layers (`L` = [`Self::out`]).
    pub fn layer(&self, l: usize) -> &[f32] {
        let n = self.r * self.hid;
        match l {
            0 => &self.h0[..n],
            l => &self.convs[l - 1].out[..n],
        }
    }

    /// Number of receivers of the last forward pass.
    pub fn receivers(&self) -> usize {
        self.r
    }

    /// Number of edges of the last forward pass.
    pub fn edges(&self) -> usize {
        self.e
    }
}

/// Splits `buf` at `at` to borrow a weight and the bias right after it.
#[inline]
pub(crate) fn wb_mut(buf: &mut [f32], w: usize, nw: usize, nb: usize) -> (&mut [f32], &mut [f32]) {
    let (a, b) = buf[w..w + nw + nb].split_at_mut(nw);
    (a, b)
}

impl Gnn {
    /// Adds the GNN's tensors (names start with `prefix`) to `layout`.
    pub fn new(cfg: &ModelConfig, prefix: &str, layout: &mut ParamLayout) -> Self {
        let (hid, heads, emb) = (cfg.gnn_hidden, cfg.heads, cfg.type_embed);
        let de = cfg.edge_features.dim();
        let d0 = cfg.layer0_in();
        let relu_gain = std::f32::consts::SQRT_2;
        let p = |s: &str| format!("{prefix}gnn.{s}");
        let o_emb = layout.add(p("type_embedding"), &[NUM_ENTITY_TYPES, emb], Init::Normal(1.0));
        let o_w1 = layout.add(p("embed.lin1.weight"), &[hid, d0], Init::Orthogonal(relu_gain));
        let o_b1 = layout.add(p("embed.lin1.bias"), &[hid], Init::Zeros);
        let o_g1 = layout.add(p("embed.norm1.weight"), &[hid], Init::Ones);
        let o_be1 = layout.add(p("embed.norm1.bias"), &[hid], Init::Zeros);
        let o_w2 = layout.add(p("embed.lin2.weight"), &[hid, hid], Init::Orthogonal(relu_gain));
        let o_b2 = layout.add(p("embed.lin2.bias"), &[hid], Init::Zeros);
        let o_g2 = layout.add(p("embed.norm2.weight"), &[hid], Init::Ones);
        let o_be2 = layout.add(p("embed.norm2.bias"), &[hid], Init::Zeros);
        let o_state0 = match cfg.entity_state0 {
            EntityState0::Zero => None,
            EntityState0::PerType => Some(layout.add(p("entity_state0"), &[ENTITY_ROWS, hid], Init::Normal(1.0))),
        };
        let o_attn0 =
            (cfg.layer0_agg == Layer0Agg::Attention).then(|| layout.add(p("embed.attn.weight"), &[hid], Init::Zeros));
        let hc = heads * hid;
        let mut convs = Vec::new();
        for l in 1..=cfg.gnn_layers {
            let c = |s: &str| p(&format!("conv{l}.{s}"));
            let w = layout.add(c("query.weight"), &[hc, hid], Init::Orthogonal(1.0));
            layout.add(c("key.weight"), &[hc, hid], Init::Orthogonal(1.0));
            layout.add(c("value.weight"), &[hc, hid], Init::Orthogonal(1.0));
            layout.add(c("skip.weight"), &[hid, hid], Init::Orthogonal(1.0));
            let b = layout.add(c("query.bias"), &[hc], Init::Zeros);
            layout.add(c("key.bias"), &[hc], Init::Zeros);
            layout.add(c("value.bias"), &[hc], Init::Zeros);
            layout.add(c("skip.bias"), &[hid], Init::Zeros);
            let we = layout.add(c("edge.weight"), &[hc, de], Init::Orthogonal(1.0));
            convs.push(ConvOffsets { w, b, we });
        }
        Gnn {
            hid,
            heads,
            emb,
            d0,
            edge_features: cfg.edge_features,
            layer0_agg: cfg.layer0_agg,
            o_emb,
            o_w1,
            o_b1,
            o_g1,
            o_be1,
            o_w2,
            o_b2,
            o_g2,
            o_be2,
            o_state0,
            o_attn0,
            convs,
        }
    }

    /// Width of the output state `x_agg`.
    pub fn out_dim(&self) -> usize {
        self.hid
    }

    /// Number of TransformerConv layers.
    pub fn layers(&self) -> usize {
        self.convs.len()
    }

    /// Stacked projection width PW = 3 HC + C.
    pub(crate) fn pw(&self) -> usize {
        3 * self.heads * self.hid + self.hid
    }

    /// Edge-feature width de.
    pub(crate) fn de(&self) -> usize {
        self.edge_features.dim()
    }

    /// `(C, H, de)`: the compile-time values where given (non-zero), else this GNN's own
    /// (the instances are chosen by `for_conv_shape!`).
    #[inline(always)]
    fn dims<const C: usize, const H: usize, const DE: usize>(&self) -> (usize, usize, usize) {
        let d =
            (if C > 0 { C } else { self.hid }, if H > 0 { H } else { self.heads }, if DE > 0 { DE } else { self.de() });
        debug_assert_eq!(d, (self.hid, self.heads, self.de()), "conv instantiated for another shape");
        d
    }

    /// Row of the entity state table for a non-agent type code.
    #[inline]
    pub(crate) fn entity_row(ty: u8) -> usize {
        debug_assert!(ty != TYPE_AGENT && (ty as usize) < NUM_ENTITY_TYPES);
        ty as usize - 1
    }

    /// Forward pass over `g`; the agents' `h^L` is then [`GnnCache::out`].
    pub fn forward(&self, params: &[f32], g: &GraphBatch, c: &mut GnnCache) {
        let (r, e, hid, de, d0) = (g.receivers(), g.edges(), self.hid, self.de(), self.d0);
        assert_eq!(g.offsets.len(), r + 1, "GraphBatch offsets length");
        c.r = r;
        c.e = e;
        c.hid = hid;
        grow_u32(&mut c.offsets, r + 1).copy_from_slice(&g.offsets);
        let recv = grow_u32(&mut c.recv, e);
        for i in 0..r {
            recv[g.offsets[i] as usize..g.offsets[i + 1] as usize].fill(i as u32);
        }
        grow_u32(&mut c.src, e).copy_from_slice(&g.src_agent);
        c.ty.clear();
        c.ty.extend_from_slice(&g.src_type);

        // Layer-0 input u_e = [x_ij (6), Emb(type_j), e_ij], edge features e_ij.
        let ef = grow(&mut c.ef, e * de);
        let u = grow(&mut c.u, e * d0);
        let embt = &params[self.o_emb..self.o_emb + NUM_ENTITY_TYPES * self.emb];
        for k in 0..e {
            let ty = g.src_type[k] as usize;
            assert!(ty < NUM_ENTITY_TYPES, "GraphBatch edge {k}: unknown entity type {ty}");
            let efk = &mut ef[k * de..(k + 1) * de];
            self.edge_features.write(&g.feat[k], g.dist[k], efk);
            let uk = &mut u[k * d0..(k + 1) * d0];
            uk[..EDGE_FEAT_DIM].copy_from_slice(&g.feat[k]);
            uk[EDGE_FEAT_DIM..EDGE_FEAT_DIM + self.emb].copy_from_slice(&embt[ty * self.emb..(ty + 1) * self.emb]);
            uk[EDGE_FEAT_DIM + self.emb..].copy_from_slice(efk);
        }

        // Layer 0 (EmbedConv): per edge Linear, ReLU, LN, Linear, ReLU, LN; sum at the receiver.
        let pr = |o: usize, n: usize| &params[o..o + n];
        let r1 = grow(&mut c.r1, e * hid);
        ops::linear_fwd(view(&c.u, d0, e), pr(self.o_w1, hid * d0), Some(pr(self.o_b1, hid)), r1);
        ops::relu_fwd(r1);
        let (n1, xh1, rs1) = (grow(&mut c.n1, e * hid), grow(&mut c.xh1, e * hid), grow(&mut c.rs1, e));
        ops::layernorm_fwd(&c.r1, hid, pr(self.o_g1, hid), pr(self.o_be1, hid), n1, xh1, rs1);
        let r2 = grow(&mut c.r2, e * hid);
        ops::linear_fwd(view(&c.n1, hid, e), pr(self.o_w2, hid * hid), Some(pr(self.o_b2, hid)), r2);
        ops::relu_fwd(r2);
        let (m, xh2, rs2) = (grow(&mut c.m, e * hid), grow(&mut c.xh2, e * hid), grow(&mut c.rs2, e));
        ops::layernorm_fwd(&c.r2, hid, pr(self.o_g2, hid), pr(self.o_be2, hid), m, xh2, rs2);
        let h0 = zeroed(&mut c.h0, r * hid);
        if let Some(o) = self.o_attn0 {
            // h0_i = sum_j a_ij m_ij, a_i. = softmax over i's edges of w . m_ij
            let w = pr(o, hid);
            let a0 = grow(&mut c.a0, e);
            for i in 0..r {
                let (lo, hi) = (g.offsets[i] as usize, g.offsets[i + 1] as usize);
                if lo == hi {
                    continue;
                }
                let mut mx = f32::NEG_INFINITY;
                for k in lo..hi {
                    let sc: f32 = w.iter().zip(&c.m[k * hid..(k + 1) * hid]).map(|(a, b)| a * b).sum();
                    a0[k] = sc;
                    mx = mx.max(sc);
                }
                let mut sum = 0.0f32;
                for v in &mut a0[lo..hi] {
                    *v = crate::ops::exp(*v - mx);
                    sum += *v;
                }
                let inv = 1.0 / sum;
                let hrow = &mut h0[i * hid..(i + 1) * hid];
                for k in lo..hi {
                    a0[k] *= inv;
                    let wk = a0[k];
                    for (a, b) in hrow.iter_mut().zip(&c.m[k * hid..(k + 1) * hid]) {
                        *a += wk * b;
                    }
                }
            }
            flops_add(e * (4 * hid + 6));
        } else {
            for k in 0..e {
                let i = c.recv[k] as usize;
                for (a, b) in h0[i * hid..(i + 1) * hid].iter_mut().zip(&c.m[k * hid..(k + 1) * hid]) {
                    *a += b;
                }
            }
            flops_add(e * hid);
        }
        if matches!(self.layer0_agg, Layer0Agg::Mean | Layer0Agg::SqrtScaled) {
            for i in 0..r {
                let f = self.layer0_agg.scale((g.offsets[i + 1] - g.offsets[i]) as usize);
                h0[i * hid..(i + 1) * hid].iter_mut().for_each(|v| *v *= f);
            }
        }
        let h0t = grow(&mut c.h0t, ENTITY_ROWS * hid);
        match self.o_state0 {
            Some(o) => h0t.copy_from_slice(pr(o, ENTITY_ROWS * hid)),
            None => h0t.fill(0.0),
        }

        // Layers 1..L.
        c.convs.resize_with(self.convs.len().max(c.convs.len()), Default::default);
        c.convs.truncate(self.convs.len());
        for l in 0..self.convs.len() {
            let (before, rest) = c.convs.split_at_mut(l);
            let (x, xt) = match before.last() {
                None => (&c.h0[..r * hid], &c.h0t[..ENTITY_ROWS * hid]),
                Some(p) => (&p.out[..r * hid], &p.out_t[..ENTITY_ROWS * hid]),
            };
            let cc = &mut rest[0];
            let (ef, offsets, src, ty) = (&c.ef[..e * de], &c.offsets[..r + 1], &c.src[..e], &c.ty[..e]);
            let rx = &mut c.rx;
            macro_rules! fwd {
                ($c:literal, $h:literal, $de:literal) => {
                    crate::with_avx2!(self.conv_fwd::<$c, $h, $de>(l, params, x, xt, ef, offsets, src, ty, e, cc, rx))
                };
            }
            for_conv_shape!(self, fwd);
        }
    }

    /// One TransformerConv layer forward. `x [R, D]`, `xt [2, D]`, `ef [E, de]`,
    /// `rx` per-receiver scratch.
    ///
    /// The edge term `W_e e_ij` of keys and values is never formed per edge: it enters the
    /// score as `e_ij . (W_e^T q_i)` (per receiver and head, `de` numbers) and the output as
    /// `W_e (sum_j a_ij e_ij)`, so the per-edge work is one `C`-long dot and one `C`-long
    /// axpy per head. The FLOP count stays that of the layer as written (the edge
    /// projection included), so that `bench network`'s GFLOP/s stay comparable.
    ///
    /// `C`, `H`, `DE` are the layer's width, heads and edge-feature width when known at
    /// compile time (0: read from `self`), so that the per-head loops of the common shapes
    /// have constant trip counts and compile to whole vectors ([`Self::dims`]).
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn conv_fwd<const C: usize, const H: usize, const DE: usize>(
        &self,
        l: usize,
        params: &[f32],
        x: &[f32],
        xt: &[f32],
        ef: &[f32],
        offsets: &[u32],
        src: &[u32],
        ty: &[u8],
        e: usize,
        cc: &mut ConvCache,
        rx: &mut Vec<f32>,
    ) {
        let (hid, h, de) = self.dims::<C, H, DE>();
        let pw = self.pw();
        let hc = h * hid;
        let r = offsets.len() - 1;
        let o = &self.convs[l];
        let w = &params[o.w..o.w + pw * hid];
        let b = &params[o.b..o.b + pw];
        let we = &params[o.we..o.we + hc * de];
        let p = grow(&mut cc.p, r * pw);
        ops::linear_fwd(view(x, hid, r), w, Some(b), p);
        let pt = grow(&mut cc.pt, ENTITY_ROWS * pw);
        ops::linear_fwd(view(xt, hid, ENTITY_ROWS), w, Some(b), pt);
        let att = grow(&mut cc.att, e * h);
        let out = grow(&mut cc.out, r * hid);
        let (p, pt) = (&cc.p[..r * pw], &cc.pt[..ENTITY_ROWS * pw]);
        let scale = 1.0 / (hid as f32).sqrt();
        let inv_h = 1.0 / h as f32;
        // [H, de] W_e^T q_i, [H, de] sum_j a_ij e_ij, [HC] sum_j a_ij v_j
        let (qwe, rest) = grow(rx, 2 * h * de + hc).split_at_mut(h * de);
        let (sef, acc) = rest.split_at_mut(h * de);
        // sender's [k (HC), v (HC)] projections, without the edge term
        let kv_of = |k: usize| -> &[f32] {
            let s = src[k];
            if s != NOT_AGENT {
                &p[s as usize * pw + hc..s as usize * pw + 3 * hc]
            } else {
                let t = Self::entity_row(ty[k]);
                &pt[t * pw + hc..t * pw + 3 * hc]
            }
        };
        // Pass 1: scores q_i . (k_j + W_e e_ij) / sqrt(C), less their maximum over the
        // receiver's incoming edges (per head).
        for i in 0..r {
            let (a, bnd) = (offsets[i] as usize, offsets[i + 1] as usize);
            if a == bnd {
                continue;
            }
            let q = &p[i * pw..i * pw + hc];
            we_t_times(we, q, hid, hid, h, de, qwe);
            for k in a..bnd {
                let kv = kv_of(k);
                let efk = &ef[k * de..(k + 1) * de];
                for hh in 0..h {
                    let hs = hh * hid..(hh + 1) * hid;
                    let s = ops::inner(&q[hs.clone()], &kv[hs]) + ops::inner(efk, &qwe[hh * de..(hh + 1) * de]);
                    att[k * h + hh] = s * scale;
                }
            }
            for hh in 0..h {
                let mut mx = f32::NEG_INFINITY;
                for k in a..bnd {
                    mx = mx.max(att[k * h + hh]);
                }
                for k in a..bnd {
                    att[k * h + hh] -= mx;
                }
            }
        }
        // Pass 2: the exponentials of all edges in one contiguous sweep (vectorises; per
        // receiver and head they were strided scalar calls).
        for v in att.iter_mut() {
            *v = ops::exp(*v);
        }
        // Pass 3: softmax normalisation, weighted values, skip, ReLU.
        for i in 0..r {
            let (a, bnd) = (offsets[i] as usize, offsets[i + 1] as usize);
            let prow = &p[i * pw..(i + 1) * pw];
            let outr = &mut out[i * hid..(i + 1) * hid];
            outr.copy_from_slice(&prow[3 * hc..]);
            if a < bnd {
                // softmax over the receiver's incoming edges, per head
                for hh in 0..h {
                    let mut sum = 0.0f32;
                    for k in a..bnd {
                        sum += att[k * h + hh];
                    }
                    let inv = 1.0 / sum;
                    for k in a..bnd {
                        att[k * h + hh] *= inv;
                    }
                }
                // mean over heads of sum_j a_ij (v_j + W_e e_ij)
                acc.fill(0.0);
                sef.fill(0.0);
                for k in a..bnd {
                    let vv = &kv_of(k)[hc..];
                    let efk = &ef[k * de..(k + 1) * de];
                    for hh in 0..h {
                        let wgt = att[k * h + hh];
                        let hs = hh * hid..(hh + 1) * hid;
                        ops::axpy::<C>(&mut acc[hs.clone()], wgt, &vv[hs]);
                        for (s, &f) in sef[hh * de..(hh + 1) * de].iter_mut().zip(efk) {
                            *s += wgt * f;
                        }
                    }
                }
                we_times_add(we, sef, hid, h, de, acc);
                for hh in 0..h {
                    for (o, &v) in outr.iter_mut().zip(&acc[hh * hid..(hh + 1) * hid]) {
                        *o += inv_h * v;
                    }
                }
            }
            for v in outr.iter_mut() {
                *v = v.max(0.0);
            }
        }
        // (as written: the edge projection 2 E HC de, then the attention and the sums)
        flops_add(2 * e * hc * de + e * (6 * hc + 14 * h) + 2 * r * hid);
        let out_t = grow(&mut cc.out_t, ENTITY_ROWS * hid);
        for t in 0..ENTITY_ROWS {
            for cidx in 0..hid {
                out_t[t * hid + cidx] = pt[t * pw + 3 * hc + cidx].max(0.0);
            }
        }
    }

    /// Backward pass: `dout [R, C]` is the gradient of the loss with respect to the agents'
    /// `h^L` of the last [`Self::forward`] with this cache; accumulates into `grads`.
    pub fn backward(&self, params: &[f32], c: &mut GnnCache, dout: &[f32], grads: &mut [f32]) {
        let (r, e, hid) = (c.r, c.e, self.hid);
        assert_eq!(dout.len(), r * hid, "Gnn::backward: dout length");
        // dh: gradient w.r.t. the current layer's output, dht its entity rows.
        grow(&mut c.dh, r * hid).copy_from_slice(dout);
        zeroed(&mut c.dht, ENTITY_ROWS * hid);
        for l in (0..self.convs.len()).rev() {
            macro_rules! bwd {
                ($c:literal, $h:literal, $de:literal) => {
                    crate::with_avx2!(self.conv_bwd::<$c, $h, $de>(l, params, c, grads))
                };
            }
            for_conv_shape!(self, bwd);
            std::mem::swap(&mut c.dh, &mut c.dh2);
            std::mem::swap(&mut c.dht, &mut c.dht2);
        }
        // Entity rows at layer 0: learned state or constant zero.
        if let Some(o) = self.o_state0 {
            for (g, d) in grads[o..o + ENTITY_ROWS * hid].iter_mut().zip(&c.dht[..ENTITY_ROWS * hid]) {
                *g += d;
            }
        }
        self.embed_bwd(params, c, grads, r, e);
    }

    /// Layer-0 backward from `c.dh [R, C]`.
    fn embed_bwd(&self, params: &[f32], c: &mut GnnCache, grads: &mut [f32], _r: usize, e: usize) {
        let (hid, d0) = (self.hid, self.d0);
        // dm_e = scale_recv(e) * dh_recv(e)
        let dm = grow(&mut c.de1, e * hid);
        for k in 0..e {
            let i = c.recv[k] as usize;
            dm[k * hid..(k + 1) * hid].copy_from_slice(&c.dh[i * hid..(i + 1) * hid]);
        }
        if let Some(o) = self.o_attn0 {
            // h = sum_k a_k m_k, a = softmax(s), s_k = w . m_k:
            // dm_k = a_k dh + ds_k w, ds_k = a_k (dh . m_k - sum_l a_l dh . m_l), dw = sum_k ds_k m_k
            let w = &params[o..o + hid];
            let dw = zeroed(&mut c.dw0, hid);
            for i in 0..c.r {
                let (lo, hi) = (c.offsets[i] as usize, c.offsets[i + 1] as usize);
                if lo == hi {
                    continue;
                }
                let dh = &c.dh[i * hid..(i + 1) * hid];
                let dot = |k: usize| -> f32 { dh.iter().zip(&c.m[k * hid..(k + 1) * hid]).map(|(a, b)| a * b).sum() };
                let mean_da: f32 = (lo..hi).map(|k| c.a0[k] * dot(k)).sum();
                for k in lo..hi {
                    let ak = c.a0[k];
                    let ds = ak * (dot(k) - mean_da);
                    let dmk = &mut dm[k * hid..(k + 1) * hid];
                    for ((d, &x), &wv) in dmk.iter_mut().zip(dh).zip(w) {
                        *d = ak * x + ds * wv;
                    }
                    for (g, &mv) in dw.iter_mut().zip(&c.m[k * hid..(k + 1) * hid]) {
                        *g += ds * mv;
                    }
                }
            }
            for (g, d) in grads[o..o + hid].iter_mut().zip(dw.iter()) {
                *g += d;
            }
            flops_add(e * 8 * hid);
        }
        if matches!(self.layer0_agg, Layer0Agg::Mean | Layer0Agg::SqrtScaled) {
            for i in 0..c.r {
                let (a, b) = (c.offsets[i] as usize, c.offsets[i + 1] as usize);
                let f = self.layer0_agg.scale(b - a);
                dm[a * hid..b * hid].iter_mut().for_each(|v| *v *= f);
            }
        }
        let pr = |o: usize, n: usize| &params[o..o + n];
        let dr2 = grow(&mut c.de2, e * hid);
        {
            let (dg, db) = wb_mut(grads, self.o_g2, hid, hid);
            ops::layernorm_bwd(&c.de1[..e * hid], hid, pr(self.o_g2, hid), &c.xh2, &c.rs2[..e], dr2, dg, db);
        }
        ops::relu_bwd(dr2, &c.r2[..e * hid]);
        {
            let (dw, db) = wb_mut(grads, self.o_w2, hid * hid, hid);
            let dn1 = grow(&mut c.de1, e * hid);
            ops::linear_bwd(
                view(&c.n1, hid, e),
                pr(self.o_w2, hid * hid),
                view(&c.de2, hid, e),
                dw,
                Some(db),
                Some((dn1, Accum::Replace)),
            );
        }
        let dr1 = grow(&mut c.de2, e * hid);
        {
            let (dg, db) = wb_mut(grads, self.o_g1, hid, hid);
            ops::layernorm_bwd(&c.de1[..e * hid], hid, pr(self.o_g1, hid), &c.xh1, &c.rs1[..e], dr1, dg, db);
        }
        ops::relu_bwd(dr1, &c.r1[..e * hid]);
        let du = grow(&mut c.du, e * d0);
        {
            let (dw, db) = wb_mut(grads, self.o_w1, hid * d0, hid);
            ops::linear_bwd(
                view(&c.u, d0, e),
                pr(self.o_w1, hid * d0),
                view(&c.de2, hid, e),
                dw,
                Some(db),
                Some((du, Accum::Replace)),
            );
        }
        // type embedding gradient: the u columns [6, 6 + emb)
        let demb = &mut grads[self.o_emb..self.o_emb + NUM_ENTITY_TYPES * self.emb];
        for k in 0..e {
            let t = c.ty[k] as usize;
            for j in 0..self.emb {
                demb[t * self.emb + j] += du[k * d0 + EDGE_FEAT_DIM + j];
            }
        }
    }

    /// TransformerConv layer `l` backward: reads `c.dh [R, C]`, `c.dht [2, C]` (output
    /// gradients), writes the input gradients to `c.dh2 [R, D]`, `c.dht2 [2, D]`.
    ///
    /// As in the forward pass, the edge term `W_e e_ij` is folded per receiver: with
    /// `ds` the score gradients and `w = a / H` the value weights of receiver i's edges,
    /// `t_h = sum_j ds_ijh e_ij / sqrt(C)` and `u_h = sum_j w_ijh e_ij` give
    /// `dq_h += W_e,h t_h` and `dW_e,h += q_h t_h^T + dpre u_h^T`.
    #[inline(always)]
    fn conv_bwd<const C: usize, const H: usize, const DE: usize>(
        &self,
        l: usize,
        params: &[f32],
        c: &mut GnnCache,
        grads: &mut [f32],
    ) {
        let (hid, h, de) = self.dims::<C, H, DE>();
        let (r, e, pw) = (c.r, c.e, self.pw());
        let hc = h * hid;
        let o = &self.convs[l];
        let w = &params[o.w..o.w + pw * hid];
        let we = &params[o.we..o.we + hc * de];
        let cc = &c.convs[l];
        let (p, pt, att) = (&cc.p[..r * pw], &cc.pt[..ENTITY_ROWS * pw], &cc.att[..e * h]);
        let (out, out_t) = (&cc.out[..r * hid], &cc.out_t[..ENTITY_ROWS * hid]);
        let (offsets, src, ty, ef) = (&c.offsets[..r + 1], &c.src[..e], &c.ty[..e], &c.ef[..e * de]);
        let dp = zeroed(&mut c.dp, r * pw);
        let dpt = zeroed(&mut c.dpt, ENTITY_ROWS * pw);
        let dh = &mut c.dh[..r * hid];
        ops::relu_bwd(dh, out); // dh now = d(pre-activation)
        let maxdeg = (0..r).map(|i| (offsets[i + 1] - offsets[i]) as usize).max().unwrap_or(0);
        let dbuf = grow(&mut c.dbuf, maxdeg * h);
        // [HC] dq, [H, de] W_e^T dpre, t, u
        let (dq, rest) = grow(&mut c.dkv, hc + 3 * h * de).split_at_mut(hc);
        let (dwe_r, rest) = rest.split_at_mut(h * de);
        let (tt, uu) = rest.split_at_mut(h * de);
        let gwe = &mut grads[o.we..o.we + hc * de];
        let scale = 1.0 / (hid as f32).sqrt();
        let inv_h = 1.0 / h as f32;
        for i in 0..r {
            let (a, bnd) = (offsets[i] as usize, offsets[i + 1] as usize);
            let dpre = &dh[i * hid..(i + 1) * hid];
            for (d, &v) in dp[i * pw + 3 * hc..(i + 1) * pw].iter_mut().zip(dpre) {
                *d += v;
            }
            if a == bnd {
                continue;
            }
            let q = &p[i * pw..i * pw + hc];
            let kv_off = |k: usize| -> (bool, usize) {
                let s = src[k];
                if s != NOT_AGENT {
                    (true, s as usize * pw + hc)
                } else {
                    (false, Self::entity_row(ty[k]) * pw + hc)
                }
            };
            // da_kh = (1/H) dpre . (v_kh + W_e,h e_k)
            we_t_times(we, dpre, 0, hid, h, de, dwe_r);
            for k in a..bnd {
                let (is_agent, off) = kv_off(k);
                let vv = if is_agent { &p[off + hc..off + 2 * hc] } else { &pt[off + hc..off + 2 * hc] };
                let efk = &ef[k * de..(k + 1) * de];
                for hh in 0..h {
                    let s = ops::inner(dpre, &vv[hh * hid..(hh + 1) * hid])
                        + ops::inner(efk, &dwe_r[hh * de..(hh + 1) * de]);
                    dbuf[(k - a) * h + hh] = s * inv_h;
                }
            }
            // softmax backward: ds = a (da - sum a da)
            for hh in 0..h {
                let mut s = 0.0f32;
                for k in a..bnd {
                    s += att[k * h + hh] * dbuf[(k - a) * h + hh];
                }
                for k in a..bnd {
                    let j = (k - a) * h + hh;
                    dbuf[j] = att[k * h + hh] * (dbuf[j] - s);
                }
            }
            dq.fill(0.0);
            tt.fill(0.0);
            uu.fill(0.0);
            for k in a..bnd {
                let (is_agent, off) = kv_off(k);
                let efk = &ef[k * de..(k + 1) * de];
                for hh in 0..h {
                    let dsh = dbuf[(k - a) * h + hh] * scale;
                    let wgt = att[k * h + hh] * inv_h;
                    let hs = hh * hid..(hh + 1) * hid;
                    {
                        let kk = if is_agent { &p[off..off + hc] } else { &pt[off..off + hc] };
                        ops::axpy::<C>(&mut dq[hs.clone()], dsh, &kk[hs.clone()]);
                    }
                    let dst = if is_agent { &mut dp[off..off + 2 * hc] } else { &mut dpt[off..off + 2 * hc] };
                    let (dk, dv) = dst.split_at_mut(hc);
                    ops::axpy::<C>(&mut dk[hs.clone()], dsh, &q[hs.clone()]);
                    ops::axpy::<C>(&mut dv[hs], wgt, dpre);
                    for ((t, u), &f) in
                        tt[hh * de..(hh + 1) * de].iter_mut().zip(&mut uu[hh * de..(hh + 1) * de]).zip(efk)
                    {
                        *t += dsh * f;
                        *u += wgt * f;
                    }
                }
            }
            // dq_h += W_e,h t_h; dW_e,h += q_h t_h^T + dpre u_h^T
            we_times_add(we, tt, hid, h, de, dq);
            for hh in 0..h {
                let (th, uh) = (&tt[hh * de..(hh + 1) * de], &uu[hh * de..(hh + 1) * de]);
                for (cidx, &g) in dpre.iter().enumerate() {
                    let j = hh * hid + cidx;
                    for ((gw, &t), &u) in gwe[j * de..(j + 1) * de].iter_mut().zip(th).zip(uh) {
                        *gw += q[j] * t + g * u;
                    }
                }
            }
            for (d, v) in dp[i * pw..i * pw + hc].iter_mut().zip(dq.iter()) {
                *d += v;
            }
        }
        // (as written: the attention backward, then the edge projection's dW_e, 2 E HC de)
        flops_add(e * (14 * hc + 8 * h) + r * hid + 2 * e * hc * de);
        // entity rows: out_t = relu(skip(xt))
        for t in 0..ENTITY_ROWS {
            for cidx in 0..hid {
                if out_t[t * hid + cidx] > 0.0 {
                    dpt[t * pw + 3 * hc + cidx] += c.dht[t * hid + cidx];
                }
            }
        }
        let (x, xt): (&[f32], &[f32]) = if l == 0 {
            (&c.h0[..r * hid], &c.h0t[..ENTITY_ROWS * hid])
        } else {
            (&c.convs[l - 1].out[..r * hid], &c.convs[l - 1].out_t[..ENTITY_ROWS * hid])
        };
        let dx = grow(&mut c.dh2, r * hid);
        let (dw, db) = wb_mut(grads, o.w, pw * hid, pw);
        ops::linear_bwd(view(x, hid, r), w, view(&c.dp, pw, r), dw, Some(db), Some((dx, Accum::Replace)));
        let dxt = grow(&mut c.dht2, ENTITY_ROWS * hid);
        ops::linear_bwd(
            view(xt, hid, ENTITY_ROWS),
            w,
            view(&c.dpt, pw, ENTITY_ROWS),
            dw,
            Some(db),
            Some((dxt, Accum::Replace)),
        );
    }
}

/// `out [H, de] = W_e^T x` per head: `out_hd = sum_c We[hC + c, d] x[h * stride + c]`,
/// `we [HC, de]` row-major. `stride = C`: `x` is `[HC]`, one part per head (a query);
/// `stride = 0`: `x` is one `[C]` vector for every head (an output gradient).
#[inline(always)]
fn we_t_times(we: &[f32], x: &[f32], stride: usize, hid: usize, h: usize, de: usize, out: &mut [f32]) {
    for hh in 0..h {
        let xh = &x[hh * stride..hh * stride + hid];
        for d in 0..de {
            let mut s = 0.0f32;
            for (cidx, &xv) in xh.iter().enumerate() {
                s += we[(hh * hid + cidx) * de + d] * xv;
            }
            out[hh * de + d] = s;
        }
    }
}

/// `y [HC] += W_e s` per head: `y[hC + c] += sum_d We[hC + c, d] s[h, d]`.
#[inline(always)]
fn we_times_add(we: &[f32], s: &[f32], hid: usize, h: usize, de: usize, y: &mut [f32]) {
    for hh in 0..h {
        let sh = &s[hh * de..(hh + 1) * de];
        for cidx in 0..hid {
            let j = hh * hid + cidx;
            y[j] += ops::inner(&we[j * de..(j + 1) * de], sh);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::testutil::{dot, fd_check_floor, fd_check_tensors, rand_vec};
    use crate::testgraph::random_batch;
    use rand::SeedableRng;

    fn tiny(edge_features: EdgeFeatures, entity_state0: EntityState0) -> ModelConfig {
        ModelConfig { gnn_hidden: 4, heads: 2, gnn_layers: 2, edge_features, entity_state0, ..Default::default() }
    }

    #[test]
    fn gnn_backward_matches_finite_differences_with_mean_and_sqrt_layer0() {
        // (Seeds where no ReLU pre-activation lies within the FD step of its kink; seed 11
        // puts one channel of conv1's skip bias there under the mean.)
        for (agg, seed_a, seed_b) in
            [(Layer0Agg::Mean, 21, 25), (Layer0Agg::SqrtScaled, 21, 25), (Layer0Agg::Attention, 21, 12)]
        {
            let paper = ModelConfig { layer0_agg: agg, ..tiny(EdgeFeatures::Distance, EntityState0::Zero) };
            check_gnn_gradient(paper, seed_a);
            let options = ModelConfig { layer0_agg: agg, ..tiny(EdgeFeatures::RelPosDistance, EntityState0::PerType) };
            check_gnn_gradient(options, seed_b);
        }
    }

    #[test]
    fn attention_layer0_starts_as_the_mean_and_learns_to_weigh() {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(16);
        let (_, g) = random_batch(&mut rng, 3, 4, 3, 1.0);
        let out = |agg: Layer0Agg, attn: f32| {
            let cfg = ModelConfig { layer0_agg: agg, gnn_layers: 0, ..Default::default() };
            let mut layout = ParamLayout::new();
            let gnn = Gnn::new(&cfg, "", &mut layout);
            let mut params = vec![0.0; layout.len()];
            layout.init(&mut params, &mut rand_pcg::Pcg64Mcg::seed_from_u64(3));
            if let Some(o) = gnn.o_attn0 {
                // (a constant vector would score every LayerNorm output alike: they sum to 0)
                for (c, p) in params[o..o + cfg.gnn_hidden].iter_mut().enumerate() {
                    *p = attn * c as f32;
                }
            }
            let mut c = GnnCache::default();
            gnn.forward(&params, &g, &mut c);
            c.out(&gnn).to_vec()
        };
        let (mean, att0, att1) =
            (out(Layer0Agg::Mean, 0.0), out(Layer0Agg::Attention, 0.0), out(Layer0Agg::Attention, 1.0));
        for (a, b) in mean.iter().zip(&att0) {
            assert!((a - b).abs() < 1e-5, "zero attention weights give the mean: {a} vs {b}");
        }
        assert!(mean.iter().zip(&att1).any(|(a, b)| (a - b).abs() > 1e-3), "learned weights change the pooling");
    }

    #[test]
    fn mean_layer0_does_not_grow_with_the_number_of_sensed_entities() {
        // The same receiver sensing one entity, or k copies of it: the sum grows k-fold, the mean not.
        let mut one = GraphBatch::with_shape(1, 1);
        one.push_edge(NOT_AGENT, shm_types::TYPE_GOAL, [0.0, 0.0, 0.3, 0.1, 0.3, 0.1], 0.316);
        one.end_receiver();
        let mut many = GraphBatch::with_shape(1, 1);
        for _ in 0..7 {
            many.push_edge(NOT_AGENT, shm_types::TYPE_GOAL, [0.0, 0.0, 0.3, 0.1, 0.3, 0.1], 0.316);
        }
        many.end_receiver();
        for (agg, ratio) in [
            (Layer0Agg::Sum, 7.0f32),
            (Layer0Agg::Mean, 1.0),
            (Layer0Agg::SqrtScaled, 7.0f32.sqrt()),
            (Layer0Agg::Attention, 1.0),
        ] {
            let cfg = ModelConfig { layer0_agg: agg, gnn_layers: 0, ..Default::default() };
            let mut layout = ParamLayout::new();
            let gnn = Gnn::new(&cfg, "", &mut layout);
            let mut params = vec![0.0; layout.len()];
            layout.init(&mut params, &mut rand_pcg::Pcg64Mcg::seed_from_u64(3));
            let (mut c1, mut c7) = (GnnCache::default(), GnnCache::default());
            gnn.forward(&params, &one, &mut c1);
            gnn.forward(&params, &many, &mut c7);
            for (a, b) in c1.out(&gnn).iter().zip(c7.out(&gnn)) {
                assert!((b - ratio * a).abs() < 1e-4 * (1.0 + b.abs()), "{agg:?}: {b} vs {ratio} x {a}");
            }
        }
    }

    fn check_gnn_gradient(cfg: ModelConfig, seed: u64) {
        let mut layout = ParamLayout::new();
        let gnn = Gnn::new(&cfg, "", &mut layout);
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
        let mut params = vec![0.0; layout.len()];
        layout.init(&mut params, &mut rng);
        // small random biases so that no ReLU sits exactly at its kink
        for (p, r) in params.iter_mut().zip(rand_vec(layout.len(), seed + 1)) {
            *p += 0.1 * r;
        }
        let (_, g) = random_batch(&mut rng, 2, 3, 2, 1.5);
        assert!(g.edges() > 10);
        let r = g.receivers();
        let c = rand_vec(r * cfg.gnn_hidden, seed + 2);
        let mut cache = GnnCache::default();
        gnn.forward(&params, &g, &mut cache);
        let mut grads = vec![0.0; layout.len()];
        gnn.backward(&params, &mut cache, &c, &mut grads);
        let n = layout.len();
        let mut cache2 = GnnCache::default();
        let mut loss = |p: &[f32]| {
            gnn.forward(p, &g, &mut cache2);
            dot(cache2.out(&gnn), &c)
        };
        fd_check_floor("gnn params", &mut params, &grads, 0..n, 1e-3, 3e-2, 0.05, &mut loss);
        fd_check_tensors("gnn tensors", &layout, &mut params, &grads, 1e-2, 2e-3, &mut loss);
    }

    #[test]
    fn gnn_backward_matches_finite_differences_paper_form() {
        check_gnn_gradient(tiny(EdgeFeatures::Distance, EntityState0::Zero), 11);
    }

    #[test]
    fn gnn_backward_matches_finite_differences_with_options() {
        check_gnn_gradient(tiny(EdgeFeatures::RelPosDistance, EntityState0::PerType), 12);
    }

    #[test]
    fn gnn_is_invariant_to_edge_order_within_a_receiver() {
        let cfg = ModelConfig { entity_state0: EntityState0::PerType, ..Default::default() };
        let mut layout = ParamLayout::new();
        let gnn = Gnn::new(&cfg, "", &mut layout);
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(13);
        let mut params = vec![0.0; layout.len()];
        layout.init(&mut params, &mut rng);
        let (_, g) = random_batch(&mut rng, 8, 4, 3, 1.0);
        // reverse the edges of every receiver
        let mut rev = g.clone();
        for i in 0..g.receivers() {
            let (a, b) = (g.offsets[i] as usize, g.offsets[i + 1] as usize);
            rev.src_agent[a..b].reverse();
            rev.src_type[a..b].reverse();
            rev.feat[a..b].reverse();
            rev.dist[a..b].reverse();
        }
        let (mut c1, mut c2) = (GnnCache::default(), GnnCache::default());
        gnn.forward(&params, &g, &mut c1);
        gnn.forward(&params, &rev, &mut c2);
        let (o1, o2) = (c1.out(&gnn), c2.out(&gnn));
        assert!(o1.iter().any(|v| *v != 0.0));
        for (a, b) in o1.iter().zip(o2) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
    }
}
