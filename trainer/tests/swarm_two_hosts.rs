//! Training through a swarm that spans two hosts (simulated on this machine,
//! joined by zenoh bridges: `INFORMARL_SWARM_HOSTS=2`) reaches exactly the
//! in-process result with the same seed: same rewards, losses and weights.
//! Needs the `swarm` and `agent-proc` binaries (`cargo test --workspace --release` builds them).

mod common;

#[test]
fn training_through_two_hosts_equals_in_process_training() {
    // This test binary holds this one test: the variable is the whole process's.
    std::env::set_var("INFORMARL_SWARM_HOSTS", "2");
    let (base, _) = common::swarm_trains_as_in_process("swarm2h", common::small_worlds(), 4, 2, 2, 0.0);
    assert!(base.join("swarm/swarm-logs/bridge-1.log").exists(), "no second host's bridge ran");
    let _ = std::fs::remove_dir_all(&base);
}
