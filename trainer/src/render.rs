//! One greedy episode of a trained policy as frames for a GIF (`trainer render`).
//!
//! The episode is the evaluation's own: a one-world greedy rollout of the
//! in-process collector ([`crate::rollout::Collector`] with `greedy`, as
//! [`crate::eval::evaluate`] runs it), so the greedy rule is written once.
//! Its actions are then replayed in a fresh `VecEnv` of the same run seed
//! and episode to capture a [`Frame`] before every step and after the last
//! (episodes are reproducible from (seed, world, episode) and the actions);
//! every replayed reward is checked against the rollout's.

use crate::model::Model;
use crate::rollout::Collector;
use shm_types::GraphBatch;
use world_server::render::Frame;
use world_server::{EnvConfig, EpisodeMetrics, VecEnv};

/// A rendered episode: its frames (episode length + 1) and its metrics.
#[derive(Clone, Debug)]
pub struct GreedyEpisode {
    /// World 0 before every step and after the last.
    pub frames: Vec<Frame>,
    /// The episode's metrics.
    pub metrics: EpisodeMetrics,
}

/// The greedy episode of `model` in world 0 of run `seed` (its first episode
/// after the collector's reset, as an evaluation with that world seed runs it).
pub fn greedy_episode(model: &Model, env: &EnvConfig, seed: u64) -> Result<GreedyEpisode, String> {
    let _flush = policy::fpmode::FlushGuard::new();
    let len = env.episode_len;
    let mut collector = Collector::new(env, seed, 1, model)?;
    let ro = collector.collect(model, seed, len, false, true, 1);
    let episode = collector.shards[0].env.episode(0);
    let mut world = VecEnv::new(env, seed, 0, 1).map_err(|e| e.to_string())?;
    world.start_episode_number(0, episode);
    let (n, mut graph) = (world.agents(), GraphBatch::default());
    let mut rewards = vec![0.0f32; n];
    let mut frames = Vec::with_capacity(len + 1);
    for t in 0..len {
        world.build_graph(&mut graph);
        frames.push(Frame::capture(&world, 0, Some(&graph)));
        world.step(&ro.actions[t * n..(t + 1) * n], &mut rewards);
        if rewards[0].to_bits() != ro.rewards[t].to_bits() {
            return Err(format!("step {t}: the replayed reward {} is not the rollout's {}", rewards[0], ro.rewards[t]));
        }
    }
    world.build_graph(&mut graph);
    frames.push(Frame::capture(&world, 0, Some(&graph)));
    Ok(GreedyEpisode { frames, metrics: world.episode_metrics(0) })
}
