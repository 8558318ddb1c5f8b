//! The actor and the critic: architecture + parameter layout (`Sync`, no state), and
//! their per-thread caches.
//!
//! Shapes: T steps, C sequences, N agents per world, S = T * C instances
//! (instance `s = t * C + c`), rows R = S * N (row `s * N + i`), X = `gnn_hidden`,
//! H = `hidden`, A = 5 actions.

use crate::config::{ModelConfig, ModelKind};
use crate::gnn::{Gnn, GnnCache};
use crate::layout::ParamLayout;
use crate::scratch::grow;
use crate::trunk::{Trunk, TrunkCache};
use rand::Rng;
use shm_types::{GraphBatch, LOCAL_OBS_DIM, NUM_ACTIONS};

/// Input of a forward pass over T time steps of C sequences (a sequence = one world's
/// N agents over consecutive steps). Instance `s = t * C + c`.
#[derive(Clone, Copy, Debug)]
pub struct SeqInput<'a> {
    /// Time steps T.
    pub t: usize,
    /// Sequences C.
    pub c: usize,
    /// Agents per world N.
    pub n: usize,
    /// `[T*C*N, obs_dim]` row-major (obs_dim = 6 for InforMARL).
    pub obs: &'a [f32],
    /// Graph with `worlds == T*C` in instance order (InforMARL only).
    pub graph: Option<&'a GraphBatch>,
    /// `[T*C]`: zero the recurrent state before step t of sequence c.
    pub reset: &'a [bool],
    /// Recurrent state before step 0. Actor: `[C*N, hidden]`; critic: `[C, hidden]`;
    /// empty when the model is not recurrent.
    pub h0: &'a [f32],
}

impl SeqInput<'_> {
    /// Checks every length and shape against `cfg` (`critic` selects the critic's `h0` shape)
    /// and that observations and edge features are finite. The error names the field.
    pub fn validate(&self, cfg: &ModelConfig, critic: bool) -> Result<(), String> {
        let (s, rows) = (self.t * self.c, self.t * self.c * self.n);
        if self.n == 0 {
            return Err("SeqInput.n: need at least one agent".into());
        }
        let od = cfg.obs_dim();
        if self.obs.len() != rows * od {
            return Err(format!("SeqInput.obs: length {} != T*C*N*obs_dim = {}", self.obs.len(), rows * od));
        }
        if let Some(k) = self.obs.iter().position(|v| !v.is_finite()) {
            return Err(format!("SeqInput.obs[{k}] is not finite"));
        }
        if self.reset.len() != s {
            return Err(format!("SeqInput.reset: length {} != T*C = {s}", self.reset.len()));
        }
        let h = if cfg.recurrent { cfg.hidden } else { 0 };
        let want_h0 = if critic { self.c * h } else { self.c * self.n * h };
        if self.h0.len() != want_h0 {
            return Err(format!("SeqInput.h0: length {} != {want_h0}", self.h0.len()));
        }
        match cfg.kind {
            ModelKind::InforMarl => {
                let g = self.graph.ok_or("SeqInput.graph: required by the InforMARL model")?;
                if g.worlds != s || g.agents != self.n {
                    return Err(format!(
                        "SeqInput.graph: {} worlds x {} agents, expected {s} x {}",
                        g.worlds, g.agents, self.n
                    ));
                }
                g.validate().map_err(|e| format!("SeqInput.graph: {e}"))?;
                if let Some(k) = g.src_type.iter().position(|&t| t as usize >= shm_types::NUM_ENTITY_TYPES) {
                    return Err(format!("SeqInput.graph.src_type[{k}]: unknown entity type"));
                }
                if let Some(k) =
                    (0..g.edges()).find(|&k| !g.dist[k].is_finite() || g.feat[k].iter().any(|v| !v.is_finite()))
                {
                    return Err(format!("SeqInput.graph edge {k}: non-finite feature"));
                }
            }
            ModelKind::Mlp { .. } => {}
        }
        if let Some(agents) = critic_agents(cfg) {
            if critic && agents != self.n {
                return Err(format!(
                    "SeqInput.n = {} but the concatenated-observation critic was built for {agents} agents",
                    self.n
                ));
            }
        }
        Ok(())
    }

    fn check(&self, cfg: &ModelConfig, critic: bool) {
        // Cheap shape checks on every call; full validation is `validate`.
        let rows = self.t * self.c * self.n;
        assert_eq!(self.obs.len(), rows * cfg.obs_dim(), "SeqInput.obs length");
        assert_eq!(self.reset.len(), self.t * self.c, "SeqInput.reset length");
        if let (ModelKind::InforMarl, Some(g)) = (cfg.kind, self.graph) {
            assert!(g.worlds == self.t * self.c && g.agents == self.n, "SeqInput.graph shape");
        }
        if critic {
            if let Some(agents) = critic_agents(cfg) {
                assert_eq!(agents, self.n, "SeqInput.n vs the critic's agent count");
            }
        }
    }
}

/// The agent count a concatenated-observation critic is built for (None: the graph critic).
fn critic_agents(cfg: &ModelConfig) -> Option<usize> {
    match cfg.kind {
        ModelKind::Mlp { agents, .. } => Some(agents),
        ModelKind::InforMarl => cfg.critic_concat_agents,
    }
}

/// The policy network (GNN + MLP/GRU + 5 logits, or the MLP/GRU baseline).
#[derive(Clone, Debug)]
pub struct Actor {
    cfg: ModelConfig,
    layout: ParamLayout,
    pub(crate) gnn: Option<Gnn>,
    pub(crate) trunk: Trunk,
}

/// Per-thread activations of the actor (grows to the largest batch, then allocates nothing).
#[derive(Default, Debug)]
pub struct ActorCache {
    gnn: GnnCache,
    trunk: TrunkCache,
    rows: usize,
    dx: Vec<f32>,
}

impl ActorCache {
    /// `[T*C*N, 5]` logits of the last forward pass.
    pub fn logits(&self) -> &[f32] {
        &self.trunk.out[..self.rows * NUM_ACTIONS]
    }
    /// `[C*N, hidden]` recurrent state after the last step (empty when not recurrent).
    pub fn h_last(&self) -> &[f32] {
        self.trunk.h_last()
    }
    /// Number of edges of the last forward pass (0 for the MLP model).
    pub fn edges(&self) -> usize {
        self.gnn.edges()
    }
    /// The agents' GNN states after layer `l` (0 = layer-0 sum, 1..=L attention layers)
    /// of the last forward pass, `[T*C*N, gnn_hidden]` (InforMARL only).
    pub fn gnn_layer(&self, l: usize) -> &[f32] {
        self.gnn.layer(l)
    }
}

impl Actor {
    /// Builds the architecture and its parameter layout. Panics on an invalid config
    /// (call [`ModelConfig::validate`] first for a clear error).
    pub fn new(cfg: &ModelConfig) -> Self {
        if let Err(e) = cfg.validate() {
            panic!("invalid ModelConfig: {e}");
        }
        let mut layout = ParamLayout::new();
        let (gnn, din) = match cfg.kind {
            ModelKind::InforMarl => {
                let g = Gnn::new(cfg, "", &mut layout);
                let d = LOCAL_OBS_DIM + g.out_dim();
                (Some(g), d)
            }
            ModelKind::Mlp { obs_dim, .. } => (None, obs_dim),
        };
        let trunk = Trunk::new("", din, cfg.hidden, NUM_ACTIONS, 0.01, cfg.recurrent, &mut layout);
        Actor { cfg: cfg.clone(), layout, gnn, trunk }
    }
    /// The configuration it was built from.
    pub fn config(&self) -> &ModelConfig {
        &self.cfg
    }
    /// Named offsets of the flat parameter buffer.
    pub fn layout(&self) -> &ParamLayout {
        &self.layout
    }
    /// Length of the flat parameter (and gradient) buffer.
    pub fn num_params(&self) -> usize {
        self.layout.len()
    }
    /// Width of the recurrent state (0 when not recurrent).
    pub fn state_dim(&self) -> usize {
        if self.cfg.recurrent {
            self.cfg.hidden
        } else {
            0
        }
    }
    /// Orthogonal initialisation with the authors' gains (hidden 5/3, GNN ReLU sqrt 2,
    /// attention and GRU 1, policy head 0.01), zero biases, unit LayerNorm gains.
    pub fn init(&self, params: &mut [f32], rng: &mut impl Rng) {
        self.layout.init(params, rng);
    }

    /// Forward over `x`; results in `cache.logits()` `[T*C*N, 5]` and `cache.h_last()`.
    pub fn forward(&self, params: &[f32], cache: &mut ActorCache, x: &SeqInput) {
        crate::fpmode::note_compute();
        x.check(&self.cfg, false);
        assert_eq!(params.len(), self.num_params(), "actor params length");
        let (rows, n) = (x.t * x.c * x.n, x.n);
        cache.rows = rows;
        let din = self.trunk.din;
        match &self.gnn {
            Some(g) => {
                let graph = x.graph.expect("SeqInput.graph: required by the InforMARL model");
                g.forward(params, graph, &mut cache.gnn);
                let xa = cache.gnn.out(g);
                let z = cache.trunk.input(rows, din);
                let hx = g.out_dim();
                for r in 0..rows {
                    z[r * din..r * din + LOCAL_OBS_DIM]
                        .copy_from_slice(&x.obs[r * LOCAL_OBS_DIM..(r + 1) * LOCAL_OBS_DIM]);
                    z[r * din + LOCAL_OBS_DIM..(r + 1) * din].copy_from_slice(&xa[r * hx..(r + 1) * hx]);
                }
            }
            None => cache.trunk.input(rows, din).copy_from_slice(x.obs),
        }
        self.trunk.forward(params, &mut cache.trunk, x.t, x.c * n, x.reset, n, x.h0);
    }

    /// Backward of the last forward with this cache from `dlogits [T*C*N, 5]`;
    /// accumulates into `grads` (length [`Self::num_params`]).
    pub fn backward(&self, params: &[f32], cache: &mut ActorCache, dlogits: &[f32], grads: &mut [f32]) {
        crate::fpmode::note_compute();
        assert_eq!(grads.len(), self.num_params(), "actor grads length");
        self.trunk.backward(params, &mut cache.trunk, dlogits, grads);
        if let Some(g) = &self.gnn {
            let (rows, din, hx) = (cache.rows, self.trunk.din, g.out_dim());
            let dx = grow(&mut cache.dx, rows * hx);
            for r in 0..rows {
                dx[r * hx..(r + 1) * hx].copy_from_slice(&cache.trunk.dz[r * din + LOCAL_OBS_DIM..(r + 1) * din]);
            }
            g.backward(params, &mut cache.gnn, &cache.dx[..rows * hx], grads);
        }
    }
}

/// The centralised value network: its own GNN, mean over the agents, MLP/GRU, one value
/// per world instance (or the concatenated-observation baseline).
#[derive(Clone, Debug)]
pub struct Critic {
    cfg: ModelConfig,
    layout: ParamLayout,
    gnn: Option<Gnn>,
    trunk: Trunk,
}

/// Per-thread activations of the critic (grows to the largest batch, then allocates nothing).
#[derive(Default, Debug)]
pub struct CriticCache {
    gnn: GnnCache,
    trunk: TrunkCache,
    inst: usize,
    n: usize,
    dx: Vec<f32>,
}

impl CriticCache {
    /// `[T*C]` values of the last forward pass.
    pub fn values(&self) -> &[f32] {
        &self.trunk.out[..self.inst]
    }
    /// `[C, hidden]` recurrent state after the last step (empty when not recurrent).
    pub fn h_last(&self) -> &[f32] {
        self.trunk.h_last()
    }
}

impl Critic {
    /// Builds the architecture and its parameter layout. Panics on an invalid config
    /// (call [`ModelConfig::validate`] first for a clear error).
    pub fn new(cfg: &ModelConfig) -> Self {
        if let Err(e) = cfg.validate() {
            panic!("invalid ModelConfig: {e}");
        }
        let mut layout = ParamLayout::new();
        let (gnn, din) = match cfg.kind {
            ModelKind::InforMarl => match cfg.critic_concat_agents {
                None => {
                    let g = Gnn::new(cfg, "", &mut layout);
                    let d = g.out_dim();
                    (Some(g), d)
                }
                Some(agents) => (None, LOCAL_OBS_DIM * agents),
            },
            ModelKind::Mlp { obs_dim, agents } => (None, obs_dim * agents),
        };
        let trunk = Trunk::new("", din, cfg.hidden, 1, 1.0, cfg.recurrent, &mut layout);
        Critic { cfg: cfg.clone(), layout, gnn, trunk }
    }
    /// The configuration it was built from.
    pub fn config(&self) -> &ModelConfig {
        &self.cfg
    }
    /// Named offsets of the flat parameter buffer.
    pub fn layout(&self) -> &ParamLayout {
        &self.layout
    }
    /// Length of the flat parameter (and gradient) buffer.
    pub fn num_params(&self) -> usize {
        self.layout.len()
    }
    /// Width of the recurrent state (0 when not recurrent).
    pub fn state_dim(&self) -> usize {
        if self.cfg.recurrent {
            self.cfg.hidden
        } else {
            0
        }
    }
    /// Orthogonal initialisation with the authors' gains (value head gain 1).
    pub fn init(&self, params: &mut [f32], rng: &mut impl Rng) {
        self.layout.init(params, rng);
    }

    /// Forward over `x`; results in `cache.values()` `[T*C]` and `cache.h_last()` `[C, hidden]`.
    pub fn forward(&self, params: &[f32], cache: &mut CriticCache, x: &SeqInput) {
        crate::fpmode::note_compute();
        x.check(&self.cfg, true);
        assert_eq!(params.len(), self.num_params(), "critic params length");
        let (inst, n) = (x.t * x.c, x.n);
        cache.inst = inst;
        cache.n = n;
        let din = self.trunk.din;
        match &self.gnn {
            Some(g) => {
                let graph = x.graph.expect("SeqInput.graph: required by the InforMARL model");
                g.forward(params, graph, &mut cache.gnn);
                let xa = cache.gnn.out(g);
                let z = cache.trunk.input(inst, din);
                let inv = 1.0 / n as f32;
                // X_agg = mean over the world's agents of h^L_i
                for s in 0..inst {
                    let zs = &mut z[s * din..(s + 1) * din];
                    zs.fill(0.0);
                    for i in 0..n {
                        for (a, b) in zs.iter_mut().zip(&xa[(s * n + i) * din..(s * n + i + 1) * din]) {
                            *a += b;
                        }
                    }
                    zs.iter_mut().for_each(|v| *v *= inv);
                }
                crate::ops::flops_add(inst * n * din);
            }
            None => cache.trunk.input(inst, din).copy_from_slice(x.obs),
        }
        self.trunk.forward(params, &mut cache.trunk, x.t, x.c, x.reset, 1, x.h0);
    }

    /// Backward of the last forward with this cache from `dvalues [T*C]`;
    /// accumulates into `grads` (length [`Self::num_params`]).
    pub fn backward(&self, params: &[f32], cache: &mut CriticCache, dvalues: &[f32], grads: &mut [f32]) {
        crate::fpmode::note_compute();
        assert_eq!(grads.len(), self.num_params(), "critic grads length");
        self.trunk.backward(params, &mut cache.trunk, dvalues, grads);
        if let Some(g) = &self.gnn {
            let (inst, n, hx) = (cache.inst, cache.n, g.out_dim());
            let inv = 1.0 / n as f32;
            let dx = grow(&mut cache.dx, inst * n * hx);
            for s in 0..inst {
                let dz = &cache.trunk.dz[s * hx..(s + 1) * hx];
                for i in 0..n {
                    for (a, b) in dx[(s * n + i) * hx..(s * n + i + 1) * hx].iter_mut().zip(dz) {
                        *a = b * inv;
                    }
                }
            }
            g.backward(params, &mut cache.gnn, &cache.dx[..inst * n * hx], grads);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{EdgeFeatures, EntityState0};
    use crate::ops::testutil::{dot, fd_check_floor, fd_check_tensors, rand_vec};
    use crate::testgraph::{random_batch, RandomWorld};
    use rand::SeedableRng;

    /// Random sequence input: T*C instances of N agents, resets, states.
    struct Seq {
        t: usize,
        c: usize,
        n: usize,
        obs: Vec<f32>,
        graph: GraphBatch,
        reset: Vec<bool>,
        h0a: Vec<f32>,
        h0c: Vec<f32>,
    }

    fn seq(cfg: &ModelConfig, t: usize, c: usize, n: usize, seed: u64) -> Seq {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
        let (mut obs, graph) = random_batch(&mut rng, t * c, n, 3, 1.0);
        if let ModelKind::Mlp { obs_dim, .. } = cfg.kind {
            obs = rand_vec(t * c * n * obs_dim, seed + 1);
        }
        let reset = (0..t * c).map(|s| s % 3 == 1).collect();
        let h = if cfg.recurrent { cfg.hidden } else { 0 };
        Seq { t, c, n, obs, graph, reset, h0a: rand_vec(c * n * h, seed + 2), h0c: rand_vec(c * h, seed + 3) }
    }

    impl Seq {
        fn input(&self, critic: bool) -> SeqInput<'_> {
            SeqInput {
                t: self.t,
                c: self.c,
                n: self.n,
                obs: &self.obs,
                graph: Some(&self.graph),
                reset: &self.reset,
                h0: if critic { &self.h0c } else { &self.h0a },
            }
        }
    }

    fn small(kind: ModelKind, recurrent: bool, ef: EdgeFeatures, s0: EntityState0) -> ModelConfig {
        ModelConfig {
            kind,
            gnn_hidden: 4,
            heads: 2,
            hidden: 8,
            recurrent,
            edge_features: ef,
            entity_state0: s0,
            ..Default::default()
        }
    }

    fn perturbed(layout: &ParamLayout, seed: u64) -> Vec<f32> {
        let mut p = vec![0.0; layout.len()];
        layout.init(&mut p, &mut rand_pcg::Pcg64Mcg::seed_from_u64(seed));
        for (v, r) in p.iter_mut().zip(rand_vec(layout.len(), seed + 9)) {
            *v += 0.1 * r;
        }
        p
    }

    fn check_actor(cfg: ModelConfig, seed: u64) {
        let actor = Actor::new(&cfg);
        let s = seq(&cfg, 3, 2, 3, seed);
        s.input(false).validate(&cfg, false).unwrap();
        let mut params = perturbed(actor.layout(), seed);
        let mut cache = ActorCache::default();
        actor.forward(&params, &mut cache, &s.input(false));
        let c = rand_vec(cache.logits().len(), seed + 5);
        let mut grads = vec![0.0; actor.num_params()];
        actor.backward(&params, &mut cache, &c, &mut grads);
        let mut c2 = ActorCache::default();
        let mut loss = |p: &[f32]| {
            actor.forward(p, &mut c2, &s.input(false));
            dot(c2.logits(), &c)
        };
        let n = actor.num_params();
        fd_check_floor("actor params", &mut params, &grads, (0..n).step_by(3), 1e-3, 3e-2, 0.05, &mut loss);
        fd_check_tensors("actor tensors", actor.layout(), &mut params, &grads, 1e-2, 2e-3, &mut loss);
    }

    fn check_critic(cfg: ModelConfig, seed: u64) {
        let critic = Critic::new(&cfg);
        let s = seq(&cfg, 3, 2, 3, seed);
        s.input(true).validate(&cfg, true).unwrap();
        let mut params = perturbed(critic.layout(), seed);
        let mut cache = CriticCache::default();
        critic.forward(&params, &mut cache, &s.input(true));
        assert_eq!(cache.values().len(), 6);
        let c = rand_vec(6, seed + 5);
        let mut grads = vec![0.0; critic.num_params()];
        critic.backward(&params, &mut cache, &c, &mut grads);
        let mut c2 = CriticCache::default();
        let mut loss = |p: &[f32]| {
            critic.forward(p, &mut c2, &s.input(true));
            dot(c2.values(), &c)
        };
        let n = critic.num_params();
        fd_check_floor("critic params", &mut params, &grads, (0..n).step_by(3), 1e-3, 3e-2, 0.05, &mut loss);
        // 3e-3: the layer-0 bias of the critic's GNN sums over every edge, and its f32
        // rounding alone measured 1.9e-3 (2.1e-3 after the attention layers changed their
        // summation order); a wrong gradient is off by far more.
        fd_check_tensors("critic tensors", critic.layout(), &mut params, &grads, 1e-2, 3e-3, &mut loss);
    }

    #[test]
    fn actor_gradient_matches_finite_differences() {
        check_actor(small(ModelKind::InforMarl, true, EdgeFeatures::Distance, EntityState0::Zero), 31);
        check_actor(small(ModelKind::InforMarl, false, EdgeFeatures::RelPosDistance, EntityState0::PerType), 32);
        check_actor(
            small(ModelKind::Mlp { obs_dim: 7, agents: 3 }, true, EdgeFeatures::Distance, EntityState0::Zero),
            33,
        );
    }

    #[test]
    fn critic_gradient_matches_finite_differences() {
        check_critic(small(ModelKind::InforMarl, true, EdgeFeatures::Distance, EntityState0::Zero), 34);
        check_critic(small(ModelKind::InforMarl, true, EdgeFeatures::RelPosDistance, EntityState0::PerType), 35);
        check_critic(
            small(ModelKind::Mlp { obs_dim: 7, agents: 3 }, false, EdgeFeatures::Distance, EntityState0::Zero),
            36,
        );
        // InforMARL's critic ablation: the critic reads the concatenated local observations.
        let concat = ModelConfig {
            critic_concat_agents: Some(3),
            ..small(ModelKind::InforMarl, true, EdgeFeatures::Distance, EntityState0::Zero)
        };
        check_critic(concat, 37);
    }

    #[test]
    fn the_concatenated_observation_critic_reads_only_the_observations() {
        let cfg = ModelConfig { critic_concat_agents: Some(3), ..ModelConfig::default() };
        let critic = Critic::new(&cfg);
        assert!(critic.layout().entries().iter().all(|e| !e.name.contains("gnn")), "no GNN in the critic");
        let mut params = vec![0.0; critic.num_params()];
        critic.init(&mut params, &mut rand_pcg::Pcg64Mcg::seed_from_u64(38));
        let s = seq(&cfg, 2, 2, 3, 39);
        let (mut c1, mut c2) = (CriticCache::default(), CriticCache::default());
        critic.forward(&params, &mut c1, &s.input(true));
        // another graph, same observations: same values
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(99);
        let (_, other) = random_batch(&mut rng, 4, 3, 5, 1.0);
        let x = SeqInput { graph: Some(&other), ..s.input(true) };
        critic.forward(&params, &mut c2, &x);
        assert_eq!(c1.values(), c2.values());
        assert!(s.input(true).validate(&cfg, true).is_ok());
        let s4 = seq(&cfg, 2, 2, 4, 40);
        assert!(s4.input(true).validate(&cfg, true).unwrap_err().contains("built for 3 agents"));
        assert!(ModelConfig { critic_concat_agents: Some(0), ..cfg.clone() }.validate().is_err());
    }

    #[test]
    fn a_policy_built_for_3_agents_runs_on_10_and_50() {
        let cfg = ModelConfig::default();
        let (actor, critic) = (Actor::new(&cfg), Critic::new(&cfg));
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(40);
        let mut pa = vec![0.0; actor.num_params()];
        let mut pc = vec![0.0; critic.num_params()];
        actor.init(&mut pa, &mut rng);
        critic.init(&mut pc, &mut rng);
        let (mut ca, mut cc) = (ActorCache::default(), CriticCache::default());
        for n in [3, 10, 50] {
            let s = seq(&cfg, 2, 2, n, 41 + n as u64);
            s.input(false).validate(&cfg, false).unwrap();
            actor.forward(&pa, &mut ca, &s.input(false));
            critic.forward(&pc, &mut cc, &s.input(true));
            assert_eq!(ca.logits().len(), 2 * 2 * n * NUM_ACTIONS);
            assert_eq!(ca.h_last().len(), 2 * n * cfg.hidden);
            assert_eq!(cc.values().len(), 4);
            assert!(ca.logits().iter().chain(cc.values()).all(|v| v.is_finite()));
            // logits differ between agents (the graph matters)
            assert!(ca.logits()[..5] != ca.logits()[5..10]);
            let mut g = vec![0.0; actor.num_params()];
            let ones = vec![1.0; ca.logits().len()];
            actor.backward(&pa, &mut ca, &ones, &mut g);
            assert!(g.iter().all(|v| v.is_finite()) && g.iter().any(|v| *v != 0.0));
        }
    }

    #[test]
    fn relabelling_the_agents_permutes_the_logits_and_keeps_the_value() {
        let cfg = ModelConfig {
            entity_state0: EntityState0::PerType,
            edge_features: EdgeFeatures::RelPosDistance,
            ..Default::default()
        };
        let (actor, critic) = (Actor::new(&cfg), Critic::new(&cfg));
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(50);
        let mut pa = vec![0.0; actor.num_params()];
        let mut pc = vec![0.0; critic.num_params()];
        actor.init(&mut pa, &mut rng);
        critic.init(&mut pc, &mut rng);
        let n = 5;
        let world = RandomWorld::sample(&mut rng, n, 4);
        let perm = [3usize, 0, 4, 1, 2]; // new agent k is old agent perm[k]
        let mut pw = world.clone();
        for k in 0..n {
            pw.agent_pos[k] = world.agent_pos[perm[k]];
            pw.agent_vel[k] = world.agent_vel[perm[k]];
            pw.goal_pos[k] = world.goal_pos[perm[k]];
        }
        pw.obstacle_pos.reverse();
        let run = |w: &RandomWorld| {
            let mut obs = vec![];
            w.push_obs(&mut obs);
            let mut g = GraphBatch::with_shape(1, n);
            w.push_graph(1.0, 0, &mut g);
            let (h0a, h0c) = (vec![0.0; n * cfg.hidden], vec![0.0; cfg.hidden]);
            let x = SeqInput { t: 1, c: 1, n, obs: &obs, graph: Some(&g), reset: &[true], h0: &h0a };
            let (mut ca, mut cc) = (ActorCache::default(), CriticCache::default());
            actor.forward(&pa, &mut ca, &x);
            critic.forward(&pc, &mut cc, &SeqInput { h0: &h0c, ..x });
            (ca.logits().to_vec(), cc.values()[0])
        };
        let ((la, va), (lb, vb)) = (run(&world), run(&pw));
        for k in 0..n {
            for a in 0..NUM_ACTIONS {
                let (x, y) = (lb[k * NUM_ACTIONS + a], la[perm[k] * NUM_ACTIONS + a]);
                assert!((x - y).abs() < 1e-5, "agent {k} action {a}: {x} vs {y}");
            }
        }
        assert!((va - vb).abs() < 1e-5, "{va} vs {vb}");
    }

    #[test]
    fn models_are_sync_and_caches_send() {
        fn sync<T: Sync + Send>() {}
        fn send<T: Send>() {}
        sync::<Actor>();
        sync::<Critic>();
        send::<ActorCache>();
        send::<CriticCache>();
    }

    #[test]
    fn validate_names_the_bad_field() {
        let cfg = ModelConfig::default();
        let s = seq(&cfg, 1, 2, 3, 60);
        let mut obs = s.obs.clone();
        obs[4] = f32::NAN;
        let x = SeqInput { obs: &obs, ..s.input(false) };
        assert!(x.validate(&cfg, false).unwrap_err().contains("obs[4]"));
        let x = SeqInput { reset: &[true], ..s.input(false) };
        assert!(x.validate(&cfg, false).unwrap_err().contains("reset"));
        let x = SeqInput { graph: None, ..s.input(false) };
        assert!(x.validate(&cfg, false).unwrap_err().contains("graph"));
        let x = SeqInput { n: 0, ..s.input(false) };
        assert!(x.validate(&cfg, false).is_err());
        assert!(ModelConfig { hidden: 0, ..cfg.clone() }.validate().unwrap_err().contains("hidden"));
    }
}

/// Freshly initialised actor and critic parameters of `cfg` for run `seed`: the one
/// initialisation every process uses (trainer, agent processes), so that "no checkpoint"
/// means the same policy everywhere.
pub fn init_params(cfg: &ModelConfig, seed: u64) -> (Vec<f32>, Vec<f32>) {
    use rand::SeedableRng;
    let (actor, critic) = (Actor::new(cfg), Critic::new(cfg));
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed ^ 0x1A17_1A17);
    let mut pa = vec![0.0; actor.num_params()];
    let mut pc = vec![0.0; critic.num_params()];
    actor.init(&mut pa, &mut rng);
    critic.init(&mut pc, &mut rng);
    (pa, pc)
}
