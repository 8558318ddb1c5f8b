//! The agent-entity graph with one node per entity, as PyTorch Geometric
//! reads it (`x`, `edge_index`, `edge_attr`, `batch`).
//!
//! The network's [`GraphBatch`] is CSR over the receiving agents and names
//! a sender only when it is an agent (goals and obstacles travel as a type
//! code). For a graph library every sender must be a node, so this module
//! gives every entity of every world a node:
//! - world `w`'s nodes are `ptr[w] .. ptr[w + 1]`: its N agents (local 0..N),
//!   its N goal entities (N..2N), its M obstacles of this episode (2N..2N+M);
//! - node features ([`NODE_DIM`] = 9): `[v (2), p (2), g (2), one-hot type
//!   (agent, goal, obstacle)]` with `g` an agent's assigned goal, and for
//!   goals and obstacles `v = 0`, `g = p` (the convention of the edge features);
//! - edges are exactly the [`GraphBatch`]'s, in its order (grouped by
//!   receiver): `edge_index[0]` the sender node, `edge_index[1]` the receiving
//!   agent's node; `edge_attr` ([`EDGE_DIM`] = 7) `[v_j - v_i, p_j - p_i,
//!   g_j - p_i, |p_j - p_i|]`, the network's per-edge input.
//!
//! The sender of a goal or obstacle edge is recovered exactly: the edge's
//! `p_j - p_i` is the same f32 subtraction the graph builder made, so the
//! entity whose position gives bit-identical differences is the sender.

use shm_types::graph::NOT_AGENT;
use shm_types::{GraphBatch, EDGE_FEAT_DIM, TYPE_AGENT, TYPE_GOAL, TYPE_OBSTACLE};
use world_server::VecEnv;

/// Width of a node's features: `[v (2), p (2), g (2), one-hot type (3)]`.
pub const NODE_DIM: usize = 9;
/// Width of an edge's features: `[v_j - v_i, p_j - p_i, g_j - p_i, |p_j - p_i|]`.
pub const EDGE_DIM: usize = EDGE_FEAT_DIM + 1;

/// The graph of K worlds with one node per entity (module docs).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EntityGraph {
    /// `[P, NODE_DIM]` node features, P = sum over worlds of 2N + M.
    pub x: Vec<[f32; NODE_DIM]>,
    /// `[K + 1]` first node of each world (`ptr[K] = P`).
    pub ptr: Vec<i64>,
    /// `[P]` world of each node (PyTorch Geometric's `batch`).
    pub batch: Vec<i64>,
    /// `[2, E]` row-major: senders (`0..E`), then receivers (`E..2E`).
    pub edge_index: Vec<i64>,
    /// `[E, EDGE_DIM]` edge features.
    pub edge_attr: Vec<[f32; EDGE_DIM]>,
}

impl EntityGraph {
    /// Number of edges.
    pub fn edges(&self) -> usize {
        self.edge_attr.len()
    }
}

fn one_hot(ty: u8) -> [f32; 3] {
    let mut h = [0.0; 3];
    h[ty as usize] = 1.0;
    h
}

/// Builds `out` from the worlds' current state and their graph `g`
/// (built by [`VecEnv::build_graph`] on that same state).
pub fn from_graph(env: &VecEnv, g: &GraphBatch, out: &mut EntityGraph) -> Result<(), String> {
    let (k, n) = (env.worlds(), env.agents());
    if g.worlds != k || g.agents != n || g.offsets.len() != k * n + 1 {
        return Err(format!(
            "entity graph: graph of {} x {} worlds x agents, worlds are {k} x {n}",
            g.worlds, g.agents
        ));
    }
    out.x.clear();
    out.ptr.clear();
    out.batch.clear();
    out.edge_attr.clear();
    let e_total = g.edges();
    out.edge_index.clear();
    out.edge_index.resize(2 * e_total, 0);
    let (src_row, dst_row) = out.edge_index.split_at_mut(e_total);
    for w in 0..k {
        let v = env.world(w);
        let base = out.x.len();
        out.ptr.push(base as i64);
        let agent = one_hot(TYPE_AGENT);
        for i in 0..n {
            out.x.push([
                v.vel_x[i],
                v.vel_y[i],
                v.pos_x[i],
                v.pos_y[i],
                v.goal_x[i],
                v.goal_y[i],
                agent[0],
                agent[1],
                agent[2],
            ]);
        }
        for (ty, xs, ys) in [(TYPE_GOAL, v.target_x, v.target_y), (TYPE_OBSTACLE, v.obstacle_x, v.obstacle_y)] {
            let h = one_hot(ty);
            for (&x, &y) in xs.iter().zip(ys) {
                out.x.push([0.0, 0.0, x, y, x, y, h[0], h[1], h[2]]);
            }
        }
        out.batch.resize(out.x.len(), w as i64);
        for i in 0..n {
            let r = w * n + i;
            let (a, b) = (g.offsets[r] as usize, g.offsets[r + 1] as usize);
            for e in a..b {
                let f = &g.feat[e];
                let local = match g.src_type[e] {
                    TYPE_AGENT if g.src_agent[e] != NOT_AGENT => g.src_agent[e] as usize - w * n,
                    TYPE_GOAL => {
                        n + find_sender(v.target_x, v.target_y, v.pos_x[i], v.pos_y[i], f)
                            .ok_or_else(|| unmatched(w, i, e, "goal"))?
                    }
                    TYPE_OBSTACLE => {
                        2 * n
                            + find_sender(v.obstacle_x, v.obstacle_y, v.pos_x[i], v.pos_y[i], f)
                                .ok_or_else(|| unmatched(w, i, e, "obstacle"))?
                    }
                    t => return Err(format!("entity graph: edge {e} has entity type {t}")),
                };
                src_row[e] = (base + local) as i64;
                dst_row[e] = (base + i) as i64;
                out.edge_attr.push([f[0], f[1], f[2], f[3], f[4], f[5], g.dist[e]]);
            }
        }
    }
    out.ptr.push(out.x.len() as i64);
    Ok(())
}

fn unmatched(w: usize, i: usize, e: usize, what: &str) -> String {
    format!("entity graph: world {w}, agent {i}, edge {e}: no {what} at the edge's relative position (internal error)")
}

/// The entity among `(xs, ys)` whose position minus the receiver's `(px, py)`
/// is bit-identical to the edge's `p_j - p_i` (`f[2], f[3]`).
fn find_sender(xs: &[f32], ys: &[f32], px: f32, py: f32, f: &[f32; EDGE_FEAT_DIM]) -> Option<usize> {
    let (dx, dy) = (f[2].to_bits(), f[3].to_bits());
    xs.iter().zip(ys).position(|(&x, &y)| (x - px).to_bits() == dx && (y - py).to_bits() == dy)
}

#[cfg(test)]
mod tests {
    use super::*;
    use world_server::{EnvConfig, Task};

    /// Every edge's features follow from its two nodes' features.
    fn check(env: &VecEnv, g: &GraphBatch, eg: &EntityGraph) {
        let (k, n) = (env.worlds(), env.agents());
        assert_eq!(eg.edges(), g.edges());
        assert_eq!(eg.ptr.len(), k + 1);
        let e = eg.edges();
        for w in 0..k {
            let m = env.obstacles(w);
            assert_eq!(eg.ptr[w + 1] - eg.ptr[w], (2 * n + m) as i64);
        }
        for q in 0..e {
            let (s, d) = (eg.edge_index[q] as usize, eg.edge_index[e + q] as usize);
            let (xs, xd) = (&eg.x[s], &eg.x[d]);
            assert_eq!(eg.batch[s], eg.batch[d], "edge {q} crosses worlds");
            assert_eq!(xd[6], 1.0, "edge {q}: receiver must be an agent");
            assert_ne!(s, d);
            let a = &eg.edge_attr[q];
            let want = [xs[0] - xd[0], xs[1] - xd[1], xs[2] - xd[2], xs[3] - xd[3], xs[4] - xd[2], xs[5] - xd[3]];
            assert_eq!(&a[..6], &want[..], "edge {q}");
            let ty = (0..3).find(|&t| xs[6 + t] == 1.0).unwrap() as u8;
            assert_eq!(ty, g.src_type[q], "edge {q}: sender type");
            assert!(a[6] < env.config().sensing_radius);
        }
        // Receivers in CSR order.
        for r in 0..k * n {
            for q in g.offsets[r] as usize..g.offsets[r + 1] as usize {
                let w = r / n;
                assert_eq!(eg.edge_index[e + q], eg.ptr[w] + (r % n) as i64);
            }
        }
    }

    #[test]
    fn every_edge_maps_to_its_sender_node() {
        // Small worlds (pair scan) and large ones (grid), every task, obstacles.
        for (task, n, m, k) in [
            (Task::Target, 3, 3, 16),
            (Task::Coverage, 4, 2, 8),
            (Task::Formation, 5, 0, 8),
            (Task::Line, 6, 4, 4),
            (Task::Target, 30, 20, 2),
        ] {
            let cfg = EnvConfig { obstacles_min: 0, ..EnvConfig::new(task, n, m) };
            let mut env = VecEnv::new(&cfg, 3, 0, k).unwrap();
            let (mut g, mut eg) = (GraphBatch::default(), EntityGraph::default());
            let mut rewards = vec![0.0; k * n];
            for t in 0..30 {
                env.build_graph(&mut g);
                from_graph(&env, &g, &mut eg).unwrap();
                check(&env, &g, &eg);
                let acts: Vec<u8> = (0..k * n).map(|r| ((r * 7 + t * 3) % 5) as u8).collect();
                env.step(&acts, &mut rewards);
                if env.steps_done(0) >= cfg.episode_len {
                    env.reset_all();
                }
            }
        }
    }

    #[test]
    fn a_mismatched_graph_is_refused() {
        let env = VecEnv::new(&EnvConfig::default(), 1, 0, 2).unwrap();
        let g = GraphBatch::with_shape(1, 3);
        assert!(from_graph(&env, &g, &mut EntityGraph::default()).is_err());
    }
}
