//! Greedy evaluation: the paper's table columns over a number of episodes.

use crate::model::Model;
use crate::rollout::Collector;
use world_server::shield::ShieldConfig;
use world_server::{EnvConfig, MetricsSummary};

/// Offset between training and evaluation world seeds, so that evaluation
/// episodes are never training episodes.
pub const EVAL_SEED_OFFSET: u64 = 0x00E7_A100_0000;

/// Runs `episodes` greedy episodes (one per world, in parallel) and reports their means.
pub fn evaluate(
    model: &Model,
    env: &EnvConfig,
    episodes: usize,
    seed: u64,
    threads: usize,
) -> Result<MetricsSummary, String> {
    evaluate_shielded(model, env, episodes, seed, threads, None)
}

/// [`evaluate`], with every greedy action passed through the contact shield
/// (`world_server::shield`) when `shield` is given. The shield is Target's.
pub fn evaluate_shielded(
    model: &Model,
    env: &EnvConfig,
    episodes: usize,
    seed: u64,
    threads: usize,
    shield: Option<ShieldConfig>,
) -> Result<MetricsSummary, String> {
    evaluate_in_chunks(model, env, episodes, seed, threads, shield, EVAL_CHUNK)
}

/// Episodes played at once by [`evaluate`]: a rollout keeps every step of its
/// worlds, so memory grows with the worlds played together (about 5.5 MB per
/// world at 50 agents), and chunks bound it without changing an episode.
pub const EVAL_CHUNK: usize = 64;

/// [`evaluate_shielded`], playing the episodes `chunk` worlds at a time. Episode `k`
/// is world `k`'s first episode whatever the chunk, so the summary is the same.
fn evaluate_in_chunks(
    model: &Model,
    env: &EnvConfig,
    episodes: usize,
    seed: u64,
    threads: usize,
    shield: Option<ShieldConfig>,
    chunk: usize,
) -> Result<MetricsSummary, String> {
    if episodes == 0 {
        return Err("an evaluation needs at least one episode".into());
    }
    let _flush = policy::fpmode::FlushGuard::new();
    let chunk = chunk.max(1);
    let mut all = Vec::with_capacity(episodes);
    let mut first = 0;
    while first < episodes {
        let count = chunk.min(episodes - first);
        let mut col = Collector::over_worlds(env, seed.wrapping_add(EVAL_SEED_OFFSET), first, count, model)?;
        col.set_shield(shield)?;
        all.extend(col.collect(model, seed, env.episode_len, false, true, threads).episodes);
        first += count;
    }
    Ok(MetricsSummary::from_episodes(&all))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::ObsSource;
    use policy::ModelConfig;
    use world_server::Task;

    /// A fresh actor with its policy head scaled up, so that its greedy agents
    /// drive hard in their own directions and run into each other.
    fn sharp_model() -> Model {
        let cfg = ModelConfig::default();
        let mut m = Model::new(cfg, ObsSource::Graph, 5).unwrap();
        let r = policy::Actor::new(&m.cfg).layout().get("head.weight").unwrap().range();
        m.actor_params[r].iter_mut().for_each(|x| *x *= 100.0);
        m
    }

    #[test]
    fn the_shield_averts_contacts_of_a_reckless_policy() {
        let model = sharp_model();
        let env = EnvConfig::new(Task::Target, 10, 3);
        let bare = evaluate(&model, &env, 40, 1, 1).unwrap();
        let shielded = evaluate_shielded(&model, &env, 40, 1, 1, Some(ShieldConfig::default())).unwrap();
        assert!(bare.col > 5.0, "the reckless policy collides too little to test: {}", bare.col);
        // Measured: 3.2 against 5.05 (at full speed a one-step look-ahead cannot always
        // brake in time, and obstacles count near the goal only).
        assert!(shielded.col < 0.75 * bare.col, "shielded #col {} against {}", shielded.col, bare.col);
    }

    #[test]
    fn chunks_play_the_same_episodes() {
        let model = sharp_model();
        let env = EnvConfig::new(Task::Target, 4, 2);
        let whole = evaluate_in_chunks(&model, &env, 7, 3, 1, None, 7).unwrap();
        let chunked = evaluate_in_chunks(&model, &env, 7, 3, 2, None, 3).unwrap();
        assert_eq!(format!("{whole:?}"), format!("{chunked:?}"));
        let other = evaluate_in_chunks(&model, &env, 7, 4, 1, None, 7).unwrap();
        assert_ne!(format!("{whole:?}"), format!("{other:?}"), "the seed must change the episodes");
    }

    #[test]
    fn the_shield_is_refused_for_other_tasks_and_bad_settings() {
        let model = sharp_model();
        let cov = EnvConfig::new(Task::Coverage, 3, 3);
        let e = evaluate_shielded(&model, &cov, 2, 1, 1, Some(ShieldConfig::default())).unwrap_err();
        assert!(e.contains("target"), "{e}");
        let bad = ShieldConfig { goal_zone: -1.0, ..Default::default() };
        let e = evaluate_shielded(&model, &EnvConfig::new(Task::Target, 3, 3), 2, 1, 1, Some(bad)).unwrap_err();
        assert!(e.contains("goal_zone"), "{e}");
    }
}
