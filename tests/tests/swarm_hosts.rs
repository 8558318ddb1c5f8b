//! A swarm spread over two hosts simulated on this machine (each its own
//! shared-memory domain, `INFORMARL_HOST`), joined by one `swarm bridge` per
//! host over zenoh on loopback TCP (two zenoh sessions). With the same seed and
//! checkpoint its actions and rewards equal the in-process batched reference,
//! as on one host; the bridge reports its round trip. kill -9 of a remote agent
//! and then of the remote host's bridge are handled as a local agent's death:
//! missed deadlines, no-ops, the run goes on to its end.

use std::process::{Child, Command, Output, Stdio};
use std::thread::sleep;
use std::time::{Duration, Instant};

use e2e_tests::{assert_same_rollout, bin, reference_rollout, sharp_params, shm_files, StepRecord};
use policy::checkpoint::{save, Checkpoint};
use shm_types::payload::TRANSITION_LAST_STEP;
use swarm::{Ipc, TrainerLink};
use world_server::{EnvConfig, Task};

fn run_name(tag: &str) -> String {
    format!("hz{}{tag}", std::process::id())
}

/// A loopback port nobody listens on now.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

fn spawn(host: &str, exe: &str, args: &[&str]) -> Child {
    Command::new(bin(exe))
        .args(args)
        .env("INFORMARL_HOST", host)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("starting {exe}: {e}"))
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
    for h in ["h0", "h1"] {
        let out = Command::new(bin("swarm")).args(["cleanup", "--run", run]).env("INFORMARL_HOST", h).output().unwrap();
        assert!(out.status.success(), "cleanup: {}", String::from_utf8_lossy(&out.stderr));
    }
    assert_eq!(shm_files(run), 0, "shared-memory files of run {run} left behind");
}

/// World host h0 (world server, bridge, agent 0), agent host h1 (bridge, agents 1 and 2).
fn bridges(run: &str, n: usize, k: usize) -> (Child, Child) {
    let port = free_port();
    let (listen, connect) = (format!("tcp/127.0.0.1:{port}"), format!("tcp/127.0.0.1:{}", free_port()));
    let (ns, ks) = (n.to_string(), k.to_string());
    let b0 = spawn(
        "h0",
        "swarm",
        &[
            "bridge",
            "--run",
            run,
            "--world-host",
            "--local",
            "0",
            "--agents",
            &ns,
            "--worlds",
            &ks,
            "--listen",
            &listen,
            "--json",
        ],
    );
    let b1 = spawn(
        "h1",
        "swarm",
        &[
            "bridge",
            "--run",
            run,
            "--local",
            "1-2",
            "--agents",
            &ns,
            "--worlds",
            &ks,
            "--listen",
            &connect,
            "--connect",
            &listen,
            "--json",
        ],
    );
    (b0, b1)
}

#[test]
fn two_hosts_take_the_same_actions_as_the_batched_reference() {
    let (n, k, episodes, seed) = (3usize, 2usize, 2u64, 29u64);
    let run = run_name("eq");
    let dir = std::env::temp_dir().join(format!("e2e-hosts-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (model, params) = sharp_params(9);
    let (_, critic) = policy::init_params(&model, 9);
    let ck = Checkpoint {
        config: model.clone(),
        actor: params.clone(),
        critic,
        extra: Default::default(),
        meta: serde_json::json!({}),
    };
    let ck_path = dir.join("ck.safetensors");
    save(&ck_path, &ck).unwrap();
    let (s, ks, e) = (seed.to_string(), k.to_string(), episodes.to_string());
    let w = spawn(
        "h0",
        "swarm",
        &[
            "serve",
            "--run",
            &run,
            "--agents",
            "3",
            "--worlds",
            &ks,
            "--episodes",
            &e,
            "--seed",
            &s,
            "--step-deadline-ms",
            "4000",
            "--json",
        ],
    );
    let mut col = TrainerLink::connect(&Ipc::on_host("h0"), &run, Duration::from_secs(20)).unwrap();
    let (b0, b1) = bridges(&run, n, k);
    let ck_s = ck_path.to_string_lossy().to_string();
    let agents: Vec<Child> = (0..n)
        .map(|i| {
            let host = if i == 0 { "h0" } else { "h1" };
            spawn(
                host,
                "agent-proc",
                &[
                    "--run",
                    &run,
                    "--agent",
                    &i.to_string(),
                    "--checkpoint",
                    &ck_s,
                    "--seed",
                    &s,
                    "--message-deadline-ms",
                    "3000",
                ],
            )
        })
        .collect();
    let mut got = Vec::new();
    let mut done = 0;
    while done < episodes {
        let ok = col
            .recv_transition(Duration::from_secs(60), |h, rows| {
                got.push(StepRecord::from_transition(h, rows));
                if h.flags & TRANSITION_LAST_STEP != 0 {
                    done = h.episode;
                }
            })
            .unwrap();
        assert!(ok, "no transition within 60 s");
    }
    drop(col);
    let out = wait_with_deadline(w, Duration::from_secs(60));
    assert!(out.status.success(), "swarm serve: {}", String::from_utf8_lossy(&out.stderr));
    let rep: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(rep["faults"].as_array().unwrap().len(), 0, "{rep}");
    for a in agents {
        let o = wait_with_deadline(a, Duration::from_secs(30));
        assert!(o.status.success(), "agent: {}", String::from_utf8_lossy(&o.stderr));
    }
    let o0 = wait_with_deadline(b0, Duration::from_secs(30));
    assert!(o0.status.success(), "bridge h0: {}", String::from_utf8_lossy(&o0.stderr));
    let o1 = wait_with_deadline(b1, Duration::from_secs(30));
    assert!(o1.status.success(), "bridge h1: {}", String::from_utf8_lossy(&o1.stderr));
    let br: serde_json::Value = serde_json::from_slice(&o0.stdout).unwrap();
    assert!(br["rtt_us"]["n"].as_u64().unwrap() > 0 && br["rtt_us"]["p50"].as_f64().unwrap() > 0.0, "{br}");
    let want = reference_rollout(&EnvConfig::new(Task::Target, n, 3), seed, k, episodes, &model, &params, false, None);
    assert_same_rollout(&got, &want);
    cleanup(&run);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_killed_remote_agent_and_a_killed_bridge_are_handled_as_a_local_agent_death() {
    let run = run_name("kill");
    let n = 3;
    let w = spawn(
        "h0",
        "swarm",
        &[
            "serve",
            "--run",
            &run,
            "--agents",
            "3",
            "--episodes",
            "40",
            "--pace-ms",
            "4",
            "--step-deadline-ms",
            "700",
            "--json",
        ],
    );
    let (b0, mut b1) = bridges(&run, n, 1);
    let mut agents: Vec<Child> = (0..n)
        .map(|i| {
            spawn(
                if i == 0 { "h0" } else { "h1" },
                "agent-proc",
                &["--run", &run, "--agent", &i.to_string(), "--message-deadline-ms", "300"],
            )
        })
        .collect();
    sleep(Duration::from_millis(1500));
    let st = Command::new("kill").args(["-9", &agents[2].id().to_string()]).status().unwrap();
    assert!(st.success());
    let _ = agents[2].wait();
    sleep(Duration::from_millis(1500));
    let st = Command::new("kill").args(["-9", &b1.id().to_string()]).status().unwrap();
    assert!(st.success());
    let _ = b1.wait();
    let out = wait_with_deadline(w, Duration::from_secs(120));
    assert!(out.status.success(), "swarm serve: {}", String::from_utf8_lossy(&out.stderr));
    let rep: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let kinds: Vec<(u64, String)> = rep["faults"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| (f["agent"].as_u64().unwrap(), f["kind"].as_str().unwrap().to_string()))
        .collect();
    // Agent 2 leaves first (killed), then agent 1 (its host's bridge killed), and
    // neither comes back; agent 0 never faults. (A step both remote agents miss
    // and rejoin after, e.g. while the bridge's routes settle under load, is
    // allowed before that: once in a test-suite run here.)
    let last =
        |a: u64| kinds.iter().rposition(|k| k.0 == a).unwrap_or_else(|| panic!("no fault of agent {a}: {kinds:?}"));
    let (l1, l2) = (last(1), last(2));
    assert_eq!((kinds[l2].1.as_str(), kinds[l1].1.as_str()), ("missed-deadline", "missed-deadline"), "{kinds:?}");
    assert!(l2 < l1, "agent 2 (killed) must leave before agent 1 (its bridge killed): {kinds:?}");
    assert!(kinds.iter().all(|k| k.0 != 0), "{kinds:?}");
    assert_eq!(rep["steps"], 1000);
    assert!(rep["noop_fills"].as_u64().unwrap() > 0);
    // Agent 1 sees its host's world (the bridge's proxy) gone and leaves; agent 0 ends with the world.
    for a in agents.into_iter().take(2) {
        let o = wait_with_deadline(a, Duration::from_secs(30));
        assert!(o.status.success(), "agent: {}", String::from_utf8_lossy(&o.stderr));
    }
    let o0 = wait_with_deadline(b0, Duration::from_secs(30));
    assert!(o0.status.success(), "bridge h0: {}", String::from_utf8_lossy(&o0.stderr));
    cleanup(&run);
}
