//! Stand-ins for the world and the network, small enough to check exactly,
//! that still exercise every message path of the runtime: a toy world whose
//! "physics" moves agents by their actions, and a toy brain whose "GNN layer"
//! mixes its own state with the sum of its sensed neighbours' messages.
//! [`reference_actions`] computes the same brain centrally for all agents, so
//! tests can compare what the swarm did with what it should have done.

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use shm_types::payload::*;

use crate::agent::{AgentBrain, Inbox, StepCtx};
use crate::sensing::{Senses, WorldSensors, WorldSnapshot};
use crate::world::WorldSim;

/// Unit direction of a discrete action (0 no-op, 1 +x, 2 -x, 3 +y, 4 -y).
pub fn action_dir(a: u32) -> [f32; 2] {
    match a {
        1 => [1.0, 0.0],
        2 => [-1.0, 0.0],
        3 => [0.0, 1.0],
        4 => [0.0, -1.0],
        _ => [0.0, 0.0],
    }
}

/// K toy worlds: agents move 0.1 per step in the direction of their action.
#[derive(Clone, Debug)]
pub struct ToyWorld {
    k: usize,
    n: usize,
    m: usize,
    scale: f32,
    len: usize,
    seed: u64,
    pos: Vec<[f32; 2]>,
    vel: Vec<[f32; 2]>,
    goal: Vec<[f32; 2]>,
    obstacle: Vec<[f32; 2]>,
    reached: Vec<Option<usize>>,
    step: usize,
    team_return: f64,
    collisions: f64,
}

impl ToyWorld {
    /// `worlds` worlds of `agents` agents and `obstacles` obstacles, `episode_len` steps.
    pub fn new(worlds: usize, agents: usize, obstacles: usize, episode_len: usize, seed: u64) -> Self {
        ToyWorld {
            scale: 1.0,
            k: worlds,
            n: agents,
            m: obstacles,
            len: episode_len,
            seed,
            pos: vec![[0.0; 2]; worlds * agents],
            vel: vec![[0.0; 2]; worlds * agents],
            goal: vec![[0.0; 2]; worlds * agents],
            obstacle: vec![[0.0; 2]; worlds * obstacles],
            reached: vec![None; worlds * agents],
            step: 0,
            team_return: 0.0,
            collisions: 0.0,
        }
    }
}

impl ToyWorld {
    /// Spreads every position by `scale` (positions uniform in `scale * [-1, 1]^2`):
    /// `sqrt(N / 3)` keeps the density of 3 agents in `[-1, 1]^2` for any N.
    pub fn with_scale(mut self, scale: f32) -> Self {
        self.scale = scale;
        self
    }
}

fn dist(a: [f32; 2], b: [f32; 2]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

impl WorldSim for ToyWorld {
    fn worlds(&self) -> usize {
        self.k
    }
    fn agents(&self) -> usize {
        self.n
    }
    fn obstacles(&self) -> usize {
        self.m
    }
    fn episode_len(&self) -> usize {
        self.len
    }
    fn reset(&mut self, episode: u64) {
        let mut rng = Pcg64Mcg::seed_from_u64(self.seed ^ episode.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let sc = self.scale;
        let mut u = || [sc * rng.random_range(-1.0f32..1.0), sc * rng.random_range(-1.0f32..1.0)];
        for p in self.pos.iter_mut() {
            *p = u();
        }
        for g in self.goal.iter_mut() {
            let v = u();
            *g = [0.8 * v[0], 0.8 * v[1]];
        }
        for o in self.obstacle.iter_mut() {
            let v = u();
            *o = [0.8 * v[0], 0.8 * v[1]];
        }
        self.vel.fill([0.0; 2]);
        self.reached.fill(None);
        self.step = 0;
        self.team_return = 0.0;
        self.collisions = 0.0;
    }
    fn snapshot(&self, w: usize, out: &mut WorldSnapshot) {
        let (a, b) = (w * self.n, (w + 1) * self.n);
        out.pos.clear();
        out.pos.extend_from_slice(&self.pos[a..b]);
        out.vel.clear();
        out.vel.extend_from_slice(&self.vel[a..b]);
        out.goal.clear();
        out.goal.extend_from_slice(&self.goal[a..b]);
        out.targets.clear();
        out.targets.extend_from_slice(&self.goal[a..b]);
        out.obstacles.clear();
        out.obstacles.extend_from_slice(&self.obstacle[w * self.m..(w + 1) * self.m]);
    }
    fn step(&mut self, actions: &[u32], rewards: &mut [f32]) {
        for (x, &a) in actions.iter().enumerate() {
            let d = action_dir(a);
            self.vel[x] = [d[0], d[1]];
            self.pos[x] = [self.pos[x][0] + 0.1 * d[0], self.pos[x][1] + 0.1 * d[1]];
        }
        self.step += 1;
        for w in 0..self.k {
            let mut team = 0.0f32;
            for i in 0..self.n {
                let x = w * self.n + i;
                let d = dist(self.pos[x], self.goal[x]);
                let mut r = if d < 0.1 { 5.0 } else { -d };
                if d < 0.1 && self.reached[x].is_none() {
                    self.reached[x] = Some(self.step);
                }
                for j in 0..self.n {
                    if j != i && dist(self.pos[x], self.pos[w * self.n + j]) < 0.1 {
                        r -= 1.0;
                        self.collisions += 1.0;
                    }
                }
                rewards[x] = r;
                team += r;
            }
            for i in 0..self.n {
                rewards[w * self.n + i] = team; // shared reward
            }
            self.team_return += team as f64;
        }
    }
    fn episode_metrics(&self) -> EpisodeMetrics {
        let k = self.k.max(1) as f64;
        let t: f64 = self.reached.iter().map(|r| r.map_or(1.0, |s| s as f64 / self.len as f64)).sum::<f64>()
            / self.reached.len().max(1) as f64;
        let s = (0..self.k).filter(|&w| self.reached[w * self.n..(w + 1) * self.n].iter().all(|r| r.is_some())).count();
        EpisodeMetrics {
            reward: (self.team_return / k) as f32,
            time_fraction: t as f32,
            collisions: (self.collisions / k) as f32,
            success_percent: 100.0 * s as f32 / k as f32,
            ..Default::default()
        }
    }
}

/// Round-0 message of an agent in world `w` from its packet:
/// `[g_i - p_i, #goals, #obstacles / 10, v_i.x, #agents, 0...]`.
pub fn toy_initial(w: usize, s: &Senses) -> [f32; MSG_WIDTH] {
    let me = s.me(w);
    let (p, g) = (me.pos, me.goal);
    let mut h = [0.0; MSG_WIDTH];
    h[0] = g[0] - p[0];
    h[1] = g[1] - p[1];
    h[2] = s.goals(w).len() as f32;
    h[3] = s.obstacles(w).len() as f32 * 0.1;
    h[4] = me.vel[0];
    h[5] = s.agents(w).len() as f32;
    h
}

/// Toy "GNN layer": `h' = 0.5 h + 0.25 * sum over sensed j (in ascending order) of m_j`.
pub fn toy_layer<'a>(
    own: &[f32; MSG_WIDTH],
    neighbours: impl Iterator<Item = &'a [f32; MSG_WIDTH]>,
) -> [f32; MSG_WIDTH] {
    let mut sum = [0.0f32; MSG_WIDTH];
    for m in neighbours {
        for c in 0..MSG_WIDTH {
            sum[c] += m[c];
        }
    }
    let mut out = [0.0; MSG_WIDTH];
    for c in 0..MSG_WIDTH {
        out[c] = 0.5 * own[c] + 0.25 * sum[c];
    }
    out
}

/// Toy actor: the axis direction of `(h_0 + b_0, h_1 + b_1)`; a log-probability that depends on `h`.
pub fn toy_action(h: &[f32; MSG_WIDTH], bias: [f32; 2]) -> ActionRow {
    let (x, y) = (h[0] + bias[0], h[1] + bias[1]);
    let action = if x.abs() >= y.abs() {
        if x >= 0.0 {
            1
        } else {
            2
        }
    } else if y >= 0.0 {
        3
    } else {
        4
    };
    let logp = -1.0 - 0.01 * h.iter().map(|v| v.abs()).sum::<f32>();
    ActionRow { action, logp }
}

/// The toy brain: `rounds` message rounds; weights are `[b_0, b_1]`, the actor's bias.
#[derive(Clone, Debug)]
pub struct ToyBrain {
    rounds: usize,
    bias: [f32; 2],
    /// Weight version loaded last.
    pub version: u64,
    own: Vec<[f32; MSG_WIDTH]>,
}

impl ToyBrain {
    /// A toy brain with `rounds` message rounds and zero bias.
    pub fn new(rounds: usize) -> Self {
        ToyBrain { rounds, bias: [0.0; 2], version: 0, own: Vec::new() }
    }

    fn next(&self, w: usize, ctx: &StepCtx, inbox: &Inbox) -> [f32; MSG_WIDTH] {
        toy_layer(
            &self.own[w],
            ctx.senses.agents(w).iter().filter_map(|j| inbox.get(j.index as usize, w).map(|m| &m.h)),
        )
    }
}

impl AgentBrain for ToyBrain {
    fn rounds(&self) -> usize {
        self.rounds
    }
    fn begin_episode(&mut self, ctx: &StepCtx) {
        self.own = vec![[0.0; MSG_WIDTH]; ctx.worlds()];
    }
    fn message(&mut self, round: usize, ctx: &StepCtx, inbox: &Inbox, out: &mut [MessageRow]) {
        for w in 0..ctx.worlds() {
            let h = if round == 0 { toy_initial(w, ctx.senses) } else { self.next(w, ctx, inbox) };
            self.own[w] = h;
            out[w].h = h;
        }
    }
    fn act(&mut self, ctx: &StepCtx, inbox: &Inbox, out: &mut [ActionRow]) {
        for w in 0..ctx.worlds() {
            let h = if self.rounds == 0 { toy_initial(w, ctx.senses) } else { self.next(w, ctx, inbox) };
            out[w] = toy_action(&h, self.bias);
        }
    }
    fn load_weights(&mut self, version: u64, params: &[f32]) -> Result<(), String> {
        if params.len() != 2 {
            return Err(format!("toy brain takes 2 weights, got {}", params.len()));
        }
        self.bias = [params[0], params[1]];
        self.version = version;
        Ok(())
    }
}

/// The toy brain computed centrally for every agent of every world: what the
/// swarm must produce for these worlds (`actions[w * N + i]`), every agent alive.
pub fn reference_actions(rho: f32, rounds: usize, bias: [f32; 2], worlds: &[WorldSnapshot]) -> Vec<ActionRow> {
    let k = worlds.len();
    let agents = worlds.first().map_or(0, |w| w.pos.len());
    let alive = vec![true; agents];
    let (mut items, mut union) = (Vec::new(), Vec::new());
    let senses: Vec<Senses> = (0..agents)
        .map(|i| {
            WorldSensors::packet(i, worlds, &alive, &vec![0; agents], false, rho, &mut items, &mut union);
            let mut s = Senses::default();
            s.load(&items, k, agents).expect("a packet of WorldSensors is well formed");
            s
        })
        .collect();
    // h[i][w]
    let mut h: Vec<Vec<[f32; MSG_WIDTH]>> =
        (0..agents).map(|i| (0..k).map(|w| toy_initial(w, &senses[i])).collect()).collect();
    for _ in 1..=rounds {
        let next: Vec<Vec<[f32; MSG_WIDTH]>> = (0..agents)
            .map(|i| {
                (0..k)
                    .map(|w| toy_layer(&h[i][w], senses[i].agents(w).iter().map(|j| &h[j.index as usize][w])))
                    .collect()
            })
            .collect();
        h = next;
    }
    let mut out = vec![ActionRow::default(); k * agents];
    for w in 0..k {
        for i in 0..agents {
            out[w * agents + i] = toy_action(&h[i][w], bias);
        }
    }
    out
}
