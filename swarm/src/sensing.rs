//! Who senses whom, and the sensor packets: the world plays the sensors.
//!
//! Agent i senses entity j when `|p_j - p_i|^2 < rho^2` (docs/DESIGN.md
//! section 1), the rule of [`shm_types::edge`] that the in-process graph
//! builder applies too (both select the same edges, bit for bit); it is
//! exactly symmetric between two agents (both ends of an agent-agent edge
//! agree on whom to wait for).
//!
//! The world computes, for each agent, the list of what it senses
//! ([`WorldSensors::packet`]) and hands that agent nothing else; the agent
//! reads its packet through [`Senses`].

use shm_types::payload::*;

/// True when a point at `pj` is sensed from `pi`: `|pj - pi|^2 < rho^2`, the
/// graph's one rule ([`shm_types::edge`]). Bitwise symmetric in `pi`, `pj`.
#[inline]
pub fn senses(pi: [f32; 2], pj: [f32; 2], rho: f32) -> bool {
    shm_types::edge::senses(shm_types::edge::squared_distance(pi, pj), rho)
}

/// One world's state as the world server sees it (the simulator fills it).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct WorldSnapshot {
    /// Agent positions `[N]`.
    pub pos: Vec<[f32; 2]>,
    /// Agent velocities `[N]`.
    pub vel: Vec<[f32; 2]>,
    /// Each agent's assigned goal (Target: its own goal) `[N]`.
    pub goal: Vec<[f32; 2]>,
    /// Goal entities (Target and Coverage goals, Formation and Line slots) `[N]`.
    pub targets: Vec<[f32; 2]>,
    /// Obstacles of this world's episode `[M]`.
    pub obstacles: Vec<[f32; 2]>,
}

impl WorldSnapshot {
    /// An empty snapshot for `agents` agents.
    pub fn with_agents(agents: usize) -> Self {
        WorldSnapshot {
            pos: vec![[0.0; 2]; agents],
            vel: vec![[0.0; 2]; agents],
            goal: vec![[0.0; 2]; agents],
            targets: vec![[0.0; 2]; agents],
            obstacles: Vec::new(),
        }
    }
}

/// The world's side of sensing: builds each agent's packet from the K snapshots.
pub struct WorldSensors;

impl WorldSensors {
    /// Appends to `out` agent `me`'s packet items for all worlds of `worlds`:
    /// per world itself, then the agents (those with `alive[j]`, unless `alone`;
    /// with their board generation `gens[j]`), goal entities and obstacles
    /// within `rho`, each by ascending index. Returns the agents it senses in
    /// any world (ascending, no repeats) in `union`.
    #[allow(clippy::too_many_arguments)]
    pub fn packet(
        me: usize,
        worlds: &[WorldSnapshot],
        alive: &[bool],
        gens: &[u32],
        alone: bool,
        rho: f32,
        out: &mut Vec<SenseItem>,
        union: &mut Vec<u16>,
    ) {
        out.clear();
        union.clear();
        for (w, s) in worlds.iter().enumerate() {
            let pi = s.pos[me];
            let item = |kind, index: usize, pos, vel, goal| SenseItem {
                kind,
                world: w as u32,
                index: index as u32,
                gen: if kind == SENSE_AGENT { gens[index] } else { 0 },
                pos,
                vel,
                goal,
            };
            out.push(item(SENSE_SELF, me, pi, s.vel[me], s.goal[me]));
            if !alone {
                for j in 0..s.pos.len() {
                    if j != me && alive[j] && senses(pi, s.pos[j], rho) {
                        out.push(item(SENSE_AGENT, j, s.pos[j], s.vel[j], [0.0; 2]));
                        union.push(j as u16);
                    }
                }
            }
            for (t, &pt) in s.targets.iter().enumerate() {
                if senses(pi, pt, rho) {
                    out.push(item(SENSE_GOAL, t, pt, [0.0; 2], [0.0; 2]));
                }
            }
            for (o, &po) in s.obstacles.iter().enumerate() {
                if senses(pi, po, rho) {
                    out.push(item(SENSE_OBSTACLE, o, po, [0.0; 2], [0.0; 2]));
                }
            }
        }
        union.sort_unstable();
        union.dedup();
    }
}

/// One agent's sensor packet for all K worlds, as handed by the world.
#[derive(Clone, Debug, Default)]
pub struct Senses {
    items: Vec<SenseItem>,
    /// Per world: start of its self item, agents, goals, obstacles, end `[K][5]`.
    bounds: Vec<[u32; 5]>,
    in_union: Vec<bool>,
    gen: Vec<u32>,
    union: Vec<u16>,
}

/// A malformed sensor packet (the world and the agent disagree on the layout).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BadPacket(pub String);

impl Senses {
    /// Replaces the contents with a packet's items for `worlds` worlds of
    /// `agents` agents; checks the order the world writes them in.
    pub fn load(&mut self, items: &[SenseItem], worlds: usize, agents: usize) -> Result<(), BadPacket> {
        self.items.clear();
        self.items.extend_from_slice(items);
        self.bounds.clear();
        self.in_union.clear();
        self.in_union.resize(agents, false);
        self.gen.clear();
        self.gen.resize(agents, 0);
        self.union.clear();
        let mut at = 0usize;
        for w in 0..worlds {
            let mut b = [at as u32; 5];
            match self.items.get(at) {
                Some(it) if it.kind == SENSE_SELF && it.world as usize == w => at += 1,
                _ => return Err(BadPacket(format!("world {w}: no self item at {at}"))),
            }
            for (slot, kind) in [(1usize, SENSE_AGENT), (2, SENSE_GOAL), (3, SENSE_OBSTACLE)] {
                b[slot] = at as u32;
                while let Some(it) = self.items.get(at) {
                    if it.world as usize != w || it.kind != kind {
                        break;
                    }
                    if kind == SENSE_AGENT {
                        let j = it.index as usize;
                        if j >= agents {
                            return Err(BadPacket(format!("world {w}: agent index {j} out of range")));
                        }
                        self.in_union[j] = true;
                        self.gen[j] = it.gen;
                    }
                    at += 1;
                }
            }
            b[4] = at as u32;
            self.bounds.push(b);
        }
        if at != self.items.len() {
            return Err(BadPacket(format!("{} items left over after {worlds} worlds", self.items.len() - at)));
        }
        for (j, &u) in self.in_union.iter().enumerate() {
            if u {
                self.union.push(j as u16);
            }
        }
        Ok(())
    }

    /// Number of worlds K.
    pub fn worlds(&self) -> usize {
        self.bounds.len()
    }

    /// The agent itself in world `w`: position, velocity and assigned goal.
    pub fn me(&self, w: usize) -> &SenseItem {
        &self.items[self.bounds[w][0] as usize]
    }

    fn range(&self, w: usize, slot: usize) -> &[SenseItem] {
        let b = self.bounds[w];
        &self.items[b[slot] as usize..b[slot + 1] as usize]
    }

    /// Agents sensed in world `w` (ascending index).
    pub fn agents(&self, w: usize) -> &[SenseItem] {
        self.range(w, 1)
    }

    /// Goal entities sensed in world `w` (ascending; may include one's own).
    pub fn goals(&self, w: usize) -> &[SenseItem] {
        self.range(w, 2)
    }

    /// Obstacles sensed in world `w` (ascending).
    pub fn obstacles(&self, w: usize) -> &[SenseItem] {
        self.range(w, 3)
    }

    /// Agents sensed in at least one world (ascending): whose messages to wait for.
    pub fn union(&self) -> &[u16] {
        &self.union
    }

    /// The board generation of sensed agent `j` (see [`SenseItem::gen`]).
    pub fn generation(&self, j: usize) -> u32 {
        self.gen.get(j).copied().unwrap_or(0)
    }

    /// Every item of the packet.
    pub fn items(&self) -> &[SenseItem] {
        &self.items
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

    fn world() -> WorldSnapshot {
        WorldSnapshot {
            pos: vec![[0.0, 0.0], [0.5, 0.0], [2.0, 0.0], [0.0, 0.4]],
            vel: vec![[0.1, 0.0]; 4],
            goal: vec![[0.9, 0.0], [5.0, 5.0], [0.0, -0.2], [1.0, 0.0]],
            targets: vec![[0.9, 0.0], [5.0, 5.0], [0.0, -0.2], [1.0, 0.0]],
            obstacles: vec![[0.1, 0.1]],
        }
    }

    #[test]
    fn packets_hold_only_what_is_within_the_radius_and_alive() {
        let (mut items, mut union) = (Vec::new(), Vec::new());
        let alive = [true, true, true, false];
        WorldSensors::packet(0, &[world(), world()], &alive, &[0; 4], false, 1.0, &mut items, &mut union);
        let mut s = Senses::default();
        s.load(&items, 2, 4).unwrap();
        assert_eq!(s.worlds(), 2);
        let idx = |v: &[SenseItem]| v.iter().map(|x| x.index).collect::<Vec<_>>();
        assert_eq!(s.me(1).goal, [0.9, 0.0]);
        assert_eq!(idx(s.agents(0)), [1]); // 2 too far, 3 dead
        assert_eq!(idx(s.goals(0)), [0, 2]); // 3 exactly at rho: not sensed
        assert_eq!(idx(s.obstacles(1)), [0]);
        assert_eq!(s.union(), &[1]);
        assert_eq!(union, [1]);
        for it in s.items() {
            assert!(it.kind == SENSE_SELF || senses(s.me(it.world as usize).pos, it.pos, 1.0));
        }
        // A rejoining agent is handed no other agent.
        WorldSensors::packet(0, &[world()], &alive, &[0; 4], true, 1.0, &mut items, &mut union);
        s.load(&items, 1, 4).unwrap();
        assert!(s.agents(0).is_empty() && s.union().is_empty());
    }

    #[test]
    fn malformed_packets_are_refused() {
        let (mut items, mut union) = (Vec::new(), Vec::new());
        WorldSensors::packet(1, &[world()], &[true; 4], &[0; 4], false, 1.0, &mut items, &mut union);
        let mut s = Senses::default();
        assert!(s.load(&items, 2, 4).is_err(), "one world short");
        assert!(s.load(&items, 1, 1).is_err(), "agent index out of range");
        items.swap(0, 1);
        assert!(s.load(&items, 1, 4).is_err(), "self item not first");
    }
}
