//! The off-policy baselines of the paper (MADDPG, MATD3, QMIX, VDN; their
//! MLP variants) as an [`Algorithm`]: K worlds stepped together, one
//! transition per world per step into a replay [`buffer`], one update per
//! vector step, target networks (soft or hard updates), epsilon-greedy (QMIX,
//! VDN) or Gumbel (MADDPG, MATD3) exploration, rewards normalised by the
//! buffer's moments. One iteration is one episode of every world.
//!
//! Every random choice is a counter-based draw of (seed, stream, counters) or a
//! generator seeded from (seed, update), so a run is the same whatever the
//! thread count and a resumed run continues bit for bit (the checkpoint holds
//! the buffer). The settings and the authors' bugs we fixed are in
//! `trainer/BASELINES.md`.

pub mod buffer;
pub mod ckpt;
pub mod ddpg;
pub mod nets;
pub mod qmix;

use crate::algo::{AlgoStats, Algorithm, AlgorithmKind, IterationReport};
use crate::eval::EVAL_SEED_OFFSET;
use crate::model::ObsSource;
use crate::run::{RunOptions, RunSpec, TrainError};
use buffer::{Batch, Buffer, EpisodeBuffer, SeqBatch};
use ddpg::{agent_major, Ddpg};
use nets::{Stack, StackCache};
use policy::gumbel::{argmax, gumbel};
use qmix::Qmix;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};
use shm_types::NUM_ACTIONS as A;
use std::path::Path;
use std::time::Instant;
use world_server::{EnvConfig, EpisodeMetrics, MetricsSummary, ObsMode, VecEnv};

/// Stream salts of the counter-based draws.
pub(crate) const SALT_EPS: u64 = 0x0E75_0001;
pub(crate) const SALT_RANDOM_ACTION: u64 = 0x0E75_0002;
pub(crate) const SALT_EXPLORE_GUMBEL: u64 = 0x0E75_0003;
pub(crate) const SALT_TARGET_GUMBEL: u64 = 0x0E75_0004;
pub(crate) const SALT_UPDATE_GUMBEL: u64 = 0x0E75_0005;
const SALT_SAMPLE: u64 = 0x0E75_0006;

/// A uniform draw in [0, 1) from `(seed, a, b, c, d)` (see `policy::categorical::action_uniform`).
pub(crate) fn uniform(seed: u64, a: u64, b: u64, c: u64, d: u64) -> f32 {
    policy::categorical::action_uniform(seed, a, b, c, d)
}

/// How target networks follow the online ones.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TargetUpdate {
    /// `target <- tau online + (1 - tau) target` after every (actor) update.
    Soft {
        /// Interpolation factor (authors: 0.005).
        tau: f32,
    },
    /// `target <- online` once at least this many env-steps passed since the last copy
    /// (authors' VDN: 200).
    Hard {
        /// Env-steps between copies.
        every_env_steps: u64,
    },
}

/// Settings of an off-policy run (defaults per algorithm: [`OffPolicyConfig::authors`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OffPolicyConfig {
    /// Hidden width of every network (authors: 64).
    pub hidden: usize,
    /// Adam learning rate (authors: 7e-4).
    pub lr: f32,
    /// Adam epsilon (authors: 1e-5).
    pub adam_eps: f32,
    /// Discount (authors: 0.99).
    pub gamma: f32,
    /// Gradient-norm clip (authors: 10).
    pub max_grad_norm: f32,
    /// Replay capacity in transitions (authors: 500k MADDPG/MATD3, 5000 QMIX/VDN); in
    /// whole episodes for the recurrent variants (authors: 5000).
    pub buffer_size: usize,
    /// Minibatch in transitions (authors: 1000 MADDPG/MATD3, 32 QMIX/VDN); in whole
    /// episodes for the recurrent variants (authors: 32).
    pub batch_size: usize,
    /// Target updates.
    pub target_update: TargetUpdate,
    /// Exploration epsilon at the start (authors: 1.0).
    pub epsilon_start: f32,
    /// Exploration epsilon after the anneal (authors: 0.05).
    pub epsilon_finish: f32,
    /// Env-steps over which epsilon falls linearly (authors: 50k).
    pub epsilon_anneal_env_steps: u64,
    /// Normalise sampled rewards by the buffer's mean and std (authors: on).
    pub reward_normalisation: bool,
    /// One network shared by the agents (authors: on, except RMADDPG's script).
    pub share_policy: bool,
    /// Two Q heads with the minimum in the target (MATD3).
    pub twin_q: bool,
    /// Critic updates per actor and target update (MATD3: 2).
    pub policy_delay: usize,
    /// Target actions by a Gumbel sample of the target actor (MATD3's smoothing) instead of its argmax.
    pub target_gumbel: bool,
    /// MADDPG/MATD3: weight of the actor's logit regulariser `mean(z^2)` (Lowe et al.'s
    /// MADDPG: 1e-3; see trainer/BASELINES.md).
    pub actor_logit_reg: f32,
    /// QMIX hypernetwork hidden width (authors: 64).
    pub hypernet_hidden: usize,
    /// QMIX mixing width (authors: 32).
    pub mixer_embed: usize,
}

impl OffPolicyConfig {
    /// The authors' settings of `kind` (an off-policy kind).
    pub fn authors(kind: AlgorithmKind) -> Self {
        use AlgorithmKind as K;
        let ddpg = matches!(kind, K::Maddpg | K::Matd3 | K::Rmaddpg | K::Rmatd3);
        let td3 = matches!(kind, K::Matd3 | K::Rmatd3);
        let rec = kind.is_recurrent();
        OffPolicyConfig {
            hidden: 64,
            lr: 7e-4,
            adam_eps: 1e-5,
            gamma: 0.99,
            max_grad_norm: 10.0,
            buffer_size: if rec {
                5000
            } else if ddpg {
                500_000
            } else {
                5000
            },
            batch_size: if rec {
                32
            } else if ddpg {
                1000
            } else {
                32
            },
            target_update: if kind == K::Vdn {
                TargetUpdate::Hard { every_env_steps: 200 }
            } else if kind == K::Rvdn {
                // The authors' every 200 episodes, of 25 steps.
                TargetUpdate::Hard { every_env_steps: 200 * 25 }
            } else {
                TargetUpdate::Soft { tau: 0.005 }
            },
            epsilon_start: 1.0,
            epsilon_finish: 0.05,
            epsilon_anneal_env_steps: 50_000,
            reward_normalisation: true,
            share_policy: kind != K::Rmaddpg,
            twin_q: td3,
            policy_delay: if td3 { 2 } else { 1 },
            target_gumbel: td3,
            actor_logit_reg: 1e-3,
            hypernet_hidden: 64,
            mixer_embed: 32,
        }
    }

    /// Checks the settings; the error names the field.
    pub fn validate(&self) -> Result<(), String> {
        for (name, v) in [
            ("hidden", self.hidden),
            ("buffer_size", self.buffer_size),
            ("batch_size", self.batch_size),
            ("policy_delay", self.policy_delay),
            ("hypernet_hidden", self.hypernet_hidden),
            ("mixer_embed", self.mixer_embed),
        ] {
            if v == 0 {
                return Err(format!("off-policy config: {name} must be at least 1"));
            }
        }
        if !(self.lr > 0.0 && self.lr.is_finite()) || !(0.0..=1.0).contains(&self.gamma) {
            return Err("off-policy config: lr must be positive and gamma in [0, 1]".into());
        }
        if let TargetUpdate::Soft { tau } = self.target_update {
            if !(tau > 0.0 && tau <= 1.0) {
                return Err(format!("off-policy config: tau = {tau} must lie in (0, 1]"));
            }
        }
        Ok(())
    }
}

impl AlgorithmKind {
    /// Whether this is one of the off-policy baselines.
    pub fn is_off_policy(self) -> bool {
        self != AlgorithmKind::Mappo
    }

    /// Whether this is a recurrent (episode-buffer) variant.
    pub fn is_recurrent(self) -> bool {
        matches!(self, AlgorithmKind::Rmaddpg | AlgorithmKind::Rmatd3 | AlgorithmKind::Rqmix | AlgorithmKind::Rvdn)
    }

    /// The `--model` name.
    pub fn name(self) -> &'static str {
        match self {
            AlgorithmKind::Mappo => "mappo",
            AlgorithmKind::Maddpg => "maddpg",
            AlgorithmKind::Matd3 => "matd3",
            AlgorithmKind::Qmix => "qmix",
            AlgorithmKind::Vdn => "vdn",
            AlgorithmKind::Rmaddpg => "rmaddpg",
            AlgorithmKind::Rmatd3 => "rmatd3",
            AlgorithmKind::Rqmix => "rqmix",
            AlgorithmKind::Rvdn => "rvdn",
        }
    }
}

/// The off-policy statistics of one iteration (means over its updates).
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize)]
pub struct OffPolicyStats {
    /// TD loss (critic, or team value).
    pub td_loss: f32,
    /// Actor loss `-Q` (MADDPG, MATD3; 0 otherwise).
    pub pi_loss: f32,
    /// Mean online Q of the sampled actions (team value for QMIX, VDN).
    pub q_mean: f32,
    /// Mean gradient norm before clipping (critic, or agents and mixer).
    pub q_grad_norm: f32,
    /// Exploration epsilon at the end of the iteration.
    pub epsilon: f32,
    /// Updates so far.
    pub updates: u64,
    /// Transitions in the buffer.
    pub buffer_len: usize,
}

/// The networks of one family.
pub enum Nets {
    /// MADDPG, MATD3.
    Ddpg(Ddpg),
    /// QMIX, VDN.
    Qmix(Qmix),
}

impl Nets {
    /// The per-agent network that acts (actor logits, or agent Q values).
    pub fn acting(&self) -> &Stack {
        match self {
            Nets::Ddpg(d) => &d.actor,
            Nets::Qmix(q) => &q.q,
        }
    }
}

/// An off-policy run in progress.
pub struct OffPolicy {
    /// The run.
    pub spec: RunSpec,
    /// Its settings.
    pub cfg: OffPolicyConfig,
    /// Observation mode.
    pub mode: ObsMode,
    /// Agents.
    pub n: usize,
    /// Observation width.
    pub od: usize,
    /// Networks.
    pub nets: Nets,
    /// Replay buffer of transitions (MLP variants).
    pub buffer: Buffer,
    /// Replay buffer of whole episodes (recurrent variants).
    pub episodes: Option<EpisodeBuffer>,
    /// Updates done.
    pub updates: u64,
    /// Env-steps done.
    pub env_steps: u64,
    /// Env-steps at the last hard target copy.
    pub last_hard: u64,
    env: Option<VecEnv>,
    batch: Batch,
    seq_batch: SeqBatch,
}

impl OffPolicy {
    /// Fresh networks and an empty buffer for `spec`.
    pub fn new(spec: &RunSpec) -> Result<Self, String> {
        let kind = spec.algorithm;
        let cfg = spec.offpolicy.clone().unwrap_or_else(|| OffPolicyConfig::authors(kind));
        cfg.validate()?;
        let mode = match spec.source {
            ObsSource::Flat(m) => m,
            ObsSource::Graph => return Err("the off-policy baselines read flat observations (--obs-mode)".into()),
        };
        let probe = VecEnv::new(&spec.env, 0, 0, 1).map_err(|e| e.to_string())?;
        let (n, od) = (spec.env.agents, probe.obs_dim(mode));
        let seed = spec.train.seed;
        let nets = match kind {
            AlgorithmKind::Maddpg | AlgorithmKind::Matd3 | AlgorithmKind::Rmaddpg | AlgorithmKind::Rmatd3 => {
                Nets::Ddpg(Ddpg::new(&cfg, n, od, kind.is_recurrent(), seed))
            }
            AlgorithmKind::Qmix | AlgorithmKind::Rqmix => {
                Nets::Qmix(Qmix::new(&cfg, n, od, true, kind.is_recurrent(), seed))
            }
            AlgorithmKind::Vdn | AlgorithmKind::Rvdn => {
                Nets::Qmix(Qmix::new(&cfg, n, od, false, kind.is_recurrent(), seed))
            }
            AlgorithmKind::Mappo => return Err("MAPPO is not an off-policy algorithm".into()),
        };
        Ok(OffPolicy {
            spec: spec.clone(),
            buffer: Buffer::new(if kind.is_recurrent() { 1 } else { cfg.buffer_size }, n, od),
            episodes: kind.is_recurrent().then(|| EpisodeBuffer::new(cfg.buffer_size, n, od, spec.env.episode_len)),
            seq_batch: SeqBatch::default(),
            cfg,
            mode,
            n,
            od,
            nets,
            updates: 0,
            env_steps: 0,
            last_hard: 0,
            env: None,
            batch: Batch::default(),
        })
    }

    /// A fresh or resumed run (resume: the newest checkpoint of `opts.out`), and its iteration.
    pub fn start(spec: &RunSpec, opts: &RunOptions) -> Result<(Self, u64), TrainError> {
        if opts.init_from.is_some() {
            return Err(TrainError::Invalid("--init-from: not supported by the off-policy baselines".into()));
        }
        if opts.collector != crate::run::CollectorKind::InProcess {
            return Err(TrainError::Invalid("--collector swarm trains InforMARL only".into()));
        }
        if spec.train.rollout_len != spec.env.episode_len {
            return Err(TrainError::Invalid("off-policy runs: rollout_len must equal the episode length".into()));
        }
        if opts.resume {
            if let Some(path) = ckpt::latest(&opts.out).map_err(TrainError::Invalid)? {
                let (_, mut me, it) = ckpt::load(&path).map_err(TrainError::Invalid)?;
                me.spec = spec.clone();
                eprintln!("resuming from {} (iteration {it})", path.display());
                return Ok((me, it));
            }
        }
        Ok((OffPolicy::new(spec).map_err(TrainError::Invalid)?, 0))
    }

    /// Exploration epsilon after `env_steps` env-steps.
    pub fn epsilon(&self, env_steps: u64) -> f32 {
        let c = &self.cfg;
        let f = (env_steps as f64 / c.epsilon_anneal_env_steps.max(1) as f64).min(1.0) as f32;
        c.epsilon_start + (c.epsilon_finish - c.epsilon_start) * f
    }

    /// Actions `[K, N]` of the worlds of `env` from observations `obs [K, N, od]`: greedy,
    /// or explored (uniform with probability epsilon, else a Gumbel sample of the
    /// actor (MADDPG, MATD3) or the argmax of Q (QMIX, VDN)).
    /// `h [N, K, hidden]`: the recurrent variants' states, carried from step to step.
    fn act(
        &self,
        env: &VecEnv,
        obs: &[f32],
        cache: &mut StackCache,
        eps: Option<f32>,
        h: &mut [f32],
        actions: &mut [u8],
    ) {
        let (n, od, k) = (self.n, self.od, env.worlds());
        let mut x = Vec::new();
        agent_major(obs, n, od, &mut x);
        let net = self.nets.acting();
        if net.recurrent() {
            net.forward_step(cache, &x, n, k, h);
        } else {
            net.forward(false, cache, &x, 1, n, k);
        }
        let seed = self.spec.train.seed;
        let gumbel_explore = matches!(self.nets, Nets::Ddpg(_));
        for i in 0..n {
            let z = net.out(cache, i);
            for w in 0..k {
                let zr = &z[w * A..(w + 1) * A];
                let (e, wg, t) = (env.episode(w), (env.first_world() + w) as u64, env.steps_done(w) as u64);
                let a = match eps {
                    None => argmax(zr),
                    Some(eps) => {
                        let key = |salt: u64, extra: u64| uniform(seed ^ salt, e, wg, (i as u64) << 8 | extra, t);
                        if key(SALT_EPS, 0) < eps {
                            ((key(SALT_RANDOM_ACTION, 0) * A as f32) as usize).min(A - 1)
                        } else if gumbel_explore {
                            let mut p = [0.0f32; A];
                            for (j, pj) in p.iter_mut().enumerate() {
                                *pj = zr[j] + gumbel(key(SALT_EXPLORE_GUMBEL, j as u64));
                            }
                            argmax(&p)
                        } else {
                            argmax(zr)
                        }
                    }
                };
                actions[w * n + i] = a as u8;
            }
        }
    }

    /// One update from a sampled minibatch; returns (td loss, actor loss, q mean, grad norm).
    fn learn(&mut self) -> (f32, Option<f32>, f32, f32) {
        let seed = self.spec.train.seed;
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(
            (seed ^ SALT_SAMPLE).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ self.updates.wrapping_mul(0xBF58_476D_1CE4_E5B9),
        );
        let seq = match &self.episodes {
            Some(eb) => {
                eb.sample(self.cfg.batch_size, self.cfg.reward_normalisation, &mut rng, &mut self.seq_batch);
                true
            }
            None => {
                self.buffer.sample(self.cfg.batch_size, self.cfg.reward_normalisation, &mut rng, &mut self.batch);
                false
            }
        };
        let out = match &mut self.nets {
            Nets::Ddpg(d) => {
                let s = if seq {
                    d.update_seq(&self.cfg, &self.seq_batch, seed, self.updates)
                } else {
                    d.update(&self.cfg, &self.batch, seed, self.updates)
                };
                (s.critic_loss, s.actor_loss, s.q_mean, s.critic_grad_norm)
            }
            Nets::Qmix(q) => {
                let s = if seq { q.update_seq(&self.cfg, &self.seq_batch) } else { q.update(&self.cfg, &self.batch) };
                if let TargetUpdate::Soft { tau } = self.cfg.target_update {
                    q.soft_update(tau);
                }
                (s.loss, None, s.q_mean, s.grad_norm)
            }
        };
        self.updates += 1;
        if let TargetUpdate::Hard { every_env_steps } = self.cfg.target_update {
            if self.env_steps - self.last_hard >= every_env_steps {
                match &mut self.nets {
                    Nets::Ddpg(d) => {
                        d.actor.hard_update();
                        d.critic.hard_update();
                    }
                    Nets::Qmix(q) => q.hard_update(),
                }
                self.last_hard = self.env_steps;
            }
        }
        out
    }

    /// Greedy evaluation over `episodes` fresh episodes (one per world) of `env`.
    pub fn evaluate_greedy(&self, env: &EnvConfig, episodes: usize, seed: u64) -> Result<MetricsSummary, String> {
        let _flush = policy::fpmode::FlushGuard::new();
        let mut venv = VecEnv::new(env, seed.wrapping_add(EVAL_SEED_OFFSET), 0, episodes).map_err(|e| e.to_string())?;
        if venv.agents() != self.n || venv.obs_dim(self.mode) != self.od {
            return Err(format!(
                "this {} policy was trained with {} agents ({}-wide observations); the evaluation worlds differ",
                self.spec.algorithm.name(),
                self.n,
                self.od
            ));
        }
        venv.reset_all();
        let (k, n) = (episodes, self.n);
        let mut obs = vec![0.0; k * n * self.od];
        let (mut actions, mut rewards) = (vec![0u8; k * n], vec![0.0; k * n]);
        let mut cache = StackCache::default();
        let mut eps = Vec::new();
        let mut h = vec![0.0f32; n * k * self.nets.acting().hidden()];
        for _ in 0..env.episode_len {
            venv.obs(self.mode, &mut obs);
            self.act(&venv, &obs, &mut cache, None, &mut h, &mut actions);
            venv.step(&actions, &mut rewards);
        }
        for w in 0..k {
            eps.push(venv.episode_metrics(w));
        }
        Ok(MetricsSummary::from_episodes(&eps))
    }
}

impl Algorithm for OffPolicy {
    fn name(&self) -> &'static str {
        self.spec.algorithm.name()
    }

    fn iterate(&mut self, iteration: u64) -> Result<IterationReport, TrainError> {
        let _flush = policy::fpmode::FlushGuard::new();
        let t0 = Instant::now();
        let (k, n, od, ep_len) = (self.spec.train.worlds, self.n, self.od, self.spec.env.episode_len);
        let mut env = match self.env.take() {
            Some(e) => e,
            None => {
                let mut e = VecEnv::new(&self.spec.env, self.spec.train.seed, 0, k)
                    .map_err(|e| TrainError::Invalid(e.to_string()))?;
                // As after `iteration` iterations: the next reset starts episode iteration + 1.
                for w in 0..k {
                    if e.episode(w) != iteration {
                        e.start_episode_number(w, iteration);
                    }
                }
                e
            }
        };
        env.reset_all();
        let mut obs = vec![0.0; k * n * od];
        let mut next = vec![0.0; k * n * od];
        let (mut actions, mut rewards) = (vec![0u8; k * n], vec![0.0; k * n]);
        let mut cache = StackCache::default();
        let mut episodes: Vec<EpisodeMetrics> = Vec::new();
        let (mut sums, mut pi_sum, mut pi_count, mut count) = ([0.0f64; 3], 0.0f64, 0u32, 0u32);
        let mut update_s = 0.0;
        env.obs(self.mode, &mut obs);
        let recurrent = self.episodes.is_some();
        let mut h = vec![0.0f32; if recurrent { n * k * self.nets.acting().hidden() } else { 0 }];
        // Recurrent variants: each world's episode, `[K, T + 1, N, od]` observations etc.
        let (wo, wa) = ((ep_len + 1) * n * od, ep_len * n);
        let mut ep_obs = vec![0.0f32; if recurrent { k * wo } else { 0 }];
        let mut ep_act = vec![0u8; if recurrent { k * wa } else { 0 }];
        let mut ep_rew = vec![0.0f32; if recurrent { k * ep_len } else { 0 }];
        let mut ep_done = vec![0.0f32; if recurrent { k * ep_len } else { 0 }];
        for t in 0..ep_len {
            let eps = self.epsilon(self.env_steps);
            self.act(&env, &obs, &mut cache, Some(eps), &mut h, &mut actions);
            env.step(&actions, &mut rewards);
            env.obs(self.mode, &mut next);
            for w in 0..k {
                let done = env.steps_done(w) >= ep_len;
                let (o, a) = (&obs[w * n * od..(w + 1) * n * od], &actions[w * n..(w + 1) * n]);
                if recurrent {
                    ep_obs[w * wo + t * n * od..w * wo + (t + 1) * n * od].copy_from_slice(o);
                    if t + 1 == ep_len {
                        ep_obs[w * wo + (t + 1) * n * od..(w + 1) * wo]
                            .copy_from_slice(&next[w * n * od..(w + 1) * n * od]);
                    }
                    ep_act[w * wa + t * n..w * wa + (t + 1) * n].copy_from_slice(a);
                    ep_rew[w * ep_len + t] = rewards[w * n];
                    ep_done[w * ep_len + t] = if done { 1.0 } else { 0.0 };
                } else {
                    self.buffer.push(o, a, rewards[w * n], &next[w * n * od..(w + 1) * n * od], done);
                }
                if done {
                    episodes.push(env.episode_metrics(w));
                }
            }
            self.env_steps += k as u64;
            std::mem::swap(&mut obs, &mut next);
            // Recurrent variants: the episodes go in at the end, one update per episode.
            let updates_now = if recurrent {
                if t + 1 < ep_len {
                    0
                } else {
                    let eb = self.episodes.as_mut().expect("recurrent");
                    for w in 0..k {
                        eb.push(
                            &ep_obs[w * wo..(w + 1) * wo],
                            &ep_act[w * wa..(w + 1) * wa],
                            &ep_rew[w * ep_len..(w + 1) * ep_len],
                            &ep_done[w * ep_len..(w + 1) * ep_len],
                        );
                    }
                    if eb.len >= self.cfg.batch_size {
                        k
                    } else {
                        0
                    }
                }
            } else {
                usize::from(self.buffer.len >= self.cfg.batch_size)
            };
            for _ in 0..updates_now {
                let t1 = Instant::now();
                let (l, pi, q, g) = self.learn();
                update_s += t1.elapsed().as_secs_f64();
                for (s, v) in sums.iter_mut().zip([l, q, g]) {
                    *s += v as f64;
                }
                if let Some(p) = pi {
                    pi_sum += p as f64;
                    pi_count += 1;
                }
                count += 1;
                if !(l.is_finite() && q.is_finite()) {
                    return Err(TrainError::Numeric(format!("non-finite TD loss or Q at update {}", self.updates)));
                }
            }
        }
        self.env = Some(env);
        let c = count.max(1) as f64;
        let stats = OffPolicyStats {
            td_loss: (sums[0] / c) as f32,
            pi_loss: (pi_sum / pi_count.max(1) as f64) as f32,
            q_mean: (sums[1] / c) as f32,
            q_grad_norm: (sums[2] / c) as f32,
            epsilon: self.epsilon(self.env_steps),
            updates: self.updates,
            buffer_len: self.episodes.as_ref().map_or(self.buffer.len, |e| e.len),
        };
        let total = t0.elapsed().as_secs_f64();
        Ok(IterationReport {
            agents: n,
            env_steps: self.env_steps_per_iteration(),
            rollout_s: total - update_s,
            update_s,
            episodes,
            stats: AlgoStats::OffPolicy(stats),
        })
    }

    fn env_steps_per_iteration(&self) -> u64 {
        (self.spec.train.worlds * self.spec.env.episode_len) as u64
    }

    fn evaluate(&self, env: &EnvConfig, episodes: usize, seed: u64, _threads: usize) -> Result<MetricsSummary, String> {
        self.evaluate_greedy(env, episodes, seed)
    }

    fn save(&self, out: &Path, iteration: u64, env_steps: u64) -> Result<(), TrainError> {
        debug_assert_eq!(env_steps, self.env_steps);
        ckpt::save(out, self, iteration)
    }
}
