//! The world server's step loop (`swarm serve`): owns K worlds and plays the
//! agents' sensors. Each step it hands every agent its sensor packet (its own
//! state and assigned goal, and the agents, goal entities and obstacles within
//! rho), waits (with a deadline) for every live agent's action, steps, and
//! publishes the transition and, per episode, the task metrics.
//!
//! The loop is a sequence of named stages over a [`WorldPort`] (the transport
//! seam): [`WorldLoop::join`], [`WorldLoop::await_weights`],
//! [`WorldLoop::publish_senses`], [`WorldLoop::collect_actions`],
//! [`WorldLoop::account_faults`], [`WorldLoop::step_and_publish`],
//! [`WorldLoop::shutdown`].
//!
//! Faults: an agent that misses the deadline is reported and marked dead: from
//! the next step on nobody senses it (so nobody waits for its messages) and it
//! is handed no other agent; the world acts no-op for it until it answers again.

use core::time::Duration;
use std::time::Instant;

use serde::Serialize;
use shm_types::payload::*;
use shm_types::NUM_ACTIONS;
use world_server::MetricsSummary;

use crate::runtime::{monotonic_ns, termination_requested, Deadline, Liveness};
use crate::sensing::{WorldSensors, WorldSnapshot};
use crate::stats::Percentiles;
use crate::transport::{RunShape, Transport, WorldPort};

/// K parallel worlds as the world server drives them ([`crate::sim::VecEnvSim`]
/// over `world_server::VecEnv`; [`crate::toy::ToyWorld`] is a stand-in).
pub trait WorldSim {
    /// World instances K.
    fn worlds(&self) -> usize;
    /// Agents per world N.
    fn agents(&self) -> usize;
    /// Most obstacles a world can have.
    fn obstacles(&self) -> usize;
    /// Steps per episode T.
    fn episode_len(&self) -> usize;
    /// Whether assigned goals may change at every step (goal assignment tasks).
    fn goals_per_step(&self) -> bool {
        false
    }
    /// Starts episode `episode` (from `WorldConfig::first_episode`, default 1) in all worlds.
    fn reset(&mut self, episode: u64);
    /// Writes world `w`'s current state into `out` (resizing its vectors).
    fn snapshot(&self, w: usize, out: &mut WorldSnapshot);
    /// Steps all worlds: `actions[w * N + i]`; writes `rewards[w * N + i]`.
    fn step(&mut self, actions: &[u32], rewards: &mut [f32]);
    /// Task metrics of the episode just finished, over all worlds (the loop fills `episode` and `noop_fills`).
    fn episode_metrics(&self) -> EpisodeMetrics;
}

/// Settings of the world server loop.
#[derive(Clone, Debug)]
pub struct WorldConfig {
    /// Run name.
    pub run: String,
    /// Episodes to run.
    pub episodes: u64,
    /// Number of the first episode (default 1); the episodes run are
    /// `first_episode .. first_episode + episodes`. The number is stamped on every
    /// packet and transition and handed to [`WorldSim::reset`].
    pub first_episode: u64,
    /// Sensing radius rho.
    pub sensing_radius: f32,
    /// Per step, wait at most this long for the actions of live agents.
    pub step_deadline: Duration,
    /// While waiting for actions, look again after at most this long even if no
    /// wake-up came (an agent notifies after sending; this bounds what a lost
    /// notification costs).
    pub action_nap: Duration,
    /// Wait at most this long for all N agents to join at the start.
    pub join_timeout: Duration,
    /// Before each episode wait for weights newer than the last (training with the swarm collector).
    pub sync_weights: bool,
    /// How long to wait for such weights.
    pub weights_timeout: Duration,
}

impl WorldConfig {
    /// Defaults for run `run`.
    pub fn new(run: &str, episodes: u64) -> Self {
        WorldConfig {
            run: run.to_string(),
            episodes,
            first_episode: 1,
            sensing_radius: shm_types::DEFAULT_SENSING_RADIUS,
            step_deadline: Duration::from_millis(250),
            action_nap: Duration::from_millis(20),
            join_timeout: Duration::from_secs(30),
            sync_weights: false,
            weights_timeout: Duration::from_secs(600),
        }
    }

    /// Deadlines that grow with N: every agent process may have to wait its turn
    /// for a core (2 cores, N + 1 processes), and all of them start at once.
    pub fn scaled_for(mut self, agents: usize) -> Self {
        self.step_deadline = Duration::from_millis(250 + 5 * agents as u64);
        self.join_timeout = Duration::from_secs(30 + agents as u64 / 2);
        self
    }
}

/// A fault the world noticed.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Fault {
    /// Episode.
    pub episode: u64,
    /// Step.
    pub step: u32,
    /// Agent index.
    pub agent: usize,
    /// `"missed-deadline"`, `"rejoined"` or `"bad-action"`.
    pub kind: &'static str,
    /// What the transport said about the agent's process: alive, dead, absent.
    pub process: &'static str,
}

/// What a world server run measured.
#[derive(Clone, Debug, Default, Serialize)]
pub struct ServeReport {
    /// Agents per world.
    pub agents: usize,
    /// Worlds.
    pub worlds: usize,
    /// Per-episode task metrics (means over the K worlds, the wire form).
    #[serde(skip)]
    pub episodes: Vec<EpisodeMetrics>,
    /// Steps run.
    pub steps: u64,
    /// Steps in which every live agent answered (the latency sample).
    pub complete_steps: u64,
    /// Agent-steps filled with a no-op.
    pub noop_fills: u64,
    /// Decentralisation latency: world publish of step t to the last action of step t (us).
    pub latency_us: Percentiles,
    /// Per message round r: world publish to the last agent finishing round r (us).
    pub rounds_us: Vec<Percentiles>,
    /// Faults, in order.
    pub faults: Vec<Fault>,
    /// True if SIGTERM/SIGINT ended the run early.
    pub interrupted: bool,
}

/// The project's one episode summary of a run's episodes: each wire record is
/// the mean over K worlds of one episode number, so each counts K episodes.
pub fn summary_of(episodes: &[EpisodeMetrics]) -> MetricsSummary {
    let n = episodes.len().max(1) as f64;
    let m = |f: fn(&EpisodeMetrics) -> f32| (episodes.iter().map(|e| f(e) as f64).sum::<f64>() / n) as f32;
    MetricsSummary {
        reward: m(|e| e.reward),
        t: m(|e| e.time_fraction),
        col: m(|e| e.collisions),
        s: m(|e| e.success_percent),
        episodes: episodes.iter().map(|e| e.worlds.max(1) as usize).sum(),
    }
}

impl ServeReport {
    /// The episodes as the project's summary (reward, T, #col, S in percent).
    pub fn summary(&self) -> MetricsSummary {
        summary_of(&self.episodes)
    }

    /// The launch script's JSON object: `agents`, `reward`, `T`, `col`, `S`,
    /// `episodes`, `latency_us` {p50, p90, p99, max}, plus `rounds_us`, `steps`,
    /// `noop_fills`, `faults`.
    pub fn to_json(&self) -> serde_json::Value {
        let s = self.summary();
        let lat = |p: &Percentiles| serde_json::json!({"p50": p.p50, "p90": p.p90, "p99": p.p99, "max": p.max});
        serde_json::json!({
            "agents": self.agents,
            "worlds": self.worlds,
            "episodes": s.episodes,
            "reward": s.reward,
            "T": s.t,
            "col": s.col,
            "S": s.s,
            "latency_us": lat(&self.latency_us),
            "rounds_us": self.rounds_us.iter().map(lat).collect::<Vec<_>>(),
            "steps": self.steps,
            "complete_steps": self.complete_steps,
            "noop_fills": self.noop_fills,
            "faults": self.faults,
            "interrupted": self.interrupted,
        })
    }

    /// A human-readable summary.
    pub fn to_text(&self) -> String {
        let s = self.summary();
        let mut out = format!(
            "agents {}  worlds {}  episodes {}  steps {}\n{}\n{}\n",
            self.agents,
            self.worlds,
            s.episodes,
            self.steps,
            MetricsSummary::header(),
            s.row("swarm")
        );
        let p = &self.latency_us;
        out += &format!(
            "latency (publish -> last action, us, {} steps): p50 {:.1}  p90 {:.1}  p99 {:.1}  max {:.1}\n",
            p.n, p.p50, p.p90, p.p99, p.max
        );
        for (r, p) in self.rounds_us.iter().enumerate() {
            out += &format!(
                "  round {r} done (publish -> last agent, us): p50 {:.1}  p90 {:.1}  p99 {:.1}  max {:.1}\n",
                p.p50, p.p90, p.p99, p.max
            );
        }
        out += &format!("no-op fills {}  faults {}\n", self.noop_fills, self.faults.len());
        out
    }
}

/// Failures of [`run_world_server`].
#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    /// Impossible settings (names the field).
    #[error("world config: {0}")]
    Config(String),
    /// Not all agents joined in time.
    #[error("world startup: agents {missing:?} did not join within {timeout:?}")]
    JoinTimeout {
        /// Agent indices that never answered.
        missing: Vec<usize>,
        /// The join timeout.
        timeout: Duration,
    },
    /// The trainer's weights did not arrive in time.
    #[error("world: no weights newer than v{have} within {timeout:?}")]
    WeightsTimeout {
        /// Version in use.
        have: u64,
        /// The weights timeout.
        timeout: Duration,
    },
    /// A transport operation failed.
    #[error("world transport: {0}")]
    Ipc(String),
}

fn validate<W: WorldSim>(cfg: &WorldConfig, sim: &W) -> Result<RunShape, WorldError> {
    let (k, n, m, t_len) = (sim.worlds(), sim.agents(), sim.obstacles(), sim.episode_len());
    let bad = |m: String| Err(WorldError::Config(m));
    if k == 0 || k > MAX_WORLDS {
        return bad(format!("worlds: must be 1..={MAX_WORLDS}, got {k}"));
    }
    if n == 0 || n > MAX_SWARM_AGENTS {
        return bad(format!("agents: must be 1..={MAX_SWARM_AGENTS}, got {n}"));
    }
    if k * n > MAX_SWARM_AGENT_WORLDS {
        return bad(format!("worlds x agents: at most {MAX_SWARM_AGENT_WORLDS}, got {k} x {n}"));
    }
    if m > MAX_OBSTACLES {
        return bad(format!("obstacles: at most {MAX_OBSTACLES}, got {m}"));
    }
    if t_len == 0 {
        return bad("episode_len: must be at least 1".into());
    }
    if cfg.episodes == 0 {
        return bad("episodes: must be at least 1".into());
    }
    if cfg.first_episode == 0 || cfg.first_episode.checked_add(cfg.episodes).is_none() {
        return bad(format!("first_episode: must be at least 1, got {}", cfg.first_episode));
    }
    if !cfg.sensing_radius.is_finite() || cfg.sensing_radius <= 0.0 {
        return bad(format!("sensing_radius: must be positive, got {}", cfg.sensing_radius));
    }
    Ok(RunShape { agents: n, worlds: k, episode_len: t_len })
}

/// Runs `cfg.episodes` episodes of `sim` as the world server of run `cfg.run`
/// over `transport` (e.g. [`crate::iox::Iox2`]). On return every port is closed.
pub fn run_world_server<T: Transport, W: WorldSim>(
    transport: &T,
    cfg: &WorldConfig,
    sim: &mut W,
) -> Result<ServeReport, WorldError> {
    let shape = validate(cfg, sim)?;
    let port = transport.world(&cfg.run, shape).map_err(WorldError::Ipc)?;
    let mut lp = WorldLoop::new(cfg, port, sim, shape);
    if !lp.join()? {
        return Ok(lp.finish());
    }
    'episodes: for episode in cfg.first_episode..cfg.first_episode + cfg.episodes {
        if !lp.await_weights()? {
            break;
        }
        lp.sim.reset(episode);
        lp.episode_noops = 0;
        for step in 0..shape.episode_len as u32 {
            let t0 = lp.publish_senses(episode, step)?;
            lp.collect_actions(episode, step, t0)?;
            lp.account_faults(episode, step, t0);
            lp.step_and_publish(episode, step)?;
            if termination_requested() {
                lp.report.interrupted = true;
                break 'episodes;
            }
        }
        lp.finish_episode(episode)?;
    }
    lp.shutdown()?;
    Ok(lp.finish())
}

/// The state of one world server run, advanced stage by stage.
pub struct WorldLoop<'a, P: WorldPort, W: WorldSim> {
    cfg: &'a WorldConfig,
    port: P,
    /// The worlds.
    pub sim: &'a mut W,
    shape: RunShape,
    alive: Vec<bool>,
    gens: Vec<u32>,
    got: Vec<bool>,
    seen: Vec<bool>,
    snapshots: Vec<WorldSnapshot>,
    items: Vec<SenseItem>,
    union: Vec<u16>,
    actions: Vec<u32>,
    logp: Vec<f32>,
    rewards: Vec<f32>,
    round_max: [u64; MAX_ROUNDS],
    step_rounds: usize,
    last_at: Instant,
    weights_version: u64,
    prev_version: u64,
    seq: u64,
    episode_noops: u32,
    lat: Vec<f64>,
    round_lat: Vec<Vec<f64>>,
    /// What the run measured so far.
    pub report: ServeReport,
}

impl<'a, P: WorldPort, W: WorldSim> WorldLoop<'a, P, W> {
    fn new(cfg: &'a WorldConfig, port: P, sim: &'a mut W, shape: RunShape) -> Self {
        let (n, k) = (shape.agents, shape.worlds);
        WorldLoop {
            cfg,
            port,
            sim,
            shape,
            alive: vec![false; n],
            gens: vec![0; n],
            got: vec![false; n],
            seen: vec![false; n],
            snapshots: (0..k).map(|_| WorldSnapshot::with_agents(n)).collect(),
            items: Vec::new(),
            union: Vec::new(),
            actions: vec![NOOP_ACTION; k * n],
            logp: vec![0.0; k * n],
            rewards: vec![0.0; k * n],
            round_max: [0; MAX_ROUNDS],
            step_rounds: usize::MAX,
            last_at: Instant::now(),
            weights_version: 0,
            prev_version: 0,
            seq: 0,
            episode_noops: 0,
            lat: Vec::new(),
            round_lat: Vec::new(),
            report: ServeReport { agents: n, worlds: k, ..Default::default() },
        }
    }

    /// Stage: wait until every agent announced itself (JOIN). False if interrupted.
    pub fn join(&mut self) -> Result<bool, WorldError> {
        let n = self.shape.agents;
        let join = Deadline::after(self.cfg.join_timeout);
        loop {
            let (alive, gens) = (&mut self.alive, &mut self.gens);
            self.port
                .drain_actions(&mut |h, _| {
                    if (h.agent as usize) < n {
                        alive[h.agent as usize] = true;
                        gens[h.agent as usize] = h.board_gen;
                    }
                })
                .map_err(WorldError::Ipc)?;
            if self.alive.iter().all(|&a| a) {
                return Ok(true);
            }
            if termination_requested() {
                self.report.interrupted = true;
                return Ok(false);
            }
            match join.remaining() {
                Some(d) => self.port.wait(d.min(Duration::from_millis(100))).map_err(WorldError::Ipc)?,
                None => {
                    let missing = (0..n).filter(|&j| !self.alive[j]).collect();
                    return Err(WorldError::JoinTimeout { missing, timeout: self.cfg.join_timeout });
                }
            }
        }
    }

    /// Stage (with `sync_weights`): wait for weights newer than the last episode's.
    /// False if interrupted.
    pub fn await_weights(&mut self) -> Result<bool, WorldError> {
        if self.cfg.sync_weights {
            let until = Deadline::after(self.cfg.weights_timeout);
            loop {
                if let Some(v) = self.port.drain_weights().map_err(WorldError::Ipc)? {
                    self.weights_version = self.weights_version.max(v);
                }
                if self.weights_version > self.prev_version {
                    break;
                }
                if termination_requested() {
                    self.report.interrupted = true;
                    return Ok(false);
                }
                match until.remaining() {
                    Some(d) => self.port.wait(d.min(Duration::from_millis(100))).map_err(WorldError::Ipc)?,
                    None => {
                        return Err(WorldError::WeightsTimeout {
                            have: self.weights_version,
                            timeout: self.cfg.weights_timeout,
                        })
                    }
                }
            }
        }
        self.prev_version = self.weights_version;
        Ok(true)
    }

    /// Stage: hand every agent what it senses (the world plays the sensors).
    /// Returns the publish time.
    pub fn publish_senses(&mut self, episode: u64, step: u32) -> Result<(Instant, u64), WorldError> {
        let (n, k) = (self.shape.agents, self.shape.worlds);
        for w in 0..k {
            self.sim.snapshot(w, &mut self.snapshots[w]);
        }
        let t0 = (Instant::now(), monotonic_ns());
        let mut flags = if step == 0 { SENSES_EPISODE_START } else { 0 };
        if self.sim.goals_per_step() {
            flags |= SENSES_GOALS_PER_STEP;
        }
        for i in 0..n {
            let alone = !self.alive[i];
            WorldSensors::packet(
                i,
                &self.snapshots,
                &self.alive,
                &self.gens,
                alone,
                self.cfg.sensing_radius,
                &mut self.items,
                &mut self.union,
            );
            let h = SensesHeader {
                episode,
                publish_ns: t0.1,
                weights_version: if self.cfg.sync_weights { self.weights_version } else { 0 },
                step,
                agent: i as u32,
                agents: n as u32,
                worlds: k as u32,
                flags: flags | if alone { SENSES_REJOIN } else { 0 },
                sensing_radius: self.cfg.sensing_radius,
            };
            self.port.send_senses(i, &h, &self.items).map_err(WorldError::Ipc)?;
        }
        Ok(t0)
    }

    /// Stage: wait until every live agent acted on this step or the deadline passed.
    pub fn collect_actions(&mut self, episode: u64, step: u32, t0: (Instant, u64)) -> Result<(), WorldError> {
        let (n, k) = (self.shape.agents, self.shape.worlds);
        self.actions.fill(NOOP_ACTION);
        self.logp.fill(0.0);
        self.got.fill(false);
        self.seen.fill(false);
        self.round_max = [0; MAX_ROUNDS];
        self.step_rounds = usize::MAX;
        self.last_at = t0.0;
        let deadline = Deadline::after(self.cfg.step_deadline);
        loop {
            let Self { port, got, seen, gens, actions, logp, report, round_max, step_rounds, last_at, .. } = self;
            port.drain_actions(&mut |h, rows| {
                let j = h.agent as usize;
                if j >= n {
                    return;
                }
                seen[j] = true;
                gens[j] = h.board_gen;
                if h.kind != ACTION_ACT || (h.episode, h.step) != (episode, step) || got[j] {
                    return;
                }
                got[j] = true;
                *last_at = Instant::now();
                for (w, row) in rows.iter().take(k).enumerate() {
                    if (row.action as usize) < NUM_ACTIONS && row.logp.is_finite() {
                        actions[w * n + j] = row.action;
                        logp[w * n + j] = row.logp;
                    } else {
                        report.faults.push(Fault { episode, step, agent: j, kind: "bad-action", process: "alive" });
                    }
                }
                let r = (h.rounds as usize).min(MAX_ROUNDS);
                *step_rounds = (*step_rounds).min(r);
                for (q, &ns) in h.round_done_ns[..r].iter().enumerate() {
                    round_max[q] = round_max[q].max(ns);
                }
            })
            .map_err(WorldError::Ipc)?;
            if (0..n).all(|j| !self.alive[j] || self.got[j]) {
                return Ok(());
            }
            match deadline.remaining() {
                Some(d) => self.port.wait(d.min(self.cfg.action_nap)).map_err(WorldError::Ipc)?,
                None => return Ok(()),
            }
        }
    }

    /// Stage: faults and rejoins decide who is expected next step; latency of a complete step.
    pub fn account_faults(&mut self, episode: u64, step: u32, t0: (Instant, u64)) {
        let n = self.shape.agents;
        let mut complete = true;
        for j in 0..n {
            if self.alive[j] && !self.got[j] {
                complete = false;
                self.alive[j] = false;
                let l = self.port.agent_liveness(j);
                let f = Fault { episode, step, agent: j, kind: "missed-deadline", process: l.as_str() };
                eprintln!(
                    "world: agent {j} missed the {:?} deadline at episode {episode} step {step} (process {}); acting no-op for it",
                    self.cfg.step_deadline, f.process
                );
                self.report.faults.push(f);
            } else if !self.alive[j] && (self.got[j] || self.seen[j]) {
                self.alive[j] = true;
                eprintln!("world: agent {j} rejoined at episode {episode} step {step}");
                self.report.faults.push(Fault {
                    episode,
                    step,
                    agent: j,
                    kind: "rejoined",
                    process: Liveness::Alive.as_str(),
                });
            }
        }
        let fills = (0..n).filter(|&j| !self.got[j]).count() * self.shape.worlds;
        self.episode_noops += fills as u32;
        self.report.noop_fills += fills as u64;
        if complete {
            self.report.complete_steps += 1;
            self.lat.push((self.last_at - t0.0).as_secs_f64() * 1e6);
            if self.step_rounds != usize::MAX {
                let r = self.step_rounds;
                if self.round_lat.len() < r {
                    self.round_lat.resize_with(r, Vec::new);
                }
                for q in 0..r {
                    self.round_lat[q].push(self.round_max[q].saturating_sub(t0.1) as f64 / 1e3);
                }
            }
        }
    }

    fn metrics(&self, episode: u64) -> EpisodeMetrics {
        let mut met = self.sim.episode_metrics();
        met.episode = episode;
        met.noop_fills = self.episode_noops;
        met.agents = self.shape.agents as u32;
        met.worlds = self.shape.worlds as u32;
        met
    }

    /// Stage: step the worlds with the actions and send the transition.
    pub fn step_and_publish(&mut self, episode: u64, step: u32) -> Result<(), WorldError> {
        let (n, k, t_len) = (self.shape.agents, self.shape.worlds, self.shape.episode_len);
        self.sim.step(&self.actions, &mut self.rewards);
        self.report.steps += 1;
        let last_step = step as usize + 1 == t_len;
        let h = TransitionHeader {
            episode,
            seq: self.seq,
            weights_version: self.weights_version,
            step,
            agents: n as u32,
            obstacles: self.sim.obstacles() as u32,
            worlds: k as u32,
            flags: if last_step { TRANSITION_LAST_STEP } else { 0 },
            _pad: 0,
            metrics: if last_step { self.metrics(episode) } else { EpisodeMetrics::default() },
        };
        let (actions, logp, rewards, got) = (&self.actions, &self.logp, &self.rewards, &self.got);
        self.port
            .send_transition(&h, &mut |rows| {
                for (w, row) in rows.iter_mut().enumerate() {
                    for j in 0..n {
                        row.action[j] = actions[w * n + j];
                        row.logp[j] = logp[w * n + j];
                        row.reward[j] = rewards[w * n + j];
                        row.acted[j] = got[j] as u8;
                    }
                }
            })
            .map_err(WorldError::Ipc)?;
        self.seq += 1;
        Ok(())
    }

    /// Stage: an episode ended: publish and record its metrics.
    pub fn finish_episode(&mut self, episode: u64) -> Result<(), WorldError> {
        let met = self.metrics(episode);
        self.port.send_metrics(&met).map_err(WorldError::Ipc)?;
        self.report.episodes.push(met);
        Ok(())
    }

    /// Stage: tell the agents to leave (a shutdown packet each).
    pub fn shutdown(&mut self) -> Result<(), WorldError> {
        let (n, k) = (self.shape.agents, self.shape.worlds);
        let items: Vec<SenseItem> =
            (0..k).map(|w| SenseItem { kind: SENSE_SELF, world: w as u32, ..Default::default() }).collect();
        for i in 0..n {
            let h = SensesHeader {
                episode: u64::MAX,
                flags: SENSES_SHUTDOWN,
                agent: i as u32,
                agents: n as u32,
                worlds: k as u32,
                ..Default::default()
            };
            self.port.send_senses(i, &h, &items).map_err(WorldError::Ipc)?;
        }
        Ok(())
    }

    fn finish(mut self) -> ServeReport {
        self.report.latency_us = Percentiles::of(&mut self.lat);
        self.report.rounds_us = self.round_lat.iter_mut().map(|v| Percentiles::of(v)).collect();
        self.report
    }
}
