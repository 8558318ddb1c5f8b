//! Subnormal floats are flushed to zero on every thread that runs the network
//! during training and evaluation (policy::fpmode), and the caller's own thread
//! gets its mode back. Its own test binary: the counters are per process.

use policy::fpmode;
use trainer::config::TrainConfig;
use trainer::eval::evaluate;
use trainer::model::ObsSource;
use trainer::run::{train, RunOptions, RunSpec};
use world_server::EnvConfig;

#[test]
fn every_network_call_of_a_run_and_its_evaluation_runs_with_subnormals_flushed() {
    if !fpmode::SUPPORTED {
        return;
    }
    // A thread of the caller's in the IEEE default mode, as a library user's would be.
    std::thread::spawn(|| {
        assert!(!fpmode::in_force());
        let env = EnvConfig { agents: 2, obstacles_min: 1, obstacles_max: 1, ..EnvConfig::default() };
        // Both kinds of minibatch: small (actor and critic on two threads) and halved
        // across the two gradient shards (>= 16 chunks); rollouts on two shard threads.
        for num_mini_batch in [8, 1] {
            let tc = TrainConfig {
                worlds: 16,
                env_steps: 2 * 16 * 25,
                ppo_epochs: 2,
                num_mini_batch,
                threads: 2,
                eval_every: 1,
                eval_episodes: 8,
                ..TrainConfig::default()
            };
            let spec = RunSpec {
                env: env.clone(),
                algorithm: Default::default(),
                model: policy::ModelConfig::default(),
                source: ObsSource::Graph,
                train: tc,
            };
            let out =
                std::env::temp_dir().join(format!("informarl-test-flush-{num_mini_batch}-{}", std::process::id()));
            let _ = std::fs::remove_dir_all(&out);
            let done = train(&spec, &RunOptions { out: out.clone(), ..Default::default() }).expect("training runs");
            assert!(!fpmode::in_force(), "train() restores the caller's mode");
            evaluate(&done.algorithm.model().unwrap(), &env, 8, 3, 2).unwrap();
            assert!(!fpmode::in_force(), "evaluate() restores the caller's mode");
            let _ = std::fs::remove_dir_all(&out);
        }
        let (calls, unflushed) = fpmode::compute_counts();
        // rollouts, updates, evaluations: hundreds of forward/backward/Adam calls
        assert!(calls > 500, "only {calls} network calls were counted");
        assert_eq!(unflushed, 0, "{unflushed} of {calls} network calls ran without the flush mode");
    })
    .join()
    .unwrap();
}
