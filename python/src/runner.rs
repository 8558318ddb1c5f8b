//! A trained actor acting from a `VecEnv` step's outputs, as `trainer eval` runs it.
//!
//! [`PolicyRunner`] holds the checkpoint's actor, one network cache and the
//! GRU state of every agent of the batch it last acted for. Each call is one
//! step of `K` worlds: the state of a world is zeroed before the step when
//! that world starts an episode (the first call after [`PolicyRunner::reset`]
//! starts every world), the actor runs once over all `K * N` agents, and each
//! agent takes `policy::categorical::greedy` of its logits (argmax, first
//! maximum) — exactly the trainer's evaluation (`trainer::rollout`, greedy).

use crate::worlds::{Worlds, WorldsSpec};
use policy::fpmode::FlushGuard;
use policy::{ActorCache, SeqInput};
use shm_types::{GraphBatch, LOCAL_OBS_DIM, NUM_ACTIONS};
use std::path::Path;
use trainer::model::{Model, ObsSource};
use trainer::run::RunSpec;
use world_server::ObsMode;

/// A loaded policy with per-agent recurrent state (module docs).
pub struct PolicyRunner {
    /// What the checkpoint says about its run (worlds trained in, model, observation source).
    pub spec: RunSpec,
    /// Actor and critic with their parameters.
    pub model: Model,
    cache: ActorCache,
    /// `[K * N * H]` recurrent state of the batch last acted for.
    h: Vec<f32>,
    /// `(K, N)` of that batch; `None` before the first call.
    shape: Option<(usize, usize)>,
    /// The next call starts an episode in every world.
    all_start: bool,
    reset: Vec<bool>,
}

impl PolicyRunner {
    /// Loads a checkpoint file, or the newest usable checkpoint of a run
    /// folder, as `trainer eval --checkpoint` does (structure, architecture
    /// and checksum are checked; the error names the problem).
    pub fn load(path: &Path) -> Result<Self, String> {
        let file = trainer::ckpt::resolve(path)?;
        let (spec, model) = trainer::ckpt::load_model(&file)?;
        Ok(Self::from_model(spec, model))
    }

    /// [`PolicyRunner::load`] from the bytes of a checkpoint file; `what` names it in messages.
    pub fn from_bytes(bytes: &[u8], what: &str) -> Result<Self, String> {
        let (spec, model) = trainer::ckpt::load_model_bytes(bytes, what)?;
        Ok(Self::from_model(spec, model))
    }

    /// Wraps a model (with the spec of its run).
    pub fn from_model(spec: RunSpec, model: Model) -> Self {
        PolicyRunner {
            spec,
            model,
            cache: ActorCache::default(),
            h: Vec::new(),
            shape: None,
            all_start: true,
            reset: Vec::new(),
        }
    }

    /// Whether the actor reads the agent-entity graph (InforMARL) besides the local observation.
    pub fn uses_graph(&self) -> bool {
        self.model.uses_graph()
    }

    /// The observation the actor reads: `None` = local observation plus the
    /// graph (InforMARL), else the flat mode of the RMAPPO baselines.
    pub fn obs_mode(&self) -> Option<ObsMode> {
        match self.model.source {
            ObsSource::Graph => None,
            ObsSource::Flat(m) => Some(m),
        }
    }

    /// Width of one agent's observation row the actor reads.
    pub fn obs_dim(&self) -> usize {
        match self.model.source {
            ObsSource::Graph => LOCAL_OBS_DIM,
            ObsSource::Flat(_) => self.model.cfg.obs_dim(),
        }
    }

    /// Width of each agent's recurrent state (0 when the actor is not recurrent).
    pub fn state_dim(&self) -> usize {
        self.model.actor.state_dim()
    }

    /// Forgets the recurrent state: the next call starts an episode in every world.
    pub fn reset(&mut self) {
        self.all_start = true;
    }

    /// `[K, N, H]` recurrent state after the last call (empty before the first).
    pub fn state(&self) -> &[f32] {
        &self.h
    }

    /// One greedy step of `K` worlds of `N` agents: `obs [K * N * obs_dim]`,
    /// `graph` (InforMARL), `starts [K]` worlds starting an episode at this
    /// step (`None`: none, besides the first call after a reset). Writes the
    /// actions `[K * N]` and returns the logits `[K * N * 5]`.
    pub fn act(
        &mut self,
        k: usize,
        n: usize,
        obs: &[f32],
        graph: Option<&GraphBatch>,
        starts: Option<&[bool]>,
        actions: &mut [u8],
    ) -> Result<&[f32], String> {
        let hd = self.state_dim();
        if let Some(s) = starts {
            if s.len() != k {
                return Err(format!("starts: {} flags, expected one per world ({k})", s.len()));
            }
        }
        if actions.len() != k * n {
            return Err(format!("actions buffer of {}, expected {}", actions.len(), k * n));
        }
        if self.shape != Some((k, n)) {
            if !self.all_start {
                let (k0, n0) = self.shape.unwrap_or_default();
                return Err(format!(
                    "the batch changed from {k0} worlds x {n0} agents to {k} x {n} in the middle of episodes: \
                     call reset() first (the recurrent state is per agent)"
                ));
            }
            self.h = vec![0.0; k * n * hd];
        }
        self.reset.clear();
        self.reset.extend((0..k).map(|w| self.all_start || starts.is_some_and(|s| s[w])));
        let h0 = std::mem::take(&mut self.h);
        let result = forward(&self.model, &mut self.cache, k, n, obs, graph, &self.reset, &h0);
        self.h = h0;
        result?;
        for (r, a) in actions.iter_mut().enumerate() {
            *a = policy::categorical::greedy(&self.cache.logits()[r * NUM_ACTIONS..(r + 1) * NUM_ACTIONS]).0 as u8;
        }
        self.h.copy_from_slice(self.cache.h_last());
        self.shape = Some((k, n));
        self.all_start = false;
        Ok(self.cache.logits())
    }

    /// One step without touching the runner's state: the logits `[K * N * 5]`
    /// and the next recurrent state `[K * N * H]` from `h0 [K * N * H]`
    /// (zeroed first in the worlds whose `reset` flag is set).
    pub fn forward(
        &mut self,
        k: usize,
        n: usize,
        obs: &[f32],
        graph: Option<&GraphBatch>,
        reset: &[bool],
        h0: &[f32],
    ) -> Result<(&[f32], &[f32]), String> {
        forward(&self.model, &mut self.cache, k, n, obs, graph, reset, h0)?;
        Ok((self.cache.logits(), self.cache.h_last()))
    }
}

/// The Rust reference of the Python loop: `steps` greedy steps of the worlds
/// of `spec` (reset first; with auto-reset the worlds run on), the runner
/// acting on each step's local observation and graph, `starts` = the
/// previous step's truncations. Returns every step's logits `[steps * K * N * 5]`.
pub fn greedy_rollout(runner: &mut PolicyRunner, spec: WorldsSpec, steps: usize) -> Result<Vec<f32>, String> {
    let mut w = Worlds::new(WorldsSpec { obs_mode: runner.obs_mode().unwrap_or(ObsMode::Local), ..spec })?;
    w.reset(None, None)?;
    runner.reset();
    let (k, n) = (w.worlds(), w.agents());
    let (mut obs, mut g) = (vec![0.0; k * n * w.obs_dim()], GraphBatch::default());
    let (mut acts, mut rew, mut trunc, mut ended) = (vec![0u8; k * n], vec![0.0; k * n], vec![false; k], vec![]);
    let mut out = Vec::with_capacity(steps * k * n * NUM_ACTIONS);
    for _ in 0..steps {
        w.observe(&mut obs);
        w.build_graph(&mut g);
        let graph = runner.uses_graph().then_some(&g);
        let starts = trunc.clone();
        out.extend_from_slice(runner.act(k, n, &obs, graph, Some(&starts), &mut acts)?);
        w.step(&acts, &mut rew, &mut trunc, &mut ended)?;
    }
    Ok(out)
}

/// Checks the input (the message names the field) and runs the actor once
/// over `K` worlds with flushed subnormals, as the trainer does.
#[allow(clippy::too_many_arguments)]
fn forward(
    model: &Model,
    cache: &mut ActorCache,
    k: usize,
    n: usize,
    obs: &[f32],
    graph: Option<&GraphBatch>,
    reset: &[bool],
    h0: &[f32],
) -> Result<(), String> {
    if k == 0 || n == 0 {
        return Err(format!("need at least one world and one agent, got {k} x {n}"));
    }
    let graph = match (model.uses_graph(), graph) {
        (true, None) => {
            return Err("graph: this InforMARL policy reads the agent-entity graph; pass the step's graph".into())
        }
        (true, g) => g,
        (false, _) => None,
    };
    let x = SeqInput { t: 1, c: k, n, obs, graph, reset, h0 };
    x.validate(&model.cfg, false).map_err(|e| e.replace("SeqInput.", ""))?;
    let _flush = FlushGuard::new();
    model.actor.forward(&model.actor_params, cache, &x);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;
    use world_server::MetricsSummary;

    fn asset() -> PathBuf {
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../trainer/assets/target-n3-trained.safetensors")
    }

    /// Runs `episodes` greedy episodes the way the Python side does: a
    /// `Worlds` at the evaluation seed, episode 1, the runner acting on the
    /// observations and graph of each step.
    fn python_style_eval(runner: &mut PolicyRunner, episodes: usize, seed: u64) -> MetricsSummary {
        let cfg = runner.spec.env.clone();
        let spec = WorldsSpec {
            cfg: cfg.clone(),
            worlds: episodes,
            first_world: 0,
            seed: seed + crate::EVAL_SEED_OFFSET,
            obs_mode: ObsMode::Local,
            autoreset: false,
        };
        let mut w = Worlds::new(spec).unwrap();
        w.reset(None, Some(1)).unwrap();
        runner.reset();
        let (k, n) = (episodes, cfg.agents);
        let (mut obs, mut g) = (vec![0.0; k * n * 6], GraphBatch::default());
        let (mut acts, mut rew, mut trunc, mut ended) = (vec![0u8; k * n], vec![0.0; k * n], vec![false; k], vec![]);
        for _ in 0..cfg.episode_len {
            w.observe(&mut obs);
            w.build_graph(&mut g);
            runner.act(k, n, &obs, Some(&g), None, &mut acts).unwrap();
            w.step(&acts, &mut rew, &mut trunc, &mut ended).unwrap();
        }
        assert!(trunc.iter().all(|&t| t));
        let eps: Vec<_> = ended.iter().map(|e| e.metrics).collect();
        MetricsSummary::from_episodes(&eps)
    }

    #[test]
    fn acting_reproduces_trainer_eval_exactly() {
        let mut runner = PolicyRunner::load(&asset()).unwrap();
        assert!(runner.uses_graph() && runner.state_dim() == 64 && runner.obs_dim() == 6);
        for (episodes, seed) in [(40, 1), (25, 5)] {
            let ours = python_style_eval(&mut runner, episodes, seed);
            let rep = trainer::eval::evaluate(&runner.model, &runner.spec.env, episodes, seed, 2).unwrap();
            assert_eq!(rep.episodes, episodes);
            assert_eq!(ours.s, rep.s, "S% (seed {seed})");
            assert_eq!(ours.reward, rep.reward, "reward (seed {seed})");
            assert_eq!(ours.t, rep.t, "T (seed {seed})");
            assert_eq!(ours.col, rep.col, "#col (seed {seed})");
            assert!(rep.s >= 80.0, "the trained asset should mostly succeed, S = {}", rep.s);
        }
    }

    #[test]
    fn state_is_per_agent_and_reset_at_episode_starts() {
        let mut a = PolicyRunner::load(&asset()).unwrap();
        let mut b = PolicyRunner::load(&asset()).unwrap();
        let cfg = a.spec.env.clone();
        let spec = WorldsSpec { cfg, worlds: 4, first_world: 0, seed: 11, obs_mode: ObsMode::Local, autoreset: true };
        let mut w = Worlds::new(spec).unwrap();
        w.reset(None, None).unwrap();
        let (k, n) = (4, 3);
        let (mut obs, mut g) = (vec![0.0; k * n * 6], GraphBatch::default());
        let (mut acts, mut acts_b) = (vec![0u8; k * n], vec![0u8; k * n]);
        let (mut rew, mut trunc, mut ended) = (vec![0.0; k * n], vec![false; k], vec![]);
        let mut starts = vec![false; k];
        for t in 0..40 {
            w.observe(&mut obs);
            w.build_graph(&mut g);
            let la = a.act(k, n, &obs, Some(&g), Some(&starts), &mut acts).unwrap().to_vec();
            // Stateless forward with the state threaded by hand agrees exactly.
            let h0 = if t == 0 { vec![0.0; k * n * 64] } else { b.state().to_vec() };
            let reset: Vec<bool> = (0..k).map(|w| t == 0 || starts[w]).collect();
            let (lb, hb) = b.forward(k, n, &obs, Some(&g), &reset, &h0).unwrap();
            assert_eq!(la, lb, "step {t}");
            let hb = hb.to_vec();
            b.h = hb;
            assert_eq!(a.state(), b.state());
            // The state is zero only where an episode started.
            if t == 25 {
                assert!(starts.iter().all(|&s| s));
            }
            acts_b.copy_from_slice(&acts);
            w.step(&acts_b, &mut rew, &mut trunc, &mut ended).unwrap();
            starts.copy_from_slice(&trunc);
        }
        // A new batch shape in the middle of episodes is refused, accepted after reset.
        let err = a.act(2, n, &obs[..2 * n * 6], None, None, &mut acts[..2 * n]).unwrap_err();
        assert!(err.contains("reset"), "{err}");
        a.reset();
        let mut g2 = GraphBatch::default();
        let mut w2 = Worlds::new(WorldsSpec { worlds: 2, ..w.spec().clone() }).unwrap();
        w2.reset(None, None).unwrap();
        w2.build_graph(&mut g2);
        let mut o2 = vec![0.0; 2 * n * 6];
        w2.observe(&mut o2);
        a.act(2, n, &o2, Some(&g2), None, &mut acts[..2 * n]).unwrap();
    }

    #[test]
    fn bad_input_is_an_error_naming_it() {
        let mut r = PolicyRunner::load(&asset()).unwrap();
        let g = GraphBatch::with_shape(1, 3);
        let mut acts = [0u8; 3];
        let e = r.act(1, 3, &[0.0; 18], None, None, &mut acts).unwrap_err();
        assert!(e.contains("graph"), "{e}");
        let e = r.act(1, 3, &[0.0; 17], Some(&g), None, &mut acts).unwrap_err();
        assert!(e.starts_with("obs"), "{e}");
        let mut bad = vec![0.0; 18];
        bad[4] = f32::NAN;
        assert!(r.act(1, 3, &bad, Some(&g), None, &mut acts).unwrap_err().contains("not finite"));
        // A graph with the wrong shape is refused before the network sees it.
        let g2 = GraphBatch::with_shape(2, 3);
        assert!(r.act(1, 3, &[0.0; 18], Some(&g2), None, &mut acts).unwrap_err().contains("graph"));
        let e = r.act(1, 3, &[0.0; 18], Some(&g), Some(&[true, false]), &mut acts).unwrap_err();
        assert!(e.contains("starts"), "{e}");
        // Corrupt and foreign files.
        let bytes = std::fs::read(asset()).unwrap();
        let e = PolicyRunner::from_bytes(&bytes[..bytes.len() / 2], "half.safetensors").err().unwrap();
        assert!(e.contains("half.safetensors"), "{e}");
        let mut flipped = bytes.clone();
        let last = flipped.len() - 9;
        flipped[last] ^= 0x40;
        let e = PolicyRunner::from_bytes(&flipped, "flipped").err().unwrap();
        assert!(e.contains("corrupt") || e.contains("checksum"), "{e}");
        assert!(PolicyRunner::load(Path::new("/nonexistent/ck.safetensors")).is_err());
    }
}
