//! The batched agent-entity graph (docs/DESIGN.md section 1), as the world builds
//! it and the network reads it.
//!
//! One graph per world instance. Receivers are agents only (goals and
//! obstacles have no incoming edges). An edge `j -> i` exists when agent `i`
//! senses entity `j != i`, i.e. `|p_j - p_i| < rho`; agent-agent edges
//! therefore appear in both directions. Edges are grouped by receiver in CSR
//! form: receiver `r = w * agents + i` (world instance `w`, agent `i`) owns
//! edges `offsets[r] .. offsets[r + 1]`.
//!
//! Within one receiver the edge order is unspecified; the network must be
//! invariant to it (sum / softmax aggregation).

/// `src_agent` value of an edge whose sender is a goal or an obstacle.
pub const NOT_AGENT: u32 = u32::MAX;

/// Agent-entity graphs of `worlds` world instances with `agents` agents each.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GraphBatch {
    /// Number of world instances in the batch (B). In training batches an
    /// instance is one (time step, world) pair.
    pub worlds: usize,
    /// Agents per world instance (N); the same for every instance.
    pub agents: usize,
    /// CSR offsets over receivers, length `worlds * agents + 1`, `offsets[0] == 0`.
    pub offsets: Vec<u32>,
    /// Per edge (E): the sender's global agent index `w * agents + j` when
    /// the sender is an agent of the same instance, else [`NOT_AGENT`].
    pub src_agent: Vec<u32>,
    /// Per edge: the sender's entity type code (`TYPE_AGENT`, `TYPE_GOAL`, `TYPE_OBSTACLE`).
    pub src_type: Vec<u8>,
    /// Per edge: receiver-relative features `[v_j - v_i, p_j - p_i, g_j - p_i]`
    /// (goals and obstacles: `g_j = p_j`, `v_j = 0`).
    pub feat: Vec<[f32; crate::EDGE_FEAT_DIM]>,
    /// Per edge: the distance `|p_j - p_i|`.
    pub dist: Vec<f32>,
}

impl GraphBatch {
    /// An empty batch ready to be filled for `worlds` instances of `agents` agents.
    pub fn with_shape(worlds: usize, agents: usize) -> Self {
        let mut g = GraphBatch { worlds, agents, ..Default::default() };
        g.clear(worlds, agents);
        g
    }

    /// Empties the batch, keeping its allocations, and sets its shape.
    pub fn clear(&mut self, worlds: usize, agents: usize) {
        self.worlds = worlds;
        self.agents = agents;
        self.offsets.clear();
        self.offsets.push(0);
        self.src_agent.clear();
        self.src_type.clear();
        self.feat.clear();
        self.dist.clear();
    }

    /// Number of receivers (`worlds * agents`).
    pub fn receivers(&self) -> usize {
        self.worlds * self.agents
    }

    /// Number of edges.
    pub fn edges(&self) -> usize {
        self.dist.len()
    }

    /// Appends one edge to the receiver currently being filled.
    #[inline]
    pub fn push_edge(&mut self, src_agent: u32, src_type: u8, feat: [f32; crate::EDGE_FEAT_DIM], dist: f32) {
        self.src_agent.push(src_agent);
        self.src_type.push(src_type);
        self.feat.push(feat);
        self.dist.push(dist);
    }

    /// Closes the receiver currently being filled; call once per receiver, in order.
    #[inline]
    pub fn end_receiver(&mut self) {
        self.offsets.push(self.dist.len() as u32);
    }

    /// Appends all instances of `other` (same `agents`) after this batch's,
    /// re-basing its agent indices.
    pub fn append(&mut self, other: &GraphBatch) {
        assert_eq!(self.agents, other.agents, "GraphBatch::append: agent counts differ");
        let base_edges = self.dist.len() as u32;
        let base_agent = (self.worlds * self.agents) as u32;
        self.offsets.extend(other.offsets[1..].iter().map(|o| o + base_edges));
        self.src_agent.extend(other.src_agent.iter().map(|&s| if s == NOT_AGENT { s } else { s + base_agent }));
        self.src_type.extend_from_slice(&other.src_type);
        self.feat.extend_from_slice(&other.feat);
        self.dist.extend_from_slice(&other.dist);
        self.worlds += other.worlds;
    }

    /// Appends instance `w` of `src` (same `agents`) as this batch's next instance.
    pub fn append_instance(&mut self, src: &GraphBatch, w: usize) {
        assert_eq!(self.agents, src.agents, "GraphBatch::append_instance: agent counts differ");
        let n = src.agents;
        let (a, b) = (src.offsets[w * n] as usize, src.offsets[(w + 1) * n] as usize);
        let (dst0, src0) = (self.dist.len() as u32, src.offsets[w * n]);
        self.offsets.extend(src.offsets[w * n + 1..=(w + 1) * n].iter().map(|o| o - src0 + dst0));
        let (from, to) = ((w * n) as u32, (self.worlds * n) as u32);
        self.src_agent.extend(src.src_agent[a..b].iter().map(|&s| if s == NOT_AGENT { s } else { s - from + to }));
        self.src_type.extend_from_slice(&src.src_type[a..b]);
        self.feat.extend_from_slice(&src.feat[a..b]);
        self.dist.extend_from_slice(&src.dist[a..b]);
        self.worlds += 1;
    }

    /// Checks the structural invariants; returns a description of the first violation.
    pub fn validate(&self) -> Result<(), String> {
        let r = self.receivers();
        if self.offsets.len() != r + 1 {
            return Err(format!("offsets has {} entries, expected {}", self.offsets.len(), r + 1));
        }
        let e = self.dist.len();
        if self.src_agent.len() != e || self.src_type.len() != e || self.feat.len() != e {
            return Err("per-edge arrays differ in length".into());
        }
        if self.offsets[0] != 0 || *self.offsets.last().unwrap() as usize != e {
            return Err("offsets do not span the edges".into());
        }
        for recv in 0..r {
            let (a, b) = (self.offsets[recv] as usize, self.offsets[recv + 1] as usize);
            if a > b {
                return Err(format!("offsets decrease at receiver {recv}"));
            }
            let w = recv / self.agents.max(1);
            for k in a..b {
                let s = self.src_agent[k];
                if (s == NOT_AGENT) != (self.src_type[k] != crate::TYPE_AGENT) {
                    return Err(format!("edge {k}: src_agent and src_type disagree"));
                }
                if s != NOT_AGENT && (s as usize / self.agents != w || s as usize == recv) {
                    return Err(format!("edge {k}: sender agent {s} not a different agent of instance {w}"));
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn one(worlds: usize) -> GraphBatch {
        let mut g = GraphBatch::with_shape(worlds, 2);
        for w in 0..worlds {
            g.push_edge((w * 2 + 1) as u32, crate::TYPE_AGENT, [0.0; 6], 0.5);
            g.push_edge(NOT_AGENT, crate::TYPE_GOAL, [1.0; 6], 0.2);
            g.end_receiver();
            g.end_receiver();
        }
        g
    }

    #[test]
    fn append_rebases_agent_indices() {
        let mut a = one(1);
        a.append(&one(1));
        assert_eq!(a, one(2));
        a.validate().unwrap();
    }

    #[test]
    fn append_instance_picks_one_world() {
        let mut two = one(1);
        two.append(&one(1));
        // Make the second instance distinguishable.
        two.dist[2] = 0.9;
        let mut picked = GraphBatch::with_shape(0, 2);
        picked.append_instance(&two, 1);
        picked.append_instance(&two, 0);
        picked.validate().unwrap();
        assert_eq!(picked.worlds, 2);
        assert_eq!(picked.dist, vec![0.9, 0.2, 0.5, 0.2]);
        assert_eq!(picked.src_agent[0], 1);
        assert_eq!(picked.src_agent[2], 3);
    }

    #[test]
    fn validate_catches_self_edges() {
        let mut g = GraphBatch::with_shape(1, 2);
        g.push_edge(0, crate::TYPE_AGENT, [0.0; 6], 0.0);
        g.end_receiver();
        g.end_receiver();
        assert!(g.validate().is_err());
    }
}
