//! Who senses whom: agent i senses entity j when `|p_j - p_i| < rho`
//! (docs/DESIGN.md section 1). The test is written so that it is exactly
//! symmetric between two agents, which lets both sides of an agent-agent
//! edge agree, without talking, on whether to wait for each other's messages.

use shm_types::payload::{AgentStates, EntityStates};

/// True when a point at `pj` is sensed from `pi`: `|pj - pi|^2 < rho^2`.
/// Bitwise symmetric in `pi`, `pj` (the squared differences do not depend on the sign).
#[inline]
pub fn senses(pi: [f32; 2], pj: [f32; 2], rho: f32) -> bool {
    let dx = pj[0] - pi[0];
    let dy = pj[1] - pi[1];
    dx * dx + dy * dy < rho * rho
}

/// What one agent senses in each of the K worlds of a step, as CSR lists
/// (ascending indices), plus the union over worlds of the agents it senses.
#[derive(Clone, Debug, Default)]
pub struct Sensing {
    agent_off: Vec<u32>,
    agent_idx: Vec<u16>,
    goal_off: Vec<u32>,
    goal_idx: Vec<u16>,
    obstacle_off: Vec<u32>,
    obstacle_idx: Vec<u16>,
    in_union: Vec<bool>,
    union: Vec<u16>,
}

impl Sensing {
    /// Recomputes, keeping allocations, what agent `me` senses in every world.
    /// `frame` and `entities`: K rows; `alive[j] == 0` agents are not sensed;
    /// world w has `min(obstacles, entities[w].obstacles)` obstacles.
    #[allow(clippy::too_many_arguments)]
    pub fn compute(
        &mut self,
        me: usize,
        agents: usize,
        obstacles: usize,
        rho: f32,
        frame: &[AgentStates],
        entities: &[EntityStates],
        alive: &[u8],
    ) {
        self.agent_off.clear();
        self.agent_idx.clear();
        self.goal_off.clear();
        self.goal_idx.clear();
        self.obstacle_off.clear();
        self.obstacle_idx.clear();
        self.in_union.clear();
        self.in_union.resize(agents, false);
        self.union.clear();
        self.agent_off.push(0);
        self.goal_off.push(0);
        self.obstacle_off.push(0);
        for (w, row) in frame.iter().enumerate() {
            let pi = row.pos[me];
            for j in 0..agents {
                if j != me && alive[j] != 0 && senses(pi, row.pos[j], rho) {
                    self.agent_idx.push(j as u16);
                    if !self.in_union[j] {
                        self.in_union[j] = true;
                    }
                }
            }
            self.agent_off.push(self.agent_idx.len() as u32);
            if let Some(ent) = entities.get(w) {
                for (g, &pg) in ent.goal[..agents].iter().enumerate() {
                    if senses(pi, pg, rho) {
                        self.goal_idx.push(g as u16);
                    }
                }
                let m = (ent.obstacles as usize).min(obstacles);
                for (o, &po) in ent.obstacle[..m].iter().enumerate() {
                    if senses(pi, po, rho) {
                        self.obstacle_idx.push(o as u16);
                    }
                }
            }
            self.goal_off.push(self.goal_idx.len() as u32);
            self.obstacle_off.push(self.obstacle_idx.len() as u32);
        }
        for j in 0..agents {
            if self.in_union[j] {
                self.union.push(j as u16);
            }
        }
    }

    /// Agents sensed in world `w` (ascending).
    pub fn agents(&self, w: usize) -> &[u16] {
        &self.agent_idx[self.agent_off[w] as usize..self.agent_off[w + 1] as usize]
    }

    /// Goals sensed in world `w` (ascending; may include one's own).
    pub fn goals(&self, w: usize) -> &[u16] {
        &self.goal_idx[self.goal_off[w] as usize..self.goal_off[w + 1] as usize]
    }

    /// Obstacles sensed in world `w` (ascending).
    pub fn obstacles(&self, w: usize) -> &[u16] {
        &self.obstacle_idx[self.obstacle_off[w] as usize..self.obstacle_off[w + 1] as usize]
    }

    /// Agents sensed in at least one world (ascending): whose messages to wait for.
    pub fn union(&self) -> &[u16] {
        &self.union
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sensing_is_symmetric_between_agents() {
        let mut s = 0x1234_5678u32;
        let mut r = || {
            s ^= s << 13;
            s ^= s >> 17;
            s ^= s << 5;
            (s as f32 / u32::MAX as f32) * 2.0 - 1.0
        };
        for _ in 0..10_000 {
            let (a, b) = ([r(), r()], [r(), r()]);
            assert_eq!(senses(a, b, 0.7), senses(b, a, 0.7));
        }
    }

    #[test]
    fn lists_follow_the_radius_and_the_alive_mask() {
        let mut f = AgentStates::default();
        f.pos[0] = [0.0, 0.0];
        f.pos[1] = [0.5, 0.0];
        f.pos[2] = [2.0, 0.0];
        f.pos[3] = [0.0, 0.4];
        let mut e = EntityStates::default();
        e.goal[0] = [0.9, 0.0];
        e.goal[1] = [5.0, 5.0];
        e.goal[2] = [0.0, -0.2];
        e.goal[3] = [1.0, 0.0]; // exactly at rho: not sensed
        e.obstacle[0] = [0.1, 0.1];
        e.obstacles = 1;
        let mut s = Sensing::default();
        s.compute(0, 4, 1, 1.0, &[f], &[e], &[1, 1, 1, 0]);
        assert_eq!(s.agents(0), &[1]); // 2 too far, 3 dead
        assert_eq!(s.goals(0), &[0, 2]);
        assert_eq!(s.obstacles(0), &[0]);
        assert_eq!(s.union(), &[1]);
    }
}
