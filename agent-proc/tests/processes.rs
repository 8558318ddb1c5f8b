//! Real processes over `ipc` services: kill -9 of an agent (no-op, report,
//! rejoin), kill -9 of the world (agents leave cleanly), and stale shared
//! memory of a crashed run cleaned at the next start.

use std::process::{Child, Command, Output, Stdio};
use std::thread::sleep;
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_agent-proc");

fn run_name(tag: &str) -> String {
    format!("p{}{tag}", std::process::id())
}

fn world(run: &str, agents: usize, episodes: u64, pace_ms: u32) -> Child {
    world_with_deadline(run, agents, episodes, pace_ms, 300)
}

fn world_with_deadline(run: &str, agents: usize, episodes: u64, pace_ms: u32, deadline_ms: u32) -> Child {
    Command::new(BIN)
        .args(["toy-world", "--run", run, "--agents", &agents.to_string(), "--episodes", &episodes.to_string()])
        .args(["--steps", "25", "--pace-ms", &pace_ms.to_string(), "--step-deadline-ms", &deadline_ms.to_string()])
        .arg("--json")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn agent(run: &str, i: usize) -> Child {
    Command::new(BIN)
        .args(["--run", run, "--agent", &i.to_string(), "--toy", "--message-deadline-ms", "100"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn kill9(c: &Child) {
    let st = Command::new("kill").args(["-9", &c.id().to_string()]).status().unwrap();
    assert!(st.success());
}

fn wait_with_deadline(mut c: Child, d: Duration) -> Output {
    let t = Instant::now();
    while c.try_wait().unwrap().is_none() {
        assert!(t.elapsed() < d, "process {} still running after {d:?}", c.id());
        sleep(Duration::from_millis(20));
    }
    c.wait_with_output().unwrap()
}

fn shm_files(run: &str) -> usize {
    let prefix = format!("iox2_informarl_{run}_");
    std::fs::read_dir("/dev/shm")
        .map(|d| d.filter_map(|e| e.ok()).filter(|e| e.file_name().to_string_lossy().starts_with(&prefix)).count())
        .unwrap_or(0)
}

fn cleanup(run: &str) -> Output {
    Command::new(BIN).args(["cleanup", "--run", run]).output().unwrap()
}

#[test]
fn killed_agent_gets_noops_and_rejoins_then_nothing_is_left() {
    let run = run_name("ka");
    let w = world(&run, 3, 8, 10); // 200 steps x 10 ms
    let a: Vec<Child> = (0..3).map(|i| agent(&run, i)).collect();
    sleep(Duration::from_millis(800));
    let mut a = a.into_iter();
    let (a0, a1, a2) = (a.next().unwrap(), a.next().unwrap(), a.next().unwrap());
    kill9(&a1);
    let _ = wait_with_deadline(a1, Duration::from_secs(2));
    // Longer than the world's 300 ms step deadline: it must look at the dead
    // process before the replacement (same node name) exists.
    sleep(Duration::from_millis(900));
    let a1b = agent(&run, 1);
    let out = wait_with_deadline(w, Duration::from_secs(60));
    assert!(out.status.success(), "world: {}", String::from_utf8_lossy(&out.stderr));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("agent 1 missed the"), "{err}");
    let rep: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let faults = rep["faults"].as_array().unwrap();
    let f0 = &faults[0];
    assert_eq!((f0["agent"].as_u64(), f0["kind"].as_str()), (Some(1), Some("missed-deadline")), "{faults:?}");
    assert_eq!(f0["process"], "dead", "the world should see the killed process as dead");
    assert!(faults.iter().any(|f| f["agent"] == 1 && f["kind"] == "rejoined"), "{faults:?}");
    assert!(faults.iter().all(|f| f["agent"] == 1), "only agent 1 may fault: {faults:?}");
    assert!(rep["noop_fills"].as_u64().unwrap() >= 1);
    assert_eq!(rep["steps"], 200);
    for c in [a0, a2, a1b] {
        let o = wait_with_deadline(c, Duration::from_secs(5));
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        assert!(String::from_utf8_lossy(&o.stderr).contains("Shutdown"));
    }
    assert!(cleanup(&run).status.success());
    assert_eq!(shm_files(&run), 0, "shared-memory files left behind");
}

#[test]
fn killed_world_lets_agents_exit_and_stale_memory_is_cleaned_next_start() {
    let run = run_name("kw");
    let w = world(&run, 2, 100, 10);
    let a: Vec<Child> = (0..2).map(|i| agent(&run, i)).collect();
    sleep(Duration::from_millis(800));
    kill9(&w);
    let _ = wait_with_deadline(w, Duration::from_secs(2));
    let t = Instant::now();
    for c in a {
        let o = wait_with_deadline(c, Duration::from_secs(3));
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        assert!(String::from_utf8_lossy(&o.stderr).contains("WorldGone"));
    }
    assert!(t.elapsed() < Duration::from_secs(3));

    // A crash of everything leaves stale files; the next start cleans them.
    let w = world(&run, 2, 100, 10);
    let a: Vec<Child> = (0..2).map(|i| agent(&run, i)).collect();
    sleep(Duration::from_millis(800));
    kill9(&w);
    for c in &a {
        kill9(c);
    }
    let _ = wait_with_deadline(w, Duration::from_secs(2));
    for c in a {
        let _ = wait_with_deadline(c, Duration::from_secs(2));
    }
    assert!(shm_files(&run) > 0, "a SIGKILLed run should leave files (else this test proves nothing)");
    // A step deadline no healthy step reaches (a stalled CI host included): this
    // part checks that the restart works and then runs without a fault.
    let w = world_with_deadline(&run, 2, 2, 0, 5000);
    let a: Vec<Child> = (0..2).map(|i| agent(&run, i)).collect();
    let out = wait_with_deadline(w, Duration::from_secs(30));
    assert!(out.status.success(), "restart after a crash: {}", String::from_utf8_lossy(&out.stderr));
    let rep: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(rep["steps"], 50);
    assert_eq!(rep["faults"].as_array().unwrap().len(), 0);
    for c in a {
        assert!(wait_with_deadline(c, Duration::from_secs(5)).status.success());
    }
    assert!(cleanup(&run).status.success());
    assert_eq!(shm_files(&run), 0, "shared-memory files left behind");
}

#[test]
fn bad_arguments_exit_2_with_the_field_named() {
    let o = Command::new(BIN).args(["--run", "a/b", "--agent", "0", "--toy"]).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("run:"));
    let o = Command::new(BIN).args(["toy-world", "--run", "x", "--agents", "0"]).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("agents:"));
    let o = Command::new(BIN).args(["toy-world", "--run", "x", "--step-deadline-ms=-1"]).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--step-deadline-ms"));
    // The shield acts on greedy actions: refused before the agent joins anything.
    let o = Command::new(BIN).args(["--run", "x", "--agent", "0", "--shield"]).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("--shield")
            && String::from_utf8_lossy(&o.stderr).contains("--greedy")
    );
    // Its settings: named when wrong, and only with --shield.
    let o = Command::new(BIN)
        .args(["--run", "x", "--agent", "0", "--greedy", "--shield", "--shield-settings", "patience=soon"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("patience"), "{}", String::from_utf8_lossy(&o.stderr));
    let o = Command::new(BIN).args(["--run", "x", "--agent", "0", "--shield-settings", "patience=6"]).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--shield"));
}
