//! The real binaries: `swarm serve` and N `agent-proc` processes over
//! `ipc` services. Same seed and checkpoint: the swarm's actions and rewards
//! equal the in-process batched reference step for step. kill -9 of an agent
//! mid-episode: the world notices, acts no-op for it, and a restarted process
//! rejoins. Nothing is left in /dev/shm.

use std::process::{Child, Command, Output, Stdio};
use std::thread::sleep;
use std::time::{Duration, Instant};

use e2e_tests::{assert_same_rollout, bin, reference_rollout, sharp_params, shm_files, StepRecord};
use policy::checkpoint::{save, Checkpoint};
use shm_types::payload::TRANSITION_LAST_STEP;
use swarm::{Ipc, TrainerLink};
use world_server::{EnvConfig, Task};

fn run_name(tag: &str) -> String {
    format!("e2e{}{tag}", std::process::id())
}

fn world(run: &str, extra: &[&str]) -> Child {
    Command::new(bin("swarm"))
        .args(["serve", "--run", run, "--task", "target", "--json"])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("starting world-server")
}

fn agent(run: &str, i: usize, extra: &[&str]) -> Child {
    Command::new(bin("agent-proc"))
        .args(["--run", run, "--agent", &i.to_string()])
        .args(extra)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("starting agent-proc")
}

fn wait_with_deadline(mut c: Child, d: Duration) -> Output {
    let t = Instant::now();
    while c.try_wait().unwrap().is_none() {
        if t.elapsed() > d {
            let _ = c.kill();
            panic!("process {} still running after {d:?}: {:?}", c.id(), c.wait_with_output());
        }
        sleep(Duration::from_millis(20));
    }
    c.wait_with_output().unwrap()
}

fn cleanup(run: &str) {
    let out = Command::new(bin("agent-proc")).args(["cleanup", "--run", run]).output().unwrap();
    assert!(out.status.success(), "cleanup: {}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(shm_files(run), 0, "shared-memory files of run {run} left behind");
}

#[test]
fn processes_with_a_checkpoint_equal_the_batched_reference() {
    let (n, k, episodes, seed) = (3usize, 4usize, 2u64, 23u64);
    let run = run_name("ck");
    // A trainer-like run folder: the newest checkpoints/*.safetensors is used.
    let dir = std::env::temp_dir().join(format!("e2e-ckpt-{}", std::process::id()));
    std::fs::create_dir_all(dir.join("checkpoints")).unwrap();
    let (model, params) = sharp_params(5);
    let (_, critic) = policy::init_params(&model, 5);
    let ck = Checkpoint {
        config: model.clone(),
        actor: params.clone(),
        critic,
        extra: Default::default(),
        meta: serde_json::json!({}),
    };
    save(&dir.join("checkpoints/ckpt-000007.safetensors"), &ck).unwrap();

    let (s, kk, e) = (seed.to_string(), k.to_string(), episodes.to_string());
    // Deadlines no step should reach, the world's well above the agents': an
    // agent's message deadline starts when its packet arrives, after the world's
    // step deadline started, so with equal deadlines one agent held up for the
    // whole message deadline (a stalled CI host: once in CI, 2 s at 2 s each)
    // becomes a missed step and the comparison with the reference cannot hold.
    let w =
        world(&run, &["--agents", "3", "--worlds", &kk, "--episodes", &e, "--seed", &s, "--step-deadline-ms", "20000"]);
    // Connect before any agent joins: the world cannot step before, so no transition is missed.
    let mut col = TrainerLink::connect(&Ipc::new(), &run, Duration::from_secs(20)).unwrap();
    let dir_s = dir.to_string_lossy().to_string();
    let agents: Vec<Child> = (0..n)
        .map(|i| agent(&run, i, &["--checkpoint", &dir_s, "--seed", &s, "--message-deadline-ms", "8000"]))
        .collect();
    let mut got = Vec::new();
    let mut done = 0;
    while done < episodes {
        let ok = col
            .recv_transition(Duration::from_secs(30), |h, rows| {
                got.push(StepRecord::from_transition(h, rows));
                if h.flags & TRANSITION_LAST_STEP != 0 {
                    done = h.episode;
                }
            })
            .unwrap();
        assert!(ok, "no transition within 30 s");
    }
    drop(col);
    let out = wait_with_deadline(w, Duration::from_secs(30));
    assert!(out.status.success(), "world-server: {}", String::from_utf8_lossy(&out.stderr));
    let rep: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    // Each agent's own account (steps, missing neighbour messages), to tell a
    // stalled process from a lost message should the world report a fault.
    let agent_out: Vec<Output> = agents.into_iter().map(|a| wait_with_deadline(a, Duration::from_secs(10))).collect();
    let accounts: Vec<String> = agent_out.iter().map(|o| String::from_utf8_lossy(&o.stderr).into_owned()).collect();
    assert_eq!(rep["agents"], 3);
    assert_eq!(rep["faults"].as_array().unwrap().len(), 0, "{rep}\nagents:\n{}", accounts.join("\n"));
    assert!(rep["latency_us"]["p50"].as_f64().unwrap() > 0.0);
    for (o, err) in agent_out.iter().zip(&accounts) {
        assert!(o.status.success(), "agent: {err}");
        // Each agent process reports the farthest thing its packets held: within rho.
        let far: f32 = err
            .split("farthest sensed ")
            .nth(1)
            .and_then(|t| t.split_whitespace().next())
            .and_then(|t| t.parse().ok())
            .unwrap_or_else(|| panic!("no farthest-sensed figure in {err}"));
        assert!(far > 0.0 && far < 1.0, "agent process handed something {far} away");
    }
    let env_cfg = EnvConfig::new(Task::Target, n, 3);
    let want = reference_rollout(&env_cfg, seed, k, episodes, &model, &params, false, None);
    assert_same_rollout(&got, &want);
    let mean_reward = rep["reward"].as_f64().unwrap();
    let ref_mean = want.iter().map(|r| r.rewards.iter().step_by(n).sum::<f32>() as f64).sum::<f64>()
        / (k as f64 * episodes as f64);
    assert!((mean_reward - ref_mean).abs() < 1e-3 * ref_mean.abs().max(1.0), "{mean_reward} vs {ref_mean}");
    cleanup(&run);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn killed_agent_gets_noops_and_a_restarted_one_rejoins() {
    let run = run_name("kill");
    // 24 episodes of 25 steps at >= 4 ms a step: 2.4 s or more. Deadlines with
    // margins for a shared CI machine: the live agents give up on agent 1's
    // messages after 250 ms and must still act within the world's 500 ms.
    let w = world(&run, &["--agents", "3", "--episodes", "24", "--pace-ms", "4", "--step-deadline-ms", "500"]);
    let mut agents: Vec<Child> = (0..3).map(|i| agent(&run, i, &["--message-deadline-ms", "250"])).collect();
    sleep(Duration::from_millis(600));
    let st = Command::new("kill").args(["-9", &agents[1].id().to_string()]).status().unwrap();
    assert!(st.success());
    let _ = agents[1].wait();
    // Longer than the 500 ms step deadline: the world looks at the dead process
    // before a replacement with the same node name exists.
    sleep(Duration::from_millis(1000));
    agents[1] = agent(&run, 1, &["--message-deadline-ms", "250"]);
    let out = wait_with_deadline(w, Duration::from_secs(60));
    assert!(out.status.success(), "world-server: {}", String::from_utf8_lossy(&out.stderr));
    let rep: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let faults = rep["faults"].as_array().unwrap();
    let kinds: Vec<(u64, &str, &str)> = faults
        .iter()
        .map(|f| (f["agent"].as_u64().unwrap(), f["kind"].as_str().unwrap(), f["process"].as_str().unwrap()))
        .collect();
    assert_eq!(kinds.first().map(|k| (k.0, k.1)), Some((1, "missed-deadline")), "{kinds:?}");
    assert_ne!(kinds[0].2, "alive", "the killed process must not look alive: {kinds:?}");
    assert!(kinds.iter().any(|k| k.0 == 1 && k.1 == "rejoined"), "{kinds:?}");
    assert!(kinds.iter().all(|k| k.0 == 1), "only agent 1 had faults: {kinds:?}");
    assert!(rep["noop_fills"].as_u64().unwrap() > 0);
    assert_eq!(rep["steps"], 600);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("agent 1 missed"), "{stderr}");
    for a in agents {
        let o = wait_with_deadline(a, Duration::from_secs(10));
        assert!(o.status.success(), "agent: {}", String::from_utf8_lossy(&o.stderr));
    }
    cleanup(&run);
}
