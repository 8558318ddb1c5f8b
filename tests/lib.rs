//! End-to-end tests live in `tests/tests/*.rs`; they start the real binaries
//! built by cargo (or run the same roles as threads). This library holds what
//! they share: the in-process reference rollout the swarm must reproduce action
//! for action, and locating the binaries.

use std::path::PathBuf;

use policy::categorical::{self, action_uniform, sample_with};
use policy::{Actor, ActorCache, ModelConfig, SeqInput};
use shm_types::payload::{TransitionHeader, TransitionRow};
use shm_types::{GraphBatch, NUM_ACTIONS};
use world_server::{EnvConfig, VecEnv};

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

/// The in-process reference: K worlds `0..K` of `cfg` for run `seed`, every
/// world reset together before each of `episodes` episodes (so episode e is
/// `VecEnv` episode e, from 1), the batched actor (`Actor::forward`, T = 1, C = K)
/// with its GRU state zeroed at each episode start, and the trainer's action draws.
pub fn reference_rollout(
    cfg: &EnvConfig,
    seed: u64,
    worlds: usize,
    episodes: u64,
    model: &ModelConfig,
    params: &[f32],
    greedy: bool,
) -> Vec<StepRecord> {
    let actor = Actor::new(model);
    let mut env = VecEnv::new(cfg, seed, 0, worlds).expect("reference env");
    let (k, n, hid) = (worlds, cfg.agents, model.hidden);
    let mut obs = vec![0.0; k * n * 6];
    let mut graph = GraphBatch::default();
    let mut cache = ActorCache::default();
    let mut h = vec![0.0; k * n * hid];
    let mut acts = vec![0u8; k * n];
    let mut rewards = vec![0.0; k * n];
    let mut out = Vec::new();
    for _ in 0..episodes {
        env.reset_all();
        h.fill(0.0);
        for t in 0..cfg.episode_len {
            env.local_obs(&mut obs);
            env.build_graph(&mut graph);
            let reset = vec![t == 0; k];
            actor.forward(
                params,
                &mut cache,
                &SeqInput { t: 1, c: k, n, obs: &obs, graph: Some(&graph), reset: &reset, h0: &h },
            );
            let mut rec = StepRecord {
                episode: env.episode(0),
                step: t as u32,
                actions: vec![0; k * n],
                logp: vec![0.0; k * n],
                rewards: vec![],
            };
            for w in 0..k {
                for i in 0..n {
                    let r = w * n + i;
                    let z = &cache.logits()[r * NUM_ACTIONS..(r + 1) * NUM_ACTIONS];
                    let (a, lp) = if greedy {
                        categorical::greedy(z)
                    } else {
                        sample_with(
                            z,
                            action_uniform(seed, env.episode(w), w as u64, i as u64, env.steps_done(w) as u64),
                        )
                    };
                    acts[r] = a as u8;
                    rec.actions[r] = a as u32;
                    rec.logp[r] = lp;
                }
            }
            h.copy_from_slice(cache.h_last());
            env.step(&acts, &mut rewards);
            rec.rewards = rewards.clone();
            out.push(rec);
        }
    }
    out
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
