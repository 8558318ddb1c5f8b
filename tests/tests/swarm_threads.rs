//! The real world (`VecEnvSim`) and the real brain (`PolicyBrain`) as threads
//! over the iceoryx2 transport with `local` services: the swarm's actions and
//! rewards equal the in-process batched reference (the trainer's collector)
//! step for step, for every task, sampled and greedy, with the weights coming
//! from the trainer's weights service; no agent is handed anything beyond its
//! sensing radius.

use std::thread;
use std::time::Duration;

use agent_proc::PolicyBrain;
use e2e_tests::{assert_same_rollout, reference_rollout, sharp_params, StepRecord};
use shm_types::payload::TRANSITION_LAST_STEP;
use swarm::sim::VecEnvSim;
use swarm::{run_agent, run_world_server, AgentConfig, AgentExit, Local, TrainerLink, Transport, WorldConfig};
use world_server::shield::ShieldConfig;
use world_server::{EnvConfig, Task};

fn unique(tag: &str) -> String {
    use std::sync::atomic::{AtomicU32, Ordering};
    static N: AtomicU32 = AtomicU32::new(0);
    format!("e2e{}{tag}{}", std::process::id(), N.fetch_add(1, Ordering::Relaxed))
}

/// Generic over the transport: the same test runs over any implementation of the seam.
fn swarm_equals_reference<T: Transport + Default + 'static>(task: Task, greedy: bool, obstacles: (usize, usize)) {
    swarm_equals_reference_with::<T>(task, greedy, obstacles, 3, None);
}

/// [`swarm_equals_reference`] with `n` agents and, when given, the contact shield on
/// both sides (agents: `PolicyBrain::with_shield`; reference: the collector's).
fn swarm_equals_reference_with<T: Transport + Default + 'static>(
    task: Task,
    greedy: bool,
    obstacles: (usize, usize),
    n: usize,
    shield: Option<ShieldConfig>,
) {
    let (k, episodes, seed) = (4usize, 3u64, 11u64);
    let env_cfg = EnvConfig { obstacles_min: obstacles.0, obstacles_max: obstacles.1, ..EnvConfig::new(task, n, 3) };
    // Agents start from a different initialisation: the trainer's weights (sent
    // before every episode) must replace it.
    let (model, params) = sharp_params(seed + 100);
    let run = unique("eq");

    let (wrun, wcfg) = (run.clone(), env_cfg.clone());
    let world = thread::spawn(move || {
        let mut sim = VecEnvSim::new(&wcfg, seed, k).unwrap();
        let mut cfg = WorldConfig::new(&wrun, episodes);
        cfg.sync_weights = true;
        cfg.step_deadline = Duration::from_secs(10);
        cfg.weights_timeout = Duration::from_secs(30);
        run_world_server(&T::default(), &cfg, &mut sim)
    });
    let agents: Vec<_> = (0..n)
        .map(|i| {
            let r = run.clone();
            thread::spawn(move || {
                let mut cfg = AgentConfig::new(&r, i);
                cfg.message_deadline = Duration::from_secs(10);
                let mut brain = PolicyBrain::new(&agent_proc::Weights::Fresh, seed, greedy).unwrap();
                if let Some(s) = shield {
                    brain = brain.with_shield(s).unwrap();
                }
                run_agent(&T::default(), &cfg, &mut brain)
            })
        })
        .collect();

    let mut col = TrainerLink::connect(&T::default(), &run, Duration::from_secs(30)).unwrap();
    col.publish_weights(1, &params).unwrap();
    let mut got = Vec::new();
    let mut done = 0;
    while done < episodes {
        let mut last = None;
        let ok = col
            .recv_transition(Duration::from_secs(30), |h, rows| {
                assert_eq!(
                    h.weights_version, h.episode,
                    "episode {} ran with weights v{}",
                    h.episode, h.weights_version
                );
                assert!(rows.iter().all(|r| r.acted[..n].iter().all(|&a| a == 1)), "an agent did not act at {h:?}");
                got.push(StepRecord::from_transition(h, rows));
                if h.flags & TRANSITION_LAST_STEP != 0 {
                    last = Some(h.episode);
                }
            })
            .unwrap();
        assert!(ok, "no transition within 30 s");
        if let Some(e) = last {
            done = e;
            if e < episodes {
                col.publish_weights(e + 1, &params).unwrap();
            }
        }
    }
    let report = world.join().unwrap().unwrap();
    assert!(report.faults.is_empty(), "{:?}", report.faults);
    // The goal round, one per layer and, with the shield, the announcement round.
    assert_eq!(report.rounds_us.len(), model.gnn_layers + 1 + usize::from(shield.is_some()));
    let mut beacon_rounds = 0;
    for a in agents {
        let r = a.join().unwrap().unwrap();
        assert_eq!((r.exit, r.missing_messages, r.weights_version), (Some(AgentExit::Shutdown), 0, episodes));
        assert!(r.max_sensed_distance < env_cfg.sensing_radius, "handed something {} away", r.max_sensed_distance);
        if task == Task::Target {
            // The goal round runs at most on each episode's first step: later steps
            // take the neighbours' goals from the beacons of their earlier messages.
            assert!(r.beacon_rounds <= episodes, "goal round on {} of {} steps", r.beacon_rounds, r.steps);
        }
        beacon_rounds += r.beacon_rounds;
    }
    assert!(beacon_rounds > 0, "no agent ever ran the goal round");
    let want = reference_rollout(&env_cfg, seed, k, episodes, &model, &params, greedy, shield);
    assert_same_rollout(&got, &want);
    if shield.is_some() {
        // The shield acted: without it the reference takes other actions.
        let bare = reference_rollout(&env_cfg, seed, k, episodes, &model, &params, greedy, None);
        let changed: usize =
            want.iter().zip(&bare).map(|(a, b)| a.actions.iter().zip(&b.actions).filter(|(x, y)| x != y).count()).sum();
        assert!(changed > 0, "the shield changed no action: the test does not exercise it");
    }
    // The episode metrics are the worlds' means.
    let mean: f32 = (0..k)
        .map(|w| want[(episodes as usize) * 25 - 25..].iter().map(|s| s.rewards[w * n]).sum::<f32>())
        .sum::<f32>()
        / k as f32;
    let last = report.episodes.last().unwrap();
    assert!((last.reward - mean).abs() < 1e-3 * mean.abs().max(1.0), "{} vs {mean}", last.reward);
}

#[test]
fn target_sampled_actions_equal_the_batched_reference() {
    swarm_equals_reference::<Local>(Task::Target, false, (3, 3));
}

#[test]
fn target_with_varying_obstacles_equals_the_batched_reference() {
    swarm_equals_reference::<Local>(Task::Target, false, (0, 5));
}

#[test]
fn greedy_actions_equal_the_batched_reference() {
    swarm_equals_reference::<Local>(Task::Target, true, (3, 3));
}

#[test]
fn shielded_greedy_actions_equal_the_batched_reference() {
    // Eight agents, so that the shield has contacts to avert.
    swarm_equals_reference_with::<Local>(Task::Target, true, (3, 3), 8, Some(ShieldConfig::default()));
}

#[test]
fn coverage_equals_the_batched_reference() {
    swarm_equals_reference::<Local>(Task::Coverage, false, (3, 3));
}

#[test]
fn formation_equals_the_batched_reference() {
    swarm_equals_reference::<Local>(Task::Formation, false, (3, 3));
}

#[test]
fn line_equals_the_batched_reference() {
    swarm_equals_reference::<Local>(Task::Line, false, (3, 3));
}
