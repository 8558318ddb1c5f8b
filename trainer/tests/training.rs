//! Training behaviour on tiny configurations: the loss falls, the policy
//! beats random, and a resumed run continues bit for bit.

use std::path::PathBuf;
use trainer::config::TrainConfig;
use trainer::eval::evaluate;
use trainer::model::{Model, ObsSource};
use trainer::run::{train, RunOptions, RunSpec};
use world_server::EnvConfig;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("informarl-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// One agent, no obstacles: the easiest world there is.
fn easy_spec(iters: u64) -> RunSpec {
    let env = EnvConfig { agents: 1, obstacles_min: 0, obstacles_max: 0, ..EnvConfig::default() };
    let train = TrainConfig {
        worlds: 32,
        env_steps: iters * 32 * 25,
        ppo_epochs: 4,
        num_mini_batch: 4,
        lr_actor: 2e-3,
        lr_critic: 2e-3,
        checkpoint_every: 5,
        eval_every: 0,
        ..TrainConfig::default()
    };
    RunSpec {
        env,
        algorithm: Default::default(),
        model: policy::ModelConfig::default(),
        source: ObsSource::Graph,
        train,
        offpolicy: None,
    }
}

/// One rollout of `spec`'s worlds by a fresh model of weight seed `weights`
/// (the data of the single-update tests), and that fresh model's maker.
fn one_rollout(spec: &RunSpec, weights: u64) -> (impl Fn() -> Model + '_, trainer::rollout::Rollout) {
    let fresh = move || Model::new(spec.model.clone(), spec.source, weights).unwrap();
    let cfg = &spec.train;
    let mut col = trainer::rollout::Collector::new(&spec.env, cfg.seed, cfg.worlds, &fresh()).unwrap();
    let ro = col.collect(&fresh(), cfg.seed, cfg.rollout_len, false, false, 1);
    (fresh, ro)
}

#[test]
fn a_tiny_run_lowers_the_value_loss_and_beats_random() {
    let spec = easy_spec(40);
    let out = tmp("learn");
    let opts = RunOptions { out: out.clone(), ..Default::default() };
    let done = train(&spec, &opts).expect("training runs");
    let lines = trainer::plot::read_metrics(&out).unwrap();
    assert_eq!(lines.len(), 40);
    let early: f32 = lines[..5].iter().map(|l| l.stats.mappo().unwrap().value_loss).sum::<f32>() / 5.0;
    let late: f32 = lines[35..].iter().map(|l| l.stats.mappo().unwrap().value_loss).sum::<f32>() / 5.0;
    assert!(late < early, "value loss did not fall: {early} -> {late}");

    let random = Model::new(spec.model.clone(), spec.source, 99).unwrap();
    let r0 = evaluate(&random, &spec.env, 64, 5, 2).unwrap();
    let r1 = evaluate(&done.algorithm.model().unwrap(), &spec.env, 64, 5, 2).unwrap();
    // The untrained policy barely moves; the trained one closes distance to its goal.
    assert!(r1.reward > r0.reward + 5.0, "trained {:?} vs untrained {:?}", r1, r0);
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn resume_continues_bit_for_bit() {
    check_resume(easy_spec(6), "plain");
}

#[test]
fn a_run_that_mixes_agent_counts_resumes_bit_for_bit_and_trains_each_count_in_turn() {
    let mut spec = easy_spec(6);
    spec.train.agent_mix = vec![2, 1, 3];
    spec.train.reward_per_agent = true;
    check_resume(spec.clone(), "mix");
    let out = tmp("mix-counts");
    train(&spec, &RunOptions { out: out.clone(), ..Default::default() }).unwrap();
    let agents: Vec<usize> = trainer::plot::read_metrics(&out).unwrap().iter().map(|l| l.agents).collect();
    assert_eq!(agents, vec![2, 1, 3, 2, 1, 3]);
    // The per-agent reward scales the training signal only: the logged team reward is the world's.
    let plain = tmp("mix-plain");
    let mut spec_plain = spec.clone();
    spec_plain.train.reward_per_agent = false;
    train(&spec_plain, &RunOptions { out: plain.clone(), max_iterations: Some(1), ..Default::default() }).unwrap();
    let (x, y) = (&trainer::plot::read_metrics(&out).unwrap()[0], &trainer::plot::read_metrics(&plain).unwrap()[0]);
    assert_eq!(x.train_reward, y.train_reward);
    assert_ne!(x.stats.mappo().unwrap().value_loss, y.stats.mappo().unwrap().value_loss);
    let _ = std::fs::remove_dir_all(&out);
    let _ = std::fs::remove_dir_all(&plain);
}

#[test]
fn a_run_with_the_linear_lr_decay_resumes_bit_for_bit() {
    let mut spec = easy_spec(6);
    spec.train.lr_decay = true;
    check_resume(spec, "lr-decay");
}

#[test]
fn the_linear_lr_decay_scales_each_update_by_what_is_left_of_the_budget() {
    // One epoch of one minibatch is one Adam step, which from fresh moments moves
    // every weight by lr * g / (|g| + eps): at half the budget, half the move;
    // at its end, none.
    use trainer::ppo::Learner;
    let mut spec = easy_spec(10);
    spec.env.agents = 2;
    spec.train.num_mini_batch = 1;
    spec.train.ppo_epochs = 1;
    let plain = spec.train.clone();
    let decay = TrainConfig { lr_decay: true, ..plain.clone() };
    assert_eq!((decay.lr_factor(0), decay.lr_factor(5), decay.lr_factor(10)), (1.0, 0.5, 0.0));
    assert_eq!(plain.lr_factor(5), 1.0);
    let (fresh, ro) = one_rollout(&spec, 2);
    let moved = |cfg: &TrainConfig, iteration: u64| {
        let mut model = fresh();
        let before = model.actor_params.clone();
        Learner::new(&model, cfg).update(&mut model, &mut ro.clone(), cfg, iteration).unwrap();
        model.actor_params.iter().zip(&before).map(|(a, b)| a - b).collect::<Vec<f32>>()
    };
    let (full, half, none) = (moved(&plain, 5), moved(&decay, 5), moved(&decay, 10));
    let largest = full.iter().fold(0.0f32, |m, d| m.max(d.abs()));
    assert!(largest > 1e-4, "the plain update must move the weights ({largest})");
    let off = full.iter().zip(&half).map(|(f, h)| (0.5 * f - h).abs()).fold(0.0f32, f32::max);
    assert!(off < 1e-3 * largest, "half the budget left: the move is not half ({off:.2e} of {largest:.2e})");
    assert!(none.iter().all(|&d| d == 0.0), "at the end of the budget the update must not move the weights");
    assert_eq!(moved(&plain, 0), moved(&decay, 0), "the first iteration updates at the full rate");
}

#[test]
fn own_penalties_give_each_agent_the_advantage_of_its_own_collisions() {
    // Five agents, three obstacles and a margin: contacts and near misses in most worlds.
    use trainer::ppo::Learner;
    let mut spec = easy_spec(4);
    spec.env = EnvConfig {
        collision_margin: 0.04,
        collision_penalty: Some(10.0),
        ..EnvConfig::new(world_server::Task::Target, 5, 3)
    };
    let (_, shared) = one_rollout(&spec, 3);
    spec.env.penalties_own = true;
    let (fresh, mut own) = one_rollout(&spec, 3);
    let (k, t, n) = (own.worlds, own.t, own.n);
    assert!(shared.own_rewards.is_empty() && own.own_rewards.len() == k * t * n);
    // The same episodes (rewards do not choose actions): the shared team reward is the
    // goal terms plus every agent's own penalty.
    assert_eq!(shared.actions, own.actions);
    let mut penalised = 0;
    for e in 0..k * t {
        let p: f32 = own.own_rewards[e * n..(e + 1) * n].iter().sum();
        penalised += own.own_rewards[e * n..(e + 1) * n].iter().filter(|&&x| x < 0.0).count();
        assert!((shared.rewards[e] - (own.rewards[e] + p)).abs() < 1e-3, "sample {e}");
    }
    assert!(penalised > 50, "the test needs collisions ({penalised})");
    // Each agent's own advantage is the lambda-return of its own penalties (no baseline).
    let cfg = &spec.train;
    Learner::new(&fresh(), cfg).compute_gae(&mut own, cfg);
    assert_eq!(own.adv_own.len(), k * t * n);
    let mut differ = 0;
    for w in 0..k {
        for i in 0..n {
            let mut next = 0.0f32;
            for s in (0..t).rev() {
                let e = w * t + s;
                if own.ends[e] {
                    next = 0.0;
                }
                let want = own.own_rewards[e * n + i] + cfg.gamma * cfg.gae_lambda * next;
                let got = own.adv_own[e * n + i];
                assert!(
                    (got - want).abs() <= 1e-4 * want.abs().max(1.0),
                    "world {w} agent {i} step {s}: {got} vs {want}"
                );
                next = got;
                differ += usize::from(i > 0 && got != own.adv_own[e * n]);
            }
        }
    }
    assert!(differ > 0, "agents that collide differently must get different advantages");
    // With the option off, nothing apart.
    let mut plain = shared.clone();
    Learner::new(&fresh(), cfg).compute_gae(&mut plain, cfg);
    assert!(plain.adv_own.is_empty());
}

fn check_resume(spec: RunSpec, name: &str) {
    let a = tmp(&format!("resume-a-{name}"));
    let b = tmp(&format!("resume-b-{name}"));
    let mut spec_b = spec.clone();
    spec_b.train.checkpoint_every = 3;
    let mut spec_a = spec.clone();
    spec_a.train.checkpoint_every = 3;
    train(&spec_a, &RunOptions { out: a.clone(), ..Default::default() }).unwrap();
    // Run B stops after 3 iterations (as if killed right after its checkpoint), then resumes.
    train(&spec_b, &RunOptions { out: b.clone(), max_iterations: Some(3), ..Default::default() }).unwrap();
    train(&spec_b, &RunOptions { out: b.clone(), resume: true, ..Default::default() }).unwrap();
    let sa = trainer::ckpt::load(&trainer::ckpt::path_for(&a, 6)).unwrap();
    let sb = trainer::ckpt::load(&trainer::ckpt::path_for(&b, 6)).unwrap();
    // (assert! rather than assert_eq!: a failure should not print 40,000 numbers.)
    assert!(sa.actor == sb.actor, "actor weights differ after resume");
    assert!(sa.critic == sb.critic, "critic weights differ after resume");
    assert!(sa.actor_adam == sb.actor_adam && sa.critic_adam == sb.critic_adam, "Adam state differs after resume");
    assert_eq!(sa.value_norm, sb.value_norm);
    assert_eq!((sa.iteration, sa.env_steps), (sb.iteration, sb.env_steps));
    let la = trainer::plot::read_metrics(&a).unwrap();
    let lb = trainer::plot::read_metrics(&b).unwrap();
    assert_eq!(la.len(), 6);
    assert_eq!(lb.len(), 6);
    for (x, y) in la.iter().zip(&lb) {
        assert_eq!(x.train_reward, y.train_reward);
        assert_eq!(x.stats.mappo().unwrap().policy_loss, y.stats.mappo().unwrap().policy_loss);
    }
    let _ = std::fs::remove_dir_all(&a);
    let _ = std::fs::remove_dir_all(&b);
}

#[test]
fn thread_count_does_not_change_the_result() {
    // 20-chunk minibatches are halved across the two gradient shards; 10-chunk ones stay
    // whole, the actor's and the critic's updates pipelined on two threads: both paths
    // must not depend on threads.
    for (mb, name) in [(4usize, "halved"), (8, "whole")] {
        let mut s1 = easy_spec(2);
        s1.train.threads = 1;
        s1.train.num_mini_batch = mb;
        let mut s2 = s1.clone();
        s2.train.threads = 2;
        let (a, b) = (tmp(&format!("thr-1-{name}")), tmp(&format!("thr-2-{name}")));
        let opts = |out: &PathBuf| RunOptions { out: out.clone(), ..Default::default() };
        let (d1, d2) = (train(&s1, &opts(&a)).unwrap(), train(&s2, &opts(&b)).unwrap());
        let (m1, m2) = (d1.algorithm.model().unwrap(), d2.algorithm.model().unwrap());
        assert!(m1.actor_params == m2.actor_params, "{name}: actor differs between 1 and 2 threads");
        assert!(m1.critic_params == m2.critic_params, "{name}: critic differs between 1 and 2 threads");
        let _ = std::fs::remove_dir_all(&a);
        let _ = std::fs::remove_dir_all(&b);
    }
}

#[test]
fn a_corrupt_checkpoint_is_refused_and_skipped() {
    let spec = easy_spec(2);
    let out = tmp("corrupt");
    let mut s = spec.clone();
    s.train.checkpoint_every = 1;
    train(&s, &RunOptions { out: out.clone(), ..Default::default() }).unwrap();
    let p2 = trainer::ckpt::path_for(&out, 2);
    let mut bytes = std::fs::read(&p2).unwrap();
    let k = bytes.len() - 10;
    bytes[k] ^= 0xFF;
    std::fs::write(&p2, &bytes).unwrap();
    let err = trainer::ckpt::load(&p2).err().expect("corrupt file must be refused");
    assert!(err.contains("checksum"), "{err}");
    // The run folder resolves to the newest checkpoint that loads.
    assert_eq!(trainer::ckpt::resolve(&out).unwrap(), trainer::ckpt::path_for(&out, 1));
    std::fs::write(&p2, &bytes[..100]).unwrap();
    assert!(trainer::ckpt::load(&p2).is_err());
    // With every checkpoint broken, --resume refuses instead of starting over
    // on top of the run (which would truncate its metrics).
    let p1 = trainer::ckpt::path_for(&out, 1);
    std::fs::write(&p1, b"not a checkpoint").unwrap();
    let metrics = std::fs::read_to_string(out.join("metrics.jsonl")).unwrap();
    assert_eq!(metrics.lines().count(), 2);
    let resumed = train(&s, &RunOptions { out: out.clone(), resume: true, ..Default::default() });
    let err = resumed.err().expect("resume over broken checkpoints must be refused").to_string();
    assert!(err.contains("none of its 2 checkpoint files loads"), "{err}");
    assert_eq!(std::fs::read_to_string(out.join("metrics.jsonl")).unwrap(), metrics, "metrics were touched");
    assert!(trainer::ckpt::resolve(&out).is_err());
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn a_nan_stops_the_update_naming_the_term() {
    use trainer::ppo::Learner;
    use trainer::rollout::Collector;
    let spec = easy_spec(1);
    let cfg = &spec.train;
    let mut model = Model::new(spec.model.clone(), spec.source, 1).unwrap();
    let mut col = Collector::new(&spec.env, cfg.seed, cfg.worlds, &model).unwrap();
    let mut ro = col.collect(&model, cfg.seed, cfg.rollout_len, false, false, 1);
    // A poisoned critic output: the value loss must be reported, by name.
    let mut learner = Learner::new(&model, cfg);
    let k = model.critic_params.len() - 1;
    model.critic_params[k] = f32::NAN;
    let err = learner.update(&mut model, &mut ro, cfg, 0).err().expect("NaN must stop the update").to_string();
    assert!(err.contains("advantages") || err.contains("value loss"), "{err}");
    // A poisoned actor: the policy loss is named.
    let mut model = Model::new(spec.model.clone(), spec.source, 1).unwrap();
    let mut ro = col.collect(&model, cfg.seed, cfg.rollout_len, false, false, 1);
    let mut learner = Learner::new(&model, cfg);
    let k = model.actor_params.len() - 1;
    model.actor_params[k] = f32::NAN;
    let err = learner.update(&mut model, &mut ro, cfg, 0).err().expect("NaN must stop the update").to_string();
    assert!(err.contains("policy loss"), "{err}");
}

#[test]
fn a_shards_gradient_in_pieces_is_the_one_pass_gradient() {
    // The whole rollout as one minibatch (80 chunks, halved into two 40-chunk shards),
    // with the graph: pieces of 16 (the default), 5 (uneven) and 1 chunk must give the
    // same update as one pass per shard, up to rounding.
    use trainer::ppo::Learner;
    let mut spec = easy_spec(1);
    spec.env.agents = 2;
    spec.env.obstacles_max = 2;
    spec.train.num_mini_batch = 1;
    spec.train.ppo_epochs = 2;
    let cfg = spec.train.clone();
    let (fresh, ro) = one_rollout(&spec, 2);
    assert_eq!(cfg.chunks(), 80, "the test needs a minibatch that is halved");
    let run = |piece: usize| {
        let mut model = fresh();
        let mut learner = Learner::new(&model, &cfg);
        learner.piece_chunks = piece;
        let st = learner.update(&mut model, &mut ro.clone(), &cfg, 0).unwrap();
        (model, st)
    };
    let (whole, sw) = run(usize::MAX);
    for piece in [16, 5, 1] {
        let (m, st) = run(piece);
        let close = |a: &[f32], b: &[f32]| {
            a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max)
                / a.iter().map(|x| x.abs()).fold(1e-3f32, f32::max)
        };
        let (da, dc) = (close(&whole.actor_params, &m.actor_params), close(&whole.critic_params, &m.critic_params));
        assert!(da < 1e-4 && dc < 1e-4, "pieces of {piece}: parameters differ by {da:.2e} (actor), {dc:.2e} (critic)");
        for (name, a, b) in [
            ("policy loss", sw.policy_loss, st.policy_loss),
            ("value loss", sw.value_loss, st.value_loss),
            ("entropy", sw.entropy, st.entropy),
            ("actor grad norm", sw.actor_grad_norm, st.actor_grad_norm),
            ("critic grad norm", sw.critic_grad_norm, st.critic_grad_norm),
        ] {
            assert!((a - b).abs() <= 1e-4 * a.abs().max(1e-2), "pieces of {piece}: {name} {a} vs {b}");
        }
        // Different pieces are not the same code path by accident: 1-chunk pieces change the rounding.
        if piece == 1 {
            assert!(whole.actor_params != m.actor_params || whole.critic_params != m.critic_params);
        }
    }
}

#[test]
fn the_pipelined_update_names_the_same_nan_as_the_one_thread_loop() {
    // 10-chunk minibatches with two threads: actor and critic run as separate pipelines;
    // the error must be the one the one-thread loop reports (policy loss before value loss).
    use trainer::ppo::Learner;
    use trainer::rollout::Collector;
    let mut spec = easy_spec(1);
    spec.train.num_mini_batch = 8;
    let cfg = spec.train.clone();
    let fresh = || Model::new(spec.model.clone(), spec.source, 1).unwrap();
    let mut col = Collector::new(&spec.env, cfg.seed, cfg.worlds, &fresh()).unwrap();
    let ro = col.collect(&fresh(), cfg.seed, cfg.rollout_len, false, false, 1);
    for (poison_actor, poison_critic, expect) in
        [(true, false, "policy loss"), (false, true, "value loss"), (true, true, "policy loss")]
    {
        let mut errs = vec![];
        // Two threads many times: which pipeline meets its NaN first is up to the scheduler.
        for threads in std::iter::once(1).chain(std::iter::repeat_n(2, 20)) {
            let mut cfg = cfg.clone();
            cfg.threads = threads;
            let mut model = fresh();
            if poison_actor {
                let k = model.actor_params.len() - 1;
                model.actor_params[k] = f32::NAN;
            }
            if poison_critic {
                let k = model.critic_params.len() - 1;
                model.critic_params[k] = f32::NAN;
            }
            let mut learner = Learner::new(&model, &cfg);
            let mut ro = ro.clone();
            errs.push(
                learner.update(&mut model, &mut ro, &cfg, 0).err().expect("NaN must stop the update").to_string(),
            );
        }
        assert!(errs[0].contains(expect), "{}", errs[0]);
        for e in &errs[1..] {
            assert_eq!(&errs[0], e, "threads 1 and 2 name different terms");
        }
    }
}

#[test]
fn init_from_starts_a_new_run_from_another_runs_weights() {
    // Run A: 2 iterations with 1 agent.
    let spec = easy_spec(2);
    let a = tmp("init-a");
    let opts = |out: &PathBuf, init_from: Option<PathBuf>, max_iterations| RunOptions {
        out: out.clone(),
        max_iterations,
        init_from,
        ..Default::default()
    };
    let done_a = train(&spec, &opts(&a, None, None)).unwrap();
    // Run B: 2 agents (the network does not depend on N), started from A's folder,
    // zero iterations of its own: its model is A's, not a fresh initialisation.
    let mut spec_b = spec.clone();
    spec_b.env.agents = 2;
    let b = tmp("init-b");
    let done_b = train(&spec_b, &opts(&b, Some(a.clone()), Some(0))).unwrap();
    assert!(
        done_b.algorithm.model().unwrap().actor_params == done_a.algorithm.model().unwrap().actor_params,
        "actor not taken from run A"
    );
    assert!(
        done_b.algorithm.model().unwrap().critic_params == done_a.algorithm.model().unwrap().critic_params,
        "critic not taken from run A"
    );
    let fresh = Model::new(spec.model.clone(), spec.source, spec.train.seed).unwrap();
    assert!(fresh.actor_params != done_a.algorithm.model().unwrap().actor_params);
    // Another network, or nothing to start from: refused, naming the option.
    let mut spec_c = spec.clone();
    spec_c.model.gnn_hidden = 8;
    let c = tmp("init-c");
    let err = train(&spec_c, &opts(&c, Some(a.clone()), Some(0))).err().unwrap().to_string();
    assert!(err.contains("--init-from") && err.contains("another network"), "{err}");
    let err = train(&spec, &opts(&c, Some(a.join("nothing-here")), Some(0))).err().unwrap().to_string();
    assert!(err.contains("--init-from"), "{err}");
    for d in [a, b, c] {
        let _ = std::fs::remove_dir_all(&d);
    }
}

/// Five agents packed in half-size spawn boxes: agents near their goals meet others.
fn crowded_spec(iters: u64) -> RunSpec {
    let mut spec = easy_spec(iters);
    spec.env.agents = 5;
    spec.env.obstacles_max = 3;
    spec.env.spawn_scale = 0.5;
    spec.train.distill_shield = 1.0;
    spec
}

#[test]
fn shield_distillation_targets_are_the_shields_changes_near_goals() {
    use trainer::loss::NO_TARGET;
    let spec = crowded_spec(1);
    let model = Model::new(spec.model.clone(), spec.source, 3).unwrap();
    let cfg = &spec.train;
    let zone = world_server::shield::ShieldConfig::default().goal_zone;
    let mut col = trainer::rollout::Collector::new(&spec.env, cfg.seed, cfg.worlds, &model).unwrap();
    col.set_distill(trainer::rollout::distill_shield(cfg.distill_shield)).unwrap();
    // Greedy: the action taken is the policy's argmax, which a target must differ from.
    let ro = col.collect(&model, cfg.seed, cfg.rollout_len, false, true, 1);
    assert_eq!(ro.targets.len(), ro.actions.len());
    let od = ro.obs_dim;
    let mut count = 0;
    for (e, &a) in ro.targets.iter().enumerate() {
        if a == NO_TARGET {
            continue;
        }
        count += 1;
        assert!((a as usize) < shm_types::NUM_ACTIONS && a != ro.actions[e], "sample {e}: target {a}");
        // The local observation ends with the goal relative to the agent.
        let g = &ro.obs[e * od + 4..e * od + 6];
        assert!(g[0].hypot(g[1]) < zone, "sample {e}: a target {} from the goal", g[0].hypot(g[1]));
    }
    assert!(count > 0, "no target in {} agent-steps", ro.targets.len());
    // Off: no targets; another task: refused.
    let mut plain = trainer::rollout::Collector::new(&spec.env, cfg.seed, cfg.worlds, &model).unwrap();
    assert!(plain.collect(&model, cfg.seed, cfg.rollout_len, false, true, 1).targets.is_empty());
    let cov = EnvConfig { task: world_server::Task::Coverage, ..spec.env.clone() };
    let mut c = trainer::rollout::Collector::new(&cov, cfg.seed, cfg.worlds, &model).unwrap();
    assert!(c.set_distill(trainer::rollout::distill_shield(1.0)).unwrap_err().contains("target"));
}

#[test]
fn a_run_with_shield_distillation_trains_on_its_targets_and_resumes_bit_for_bit() {
    let spec = crowded_spec(6);
    check_resume(spec.clone(), "distill");
    let out = tmp("distill-loss");
    train(&spec, &RunOptions { out: out.clone(), max_iterations: Some(2), ..Default::default() }).unwrap();
    let st = *trainer::plot::read_metrics(&out).unwrap()[0].stats.mappo().unwrap();
    assert!(st.distill_frac > 0.0 && st.distill_loss > 0.0, "{st:?}");
    let _ = std::fs::remove_dir_all(&out);
}
