//! The MAPPO update, top to bottom: GAE -> advantage normalisation -> epochs
//! of shuffled recurrent minibatches -> losses -> backward -> clip -> Adam.
//!
//! A minibatch is a set of data chunks: `chunk_len` consecutive world-steps of
//! the world-major rollout (a chunk may run from the end of one world's
//! episode into the next world's start, as the authors' recurrent generator
//! does; the recurrent state is reset there). Minibatches of at
//! least [`HALVE_AT_CHUNKS`] chunks are split into [`GRAD_SHARDS`] halves
//! whose gradients are computed on separate threads and summed in a fixed
//! order; each shard adds up its gradient over pieces of [`PIECE_CHUNKS`] chunks
//! (one pass over a whole shard ran 30-50% slower: its activations left the
//! cache). Smaller ones (the authors' 4 chunks) run whole, and then the actor
//! and the critic are two independent pipelines over the whole update (they
//! share no parameters, optimiser state or loss term), one per thread, which
//! do not meet per minibatch. Either way results do not depend on the thread
//! count.

use crate::config::TrainConfig;
use crate::gae::gae;
use crate::loss::{distill_loss, policy_loss, value_loss, PolicyStats};
use crate::model::Model;
use crate::rollout::Rollout;
use crate::valuenorm::ValueNorm;
use policy::{clip_grad_norm, Actor, ActorCache, Adam, Critic, CriticCache, SeqInput};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};
use shm_types::{GraphBatch, NUM_ACTIONS};

/// Gradient shards per minibatch.
pub const GRAD_SHARDS: usize = 2;

/// A shard's gradient is computed over pieces of at most this many chunks, which add
/// up: the same sum as one pass over the shard, but activations that stay in cache.
/// Measured with the fast preset (one 320-chunk minibatch per epoch, N = 3), one
/// thread, median update seconds of 7 iterations, two runs each: whole shards 1.57 /
/// 1.39, pieces of 32 1.25 / 1.30, 16 1.11 / 1.08, 8 1.17 / 1.03, 4 1.06 / 1.04.
pub const PIECE_CHUNKS: usize = 8;

/// Minibatches of at least this many chunks are split into [`GRAD_SHARDS`]
/// halves; smaller ones run whole, the actor's and the critic's updates on two threads.
pub const HALVE_AT_CHUNKS: usize = 16;

/// Averages of one update's minibatch statistics (fixed metric names).
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize)]
pub struct UpdateStats {
    /// Clipped surrogate loss.
    pub policy_loss: f32,
    /// Clipped Huber value loss (normalised units, times the coefficient).
    pub value_loss: f32,
    /// Mean policy entropy.
    pub entropy: f32,
    /// Mean `old_logp - new_logp`.
    pub approx_kl: f32,
    /// Fraction of clipped ratios.
    pub clip_frac: f32,
    /// Actor gradient norm before clipping.
    pub actor_grad_norm: f32,
    /// Critic gradient norm before clipping.
    pub critic_grad_norm: f32,
    /// Shield distillation's loss (0 when the run does not distil).
    #[serde(default)]
    pub distill_loss: f32,
    /// Fraction of the samples with a shield-distillation target.
    #[serde(default)]
    pub distill_frac: f32,
}

/// A training run that produced a non-finite number; names the term.
#[derive(Debug, Clone)]
pub struct NanError(pub String);

impl std::fmt::Display for NanError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "non-finite value in {}; stopping (the last checkpoint is intact)", self.0)
    }
}
impl std::error::Error for NanError {}

/// Per-thread scratch of one gradient shard.
#[derive(Default)]
struct GradShard {
    obs: Vec<f32>,
    graph: GraphBatch,
    reset: Vec<bool>,
    h_actor: Vec<f32>,
    h_critic: Vec<f32>,
    actions: Vec<u8>,
    targets: Vec<u8>,
    old_logp: Vec<f32>,
    adv: Vec<f32>,
    old_values: Vec<f32>,
    returns: Vec<f32>,
    dlogits: Vec<f32>,
    dvalues: Vec<f32>,
    actor_cache: ActorCache,
    critic_cache: CriticCache,
    actor_grads: Vec<f32>,
    critic_grads: Vec<f32>,
    pstats: PolicyStats,
    vloss: f32,
}

/// Which network's inputs a shard gathers.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Nets {
    Both,
    Actor,
    Critic,
}

impl Nets {
    fn actor(self) -> bool {
        self != Nets::Critic
    }
    fn critic(self) -> bool {
        self != Nets::Actor
    }
}

impl GradShard {
    /// Gathers chunks `ids` of the rollout into time-major sequence inputs (instance `s = t * C + c`):
    /// the observations and the graph, and what `nets` need besides.
    #[allow(clippy::too_many_arguments)]
    fn gather(
        &mut self,
        ro: &Rollout,
        ids: &[usize],
        chunk_len: usize,
        adv_norm: &[f32],
        vn: Option<&ValueNorm>,
        uses_graph: bool,
        nets: Nets,
    ) {
        let (n, od, h, t_ro) = (ro.n, ro.obs_dim, ro.hidden, ro.t);
        let c_n = ids.len();
        let s_n = chunk_len * c_n;
        self.obs.resize(s_n * n * od, 0.0);
        self.reset.resize(s_n, false);
        self.actions.resize(s_n * n, 0);
        let distil = !ro.targets.is_empty() && nets.actor();
        self.targets.resize(if distil { s_n * n } else { 0 }, 0);
        self.old_logp.resize(s_n * n, 0.0);
        self.adv.resize(s_n * n, 0.0);
        self.old_values.resize(s_n, 0.0);
        self.returns.resize(s_n, 0.0);
        self.h_actor.resize(c_n * n * h, 0.0);
        self.h_critic.resize(c_n * h, 0.0);
        self.graph.clear(0, n);
        let per_agent = ro.advantages_per_agent();
        debug_assert_eq!(adv_norm.len(), if per_agent { ro.adv.len() * n } else { ro.adv.len() });
        for (c, &id) in ids.iter().enumerate() {
            let e0 = id * chunk_len;
            if nets.actor() {
                self.h_actor[c * n * h..(c + 1) * n * h].copy_from_slice(&ro.h_actor[e0 * n * h..(e0 + 1) * n * h]);
            }
            if nets.critic() {
                self.h_critic[c * h..(c + 1) * h].copy_from_slice(&ro.h_critic[e0 * h..(e0 + 1) * h]);
            }
        }
        for tt in 0..chunk_len {
            for (c, &id) in ids.iter().enumerate() {
                let e = id * chunk_len + tt;
                let s = tt * c_n + c;
                self.obs[s * n * od..(s + 1) * n * od].copy_from_slice(&ro.obs[e * n * od..(e + 1) * n * od]);
                self.reset[s] = ro.starts[e];
                if nets.actor() {
                    self.actions[s * n..(s + 1) * n].copy_from_slice(&ro.actions[e * n..(e + 1) * n]);
                    if distil {
                        self.targets[s * n..(s + 1) * n].copy_from_slice(&ro.targets[e * n..(e + 1) * n]);
                    }
                    self.old_logp[s * n..(s + 1) * n].copy_from_slice(&ro.logp[e * n..(e + 1) * n]);
                    if per_agent {
                        self.adv[s * n..(s + 1) * n].copy_from_slice(&adv_norm[e * n..(e + 1) * n]);
                    } else {
                        self.adv[s * n..(s + 1) * n].fill(adv_norm[e]);
                    }
                }
                if nets.critic() {
                    self.old_values[s] = ro.values[e];
                    self.returns[s] = match vn {
                        Some(v) => v.normalize(ro.ret[e]),
                        None => ro.ret[e],
                    };
                }
                if uses_graph {
                    let (w, t) = (e / t_ro, e % t_ro);
                    let (g, lw) = ro.graph_of(w, t);
                    self.graph.append_instance(g, lw);
                }
            }
        }
    }

    /// Forward and backward of the actor on the gathered chunks: fills `actor_grads`
    /// (adds to them if `accumulate`, else zeroes them first); `scale` is the gathered
    /// chunks' share of the minibatch (their losses are means over the gathered chunks).
    #[allow(clippy::too_many_arguments)]
    fn actor_pass(
        &mut self,
        actor: &Actor,
        params: &[f32],
        uses_graph: bool,
        cfg: &TrainConfig,
        c_n: usize,
        n: usize,
        scale: f32,
        accumulate: bool,
    ) {
        let t = cfg.chunk_len;
        self.actor_grads.resize(params.len(), 0.0);
        if !accumulate {
            self.actor_grads.fill(0.0);
        }
        let graph = uses_graph.then_some(&self.graph);
        let xa = SeqInput { t, c: c_n, n, obs: &self.obs, graph, reset: &self.reset, h0: &self.h_actor };
        actor.forward(params, &mut self.actor_cache, &xa);
        self.dlogits.resize(t * c_n * n * NUM_ACTIONS, 0.0);
        self.pstats = policy_loss(
            self.actor_cache.logits(),
            &self.actions,
            &self.old_logp,
            &self.adv,
            cfg.clip,
            cfg.entropy_coef,
            &mut self.dlogits,
        );
        if !self.targets.is_empty() {
            let logits = self.actor_cache.logits();
            distill_loss(logits, &self.targets, cfg.distill_shield, &mut self.dlogits, &mut self.pstats);
        }
        self.dlogits.iter_mut().for_each(|d| *d *= scale);
        actor.backward(params, &mut self.actor_cache, &self.dlogits, &mut self.actor_grads);
    }

    /// The critic's counterpart of [`Self::actor_pass`] (`critic_grads`, `vloss`).
    #[allow(clippy::too_many_arguments)]
    fn critic_pass(
        &mut self,
        critic: &Critic,
        params: &[f32],
        uses_graph: bool,
        cfg: &TrainConfig,
        c_n: usize,
        n: usize,
        scale: f32,
        accumulate: bool,
    ) {
        let t = cfg.chunk_len;
        self.critic_grads.resize(params.len(), 0.0);
        if !accumulate {
            self.critic_grads.fill(0.0);
        }
        let graph = uses_graph.then_some(&self.graph);
        let xc = SeqInput { t, c: c_n, n, obs: &self.obs, graph, reset: &self.reset, h0: &self.h_critic };
        critic.forward(params, &mut self.critic_cache, &xc);
        self.dvalues.resize(t * c_n, 0.0);
        self.vloss = value_loss(
            self.critic_cache.values(),
            &self.old_values,
            &self.returns,
            cfg.clip,
            cfg.huber_delta,
            cfg.value_loss_coef,
            &mut self.dvalues,
        );
        self.dvalues.iter_mut().for_each(|d| *d *= scale);
        critic.backward(params, &mut self.critic_cache, &self.dvalues, &mut self.critic_grads);
    }

    /// Both networks' gradients over chunks `ids` (a part of a minibatch of `mb_len`
    /// chunks), in pieces of at most `piece_chunks` chunks whose gradients add up
    /// (each piece's losses are means over the piece, scaled by its share of the
    /// minibatch); `pstats` and `vloss` are then the means over `ids`.
    #[allow(clippy::too_many_arguments)]
    fn grads_in_pieces(
        &mut self,
        model: &Model,
        ro: &Rollout,
        ids: &[usize],
        mb_len: usize,
        piece_chunks: usize,
        cfg: &TrainConfig,
        adv_norm: &[f32],
        vn: Option<&ValueNorm>,
    ) {
        let g = model.uses_graph();
        let (mut ps, mut vl) = (PolicyStats::default(), 0.0f32);
        for (k, piece) in ids.chunks(piece_chunks.max(1)).enumerate() {
            let (scale, w) = (piece.len() as f32 / mb_len as f32, piece.len() as f32 / ids.len() as f32);
            self.gather(ro, piece, cfg.chunk_len, adv_norm, vn, g, Nets::Both);
            self.actor_pass(&model.actor, &model.actor_params, g, cfg, piece.len(), ro.n, scale, k > 0);
            self.critic_pass(&model.critic, &model.critic_params, g, cfg, piece.len(), ro.n, scale, k > 0);
            ps.add_scaled(&self.pstats, w);
            vl += w * self.vloss;
        }
        (self.pstats, self.vloss) = (ps, vl);
    }
}

/// The first non-finite value a pipelined update met: minibatch number, rank of the check
/// within a minibatch (the order the minibatch loop checks in), message.
type NanAt = (usize, u8, String);

/// The minibatch number at which either pipeline met a non-finite value (`usize::MAX`: none);
/// both stop after it. The other pipeline still runs that minibatch: it may fail there
/// with a term the one-thread loop checks first (the policy loss before the value loss).
/// Stopping at it instead let the critic's error win a race now and then.
struct StopAt(std::sync::atomic::AtomicUsize);

impl StopAt {
    fn reached(&self, j: usize) -> bool {
        j > self.0.load(std::sync::atomic::Ordering::Relaxed)
    }
    fn set(&self, j: usize) {
        self.0.fetch_min(j, std::sync::atomic::Ordering::Relaxed);
    }
}

/// Optimiser state and scratch of the learner; persistent across iterations.
pub struct Learner {
    /// Adam over the actor's flat parameters.
    pub actor_adam: Adam,
    /// Adam over the critic's flat parameters.
    pub critic_adam: Adam,
    /// Running normaliser of the value targets.
    pub value_norm: ValueNorm,
    /// Chunks per gradient piece of a shard ([`PIECE_CHUNKS`]; the sum is the same at
    /// any size up to rounding, which the tests check).
    pub piece_chunks: usize,
    shards: Vec<GradShard>,
    adv_norm: Vec<f32>,
}

impl Learner {
    /// Fresh optimiser state for `model`.
    pub fn new(model: &Model, cfg: &TrainConfig) -> Self {
        Learner {
            actor_adam: Adam::new(model.actor_params.len(), cfg.lr_actor, cfg.adam_eps),
            critic_adam: Adam::new(model.critic_params.len(), cfg.lr_critic, cfg.adam_eps),
            value_norm: ValueNorm::default(),
            piece_chunks: PIECE_CHUNKS,
            shards: (0..GRAD_SHARDS).map(|_| GradShard::default()).collect(),
            adv_norm: Vec::new(),
        }
    }

    /// Advantages and returns of the rollout, per world (values denormalised first).
    pub fn compute_gae(&self, ro: &mut Rollout, cfg: &TrainConfig) {
        let t = ro.t;
        let reward_scale = if cfg.reward_per_agent { 1.0 / ro.n as f32 } else { 1.0 };
        let mut rewards = vec![0.0; t];
        let denorm = |v: f32| if cfg.value_norm { self.value_norm.denormalize(v) } else { v };
        let mut vals = vec![0.0; t];
        let mut evals = vec![0.0; t];
        for w in 0..ro.worlds {
            let r = w * t..(w + 1) * t;
            for (k, e) in r.clone().enumerate() {
                vals[k] = denorm(ro.values[e]);
                evals[k] = denorm(ro.end_values[e]);
            }
            for (d, &x) in rewards.iter_mut().zip(&ro.rewards[r.clone()]) {
                *d = x * reward_scale;
            }
            // A rollout always ends on an episode end (rollout_len is a multiple of the episode length).
            gae(
                &rewards,
                &vals,
                &ro.ends[r.clone()],
                &evals,
                0.0,
                cfg.gamma,
                cfg.gae_lambda,
                cfg.time_limit,
                &mut ro.adv[r.clone()],
                &mut ro.ret[r],
            );
        }
        // Penalties credited to the agents that earned them: each agent's own GAE over
        // its own penalties, with no baseline (the critic predicts the team's return).
        let n = ro.n;
        ro.adv_own.clear();
        if ro.own_rewards.is_empty() {
            return;
        }
        ro.adv_own.resize(ro.worlds * t * n, 0.0);
        let zeros = vec![0.0; t];
        let (mut a, mut g) = (vec![0.0; t], vec![0.0; t]);
        for w in 0..ro.worlds {
            for i in 0..n {
                for (k, d) in rewards.iter_mut().enumerate() {
                    *d = ro.own_rewards[(w * t + k) * n + i] * reward_scale;
                }
                let ends = &ro.ends[w * t..(w + 1) * t];
                gae(&rewards, &zeros, ends, &zeros, 0.0, cfg.gamma, cfg.gae_lambda, cfg.time_limit, &mut a, &mut g);
                for (k, &x) in a.iter().enumerate() {
                    ro.adv_own[(w * t + k) * n + i] = x;
                }
            }
        }
    }

    /// The advantage of every sample the actor learns from, before normalisation:
    /// `[K, T]` (one per world and step, shared by its agents), or `[K, T, N]` when the
    /// worlds credit penalties to the agents (the team's plus the agent's own).
    fn raw_advantages(ro: &Rollout) -> std::borrow::Cow<'_, [f32]> {
        if !ro.advantages_per_agent() {
            return std::borrow::Cow::Borrowed(&ro.adv);
        }
        let n = ro.n;
        std::borrow::Cow::Owned(ro.adv_own.iter().enumerate().map(|(s, &own)| ro.adv[s / n] + own).collect())
    }

    /// One MAPPO update on a collected rollout.
    pub fn update(
        &mut self,
        model: &mut Model,
        ro: &mut Rollout,
        cfg: &TrainConfig,
        iteration: u64,
    ) -> Result<UpdateStats, NanError> {
        let _flush = policy::fpmode::FlushGuard::new();
        // 0. This iteration's learning rates (the linear decay, when on).
        let f = cfg.lr_factor(iteration);
        self.actor_adam.lr = cfg.lr_actor * f;
        self.critic_adam.lr = cfg.lr_critic * f;
        // 1. GAE, then advantages normalised over the whole batch.
        self.compute_gae(ro, cfg);
        let adv = Self::raw_advantages(ro);
        let m = adv.len() as f64;
        let mean = adv.iter().map(|&a| a as f64).sum::<f64>() / m;
        let var = adv.iter().map(|&a| (a as f64 - mean).powi(2)).sum::<f64>() / m;
        let std = var.sqrt() as f32;
        self.adv_norm.clear();
        self.adv_norm.extend(adv.iter().map(|&a| (a - mean as f32) / (std + 1e-5)));
        drop(adv);
        if !std.is_finite() {
            return Err(NanError("the advantages (rewards or values are not finite)".into()));
        }

        let chunks = cfg.chunks();
        let per_mb = chunks / cfg.num_mini_batch;
        // The minibatch schedule: per epoch, the chunk ids in shuffled order (each epoch
        // shuffles the previous epoch's order).
        let mut ids: Vec<usize> = (0..chunks).collect();
        let orders: Vec<Vec<usize>> = (0..cfg.ppo_epochs)
            .map(|epoch| {
                let mut rng =
                    rand_pcg::Pcg64Mcg::seed_from_u64(cfg.seed ^ (iteration << 20) ^ (epoch as u64) ^ 0x5EED_0F_E90C);
                ids.shuffle(&mut rng);
                ids.clone()
            })
            .collect();
        if cfg.threads > 1 && per_mb < HALVE_AT_CHUNKS {
            return self.update_pipelined(model, ro, cfg, iteration, &orders, per_mb);
        }
        let mut tot = UpdateStats::default();
        let mut count = 0.0f32;
        for (epoch, ids) in orders.iter().enumerate() {
            for mb in ids.chunks(per_mb) {
                // 2. Value normaliser sees this minibatch's returns before its loss (as MAPPO).
                if cfg.value_norm {
                    let rets: Vec<f32> = mb
                        .iter()
                        .flat_map(|&id| (0..cfg.chunk_len).map(move |k| id * cfg.chunk_len + k))
                        .map(|e| ro.ret[e])
                        .collect();
                    self.value_norm.update(&rets);
                }
                let vn = cfg.value_norm.then_some(&self.value_norm);
                // 3. Gradients of the shards, in parallel.
                // Large minibatches are halved across the two gradient shards; small ones
                // (the authors' 4 chunks) stay whole (and come here only with one thread).
                let halve = mb.len() >= HALVE_AT_CHUNKS;
                let split = if halve { mb.len().div_ceil(GRAD_SHARDS) } else { mb.len() };
                let parts: Vec<&[usize]> = mb.chunks(split).collect();
                let model_ref: &Model = model;
                let adv_norm = &self.adv_norm;
                // Whole minibatches stay one pass, as in the pipelined update (same rounding).
                let piece_chunks = if halve { self.piece_chunks } else { usize::MAX };
                let ro_ref: &Rollout = ro;
                let run = |sh: &mut GradShard, part: &[usize]| {
                    sh.grads_in_pieces(model_ref, ro_ref, part, mb.len(), piece_chunks, cfg, adv_norm, vn);
                };
                let (first, rest) = self.shards.split_at_mut(1);
                if parts.len() > 1 && cfg.threads > 1 {
                    std::thread::scope(|sc| {
                        let h = sc.spawn(|| policy::fpmode::flushed(|| run(&mut rest[0], parts[1])));
                        run(&mut first[0], parts[0]);
                        h.join().expect("gradient thread panicked");
                    });
                } else {
                    run(&mut first[0], parts[0]);
                    if parts.len() > 1 {
                        run(&mut rest[0], parts[1]);
                    }
                }
                // 4. Sum the shards in a fixed order; statistics weighted by shard size.
                let used = parts.len();
                let (mut ps, mut value_loss) = (PolicyStats::default(), 0.0f32);
                for (k, part) in parts.iter().enumerate() {
                    let wgt = part.len() as f32 / mb.len() as f32;
                    ps.add_scaled(&self.shards[k].pstats, wgt);
                    value_loss += wgt * self.shards[k].vloss;
                }
                let mut st = UpdateStats {
                    policy_loss: ps.policy_loss,
                    entropy: ps.entropy,
                    approx_kl: ps.approx_kl,
                    clip_frac: ps.clip_frac,
                    distill_loss: ps.distill_loss,
                    distill_frac: ps.distill_frac,
                    value_loss,
                    ..Default::default()
                };
                for name_val in
                    [("policy loss", st.policy_loss), ("value loss", st.value_loss), ("entropy", st.entropy)]
                {
                    if !name_val.1.is_finite() {
                        return Err(NanError(format!("the {} (iteration {iteration}, epoch {epoch})", name_val.0)));
                    }
                }
                let (a, b) = self.shards.split_at_mut(1);
                if used > 1 {
                    for (x, y) in a[0].actor_grads.iter_mut().zip(&b[0].actor_grads) {
                        *x += y;
                    }
                    for (x, y) in a[0].critic_grads.iter_mut().zip(&b[0].critic_grads) {
                        *x += y;
                    }
                }
                // 5. Clip per network, step.
                st.actor_grad_norm = clip_grad_norm(&mut a[0].actor_grads, cfg.max_grad_norm);
                st.critic_grad_norm = clip_grad_norm(&mut a[0].critic_grads, cfg.max_grad_norm);
                if !st.actor_grad_norm.is_finite() {
                    return Err(NanError(format!("the actor's gradient (iteration {iteration}, epoch {epoch})")));
                }
                if !st.critic_grad_norm.is_finite() {
                    return Err(NanError(format!("the critic's gradient (iteration {iteration}, epoch {epoch})")));
                }
                self.actor_adam.step(&mut model.actor_params, &a[0].actor_grads);
                self.critic_adam.step(&mut model.critic_params, &a[0].critic_grads);
                tot.policy_loss += st.policy_loss;
                tot.value_loss += st.value_loss;
                tot.entropy += st.entropy;
                tot.approx_kl += st.approx_kl;
                tot.clip_frac += st.clip_frac;
                tot.distill_loss += st.distill_loss;
                tot.distill_frac += st.distill_frac;
                tot.actor_grad_norm += st.actor_grad_norm;
                tot.critic_grad_norm += st.critic_grad_norm;
                count += 1.0;
            }
        }
        Ok(mean_stats(tot, count))
    }

    /// [`Self::update`] with whole minibatches on two threads: the actor's update (gather,
    /// forward, loss, backward, clip, Adam step, minibatch after minibatch) on this thread,
    /// the critic's (value normaliser, gather, ..., Adam step) on another. The two share
    /// no state, so each performs exactly the arithmetic of the one-thread loop; they meet
    /// once per update instead of once per minibatch. On a non-finite value both stop at
    /// that minibatch and the error is the one the one-thread loop reports.
    fn update_pipelined(
        &mut self,
        model: &mut Model,
        ro: &Rollout,
        cfg: &TrainConfig,
        iteration: u64,
        orders: &[Vec<usize>],
        per_mb: usize,
    ) -> Result<UpdateStats, NanError> {
        let uses_graph = model.uses_graph();
        let Model { actor, critic, actor_params, critic_params, .. } = model;
        let Learner { actor_adam, critic_adam, value_norm, shards, adv_norm, .. } = self;
        let (sa, sc) = shards.split_at_mut(1);
        let (sa, sc) = (&mut sa[0], &mut sc[0]);
        let adv_norm: &[f32] = adv_norm;
        let stop = StopAt(std::sync::atomic::AtomicUsize::new(usize::MAX));
        // (minibatch number, (epoch, chunk ids)), the same sequence for both pipelines.
        let minibatches = || {
            orders.iter().enumerate().flat_map(|(epoch, ids)| ids.chunks(per_mb).map(move |mb| (epoch, mb))).enumerate()
        };
        let fail = |j: usize, rank: u8, msg: String| -> Option<NanAt> {
            stop.set(j);
            Some((j, rank, msg))
        };
        let mut actor_run = || -> (UpdateStats, f32, Option<NanAt>) {
            let (mut tot, mut count) = (UpdateStats::default(), 0.0f32);
            for (j, (epoch, mb)) in minibatches() {
                if stop.reached(j) {
                    break;
                }
                sa.gather(ro, mb, cfg.chunk_len, adv_norm, None, uses_graph, Nets::Actor);
                sa.actor_pass(actor, actor_params, uses_graph, cfg, mb.len(), ro.n, 1.0, false);
                let ps = sa.pstats;
                let at = |what: &str| format!("the {what} (iteration {iteration}, epoch {epoch})");
                if !ps.policy_loss.is_finite() {
                    return (tot, count, fail(j, 0, at("policy loss")));
                }
                if !ps.entropy.is_finite() {
                    return (tot, count, fail(j, 2, at("entropy")));
                }
                let norm = clip_grad_norm(&mut sa.actor_grads, cfg.max_grad_norm);
                if !norm.is_finite() {
                    return (tot, count, fail(j, 3, at("actor's gradient")));
                }
                actor_adam.step(actor_params, &sa.actor_grads);
                tot.policy_loss += ps.policy_loss;
                tot.entropy += ps.entropy;
                tot.approx_kl += ps.approx_kl;
                tot.clip_frac += ps.clip_frac;
                tot.distill_loss += ps.distill_loss;
                tot.distill_frac += ps.distill_frac;
                tot.actor_grad_norm += norm;
                count += 1.0;
            }
            (tot, count, None)
        };
        let critic_run = || -> (UpdateStats, f32, Option<NanAt>) {
            let (mut tot, mut count) = (UpdateStats::default(), 0.0f32);
            for (j, (epoch, mb)) in minibatches() {
                if stop.reached(j) {
                    break;
                }
                // The value normaliser sees this minibatch's returns before its loss (as MAPPO).
                if cfg.value_norm {
                    let rets: Vec<f32> = mb
                        .iter()
                        .flat_map(|&id| (0..cfg.chunk_len).map(move |k| id * cfg.chunk_len + k))
                        .map(|e| ro.ret[e])
                        .collect();
                    value_norm.update(&rets);
                }
                let vn = cfg.value_norm.then_some(&*value_norm);
                sc.gather(ro, mb, cfg.chunk_len, adv_norm, vn, uses_graph, Nets::Critic);
                sc.critic_pass(critic, critic_params, uses_graph, cfg, mb.len(), ro.n, 1.0, false);
                let at = |what: &str| format!("the {what} (iteration {iteration}, epoch {epoch})");
                if !sc.vloss.is_finite() {
                    return (tot, count, fail(j, 1, at("value loss")));
                }
                let norm = clip_grad_norm(&mut sc.critic_grads, cfg.max_grad_norm);
                if !norm.is_finite() {
                    return (tot, count, fail(j, 4, at("critic's gradient")));
                }
                critic_adam.step(critic_params, &sc.critic_grads);
                tot.value_loss += sc.vloss;
                tot.critic_grad_norm += norm;
                count += 1.0;
            }
            (tot, count, None)
        };
        let ((ta, count, ea), (tc, _, ec)) = std::thread::scope(|s| {
            let h = s.spawn(|| policy::fpmode::flushed(critic_run));
            let a = actor_run();
            (a, h.join().expect("critic update thread panicked"))
        });
        if let Some((_, _, msg)) = [ea, ec].into_iter().flatten().min_by_key(|(j, rank, _)| (*j, *rank)) {
            return Err(NanError(msg));
        }
        let tot = UpdateStats {
            policy_loss: ta.policy_loss,
            entropy: ta.entropy,
            approx_kl: ta.approx_kl,
            clip_frac: ta.clip_frac,
            distill_loss: ta.distill_loss,
            distill_frac: ta.distill_frac,
            actor_grad_norm: ta.actor_grad_norm,
            value_loss: tc.value_loss,
            critic_grad_norm: tc.critic_grad_norm,
        };
        Ok(mean_stats(tot, count))
    }
}

/// Minibatch means of summed statistics.
fn mean_stats(mut tot: UpdateStats, count: f32) -> UpdateStats {
    for v in [
        &mut tot.policy_loss,
        &mut tot.value_loss,
        &mut tot.entropy,
        &mut tot.approx_kl,
        &mut tot.clip_frac,
        &mut tot.actor_grad_norm,
        &mut tot.critic_grad_norm,
        &mut tot.distill_loss,
        &mut tot.distill_frac,
    ] {
        *v /= count.max(1.0);
    }
    tot
}
