//! Replays of random crowded Target episodes against a literal f64
//! transcription of docs/REFERENCE.md's physics, rewards and counters (entity
//! list agents, goals, obstacles; every pair a < b; no cutoff, no grid).
//! Covers agent counts beyond the recorded fixture, including worlds large
//! enough for the grid code paths.

use rand::{Rng, SeedableRng};
use world_server::replay::{self, ReplayAgent, ReplayInput, ReplayObstacle, ReplayOutput, ReplayStep};
use world_server::Task;

#[derive(Clone, Copy)]
struct Ent {
    p: [f64; 2],
    v: [f64; 2],
    size: f64,
    movable: bool,
    collide: bool,
}

/// docs/REFERENCE.md "Physics" and "Target task", written out directly in f64.
fn reference(input: &ReplayInput) -> ReplayOutput {
    let n = input.agents.len();
    let mut ents: Vec<Ent> = Vec::new();
    for a in &input.agents {
        ents.push(Ent { p: a.pos, v: a.vel, size: 0.05, movable: true, collide: true });
    }
    for a in &input.agents {
        ents.push(Ent { p: a.goal, v: [0.0; 2], size: 0.05, movable: false, collide: false });
    }
    for o in &input.obstacles {
        ents.push(Ent { p: o.pos, v: [0.0; 2], size: 0.05, movable: false, collide: true });
    }
    let (mut acol, mut ocol, mut reached) = (vec![0u32; n], vec![0u32; n], vec![false; n]);
    let mut out = ReplayOutput::default();
    let dist = |a: [f64; 2], b: [f64; 2]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
    for acts in &input.actions {
        let mut f = vec![[0.0f64; 2]; ents.len()];
        for (i, &a) in acts.iter().enumerate() {
            let u = [[0.0, 0.0], [1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]][a as usize];
            f[i] = [u[0] * 5.0, u[1] * 5.0];
        }
        for a in 0..ents.len() {
            for b in a + 1..ents.len() {
                let (ea, eb) = (ents[a], ents[b]);
                if !(ea.collide && eb.collide) || !(ea.movable || eb.movable) {
                    continue;
                }
                let d = [ea.p[0] - eb.p[0], ea.p[1] - eb.p[1]];
                let dd = (d[0] * d[0] + d[1] * d[1]).sqrt();
                let k = 1e-3;
                let pen = (1.0 + (-(dd - (ea.size + eb.size)) / k).exp()).ln() * k;
                let force = [100.0 * d[0] / dd * pen, 100.0 * d[1] / dd * pen];
                if ea.movable {
                    f[a] = [f[a][0] + force[0], f[a][1] + force[1]];
                }
                if eb.movable {
                    f[b] = [f[b][0] - force[0], f[b][1] - force[1]];
                }
            }
        }
        for (e, fe) in ents.iter_mut().zip(&f) {
            if !e.movable {
                continue;
            }
            e.v = [e.v[0] * 0.75 + fe[0] * 0.1, e.v[1] * 0.75 + fe[1] * 0.1];
            let s = (e.v[0] * e.v[0] + e.v[1] * e.v[1]).sqrt();
            if s > 2.0 {
                e.v = [e.v[0] / s * 2.0, e.v[1] / s * 2.0];
            }
            e.p = [e.p[0] + e.v[0] * 0.1, e.p[1] + e.v[1] * 0.1];
        }
        let mut team = 0.0;
        for i in 0..n {
            let dg = dist(ents[i].p, ents[n + i].p);
            let mut r = if dg < 0.05 { 5.0 } else { -dg };
            reached[i] |= dg < 0.05;
            for j in (0..n).filter(|&j| j != i) {
                if dist(ents[i].p, ents[j].p) < 0.1 {
                    r -= 5.0;
                    acol[i] += 1;
                }
            }
            if (2 * n..ents.len()).any(|o| dist(ents[i].p, ents[o].p) < 0.1) {
                r -= 5.0;
                ocol[i] += 1;
            }
            team += r;
        }
        out.steps.push(ReplayStep {
            pos: ents[..n].iter().map(|e| e.p).collect(),
            vel: ents[..n].iter().map(|e| e.v).collect(),
            reward: vec![team; n],
            agent_collisions: acol.clone(),
            obstacle_collisions: ocol.clone(),
            reached: reached.clone(),
        });
    }
    out
}

/// A random crowded episode, spawned like the authors' env (agents apart
/// from obstacles and from each other), with random actions. Overlapping
/// starts at rest are avoided on purpose: the contact model then moves an
/// agent to exactly the contact distance, where a collision test at 0.1 is
/// decided by rounding (f32 and f64 may disagree).
fn random_input(rng: &mut rand_pcg::Pcg64Mcg, n: usize, m: usize, half: f64) -> ReplayInput {
    let mut p = || [rng.random_range(-half..half), rng.random_range(-half..half)];
    let far = |q: [f64; 2], others: &[[f64; 2]]| {
        others.iter().all(|o| ((q[0] - o[0]).powi(2) + (q[1] - o[1]).powi(2)).sqrt() >= 0.1)
    };
    let obstacles: Vec<[f64; 2]> = (0..m).map(|_| p()).collect();
    let mut placed: Vec<[f64; 2]> = Vec::new();
    while placed.len() < n {
        let q = p();
        if far(q, &obstacles) && far(q, &placed) {
            placed.push(q);
        }
    }
    let agents = placed.iter().map(|&pos| ReplayAgent { pos, vel: [0.0; 2], goal: p() }).collect();
    let obstacles = obstacles.into_iter().map(|pos| ReplayObstacle { pos }).collect();
    let actions = (0..25).map(|_| (0..n).map(|_| rng.random_range(0..5u8)).collect()).collect();
    ReplayInput { scenario: Task::Target, agents, obstacles, actions }
}

#[test]
fn replays_match_a_literal_reference_on_random_crowded_episodes() {
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(77);
    let mut compared = 0;
    let mut events = (0u32, 0u32, 0usize);
    for &(n, m, half) in
        &[(1usize, 0usize, 0.3f64), (2, 1, 0.2), (4, 3, 0.5), (7, 5, 0.4), (12, 10, 0.6), (30, 20, 0.9)]
    {
        for _ in 0..4 {
            let mut input = random_input(&mut rng, n, m, half);
            if n >= 2 {
                // A goal next to agent 1 (not at exactly 0.05 from any reachable spot:
                // a distance exactly at the threshold may round either way in f32).
                let p1 = input.agents[1].pos;
                input.agents[1].goal = [p1[0] + 0.013, p1[1] - 0.007];
                input.agents[0].vel = [1.5, -0.5];
            }
            let want = reference(&input);
            let got = replay::run(&input).unwrap();
            let bad = replay::compare(&got, &want);
            assert!(bad.is_empty(), "N={n} M={m}: {}", bad.join("\n"));
            let last = want.steps.last().unwrap();
            events.0 += last.agent_collisions.iter().sum::<u32>();
            events.1 += last.obstacle_collisions.iter().sum::<u32>();
            events.2 += last.reached.iter().filter(|&&r| r).count();
            compared += 1;
        }
    }
    assert_eq!(compared, 24);
    // The episodes exercised every counter.
    assert!(events.0 > 20 && events.1 > 20 && events.2 > 5, "{events:?}");
}

/// Like [`random_input`] with the authors' spawn boxes (agents in
/// `[-1, 1]^2`, obstacles and goals in `0.8 [-1, 1]^2`).
fn authors_input(rng: &mut rand_pcg::Pcg64Mcg, n: usize, m: usize) -> ReplayInput {
    let mut input = random_input(rng, n, m, 0.8);
    for a in input.agents.iter_mut() {
        loop {
            let q = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
            if input.obstacles.iter().all(|o| ((q[0] - o.pos[0]).powi(2) + (q[1] - o.pos[1]).powi(2)).sqrt() >= 0.1) {
                a.pos = q;
                break;
            }
        }
    }
    input
}

#[test]
fn f32_worlds_track_the_reference_at_paper_sizes() {
    // At N = 3 the f32 worlds stay within the replay tolerance; dense
    // contacts at larger N can drift past 1e-4 in f32 (hence f64 replays).
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(4321);
    for _ in 0..50 {
        let input = authors_input(&mut rng, 3, 3);
        let bad = replay::compare(&replay::run_f32(&input).unwrap(), &reference(&input));
        assert!(bad.is_empty(), "{}", bad.join("\n"));
    }
}

/// Drift survey (not a check): `cargo test --release --test reference_sim -- --ignored --nocapture`.
#[test]
#[ignore]
fn error_survey() {
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(1234);
    for &(n, m) in &[(3usize, 3usize), (4, 3), (7, 5), (10, 10), (20, 10)] {
        let (mut worst32, mut worst64, mut fails32, mut fails64) = (0.0f64, 0.0f64, 0, 0);
        for _ in 0..200 {
            let input = authors_input(&mut rng, n, m);
            let want = reference(&input);
            for (f64_path, worst, fails) in [(false, &mut worst32, &mut fails32), (true, &mut worst64, &mut fails64)] {
                let got = if f64_path { replay::run(&input) } else { replay::run_f32(&input) }.unwrap();
                for (g, e) in got.steps.iter().zip(&want.steps) {
                    for k in 0..n {
                        for c in 0..2 {
                            *worst =
                                worst.max((g.pos[k][c] - e.pos[k][c]).abs()).max((g.vel[k][c] - e.vel[k][c]).abs());
                        }
                    }
                }
                *fails += !replay::compare(&got, &want).is_empty() as usize;
            }
        }
        eprintln!("N={n} M={m}: f32 worst {worst32:.1e}, failing {fails32}/200; f64 worst {worst64:.1e}, failing {fails64}/200");
    }
}
