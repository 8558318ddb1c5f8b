//! `trainer bench train`: training throughput at the authors' settings,
//! split into rollout and update time (medians over iterations).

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

/// Runs `iterations + 1` training iterations of InforMARL on `env` and times them,
/// collecting in-process or, with `swarm`, from a world-server and agent processes.
pub fn train_bench(env: &EnvConfig, cfg: &TrainConfig, iterations: usize, swarm: bool) -> Result<TrainBench, String> {
    env.validate().map_err(|e| e.to_string())?;
    cfg.validate().map_err(|e| e.to_string())?;
    let mut model = Model::new(policy::ModelConfig::default(), ObsSource::Graph, cfg.seed)?;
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
