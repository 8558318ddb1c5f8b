//! One conformance suite over all four tasks: reset, same-seed determinism,
//! K-independence (and independence of how worlds are split between
//! VecEnvs), finite values, graph correctness and metric ranges.

use shm_types::{graph::NOT_AGENT, GraphBatch, LOCAL_OBS_DIM, TYPE_AGENT, TYPE_GOAL, TYPE_OBSTACLE};
use world_server::{EnvConfig, ObsMode, Task, VecEnv};

const SEED: u64 = 20240611;

fn cfg(task: Task, agents: usize) -> EnvConfig {
    EnvConfig { obstacles_min: 1, obstacles_max: 4, ..EnvConfig::new(task, agents, 0) }
}

/// Deterministic "random" action of global world `w`, agent `i`, at global step `t`.
fn action(w: usize, i: usize, t: usize) -> u8 {
    let h = (w as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (i as u64).wrapping_mul(0xBF58_476D_1CE4_E5B9)
        ^ (t as u64).wrapping_mul(0x94D0_49BB_1331_11EB);
    ((h ^ (h >> 29)) % 5) as u8
}

/// (sender agent within the world or NOT_AGENT, type, feat, dist).
type EdgeRow = (u32, u8, [f32; 6], f32);

/// Everything observable about one world after one step.
#[derive(Debug, PartialEq)]
struct Snapshot {
    pos: Vec<[f32; 2]>,
    vel: Vec<[f32; 2]>,
    goals: Vec<[f32; 2]>,
    obstacles: Vec<[f32; 2]>,
    reward: Vec<f32>,
    obs: Vec<Vec<f32>>,
    /// Per receiver, its edges.
    edges: Vec<Vec<EdgeRow>>,
    metrics: world_server::EpisodeMetrics,
}

/// Runs `episodes` episodes of `steps` steps on worlds `first..first+count`,
/// returning the snapshots of local world `watch` (global `first + watch`).
fn run(cfg: &EnvConfig, first: usize, count: usize, watch: usize, episodes: usize) -> Vec<Snapshot> {
    let mut env = VecEnv::new(cfg, SEED, first, count).unwrap();
    let n = env.agents();
    let mut graph = GraphBatch::default();
    let mut rewards = vec![0.0; count * n];
    let modes = [ObsMode::Local, ObsMode::Global, ObsMode::Neighbourhood];
    let mut out = Vec::new();
    let mut t_global = 0;
    for _ in 0..episodes {
        for _ in 0..cfg.episode_len {
            let actions: Vec<u8> = (0..count * n).map(|r| action(first + r / n, r % n, t_global)).collect();
            env.step(&actions, &mut rewards);
            t_global += 1;
            env.build_graph(&mut graph);
            graph.validate().unwrap();
            let v = env.world(watch);
            let mut obs = Vec::new();
            for mode in modes {
                let d = env.obs_dim(mode);
                let mut o = vec![0.0; count * n * d];
                env.obs(mode, &mut o);
                obs.push(o[watch * n * d..(watch + 1) * n * d].to_vec());
            }
            let mut edges = Vec::new();
            for i in 0..n {
                let r = watch * n + i;
                let e = (graph.offsets[r] as usize)..(graph.offsets[r + 1] as usize);
                edges.push(
                    e.map(|k| {
                        let s = graph.src_agent[k];
                        let s = if s == NOT_AGENT { s } else { s - (watch * n) as u32 };
                        (s, graph.src_type[k], graph.feat[k], graph.dist[k])
                    })
                    .collect(),
                );
            }
            let pts = |xs: &[f32], ys: &[f32]| xs.iter().zip(ys).map(|(&x, &y)| [x, y]).collect::<Vec<_>>();
            out.push(Snapshot {
                pos: pts(v.pos_x, v.pos_y),
                vel: pts(v.vel_x, v.vel_y),
                goals: pts(v.target_x, v.target_y),
                obstacles: pts(v.obstacle_x, v.obstacle_y),
                reward: rewards[watch * n..(watch + 1) * n].to_vec(),
                obs,
                edges,
                metrics: env.episode_metrics(watch),
            });
        }
        env.reset_all();
    }
    out
}

#[test]
fn reset_starts_clean_episodes() {
    for task in Task::ALL {
        let c = cfg(task, 4);
        let mut env = VecEnv::new(&c, SEED, 0, 6).unwrap();
        for round in 0..3 {
            let mut local = vec![0.0; 6 * 4 * LOCAL_OBS_DIM];
            env.local_obs(&mut local);
            for w in 0..6 {
                assert_eq!(env.steps_done(w), 0);
                assert_eq!(env.episode(w), round);
                let m = env.episode_metrics(w);
                assert_eq!((m.reward, m.t, m.col, m.success), (0.0, 1.0, 0.0, false), "{task}");
                let v = env.world(w);
                assert!((1..=4).contains(&v.obstacle_x.len()), "{task}: {} obstacles", v.obstacle_x.len());
                assert!(v.vel_x.iter().chain(v.vel_y).all(|&x| x == 0.0));
                for i in 0..4 {
                    let o = &local[(w * 4 + i) * 6..(w * 4 + i + 1) * 6];
                    assert_eq!(
                        o,
                        &[0.0, 0.0, v.pos_x[i], v.pos_y[i], v.goal_x[i] - v.pos_x[i], v.goal_y[i] - v.pos_y[i]]
                    );
                    assert!(v.pos_x[i].abs() <= 1.0 && v.pos_y[i].abs() <= 1.0, "{task}: agents spawn in [-1, 1]^2");
                    // Agents start apart from obstacles and from each other.
                    for o in 0..v.obstacle_x.len() {
                        let d = (v.pos_x[i] - v.obstacle_x[o]).hypot(v.pos_y[i] - v.obstacle_y[o]);
                        assert!(d >= v.agent_radius + v.entity_radius, "{task}: agent {i} spawned on obstacle {o}");
                    }
                    for j in 0..i {
                        assert!((v.pos_x[i] - v.pos_x[j]).hypot(v.pos_y[i] - v.pos_y[j]) >= 2.0 * v.agent_radius);
                    }
                }
                match task {
                    Task::Target => assert!(v.assignment.iter().enumerate().all(|(i, &a)| a as usize == i)),
                    _ => {
                        let mut a = v.assignment.to_vec();
                        a.sort();
                        assert_eq!(a, vec![0, 1, 2, 3], "{task}: assignment is a permutation");
                    }
                }
            }
            env.reset_all();
        }
    }
}

#[test]
fn same_seed_same_trajectory_other_seed_differs() {
    for task in Task::ALL {
        let c = cfg(task, 3);
        let a = run(&c, 0, 4, 2, 2);
        let b = run(&c, 0, 4, 2, 2);
        assert_eq!(a, b, "{task}: same seed must replay exactly");
        let other = VecEnv::new(&c, SEED + 1, 0, 4).unwrap();
        let mine = VecEnv::new(&c, SEED, 0, 4).unwrap();
        assert_ne!(other.world(2).pos_x, mine.world(2).pos_x, "{task}");
    }
}

#[test]
fn world_trajectory_independent_of_k_and_split() {
    for task in Task::ALL {
        let c = EnvConfig { episode_len: 10, ..cfg(task, 3) };
        for w in [0usize, 5] {
            let alone = run(&c, 0, 1 + w, w, 2);
            let many = run(&c, 0, 128, w, 2);
            assert_eq!(alone, many, "{task}: world {w} with K = {} vs K = 128", 1 + w);
            // The same global world owned by a VecEnv over another range.
            let split = run(&c, w, 3, 0, 2);
            assert_eq!(alone, split, "{task}: world {w} as local world 0 of [{w}, {})", w + 3);
        }
    }
}

#[test]
fn values_finite_graph_exact_and_metrics_in_range() {
    for task in Task::ALL {
        // N = 40 with 40 obstacles exercises the grid paths, N = 3 the brute-force ones.
        for (n, m) in [(3usize, 3usize), (40, 40)] {
            let c = EnvConfig { spawn_scale: if n > 3 { 2.0 } else { 1.0 }, ..EnvConfig::new(task, n, m) };
            let k = 3;
            let mut env = VecEnv::new(&c, SEED, 0, k).unwrap();
            let mut graph = GraphBatch::default();
            let mut rewards = vec![0.0; k * n];
            for t in 0..c.episode_len {
                let actions: Vec<u8> = (0..k * n).map(|r| action(r / n, r % n, t)).collect();
                env.step(&actions, &mut rewards);
                assert!(rewards.iter().all(|r| r.is_finite()));
                for w in 0..k {
                    let per_step = rewards[w * n];
                    assert!(rewards[w * n..(w + 1) * n].iter().all(|&r| r == per_step), "{task}: shared reward");
                    match task {
                        Task::Target => assert!(per_step <= 5.0 * n as f32),
                        Task::Coverage => assert!(per_step <= 0.0),
                        Task::Formation | Task::Line => assert!((-2.0..=0.0).contains(&per_step)),
                    }
                }
                for mode in [ObsMode::Local, ObsMode::Global, ObsMode::Neighbourhood] {
                    let mut o = vec![f32::NAN; k * n * env.obs_dim(mode)];
                    env.obs(mode, &mut o);
                    assert!(o.iter().all(|x| x.is_finite()), "{task} {mode:?}");
                }
                env.build_graph(&mut graph);
                graph.validate().unwrap();
                assert_eq!((graph.worlds, graph.agents), (k, n));
                for w in 0..k {
                    check_graph_world(&env, &graph, w, task);
                }
            }
            for w in 0..k {
                let m = env.episode_metrics(w);
                assert!(m.reward.is_finite());
                assert!((0.0..=1.0).contains(&m.t), "{task}: t = {}", m.t);
                assert!(m.col >= 0.0 && m.col.fract() == 0.0);
                let cols: u32 =
                    env.agent_collisions(w).iter().sum::<u32>() + env.obstacle_collisions(w).iter().sum::<u32>();
                assert_eq!(m.col, cols as f32);
                assert!(env.agent_collisions(w).iter().sum::<u32>() % 2 == 0, "agent contacts count twice");
                assert!(env.obstacle_collisions(w).iter().all(|&c| c as usize <= c_len(&env)));
                if m.success {
                    assert!(m.t < 1.0);
                }
                if task == Task::Target {
                    let all = env.first_reach(w).iter().all(|&s| s > 0);
                    assert_eq!(m.success, all);
                }
            }
        }
    }
}

fn c_len(env: &VecEnv) -> usize {
    env.config().episode_len
}

/// The world's edges are exactly the pairs closer than rho, with the right features.
fn check_graph_world(env: &VecEnv, g: &GraphBatch, w: usize, task: Task) {
    let v = env.world(w);
    let n = env.agents();
    let rho = env.config().sensing_radius;
    for i in 0..n {
        let r = w * n + i;
        let (pi, vi) = ([v.pos_x[i], v.pos_y[i]], [v.vel_x[i], v.vel_y[i]]);
        let mut expected = Vec::new();
        let mut push = |src: u32, typ: u8, p: [f32; 2], vel: [f32; 2], goal: [f32; 2]| {
            let d = (p[0] - pi[0]).hypot(p[1] - pi[1]);
            if d < rho {
                expected.push((
                    src,
                    typ,
                    [vel[0] - vi[0], vel[1] - vi[1], p[0] - pi[0], p[1] - pi[1], goal[0] - pi[0], goal[1] - pi[1]],
                ));
            }
        };
        for j in (0..n).filter(|&j| j != i) {
            push(
                (w * n + j) as u32,
                TYPE_AGENT,
                [v.pos_x[j], v.pos_y[j]],
                [v.vel_x[j], v.vel_y[j]],
                [v.goal_x[j], v.goal_y[j]],
            );
        }
        for k in 0..n {
            let p = [v.target_x[k], v.target_y[k]];
            push(NOT_AGENT, TYPE_GOAL, p, [0.0; 2], p);
        }
        for o in 0..v.obstacle_x.len() {
            let p = [v.obstacle_x[o], v.obstacle_y[o]];
            push(NOT_AGENT, TYPE_OBSTACLE, p, [0.0; 2], p);
        }
        let range = g.offsets[r] as usize..g.offsets[r + 1] as usize;
        let mut got: Vec<_> = range.clone().map(|k| (g.src_agent[k], g.src_type[k], g.feat[k])).collect();
        for k in range {
            assert!((g.dist[k] - g.feat[k][2].hypot(g.feat[k][3])).abs() < 1e-5);
        }
        let key = |e: &(u32, u8, [f32; 6])| (e.0, e.1, e.2.map(f32::to_bits));
        got.sort_by_key(key);
        expected.sort_by_key(key);
        assert_eq!(got, expected, "{task}: world {w} receiver {i}");
    }
}
