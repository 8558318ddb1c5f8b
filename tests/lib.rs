//! End-to-end tests live in `tests/tests/*.rs`; they start the real binaries
//! built by cargo (or run the same roles as threads). This library holds what
//! they share: the in-process reference rollout the swarm must reproduce action
//! for action, and locating the binaries.

use std::path::PathBuf;

use policy::{Actor, ModelConfig};
use shm_types::payload::{TransitionHeader, TransitionRow};
use trainer::model::{Model, ObsSource};
use trainer::rollout::Collector;
use world_server::shield::ShieldConfig;
use world_server::EnvConfig;

/// One step of a rollout, all K worlds: `[K * N]` arrays (`w * N + i`).
#[derive(Clone, Debug, PartialEq)]
pub struct StepRecord {
    /// Episode (VecEnv's counter).
    pub episode: u64,
    /// Step within the episode.
    pub step: u32,
    /// Actions.
    pub actions: Vec<u32>,
    /// Their log-probabilities.
    pub logp: Vec<f32>,
    /// Rewards after the step.
    pub rewards: Vec<f32>,
}

impl StepRecord {
    /// The record of a swarm transition.
    pub fn from_transition(h: &TransitionHeader, rows: &[TransitionRow]) -> Self {
        let n = h.agents as usize;
        let mut r = StepRecord { episode: h.episode, step: h.step, actions: vec![], logp: vec![], rewards: vec![] };
        for row in rows {
            r.actions.extend_from_slice(&row.action[..n]);
            r.logp.extend_from_slice(&row.logp[..n]);
            r.rewards.extend_from_slice(&row.reward[..n]);
        }
        r
    }
}

/// The in-process reference: the trainer's own collector
/// (`trainer::rollout::Collector`, K worlds `0..K` of `cfg` for run `seed`, the
/// batched actor, the trainer's action draws, or greedy) over `episodes`
/// episodes in one rollout, as one record per step (every world resets
/// together, so episode e is `VecEnv` episode e, from 1); greedy actions go
/// through the contact shield when `shield` is given.
#[allow(clippy::too_many_arguments)]
pub fn reference_rollout(
    cfg: &EnvConfig,
    seed: u64,
    worlds: usize,
    episodes: u64,
    model: &ModelConfig,
    params: &[f32],
    greedy: bool,
    shield: Option<ShieldConfig>,
) -> Vec<StepRecord> {
    let (_, critic) = policy::init_params(model, seed);
    let m = Model::from_params(model.clone(), ObsSource::Graph, params.to_vec(), critic).expect("reference model");
    let mut col = Collector::new(cfg, seed, worlds, &m).expect("reference collector");
    col.set_shield(shield).expect("reference shield");
    let t_len = cfg.episode_len * episodes as usize;
    let ro = col.collect(&m, seed, t_len, false, greedy, 1);
    let (k, n) = (worlds, cfg.agents);
    (0..t_len)
        .map(|t| {
            let mut rec = StepRecord {
                episode: (t / cfg.episode_len) as u64 + 1,
                step: (t % cfg.episode_len) as u32,
                actions: Vec::with_capacity(k * n),
                logp: Vec::with_capacity(k * n),
                rewards: Vec::with_capacity(k * n),
            };
            for w in 0..k {
                let e = (w * t_len + t) * n;
                rec.actions.extend(ro.actions[e..e + n].iter().map(|&a| a as u32));
                rec.logp.extend_from_slice(&ro.logp[e..e + n]);
                // The team reward, which every agent of the world receives.
                rec.rewards.extend(std::iter::repeat_n(ro.rewards[w * t_len + t], n));
            }
            rec
        })
        .collect()
}

/// Fresh actor parameters of the default model for `seed` (as the trainer
/// starts), with the policy head scaled up 100x so that the logits are O(1) and
/// the sampled actions depend on every part of the network.
pub fn sharp_params(seed: u64) -> (ModelConfig, Vec<f32>) {
    let cfg = ModelConfig::default();
    let (mut p, _) = policy::init_params(&cfg, seed);
    let actor = Actor::new(&cfg);
    for x in &mut p[actor.layout().get("head.weight").expect("head.weight").range()] {
        *x *= 100.0;
    }
    (cfg, p)
}

/// Asserts that the swarm's steps equal the reference's: every action of
/// every agent of every world exactly, log-probabilities within 1e-4, rewards exactly.
pub fn assert_same_rollout(swarm: &[StepRecord], reference: &[StepRecord]) {
    assert_eq!(swarm.len(), reference.len(), "number of steps");
    for (s, r) in swarm.iter().zip(reference) {
        assert_eq!((s.episode, s.step), (r.episode, r.step), "step order");
        assert_eq!(s.actions, r.actions, "actions at episode {} step {}", s.episode, s.step);
        for (a, b) in s.logp.iter().zip(&r.logp) {
            assert!((a - b).abs() < 1e-4, "logp {a} vs {b} at episode {} step {}", s.episode, s.step);
        }
        assert_eq!(s.rewards, r.rewards, "rewards at episode {} step {}", s.episode, s.step);
    }
}

/// A binary of the workspace next to the running test executable
/// (`target/{release,debug}/NAME`); panics with the build command if missing.
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe.parent().and_then(|d| d.parent()).expect("target/<profile>/deps");
    let p = dir.join(name);
    assert!(
        p.exists(),
        "{} not found: build it first (cargo build --release -p {name}, or cargo test --workspace --release)",
        p.display()
    );
    p
}

/// Number of files in /dev/shm of run `run`.
pub fn shm_files(run: &str) -> usize {
    let prefix = format!("iox2_informarl_{run}_");
    std::fs::read_dir("/dev/shm")
        .map(|d| d.filter_map(|e| e.ok()).filter(|e| e.file_name().to_string_lossy().starts_with(&prefix)).count())
        .unwrap_or(0)
}
