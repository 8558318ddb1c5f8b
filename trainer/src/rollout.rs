//! Rollout storage and the in-process collector.
//!
//! The K worlds of a run are split into a fixed number of shards (at most
//! [`SHARDS`], independent of the thread count); each shard owns a `VecEnv`
//! over its world range and runs its whole rollout on one thread with its own
//! network caches. The action of agent i in world w at step t of episode e is
//! drawn with `policy::categorical::action_uniform(seed, e, w, i, t)`, a
//! counter-based draw: a rollout is the same whatever the thread count, and an
//! agent process of the swarm draws the very same action.
//!
//! Storage is world-major: entry `(w, t)` of a `[K, T, ...]` array sits at
//! `w * T + t`.

use crate::loss::NO_TARGET;
use crate::model::{Model, ObsSource};
use policy::categorical::action_uniform;
use policy::{ActorCache, CriticCache, SeqInput};
use shm_types::{GraphBatch, NUM_ACTIONS};
use world_server::shield::{shielded_actions, ShieldConfig, ShieldMemory, ShieldScratch};
use world_server::{EnvConfig, EpisodeMetrics, VecEnv};

/// Number of world shards a rollout is split into (and so the parallelism of collection).
pub const SHARDS: usize = 2;

/// Samples an action from logits (5) with the uniform draw `u`; returns (action, log-prob).
pub fn sample_action(logits: &[f32], u: f32) -> (u8, f32) {
    let (a, lp) = policy::categorical::sample_with(logits, u);
    (a as u8, lp)
}

/// The greedy action and its log-prob.
pub fn greedy_action(logits: &[f32]) -> (u8, f32) {
    let (a, lp) = policy::categorical::greedy(logits);
    (a as u8, lp)
}

/// One rollout of `worlds` worlds over `t` steps (world-major arrays).
#[derive(Clone, Debug, Default)]
pub struct Rollout {
    /// Worlds (K).
    pub worlds: usize,
    /// Steps (T).
    pub t: usize,
    /// Agents per world (N).
    pub n: usize,
    /// Width of one agent's observation.
    pub obs_dim: usize,
    /// Recurrent width of the actor and the critic.
    pub hidden: usize,
    /// `[K, T, N, obs_dim]` observations the actor saw.
    pub obs: Vec<f32>,
    /// `[K, T, N]` actions taken.
    pub actions: Vec<u8>,
    /// `[K, T, N]` log-probabilities of the actions under the behaviour policy.
    pub logp: Vec<f32>,
    /// `[K, T, N]` shield distillation's targets: for an agent near its goal, the action
    /// the contact shield would have taken instead of the greedy one; [`NO_TARGET`] where
    /// it would keep it and away from the goal; empty when the run does not distil
    /// (`TrainConfig::distill_shield`, `Shard::distill_targets`).
    pub targets: Vec<u8>,
    /// `[K, T]` critic outputs (normalised units when value normalisation is on).
    pub values: Vec<f32>,
    /// `[K, T]` team reward received after the step.
    pub rewards: Vec<f32>,
    /// `[K, T, N]` each agent's own collision penalty of the step (<= 0), when the worlds
    /// credit penalties to the agents that earned them (`EnvConfig::penalties_own`);
    /// empty otherwise (the penalties are in `rewards`).
    pub own_rewards: Vec<f32>,
    /// `[K, T]` an episode starts at this step (recurrent state reset before it).
    pub starts: Vec<bool>,
    /// `[K, T]` an episode ended (time limit) after this step.
    pub ends: Vec<bool>,
    /// `[K, T]` critic output for the state reached when `ends` (bootstrap mode only).
    pub end_values: Vec<f32>,
    /// `[K, T, N, H]` actor recurrent state fed into the step.
    pub h_actor: Vec<f32>,
    /// `[K, T, H]` critic recurrent state fed into the step.
    pub h_critic: Vec<f32>,
    /// Per shard, per step: the graphs of the shard's worlds (InforMARL only).
    pub graphs: Vec<Vec<GraphBatch>>,
    /// First global world of each shard.
    pub shard_first: Vec<usize>,
    /// `[K, T]` advantages (filled by GAE).
    pub adv: Vec<f32>,
    /// `[K, T, N]` each agent's advantage over its own penalties (filled by GAE when
    /// `own_rewards` is not empty; empty otherwise).
    pub adv_own: Vec<f32>,
    /// `[K, T]` returns (filled by GAE; denormalised units).
    pub ret: Vec<f32>,
    /// Metrics of the episodes that ended in this rollout.
    pub episodes: Vec<EpisodeMetrics>,
}

impl Rollout {
    /// Whether the actor's advantages are per agent (`[K, T, N]`: the team's plus each
    /// agent's own, when the worlds credit penalties to the agents) or shared by a
    /// world's agents (`[K, T]`).
    pub fn advantages_per_agent(&self) -> bool {
        !self.adv_own.is_empty()
    }

    /// Which shard holds global world `w`, and its index there.
    pub fn locate(&self, w: usize) -> (usize, usize) {
        let s = self.shard_first.partition_point(|&f| f <= w) - 1;
        (s, w - self.shard_first[s])
    }

    /// The graph batch of step `t` holding world `w`, and `w`'s index in it.
    pub fn graph_of(&self, w: usize, t: usize) -> (&GraphBatch, usize) {
        let (s, lw) = self.locate(w);
        (&self.graphs[s][t], lw)
    }
}

/// One shard's persistent collection state: its worlds and its scratch.
pub struct Shard {
    /// First global world index.
    pub first: usize,
    /// The worlds.
    pub env: VecEnv,
    /// Actor scratch.
    pub actor_cache: ActorCache,
    /// Critic scratch.
    pub critic_cache: CriticCache,
    /// Current step's observations `[W, N, obs_dim]`.
    obs: Vec<f32>,
    /// Current step's graph.
    graph: GraphBatch,
    /// Rewards of the last step `[W, N]`.
    rewards: Vec<f32>,
    /// Actions `[W, N]`.
    actions: Vec<u8>,
    /// Log-probabilities of the actions `[W, N]`.
    logp: Vec<f32>,
    /// Actor recurrent state `[W, N, H]`.
    h_actor: Vec<f32>,
    /// Critic recurrent state `[W, H]`.
    h_critic: Vec<f32>,
    /// Reset flags of the current step `[W]`.
    reset: Vec<bool>,
    /// The contact shield's memory of each agent's episode `[W, N]` (kept across rollouts).
    shield_memory: Vec<ShieldMemory>,
    /// Shield distillation: the shield whose choices become targets (`None`: off).
    distill: Option<ShieldConfig>,
    /// Shield distillation's own shield memory `[W, N]`, its scratch and the step's
    /// shielded actions `[W, N]`.
    distill_memory: Vec<ShieldMemory>,
    distill_scratch: ShieldScratch,
    distill_actions: Vec<u8>,
}

/// Output of one shard's rollout, in its own world-major layout.
struct ShardOut {
    obs: Vec<f32>,
    actions: Vec<u8>,
    logp: Vec<f32>,
    targets: Vec<u8>,
    values: Vec<f32>,
    rewards: Vec<f32>,
    own_rewards: Vec<f32>,
    starts: Vec<bool>,
    ends: Vec<bool>,
    end_values: Vec<f32>,
    h_actor: Vec<f32>,
    h_critic: Vec<f32>,
    graphs: Vec<GraphBatch>,
    episodes: Vec<EpisodeMetrics>,
}

impl Shard {
    /// A shard over global worlds `[first, first + count)`.
    pub fn new(env_cfg: &EnvConfig, seed: u64, first: usize, count: usize, model: &Model) -> Result<Self, String> {
        let env = VecEnv::new(env_cfg, seed, first, count).map_err(|e| e.to_string())?;
        let n = env.agents();
        let h = model.hidden();
        Ok(Shard {
            first,
            actor_cache: ActorCache::default(),
            critic_cache: CriticCache::default(),
            obs: vec![0.0; count * n * model.obs_dim(&env)],
            graph: GraphBatch::with_shape(count, n),
            rewards: vec![0.0; count * n],
            actions: vec![0; count * n],
            logp: vec![0.0; count * n],
            h_actor: vec![0.0; count * n * h],
            h_critic: vec![0.0; count * h],
            reset: vec![true; count],
            shield_memory: vec![ShieldMemory::default(); count * n],
            distill: None,
            distill_memory: vec![ShieldMemory::default(); count * n],
            distill_scratch: ShieldScratch::default(),
            distill_actions: vec![0; count * n],
            env,
        })
    }

    /// Fills this step's observation (and graph when the model uses one).
    fn observe(&mut self, model: &Model) {
        match model.source {
            ObsSource::Graph => {
                self.env.local_obs(&mut self.obs);
                self.env.build_graph(&mut self.graph);
            }
            ObsSource::Flat(mode) => self.env.obs(mode, &mut self.obs),
        }
    }

    /// Critic values `[W]` of the current observation given the current recurrent state.
    fn critic_values(&mut self, model: &Model) -> &[f32] {
        let w = self.env.worlds();
        let n = self.env.agents();
        let x = SeqInput {
            t: 1,
            c: w,
            n,
            obs: &self.obs,
            graph: model.uses_graph().then_some(&self.graph),
            reset: &self.reset,
            h0: &self.h_critic,
        };
        model.critic.forward(&model.critic_params, &mut self.critic_cache, &x);
        self.critic_cache.values()
    }

    /// Starts a rollout of `t_len` steps with fresh episodes in every world.
    fn begin(&mut self, model: &Model, t_len: usize) -> ShardOut {
        let w_n = self.env.worlds();
        let n = self.env.agents();
        let h = model.hidden();
        let od = self.obs.len() / (w_n * n);
        self.env.reset_all();
        self.reset.iter_mut().for_each(|r| *r = true);
        ShardOut {
            obs: vec![0.0; w_n * t_len * n * od],
            actions: vec![0; w_n * t_len * n],
            logp: vec![0.0; w_n * t_len * n],
            targets: if self.distill.is_some() { vec![NO_TARGET; w_n * t_len * n] } else { Vec::new() },
            values: vec![0.0; w_n * t_len],
            rewards: vec![0.0; w_n * t_len],
            own_rewards: if self.env.config().penalties_own { vec![0.0; w_n * t_len * n] } else { Vec::new() },
            starts: vec![false; w_n * t_len],
            ends: vec![false; w_n * t_len],
            end_values: vec![0.0; w_n * t_len],
            h_actor: vec![0.0; w_n * t_len * n * h],
            h_critic: vec![0.0; w_n * t_len * h],
            graphs: Vec::with_capacity(t_len),
            episodes: Vec::new(),
        }
    }

    /// Step `t` of the rollout: observe, run the actor (and the critic unless
    /// greedy), take the actions `source` chooses, step the worlds.
    #[allow(clippy::too_many_arguments)]
    fn step(
        &mut self,
        out: &mut ShardOut,
        model: &Model,
        t: usize,
        t_len: usize,
        ep_len: usize,
        bootstrap: bool,
        greedy: bool,
        source: &mut dyn ActionSource,
    ) -> Result<(), String> {
        let w_n = self.env.worlds();
        let n = self.env.agents();
        let h = model.hidden();
        let od = self.obs.len() / (w_n * n);
        self.observe(model);
        // Zero the recurrent state of worlds starting an episode (the network does so too
        // through `reset`; storing zeros keeps the stored inputs honest).
        for w in 0..w_n {
            if self.reset[w] {
                self.h_actor[w * n * h..(w + 1) * n * h].fill(0.0);
                self.h_critic[w * h..(w + 1) * h].fill(0.0);
            }
            let e = w * t_len + t;
            out.starts[e] = self.reset[w];
            out.obs[e * n * od..(e + 1) * n * od].copy_from_slice(&self.obs[w * n * od..(w + 1) * n * od]);
            out.h_actor[e * n * h..(e + 1) * n * h].copy_from_slice(&self.h_actor[w * n * h..(w + 1) * n * h]);
            out.h_critic[e * h..(e + 1) * h].copy_from_slice(&self.h_critic[w * h..(w + 1) * h]);
        }
        if model.uses_graph() {
            out.graphs.push(self.graph.clone());
        }
        // Actor.
        let x = SeqInput {
            t: 1,
            c: w_n,
            n,
            obs: &self.obs,
            graph: model.uses_graph().then_some(&self.graph),
            reset: &self.reset,
            h0: &self.h_actor,
        };
        model.actor.forward(&model.actor_params, &mut self.actor_cache, &x);
        self.logp.resize(w_n * n, 0.0);
        source.choose(&self.env, self.first, self.actor_cache.logits(), &mut self.actions, &mut self.logp)?;
        for w in 0..w_n {
            for i in 0..n {
                let e = (w * t_len + t) * n + i;
                out.actions[e] = self.actions[w * n + i];
                out.logp[e] = self.logp[w * n + i];
            }
        }
        if self.distill.is_some() {
            self.distill_targets(&mut out.targets, t, t_len);
        }
        self.h_actor.copy_from_slice(self.actor_cache.h_last());
        // Critic (skipped in evaluation).
        if !greedy {
            let v = self.critic_values(model).to_vec();
            for w in 0..w_n {
                out.values[w * t_len + t] = v[w];
            }
            self.h_critic.copy_from_slice(self.critic_cache.h_last());
        }
        // World.
        self.env.step(&self.actions, &mut self.rewards);
        source.check_rewards(self.first, &self.rewards)?;
        self.reset.iter_mut().for_each(|r| *r = false);
        let mut any_end = false;
        for w in 0..w_n {
            let e = w * t_len + t;
            out.rewards[e] = self.rewards[w * n];
            if !out.own_rewards.is_empty() {
                out.own_rewards[e * n..(e + 1) * n].copy_from_slice(&self.env.own_penalties()[w * n..(w + 1) * n]);
            }
            if self.env.steps_done(w) >= ep_len {
                out.ends[e] = true;
                any_end = true;
            }
        }
        if any_end {
            if bootstrap && !greedy {
                // Value of the state reached at the time limit, before the reset.
                self.observe(model);
                let v = self.critic_values(model).to_vec();
                for w in 0..w_n {
                    let e = w * t_len + t;
                    if out.ends[e] {
                        out.end_values[e] = v[w];
                    }
                }
            }
            for w in 0..w_n {
                if out.ends[w * t_len + t] {
                    out.episodes.push(self.env.episode_metrics(w));
                    if t + 1 < t_len {
                        self.env.reset_world(w);
                    }
                    self.reset[w] = true;
                }
            }
        }
        Ok(())
    }

    /// Shield distillation: the targets `[W, N]` of step `t` into `targets` `[W, T, N]`,
    /// from the actor's logits of the step (in the actor cache): for an agent within the
    /// shield's `goal_zone` of its own goal, where the shield (every agent's greedy action
    /// as its announcement) would take another action than the agent's greedy one, that
    /// action; elsewhere [`NO_TARGET`]. En route the shield's choices are no target:
    /// learned there they taught agents to stop heading for their goals (trainer/SCALING.md,
    /// "Shield distillation"). The shield's memory (its patience) follows the greedy
    /// actions as in an evaluation with `--shield`.
    fn distill_targets(&mut self, targets: &mut [u8], t: usize, t_len: usize) {
        let Some(cfg) = self.distill else { return };
        let n = self.env.agents();
        let logits = self.actor_cache.logits();
        let shielded = &mut self.distill_actions;
        shielded_actions(&cfg, &self.env, logits, &mut self.distill_memory, &mut self.distill_scratch, shielded);
        for w in 0..self.env.worlds() {
            let v = self.env.world(w);
            for i in 0..n {
                let r = w * n + i;
                let (gx, gy) = (v.goal_x[i] - v.pos_x[i], v.goal_y[i] - v.pos_y[i]);
                let near_goal = gx * gx + gy * gy < cfg.goal_zone * cfg.goal_zone;
                let greedy = policy::categorical::argmax(&logits[r * NUM_ACTIONS..(r + 1) * NUM_ACTIONS]);
                if near_goal && usize::from(shielded[r]) != greedy {
                    targets[(w * t_len + t) * n + i] = shielded[r];
                }
            }
        }
    }

    /// Runs a whole rollout of `t_len` steps with actions drawn in-process
    /// (greedy ones through `shield` when given).
    #[allow(clippy::too_many_arguments)]
    fn collect(
        &mut self,
        model: &Model,
        seed: u64,
        t_len: usize,
        ep_len: usize,
        bootstrap: bool,
        greedy: bool,
        shield: Option<ShieldConfig>,
    ) -> ShardOut {
        let mut out = self.begin(model, t_len);
        let memory = std::mem::take(&mut self.shield_memory);
        let mut src = Sampled { seed, greedy, shield, scratch: ShieldScratch::default(), memory };
        for t in 0..t_len {
            self.step(&mut out, model, t, t_len, ep_len, bootstrap, greedy, &mut src)
                .expect("in-process action choice cannot fail");
        }
        self.shield_memory = src.memory;
        out
    }
}

/// Where a rollout's actions come from.
pub trait ActionSource {
    /// Chooses the actions `[W * N]` (and their log-probabilities under the
    /// current policy) of the worlds of `env` (global first world `first`) from the actor's logits.
    fn choose(
        &mut self,
        env: &VecEnv,
        first: usize,
        logits: &[f32],
        actions: &mut [u8],
        logp: &mut [f32],
    ) -> Result<(), String>;
    /// Checks the rewards `[W * N]` the worlds produced (the swarm: against its own).
    fn check_rewards(&mut self, _first: usize, _rewards: &[f32]) -> Result<(), String> {
        Ok(())
    }
}

/// In-process actions: sampled with the counter-based draws, or greedy.
pub struct Sampled {
    /// Run seed of the draws.
    pub seed: u64,
    /// Take the most likely action instead.
    pub greedy: bool,
    /// Greedy actions only: pass them through the contact shield
    /// (`world_server::shield`), as `agent-proc --shield` does.
    pub shield: Option<ShieldConfig>,
    /// The shield's buffers.
    pub scratch: ShieldScratch,
    /// The shield's memory of each agent's episode `[W, N]`, reset at each
    /// world's first step.
    pub memory: Vec<ShieldMemory>,
}

impl ActionSource for Sampled {
    fn choose(
        &mut self,
        env: &VecEnv,
        first: usize,
        logits: &[f32],
        actions: &mut [u8],
        logp: &mut [f32],
    ) -> Result<(), String> {
        let n = env.agents();
        if let Some(cfg) = self.shield.filter(|_| self.greedy) {
            self.memory.resize(env.worlds() * n, ShieldMemory::default());
            shielded_actions(&cfg, env, logits, &mut self.memory, &mut self.scratch, actions);
            for ((lp, &a), z) in logp.iter_mut().zip(actions.iter()).zip(logits.chunks_exact(NUM_ACTIONS)) {
                *lp = policy::categorical::log_prob(z, a as usize);
            }
            return Ok(());
        }
        for w in 0..env.worlds() {
            for i in 0..n {
                let r = w * n + i;
                let z = &logits[r * NUM_ACTIONS..(r + 1) * NUM_ACTIONS];
                let (a, lp) = if self.greedy {
                    greedy_action(z)
                } else {
                    let u = action_uniform(
                        self.seed,
                        env.episode(w),
                        (first + w) as u64,
                        i as u64,
                        env.steps_done(w) as u64,
                    );
                    sample_action(z, u)
                };
                actions[r] = a;
                logp[r] = lp;
            }
        }
        Ok(())
    }
}

/// The in-process collector: all shards of a run.
pub struct Collector {
    /// The shards, in world order.
    pub shards: Vec<Shard>,
    /// Episode length of the worlds.
    pub episode_len: usize,
    /// Contact shield for greedy actions (evaluation; `None`: the policy's own argmax).
    shield: Option<ShieldConfig>,
}

/// The shield whose choices shield distillation learns from, for a run whose
/// `TrainConfig::distill_shield` is `coef` (`None` when 0).
pub fn distill_shield(coef: f32) -> Option<ShieldConfig> {
    (coef > 0.0).then(ShieldConfig::default)
}

impl Collector {
    /// Splits `worlds` worlds into at most [`SHARDS`] shards.
    pub fn new(env_cfg: &EnvConfig, seed: u64, worlds: usize, model: &Model) -> Result<Self, String> {
        Self::over_worlds(env_cfg, seed, 0, worlds, model)
    }

    /// The collector of global worlds `[first, first + worlds)` of the run seeded `seed`
    /// (each world as in a collector of all of them), in at most [`SHARDS`] shards.
    pub fn over_worlds(
        env_cfg: &EnvConfig,
        seed: u64,
        first: usize,
        worlds: usize,
        model: &Model,
    ) -> Result<Self, String> {
        let shards = SHARDS.min(worlds).max(1);
        let mut v = Vec::new();
        let mut first = first;
        for s in 0..shards {
            let count = worlds / shards + usize::from(s < worlds % shards);
            v.push(Shard::new(env_cfg, seed, first, count, model)?);
            first += count;
        }
        Ok(Collector { shards: v, episode_len: env_cfg.episode_len, shield: None })
    }

    /// Passes the greedy actions of later rollouts through the contact shield
    /// (`None`: the policy's own argmax); refused unless the worlds are Target's
    /// and the settings valid (`ShieldConfig::validate_for`).
    pub fn set_shield(&mut self, shield: Option<ShieldConfig>) -> Result<(), String> {
        if let (Some(cfg), Some(s)) = (&shield, self.shards.first()) {
            cfg.validate_for(s.env.config())?;
        }
        self.shield = shield;
        Ok(())
    }

    /// Records, in later rollouts, the targets of shield distillation
    /// ([`Rollout::targets`]) with `shield` (`None`: none); refused as [`Self::set_shield`].
    pub fn set_distill(&mut self, shield: Option<ShieldConfig>) -> Result<(), String> {
        if let (Some(cfg), Some(s)) = (&shield, self.shards.first()) {
            cfg.validate_for(s.env.config()).map_err(|e| format!("shield distillation: {e}"))?;
        }
        for s in &mut self.shards {
            s.distill = shield;
        }
        Ok(())
    }

    /// Moves every world to episode `e` (the next rollout starts episode `e + 1`), as after `e` rollouts.
    pub fn seek_episodes(&mut self, e: u64) {
        for s in &mut self.shards {
            for w in 0..s.env.worlds() {
                if s.env.episode(w) != e {
                    s.env.start_episode_number(w, e);
                }
            }
        }
    }

    /// Total worlds.
    pub fn worlds(&self) -> usize {
        self.shards.iter().map(|s| s.env.worlds()).sum()
    }

    /// Collects one rollout of `t_len` steps on up to `threads` threads.
    /// `greedy` takes the most likely action and skips the critic (evaluation).
    #[allow(clippy::too_many_arguments)]
    pub fn collect(
        &mut self,
        model: &Model,
        seed: u64,
        t_len: usize,
        bootstrap: bool,
        greedy: bool,
        threads: usize,
    ) -> Rollout {
        let _flush = policy::fpmode::FlushGuard::new();
        let (ep_len, shield) = (self.episode_len, self.shield);
        let outs: Vec<ShardOut> = if threads > 1 && self.shards.len() > 1 {
            std::thread::scope(|sc| {
                let hs: Vec<_> = self
                    .shards
                    .iter_mut()
                    .map(|s| {
                        sc.spawn(move || {
                            policy::fpmode::flushed(|| s.collect(model, seed, t_len, ep_len, bootstrap, greedy, shield))
                        })
                    })
                    .collect();
                hs.into_iter().map(|h| h.join().expect("rollout thread panicked")).collect()
            })
        } else {
            self.shards.iter_mut().map(|s| s.collect(model, seed, t_len, ep_len, bootstrap, greedy, shield)).collect()
        };
        self.assemble(model, t_len, outs)
    }

    /// Runs a rollout step by step over all shards in turn (one thread), with
    /// actions chosen by `source` (the swarm collector's transitions).
    pub fn collect_lockstep(
        &mut self,
        model: &Model,
        t_len: usize,
        bootstrap: bool,
        source: &mut dyn ActionSource,
    ) -> Result<Rollout, String> {
        let _flush = policy::fpmode::FlushGuard::new();
        let ep_len = self.episode_len;
        let mut outs: Vec<ShardOut> = self.shards.iter_mut().map(|s| s.begin(model, t_len)).collect();
        for t in 0..t_len {
            for (s, o) in self.shards.iter_mut().zip(outs.iter_mut()) {
                s.step(o, model, t, t_len, ep_len, bootstrap, false, source)?;
            }
        }
        Ok(self.assemble(model, t_len, outs))
    }

    /// Joins the shards' outputs into one world-major rollout.
    fn assemble(&self, model: &Model, t_len: usize, outs: Vec<ShardOut>) -> Rollout {
        let n = self.shards[0].env.agents();
        let k = self.worlds();
        let mut r = Rollout {
            worlds: k,
            t: t_len,
            n,
            obs_dim: outs[0].obs.len() / (self.shards[0].env.worlds() * t_len * n),
            hidden: model.hidden(),
            shard_first: self.shards.iter().map(|s| s.first).collect(),
            adv: vec![0.0; k * t_len],
            ret: vec![0.0; k * t_len],
            ..Default::default()
        };
        for o in outs {
            r.obs.extend_from_slice(&o.obs);
            r.actions.extend_from_slice(&o.actions);
            r.logp.extend_from_slice(&o.logp);
            r.targets.extend_from_slice(&o.targets);
            r.values.extend_from_slice(&o.values);
            r.rewards.extend_from_slice(&o.rewards);
            r.own_rewards.extend_from_slice(&o.own_rewards);
            r.starts.extend_from_slice(&o.starts);
            r.ends.extend_from_slice(&o.ends);
            r.end_values.extend_from_slice(&o.end_values);
            r.h_actor.extend_from_slice(&o.h_actor);
            r.h_critic.extend_from_slice(&o.h_critic);
            r.graphs.push(o.graphs);
            r.episodes.extend(o.episodes);
        }
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sampling_follows_the_distribution() {
        let logits = [0.0f32, 1.0, 2.0, -1.0, 0.5];
        let mut lp = [0.0; 5];
        policy::categorical::log_softmax(&logits, &mut lp);
        let mut counts = [0usize; 5];
        let draws = 200_000u64;
        for k in 0..draws {
            let (a, l) = sample_action(&logits, action_uniform(1, k, 3, 0, 0));
            assert_eq!(l, lp[a as usize]);
            counts[a as usize] += 1;
        }
        for k in 0..5 {
            let p = lp[k].exp() as f64;
            let f = counts[k] as f64 / draws as f64;
            assert!((f - p).abs() < 4.0 * (p * (1.0 - p) / draws as f64).sqrt() + 1e-3, "action {k}: {f} vs {p}");
        }
        assert_eq!(greedy_action(&logits).0, 2);
    }
}
