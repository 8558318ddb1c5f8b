//! `trainer bench train`: training throughput at the authors' settings,
//! split into rollout and update time (medians over iterations), from fresh
//! weights and from trained ones side by side: a trained network's numbers
//! (activations, gradients) differ from a fresh one's, and once made some
//! hardware 3x slower (subnormal floats, see `policy::fpmode`).

use crate::config::TrainConfig;
use crate::model::{Model, ObsSource};
use crate::ppo::Learner;
use crate::rollout::Collector;
use serde::Serialize;
use std::time::Instant;
use world_server::EnvConfig;

/// Figures of `trainer bench train`.
#[derive(Clone, Debug, Serialize)]
pub struct TrainBench {
    /// Where rollouts came from (`in-process` or `swarm`).
    pub collector: String,
    /// Agents per world.
    pub agents: usize,
    /// Worlds per rollout.
    pub worlds: usize,
    /// PPO epochs per update.
    pub ppo_epochs: usize,
    /// Minibatches per epoch.
    pub num_mini_batch: usize,
    /// Worker threads.
    pub threads: usize,
    /// Iterations measured (after one warm-up).
    pub iterations: usize,
    /// Training environment steps per second: one iteration's env steps over its median total time.
    pub env_steps_per_s: f64,
    /// Median seconds of one rollout.
    pub rollout_s: f64,
    /// Median seconds of one update.
    pub update_s: f64,
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// A trained Target policy (N = 3, the default network, 300 iterations of the
/// paper preset: 960k env-steps, greedy S 99%), the bench's trained weights
/// when none are given.
pub const REFERENCE_TRAINED: &[u8] = include_bytes!("../assets/target-n3-trained.safetensors");

/// The fresh and the trained measurement of one bench configuration.
#[derive(Clone, Debug, Serialize)]
pub struct TrainBenchPair {
    /// From a fresh initialisation (the same network as the trained one).
    #[serde(flatten)]
    pub fresh: TrainBench,
    /// From trained weights.
    pub trained: TrainBench,
    /// Where the trained weights came from.
    pub trained_from: String,
    /// `trained.env_steps_per_s / fresh.env_steps_per_s`.
    pub trained_over_fresh: f64,
}

/// Benchmarks `cfg` on `env` from fresh weights and from the trained model `trained`
/// (its architecture is used for both), `iterations` timed iterations each.
pub fn train_bench_pair(
    env: &EnvConfig,
    cfg: &TrainConfig,
    iterations: usize,
    swarm: bool,
    trained: Model,
    trained_from: String,
) -> Result<TrainBenchPair, String> {
    let fresh_model = Model::new(trained.cfg.clone(), trained.source, cfg.seed)?;
    let fresh = train_bench(env, cfg, iterations, swarm, BenchWeights::Trained(fresh_model))?;
    let tr = train_bench(env, cfg, iterations, swarm, BenchWeights::Trained(trained))?;
    let ratio = tr.env_steps_per_s / fresh.env_steps_per_s;
    Ok(TrainBenchPair { fresh, trained: tr, trained_from, trained_over_fresh: ratio })
}

/// Where the bench's weights come from.
pub enum BenchWeights {
    /// A fresh initialisation (seed of the config).
    Fresh,
    /// The actor and critic of a trained model (fresh optimiser, as `trainer train --init-from`).
    Trained(Model),
}

/// Runs `iterations + 1` training iterations of InforMARL on `env` and times them,
/// collecting in-process or, with `swarm`, from a world-server and agent processes,
/// starting from `weights`.
pub fn train_bench(
    env: &EnvConfig,
    cfg: &TrainConfig,
    iterations: usize,
    swarm: bool,
    weights: BenchWeights,
) -> Result<TrainBench, String> {
    let _flush = policy::fpmode::FlushGuard::new();
    env.validate().map_err(|e| e.to_string())?;
    cfg.validate().map_err(|e| e.to_string())?;
    let mut model = match weights {
        BenchWeights::Fresh => Model::new(policy::ModelConfig::default(), ObsSource::Graph, cfg.seed)?,
        BenchWeights::Trained(m) => {
            if !m.uses_graph() {
                return Err("bench train measures InforMARL; the checkpoint holds an RMAPPO (MLP) network".into());
            }
            m
        }
    };
    let mut learner = Learner::new(&model, cfg);
    let mut col = Collector::new(env, cfg.seed, cfg.worlds, &model)?;
    let logs = std::env::temp_dir().join(format!("informarl-bench-swarm-{}", std::process::id()));
    let mut sw = if swarm {
        Some(crate::swarm_collect::SwarmCollector::launch(env, cfg.seed, cfg.worlds, 1, iterations as u64 + 1, &logs)?)
    } else {
        None
    };
    let (mut ro_t, mut up_t) = (vec![], vec![]);
    for it in 0..=iterations {
        let t0 = Instant::now();
        let mut ro = match &mut sw {
            None => col.collect(&model, cfg.seed, cfg.rollout_len, false, false, cfg.threads),
            Some(s) => s.collect(&mut col, &model, it as u64 + 1, cfg.rollout_len, false)?,
        };
        let t1 = Instant::now();
        learner.update(&mut model, &mut ro, cfg, it as u64).map_err(|e| e.to_string())?;
        let t2 = Instant::now();
        if it > 0 {
            ro_t.push((t1 - t0).as_secs_f64());
            up_t.push((t2 - t1).as_secs_f64());
        }
    }
    drop(sw);
    let _ = std::fs::remove_dir_all(&logs);
    let mut tot: Vec<f64> = ro_t.iter().zip(&up_t).map(|(a, b)| a + b).collect();
    let steps = cfg.batch_world_steps() as f64;
    Ok(TrainBench {
        collector: if swarm { "swarm" } else { "in-process" }.to_string(),
        agents: env.agents,
        worlds: cfg.worlds,
        ppo_epochs: cfg.ppo_epochs,
        num_mini_batch: cfg.num_mini_batch,
        threads: cfg.threads,
        iterations,
        env_steps_per_s: steps / median(&mut tot),
        rollout_s: median(&mut ro_t),
        update_s: median(&mut up_t),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_built_in_trained_policy_loads_and_is_trained() {
        let (spec, model) = crate::ckpt::load_model_bytes(REFERENCE_TRAINED, "built-in").unwrap();
        assert_eq!(spec.env.agents, 3);
        let fresh = Model::new(model.cfg.clone(), model.source, 1).unwrap();
        let env = spec.env.clone();
        let trained = crate::eval::evaluate(&model, &env, 100, 7, 2).unwrap();
        let untrained = crate::eval::evaluate(&fresh, &env, 100, 7, 2).unwrap();
        assert!(trained.s >= 90.0, "built-in policy S = {}%", trained.s);
        assert!(untrained.s < 10.0 && trained.reward > untrained.reward + 100.0, "{trained:?} vs {untrained:?}");
    }
}
