//! Throughput of stepping plus graph building, single thread.
//!
//! One env-step = one world advanced one step. A measured iteration is
//! `step` (random actions from a pre-drawn pool) then `build_graph` for all
//! K worlds, with `reset_all` after every `episode_len` steps (included).

use crate::config::{EnvConfig, Task};
use crate::vec_env::VecEnv;
use rand::{Rng, SeedableRng};
use serde::Serialize;
use shm_types::GraphBatch;
use std::time::Instant;

/// One benchmark configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BenchCase {
    /// Task.
    pub task: Task,
    /// Agents N.
    pub agents: usize,
    /// Obstacles M.
    pub obstacles: usize,
    /// Worlds K in one VecEnv.
    pub worlds: usize,
    /// Spawn box scale (1 = paper geometry).
    pub spawn_scale: f32,
}

/// Result of one case (one JSON line with `--json`).
#[derive(Clone, Debug, Serialize)]
pub struct BenchResult {
    /// Task name.
    pub task: String,
    /// Agents N.
    pub agents: usize,
    /// Obstacles M.
    pub obstacles: usize,
    /// Worlds K.
    pub worlds: usize,
    /// Spawn scale (1 = paper geometry).
    pub spawn_scale: f32,
    /// Median over trials of env-steps per second.
    pub env_steps_per_s: f64,
    /// Median nanoseconds per agent-step (one agent of one world, one step).
    pub ns_per_agent_step: f64,
    /// Mean graph edges per agent over the run.
    pub edges_per_agent: f64,
    /// Share of the time spent in `step`, `build_graph` and `reset_all`
    /// (measured over all trials).
    pub split_step_graph_reset: [f64; 3],
    /// Number of timed trials.
    pub trials: usize,
}

/// Pool of pre-drawn action steps (prime, so it does not line up with episodes).
const ACTION_POOL_STEPS: usize = 37;

/// Runs `trials` timed trials of at least `min_seconds` each; returns medians.
pub fn run_case(case: &BenchCase, min_seconds: f64, trials: usize) -> BenchResult {
    let cfg = EnvConfig { spawn_scale: case.spawn_scale, ..EnvConfig::new(case.task, case.agents, case.obstacles) };
    let mut env = VecEnv::new(&cfg, 1, 0, case.worlds).expect("bench config is valid");
    let kn = case.worlds * case.agents;
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(99);
    let pool: Vec<u8> = (0..ACTION_POOL_STEPS * kn).map(|_| rng.random_range(0..5u8)).collect();
    let mut rewards = vec![0.0f32; kn];
    let mut graph = GraphBatch::default();
    let mut iter = 0usize;
    let mut split = [0.0f64; 3];
    let mut one = |env: &mut VecEnv, graph: &mut GraphBatch, iter: &mut usize| -> usize {
        let p = *iter % ACTION_POOL_STEPS;
        let t0 = Instant::now();
        env.step(&pool[p * kn..(p + 1) * kn], &mut rewards);
        let t1 = Instant::now();
        env.build_graph(graph);
        let t2 = Instant::now();
        split[0] += (t1 - t0).as_secs_f64();
        split[1] += (t2 - t1).as_secs_f64();
        if env.steps_done(0) >= cfg.episode_len {
            env.reset_all();
            split[2] += t2.elapsed().as_secs_f64();
        }
        *iter += 1;
        graph.edges()
    };
    // Warm-up: grow every buffer to its steady size.
    for _ in 0..2 * cfg.episode_len {
        one(&mut env, &mut graph, &mut iter);
    }
    let (mut rates, mut edges, mut edge_samples) = (Vec::new(), 0u64, 0u64);
    for _ in 0..trials.max(1) {
        let t0 = Instant::now();
        let mut steps = 0usize;
        loop {
            for _ in 0..16 {
                edges += one(&mut env, &mut graph, &mut iter) as u64;
                edge_samples += 1;
            }
            steps += 16;
            let dt = t0.elapsed().as_secs_f64();
            if dt >= min_seconds {
                rates.push((steps * case.worlds) as f64 / dt);
                break;
            }
        }
    }
    let total: f64 = split.iter().sum::<f64>().max(1e-12);
    rates.sort_by(|a, b| a.total_cmp(b));
    let median = rates[rates.len() / 2];
    BenchResult {
        task: case.task.name().to_string(),
        agents: case.agents,
        obstacles: case.obstacles,
        worlds: case.worlds,
        spawn_scale: case.spawn_scale,
        env_steps_per_s: median,
        ns_per_agent_step: 1e9 / (median * case.agents as f64),
        edges_per_agent: edges as f64 / (edge_samples as f64 * kn as f64),
        split_step_graph_reset: split.map(|x| (x / total * 1000.0).round() / 1000.0),
        trials: rates.len(),
    }
}
