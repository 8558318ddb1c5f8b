//! The actor evaluated by one agent from what it senses, layer by layer (agent processes).
//!
//! Agent i runs, for one step:
//! 1. [`embed`] over its sensed entities -> `h^0_i`, publishes it;
//! 2. for l = 1..=L: [`message`] from its own `h^{l-1}_i`, its sensed entities and the
//!    `h^{l-1}_j` its sensed agent neighbours published -> `h^l_i`, publishes it;
//! 3. [`act`] from `[o_i, h^L_i]` and its GRU state -> 5 logits and the new state.
//!
//! Goals and obstacles publish nothing beyond their state: their `h^l` depends on the
//! weights only and each agent computes it itself. Nothing here needs a `GraphBatch`;
//! a warm [`AgentScratch`] allocates nothing. Computes the same function as
//! [`crate::Actor::forward`] (tested within 1e-5).

use crate::gnn::{Gnn, ENTITY_ROWS};
use crate::model::Actor;
use crate::ops::{inner, LN_EPS};
use crate::scratch::grow;
use shm_types::{EDGE_FEAT_DIM, LOCAL_OBS_DIM, NUM_ACTIONS, TYPE_AGENT};

/// One entity that agent i senses (`|p_j - p_i| < rho`), as i sees it.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Sensed {
    /// Entity type code (`TYPE_AGENT`, `TYPE_GOAL`, `TYPE_OBSTACLE`).
    pub src_type: u8,
    /// Receiver-relative features `[v_j - v_i, p_j - p_i, g_j - p_i]`
    /// (a neighbour's goal comes over its channel).
    pub feat: [f32; EDGE_FEAT_DIM],
    /// Distance `|p_j - p_i|`.
    pub dist: f32,
}

/// Per-agent scratch memory.
#[derive(Default, Debug)]
pub struct AgentScratch {
    u: Vec<f32>,
    a: Vec<f32>,
    b: Vec<f32>,
    table: Vec<f32>,
    table2: Vec<f32>,
    kv: Vec<f32>,
    kv_types: Vec<f32>,
    score: Vec<f32>,
    own: Vec<f32>,
    z: Vec<f32>,
    g: Vec<f32>,
}

/// `y [out] = W [out, in] x [in] (+ b)`.
fn matvec(w: &[f32], x: &[f32], b: Option<&[f32]>, y: &mut [f32]) {
    let din = x.len();
    for (o, yo) in y.iter_mut().enumerate() {
        *yo = inner(&w[o * din..(o + 1) * din], x) + b.map_or(0.0, |b| b[o]);
    }
}

/// LayerNorm of one row: `y = (x - mean) / sqrt(var + eps) * g + b`.
fn layernorm(x: &[f32], g: &[f32], b: &[f32], y: &mut [f32]) {
    let w = x.len() as f32;
    let mean = x.iter().sum::<f32>() / w;
    let var = x.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / w;
    let rs = 1.0 / (var + LN_EPS).sqrt();
    for k in 0..x.len() {
        y[k] = (x[k] - mean) * rs * g[k] + b[k];
    }
}

fn gnn_of(actor: &Actor) -> &Gnn {
    actor.gnn.as_ref().expect("decentral: the MLP actor has no GNN layers")
}

/// Layer 0: `h0 [gnn_hidden] = sum over sensed j of MLP([x_ij, Emb(type_j), e_ij])`
/// (times the configured [`crate::config::Layer0Agg`] factor of the count).
pub fn embed(actor: &Actor, params: &[f32], sensed: &[Sensed], s: &mut AgentScratch, h0: &mut [f32]) {
    crate::fpmode::note_compute();
    let g = gnn_of(actor);
    let (hid, d0, emb) = (g.hid, g.d0, g.emb);
    let pr = |o: usize, n: usize| &params[o..o + n];
    h0[..hid].fill(0.0);
    let u = grow(&mut s.u, d0);
    let a = grow(&mut s.a, hid);
    let b = grow(&mut s.b, hid);
    // Attention pooling keeps every message and its score, then weighs them.
    let attn = g.o_attn0.map(|o| pr(o, hid));
    let msgs = grow(&mut s.kv, if attn.is_some() { sensed.len() * hid } else { 0 });
    let scores = grow(&mut s.score, if attn.is_some() { sensed.len() } else { 0 });
    for (idx, e) in sensed.iter().enumerate() {
        let t = e.src_type as usize;
        u[..EDGE_FEAT_DIM].copy_from_slice(&e.feat);
        u[EDGE_FEAT_DIM..EDGE_FEAT_DIM + emb].copy_from_slice(pr(g.o_emb + t * emb, emb));
        g.edge_features.write(&e.feat, e.dist, &mut u[EDGE_FEAT_DIM + emb..]);
        matvec(pr(g.o_w1, hid * d0), u, Some(pr(g.o_b1, hid)), a);
        a.iter_mut().for_each(|v| *v = v.max(0.0));
        layernorm(a, pr(g.o_g1, hid), pr(g.o_be1, hid), b);
        matvec(pr(g.o_w2, hid * hid), b, Some(pr(g.o_b2, hid)), a);
        a.iter_mut().for_each(|v| *v = v.max(0.0));
        layernorm(a, pr(g.o_g2, hid), pr(g.o_be2, hid), b);
        match attn {
            Some(w) => {
                msgs[idx * hid..(idx + 1) * hid].copy_from_slice(b);
                scores[idx] = w.iter().zip(b.iter()).map(|(x, y)| x * y).sum();
            }
            None => {
                for (h, v) in h0.iter_mut().zip(b.iter()) {
                    *h += v;
                }
            }
        }
    }
    if attn.is_some() && !sensed.is_empty() {
        let mx = scores.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let mut sum = 0.0f32;
        for v in scores.iter_mut() {
            *v = crate::ops::exp(*v - mx);
            sum += *v;
        }
        let inv = 1.0 / sum;
        for (k, &sc) in scores.iter().enumerate() {
            let wk = sc * inv;
            for (h, v) in h0.iter_mut().zip(&msgs[k * hid..(k + 1) * hid]) {
                *h += wk * v;
            }
        }
    }
    let f = g.layer0_agg.scale(sensed.len());
    if f != 1.0 {
        h0[..hid].iter_mut().for_each(|v| *v *= f);
    }
}

/// The goal / obstacle states `[2, gnn_hidden]` at layer `layer` (0..=L), into `s.table`.
fn entity_table(g: &Gnn, params: &[f32], layer: usize, s: &mut AgentScratch) {
    let (hid, pw) = (g.hid, g.pw());
    let hc = g.heads * hid;
    let t = grow(&mut s.table, ENTITY_ROWS * hid);
    match g.o_state0 {
        Some(o) => t.copy_from_slice(&params[o..o + ENTITY_ROWS * hid]),
        None => t.fill(0.0),
    }
    let t2 = grow(&mut s.table2, ENTITY_ROWS * hid);
    for l in 0..layer {
        let o = &g.convs[l];
        // out_t = relu(W_skip h_t + b_skip): no incoming edges.
        let wskip = &params[o.w + 3 * hc * hid..o.w + pw * hid];
        let bskip = &params[o.b + 3 * hc..o.b + pw];
        for r in 0..ENTITY_ROWS {
            matvec(wskip, &s.table[r * hid..(r + 1) * hid], Some(bskip), &mut t2[r * hid..(r + 1) * hid]);
        }
        t2.iter_mut().for_each(|v| *v = v.max(0.0));
        s.table[..ENTITY_ROWS * hid].copy_from_slice(t2);
    }
}

/// Layer `layer` (1..=L): `out [gnn_hidden] = h^layer_i` from the agent's own
/// `own = h^{layer-1}_i`, its sensed entities, and `neighbour_msgs`: the published
/// `h^{layer-1}_j` of every agent entry of `sensed`, in the order they appear there,
/// `[agents sensed, gnn_hidden]`.
#[allow(clippy::too_many_arguments)]
pub fn message(
    actor: &Actor,
    params: &[f32],
    layer: usize,
    own: &[f32],
    sensed: &[Sensed],
    neighbour_msgs: &[f32],
    s: &mut AgentScratch,
    out: &mut [f32],
) {
    crate::fpmode::note_compute();
    let g = gnn_of(actor);
    assert!(layer >= 1 && layer <= g.layers(), "decentral::message: layer {layer} not in 1..={}", g.layers());
    let (hid, h, pw, de) = (g.hid, g.heads, g.pw(), g.de());
    let hc = h * hid;
    entity_table(g, params, layer - 1, s);
    let o = &g.convs[layer - 1];
    let w = &params[o.w..o.w + pw * hid];
    let b = &params[o.b..o.b + pw];
    let we = &params[o.we..o.we + hc * de];
    // own query and skip
    let ownp = grow(&mut s.own, pw);
    matvec(w, &own[..hid], Some(b), ownp);
    let n = sensed.len();
    // Goals' and obstacles' keys and values before the edge term: one per type.
    let kvt = grow(&mut s.kv_types, ENTITY_ROWS * 2 * hc);
    for r in 0..ENTITY_ROWS {
        matvec(
            &w[hc * hid..3 * hc * hid],
            &s.table[r * hid..(r + 1) * hid],
            Some(&b[hc..3 * hc]),
            &mut kvt[r * 2 * hc..(r + 1) * 2 * hc],
        );
    }
    let kv = grow(&mut s.kv, n * 2 * hc);
    let score = grow(&mut s.score, n * h);
    let mut ef = [0.0f32; 3];
    let mut next_agent = 0;
    for (k, e) in sensed.iter().enumerate() {
        let kvk = &mut kv[k * 2 * hc..(k + 1) * 2 * hc];
        if e.src_type == TYPE_AGENT {
            let m = &neighbour_msgs[next_agent * hid..(next_agent + 1) * hid];
            next_agent += 1;
            matvec(&w[hc * hid..3 * hc * hid], m, Some(&b[hc..3 * hc]), kvk);
        } else {
            let r = Gnn::entity_row(e.src_type);
            kvk.copy_from_slice(&s.kv_types[r * 2 * hc..(r + 1) * 2 * hc]);
        }
        g.edge_features.write(&e.feat, e.dist, &mut ef);
        for j in 0..hc {
            let mut x = 0.0;
            for d in 0..de {
                x += we[j * de + d] * ef[d];
            }
            kvk[j] += x;
            kvk[hc + j] += x;
        }
        for hh in 0..h {
            let hs = hh * hid..(hh + 1) * hid;
            score[k * h + hh] = inner(&ownp[hs.clone()], &kvk[hs]) / (hid as f32).sqrt();
        }
    }
    assert_eq!(next_agent * hid, neighbour_msgs.len(), "decentral::message: one message per sensed agent");
    out[..hid].copy_from_slice(&ownp[3 * hc..]);
    for hh in 0..h {
        let mx = (0..n).map(|k| score[k * h + hh]).fold(f32::NEG_INFINITY, f32::max);
        let mut sum = 0.0;
        for k in 0..n {
            let v = crate::ops::exp(score[k * h + hh] - mx);
            score[k * h + hh] = v;
            sum += v;
        }
        for k in 0..n {
            let a = score[k * h + hh] / sum / h as f32;
            for c in 0..hid {
                out[c] += a * kv[k * 2 * hc + hc + hh * hid + c];
            }
        }
    }
    out[..hid].iter_mut().for_each(|v| *v = v.max(0.0));
}

/// Actor head: from the local observation `obs` (6 for InforMARL, `obs_dim` for the MLP
/// actor), `x_agg = h^L_i` (empty for the MLP actor) and the GRU state `hidden [hidden]`
/// (updated in place; empty when not recurrent), writes the 5 logits.
pub fn act(
    actor: &Actor,
    params: &[f32],
    obs: &[f32],
    x_agg: &[f32],
    hidden: &mut [f32],
    s: &mut AgentScratch,
    logits: &mut [f32; NUM_ACTIONS],
) {
    crate::fpmode::note_compute();
    let t = &actor.trunk;
    let (din, hid) = (t.din, t.hid);
    let pr = |o: usize, n: usize| &params[o..o + n];
    let z = grow(&mut s.z, din);
    match actor.gnn {
        Some(_) => {
            z[..LOCAL_OBS_DIM].copy_from_slice(&obs[..LOCAL_OBS_DIM]);
            z[LOCAL_OBS_DIM..].copy_from_slice(&x_agg[..din - LOCAL_OBS_DIM]);
        }
        None => z.copy_from_slice(&obs[..din]),
    }
    let a = grow(&mut s.a, din.max(hid));
    layernorm(z, pr(t.o_g0, din), pr(t.o_g0 + din, din), &mut a[..din]);
    let b = grow(&mut s.b, hid);
    matvec(pr(t.o_w1, hid * din), &a[..din], Some(pr(t.o_w1 + hid * din, hid)), b);
    b.iter_mut().for_each(|v| *v = crate::ops::tanh(*v));
    layernorm(b, pr(t.o_g1, hid), pr(t.o_g1 + hid, hid), &mut a[..hid]);
    matvec(pr(t.o_w2, hid * hid), &a[..hid], Some(pr(t.o_w2 + hid * hid, hid)), b);
    b.iter_mut().for_each(|v| *v = crate::ops::tanh(*v));
    layernorm(b, pr(t.o_g2, hid), pr(t.o_g2 + hid, hid), &mut a[..hid]);
    if t.recurrent {
        let gw = 3 * hid;
        let gi = grow(&mut s.g, 2 * gw);
        let (gi, gh) = gi.split_at_mut(gw);
        matvec(pr(t.o_wih, gw * hid), &a[..hid], Some(pr(t.o_wih + gw * hid, gw)), gi);
        matvec(pr(t.o_whh, gw * hid), &hidden[..hid], Some(pr(t.o_whh + gw * hid, gw)), gh);
        for j in 0..hid {
            let r = crate::ops::sigmoid(gi[j] + gh[j]);
            let zg = crate::ops::sigmoid(gi[hid + j] + gh[hid + j]);
            let n = crate::ops::tanh(gi[2 * hid + j] + r * gh[2 * hid + j]);
            hidden[j] = (1.0 - zg) * n + zg * hidden[j];
        }
        layernorm(&hidden[..hid], pr(t.o_g3, hid), pr(t.o_g3 + hid, hid), &mut a[..hid]);
    }
    matvec(pr(t.o_wo, NUM_ACTIONS * hid), &a[..hid], Some(pr(t.o_wo + NUM_ACTIONS * hid, NUM_ACTIONS)), logits);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{EdgeFeatures, EntityState0, ModelConfig};
    use crate::model::{ActorCache, SeqInput};
    use crate::ops::testutil::rand_vec;
    use crate::testgraph::random_batch;
    use rand::SeedableRng;
    use shm_types::graph::NOT_AGENT;

    /// Runs the decentralised path for every agent of every instance of a T x C sequence
    /// and compares logits and final states with the batched forward.
    fn agree(cfg: ModelConfig, t: usize, c: usize, n: usize, seed: u64) {
        let actor = Actor::new(&cfg);
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
        let mut params = vec![0.0; actor.num_params()];
        actor.init(&mut params, &mut rng);
        // move a little away from the initialisation (zero biases, unit LayerNorm gains)
        // and give the policy head gain 1 instead of 0.01, so that logits are O(1)
        for p in &mut params[actor.layout().get("head.weight").unwrap().range()] {
            *p *= 100.0;
        }
        for (p, r) in params.iter_mut().zip(rand_vec(actor.num_params(), seed + 2)) {
            *p += 0.05 * r;
        }
        let (obs, g) = random_batch(&mut rng, t * c, n, 4, 1.0);
        let reset: Vec<bool> = (0..t * c).map(|s| s % 5 == 3).collect();
        let hid = cfg.hidden;
        let h0 = rand_vec(c * n * hid, seed + 1);
        let mut cache = ActorCache::default();
        actor.forward(&params, &mut cache, &SeqInput { t, c, n, obs: &obs, graph: Some(&g), reset: &reset, h0: &h0 });

        let gh = cfg.gnn_hidden;
        let mut s = AgentScratch::default();
        let mut hidden = h0.clone();
        let mut worst = 0.0f32;
        for tt in 0..t {
            for cc in 0..c {
                let inst = tt * c + cc;
                // each agent's sensed list and its neighbours' indices, from the graph
                let sensed: Vec<Vec<Sensed>> = (0..n)
                    .map(|i| {
                        let r = inst * n + i;
                        (g.offsets[r] as usize..g.offsets[r + 1] as usize)
                            .map(|k| Sensed { src_type: g.src_type[k], feat: g.feat[k], dist: g.dist[k] })
                            .collect()
                    })
                    .collect();
                let nbrs: Vec<Vec<usize>> = (0..n)
                    .map(|i| {
                        let r = inst * n + i;
                        (g.offsets[r] as usize..g.offsets[r + 1] as usize)
                            .filter(|&k| g.src_agent[k] != NOT_AGENT)
                            .map(|k| g.src_agent[k] as usize - inst * n)
                            .collect()
                    })
                    .collect();
                // layer by layer: every agent publishes h^l, then reads its neighbours'
                let mut h = vec![0.0; n * gh];
                for i in 0..n {
                    embed(&actor, &params, &sensed[i], &mut s, &mut h[i * gh..(i + 1) * gh]);
                }
                for l in 1..=cfg.gnn_layers {
                    let mut next = vec![0.0; n * gh];
                    for i in 0..n {
                        let msgs: Vec<f32> = nbrs[i].iter().flat_map(|&j| h[j * gh..(j + 1) * gh].to_vec()).collect();
                        message(
                            &actor,
                            &params,
                            l,
                            &h[i * gh..(i + 1) * gh],
                            &sensed[i],
                            &msgs,
                            &mut s,
                            &mut next[i * gh..(i + 1) * gh],
                        );
                    }
                    h = next;
                }
                for i in 0..n {
                    let row = inst * n + i;
                    let hs = &mut hidden[(cc * n + i) * hid..(cc * n + i + 1) * hid];
                    if reset[inst] {
                        hs.fill(0.0);
                    }
                    let mut logits = [0.0; NUM_ACTIONS];
                    act(
                        &actor,
                        &params,
                        &obs[row * 6..(row + 1) * 6],
                        &h[i * gh..(i + 1) * gh],
                        hs,
                        &mut s,
                        &mut logits,
                    );
                    for a in 0..NUM_ACTIONS {
                        let d = (logits[a] - cache.logits()[row * NUM_ACTIONS + a]).abs();
                        worst = worst.max(d);
                        assert!(
                            d < 1e-5,
                            "instance {inst} agent {i} action {a}: {} vs {}",
                            logits[a],
                            cache.logits()[row * NUM_ACTIONS + a]
                        );
                    }
                }
            }
        }
        for (a, b) in hidden.iter().zip(cache.h_last()) {
            assert!((a - b).abs() < 1e-5, "final state {a} vs {b}");
        }
        let scale = cache.logits().iter().fold(0.0f32, |m, v| m.max(v.abs()));
        assert!(scale > 0.5, "logits too small for a meaningful comparison: {scale}");
        eprintln!("decentral vs batched, N={n}: worst |logit difference| {worst:.2e} (max |logit| {scale:.2})");
    }

    #[test]
    fn decentralised_path_agrees_with_batched_paper_form() {
        agree(ModelConfig::default(), 4, 3, 3, 70);
    }

    #[test]
    fn decentralised_path_agrees_with_batched_with_options_and_more_agents() {
        let cfg = ModelConfig {
            edge_features: EdgeFeatures::RelPosDistance,
            entity_state0: EntityState0::PerType,
            gnn_layers: 3,
            ..Default::default()
        };
        agree(cfg, 3, 2, 10, 71);
    }

    #[test]
    fn decentralised_path_agrees_with_batched_with_mean_and_sqrt_layer0() {
        for (agg, seed) in [
            (crate::config::Layer0Agg::Mean, 75),
            (crate::config::Layer0Agg::SqrtScaled, 76),
            (crate::config::Layer0Agg::Attention, 77),
        ] {
            let cfg =
                ModelConfig { layer0_agg: agg, edge_features: EdgeFeatures::RelPosDistance, ..Default::default() };
            agree(cfg, 3, 2, 10, seed);
        }
    }

    #[test]
    fn decentralised_head_agrees_with_batched_for_the_mlp_actor() {
        let cfg = ModelConfig::mlp(9, 4);
        let actor = Actor::new(&cfg);
        let mut params = vec![0.0; actor.num_params()];
        actor.init(&mut params, &mut rand_pcg::Pcg64Mcg::seed_from_u64(72));
        for p in &mut params[actor.layout().get("head.weight").unwrap().range()] {
            *p *= 100.0;
        }
        let (t, c, n) = (3, 2, 4);
        let obs = rand_vec(t * c * n * 9, 73);
        let reset: Vec<bool> = (0..t * c).map(|s| s == 3).collect();
        let h0 = rand_vec(c * n * cfg.hidden, 74);
        let mut cache = ActorCache::default();
        actor.forward(&params, &mut cache, &SeqInput { t, c, n, obs: &obs, graph: None, reset: &reset, h0: &h0 });
        let mut hidden = h0.clone();
        let mut s = AgentScratch::default();
        for tt in 0..t {
            for b in 0..c * n {
                let row = tt * c * n + b;
                let hs = &mut hidden[b * cfg.hidden..(b + 1) * cfg.hidden];
                if reset[tt * c + b / n] {
                    hs.fill(0.0);
                }
                let mut logits = [0.0; NUM_ACTIONS];
                act(&actor, &params, &obs[row * 9..(row + 1) * 9], &[], hs, &mut s, &mut logits);
                for a in 0..NUM_ACTIONS {
                    assert!((logits[a] - cache.logits()[row * NUM_ACTIONS + a]).abs() < 1e-5);
                }
            }
        }
        assert!(hidden.iter().zip(cache.h_last()).all(|(a, b)| (a - b).abs() < 1e-5));
    }
}
