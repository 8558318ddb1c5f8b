//! The off-policy baselines end to end: each MLP variant learns Target with one
//! agent and no obstacles (its greedy return rises well above the fresh
//! network's), its checkpoint is read by `trainer eval`, and a run stopped and
//! resumed from a checkpoint ends bit-for-bit where an uninterrupted one does.

use std::process::Command;
use trainer::algo::AlgorithmKind;
use trainer::config::Preset;
use trainer::offpolicy::{OffPolicy, OffPolicyConfig};
use trainer::recipe::{self, Method};
use trainer::run::{train, RunOptions, RunSpec};
use world_server::{ObsMode, Task};

fn tmp(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("informarl-offpolicy-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// N agents, no obstacles, `worlds` worlds, the authors' settings of `kind` but a
/// minibatch of at most 128 (MADDPG's 1000 costs seconds per iteration here).
fn spec(kind: AlgorithmKind, agents: usize, worlds: usize, env_steps: u64) -> RunSpec {
    let mut s = recipe::spec(Task::Target, agents, Method::Rmappo(ObsMode::Global), Preset::Paper, 1).unwrap();
    s.env.obstacles_min = 0;
    s.env.obstacles_max = 0;
    s.algorithm = kind;
    s.train.worlds = worlds;
    s.train.num_mini_batch = 1;
    s.train.env_steps = env_steps;
    s.train.eval_every = 0;
    s.train.eval_episodes = 100;
    s.train.checkpoint_every = 1000;
    let mut oc = OffPolicyConfig::authors(kind);
    oc.batch_size = oc.batch_size.min(128);
    s.offpolicy = Some(oc);
    s
}

#[test]
fn each_mlp_baseline_learns_one_agent_target_and_eval_reads_its_checkpoint() {
    // The value-based pair gains some 35 (-39 -> -1 / -4); the Gumbel actor-critics,
    // slower learners here as in the paper, about 9 (-30 -> -21) at this budget.
    for (kind, steps, gain) in [
        (AlgorithmKind::Qmix, 40_000, 15.0),
        (AlgorithmKind::Vdn, 40_000, 15.0),
        (AlgorithmKind::Maddpg, 40_000, 5.0),
        (AlgorithmKind::Matd3, 40_000, 5.0),
    ] {
        let sp = spec(kind, 1, 8, steps);
        let env = sp.env.with_paper_reward();
        let before = OffPolicy::new(&sp).unwrap().evaluate_greedy(&env, 100, 1).unwrap();
        let out = tmp(kind.name());
        let done = train(&sp, &RunOptions { out: out.clone(), ..Default::default() }).unwrap();
        let after = done.algorithm.evaluate(&env, 100, 1, 1).unwrap();
        eprintln!(
            "{}: greedy reward {:.1} -> {:.1}, S {} -> {}",
            kind.name(),
            before.reward,
            after.reward,
            before.s,
            after.s
        );
        assert!(after.reward > before.reward + gain, "{}: {:.1} -> {:.1}", kind.name(), before.reward, after.reward);
        // `trainer eval` reads the run folder's checkpoint and reports the same greedy table.
        let o = Command::new(env!("CARGO_BIN_EXE_trainer"))
            .args(["eval", "--checkpoint", out.to_str().unwrap(), "--episodes", "100", "--seed", "1", "--json"])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert!((v["reward"].as_f64().unwrap() - after.reward as f64).abs() < 1e-3, "{v} vs {after:?}");
        let _ = std::fs::remove_dir_all(&out);
    }
}

#[test]
fn a_resumed_run_ends_bit_for_bit_where_an_uninterrupted_one_does() {
    // Two agents, shared and per-agent networks, buffers that wrap, MATD3's delayed
    // actor and Gumbel draws, QMIX's mixer, VDN's hard target copies.
    for (kind, share) in [(AlgorithmKind::Matd3, false), (AlgorithmKind::Qmix, true), (AlgorithmKind::Vdn, false)] {
        let mut sp = spec(kind, 2, 4, 4 * 4 * 25);
        sp.train.checkpoint_every = 2;
        let oc = sp.offpolicy.as_mut().unwrap();
        oc.buffer_size = 250;
        oc.batch_size = 16;
        oc.share_policy = share;
        let (a, b) = (tmp(&format!("straight-{}", kind.name())), tmp(&format!("resumed-{}", kind.name())));
        train(&sp, &RunOptions { out: a.clone(), ..Default::default() }).unwrap();
        train(&sp, &RunOptions { out: b.clone(), max_iterations: Some(2), ..Default::default() }).unwrap();
        train(&sp, &RunOptions { out: b.clone(), resume: true, ..Default::default() }).unwrap();
        let f = |d: &std::path::Path| std::fs::read(trainer::offpolicy::ckpt::path_for(d, 4)).unwrap();
        assert!(f(&a) == f(&b), "{}: the final checkpoints differ", kind.name());
        let strip = |d: &std::path::Path| -> Vec<String> {
            trainer::plot::read_metrics(d)
                .unwrap()
                .iter()
                .map(|m| {
                    format!(
                        "{} {} {:?} {}",
                        m.iteration,
                        m.train_reward,
                        serde_json::to_string(&m.stats).unwrap(),
                        m.train_col
                    )
                })
                .collect()
        };
        assert_eq!(strip(&a), strip(&b), "{}", kind.name());
        let _ = std::fs::remove_dir_all(&a);
        let _ = std::fs::remove_dir_all(&b);
    }
}

#[test]
fn the_recurrent_variants_say_they_are_not_there_yet() {
    let o = Command::new(env!("CARGO_BIN_EXE_trainer"))
        .args(["train", "--model", "rqmix", "--env-steps", "3200", "--out", tmp("rqmix").to_str().unwrap(), "--quiet"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("not implemented yet"));
}
