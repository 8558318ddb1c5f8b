//! Shared by the swarm-collector tests: train the same seeded run in process and
//! through the swarm and check that both reach exactly the same result.

use std::path::PathBuf;
use trainer::config::TrainConfig;
use trainer::model::ObsSource;
use trainer::run::{train, CollectorKind, RunOptions, RunSpec};
use world_server::EnvConfig;

/// Trains the worlds of `env` for `iterations` iterations of `worlds` worlds in
/// process and through the swarm, in a fresh folder under the temp dir named by `tag`,
/// with shield distillation of weight `distill_shield` (0: none);
/// asserts `iterations` metrics lines with equal team rewards, policy losses and
/// distillation losses and equal final weights. Returns the folder (the swarm run is
/// `swarm/`) and the in-process run's metrics lines; the caller removes the folder.
/// [`small_worlds`] is the usual `env`.
pub fn swarm_trains_as_in_process(
    tag: &str,
    env: EnvConfig,
    worlds: usize,
    iterations: u64,
    num_mini_batch: usize,
    distill_shield: f32,
) -> (PathBuf, Vec<trainer::run::MetricsLine>) {
    let tc = TrainConfig {
        distill_shield,
        worlds,
        env_steps: iterations * worlds as u64 * 25,
        ppo_epochs: 2,
        num_mini_batch,
        checkpoint_every: iterations as _,
        eval_every: 0,
        ..TrainConfig::default()
    };
    let spec = RunSpec {
        env,
        algorithm: Default::default(),
        model: policy::ModelConfig::default(),
        source: ObsSource::Graph,
        train: tc,
        offpolicy: None,
    };
    let base = std::env::temp_dir().join(format!("informarl-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&base);
    let run = |kind: CollectorKind, name: &str| {
        let opts = RunOptions { out: base.join(name), collector: kind, ..Default::default() };
        train(&spec, &opts).unwrap_or_else(|e| panic!("{name}: {e}"))
    };
    let a = run(CollectorKind::InProcess, "in-process");
    let b = run(CollectorKind::Swarm, "swarm");
    let la = trainer::plot::read_metrics(&base.join("in-process")).unwrap();
    let lb = trainer::plot::read_metrics(&base.join("swarm")).unwrap();
    assert_eq!(la.len() as u64, iterations);
    assert_eq!(lb.len() as u64, iterations);
    // On a difference, what the swarm's processes said (faults, missed deadlines).
    let swarm_logs = || {
        let dir = base.join("swarm/swarm-logs");
        let mut names: Vec<_> = std::fs::read_dir(&dir)
            .map(|d| {
                d.filter_map(|e| e.ok())
                    .map(|e| e.path())
                    .filter(|p| p.to_string_lossy().ends_with(".err.log"))
                    .collect()
            })
            .unwrap_or_default();
        names.sort();
        names
            .iter()
            .map(|p| format!("--- {}\n{}", p.display(), std::fs::read_to_string(p).unwrap_or_default()))
            .collect::<Vec<_>>()
            .join("\n")
    };
    for (x, y) in la.iter().zip(&lb) {
        assert!(
            x.train_reward == y.train_reward,
            "iteration {}: team rewards differ: {} in process, {} through the swarm\n{}",
            x.iteration,
            x.train_reward,
            y.train_reward,
            swarm_logs()
        );
        let (sx, sy) = (x.stats.mappo().unwrap(), y.stats.mappo().unwrap());
        assert_eq!(sx.policy_loss, sy.policy_loss, "iteration {}: losses differ", x.iteration);
        assert_eq!(sx.distill_loss, sy.distill_loss, "iteration {}: distillation losses differ", x.iteration);
        assert_eq!(sx.distill_frac, sy.distill_frac, "iteration {}: distillation targets differ", x.iteration);
    }
    let (ma, mb) = (a.algorithm.model().unwrap(), b.algorithm.model().unwrap());
    assert!(ma.actor_params == mb.actor_params, "actor weights differ");
    assert!(ma.critic_params == mb.critic_params, "critic weights differ");
    (base, la)
}

/// 3 agents, 0..3 obstacles, the paper's spawn boxes: the worlds of the swarm-collector tests.
pub fn small_worlds() -> EnvConfig {
    EnvConfig { agents: 3, obstacles_min: 0, obstacles_max: 3, ..EnvConfig::default() }
}
