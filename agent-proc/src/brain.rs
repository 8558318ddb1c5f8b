//! [`PolicyBrain`]: the InforMARL actor run by one agent process
//! (`policy::decentral`), as a `swarm::AgentBrain`.
//!
//! Per step, for each of the K worlds, with L UniMP layers (rounds 0..=L):
//! - round 0: publish the own (assigned) goal `g_i` (neighbours need it for
//!   their edge features; the world hands an agent no other agent's goal). The
//!   goal is the message beacon: every message carries it, so the runtime runs
//!   this round only when a sensed neighbour's goal is not in yet (Target: an
//!   episode's first step, or after a rejoin; the tasks that assign goals at
//!   every step: every step);
//! - round 1: from the neighbours' goals build the sensed list (receiver-relative
//!   `[v_j - v_i, p_j - p_i, g_j - p_i]`, distance; goals and obstacles with
//!   `v = 0`, `g = p`; all N goal entities are sensed entities, not only one's
//!   own), `h^0 = embed(..)`, publish `h^0`;
//! - round r = 2..=L: `h^(r-1) = message(r-1, ..)` from the neighbours' `h^(r-2)`, publish;
//! - act: `h^L` from the neighbours' `h^(L-1)`, then the actor head with the
//!   agent's GRU state for that world, then the action: greedy (argmax) or
//!   `sample_with(logits, action_uniform(seed, episode, world, agent, step))`,
//!   the draw of the trainer's in-process collector.
//!
//! With a shield (`PolicyBrain::with_shield`, greedy only) there is one more
//! round, L+1: the agent computes `h^L` and its logits there and publishes its
//! greedy action (`h[0]`, as a number); act then passes that action through
//! `world_server::shield` with what the agent senses and the actions its
//! sensed neighbours announced (a neighbour whose announcement did not arrive is
//! predicted as taking the no-op).
//!
//! Edge order equals `world_server::graph_build`'s pair scan (other agents, goals,
//! obstacles, each by index), so sums run in the same order as the batched graph
//! of small worlds. A neighbour whose message of a round did not arrive is left
//! out of that layer (and, without its goal, of the whole step).

use policy::categorical::{action_uniform, argmax, greedy, log_prob, sample_with};
use policy::checkpoint::{load, resolve};
use policy::decentral::{act, embed, message, AgentScratch, Sensed};
use policy::{init_params, Actor, ModelConfig, ModelKind};
use shm_types::payload::{ActionRow, MessageRow, MSG_WIDTH};
use shm_types::{edge, LOCAL_OBS_DIM, NUM_ACTIONS, TYPE_AGENT, TYPE_GOAL, TYPE_OBSTACLE};
use swarm::agent::{AgentBrain, Inbox, StepCtx};
use world_server::physics;
use world_server::shield::{shielded_action, Body, ShieldConfig, ShieldMemory, Surroundings};

/// Where a brain's weights come from.
#[derive(Clone, Debug)]
pub enum Weights {
    /// `policy::init_params(&ModelConfig::default(), seed)`: what the trainer starts from.
    Fresh,
    /// A checkpoint file or a trainer run folder (`policy::checkpoint::resolve`).
    Checkpoint(std::path::PathBuf),
}

/// The decentralised InforMARL actor of one agent, for all K worlds of a run.
pub struct PolicyBrain {
    actor: Actor,
    params: Vec<f32>,
    seed: u64,
    greedy: bool,
    /// GNN layers L.
    layers: usize,
    /// GNN width X (<= MSG_WIDTH).
    gh: usize,
    /// GRU state per world `[K, hidden]`.
    hidden: Vec<f32>,
    /// Own GNN state of the last computed layer per world `[K, X]`.
    own: Vec<f32>,
    /// Next layer's state (scratch) `[X]`.
    next: Vec<f32>,
    /// Per world: the sensed list of this step `[K][edges]`.
    sensed: Vec<Vec<Sensed>>,
    /// Per world: the agent index of every agent entry of `sensed`, in order.
    nbr: Vec<Vec<u16>>,
    /// Per world and agent entry: still present in the current layer.
    present: Vec<Vec<bool>>,
    /// Scratch: the layer's sensed list without absent neighbours, and their messages.
    layer_sensed: Vec<Sensed>,
    msgs: Vec<f32>,
    scratch: AgentScratch,
    /// Greedy actions only: the contact shield, with its buffers.
    shield: Option<ShieldConfig>,
    shield_agents: Vec<Body>,
    shield_intents: Vec<Option<u8>>,
    shield_obstacles: Vec<[f32; 2]>,
    /// The shield's memory of this agent's episode, per world `[K]`.
    shield_memory: Vec<ShieldMemory>,
    /// With a shield: the logits per world `[K][NUM_ACTIONS]`, computed in the announcement round.
    logits: Vec<[f32; NUM_ACTIONS]>,
}

impl PolicyBrain {
    /// A brain acting with `weights`; `seed` is the run seed of the action draws
    /// (and of the fresh initialisation); `greedy` takes the most likely action.
    pub fn new(weights: &Weights, seed: u64, greedy: bool) -> Result<Self, String> {
        let (cfg, params) = match weights {
            Weights::Fresh => {
                let cfg = ModelConfig::default();
                let (a, _) = init_params(&cfg, seed);
                (cfg, a)
            }
            Weights::Checkpoint(p) => {
                let path = resolve(p).map_err(|e| e.to_string())?;
                let ck = load(&path).map_err(|e| e.to_string())?;
                (ck.config, ck.actor)
            }
        };
        Self::from_params(cfg, params, seed, greedy)
    }

    /// A brain with the actor of `cfg` and its flat parameters `params`.
    pub fn from_params(cfg: ModelConfig, params: Vec<f32>, seed: u64, greedy: bool) -> Result<Self, String> {
        cfg.validate().map_err(|e| format!("checkpoint config: {e}"))?;
        if cfg.kind != ModelKind::InforMarl {
            return Err("checkpoint: an MLP baseline actor has no GNN to run decentralised".into());
        }
        if cfg.gnn_hidden > MSG_WIDTH {
            return Err(format!("checkpoint: gnn_hidden {} exceeds the message width {MSG_WIDTH}", cfg.gnn_hidden));
        }
        if cfg.gnn_layers + 1 > shm_types::payload::MAX_ROUNDS {
            return Err(format!("checkpoint: {} GNN layers need more rounds than MAX_ROUNDS", cfg.gnn_layers));
        }
        let actor = Actor::new(&cfg);
        if params.len() != actor.num_params() {
            return Err(format!("weights: {} parameters, the actor has {}", params.len(), actor.num_params()));
        }
        Ok(PolicyBrain {
            layers: cfg.gnn_layers,
            gh: cfg.gnn_hidden,
            actor,
            params,
            seed,
            greedy,
            hidden: Vec::new(),
            own: Vec::new(),
            next: vec![0.0; cfg.gnn_hidden],
            sensed: Vec::new(),
            nbr: Vec::new(),
            present: Vec::new(),
            layer_sensed: Vec::new(),
            msgs: Vec::new(),
            scratch: AgentScratch::default(),
            shield: None,
            shield_agents: Vec::new(),
            shield_intents: Vec::new(),
            shield_obstacles: Vec::new(),
            shield_memory: Vec::new(),
            logits: Vec::new(),
        })
    }

    /// Passes every greedy action through the contact shield (`world_server::shield`,
    /// Target's radii) with what this agent senses, as `trainer eval --shield` does
    /// in process; errors unless the brain acts greedily.
    pub fn with_shield(mut self, cfg: ShieldConfig) -> Result<Self, String> {
        if !self.greedy {
            return Err("the contact shield acts on greedy actions (add --greedy)".into());
        }
        if self.layers + 2 > shm_types::payload::MAX_ROUNDS {
            return Err(format!(
                "checkpoint: {} GNN layers and the shield's announcement need more rounds than MAX_ROUNDS",
                self.layers
            ));
        }
        cfg.validate()?;
        self.shield = Some(cfg);
        Ok(self)
    }

    /// The shielded action of world `w` from `logits`: the sensed agents and
    /// obstacles of this step's packet, the actions the sensed agents announced
    /// (`inbox`: the announcement round's messages), the own body and goal.
    fn shielded(&mut self, cfg: &ShieldConfig, ctx: &StepCtx, inbox: &Inbox, w: usize, logits: &[f32]) -> usize {
        let s = ctx.senses;
        let me = s.me(w);
        self.shield_agents.clear();
        self.shield_agents.extend(s.agents(w).iter().map(|a| Body { pos: a.pos, vel: a.vel }));
        self.shield_intents.clear();
        self.shield_intents.extend(s.agents(w).iter().map(|a| inbox.get(a.index as usize, w).and_then(announced)));
        self.shield_obstacles.clear();
        self.shield_obstacles.extend(s.obstacles(w).iter().map(|o| o.pos));
        let sur = Surroundings {
            me: Body { pos: me.pos, vel: me.vel },
            goal: me.goal,
            agents: &self.shield_agents,
            intents: &self.shield_intents,
            obstacles: &self.shield_obstacles,
            agent_radius: physics::AGENT_RADIUS,
            obstacle_radius: physics::ENTITY_RADIUS,
        };
        shielded_action(cfg, &sur, logits, &mut self.shield_memory[w])
    }

    /// The actor's flat parameters.
    pub fn params(&self) -> &[f32] {
        &self.params
    }

    /// Builds world `w`'s sensed list from the sensor packet and the neighbours'
    /// goals (their beacons).
    fn build_sensed(&mut self, w: usize, ctx: &StepCtx, goals: &Inbox) {
        let s = ctx.senses;
        let me = s.me(w);
        let (vi, pi, gi) = (me.vel, me.pos, me.goal);
        let mine = [vi[0], vi[1], pi[0], pi[1], gi[0], gi[1]];
        let sensed = &mut self.sensed[w];
        let nbr = &mut self.nbr[w];
        sensed.clear();
        nbr.clear();
        // The graph's one edge rule (shm_types::edge), as the world's graph builder applies it:
        // the world already chose who is sensed; the features and distance are the edge's.
        let mut push = |t: u8, f: [f32; 6]| {
            let feat = edge::edge_features(&mine, &f);
            let d = edge::squared_distance([mine[2], mine[3]], [f[2], f[3]]).sqrt();
            sensed.push(Sensed { src_type: t, feat, dist: d });
        };
        for a in s.agents(w) {
            let j = a.index as usize;
            let Some(gj) = goals.beacon(j, w) else { continue };
            let (vj, pj) = (a.vel, a.pos);
            push(TYPE_AGENT, [vj[0], vj[1], pj[0], pj[1], gj[0], gj[1]]);
            nbr.push(j as u16);
        }
        for g in s.goals(w) {
            let p = g.pos;
            push(TYPE_GOAL, edge::static_entity(p));
        }
        for o in s.obstacles(w) {
            let p = o.pos;
            push(TYPE_OBSTACLE, edge::static_entity(p));
        }
        let present = &mut self.present[w];
        present.clear();
        present.resize(nbr.len(), true);
    }

    /// World `w`'s layer `layer` (1..=L) from the neighbours' messages in `inbox`
    /// (their `h^(layer-1)`); the result replaces `own[w]`.
    fn layer(&mut self, w: usize, layer: usize, inbox: &Inbox) {
        let gh = self.gh;
        self.layer_sensed.clear();
        self.msgs.clear();
        let mut a = 0;
        for e in &self.sensed[w] {
            if e.src_type == TYPE_AGENT {
                let j = self.nbr[w][a] as usize;
                let msg = if self.present[w][a] { inbox.get(j, w) } else { None };
                match msg {
                    Some(m) => {
                        self.layer_sensed.push(*e);
                        self.msgs.extend_from_slice(&m.h[..gh]);
                    }
                    None => self.present[w][a] = false,
                }
                a += 1;
            } else {
                self.layer_sensed.push(*e);
            }
        }
        let own = &self.own[w * gh..(w + 1) * gh];
        message(
            &self.actor,
            &self.params,
            layer,
            own,
            &self.layer_sensed,
            &self.msgs,
            &mut self.scratch,
            &mut self.next,
        );
        self.own[w * gh..(w + 1) * gh].copy_from_slice(&self.next);
    }

    /// World `w`'s `h^0` from the sensed list.
    fn embed(&mut self, w: usize) {
        let gh = self.gh;
        embed(&self.actor, &self.params, &self.sensed[w], &mut self.scratch, &mut self.own[w * gh..(w + 1) * gh]);
    }

    /// World `w`'s logits: its last layer `h^L` from the neighbours' `h^(L-1)` in
    /// `inbox` (with no layers, `h^0` from the sensed list), then the actor head
    /// with the world's GRU state, which it advances.
    fn head(&mut self, w: usize, ctx: &StepCtx, inbox: &Inbox) -> [f32; NUM_ACTIONS] {
        let (gh, hid) = (self.gh, self.actor.config().hidden);
        if self.layers == 0 {
            self.build_sensed(w, ctx, inbox);
            self.embed(w);
        } else {
            self.layer(w, self.layers, inbox);
        }
        let own = ctx.senses.me(w);
        let (v, p, g) = (own.vel, own.pos, own.goal);
        let obs: [f32; LOCAL_OBS_DIM] = [v[0], v[1], p[0], p[1], g[0] - p[0], g[1] - p[1]];
        let mut logits = [0.0f32; NUM_ACTIONS];
        act(
            &self.actor,
            &self.params,
            &obs,
            &self.own[w * gh..(w + 1) * gh],
            &mut self.hidden[w * hid..(w + 1) * hid],
            &mut self.scratch,
            &mut logits,
        );
        logits
    }

    fn ensure_worlds(&mut self, k: usize) {
        let hid = self.actor.config().hidden;
        if self.sensed.len() != k {
            self.sensed.resize_with(k, Vec::new);
            self.nbr.resize_with(k, Vec::new);
            self.present.resize_with(k, Vec::new);
        }
        self.hidden.resize(k * hid, 0.0);
        self.own.resize(k * self.gh, 0.0);
        self.logits.resize(k, [0.0; NUM_ACTIONS]);
        self.shield_memory.resize(k, ShieldMemory::default());
    }
}

/// The action a neighbour announced in its message (`h[0]`), if it is one.
fn announced(m: &MessageRow) -> Option<u8> {
    let a = m.h[0];
    (a >= 0.0 && a < NUM_ACTIONS as f32 && a.fract() == 0.0).then_some(a as u8)
}

impl AgentBrain for PolicyBrain {
    /// Round 0 (goals, as beacons: run only when a sensed neighbour's goal of
    /// this episode is not in yet) plus one round per UniMP layer, plus with a
    /// shield the round that announces the greedy action.
    fn rounds(&self) -> usize {
        self.layers + 1 + usize::from(self.shield.is_some())
    }

    fn beacon_round(&self) -> bool {
        true
    }

    /// The agent's (assigned) goal: what its neighbours cannot sense of it.
    fn beacon(&self, ctx: &StepCtx, w: usize) -> [f32; shm_types::payload::BEACON_WIDTH] {
        ctx.senses.me(w).goal
    }

    fn begin_episode(&mut self, ctx: &StepCtx) {
        self.ensure_worlds(ctx.worlds());
        self.hidden.fill(0.0);
        self.shield_memory.fill(ShieldMemory::default());
    }

    fn message(&mut self, round: usize, ctx: &StepCtx, inbox: &Inbox, out: &mut [MessageRow]) {
        let k = ctx.worlds();
        self.ensure_worlds(k);
        let gh = self.gh;
        for w in 0..k {
            if round == 0 {
                // Nothing but the beacon (the goal), which the runtime adds.
                continue;
            }
            if round == self.layers + 1 {
                // The shield's announcement: the greedy action, before the shield.
                self.logits[w] = self.head(w, ctx, inbox);
                out[w].h[0] = argmax(&self.logits[w]) as f32;
                continue;
            }
            if round == 1 {
                self.build_sensed(w, ctx, inbox);
                self.embed(w);
            } else {
                self.layer(w, round - 1, inbox);
            }
            out[w].h[..gh].copy_from_slice(&self.own[w * gh..(w + 1) * gh]);
        }
    }

    fn act(&mut self, ctx: &StepCtx, inbox: &Inbox, out: &mut [ActionRow]) {
        let k = ctx.worlds();
        self.ensure_worlds(k);
        let me = ctx.agent;
        for w in 0..k {
            let (a, lp) = if let Some(cfg) = self.shield {
                // The logits came with the announcement round; `inbox` holds the announcements.
                let logits = self.logits[w];
                let a = self.shielded(&cfg, ctx, inbox, w, &logits);
                (a, log_prob(&logits, a))
            } else {
                let logits = self.head(w, ctx, inbox);
                if self.greedy {
                    greedy(&logits)
                } else {
                    let u = action_uniform(self.seed, ctx.episode, w as u64, me as u64, ctx.step as u64);
                    sample_with(&logits, u)
                }
            };
            out[w] = ActionRow { action: a as u32, logp: lp };
        }
    }

    fn load_weights(&mut self, _version: u64, params: &[f32]) -> Result<(), String> {
        if params.len() != self.params.len() {
            return Err(format!("weights: {} parameters, the actor has {}", params.len(), self.params.len()));
        }
        if let Some(i) = params.iter().position(|x| !x.is_finite()) {
            return Err(format!("weights: parameter {i} is not finite"));
        }
        self.params.copy_from_slice(params);
        Ok(())
    }
}
