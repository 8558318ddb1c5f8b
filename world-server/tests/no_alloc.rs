//! The hot loop allocates nothing: after warm-up, `step`, `build_graph`,
//! `obs` and `reset_world` of Target worlds make no heap allocation (counted
//! by a wrapping global allocator). This file is its own test binary, so the
//! counter sees only this test.

use shm_types::GraphBatch;
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};
use world_server::{EnvConfig, ObsMode, Task, VecEnv};

struct Counting;
static ALLOCS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, s: usize) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.realloc(p, l, s) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn target_hot_loop_does_not_allocate() {
    // Small worlds (brute-force paths) and large ones (grid paths).
    for (n, m, k, scale) in [(3usize, 3usize, 16usize, 1.0f32), (60, 60, 2, 3.0)] {
        let cfg =
            EnvConfig { obstacles_min: 0, obstacles_max: m, spawn_scale: scale, ..EnvConfig::new(Task::Target, n, m) };
        let mut env = VecEnv::new(&cfg, 9, 0, k).unwrap();
        let mut graph = GraphBatch::default();
        let mut rewards = vec![0.0; k * n];
        let mut local = vec![0.0; k * n * env.obs_dim(ObsMode::Local)];
        let mut nbd = vec![0.0; k * n * env.obs_dim(ObsMode::Neighbourhood)];
        let actions: Vec<u8> = (0..k * n).map(|r| (r % 5) as u8).collect();
        let mut run = |env: &mut VecEnv, episodes: usize| {
            for _ in 0..episodes {
                for _ in 0..cfg.episode_len {
                    env.step(&actions, &mut rewards);
                    env.build_graph(&mut graph);
                    env.local_obs(&mut local);
                    env.obs(ObsMode::Neighbourhood, &mut nbd);
                }
                for w in 0..k {
                    env.reset_world(w);
                }
            }
        };
        run(&mut env, 4); // warm-up: buffers reach their steady size
        let before = ALLOCS.load(Ordering::Relaxed);
        run(&mut env, 4);
        let after = ALLOCS.load(Ordering::Relaxed);
        // The graph may still grow when a later step has more edges than any before.
        assert!(after - before <= 4, "N={n}: {} allocations in 100 steps", after - before);
    }
}
