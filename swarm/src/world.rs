//! The world server's step loop (`world-server serve`): owns K worlds,
//! publishes each step's agent states and, one way, the goals and obstacles,
//! waits (with a deadline) for every live agent's action, steps, and publishes
//! the transition and, per episode, the task metrics.
//!
//! Faults: an agent that misses the deadline is reported and marked dead in
//! the next frames (the others stop waiting for its messages); the world acts
//! no-op for it until a process with the same index answers again.

use core::time::Duration;
use std::time::Instant;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::service::Service;
use serde::Serialize;
use shm_types::payload::*;
use shm_types::NUM_ACTIONS;

use crate::runtime::{monotonic_ns, termination_requested, Deadline, Liveness, Run};
use crate::services::*;
use crate::stats::Percentiles;

/// K parallel worlds as the world server drives them (the integrator
/// implements it over `world_server::VecEnv`; [`crate::toy::ToyWorld`] is a stand-in).
pub trait WorldSim {
    /// World instances K.
    fn worlds(&self) -> usize;
    /// Agents per world N.
    fn agents(&self) -> usize;
    /// Obstacles per world.
    fn obstacles(&self) -> usize;
    /// Steps per episode T.
    fn episode_len(&self) -> usize;
    /// Starts episode `episode` (from `WorldConfig::first_episode`, default 1) in all worlds.
    fn reset(&mut self, episode: u64);
    /// Writes goals and obstacles into `out` (K rows, zeroed).
    fn write_entities(&self, out: &mut [EntityStates]);
    /// Writes agent positions and velocities into `out` (K rows, zeroed).
    fn write_agents(&self, out: &mut [AgentStates]);
    /// Steps all worlds: `actions[w * N + i]`; writes `rewards[w * N + i]`.
    fn step(&mut self, actions: &[u32], rewards: &mut [f32]);
    /// Task metrics of the episode just finished, over all worlds (the loop fills `episode` and `noop_fills`).
    fn episode_metrics(&self) -> EpisodeMetrics;
}

/// How the agents of a step learn that their neighbours' messages of a round are in.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum RoundSync {
    /// `Neighbours` for N <= [`AUTO_BARRIER_FROM`] - 1 agents, `Barrier` from
    /// there on (the default; measured: at N = 3 the extra hop through the world
    /// costs more than the few direct wake-ups, from N = 10 on the barrier wins).
    #[default]
    Auto,
    /// After publishing, an agent wakes only the world; once every live agent has
    /// published round r the world wakes every agent once. About 2N wake-ups per
    /// round whatever the density.
    Barrier,
    /// After publishing, an agent wakes each agent it senses: N x degree
    /// wake-ups per round, no role for the world.
    Neighbours,
}

impl core::str::FromStr for RoundSync {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "auto" => Ok(RoundSync::Auto),
            "barrier" => Ok(RoundSync::Barrier),
            "neighbours" | "neighbors" => Ok(RoundSync::Neighbours),
            _ => Err(format!("round sync: expected `auto`, `barrier` or `neighbours`, got {s:?}")),
        }
    }
}

/// [`RoundSync::Auto`] uses the barrier from this many agents on.
pub const AUTO_BARRIER_FROM: usize = 5;

/// Settings of the world server loop.
#[derive(Clone, Debug)]
pub struct WorldConfig {
    /// Run name.
    pub run: String,
    /// Episodes to run.
    pub episodes: u64,
    /// Number of the first episode (default 1); the episodes run are
    /// `first_episode .. first_episode + episodes`. The number is stamped on every
    /// frame and transition and handed to [`WorldSim::reset`].
    pub first_episode: u64,
    /// Sensing radius rho, sent to the agents in every frame.
    pub sensing_radius: f32,
    /// Per step, wait at most this long for the actions of live agents.
    pub step_deadline: Duration,
    /// Wait at most this long for all N agents to join at the start.
    pub join_timeout: Duration,
    /// Before each episode wait for weights newer than the last (training with the swarm collector).
    pub sync_weights: bool,
    /// How long to wait for such weights.
    pub weights_timeout: Duration,
    /// How message rounds are synchronised (announced to the agents in every frame).
    pub round_sync: RoundSync,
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
            join_timeout: Duration::from_secs(30),
            sync_weights: false,
            weights_timeout: Duration::from_secs(600),
            round_sync: RoundSync::Auto,
        }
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
    /// What the node list said about the agent's process: alive, dead, absent.
    pub process: &'static str,
}

/// What a world server run measured.
#[derive(Clone, Debug, Default, Serialize)]
pub struct ServeReport {
    /// Agents per world.
    pub agents: usize,
    /// Worlds.
    pub worlds: usize,
    /// Per-episode task metrics.
    pub episodes: Vec<EpisodeMetricsJson>,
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

/// [`EpisodeMetrics`] for reports.
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct EpisodeMetricsJson {
    /// Episode.
    pub episode: u64,
    /// Team return.
    pub reward: f32,
    /// T.
    #[serde(rename = "T")]
    pub t: f32,
    /// #col.
    pub col: f32,
    /// S (%).
    #[serde(rename = "S")]
    pub s: f32,
}

impl ServeReport {
    /// Means over episodes of (reward, T, col, S%).
    pub fn means(&self) -> (f64, f64, f64, f64) {
        let n = self.episodes.len().max(1) as f64;
        let m = |f: fn(&EpisodeMetricsJson) -> f32| self.episodes.iter().map(|e| f(e) as f64).sum::<f64>() / n;
        (m(|e| e.reward), m(|e| e.t), m(|e| e.col), m(|e| e.s))
    }

    /// The launch script's JSON object: `agents`, `reward`, `T`, `col`, `S`,
    /// `latency_us` {p50, p90, p99, max}, plus `rounds_us`, `steps`, `noop_fills`, `faults`.
    pub fn to_json(&self) -> serde_json::Value {
        let (reward, t, col, s) = self.means();
        let lat = |p: &Percentiles| serde_json::json!({"p50": p.p50, "p90": p.p90, "p99": p.p99, "max": p.max});
        serde_json::json!({
            "agents": self.agents,
            "worlds": self.worlds,
            "episodes": self.episodes.len(),
            "reward": reward,
            "T": t,
            "col": col,
            "S": s,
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
        let (reward, t, col, s) = self.means();
        let mut out = format!(
            "agents {}  worlds {}  episodes {}  steps {}\nreward {reward:.2}  T {t:.3}  #col {col:.2}  S {s:.1}%\n",
            self.agents,
            self.worlds,
            self.episodes.len(),
            self.steps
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
    /// A shared-memory operation failed.
    #[error("world ipc: {0}")]
    Ipc(String),
}

fn ipc(e: impl core::fmt::Debug) -> WorldError {
    WorldError::Ipc(format!("{e:?}"))
}

fn liveness_str(l: Liveness) -> &'static str {
    match l {
        Liveness::Alive => "alive",
        Liveness::Dead => "dead",
        Liveness::Absent => "absent",
    }
}

/// Runs `cfg.episodes` episodes of `sim` as the world server of run `cfg.run`.
/// Generic over the iceoryx2 service type (see [`crate::agent::run_agent`]).
/// On return every port and the node are dropped and the run's iceoryx2 root
/// folder is removed if this was the last process using it.
pub fn run_world_server<S: Service, W: WorldSim>(cfg: &WorldConfig, sim: &mut W) -> Result<ServeReport, WorldError> {
    let res = serve::<S, W>(cfg, sim);
    if let Ok(run) = Run::new(&cfg.run) {
        run.remove_root_if_empty();
    }
    res
}

fn serve<S: Service, W: WorldSim>(cfg: &WorldConfig, sim: &mut W) -> Result<ServeReport, WorldError> {
    let run = Run::new(&cfg.run).map_err(WorldError::Config)?;
    let (k, n, m, t_len) = (sim.worlds(), sim.agents(), sim.obstacles(), sim.episode_len());
    if k == 0 || k > MAX_WORLDS {
        return Err(WorldError::Config(format!("worlds: must be 1..={MAX_WORLDS}, got {k}")));
    }
    if n == 0 || n > MAX_AGENTS {
        return Err(WorldError::Config(format!("agents: must be 1..={MAX_AGENTS}, got {n}")));
    }
    if m > MAX_OBSTACLES {
        return Err(WorldError::Config(format!("obstacles: at most {MAX_OBSTACLES}, got {m}")));
    }
    if t_len == 0 {
        return Err(WorldError::Config("episode_len: must be at least 1".into()));
    }
    if cfg.episodes == 0 {
        return Err(WorldError::Config("episodes: must be at least 1".into()));
    }
    if cfg.first_episode == 0 || cfg.first_episode.checked_add(cfg.episodes).is_none() {
        return Err(WorldError::Config(format!("first_episode: must be at least 1, got {}", cfg.first_episode)));
    }
    if !cfg.sensing_radius.is_finite() || cfg.sensing_radius <= 0.0 {
        return Err(WorldError::Config(format!("sensing_radius: must be positive, got {}", cfg.sensing_radius)));
    }

    let node = run.node::<S>(&run.names.world_node()).map_err(WorldError::Ipc)?;
    let svc = RunServices::create(&node, &run, RunShape { agents: n, worlds: k, episode_len: t_len })
        .map_err(WorldError::Ipc)?;
    let frame_pub = row_publisher(&svc.frame, k).map_err(WorldError::Ipc)?;
    let ent_pub = row_publisher(&svc.entities, k).map_err(WorldError::Ipc)?;
    let tr_pub = row_publisher(&svc.transitions, k).map_err(WorldError::Ipc)?;
    let met_pub = svc.metrics.publisher_builder().create().map_err(ipc)?;
    let act_sub = svc.actions.subscriber_builder().buffer_size(ACTION_BUFFER).create().map_err(ipc)?;
    let w_sub = svc.weights.subscriber_builder().create().map_err(ipc)?;
    let wake: Listener<S> = listener(&svc.world_wake).map_err(WorldError::Ipc)?;
    let agent_wake: Vec<Notifier<S>> =
        svc.agent_wake.iter().map(notifier).collect::<Result<_, _>>().map_err(WorldError::Ipc)?;
    let trainer_wake: Notifier<S> = notifier(&svc.trainer_wake).map_err(WorldError::Ipc)?;
    let barrier = match cfg.round_sync {
        RoundSync::Barrier => true,
        RoundSync::Neighbours => false,
        RoundSync::Auto => n >= AUTO_BARRIER_FROM,
    };
    let msg_subs = if barrier {
        svc.messages
            .iter()
            .map(|m| m.subscriber_builder().buffer_size(MESSAGE_BUFFER).create().map_err(ipc))
            .collect::<Result<Vec<_>, _>>()?
    } else {
        Vec::new()
    };
    // Per agent: message rounds published for the current step (barrier mode).
    let mut published = vec![0usize; n];
    let notify_agents = || {
        for nt in &agent_wake {
            let _ = nt.notify();
        }
    };

    let mut report = ServeReport { agents: n, worlds: k, ..Default::default() };
    let mut alive = vec![false; n];
    let mut seen = vec![false; n];

    // Startup: every agent announces itself (JOIN) before the first frame.
    let join = Deadline::after(cfg.join_timeout);
    loop {
        while let Some(s) = act_sub.receive().map_err(ipc)? {
            let j = s.user_header().agent as usize;
            if j < n {
                alive[j] = true;
            }
        }
        if alive.iter().all(|&a| a) {
            break;
        }
        if termination_requested() {
            report.interrupted = true;
            return Ok(report);
        }
        match join.remaining() {
            Some(d) => {
                let _ = wake.timed_wait(|_| {}, d.min(Duration::from_millis(100)));
            }
            None => {
                let missing = (0..n).filter(|&j| !alive[j]).collect();
                return Err(WorldError::JoinTimeout { missing, timeout: cfg.join_timeout });
            }
        }
    }

    let mut states = vec![AgentStates::default(); k];
    let mut ents = vec![EntityStates::default(); k];
    let mut actions = vec![NOOP_ACTION; k * n];
    let mut logp = vec![0f32; k * n];
    let mut rewards = vec![0f32; k * n];
    let mut got = vec![false; n];
    let mut round_max;
    let mut lat: Vec<f64> = Vec::new();
    let mut round_lat: Vec<Vec<f64>> = Vec::new();
    let mut max_rounds = 0usize;
    let mut weights_version = 0u64;
    let mut seq = 0u64;
    let mut prev_version = 0u64;

    'episodes: for episode in cfg.first_episode..cfg.first_episode + cfg.episodes {
        if cfg.sync_weights {
            let until = Deadline::after(cfg.weights_timeout);
            loop {
                while let Some(s) = w_sub.receive().map_err(ipc)? {
                    weights_version = weights_version.max(s.user_header().version);
                }
                // Each episode (training iteration) needs weights newer than the last one's.
                if weights_version > prev_version {
                    break;
                }
                if termination_requested() {
                    report.interrupted = true;
                    break 'episodes;
                }
                match until.remaining() {
                    Some(d) => {
                        let _ = wake.timed_wait(|_| {}, d.min(Duration::from_millis(100)));
                    }
                    None => {
                        return Err(WorldError::WeightsTimeout { have: weights_version, timeout: cfg.weights_timeout })
                    }
                }
            }
        }
        prev_version = weights_version;
        sim.reset(episode);
        {
            let s = ent_pub.loan_slice_uninit(k).map_err(ipc)?;
            let mut s = s.write_from_fn(|_| EntityStates::default());
            sim.write_entities(s.payload_mut());
            ents.copy_from_slice(s.payload());
            *s.user_header_mut() =
                EntitiesHeader { episode, agents: n as u32, obstacles: m as u32, worlds: k as u32, _pad: 0 };
            s.send().map_err(ipc)?;
        }
        let mut episode_noops = 0u32;
        for step in 0..t_len as u32 {
            // Publish the frame.
            let mut alive_mask = [0u8; MAX_AGENTS];
            for j in 0..n {
                alive_mask[j] = alive[j] as u8;
            }
            let t0;
            {
                let s = frame_pub.loan_slice_uninit(k).map_err(ipc)?;
                let mut s = s.write_from_fn(|_| AgentStates::default());
                sim.write_agents(s.payload_mut());
                states.copy_from_slice(s.payload());
                let publish_ns = monotonic_ns();
                *s.user_header_mut() = FrameHeader {
                    episode,
                    publish_ns,
                    weights_version: if cfg.sync_weights { weights_version } else { 0 },
                    step,
                    agents: n as u32,
                    worlds: k as u32,
                    flags: if step == 0 { FRAME_EPISODE_START } else { 0 }
                        | if barrier { FRAME_ROUND_BARRIER } else { 0 },
                    sensing_radius: cfg.sensing_radius,
                    _pad: 0,
                    alive: alive_mask,
                };
                t0 = (Instant::now(), publish_ns);
                s.send().map_err(ipc)?;
            }
            notify_agents();

            // Collect the actions.
            actions.fill(NOOP_ACTION);
            logp.fill(0.0);
            got.fill(false);
            seen.fill(false);
            round_max = [0; MAX_ROUNDS];
            let mut last_at = t0.0;
            let mut step_rounds = usize::MAX;
            let deadline = Deadline::after(cfg.step_deadline);
            published.fill(0);
            let mut released = 0usize;
            loop {
                while let Some(s) = act_sub.receive().map_err(ipc)? {
                    let h = *s.user_header();
                    let j = h.agent as usize;
                    if j >= n {
                        continue;
                    }
                    seen[j] = true;
                    if h.kind != ACTION_ACT || (h.episode, h.step) != (episode, step) || got[j] {
                        continue;
                    }
                    got[j] = true;
                    last_at = Instant::now();
                    for (w, row) in s.payload().iter().take(k).enumerate() {
                        if (row.action as usize) < NUM_ACTIONS && row.logp.is_finite() {
                            actions[w * n + j] = row.action;
                            logp[w * n + j] = row.logp;
                        } else {
                            report.faults.push(Fault { episode, step, agent: j, kind: "bad-action", process: "alive" });
                        }
                    }
                    let r = (h.rounds as usize).min(MAX_ROUNDS);
                    step_rounds = step_rounds.min(r);
                    for (q, &ns) in h.round_done_ns[..r].iter().enumerate() {
                        round_max[q] = round_max[q].max(ns);
                    }
                }
                if (0..n).all(|j| !alive[j] || got[j]) {
                    break;
                }
                if barrier {
                    for sub in &msg_subs {
                        while let Some(s) = sub.receive().map_err(ipc)? {
                            let h = s.user_header();
                            let j = h.agent as usize;
                            if j < n && (h.episode, h.step) == (episode, step) {
                                published[j] = published[j].max(h.round as usize + 1);
                            }
                        }
                    }
                    // Release every round that all live agents still in the step have published.
                    let mut woke = false;
                    while released < MAX_ROUNDS && (0..n).all(|j| !alive[j] || got[j] || published[j] > released) {
                        released += 1;
                        woke = true;
                    }
                    if woke {
                        notify_agents();
                        continue;
                    }
                }
                match deadline.remaining() {
                    Some(d) => {
                        let _ = wake.timed_wait(|_| {}, d);
                    }
                    None => break,
                }
            }

            // Faults and rejoins decide who is expected next step.
            let mut complete = true;
            let mut rejoined = false;
            for j in 0..n {
                if alive[j] && !got[j] {
                    complete = false;
                    alive[j] = false;
                    let l = run.node_liveness::<S>(&run.names.agent_node(j));
                    if l == Liveness::Dead {
                        node.try_cleanup_dead_nodes();
                    }
                    let f = Fault { episode, step, agent: j, kind: "missed-deadline", process: liveness_str(l) };
                    eprintln!(
                        "world: agent {j} missed the {:?} deadline at episode {episode} step {step} (process {}); acting no-op for it",
                        cfg.step_deadline, f.process
                    );
                    report.faults.push(f);
                } else if !alive[j] && (got[j] || seen[j]) {
                    alive[j] = true;
                    rejoined = true;
                    eprintln!("world: agent {j} rejoined at episode {episode} step {step}");
                    report.faults.push(Fault { episode, step, agent: j, kind: "rejoined", process: "alive" });
                }
            }
            if rejoined {
                // Re-send this episode's goals and obstacles: a restarted agent's
                // subscriber gets them (and the history) on this send.
                let s = ent_pub.loan_slice_uninit(k).map_err(ipc)?;
                let mut s = s.write_from_slice(&ents);
                *s.user_header_mut() =
                    EntitiesHeader { episode, agents: n as u32, obstacles: m as u32, worlds: k as u32, _pad: 0 };
                s.send().map_err(ipc)?;
            }
            let fills = (0..n).filter(|&j| !got[j]).count() * k;
            episode_noops += fills as u32;
            report.noop_fills += fills as u64;
            if complete {
                report.complete_steps += 1;
                lat.push((last_at - t0.0).as_secs_f64() * 1e6);
                if step_rounds != usize::MAX {
                    max_rounds = max_rounds.max(step_rounds);
                    round_lat.resize_with(max_rounds, Vec::new);
                    for q in 0..step_rounds {
                        round_lat[q].push(round_max[q].saturating_sub(t0.1) as f64 / 1e3);
                    }
                }
            }

            sim.step(&actions, &mut rewards);
            report.steps += 1;
            let last_step = step as usize + 1 == t_len;
            let mut met = EpisodeMetrics::default();
            if last_step {
                met = sim.episode_metrics();
                met.episode = episode;
                met.noop_fills = episode_noops;
                met.agents = n as u32;
                met.worlds = k as u32;
            }
            {
                let s = tr_pub.loan_slice_uninit(k).map_err(ipc)?;
                let mut s = s.write_from_fn(|_| TransitionRow::default());
                for (w, row) in s.payload_mut().iter_mut().enumerate() {
                    row.pos = states[w].pos;
                    row.vel = states[w].vel;
                    row.goal = ents[w].goal;
                    row.obstacle = ents[w].obstacle;
                    row.obstacles = ents[w].obstacles;
                    for j in 0..n {
                        row.action[j] = actions[w * n + j];
                        row.logp[j] = logp[w * n + j];
                        row.reward[j] = rewards[w * n + j];
                        row.acted[j] = got[j] as u8;
                    }
                }
                *s.user_header_mut() = TransitionHeader {
                    episode,
                    seq,
                    weights_version,
                    step,
                    agents: n as u32,
                    obstacles: m as u32,
                    worlds: k as u32,
                    flags: if last_step { TRANSITION_LAST_STEP } else { 0 },
                    _pad: 0,
                    metrics: met,
                };
                s.send().map_err(ipc)?;
                seq += 1;
                let _ = trainer_wake.notify();
            }
            if termination_requested() {
                report.interrupted = true;
                break 'episodes;
            }
        }
        let mut met = sim.episode_metrics();
        met.episode = episode;
        met.noop_fills = episode_noops;
        met.agents = n as u32;
        met.worlds = k as u32;
        met_pub.send_copy(met).map_err(ipc)?;
        let _ = trainer_wake.notify();
        report.episodes.push(EpisodeMetricsJson {
            episode,
            reward: met.reward,
            t: met.time_fraction,
            col: met.collisions,
            s: met.success * 100.0,
        });
    }

    // Tell the agents to leave.
    {
        let s = frame_pub.loan_slice_uninit(k).map_err(ipc)?;
        let mut s = s.write_from_fn(|_| AgentStates::default());
        *s.user_header_mut() = FrameHeader {
            episode: u64::MAX,
            flags: FRAME_SHUTDOWN,
            agents: n as u32,
            worlds: k as u32,
            ..Default::default()
        };
        s.send().map_err(ipc)?;
    }
    notify_agents();
    report.latency_us = Percentiles::of(&mut lat);
    report.rounds_us = round_lat.iter_mut().map(|v| Percentiles::of(v)).collect();
    Ok(report)
}
