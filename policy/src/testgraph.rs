//! Random Target-like worlds and their graphs, for tests and benchmarks while the real
//! world is elsewhere: N agents, N goals (goal i belongs to agent i), M obstacles, all at
//! `U[-1,1]^2`, agent velocities `U[-0.5,0.5]^2`; edges by the rule of
//! [`shm_types::edge`], the one the world and the agent processes apply.

use rand::Rng;
use shm_types::edge::{edge, static_entity, EntityState};
use shm_types::graph::NOT_AGENT;
use shm_types::{GraphBatch, LOCAL_OBS_DIM, TYPE_AGENT, TYPE_GOAL, TYPE_OBSTACLE};

/// Entity states of one random world.
#[derive(Clone, Debug, PartialEq)]
pub struct RandomWorld {
    /// Agent positions `[N]`.
    pub agent_pos: Vec<[f32; 2]>,
    /// Agent velocities `[N]`.
    pub agent_vel: Vec<[f32; 2]>,
    /// Goal positions `[N]` (goal i belongs to agent i).
    pub goal_pos: Vec<[f32; 2]>,
    /// Obstacle positions `[M]`.
    pub obstacle_pos: Vec<[f32; 2]>,
}

fn u2(rng: &mut impl Rng, half: f32) -> [f32; 2] {
    [rng.random_range(-half..half), rng.random_range(-half..half)]
}

impl RandomWorld {
    /// Samples a world with `agents` agents and goals and `obstacles` obstacles.
    pub fn sample(rng: &mut impl Rng, agents: usize, obstacles: usize) -> Self {
        RandomWorld {
            agent_pos: (0..agents).map(|_| u2(rng, 1.0)).collect(),
            agent_vel: (0..agents).map(|_| u2(rng, 0.5)).collect(),
            goal_pos: (0..agents).map(|_| u2(rng, 1.0)).collect(),
            obstacle_pos: (0..obstacles).map(|_| u2(rng, 1.0)).collect(),
        }
    }

    /// Number of agents.
    pub fn agents(&self) -> usize {
        self.agent_pos.len()
    }

    /// Appends the local observations `[N, 6]` = `[v_i, p_i, g_i - p_i]`.
    pub fn push_obs(&self, out: &mut Vec<f32>) {
        for i in 0..self.agents() {
            let (p, v, g) = (self.agent_pos[i], self.agent_vel[i], self.goal_pos[i]);
            out.extend_from_slice(&[v[0], v[1], p[0], p[1], g[0] - p[0], g[1] - p[1]]);
        }
        debug_assert_eq!(out.len() % LOCAL_OBS_DIM, 0);
    }

    /// Agent `i`'s `[v, p, g]` as the edge rule reads it.
    fn agent_state(&self, i: usize) -> EntityState {
        let (p, v, g) = (self.agent_pos[i], self.agent_vel[i], self.goal_pos[i]);
        [v[0], v[1], p[0], p[1], g[0], g[1]]
    }

    /// Appends this world's receivers to `g` (whose `agents` must match): an edge
    /// `j -> i` for every entity `j != i` that `i` senses ([`shm_types::edge::edge`]),
    /// in entity order agents, goals, obstacles. `instance` is this world's index in `g`.
    pub fn push_graph(&self, rho: f32, instance: usize, g: &mut GraphBatch) {
        let n = self.agents();
        assert_eq!(g.agents, n, "push_graph: agent count");
        for i in 0..n {
            let me = self.agent_state(i);
            let mut add = |src: u32, ty: u8, sender: EntityState| {
                if let Some((feat, dist)) = edge(&me, &sender, rho) {
                    g.push_edge(src, ty, feat, dist);
                }
            };
            for j in (0..n).filter(|&j| j != i) {
                add((instance * n + j) as u32, TYPE_AGENT, self.agent_state(j));
            }
            for &p in &self.goal_pos {
                add(NOT_AGENT, TYPE_GOAL, static_entity(p));
            }
            for &p in &self.obstacle_pos {
                add(NOT_AGENT, TYPE_OBSTACLE, static_entity(p));
            }
            g.end_receiver();
        }
    }
}

/// `worlds` random worlds: their local observations `[worlds * N, 6]` and their graph.
pub fn random_batch(
    rng: &mut impl Rng,
    worlds: usize,
    agents: usize,
    obstacles: usize,
    rho: f32,
) -> (Vec<f32>, GraphBatch) {
    let mut obs = Vec::with_capacity(worlds * agents * LOCAL_OBS_DIM);
    let mut g = GraphBatch::with_shape(worlds, agents);
    for w in 0..worlds {
        let world = RandomWorld::sample(rng, agents, obstacles);
        world.push_obs(&mut obs);
        world.push_graph(rho, w, &mut g);
    }
    (obs, g)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn random_batch_is_a_valid_graph_with_the_documented_features() {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(3);
        let (obs, g) = random_batch(&mut rng, 20, 3, 3, 1.0);
        g.validate().unwrap();
        assert_eq!(obs.len(), 20 * 3 * 6);
        assert!(g.edges() > 20 * 3, "expected a few edges per agent, got {}", g.edges());
        for k in 0..g.edges() {
            let f = g.feat[k];
            assert!((f[2].hypot(f[3]) - g.dist[k]).abs() < 1e-6 && g.dist[k] < 1.0);
            if g.src_type[k] != TYPE_AGENT {
                assert_eq!((f[4], f[5]), (f[2], f[3]), "goal/obstacle: g_j = p_j");
            }
        }
    }
}
