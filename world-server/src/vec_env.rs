//! [`VecEnv`]: K worlds of one run stepped together, struct-of-arrays.
//!
//! Layout: agent arrays are `[K * N]` (world-major, `w * N + i`), goal
//! entities `[K * N]`, obstacles `[K * M_max]` with a per-world count, all
//! `f32`, landmarks `[K * L]` (L = the task's [`Scenario::landmarks`]).
//! Persistent state (`State`) is kept apart from scratch memory
//! (`Scratch`); after the first step nothing is allocated in `step` or
//! `build_graph` for Target (the assignment tasks call the `lsap` solver,
//! which allocates its own small work arrays).
//!
//! The task's rules come from its [`Scenario`] (`crate::scenarios`), called
//! once per world per step; everything else here is the same for every task.

use crate::config::{ConfigError, EnvConfig};
use crate::contacts::contact_pass;
use crate::grid::{Bins, Grid};
use crate::metrics::{EpisodeMetrics, EpisodeProgress};
use crate::physics::{self, ACCEL, ACTION_DIRS, GOAL_DIST, MASS};
use crate::scenarios::{Assignment, Scenario, StepOutcome};
use crate::seeding::episode_rng;
use crate::spawn::spawn_world;
use shm_types::{GraphBatch, NUM_ACTIONS};

/// Persistent state of K worlds (struct of arrays).
#[derive(Clone, Debug, Default)]
pub(crate) struct State {
    /// Agent positions and velocities `[K * N]`.
    pub px: Vec<f32>,
    pub py: Vec<f32>,
    pub vx: Vec<f32>,
    pub vy: Vec<f32>,
    /// Position of each agent's assigned goal `[K * N]` (Target: its own goal).
    pub gx: Vec<f32>,
    pub gy: Vec<f32>,
    /// Index (within the world) of each agent's assigned goal entity `[K * N]`.
    pub assign: Vec<u32>,
    /// Contact force on each agent from the current positions `[K * N]`
    /// (applied at the next step; a function of positions only).
    pub cfx: Vec<f32>,
    pub cfy: Vec<f32>,
    /// Goal entities `[K * N]` (Target/Coverage goals, Formation/Line slots).
    pub tx: Vec<f32>,
    pub ty: Vec<f32>,
    /// Obstacles `[K * M_max]`; world w uses the first `n_obs[w]`.
    pub ox: Vec<f32>,
    pub oy: Vec<f32>,
    pub n_obs: Vec<u32>,
    /// Landmarks `[K * L]`, L = the task's [`Scenario::landmarks`]; world w uses `[w * L, (w + 1) * L)`.
    pub lm: Vec<[f32; 2]>,
    /// Episode number of the current episode of each world `[K]`.
    pub episode: Vec<u64>,
    /// Steps done in the current episode `[K]`.
    pub steps: Vec<u32>,
    /// Team return so far `[K]`.
    pub ret: Vec<f32>,
    /// First step (1-based) at which every assigned distance was < 0.05, 0 = not yet `[K]`.
    pub complete: Vec<u32>,
    /// Entities placed overlapping after the rejection-sampling cap `[K]`.
    pub spawn_overlaps: Vec<u32>,
    /// Cumulative agent-agent overlaps per agent `[K * N]`.
    pub agent_cols: Vec<u32>,
    /// Cumulative steps overlapping an obstacle per agent `[K * N]`.
    pub obst_cols: Vec<u32>,
    /// First step (1-based) at which the agent was within 0.05 of its goal, 0 = never `[K * N]`.
    pub first_reach: Vec<u32>,
}

/// Scratch memory reused by every step (contents meaningless between calls).
#[derive(Clone, Debug, Default)]
pub(crate) struct Scratch {
    /// Total force per agent `[K * N]`.
    pub fx: Vec<f32>,
    pub fy: Vec<f32>,
    /// This step's agent-agent overlap count per agent of one world `[N]`.
    pub col_a: Vec<u32>,
    /// This step's "overlaps any obstacle" per agent of one world `[N]`.
    pub col_o: Vec<bool>,
    /// The reward's penalised agent-agent events per agent of one world `[N]`: `col_a`
    /// plus the near misses inside the collision margin, each weighted by the margin shape.
    pub pen_a: Vec<f32>,
    /// The same for obstacles: the largest weight over the obstacles (1 when touching one) `[N]`.
    pub pen_o: Vec<f32>,
    /// Distance of each agent of one world to its assigned goal `[N]`.
    pub dist: Vec<f32>,
    /// Point coordinates handed to the grid `[P]`.
    pub ex: Vec<f32>,
    pub ey: Vec<f32>,
    /// Per entity of one world (agents, goal entities, obstacles) its
    /// `[v, p, g]` in edge-feature order, for graph building `[P]`.
    pub ent: Vec<[f32; 6]>,
    /// Squared distances of one receiver to the candidates `[P]`.
    pub d2: Vec<f32>,
    /// Sensed (entity, receiver, squared distance) triples of one world `[N * P]`.
    pub sel: Vec<u32>,
    pub sel_r: Vec<u32>,
    pub sel_d2: Vec<f32>,
    /// Spatial grid.
    pub grid: Grid,
    /// Spawn overlap bins: obstacles, agents, goals.
    pub bins: [Bins; 3],
    /// Assignment cost matrix `[N * N]`.
    pub cost: Vec<f64>,
}

/// Full state of one world to start from (used by replay and tests).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct WorldInit {
    /// Agent positions `[N]`.
    pub pos: Vec<[f32; 2]>,
    /// Agent velocities `[N]`.
    pub vel: Vec<[f32; 2]>,
    /// Goal entities `[N]` (Target: goal i belongs to agent i).
    pub goals: Vec<[f32; 2]>,
    /// Obstacles `[M]`, at most `obstacles_max`.
    pub obstacles: Vec<[f32; 2]>,
}

/// Read-only view of one world (for the swarm runtime and the renderer).
#[derive(Clone, Copy, Debug)]
pub struct WorldView<'a> {
    /// Agent positions, x and y `[N]`.
    pub pos_x: &'a [f32],
    /// See `pos_x`.
    pub pos_y: &'a [f32],
    /// Agent velocities `[N]`.
    pub vel_x: &'a [f32],
    /// See `vel_x`.
    pub vel_y: &'a [f32],
    /// Each agent's assigned goal position `[N]` (what its local observation uses).
    pub goal_x: &'a [f32],
    /// See `goal_x`.
    pub goal_y: &'a [f32],
    /// Each agent's assigned goal entity index `[N]`.
    pub assignment: &'a [u32],
    /// Goal entity positions `[N]`.
    pub target_x: &'a [f32],
    /// See `target_x`.
    pub target_y: &'a [f32],
    /// Obstacle positions `[M]` (this episode's count).
    pub obstacle_x: &'a [f32],
    /// See `obstacle_x`.
    pub obstacle_y: &'a [f32],
    /// The task's landmarks `[L]` (Formation: the centre; Line: both ends; else none).
    pub landmarks: &'a [[f32; 2]],
    /// Agent radius of this task.
    pub agent_radius: f32,
    /// Radius of goals and obstacles.
    pub entity_radius: f32,
    /// Sensing radius rho.
    pub sensing_radius: f32,
    /// Steps done in the current episode.
    pub steps_done: usize,
}

/// Observation modes of the paper's baselines (section 4).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ObsMode {
    /// `[v_i, p_i, g_i - p_i]` (6).
    Local,
    /// Local plus relative positions of all other entities.
    Global,
    /// [`ObsMode::Global`] without the other agents' goals: local, then the other agents'
    /// and the obstacles' relative positions (`6 + 2 (N - 1 + M_max)`, 16 at N = M = 3),
    /// the global observation of the authors' navigation scenario.
    #[serde(rename = "global-no-goals")]
    GlobalNoGoals,
    /// Local plus relative positions of the nearest entities within `nbd_dist`, zero padded.
    Neighbourhood,
}

impl ObsMode {
    /// Every mode, in the order the tools list them.
    pub const ALL: [ObsMode; 4] = [ObsMode::Local, ObsMode::Global, ObsMode::GlobalNoGoals, ObsMode::Neighbourhood];

    /// The mode's name in commands, method labels and Python (`local`, `global`,
    /// `global-no-goals`, `nbd`).
    pub fn name(self) -> &'static str {
        match self {
            ObsMode::Local => "local",
            ObsMode::Global => "global",
            ObsMode::GlobalNoGoals => "global-no-goals",
            ObsMode::Neighbourhood => "nbd",
        }
    }
}

/// K worlds `[first_world, first_world + count)` of one run.
#[derive(Clone, Debug)]
pub struct VecEnv {
    pub(crate) cfg: EnvConfig,
    pub(crate) seed: u64,
    pub(crate) first_world: usize,
    /// K
    pub(crate) k: usize,
    /// N
    pub(crate) n: usize,
    /// M_max
    pub(crate) m_max: usize,
    /// The task's rules.
    pub(crate) scenario: &'static dyn Scenario,
    /// Landmarks per world L.
    pub(crate) landmarks: usize,
    /// The task's assignment rule (cached: asked once per world per step).
    pub(crate) assignment: Assignment,
    pub(crate) agent_radius: f32,
    pub(crate) st: State,
    pub(crate) sc: Scratch,
    /// Output of the last step, read after it (so not scratch): each agent's own collision
    /// penalty in reward units (<= 0) when [`crate::EnvConfig::penalties_own`], zeros
    /// otherwise `[K * N]`.
    pub(crate) own_pen: Vec<f32>,
}

impl VecEnv {
    /// Creates worlds `first_world .. first_world + count` of the run `seed`
    /// and starts episode 0 of each.
    pub fn new(cfg: &EnvConfig, seed: u64, first_world: usize, count: usize) -> Result<Self, ConfigError> {
        cfg.validate()?;
        if count == 0 {
            return Err(ConfigError::new("worlds", "must be at least 1, got 0"));
        }
        if count.checked_mul(cfg.agents).is_none_or(|r| r >= u32::MAX as usize) {
            return Err(ConfigError::new("worlds", "worlds * agents must stay below 2^32"));
        }
        let (k, n, m) = (count, cfg.agents, cfg.obstacles_max);
        let scenario = cfg.task.scenario();
        let (agent_radius, landmarks, assignment) =
            (scenario.agent_radius(), scenario.landmarks(), scenario.assignment());
        let z = |len: usize| vec![0.0f32; len];
        let st = State {
            px: z(k * n),
            py: z(k * n),
            vx: z(k * n),
            vy: z(k * n),
            gx: z(k * n),
            gy: z(k * n),
            assign: vec![0; k * n],
            cfx: z(k * n),
            cfy: z(k * n),
            tx: z(k * n),
            ty: z(k * n),
            ox: z(k * m),
            oy: z(k * m),
            n_obs: vec![0; k],
            lm: vec![[0.0; 2]; k * landmarks],
            episode: vec![0; k],
            steps: vec![0; k],
            ret: z(k),
            complete: vec![0; k],
            spawn_overlaps: vec![0; k],
            agent_cols: vec![0; k * n],
            obst_cols: vec![0; k * n],
            first_reach: vec![0; k * n],
        };
        let sc = Scratch {
            fx: z(k * n),
            fy: z(k * n),
            col_a: vec![0; n],
            col_o: vec![false; n],
            pen_a: z(n),
            pen_o: z(n),
            dist: z(n),
            cost: vec![0.0; n * n],
            ..Default::default()
        };
        let mut env = VecEnv {
            cfg: cfg.clone(),
            seed,
            first_world,
            k,
            n,
            m_max: m,
            scenario,
            landmarks,
            assignment,
            agent_radius,
            st,
            sc,
            own_pen: vec![0.0; k * n],
        };
        for w in 0..k {
            env.start_episode(w, 0);
        }
        Ok(env)
    }

    /// The configuration the worlds run.
    pub fn config(&self) -> &EnvConfig {
        &self.cfg
    }
    /// Number of worlds K in this VecEnv.
    pub fn worlds(&self) -> usize {
        self.k
    }
    /// Agents per world N.
    pub fn agents(&self) -> usize {
        self.n
    }
    /// Global index of local world 0.
    pub fn first_world(&self) -> usize {
        self.first_world
    }
    /// Episode number of world `w`'s current episode (0 after `new`).
    pub fn episode(&self, w: usize) -> u64 {
        self.st.episode[w]
    }
    /// Steps done in world `w`'s current episode.
    pub fn steps_done(&self, w: usize) -> usize {
        self.st.steps[w] as usize
    }
    /// Obstacles in world `w`'s current episode.
    pub fn obstacles(&self, w: usize) -> usize {
        self.st.n_obs[w] as usize
    }
    /// Entities that had to be placed overlapping in world `w`'s current
    /// episode because rejection sampling hit its cap (crowded configs).
    pub fn spawn_overlaps(&self, w: usize) -> usize {
        self.st.spawn_overlaps[w] as usize
    }

    /// Every world starts its next episode.
    pub fn reset_all(&mut self) {
        for w in 0..self.k {
            self.reset_world(w);
        }
    }

    /// Local world `w` starts its next episode `e`, drawn from
    /// `(seed, first_world + w, e)`.
    pub fn reset_world(&mut self, w: usize) {
        let e = self.st.episode[w] + 1;
        self.start_episode(w, e);
    }

    /// Local world `w` starts episode `e` directly (as if reset `e` times after
    /// `new`): a resumed run continues where its worlds were.
    pub fn start_episode_number(&mut self, w: usize, e: u64) {
        self.start_episode(w, e);
    }

    fn start_episode(&mut self, w: usize, e: u64) {
        let mut rng = episode_rng(self.seed, (self.first_world + w) as u64, e);
        self.st.episode[w] = e;
        let overlaps =
            spawn_world(&mut self.st, &mut self.sc.bins, &self.cfg, self.scenario, w, self.n, self.m_max, &mut rng);
        self.st.spawn_overlaps[w] = overlaps;
        self.begin(w);
    }

    /// Clears the episode bookkeeping and derived state after positions are set.
    fn begin(&mut self, w: usize) {
        let (n, a0) = (self.n, w * self.n);
        let own = self.assignment == Assignment::Own;
        self.st.steps[w] = 0;
        self.st.ret[w] = 0.0;
        self.st.complete[w] = 0;
        for r in a0..a0 + n {
            self.st.agent_cols[r] = 0;
            self.st.obst_cols[r] = 0;
            self.st.first_reach[r] = 0;
            if own {
                self.st.assign[r] = (r - a0) as u32;
            }
        }
        if own {
            self.update_goals(w);
        } else {
            self.solve_assignment(w);
        }
        self.contacts(w);
    }

    /// Sets world `w` to `init` and restarts its episode bookkeeping (step 0).
    /// Keeps the episode number. Agent count must be N, obstacles at most M_max.
    pub fn set_world(&mut self, w: usize, init: &WorldInit) -> Result<(), ConfigError> {
        let n = self.n;
        for (name, len) in [("pos", init.pos.len()), ("vel", init.vel.len()), ("goals", init.goals.len())] {
            if len != n {
                return Err(ConfigError::new(name, format!("expected {n} entries, got {len}")));
            }
        }
        if init.obstacles.len() > self.m_max {
            return Err(ConfigError::new("obstacles", format!("at most {}, got {}", self.m_max, init.obstacles.len())));
        }
        let check = |name: &str, v: &[[f32; 2]]| -> Result<(), ConfigError> {
            match v.iter().position(|p| !p[0].is_finite() || !p[1].is_finite()) {
                Some(i) => Err(ConfigError::new(format!("{name}[{i}]"), "must be finite")),
                None => Ok(()),
            }
        };
        check("pos", &init.pos)?;
        check("vel", &init.vel)?;
        check("goals", &init.goals)?;
        check("obstacles", &init.obstacles)?;
        let a0 = w * n;
        for i in 0..n {
            self.st.px[a0 + i] = init.pos[i][0];
            self.st.py[a0 + i] = init.pos[i][1];
            self.st.vx[a0 + i] = init.vel[i][0];
            self.st.vy[a0 + i] = init.vel[i][1];
            self.st.tx[a0 + i] = init.goals[i][0];
            self.st.ty[a0 + i] = init.goals[i][1];
        }
        let o0 = w * self.m_max;
        for (o, p) in init.obstacles.iter().enumerate() {
            self.st.ox[o0 + o] = p[0];
            self.st.oy[o0 + o] = p[1];
        }
        self.st.n_obs[w] = init.obstacles.len() as u32;
        self.st.spawn_overlaps[w] = 0;
        self.begin(w);
        Ok(())
    }

    /// Copies each agent's assigned goal entity into `gx, gy`.
    fn update_goals(&mut self, w: usize) {
        let a0 = w * self.n;
        for r in a0..a0 + self.n {
            let t = a0 + self.st.assign[r] as usize;
            self.st.gx[r] = self.st.tx[t];
            self.st.gy[r] = self.st.ty[t];
        }
    }

    /// Linear sum assignment of agents to goal entities by distance (lsap,
    /// the JV algorithm scipy uses); keeps the old assignment if the solver fails.
    fn solve_assignment(&mut self, w: usize) {
        let (n, a0) = (self.n, w * self.n);
        for i in 0..n {
            for t in 0..n {
                let dx = self.st.px[a0 + i] - self.st.tx[a0 + t];
                let dy = self.st.py[a0 + i] - self.st.ty[a0 + t];
                self.sc.cost[i * n + t] = ((dx * dx + dy * dy) as f64).sqrt();
            }
        }
        if let Ok((rows, cols)) = lsap::solve(n, n, &self.sc.cost, false) {
            for (r, c) in rows.into_iter().zip(cols) {
                self.st.assign[a0 + r] = c as u32;
            }
        }
        self.update_goals(w);
    }

    /// Advances every world one step. `actions`: `[K * N]` in `0..5`;
    /// `rewards`: `[K * N]`, each agent's received (shared team) reward.
    ///
    /// # Panics
    /// If a slice has the wrong length or an action is out of range.
    pub fn step(&mut self, actions: &[u8], rewards: &mut [f32]) {
        let kn = self.k * self.n;
        assert_eq!(actions.len(), kn, "VecEnv::step: actions must have worlds * agents = {kn} entries");
        assert_eq!(rewards.len(), kn, "VecEnv::step: rewards must have worlds * agents = {kn} entries");
        // 1. Action force plus the contact force of the start-of-step positions.
        let (fx, fy) = (&mut self.sc.fx[..kn], &mut self.sc.fy[..kn]);
        for r in 0..kn {
            let a = actions[r] as usize;
            assert!(a < NUM_ACTIONS, "VecEnv::step: action {a} out of range 0..{NUM_ACTIONS}");
            let u = ACTION_DIRS[a];
            fx[r] = MASS * ACCEL * u[0] + self.st.cfx[r];
            fy[r] = MASS * ACCEL * u[1] + self.st.cfy[r];
        }
        // 2. Integrate all agents of all worlds in one pass.
        physics::integrate(&mut self.st.px, &mut self.st.py, &mut self.st.vx, &mut self.st.vy, fx, fy);
        // 3. Per world: contacts of the new positions, assignment, reward, metrics.
        for w in 0..self.k {
            let team = self.post_step(w);
            rewards[w * self.n..(w + 1) * self.n].fill(team);
        }
    }

    /// The contact pass of world `w` at its current positions, with this run's
    /// collision margin and its shape.
    fn contacts(&mut self, w: usize) {
        let (margin, shape) = (self.cfg.collision_margin, self.cfg.margin_shape);
        contact_pass(&mut self.st, &mut self.sc, w, self.n, self.m_max, self.agent_radius, margin, shape);
    }

    /// Everything after integration for world `w`; returns the team reward.
    fn post_step(&mut self, w: usize) -> f32 {
        let (n, a0) = (self.n, w * self.n);
        self.contacts(w);
        if self.assignment == Assignment::EveryStep {
            self.solve_assignment(w);
        }
        let step = self.st.steps[w] + 1;
        self.st.steps[w] = step;
        let st = &mut self.st;
        let agents = a0..a0 + n;
        // Slices of length N keep the loop free of bounds checks.
        let (px, py, gx, gy) =
            (&st.px[agents.clone()], &st.py[agents.clone()], &st.gx[agents.clone()], &st.gy[agents.clone()]);
        let first_reach = &mut st.first_reach[agents.clone()];
        let (agent_cols, obst_cols) = (&mut st.agent_cols[agents.clone()], &mut st.obst_cols[agents]);
        let (dist, col_a, col_o) = (&mut self.sc.dist[..n], &self.sc.col_a[..n], &self.sc.col_o[..n]);
        let (pen_a_mut, pen_o_mut) = (&mut self.sc.pen_a[..n], &mut self.sc.pen_o[..n]);
        let (waive, waive_a) = (self.cfg.margin_waived_at_goal, self.cfg.agent_margin_waiver);
        let mut all_close = true;
        let mut collisions = 0u32;
        for i in 0..n {
            let (dx, dy) = (px[i] - gx[i], py[i] - gy[i]);
            let d = (dx * dx + dy * dy).sqrt();
            dist[i] = d;
            let close = d < GOAL_DIST;
            all_close &= close;
            if close && first_reach[i] == 0 {
                first_reach[i] = step;
            }
            let (ca, co) = (col_a[i], col_o[i] as u32);
            if waive && close {
                pen_o_mut[i] = co as f32;
            }
            if d < waive_a {
                pen_a_mut[i] = ca as f32;
            }
            agent_cols[i] += ca;
            obst_cols[i] += co;
            collisions += ca + co;
        }
        if all_close && st.complete[w] == 0 {
            st.complete[w] = step;
        }
        let (pen_a, pen_o) = (&self.sc.pen_a[..n], &self.sc.pen_o[..n]);
        let penalised = pen_a.iter().sum::<f32>() + pen_o.iter().sum::<f32>();
        debug_assert!(self.cfg.collision_margin > 0.0 || penalised == collisions as f32);
        let collision_penalty = self.cfg.collision_penalty.unwrap_or_else(|| self.scenario.collision_penalty());
        let outcome = StepOutcome {
            dist,
            agent_penalty: pen_a,
            obstacle_penalty: pen_o,
            penalised,
            collision_penalty,
            obstacle_collision_penalty: self.cfg.obstacle_penalty.unwrap_or(collision_penalty),
        };
        if !self.cfg.penalties_own {
            let team = self.scenario.team_reward(&outcome);
            st.ret[w] += team;
            return team;
        }
        // Penalties to the agents that earned them: the team reward of a step without
        // penalties, and each agent's own apart. The return logged sums both.
        let team = self.scenario.team_reward(&StepOutcome {
            collision_penalty: 0.0,
            obstacle_collision_penalty: 0.0,
            ..outcome
        });
        let own = &mut self.own_pen[a0..a0 + n];
        for (i, o) in own.iter_mut().enumerate() {
            *o = -outcome.penalty_of(i);
        }
        st.ret[w] += team + own.iter().sum::<f32>();
        team
    }

    /// Each agent's own collision penalty of the last step, in reward units (<= 0),
    /// `[K * N]`: with [`crate::EnvConfig::penalties_own`] the rewards of
    /// [`VecEnv::step`] leave these out and an agent's reward is the team reward plus
    /// its own entry; without it, zeros (the penalties are in the team reward).
    pub fn own_penalties(&self) -> &[f32] {
        &self.own_pen
    }

    /// Metrics of world `w`'s current episode so far (docs/REFERENCE.md; T
    /// and success by the task's [`Scenario::episode_metrics`]).
    pub fn episode_metrics(&self, w: usize) -> EpisodeMetrics {
        let (n, a0) = (self.n, w * self.n);
        let col: u32 = (a0..a0 + n).map(|r| self.st.agent_cols[r] + self.st.obst_cols[r]).sum();
        self.scenario.episode_metrics(&EpisodeProgress {
            reward: self.st.ret[w],
            col,
            first_reach: &self.st.first_reach[a0..a0 + n],
            complete: self.st.complete[w],
            episode_len: self.cfg.episode_len,
        })
    }

    /// Cumulative agent-agent overlaps per agent of world `w` `[N]` (an
    /// overlapping pair counts once for each of the two agents).
    pub fn agent_collisions(&self, w: usize) -> &[u32] {
        &self.st.agent_cols[w * self.n..(w + 1) * self.n]
    }
    /// Cumulative steps each agent of world `w` overlapped an obstacle `[N]`.
    pub fn obstacle_collisions(&self, w: usize) -> &[u32] {
        &self.st.obst_cols[w * self.n..(w + 1) * self.n]
    }
    /// First step (1-based) each agent of world `w` was within 0.05 of its
    /// assigned goal, 0 if not yet `[N]`.
    pub fn first_reach(&self, w: usize) -> &[u32] {
        &self.st.first_reach[w * self.n..(w + 1) * self.n]
    }

    /// Read-only view of world `w`.
    pub fn world(&self, w: usize) -> WorldView<'_> {
        let (a, b) = (w * self.n, (w + 1) * self.n);
        let (o0, m) = (w * self.m_max, self.st.n_obs[w] as usize);
        let nl = self.landmarks;
        WorldView {
            pos_x: &self.st.px[a..b],
            pos_y: &self.st.py[a..b],
            vel_x: &self.st.vx[a..b],
            vel_y: &self.st.vy[a..b],
            goal_x: &self.st.gx[a..b],
            goal_y: &self.st.gy[a..b],
            assignment: &self.st.assign[a..b],
            target_x: &self.st.tx[a..b],
            target_y: &self.st.ty[a..b],
            obstacle_x: &self.st.ox[o0..o0 + m],
            obstacle_y: &self.st.oy[o0..o0 + m],
            landmarks: &self.st.lm[w * nl..(w + 1) * nl],
            agent_radius: self.agent_radius,
            entity_radius: physics::ENTITY_RADIUS,
            sensing_radius: self.cfg.sensing_radius,
            steps_done: self.st.steps[w] as usize,
        }
    }

    /// Builds the agent-entity graph of every world into `out` (shape
    /// `worlds() x agents()`); see [`crate::graph_build`].
    pub fn build_graph(&mut self, out: &mut GraphBatch) {
        out.clear(self.k, self.n);
        for w in 0..self.k {
            crate::graph_build::build_world(
                &self.st,
                &mut self.sc,
                w,
                self.n,
                self.m_max,
                self.cfg.sensing_radius,
                out,
            );
        }
    }
}
