//! Training through a swarm that spans two hosts (simulated on this machine,
//! joined by zenoh bridges: `INFORMARL_SWARM_HOSTS=2`) reaches exactly the
//! in-process result with the same seed: same rewards, losses and weights.
//! Needs the `swarm` and `agent-proc` binaries (`cargo test --workspace --release` builds them).

use trainer::config::TrainConfig;
use trainer::model::ObsSource;
use trainer::run::{train, CollectorKind, RunOptions, RunSpec};
use world_server::EnvConfig;

#[test]
fn training_through_two_hosts_equals_in_process_training() {
    // This test binary holds this one test: the variable is the whole process's.
    std::env::set_var("INFORMARL_SWARM_HOSTS", "2");
    let env = EnvConfig { agents: 3, obstacles_min: 0, obstacles_max: 3, ..EnvConfig::default() };
    let tc = TrainConfig {
        worlds: 4,
        env_steps: 2 * 4 * 25,
        ppo_epochs: 2,
        num_mini_batch: 2,
        checkpoint_every: 2,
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
    let base = std::env::temp_dir().join(format!("informarl-swarm2h-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&base);
    let run = |kind: CollectorKind, name: &str| {
        let opts = RunOptions { out: base.join(name), collector: kind, ..Default::default() };
        train(&spec, &opts).unwrap_or_else(|e| panic!("{name}: {e}"))
    };
    let a = run(CollectorKind::InProcess, "in-process");
    let b = run(CollectorKind::Swarm, "swarm");
    let la = trainer::plot::read_metrics(&base.join("in-process")).unwrap();
    let lb = trainer::plot::read_metrics(&base.join("swarm")).unwrap();
    assert_eq!(la.len(), 2);
    assert!(base.join("swarm/swarm-logs/bridge-1.log").exists(), "no second host's bridge ran");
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
