//! `--collector swarm` trains exactly as the in-process collector: the same
//! seed gives the same actions, rewards and so bit-identical weights, shield
//! distillation included (its targets come from the trainer's mirror of the
//! swarm's worlds, so they must be the in-process run's targets).
//! Needs the `swarm` and `agent-proc` binaries next to the test
//! binary's folder (`cargo test --workspace --release` builds them).

mod common;

#[test]
fn swarm_collector_trains_exactly_as_in_process() {
    // Spawn boxes shrunk to 0.3: agents start beside their goals and each other, so the
    // untrained policy meets the situations shield distillation has targets for.
    let env = world_server::EnvConfig { spawn_scale: 0.3, ..common::small_worlds() };
    let (base, lines) = common::swarm_trains_as_in_process("swarmcol", env, 6, 3, 3, 1.0);
    let _ = std::fs::remove_dir_all(&base);
    // The run must have had distillation targets, or the equality above says nothing about them.
    let targets: f32 = lines.iter().map(|l| l.stats.mappo().unwrap().distill_frac).sum();
    assert!(
        targets > 0.0,
        "no shield-distillation target in {} iterations: the test needs a world with some",
        lines.len()
    );
}
