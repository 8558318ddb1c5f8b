//! The off-policy baselines end to end: each learns Target with one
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
    s.train.chunk_len = s.train.rollout_len;
    s.train.env_steps = env_steps;
    s.train.eval_every = 0;
    s.train.eval_episodes = 100;
    s.train.checkpoint_every = 1000;
    let mut oc = OffPolicyConfig::authors(kind);
    oc.batch_size = oc.batch_size.min(128);
    s.offpolicy = Some(oc);
    s
}

/// Trains `kind` on one-agent Target for `steps` env-steps and asserts that its greedy
/// return (100 episodes) rises by more than `gain` over the fresh network's; then
/// `trainer eval` must read the run folder's checkpoint and report the same table.
fn learns_and_eval_reads_the_checkpoint(kind: AlgorithmKind, steps: u64, gain: f32) {
    let sp = spec(kind, 1, if kind.is_recurrent() { 1 } else { 8 }, steps);
    let env = sp.env.with_paper_reward();
    let before = OffPolicy::new(&sp).unwrap().evaluate_greedy(&env, 100, 1).unwrap();
    let out = tmp(&format!("learn-{}", kind.name()));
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
    let o = Command::new(env!("CARGO_BIN_EXE_trainer"))
        .args(["eval", "--checkpoint", out.to_str().unwrap(), "--episodes", "100", "--seed", "1", "--json"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!((v["reward"].as_f64().unwrap() - after.reward as f64).abs() < 1e-3, "{v} vs {after:?}");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn maddpg_matd3_qmix_vdn_rqmix_rvdn_learn_one_agent_target_and_eval_reads_their_checkpoints() {
    // The value-based pair gains some 35 (-39 -> -1 / -4); the Gumbel actor-critics,
    // slower learners here as in the paper, about 9 (-30 -> -21) at this budget.
    for (kind, steps, gain) in [
        (AlgorithmKind::Qmix, 40_000, 15.0),
        (AlgorithmKind::Vdn, 40_000, 15.0),
        (AlgorithmKind::Maddpg, 40_000, 5.0),
        (AlgorithmKind::Matd3, 40_000, 5.0),
        // One world, one update of 32 whole episodes per episode (the authors' recurrent setup).
        (AlgorithmKind::Rqmix, 20_000, 15.0),
        (AlgorithmKind::Rvdn, 20_000, 15.0),
    ] {
        learns_and_eval_reads_the_checkpoint(kind, steps, gain);
    }
}

#[test]
fn rmaddpg_and_rmatd3_learn_one_agent_target_and_eval_reads_their_checkpoints() {
    // GRU actor and critic over whole episodes, one world, slower learners than the
    // MLP pair: measured greedy -48.3 -> -19.7 (RMADDPG) and -20.4 (RMATD3) at 60k
    // env-steps, where 20k left them near -26 and -29.
    for kind in [AlgorithmKind::Rmaddpg, AlgorithmKind::Rmatd3] {
        learns_and_eval_reads_the_checkpoint(kind, 60_000, 20.0);
    }
}

#[test]
fn a_resumed_run_ends_bit_for_bit_where_an_uninterrupted_one_does() {
    // Two agents, shared and per-agent networks, buffers that wrap, MATD3's delayed
    // actor and Gumbel draws, QMIX's mixer, VDN's hard target copies, the recurrent
    // variants' episode buffer.
    for (kind, share) in [
        (AlgorithmKind::Matd3, false),
        (AlgorithmKind::Qmix, true),
        (AlgorithmKind::Vdn, false),
        (AlgorithmKind::Rmatd3, false),
        (AlgorithmKind::Rqmix, true),
    ] {
        let rec = kind.is_recurrent();
        let mut sp = spec(kind, 2, if rec { 2 } else { 4 }, 4 * if rec { 2 } else { 4 } * 25);
        sp.train.checkpoint_every = 1;
        let oc = sp.offpolicy.as_mut().unwrap();
        // Transitions, or episodes for the recurrent variants.
        oc.buffer_size = if rec { 5 } else { 250 };
        oc.batch_size = if rec { 2 } else { 16 };
        oc.share_policy = share;
        let (a, b) = (tmp(&format!("straight-{}", kind.name())), tmp(&format!("resumed-{}", kind.name())));
        train(&sp, &RunOptions { out: a.clone(), ..Default::default() }).unwrap();
        train(&sp, &RunOptions { out: b.clone(), max_iterations: Some(2), ..Default::default() }).unwrap();
        train(&sp, &RunOptions { out: b.clone(), resume: true, ..Default::default() }).unwrap();
        let f = |d: &std::path::Path| std::fs::read(trainer::offpolicy::ckpt::path_for(d, 4)).unwrap();
        assert!(f(&a) == f(&b), "{}: the final checkpoints differ", kind.name());
        // Each checkpoint holds the replay buffer: only the newest two are kept.
        let mut kept: Vec<String> = std::fs::read_dir(a.join("checkpoints"))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        kept.sort();
        assert_eq!(kept, ["iter-000003.offpolicy", "iter-000004.offpolicy"], "{}", kind.name());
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
        // The run's clock goes on across the resume.
        let times: Vec<f64> = trainer::plot::read_metrics(&b).unwrap().iter().map(|m| m.time_s).collect();
        assert!(times.windows(2).all(|w| w[0] <= w[1]), "{}: time_s restarted at the resume: {times:?}", kind.name());
        let _ = std::fs::remove_dir_all(&a);
        let _ = std::fs::remove_dir_all(&b);
    }
}

#[test]
fn the_recurrent_actor_critics_train_and_eval_reads_their_checkpoints() {
    // RMADDPG (one network per agent, as the authors' script) and RMATD3 on two agents:
    // GRU actors and critics over whole episodes, from the CLI (their learning: the test above).
    for model in ["rmaddpg", "rmatd3"] {
        let out = tmp(model);
        let o = out.to_str().unwrap();
        let t = Command::new(env!("CARGO_BIN_EXE_trainer"))
            .args(["train", "--model", model, "--agents", "2", "--obstacles", "1", "--env-steps", "1000"])
            .args(["--batch-size", "8", "--eval-episodes", "4", "--quiet", "--out", o])
            .output()
            .unwrap();
        assert!(t.status.success(), "{model}: {}", String::from_utf8_lossy(&t.stderr));
        let spec: RunSpec = serde_json::from_slice(&std::fs::read(out.join("spec.json")).unwrap()).unwrap();
        assert_eq!(spec.train.worlds, 1);
        assert_eq!(spec.offpolicy.as_ref().unwrap().share_policy, model == "rmatd3");
        let e = Command::new(env!("CARGO_BIN_EXE_trainer"))
            .args(["eval", "--checkpoint", o, "--episodes", "4", "--json"])
            .output()
            .unwrap();
        assert!(e.status.success(), "{model}: {}", String::from_utf8_lossy(&e.stderr));
        let v: serde_json::Value = serde_json::from_slice(&e.stdout).unwrap();
        assert!(v["reward"].as_f64().unwrap().is_finite());
        let _ = std::fs::remove_dir_all(&out);
    }
}
