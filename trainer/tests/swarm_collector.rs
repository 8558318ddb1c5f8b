//! `--collector swarm` trains exactly as the in-process collector: the same
//! seed gives the same actions, rewards and so bit-identical weights.
//! Needs the `swarm` and `agent-proc` binaries next to the test
//! binary's folder (`cargo test --workspace --release` builds them).

use trainer::config::TrainConfig;
use trainer::model::ObsSource;
use trainer::run::{train, CollectorKind, RunOptions, RunSpec};
use world_server::EnvConfig;

#[test]
fn swarm_collector_trains_exactly_as_in_process() {
    let env = EnvConfig { agents: 3, obstacles_min: 0, obstacles_max: 3, ..EnvConfig::default() };
    let tc = TrainConfig {
        worlds: 6,
        env_steps: 3 * 6 * 25,
        ppo_epochs: 2,
        num_mini_batch: 3,
        checkpoint_every: 3,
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
    let base = std::env::temp_dir().join(format!("informarl-swarmcol-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&base);
    let run = |kind: CollectorKind, name: &str| {
        let opts = RunOptions { out: base.join(name), collector: kind, ..Default::default() };
        train(&spec, &opts).unwrap_or_else(|e| panic!("{name}: {e}"))
    };
    let a = run(CollectorKind::InProcess, "in-process");
    let b = run(CollectorKind::Swarm, "swarm");
    let la = trainer::plot::read_metrics(&base.join("in-process")).unwrap();
    let lb = trainer::plot::read_metrics(&base.join("swarm")).unwrap();
    assert_eq!(la.len(), 3);
    for (x, y) in la.iter().zip(&lb) {
        assert_eq!(x.train_reward, y.train_reward, "iteration {}: team rewards differ", x.iteration);
        assert_eq!(
            x.stats.mappo().unwrap().policy_loss,
            y.stats.mappo().unwrap().policy_loss,
            "iteration {}: losses differ",
            x.iteration
        );
    }
    let (ma, mb) = (a.algorithm.model().unwrap(), b.algorithm.model().unwrap());
    assert!(ma.actor_params == mb.actor_params, "actor weights differ");
    assert!(ma.critic_params == mb.critic_params, "critic weights differ");
    let _ = std::fs::remove_dir_all(&base);
}
