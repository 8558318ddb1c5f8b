//! Bad input is refused with a message naming the field; binaries exit 2
//! without a panic trace.

use std::path::PathBuf;
use std::process::Command;
use world_server::replay::ReplayInput;
use world_server::EnvConfig;

fn fixture_json() -> serde_json::Value {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/target_n4.input.json");
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

fn replay_error(v: &serde_json::Value) -> world_server::ConfigError {
    ReplayInput::from_json_str(&v.to_string()).unwrap_err()
}

#[test]
fn replay_refuses_missing_fields() {
    let mut v = fixture_json();
    v["agents"][2].as_object_mut().unwrap().remove("goal");
    let e = replay_error(&v);
    assert_eq!(e.field, "agents[2].goal", "{e}");
    let mut v = fixture_json();
    v.as_object_mut().unwrap().remove("actions");
    assert_eq!(replay_error(&v).field, "actions");
}

#[test]
fn replay_refuses_wrong_types_and_shapes() {
    let mut v = fixture_json();
    v["agents"][1]["pos"] = serde_json::json!("here");
    assert_eq!(replay_error(&v).field, "agents[1].pos");
    let mut v = fixture_json();
    v["agents"][1]["vel"] = serde_json::json!([1.0, 2.0, 3.0]);
    assert_eq!(replay_error(&v).field, "agents[1].vel");
    let mut v = fixture_json();
    v["actions"][3][0] = serde_json::json!(7);
    assert_eq!(replay_error(&v).field, "actions[3][0]");
    let mut v = fixture_json();
    v["actions"][3][0] = serde_json::json!(-1);
    assert_eq!(replay_error(&v).field, "actions[3][0]");
    let mut v = fixture_json();
    v["actions"][5] = serde_json::json!([0, 1]);
    assert_eq!(replay_error(&v).field, "actions[5]");
    let mut v = fixture_json();
    v["scenario"] = serde_json::json!("formation");
    assert_eq!(replay_error(&v).field, "scenario");
    assert_eq!(ReplayInput::from_json_str("{\"scenario\": \"target\", ").unwrap_err().field, "(file)");
}

#[test]
fn replay_refuses_non_finite_numbers_and_no_agents() {
    let mut v = fixture_json();
    v["obstacles"][0]["pos"][1] = serde_json::json!(1e39); // finite in JSON, infinite in f32
    let e = replay_error(&v);
    assert_eq!(e.field, "obstacles[0].pos", "{e}");
    // Literal overflow is refused by the parser, still naming the field.
    let text = fixture_json().to_string().replacen("-0.3954562120707663", "1e999", 1);
    let e = ReplayInput::from_json_str(&text).unwrap_err();
    assert!(e.field.starts_with("agents[0].pos"), "{e}");
    let mut v = fixture_json();
    v["agents"] = serde_json::json!([]);
    assert_eq!(replay_error(&v).field, "agents");
}

#[test]
fn config_refuses_negative_radius_and_zero_agents() {
    let mut v = serde_json::to_value(EnvConfig::default()).unwrap();
    v["sensing_radius"] = serde_json::json!(-0.5);
    assert_eq!(EnvConfig::from_json_str(&v.to_string()).unwrap_err().field, "sensing_radius");
    v["sensing_radius"] = serde_json::json!(1.0);
    v["agents"] = serde_json::json!(0);
    assert_eq!(EnvConfig::from_json_str(&v.to_string()).unwrap_err().field, "agents");
    // The library constructor refuses the same configs.
    let bad = EnvConfig { nbd_dist: f32::NAN, ..EnvConfig::default() };
    assert_eq!(world_server::VecEnv::new(&bad, 0, 0, 1).unwrap_err().field, "nbd_dist");
    assert_eq!(world_server::VecEnv::new(&EnvConfig::default(), 0, 0, 0).unwrap_err().field, "worlds");
}

fn temp_file(name: &str, text: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("world-server-bad-input-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn run_bin(args: &[&str]) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_world-server")).args(args).output().unwrap();
    (out.status.code().unwrap_or(-1), String::from_utf8_lossy(&out.stderr).into_owned())
}

#[test]
fn binary_exits_2_and_names_the_field() {
    let mut v = fixture_json();
    v["agents"][0]["vel"] = serde_json::json!(["a", 0]);
    let replay = temp_file("bad.input.json", &v.to_string());
    let (code, err) = run_bin(&["replay", replay.to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("agents[0].vel") && !err.contains("panicked"), "{err}");

    let mut c = serde_json::to_value(EnvConfig::default()).unwrap();
    c["sensing_radius"] = serde_json::json!(-1);
    let cfg = temp_file("bad.config.json", &c.to_string());
    for cmd in [
        vec!["check-config", cfg.to_str().unwrap()],
        vec!["render", "--config", cfg.to_str().unwrap(), "--out", "/dev/null"],
    ] {
        let (code, err) = run_bin(&cmd);
        assert_eq!(code, 2, "{cmd:?}: {err}");
        assert!(err.contains("sensing_radius") && !err.contains("panicked"), "{err}");
    }
    let (code, err) = run_bin(&["replay", "/nonexistent/file.json"]);
    assert_eq!(code, 2, "{err}");
    let (code, _) = run_bin(&["render", "--agents", "0", "--out", "/dev/null"]);
    assert_eq!(code, 2);
    let (code, _) = run_bin(&["bench", "--seconds", "-1"]);
    assert_eq!(code, 2);
}
