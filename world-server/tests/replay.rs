//! The replay fixture recorded from the authors' environment.

use std::path::PathBuf;
use world_server::replay::{self, ReplayInput, ReplayOutput};

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(name)
}

fn expected() -> ReplayOutput {
    serde_json::from_str(&std::fs::read_to_string(fixture("target_n4.expected.json")).unwrap()).unwrap()
}

#[test]
fn library_replay_matches_reference_environment() {
    let input = ReplayInput::load(&fixture("target_n4.input.json")).unwrap();
    let got = replay::run(&input).unwrap();
    let bad = replay::compare(&got, &expected());
    assert!(bad.is_empty(), "{} mismatches:\n{}", bad.len(), bad.join("\n"));
}

#[test]
fn f32_worlds_replay_the_fixture_too() {
    let input = ReplayInput::load(&fixture("target_n4.input.json")).unwrap();
    let got = replay::run_f32(&input).unwrap();
    let bad = replay::compare(&got, &expected());
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}

#[test]
fn binary_replay_prints_the_expected_layout() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_world-server"))
        .arg("replay")
        .arg(fixture("target_n4.input.json"))
        .output()
        .unwrap();
    assert!(out.status.success(), "stderr: {}", String::from_utf8_lossy(&out.stderr));
    let got: ReplayOutput = serde_json::from_slice(&out.stdout).unwrap();
    let bad = replay::compare(&got, &expected());
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}

#[test]
fn compare_detects_a_wrong_count() {
    let mut e = expected();
    let mut g = e.clone();
    g.steps[4].agent_collisions[1] += 1;
    assert_eq!(replay::compare(&g, &e).len(), 1);
    e.steps[0].pos[0][0] += 2e-4;
    assert!(!replay::compare(&expected(), &e).is_empty());
}
