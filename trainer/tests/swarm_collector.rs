//! `--collector swarm` trains exactly as the in-process collector: the same
//! seed gives the same actions, rewards and so bit-identical weights.
//! Needs the `swarm` and `agent-proc` binaries next to the test
//! binary's folder (`cargo test --workspace --release` builds them).

mod common;

#[test]
fn swarm_collector_trains_exactly_as_in_process() {
    let base = common::swarm_trains_as_in_process("swarmcol", 6, 3, 3);
    let _ = std::fs::remove_dir_all(&base);
}
