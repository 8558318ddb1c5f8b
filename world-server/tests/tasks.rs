//! Task semantics against independent re-computations from the world state:
//! rewards, assignments, goal geometry, observation layouts, physics laws.

use rand::{Rng, SeedableRng};
use world_server::{EnvConfig, MarginShape, ObsMode, Task, VecEnv, WorldInit};

fn dist(a: [f32; 2], b: [f32; 2]) -> f32 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

fn pts(xs: &[f32], ys: &[f32]) -> Vec<[f32; 2]> {
    xs.iter().zip(ys).map(|(&x, &y)| [x, y]).collect()
}

/// All permutations of 0..n (n small).
fn perms(n: usize) -> Vec<Vec<usize>> {
    if n == 0 {
        return vec![vec![]];
    }
    let mut out = Vec::new();
    for p in perms(n - 1) {
        for k in 0..n {
            let mut q = p.clone();
            q.insert(k, n - 1);
            out.push(q);
        }
    }
    out
}

/// The team reward docs/REFERENCE.md defines, computed from the post-step state.
fn expected_reward(env: &VecEnv, task: Task) -> f32 {
    let v = env.world(0);
    let n = env.agents();
    let agents = pts(v.pos_x, v.pos_y);
    let goals = pts(v.target_x, v.target_y);
    let obstacles = pts(v.obstacle_x, v.obstacle_y);
    let ra = v.agent_radius;
    let mut collisions = 0.0;
    let mut per_agent_col = vec![0.0f32; n];
    for i in 0..n {
        for j in 0..n {
            if i != j && dist(agents[i], agents[j]) < 2.0 * ra {
                per_agent_col[i] += 5.0;
                collisions += 1.0;
            }
        }
        if obstacles.iter().any(|&o| dist(agents[i], o) < ra + 0.05) {
            per_agent_col[i] += 5.0;
            collisions += 1.0;
        }
    }
    match task {
        Task::Target => (0..n)
            .map(|i| {
                let d = dist(agents[i], goals[i]);
                (if d < 0.05 { 5.0 } else { -d }) - per_agent_col[i]
            })
            .sum(),
        _ => {
            // Optimal assignment by enumeration; the env's must achieve the same cost.
            let best = perms(n)
                .iter()
                .map(|p| (0..n).map(|i| dist(agents[i], goals[p[i]])).sum::<f32>())
                .fold(f32::INFINITY, f32::min);
            let got: f32 = (0..n).map(|i| dist(agents[i], goals[v.assignment[i] as usize])).sum();
            assert!((got - best).abs() < 1e-4, "{task}: assignment cost {got} vs optimum {best}");
            let d: Vec<f32> = (0..n).map(|i| dist(agents[i], goals[v.assignment[i] as usize])).collect();
            match task {
                // Coverage penalises each collision event by 1 (the particle environment's spread task).
                Task::Coverage => -d.iter().sum::<f32>() / n as f32 - collisions,
                _ => -d.iter().map(|x| x.clamp(0.0, 2.0)).sum::<f32>() / n as f32,
            }
        }
    }
}

#[test]
fn rewards_match_the_reference_formulas() {
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(5);
    for task in Task::ALL {
        let cfg = EnvConfig::new(task, 4, 3);
        let mut env = VecEnv::new(&cfg, 1, 0, 1).unwrap();
        let mut rewards = vec![0.0; 4];
        let mut checked = 0;
        for _trial in 0..40 {
            // Crowded random states so that contacts and goal hits happen.
            let p = |rng: &mut rand_pcg::Pcg64Mcg| [rng.random_range(-0.3f32..0.3), rng.random_range(-0.3f32..0.3)];
            let mut init = WorldInit {
                pos: (0..4).map(|_| p(&mut rng)).collect(),
                vel: (0..4).map(|_| [rng.random_range(-1.0f32..1.0), rng.random_range(-1.0f32..1.0)]).collect(),
                goals: (0..4).map(|_| p(&mut rng)).collect(),
                obstacles: (0..3).map(|_| p(&mut rng)).collect(),
            };
            if task == Task::Target {
                init.goals[0] = init.pos[0]; // one agent starts on its goal
                init.vel[0] = [0.0, 0.0];
            }
            env.set_world(0, &init).unwrap();
            for _ in 0..3 {
                let actions: Vec<u8> = (0..4).map(|_| rng.random_range(0..5)).collect();
                env.step(&actions, &mut rewards);
                let want = expected_reward(&env, task);
                assert!((rewards[0] - want).abs() < 1e-4, "{task}: reward {} vs {want}", rewards[0]);
                checked += 1;
            }
        }
        assert_eq!(checked, 120);
    }
}

#[test]
fn target_reached_and_time_metric() {
    let cfg = EnvConfig::new(Task::Target, 2, 0);
    let mut env = VecEnv::new(&cfg, 0, 0, 1).unwrap();
    // Agent 0 on its goal; agent 1 0.3 away on +x, pushing toward it.
    let init = WorldInit {
        pos: vec![[0.0, 0.0], [1.0, 1.0]],
        vel: vec![[0.0; 2]; 2],
        goals: vec![[0.0, 0.0], [1.3, 1.0]],
        obstacles: vec![],
    };
    env.set_world(0, &init).unwrap();
    let mut r = vec![0.0; 2];
    env.step(&[0, 1], &mut r);
    // Agent 1 moved 0.05 toward its goal: 5 - 0.25.
    assert!((r[0] - (5.0 - 0.25)).abs() < 1e-5, "{}", r[0]);
    assert_eq!(env.first_reach(0), &[1, 0]);
    for _ in 0..24 {
        env.step(&[0, 1], &mut r);
    }
    // Agent 1 passes its goal at some step k; T = (1/25 + k/25) / 2.
    let k = env.first_reach(0)[1];
    assert!(k > 1 && k < 25, "k = {k}");
    let m = env.episode_metrics(0);
    assert!((m.t - (1.0 + k as f32) / 50.0).abs() < 1e-6);
    assert!(m.success);
    assert_eq!(m.col, 0.0);
}

#[test]
fn contacts_conserve_momentum_and_count_both_agents() {
    let cfg = EnvConfig::new(Task::Target, 2, 1);
    let mut env = VecEnv::new(&cfg, 0, 0, 1).unwrap();
    let init = WorldInit {
        pos: vec![[0.0, 0.0], [0.08, 0.0]],
        vel: vec![[0.0; 2]; 2],
        goals: vec![[-1.0, 0.0], [1.0, 0.0]],
        obstacles: vec![[0.5, 0.5]],
    };
    env.set_world(0, &init).unwrap();
    let mut r = vec![0.0; 2];
    env.step(&[0, 0], &mut r);
    let v = env.world(0);
    assert!(v.vel_x[0] < 0.0 && v.vel_x[1] > 0.0, "overlapping agents push apart");
    assert!((v.vel_x[0] + v.vel_x[1]).abs() < 1e-6 && v.vel_y[0].abs() < 1e-9);
    assert!(v.pos_x[1] - v.pos_x[0] > 0.08);
    // Agents driven into each other touch for several steps; both count every one.
    let init = WorldInit {
        pos: vec![[0.0, 0.0], [0.3, 0.0]],
        vel: vec![[0.0; 2]; 2],
        goals: vec![[0.0; 2]; 2],
        obstacles: vec![[0.5, 0.5]],
    };
    env.set_world(0, &init).unwrap();
    for _ in 0..10 {
        env.step(&[1, 2], &mut r);
    }
    let c = env.agent_collisions(0);
    assert!(c[0] >= 1 && c[0] == c[1], "{c:?}");
    assert_eq!(env.episode_metrics(0).col, (c[0] + c[1]) as f32);

    // An agent overlapping an obstacle by 0.03 is pushed straight out with
    // force ~ 100 * overlap; the obstacle stays put.
    let init = WorldInit {
        pos: vec![[0.0, 0.0], [-1.0, -1.0]],
        vel: vec![[0.0; 2]; 2],
        goals: vec![[0.0; 2]; 2],
        obstacles: vec![[0.0, 0.07]],
    };
    env.set_world(0, &init).unwrap();
    env.step(&[0, 0], &mut r);
    let v = env.world(0);
    assert!(v.vel_x[0].abs() < 1e-9 && v.vel_y[0] < 0.0);
    assert!((v.vel_y[0] + 100.0 * 0.03 * 0.1).abs() < 2e-3, "{}", v.vel_y[0]);
    assert_eq!(v.obstacle_y, &[0.07]);
}

#[test]
fn the_collision_penalty_is_the_configured_one() {
    // Two agents driven into each other, one past an obstacle, far from their goals:
    // with penalty p every overlap costs p, so the return moves by (p' - p) x #col.
    let init = WorldInit {
        pos: vec![[0.0, 0.0], [0.3, 0.02]],
        vel: vec![[0.0; 2]; 2],
        goals: vec![[-1.0, 0.0], [1.0, 0.0]],
        obstacles: vec![[0.15, -0.06]],
    };
    let run_with = |p: Option<f32>| {
        let cfg = EnvConfig { collision_penalty: p, ..EnvConfig::new(Task::Target, 2, 1) };
        assert!(cfg.validate().is_ok());
        let mut env = VecEnv::new(&cfg, 0, 0, 1).unwrap();
        env.set_world(0, &init).unwrap();
        let mut r = vec![0.0; 2];
        let mut ret = 0.0;
        for _ in 0..10 {
            env.step(&[1, 2], &mut r);
            ret += r[0];
        }
        (ret, env.episode_metrics(0).col)
    };
    let (r5, c5) = run_with(Some(5.0));
    let (r20, c20) = run_with(Some(20.0));
    assert_eq!(c5, c20);
    assert!(c5 >= 2.0, "the agents touch: #col {c5}");
    assert!((r5 - r20 - 15.0 * c5).abs() < 1e-3, "{r5} vs {r20} with #col {c5}");
    // No penalty set: the task's own, Target's 5.
    assert_eq!(EnvConfig::default().collision_penalty, None);
    assert_eq!(run_with(None), (r5, c5));
    let bad = EnvConfig { collision_penalty: Some(-1.0), ..EnvConfig::default() };
    assert!(bad.validate().unwrap_err().to_string().contains("collision_penalty"));
    let raised = EnvConfig { collision_penalty: Some(20.0), ..EnvConfig::default() };
    assert_eq!(raised.with_paper_reward(), EnvConfig::default());
}

#[test]
fn the_collision_margin_penalises_near_misses_without_counting_them_as_collisions() {
    // Two agents 0.12 apart (no contact: 0.1), at rest, far from their goals.
    let init = WorldInit {
        pos: vec![[0.0, 0.0], [0.12, 0.0]],
        vel: vec![[0.0; 2]; 2],
        goals: vec![[-1.0, 0.0], [1.0, 0.0]],
        obstacles: vec![[0.5, 0.5]],
    };
    let step_with = |margin: f32| {
        let cfg = EnvConfig { collision_margin: margin, ..EnvConfig::new(Task::Target, 2, 1) };
        cfg.validate().unwrap();
        let mut env = VecEnv::new(&cfg, 0, 0, 1).unwrap();
        env.set_world(0, &init).unwrap();
        let mut r = vec![0.0; 2];
        env.step(&[0, 0], &mut r);
        (r[0], env.episode_metrics(0).col)
    };
    let (r0, c0) = step_with(0.0);
    let (r4, c4) = step_with(0.04);
    assert_eq!((c0, c4), (0.0, 0.0), "a near miss is not a collision");
    // Both agents are within 0.1 + 0.04 of each other: two penalised events of 5.
    assert!((r0 - r4 - 10.0).abs() < 1e-4, "{r0} vs {r4}");
    assert_eq!(step_with(0.01).0, r0, "0.12 apart is beyond 0.1 + 0.01");
    let bad = EnvConfig { collision_margin: 0.05, ..EnvConfig::default() };
    assert!(bad.validate().unwrap_err().to_string().contains("collision_margin"));
    let shaped = EnvConfig { collision_margin: 0.03, ..EnvConfig::default() };
    assert_eq!(shaped.with_paper_reward(), EnvConfig::default());
}

#[test]
fn the_goal_waiver_spares_an_agent_at_its_goal_the_obstacle_near_miss_but_not_contact() {
    // Agents 0 and 1 rest on their goals 0.12 apart (a near miss); agent 2 starts at
    // (0.6, -0.6) with velocity `vy` towards an obstacle at `obst_y` and ends its step on its
    // goal `goal_y`. Returns the team reward, #col and agent 2's distance to the obstacle.
    let step = |vy: f32, goal_y: f32, obst_y: f32, waive: bool| {
        let init = WorldInit {
            pos: vec![[0.0, 0.0], [0.12, 0.0], [0.6, -0.6]],
            vel: vec![[0.0; 2], [0.0; 2], [0.0, vy]],
            goals: vec![[0.0, 0.0], [0.12, 0.0], [0.6, goal_y]],
            obstacles: vec![[0.6, obst_y]],
        };
        let cfg = EnvConfig {
            collision_margin: 0.04,
            margin_shape: MarginShape::Linear,
            margin_waived_at_goal: waive,
            ..EnvConfig::new(Task::Target, 3, 1)
        };
        let mut env = VecEnv::new(&cfg, 0, 0, 1).unwrap();
        env.set_world(0, &init).unwrap();
        let mut r = vec![0.0; 3];
        env.step(&[0, 0, 0], &mut r);
        let w = env.world(0);
        let (x, y) = (w.pos_x[2], w.pos_y[2]);
        assert!(((x - 0.6).powi(2) + (y - goal_y).powi(2)).sqrt() < 0.05, "agent 2 ends on its goal");
        (r[0], env.episode_metrics(0).col, (y - obst_y).abs())
    };
    // At rest 0.13 from the obstacle: a near miss (a quarter of the penalty 5), waived
    // at the goal ...
    let (charged, _, gap) = step(0.0, -0.6, -0.47, false);
    let (waived, _, _) = step(0.0, -0.6, -0.47, true);
    assert!((0.1..0.14).contains(&gap), "{gap}");
    assert!((waived - charged - 1.25).abs() < 1e-3, "{waived} vs {charged}");
    // ... the agent pair's near miss is not: 5 * (0.5 + 0.5) below the three goal rewards.
    assert!((waived - (3.0 * 5.0 - 5.0)).abs() < 1e-3, "{waived}");
    // Arriving into contact on the goal costs the whole penalty either way, and counts in #col.
    let (c0, col0, gap) = step(0.8, -0.54, -0.45, false);
    let (c1, col1, _) = step(0.8, -0.54, -0.45, true);
    assert!(gap < 0.1, "agent 2 touches the obstacle: {gap}");
    assert_eq!((c0, col0), (c1, col1));
    assert_eq!(col1, 1.0);
    assert!((c1 - (3.0 * 5.0 - 5.0 - 5.0)).abs() < 1e-3, "{c1}");
    // Evaluations use the paper's reward: no waiver.
    let cfg = EnvConfig { collision_margin: 0.04, margin_waived_at_goal: true, ..EnvConfig::default() };
    assert_eq!(cfg.with_paper_reward(), EnvConfig::default());
}

#[test]
fn the_agent_waiver_spares_an_agent_near_its_goal_the_agent_near_miss_but_not_contact() {
    // Agent 0 starts `goal_off` from its goal, agent 1 `gap` to its right, 0.3 from its
    // own goal, the two closing at `v` each; one no-op step, penalty 10, a step margin of
    // 0.04. Returns the team reward and #col.
    let step = |gap: f32, v: f32, goal_off: f32, waiver: f32| {
        let init = WorldInit {
            pos: vec![[0.0, 0.0], [gap, 0.0]],
            vel: vec![[v, 0.0], [-v, 0.0]],
            goals: vec![[0.0, goal_off], [gap, 0.3]],
            obstacles: vec![],
        };
        let cfg = EnvConfig {
            collision_penalty: Some(10.0),
            collision_margin: 0.04,
            agent_margin_waiver: waiver,
            ..EnvConfig::new(Task::Target, 2, 0)
        };
        let mut env = VecEnv::new(&cfg, 0, 0, 1).unwrap();
        env.set_world(0, &init).unwrap();
        let mut r = vec![0.0; 2];
        env.step(&[0, 0], &mut r);
        (r[0], env.episode_metrics(0).col)
    };
    // A near miss (0.12 apart) costs each agent 10; the waiver spares agent 0, on its goal
    // or within the waiver's distance of it, and never agent 1, far from its own.
    let (charged, col) = step(0.12, 0.0, 0.0, 0.0);
    assert!((charged - (5.0 - 0.3 - 20.0)).abs() < 1e-3, "{charged}");
    assert_eq!(col, 0.0);
    let (waived, _) = step(0.12, 0.0, 0.0, 0.1);
    assert!((waived - charged - 10.0).abs() < 1e-3, "{waived} vs {charged}");
    let (charged_off, _) = step(0.12, 0.0, 0.08, 0.0);
    let (waived_off, _) = step(0.12, 0.0, 0.08, 0.1);
    assert!((waived_off - charged_off - 10.0).abs() < 1e-3, "{waived_off} vs {charged_off}");
    let (outside, _) = step(0.12, 0.0, 0.08, 0.05);
    assert_eq!(outside, charged_off, "0.08 from its goal is outside a waiver of 0.05");
    // Contact (0.08 apart and closing: 0.09 after the step) costs both agents the whole
    // penalty either way and counts in #col.
    let (c0, col0) = step(0.08, 0.2, 0.0, 0.0);
    let (c1, col1) = step(0.08, 0.2, 0.0, 0.1);
    assert_eq!((c0, col0), (c1, col1));
    assert_eq!(col1, 2.0);
    // Evaluations use the paper's reward; a waiver out of range is refused.
    let cfg = EnvConfig { collision_margin: 0.04, agent_margin_waiver: 0.1, ..EnvConfig::default() };
    assert_eq!(cfg.with_paper_reward(), EnvConfig::default());
    let bad = EnvConfig { agent_margin_waiver: 0.6, ..EnvConfig::default() };
    assert!(bad.validate().unwrap_err().to_string().contains("agent_margin_waiver"));
}

#[test]
fn own_penalties_go_to_the_agents_that_collide_and_add_up_to_the_shared_ones() {
    // Agents 0 and 1 run into each other (0.08 apart, closing: 0.09 after the step), agent
    // 2 rests 0.13 from an obstacle (a near miss inside the 0.04 margin), agent 3 is alone;
    // nobody is at a goal.
    let init = WorldInit {
        pos: vec![[0.0, 0.0], [0.08, 0.0], [0.6, -0.6], [-0.6, 0.6]],
        vel: vec![[0.2, 0.0], [-0.2, 0.0], [0.0; 2], [0.0; 2]],
        goals: vec![[-0.7, -0.7], [0.7, 0.7], [-0.7, 0.0], [0.7, 0.0]],
        obstacles: vec![[0.6, -0.47]],
    };
    let run = |own: bool| {
        let cfg = EnvConfig {
            collision_margin: 0.04,
            collision_penalty: Some(10.0),
            penalties_own: own,
            ..EnvConfig::new(Task::Target, 4, 1)
        };
        cfg.validate().unwrap();
        let mut env = VecEnv::new(&cfg, 0, 0, 1).unwrap();
        env.set_world(0, &init).unwrap();
        let mut r = vec![0.0; 4];
        env.step(&[0, 0, 0, 0], &mut r);
        (r, env.own_penalties().to_vec(), env.episode_metrics(0))
    };
    let (shared, none, m_shared) = run(false);
    let (team, own, m_own) = run(true);
    assert_eq!(none, vec![0.0; 4], "shared penalties: nothing apart");
    assert!(shared.iter().chain(&team).all(|&x| x == shared[0] || x == team[0]), "one team reward per world");
    // Agents 0 and 1 each pay one contact (10), agent 2 its near miss (10, a step margin),
    // agent 3 nothing; the team reward then holds the goal terms alone.
    assert_eq!(own, vec![-10.0, -10.0, -10.0, 0.0]);
    assert!((team[0] - (shared[0] + 30.0)).abs() < 1e-4, "{} vs {}", team[0], shared[0]);
    // The same world otherwise: the logged return sums both parts, #col counts contacts.
    assert!((m_own.reward - m_shared.reward).abs() < 1e-4);
    assert_eq!((m_own.col, m_shared.col), (2.0, 2.0));
    // Evaluations share them again; a task without a collision penalty refuses the option.
    let cfg = EnvConfig { penalties_own: true, ..EnvConfig::default() };
    assert_eq!(cfg.with_paper_reward(), EnvConfig::default());
    let bad = EnvConfig { penalties_own: true, ..EnvConfig::new(Task::Formation, 3, 0) };
    let e = bad.validate().unwrap_err().to_string();
    assert!(e.starts_with("penalties_own:") && e.contains("formation"), "{e}");
}

#[test]
fn a_linear_margin_charges_a_near_miss_by_how_far_inside_the_margin_it_is() {
    // Agents at rest, far from their goals; `gap`: the distance between agents 0 and 1;
    // agent 2 sits 0.13 from an obstacle (contact at 0.1, a 0.04 margin: 0.01 from its edge).
    let reward = |gap: f32, margin: f32, shape: MarginShape| {
        let init = WorldInit {
            pos: vec![[0.0, 0.0], [gap, 0.0], [0.6, -0.6]],
            vel: vec![[0.0; 2]; 3],
            goals: vec![[-1.0, 0.0], [1.0, 0.0], [-1.0, -1.0]],
            obstacles: vec![[0.6, -0.47]],
        };
        let cfg = EnvConfig { collision_margin: margin, margin_shape: shape, ..EnvConfig::new(Task::Target, 3, 1) };
        cfg.validate().unwrap();
        let mut env = VecEnv::new(&cfg, 0, 0, 1).unwrap();
        env.set_world(0, &init).unwrap();
        let mut r = vec![0.0; 3];
        env.step(&[0, 0, 0], &mut r);
        (r[0], env.episode_metrics(0).col)
    };
    let (free, _) = reward(0.12, 0.0, MarginShape::Linear);
    assert_eq!(free, reward(0.12, 0.0, MarginShape::Step).0, "without a margin the shapes are the same");
    let (step, c_step) = reward(0.12, 0.04, MarginShape::Step);
    let (lin, c_lin) = reward(0.12, 0.04, MarginShape::Linear);
    assert_eq!((c_step, c_lin), (0.0, 0.0), "a near miss is not a collision");
    // Step: 3 events of 5 (both agents of the pair, agent 2 at the obstacle) = 15.
    assert!((free - step - 15.0).abs() < 1e-3, "{free} vs {step}");
    // Linear: the pair 0.02 from the margin's edge of 0.04 (half each), the obstacle
    // 0.01 (a quarter): 5 * (0.5 + 0.5 + 0.25) = 6.25.
    assert!((free - lin - 6.25).abs() < 1e-3, "{free} vs {lin}");
    // A contact costs the whole penalty whatever the shape; beyond the margin nothing.
    for shape in [MarginShape::Step, MarginShape::Linear] {
        assert_eq!(shape.weight(0.09, 0.1, 0.04), 1.0);
        assert!((shape.weight(0.1, 0.1, 0.04) - 1.0).abs() < 1e-6);
        assert_eq!(shape.weight(0.14, 0.1, 0.04), 0.0);
    }
    assert!((MarginShape::Linear.weight(0.13, 0.1, 0.04) - 0.25).abs() < 1e-6);
    // The names the command line takes are the config file's.
    for shape in MarginShape::ALL {
        assert_eq!(serde_json::to_string(&shape).unwrap(), format!("\"{}\"", shape.name()));
    }
    let shaped = EnvConfig { collision_margin: 0.04, margin_shape: MarginShape::Linear, ..EnvConfig::default() };
    assert_eq!(shaped.with_paper_reward(), EnvConfig::default());
}

#[test]
fn formation_and_line_slots_have_the_published_geometry() {
    for seed in 0..20 {
        let env = VecEnv::new(&EnvConfig::new(Task::Formation, 5, 0), seed, 0, 1).unwrap();
        let v = env.world(0);
        let c = v.landmarks[0];
        assert!(c[0].abs() <= 0.5 && c[1].abs() <= 0.5);
        let slots = pts(v.target_x, v.target_y);
        for k in 0..5 {
            assert!((dist(slots[k], c) - 0.5).abs() < 1e-5);
            let side = dist(slots[k], slots[(k + 1) % 5]);
            assert!((side - 2.0 * 0.5 * (std::f32::consts::PI / 5.0).sin()).abs() < 1e-5);
        }
        let env = VecEnv::new(&EnvConfig::new(Task::Line, 4, 0), seed, 0, 1).unwrap();
        let v = env.world(0);
        let (a, b) = (v.landmarks[0], v.landmarks[1]);
        assert!(a[0].abs() <= 0.25 && a[1].abs() <= 0.25);
        assert!((dist(a, b) - 1.25).abs() < 1e-5);
        let slots = pts(v.target_x, v.target_y);
        assert!(dist(slots[0], a) < 1e-6 && dist(slots[3], b) < 1e-5);
        for k in 0..3 {
            assert!((dist(slots[k], slots[k + 1]) - 1.25 / 3.0).abs() < 1e-5);
        }
        assert!((v.agent_radius - 0.03).abs() < 1e-9);
    }
}

#[test]
fn every_world_keeps_its_own_landmarks() {
    // Landmarks are stored K * L; each world's slots derive from its own landmarks.
    for (task, want) in [(Task::Target, 0), (Task::Coverage, 0), (Task::Formation, 1), (Task::Line, 2)] {
        assert_eq!(task.scenario().landmarks(), want, "{task}");
        let mut env = VecEnv::new(&EnvConfig::new(task, 4, 2), 3, 0, 5).unwrap();
        for _ in 0..2 {
            let mut seen = Vec::new();
            for w in 0..5 {
                let v = env.world(w);
                assert_eq!(v.landmarks.len(), want, "{task}");
                let slots = pts(v.target_x, v.target_y);
                match task {
                    Task::Formation => {
                        let centre = slots.iter().fold([0.0f32; 2], |c, s| [c[0] + s[0] / 4.0, c[1] + s[1] / 4.0]);
                        assert!(dist(centre, v.landmarks[0]) < 1e-5, "world {w}: {centre:?} vs {:?}", v.landmarks);
                    }
                    Task::Line => {
                        assert!(dist(slots[0], v.landmarks[0]) < 1e-6 && dist(slots[3], v.landmarks[1]) < 1e-5);
                    }
                    _ => {}
                }
                seen.extend_from_slice(v.landmarks);
            }
            seen.dedup();
            assert_eq!(seen.len(), 5 * want, "{task}: the worlds' landmarks differ");
            env.reset_all();
        }
    }
    assert_eq!(Task::Line.scenario().agent_radius(), 0.03);
    assert_eq!(Task::Formation.scenario().agent_radius(), 0.05);
}

#[test]
fn observation_modes_have_the_documented_layout() {
    let cfg = EnvConfig { nbd_dist: 1.0, max_nbd_entities: 3, ..EnvConfig::new(Task::Target, 3, 2) };
    let mut env = VecEnv::new(&cfg, 0, 0, 1).unwrap();
    let init = WorldInit {
        pos: vec![[0.0, 0.0], [0.5, 0.0], [3.0, 0.0]],
        vel: vec![[0.1, 0.2], [0.0; 2], [0.0; 2]],
        goals: vec![[0.0, 0.3], [0.0, -2.0], [3.0, 0.9]],
        obstacles: vec![[0.0, -0.2], [-5.0, 0.0]],
    };
    env.set_world(0, &init).unwrap();
    assert_eq!(env.obs_dim(ObsMode::Local), 6);
    assert_eq!(env.obs_dim(ObsMode::Global), 6 + 2 * (2 + 2 + 2));
    assert_eq!(env.obs_dim(ObsMode::Neighbourhood), 6 + 6);
    let mut g = vec![0.0; 3 * 18];
    env.obs(ObsMode::Global, &mut g);
    let approx = |a: &[f32], b: &[f32]| a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-6);
    // Agent 0: local, other agents, other goals, obstacles.
    let want0 = [0.1, 0.2, 0.0, 0.0, 0.0, 0.3, 0.5, 0.0, 3.0, 0.0, 0.0, -2.0, 3.0, 0.9, 0.0, -0.2, -5.0, 0.0];
    assert!(approx(&g[..18], &want0), "{:?}", &g[..18]);
    // Without goals (the authors' global observation): local, other agents, obstacles.
    assert_eq!(env.obs_dim(ObsMode::GlobalNoGoals), 6 + 2 * (2 + 2));
    let mut ng = vec![0.0; 3 * 14];
    env.obs(ObsMode::GlobalNoGoals, &mut ng);
    let want0 = [0.1, 0.2, 0.0, 0.0, 0.0, 0.3, 0.5, 0.0, 3.0, 0.0, 0.0, -0.2, -5.0, 0.0];
    assert!(approx(&ng[..14], &want0), "{:?}", &ng[..14]);
    // Agent 2: agents 0 and 1, then the obstacles, relative to (3, 0).
    let want2 = [-3.0, 0.0, -2.5, 0.0, -3.0, -0.2, -8.0, 0.0];
    assert!(approx(&ng[28 + 6..42], &want2), "{:?}", &ng[34..42]);
    let mut nb = vec![0.0; 3 * 12];
    env.obs(ObsMode::Neighbourhood, &mut nb);
    // Agent 0 within 1.0: obstacle (0.2), agent 1 (0.5); nothing else: zero padded.
    assert!(approx(&nb[6..12], &[0.0, -0.2, 0.5, 0.0, 0.0, 0.0]), "{:?}", &nb[6..12]);
    // Agent 2 senses only its goal... which is its own, so excluded: all zero.
    assert!(approx(&nb[24 + 6..36], &[0.0; 6]), "{:?}", &nb[30..36]);
    // Agent 1 within 1.0: agent 0 (0.5), obstacle (0.54), goal 0 (0.58); cap 3 drops nothing closer.
    assert!(approx(&nb[12 + 6..24], &[-0.5, 0.0, -0.5, -0.2, -0.5, 0.3]), "{:?}", &nb[18..24]);
}

#[test]
fn obstacle_count_is_drawn_per_episode_over_the_whole_range() {
    let cfg = EnvConfig { obstacles_min: 0, obstacles_max: 10, ..EnvConfig::default() };
    let mut env = VecEnv::new(&cfg, 3, 0, 8).unwrap();
    let mut seen = [0usize; 11];
    for _ in 0..40 {
        for w in 0..8 {
            seen[env.obstacles(w)] += 1;
            assert_eq!(env.world(w).obstacle_x.len(), env.obstacles(w));
        }
        env.reset_all();
    }
    assert!(seen.iter().all(|&c| c > 0), "every count 0..=10 appears: {seen:?}");
}

#[test]
fn crowded_worlds_spawn_in_bounded_time() {
    // The paper geometry cannot fit 100 goals apart from 100 obstacles in
    // 0.8 * [-1, 1]^2 reliably; spawning still ends and reports overlaps.
    let cfg = EnvConfig::new(Task::Target, 100, 100);
    let env = VecEnv::new(&cfg, 0, 0, 2).unwrap();
    for w in 0..2 {
        let v = env.world(w);
        assert!(v.pos_x.iter().chain(v.target_x).all(|x| x.is_finite()));
        assert!(env.spawn_overlaps(w) < 100);
    }
    let spread = EnvConfig { spawn_scale: (100.0f32 / 3.0).sqrt(), ..cfg };
    let env = VecEnv::new(&spread, 0, 0, 2).unwrap();
    assert_eq!(env.spawn_overlaps(0) + env.spawn_overlaps(1), 0);
}

#[test]
fn a_spawn_scale_mix_gives_each_world_its_own_density_and_evaluations_none() {
    let cfg = EnvConfig { spawn_scale_mix: vec![1.0, 0.3], ..EnvConfig::new(Task::Target, 20, 0) };
    cfg.validate().unwrap();
    let mut env = VecEnv::new(&cfg, 7, 0, 4).unwrap();
    env.reset_all();
    let extent = |env: &VecEnv, w: usize| {
        let v = env.world(w);
        v.pos_x.iter().chain(v.pos_y.iter()).fold(0.0f32, |a, &x| a.max(x.abs()))
    };
    for w in 0..4 {
        let e = extent(&env, w);
        if w % 2 == 1 {
            // Agents spawn in [-s, s]^2.
            assert!(e <= 0.3 + 1e-6, "world {w} spawns at 0.3: {e}");
        } else {
            assert!(e > 0.5, "world {w} spawns at 1: {e}");
        }
    }
    assert_eq!(cfg.spawn_scale_of(3), 0.3);
    assert_eq!(cfg.with_paper_reward().spawn_scale_of(3), 1.0);
    // Switched-off shapings stay out of saved configs; switched on, they round-trip.
    let text = serde_json::to_string(&EnvConfig::default()).unwrap();
    for field in
        ["spawn_scale_mix", "obstacle_penalty", "margin_waived_at_goal", "agent_margin_waiver", "penalties_own"]
    {
        assert!(!text.contains(field), "{field} in {text}");
    }
    let on = EnvConfig {
        obstacle_penalty: Some(3.0),
        margin_waived_at_goal: true,
        agent_margin_waiver: 0.1,
        penalties_own: true,
        ..cfg.clone()
    };
    assert_eq!(EnvConfig::from_json_str(&serde_json::to_string(&on).unwrap()).unwrap(), on);
    let bad = EnvConfig { spawn_scale_mix: vec![1.0, -1.0], ..EnvConfig::default() };
    assert!(bad.validate().unwrap_err().to_string().contains("spawn_scale_mix"));
}

#[test]
fn an_obstacle_penalty_of_its_own_prices_obstacles_apart_from_agents() {
    // As in the margin test: agents 0 and 1 a near miss 0.12 apart, agent 2 resting 0.13
    // from an obstacle; linear margin 0.04, collision penalty 5.
    let reward = |obstacle_penalty: Option<f32>| {
        let init = WorldInit {
            pos: vec![[0.0, 0.0], [0.12, 0.0], [0.6, -0.6]],
            vel: vec![[0.0; 2]; 3],
            goals: vec![[-1.0, 0.0], [1.0, 0.0], [-1.0, -1.0]],
            obstacles: vec![[0.6, -0.47]],
        };
        let cfg = EnvConfig {
            collision_margin: 0.04,
            margin_shape: MarginShape::Linear,
            obstacle_penalty,
            ..EnvConfig::new(Task::Target, 3, 1)
        };
        cfg.validate().unwrap();
        let mut env = VecEnv::new(&cfg, 0, 0, 1).unwrap();
        env.set_world(0, &init).unwrap();
        let mut r = vec![0.0; 3];
        env.step(&[0, 0, 0], &mut r);
        r[0]
    };
    let same = reward(None);
    assert_eq!(reward(Some(5.0)).to_bits(), same.to_bits(), "the task's own penalty: the same reward");
    // Obstacles free: the quarter-weight obstacle near miss (5 * 0.25) is no longer paid.
    assert!((reward(Some(0.0)) - same - 1.25).abs() < 1e-3);
    // Obstacles at 25: four times that.
    assert!((same - reward(Some(25.0)) - 5.0).abs() < 1e-3);
    let bad = EnvConfig { obstacle_penalty: Some(-1.0), ..EnvConfig::default() };
    assert!(bad.validate().unwrap_err().to_string().contains("obstacle_penalty"));
    let shaped = EnvConfig { obstacle_penalty: Some(2.0), ..EnvConfig::default() };
    assert_eq!(shaped.with_paper_reward(), EnvConfig::default());
}
