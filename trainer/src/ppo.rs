//! The MAPPO update, top to bottom: GAE -> advantage normalisation -> epochs
//! of shuffled recurrent minibatches -> losses -> backward -> clip -> Adam.
//!
//! A minibatch is a set of data chunks: `chunk_len` consecutive world-steps of
//! the world-major rollout (a chunk may run from the end of one world's
//! episode into the next world's start, as the authors' recurrent generator
//! does; the recurrent state is reset there). Each minibatch is split into
//! [`GRAD_SHARDS`] halves whose gradients are computed on separate threads
//! and summed in a fixed order, so results do not depend on the thread count.

use crate::config::TrainConfig;
use crate::gae::gae;
use crate::loss::{policy_loss, value_loss, PolicyStats};
use crate::model::Model;
use crate::rollout::Rollout;
use crate::valuenorm::ValueNorm;
use policy::{clip_grad_norm, ActorCache, Adam, CriticCache, SeqInput};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};
use shm_types::{GraphBatch, NUM_ACTIONS};

/// Gradient shards per minibatch.
pub const GRAD_SHARDS: usize = 2;

/// Minibatches of at least this many chunks are split into [`GRAD_SHARDS`]
/// halves; smaller ones run whole, the actor and the critic on two threads.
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

impl GradShard {
    /// Gathers chunks `ids` of the rollout into time-major sequence inputs (instance `s = t * C + c`).
    fn gather(
        &mut self,
        ro: &Rollout,
        ids: &[usize],
        chunk_len: usize,
        adv_norm: &[f32],
        vn: Option<&ValueNorm>,
        uses_graph: bool,
    ) {
        let (n, od, h, t_ro) = (ro.n, ro.obs_dim, ro.hidden, ro.t);
        let c_n = ids.len();
        let s_n = chunk_len * c_n;
        self.obs.resize(s_n * n * od, 0.0);
        self.reset.resize(s_n, false);
        self.actions.resize(s_n * n, 0);
        self.old_logp.resize(s_n * n, 0.0);
        self.adv.resize(s_n * n, 0.0);
        self.old_values.resize(s_n, 0.0);
        self.returns.resize(s_n, 0.0);
        self.h_actor.resize(c_n * n * h, 0.0);
        self.h_critic.resize(c_n * h, 0.0);
        self.graph.clear(0, n);
        for (c, &id) in ids.iter().enumerate() {
            let e0 = id * chunk_len;
            self.h_actor[c * n * h..(c + 1) * n * h].copy_from_slice(&ro.h_actor[e0 * n * h..(e0 + 1) * n * h]);
            self.h_critic[c * h..(c + 1) * h].copy_from_slice(&ro.h_critic[e0 * h..(e0 + 1) * h]);
        }
        for tt in 0..chunk_len {
            for (c, &id) in ids.iter().enumerate() {
                let e = id * chunk_len + tt;
                let s = tt * c_n + c;
                self.obs[s * n * od..(s + 1) * n * od].copy_from_slice(&ro.obs[e * n * od..(e + 1) * n * od]);
                self.reset[s] = ro.starts[e];
                self.actions[s * n..(s + 1) * n].copy_from_slice(&ro.actions[e * n..(e + 1) * n]);
                self.old_logp[s * n..(s + 1) * n].copy_from_slice(&ro.logp[e * n..(e + 1) * n]);
                self.adv[s * n..(s + 1) * n].fill(adv_norm[e]);
                self.old_values[s] = ro.values[e];
                self.returns[s] = match vn {
                    Some(v) => v.normalize(ro.ret[e]),
                    None => ro.ret[e],
                };
                if uses_graph {
                    let (w, t) = (e / t_ro, e % t_ro);
                    let (g, lw) = ro.graph_of(w, t);
                    self.graph.append_instance(g, lw);
                }
            }
        }
    }

    /// Forward and backward of both networks on the gathered chunks; `scale`
    /// is this shard's share of the minibatch (its losses are means over the shard).
    /// `parallel_nets` runs the critic on a second thread beside the actor (same
    /// arithmetic as running them one after the other).
    fn grads(&mut self, model: &Model, cfg: &TrainConfig, c_n: usize, n: usize, scale: f32, parallel_nets: bool) {
        let t = cfg.chunk_len;
        let GradShard {
            obs,
            graph,
            reset,
            h_actor,
            h_critic,
            actions,
            old_logp,
            adv,
            old_values,
            returns,
            dlogits,
            dvalues,
            actor_cache,
            critic_cache,
            actor_grads,
            critic_grads,
            pstats,
            vloss,
        } = self;
        actor_grads.resize(model.actor_params.len(), 0.0);
        actor_grads.fill(0.0);
        critic_grads.resize(model.critic_params.len(), 0.0);
        critic_grads.fill(0.0);
        let graph = model.uses_graph().then_some(&*graph);
        let (obs, reset) = (&*obs, &*reset);
        let mut actor_job = || {
            let xa = SeqInput { t, c: c_n, n, obs, graph, reset, h0: h_actor };
            model.actor.forward(&model.actor_params, actor_cache, &xa);
            dlogits.resize(t * c_n * n * NUM_ACTIONS, 0.0);
            *pstats = policy_loss(actor_cache.logits(), actions, old_logp, adv, cfg.clip, cfg.entropy_coef, dlogits);
            dlogits.iter_mut().for_each(|d| *d *= scale);
            model.actor.backward(&model.actor_params, actor_cache, dlogits, actor_grads);
        };
        let mut critic_job = || {
            let xc = SeqInput { t, c: c_n, n, obs, graph, reset, h0: h_critic };
            model.critic.forward(&model.critic_params, critic_cache, &xc);
            dvalues.resize(t * c_n, 0.0);
            *vloss = value_loss(
                critic_cache.values(),
                old_values,
                returns,
                cfg.clip,
                cfg.huber_delta,
                cfg.value_loss_coef,
                dvalues,
            );
            dvalues.iter_mut().for_each(|d| *d *= scale);
            model.critic.backward(&model.critic_params, critic_cache, dvalues, critic_grads);
        };
        if parallel_nets {
            std::thread::scope(|sc| {
                let h = sc.spawn(|| policy::fpmode::flushed(critic_job));
                actor_job();
                h.join().expect("critic thread panicked");
            });
        } else {
            actor_job();
            critic_job();
        }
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
        // 1. GAE, then advantages normalised over the whole batch.
        self.compute_gae(ro, cfg);
        let m = ro.adv.len() as f64;
        let mean = ro.adv.iter().map(|&a| a as f64).sum::<f64>() / m;
        let var = ro.adv.iter().map(|&a| (a as f64 - mean).powi(2)).sum::<f64>() / m;
        let std = var.sqrt() as f32;
        self.adv_norm.clear();
        self.adv_norm.extend(ro.adv.iter().map(|&a| (a - mean as f32) / (std + 1e-5)));
        if !std.is_finite() {
            return Err(NanError("the advantages (rewards or values are not finite)".into()));
        }

        let chunks = cfg.chunks();
        let per_mb = chunks / cfg.num_mini_batch;
        let mut ids: Vec<usize> = (0..chunks).collect();
        let mut tot = UpdateStats::default();
        let mut count = 0.0f32;
        let uses_graph = model.uses_graph();
        for epoch in 0..cfg.ppo_epochs {
            let mut rng =
                rand_pcg::Pcg64Mcg::seed_from_u64(cfg.seed ^ (iteration << 20) ^ (epoch as u64) ^ 0x5EED_0F_E90C);
            ids.shuffle(&mut rng);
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
                // (the authors' 4 chunks) stay whole, with actor and critic on two threads.
                let halve = mb.len() >= HALVE_AT_CHUNKS;
                let split = if halve { mb.len().div_ceil(GRAD_SHARDS) } else { mb.len() };
                let parts: Vec<&[usize]> = mb.chunks(split).collect();
                let model_ref: &Model = model;
                let adv_norm = &self.adv_norm;
                let ro_ref: &Rollout = ro;
                let run = |sh: &mut GradShard, part: &[usize]| {
                    sh.gather(ro_ref, part, cfg.chunk_len, adv_norm, vn, uses_graph);
                    sh.grads(
                        model_ref,
                        cfg,
                        part.len(),
                        ro_ref.n,
                        part.len() as f32 / mb.len() as f32,
                        !halve && cfg.threads > 1,
                    );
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
                let mut st = UpdateStats::default();
                for (k, part) in parts.iter().enumerate() {
                    let wgt = part.len() as f32 / mb.len() as f32;
                    let s = &self.shards[k];
                    st.policy_loss += wgt * s.pstats.policy_loss;
                    st.entropy += wgt * s.pstats.entropy;
                    st.approx_kl += wgt * s.pstats.approx_kl;
                    st.clip_frac += wgt * s.pstats.clip_frac;
                    st.value_loss += wgt * s.vloss;
                }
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
                tot.actor_grad_norm += st.actor_grad_norm;
                tot.critic_grad_norm += st.critic_grad_norm;
                count += 1.0;
            }
        }
        for v in [
            &mut tot.policy_loss,
            &mut tot.value_loss,
            &mut tot.entropy,
            &mut tot.approx_kl,
            &mut tot.clip_frac,
            &mut tot.actor_grad_norm,
            &mut tot.critic_grad_norm,
        ] {
            *v /= count.max(1.0);
        }
        Ok(tot)
    }
}
