//! One agent's decentralised step loop (`agent-proc`): serves agent `i` in all
//! K worlds of a run.
//!
//! Per step: take the newest frame; compute what it senses; for each message
//! round publish its message and wait (with a per-step deadline) for the
//! messages of the agents it senses; run the actor; publish the action.
//! Between episodes it loads newer weights. It exits cleanly when the world
//! shuts down or disappears, or on SIGTERM/SIGINT.

use core::time::Duration;
use std::time::Instant;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::service::Service;
use shm_types::payload::*;

use crate::runtime::{monotonic_ns, termination_requested, Deadline, Liveness, Run};
use crate::sensing::Sensing;
use crate::services::*;

/// What a brain sees of one step, for all K worlds.
pub struct StepCtx<'a> {
    /// This agent's index i.
    pub agent: usize,
    /// Agents per world (N).
    pub agents: usize,
    /// Obstacles per world.
    pub obstacles: usize,
    /// Episode (from 1).
    pub episode: u64,
    /// Step within the episode (from 0).
    pub step: u32,
    /// Agent states, K rows (a zero-copy view of the world's frame). Read only
    /// one's own entry and those of the agents in `sensed`.
    pub frame: &'a [AgentStates],
    /// Goals and obstacles, K rows. Read only one's own goal and what `sensed` lists.
    pub entities: &'a [EntityStates],
    /// What this agent senses in each world.
    pub sensed: &'a Sensing,
}

impl StepCtx<'_> {
    /// Number of worlds K.
    pub fn worlds(&self) -> usize {
        self.frame.len()
    }
}

/// The messages the sensed agents sent in one round (or none, before round 0),
/// and the beacons they sent this episode.
pub struct Inbox<'a> {
    store: Option<&'a MessageStore>,
    round: Option<usize>,
    episode: u64,
    step: u32,
}

impl Inbox<'_> {
    /// An inbox with no messages and no beacons.
    pub fn empty() -> Inbox<'static> {
        Inbox { store: None, round: None, episode: 0, step: 0 }
    }

    /// Agent `j`'s message for world `w`, or `None` if it did not arrive before
    /// the deadline (treat the neighbour as absent).
    pub fn get(&self, j: usize, w: usize) -> Option<&MessageRow> {
        let (store, round) = (self.store?, self.round?);
        store.get(j, round, self.episode, self.step).and_then(|rows| rows.get(w))
    }

    /// Agent `j`'s beacon for world `w` in this episode (from any of its messages
    /// of this episode), or `None` if none arrived (treat the neighbour as absent).
    pub fn beacon(&self, j: usize, w: usize) -> Option<[f32; BEACON_WIDTH]> {
        let store = self.store?;
        store.has_beacon(j, self.episode).then(|| store.beacons[j].get(w).copied()).flatten()
    }
}

/// Received messages, one slot per (sender, round), stamped with the step; and
/// per sender the beacons of its newest message, stamped with the episode.
pub struct MessageStore {
    rounds: usize,
    stamp: Vec<Option<(u64, u32)>>,
    rows: Vec<Vec<MessageRow>>,
    beacon_episode: Vec<u64>,
    beacons: Vec<Vec<[f32; BEACON_WIDTH]>>,
}

impl MessageStore {
    fn new(agents: usize, rounds: usize, worlds: usize) -> Self {
        let slots = agents * rounds.max(1);
        MessageStore {
            rounds: rounds.max(1),
            stamp: vec![None; slots],
            rows: (0..slots).map(|_| vec![MessageRow::default(); worlds]).collect(),
            beacon_episode: vec![0; agents],
            beacons: vec![vec![[0.0; BEACON_WIDTH]; worlds]; agents],
        }
    }

    fn get(&self, j: usize, round: usize, episode: u64, step: u32) -> Option<&[MessageRow]> {
        let s = j * self.rounds + round;
        (self.stamp.get(s)? == &Some((episode, step))).then(|| self.rows[s].as_slice())
    }

    fn has(&self, j: usize, round: usize, episode: u64, step: u32) -> bool {
        self.get(j, round, episode, step).is_some()
    }

    /// Whether agent `j`'s beacons of `episode` are in (episodes count from 1).
    fn has_beacon(&self, j: usize, episode: u64) -> bool {
        self.beacon_episode.get(j) == Some(&episode)
    }

    /// Stores a received message unless older than the current step; its
    /// beacons are kept if they are from the current episode.
    fn put(&mut self, h: &MessageHeader, rows: &[MessageRow], now: (u64, u32)) {
        let (j, r) = (h.agent as usize, h.round as usize);
        if j < self.beacon_episode.len() && h.episode == now.0 && self.beacon_episode[j] != now.0 {
            for (b, row) in self.beacons[j].iter_mut().zip(rows) {
                *b = row.beacon;
            }
            self.beacon_episode[j] = now.0;
        }
        if r >= self.rounds || (h.episode, h.step) < now {
            return;
        }
        let s = j * self.rounds + r;
        if s >= self.stamp.len() {
            return;
        }
        let dst = &mut self.rows[s];
        let n = dst.len().min(rows.len());
        dst[..n].copy_from_slice(&rows[..n]);
        self.stamp[s] = Some((h.episode, h.step));
    }
}

/// The decision-making part of an agent process: the GNN layers and the actor
/// (the integrator implements it over `policy::decentral`; [`crate::toy::ToyBrain`]
/// is a stand-in).
pub trait AgentBrain {
    /// Number of message rounds per step (0: act on the frame alone).
    fn rounds(&self) -> usize;

    /// Whether round 0 only exchanges beacons (see [`Self::beacon`]). The runtime
    /// then runs round 0 only when the beacon of a sensed agent is not in yet for
    /// this episode (the episode's first step; after a neighbour rejoins) and
    /// skips it otherwise: beacons are constant within an episode and every
    /// message carries its sender's.
    fn beacon_round(&self) -> bool {
        false
    }

    /// This agent's per-episode constant for world `w` (e.g. its goal), sent with
    /// every message it publishes.
    fn beacon(&self, _ctx: &StepCtx, _w: usize) -> [f32; BEACON_WIDTH] {
        [0.0; BEACON_WIDTH]
    }

    /// A new episode starts in all worlds (reset recurrent state).
    fn begin_episode(&mut self, ctx: &StepCtx);

    /// Writes this agent's message of `round` for every world into `out` (K rows,
    /// zeroed). `inbox` holds the sensed agents' messages of `round - 1`
    /// (empty for round 0).
    fn message(&mut self, round: usize, ctx: &StepCtx, inbox: &Inbox, out: &mut [MessageRow]);

    /// Writes the action and its log-probability for every world into `out` (K
    /// rows). `inbox` holds the messages of the last round.
    fn act(&mut self, ctx: &StepCtx, inbox: &Inbox, out: &mut [ActionRow]);

    /// Replaces the weights (called only between episodes).
    fn load_weights(&mut self, version: u64, params: &[f32]) -> Result<(), String>;
}

/// Settings of one agent process.
#[derive(Clone, Debug)]
pub struct AgentConfig {
    /// Run name.
    pub run: String,
    /// Agent index i.
    pub agent: usize,
    /// Wait this long for the world server's services and its first frame.
    pub startup_timeout: Duration,
    /// Per step, wait at most this long (from the frame) for neighbours' messages.
    pub message_deadline: Duration,
    /// With no new frame, check the world's liveness this often.
    pub idle_tick: Duration,
    /// With no new frame, check whether the world's process still lives this often
    /// (listing the nodes parses one file per process: with 65 processes polling
    /// every 100 ms that alone starved the start-up of a 64-agent swarm).
    pub liveness_interval: Duration,
    /// Give up when no frame arrived for this long while the world lives.
    pub idle_timeout: Duration,
    /// Wait this long for the weight version a frame asks for.
    pub weights_timeout: Duration,
    /// Leave after serving this many steps (tests: an agent that vanishes).
    pub max_steps: Option<u64>,
    /// Weight version already loaded into the brain (e.g. from a checkpoint).
    pub initial_weights_version: u64,
}

impl AgentConfig {
    /// Defaults for agent `agent` of run `run`.
    pub fn new(run: &str, agent: usize) -> Self {
        AgentConfig {
            run: run.to_string(),
            agent,
            startup_timeout: Duration::from_secs(30),
            message_deadline: Duration::from_millis(100),
            idle_tick: Duration::from_millis(100),
            liveness_interval: Duration::from_secs(1),
            idle_timeout: Duration::from_secs(600),
            weights_timeout: Duration::from_secs(30),
            max_steps: None,
            initial_weights_version: 0,
        }
    }
}

/// Why an agent loop ended without error.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AgentExit {
    /// The world server announced its shutdown.
    Shutdown,
    /// The world server's process is gone (killed or exited).
    WorldGone,
    /// SIGTERM or SIGINT.
    Terminated,
    /// No frame for `idle_timeout`.
    IdleTimeout,
    /// `max_steps` served.
    StepLimit,
}

/// What an agent loop did.
#[derive(Clone, Debug)]
pub struct AgentReport {
    /// Why it ended.
    pub exit: AgentExit,
    /// Steps served.
    pub steps: u64,
    /// Neighbour messages given up on after the deadline.
    pub missing_messages: u64,
    /// Weight version in use at the end.
    pub weights_version: u64,
    /// Steps on which a beacons-only round 0 ran (see [`AgentBrain::beacon_round`]).
    pub beacon_rounds: u64,
}

/// Failures of [`run_agent`].
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    /// Impossible settings (names the field).
    #[error("agent config: {0}")]
    Config(String),
    /// The world server's services did not appear, or no first frame came.
    #[error("agent startup: {0}")]
    Startup(String),
    /// A shared-memory operation failed.
    #[error("agent ipc: {0}")]
    Ipc(String),
    /// Weights the world asked for did not arrive or did not fit the brain.
    #[error("agent weights: {0}")]
    Weights(String),
}

/// Moves every waiting message of the agents `from` into `store`.
fn drain_messages<S: Service>(
    subs: &[Option<RowSubscriber<S, MessageRow, MessageHeader>>],
    from: &[u16],
    store: &mut MessageStore,
    now: (u64, u32),
) -> Result<(), AgentError> {
    for &j in from {
        if let Some(sub) = &subs[j as usize] {
            while let Some(s) = sub.receive().map_err(ipc)? {
                store.put(s.user_header(), s.payload(), now);
            }
        }
    }
    Ok(())
}

fn ipc(e: impl core::fmt::Debug) -> AgentError {
    AgentError::Ipc(format!("{e:?}"))
}

/// Runs agent `cfg.agent` of run `cfg.run` until the world shuts down or goes away.
/// Generic over the iceoryx2 service type: `ipc::Service` between processes,
/// `local::Service` for roles as threads in tests.
/// On return the run's iceoryx2 root folder is removed if this was the last
/// process using it.
pub fn run_agent<S: Service, B: AgentBrain>(cfg: &AgentConfig, brain: &mut B) -> Result<AgentReport, AgentError> {
    let res = agent_loop::<S, B>(cfg, brain);
    if let Ok(run) = Run::new(&cfg.run) {
        run.remove_root_if_empty();
    }
    res
}

fn agent_loop<S: Service, B: AgentBrain>(cfg: &AgentConfig, brain: &mut B) -> Result<AgentReport, AgentError> {
    let run = Run::new(&cfg.run).map_err(AgentError::Config)?;
    if brain.rounds() > MAX_ROUNDS {
        return Err(AgentError::Config(format!("rounds: {} exceeds MAX_ROUNDS {MAX_ROUNDS}", brain.rounds())));
    }
    let me = cfg.agent;
    let node = run.node::<S>(&run.names.agent_node(me)).map_err(AgentError::Ipc)?;
    let world_node = run.names.world_node();

    // The world server creates the services; wait for them (not spinning: 20 ms naps).
    let startup = Deadline::after(cfg.startup_timeout);
    let t_start = Instant::now();
    let trace = std::env::var_os("INFORMARL_TRACE_STARTUP").is_some();
    let svc = loop {
        match RunServices::open(&node, &run) {
            Ok(s) => break s,
            Err(e) => {
                if trace {
                    eprintln!("agent {me}: open failed after {:?}: {e}", t_start.elapsed());
                }
                if termination_requested() {
                    return Ok(AgentReport {
                        exit: AgentExit::Terminated,
                        steps: 0,
                        missing_messages: 0,
                        weights_version: 0,
                        beacon_rounds: 0,
                    });
                }
                if startup.remaining().is_none() {
                    return Err(AgentError::Startup(format!("world server of run {:?} not found: {e}", cfg.run)));
                }
                std::thread::sleep(Duration::from_millis(20));
            }
        }
    };
    if trace {
        eprintln!("agent {me}: services open after {:?}", t_start.elapsed());
    }
    let RunShape { agents: n, worlds: k, .. } = svc.shape;
    if me >= n {
        return Err(AgentError::Config(format!("agent: index {me} out of range for a run with {n} agents")));
    }
    let rounds = brain.rounds();

    let msg_pub = row_publisher(&svc.messages[me], k).map_err(AgentError::Ipc)?;
    let act_pub = row_publisher(&svc.actions, k).map_err(AgentError::Ipc)?;
    let frame_sub = svc.frame.subscriber_builder().buffer_size(FRAME_BUFFER).create().map_err(ipc)?;
    let ent_sub = svc.entities.subscriber_builder().create().map_err(ipc)?;
    let w_sub = svc.weights.subscriber_builder().create().map_err(ipc)?;
    let mut msg_subs = Vec::with_capacity(n);
    for j in 0..n {
        msg_subs.push(if j == me {
            None
        } else {
            Some(svc.messages[j].subscriber_builder().buffer_size(MESSAGE_BUFFER).create().map_err(ipc)?)
        });
    }
    let wake: Listener<S> = listener(&svc.agent_wake[me]).map_err(AgentError::Ipc)?;
    let world_wake: Notifier<S> = notifier(&svc.world_wake).map_err(AgentError::Ipc)?;
    let mut peers: Vec<Option<Notifier<S>>> = Vec::with_capacity(n);
    for j in 0..n {
        peers.push(if j == me { None } else { Some(notifier(&svc.agent_wake[j]).map_err(AgentError::Ipc)?) });
    }

    let send_join = || -> Result<(), AgentError> {
        let s = act_pub.loan_slice_uninit(k).map_err(ipc)?;
        let mut s = s.write_from_fn(|_| ActionRow::default());
        *s.user_header_mut() = ActionHeader { agent: me as u32, kind: ACTION_JOIN, ..Default::default() };
        s.send().map_err(ipc)?;
        let _ = world_wake.notify();
        Ok(())
    };
    if trace {
        eprintln!("agent {me}: ports created after {:?}", t_start.elapsed());
    }
    send_join()?;

    let mut store = MessageStore::new(n, rounds, k);
    let mut sensing = Sensing::default();
    let mut entities = vec![EntityStates::default(); k];
    let mut entities_episode = 0u64;
    let mut obstacles = 0usize;
    let mut version = cfg.initial_weights_version;
    let mut weights_buf: Vec<f32> = Vec::new();
    let mut served: Option<(u64, u32)> = None;
    let mut episode = 0u64;
    let (mut steps, mut missing_total) = (0u64, 0u64);
    let mut last_frame = Instant::now();
    let mut last_check = Instant::now();
    let mut last_join = Instant::now();
    let beacon_rounds = std::cell::Cell::new(0u64);
    let report = |exit, steps, missing_messages, weights_version| {
        Ok(AgentReport { exit, steps, missing_messages, weights_version, beacon_rounds: beacon_rounds.get() })
    };

    loop {
        if termination_requested() {
            return report(AgentExit::Terminated, steps, missing_total, version);
        }
        // The newest frame; older ones are dropped.
        let mut newest = None;
        while let Some(s) = frame_sub.receive().map_err(ipc)? {
            newest = Some(s);
        }
        let frame = match newest {
            Some(f) if Some((f.user_header().episode, f.user_header().step)) != served => f,
            _ => {
                let _ = wake.timed_wait(|_| {}, cfg.idle_tick);
                if served.is_none() && last_join.elapsed() > Duration::from_millis(200) {
                    send_join()?;
                    last_join = Instant::now();
                }
                if last_check.elapsed() >= cfg.liveness_interval && last_frame.elapsed() >= cfg.idle_tick {
                    last_check = Instant::now();
                    if run.node_liveness::<S>(&world_node) != Liveness::Alive {
                        return report(AgentExit::WorldGone, steps, missing_total, version);
                    }
                    if served.is_none() {
                        if last_frame.elapsed() > cfg.startup_timeout {
                            return Err(AgentError::Startup("no frame from the world server".into()));
                        }
                    } else if last_frame.elapsed() > cfg.idle_timeout {
                        return report(AgentExit::IdleTimeout, steps, missing_total, version);
                    }
                }
                continue;
            }
        };
        last_frame = Instant::now();
        let hdr = *frame.user_header();
        if hdr.flags & FRAME_SHUTDOWN != 0 {
            return report(AgentExit::Shutdown, steps, missing_total, version);
        }
        if hdr.agents as usize != n || frame.payload().len() != k {
            return Err(AgentError::Ipc(format!(
                "frame shape {}x{} differs from the run's {n} agents x {k} worlds",
                hdr.agents,
                frame.payload().len()
            )));
        }
        let now = (hdr.episode, hdr.step);
        let deadline = Deadline::after(cfg.message_deadline);

        // Episode boundary: goals/obstacles of this episode, then weights.
        let new_episode = hdr.episode != episode;
        if new_episode {
            let wait_until = Deadline::after(cfg.weights_timeout);
            loop {
                while let Some(s) = ent_sub.receive().map_err(ipc)? {
                    let h = s.user_header();
                    if h.episode >= hdr.episode {
                        let rows = s.payload();
                        let m = rows.len().min(k);
                        entities[..m].copy_from_slice(&rows[..m]);
                        entities_episode = h.episode;
                        obstacles = (h.obstacles as usize).min(MAX_OBSTACLES);
                    }
                }
                if entities_episode >= hdr.episode {
                    break;
                }
                if termination_requested() {
                    return report(AgentExit::Terminated, steps, missing_total, version);
                }
                if run.node_liveness::<S>(&world_node) != Liveness::Alive {
                    return report(AgentExit::WorldGone, steps, missing_total, version);
                }
                match wait_until.remaining() {
                    Some(d) => {
                        let _ = wake.timed_wait(|_| {}, d.min(cfg.idle_tick));
                    }
                    None => return Err(AgentError::Ipc(format!("no goals/obstacles for episode {}", hdr.episode))),
                }
            }
            if entities_episode > hdr.episode {
                // This frame is from an episode already over: wait for a newer one.
                continue;
            }
            loop {
                let mut got = None;
                while let Some(s) = w_sub.receive().map_err(ipc)? {
                    let h = *s.user_header();
                    if h.version > version && h.len as usize == s.payload().len() {
                        weights_buf.clear();
                        weights_buf.extend_from_slice(s.payload());
                        got = Some(h);
                    }
                }
                if let Some(h) = got {
                    if weights_checksum(&weights_buf) != h.checksum {
                        return Err(AgentError::Weights(format!("weights v{}: checksum mismatch", h.version)));
                    }
                    brain.load_weights(h.version, &weights_buf).map_err(AgentError::Weights)?;
                    version = h.version;
                }
                if version >= hdr.weights_version {
                    break;
                }
                if termination_requested() {
                    return report(AgentExit::Terminated, steps, missing_total, version);
                }
                match wait_until.remaining() {
                    Some(d) => {
                        // Short naps: late subscribers get the blob when the
                        // trainer's publisher refreshes its connections.
                        let _ = wake.timed_wait(|_| {}, d.min(Duration::from_millis(10)));
                    }
                    None => {
                        return Err(AgentError::Weights(format!(
                            "weights v{} asked for by episode {} did not arrive (have v{version})",
                            hdr.weights_version, hdr.episode
                        )))
                    }
                }
            }
        }

        let rows = frame.payload();
        let rho = if hdr.sensing_radius > 0.0 { hdr.sensing_radius } else { shm_types::DEFAULT_SENSING_RADIUS };
        sensing.compute(me, n, obstacles, rho, rows, &entities, &hdr.alive[..n]);
        let ctx = StepCtx {
            agent: me,
            agents: n,
            obstacles,
            episode: hdr.episode,
            step: hdr.step,
            frame: rows,
            entities: &entities,
            sensed: &sensing,
        };
        if new_episode {
            brain.begin_episode(&ctx);
            episode = hdr.episode;
        }

        let barrier = hdr.flags & FRAME_ROUND_BARRIER != 0;
        let beacon_round = brain.beacon_round();
        let mut round_done = [0u64; MAX_ROUNDS];
        let mut missing = 0u32;
        let mut gave_up = false;
        for r in 0..rounds {
            // Round 0 of a beacon-round brain: skipped when every sensed agent's
            // beacon of this episode is already in (from its earlier messages).
            let beacons_only = r == 0 && beacon_round;
            if beacons_only {
                drain_messages(&msg_subs, sensing.union(), &mut store, now)?;
                if sensing.union().iter().all(|&j| store.has_beacon(j as usize, now.0)) {
                    round_done[0] = monotonic_ns();
                    continue;
                }
                beacon_rounds.set(beacon_rounds.get() + 1);
            }
            {
                let inbox = Inbox { store: Some(&store), round: r.checked_sub(1), episode: now.0, step: now.1 };
                let s = msg_pub.loan_slice_uninit(k).map_err(ipc)?;
                let mut s = s.write_from_fn(|_| MessageRow::default());
                brain.message(r, &ctx, &inbox, s.payload_mut());
                for (w, row) in s.payload_mut().iter_mut().enumerate() {
                    row.beacon = brain.beacon(&ctx, w);
                }
                *s.user_header_mut() =
                    MessageHeader { episode: now.0, step: now.1, round: r as u32, agent: me as u32, _pad: 0 };
                s.send().map_err(ipc)?;
            }
            if barrier {
                // The world wakes everyone once all live agents have published this round.
                let _ = world_wake.notify();
            } else {
                for &j in sensing.union() {
                    if let Some(p) = &peers[j as usize] {
                        let _ = p.notify();
                    }
                }
            }
            // Wait for round r from every sensed agent (until the step's deadline).
            // With the barrier, the world may see a sender's message (and wake us)
            // while that sender's `send` is still delivering to the other
            // subscribers: a wake-up that finds messages still missing is followed
            // by short naps (doubling from 50 us to 5 ms), since no further
            // wake-up will come for this round.
            // A beacons-only round 0 waits for the beacons, which a neighbour that
            // skipped the round sends with its round-1 message: no wake-up is due
            // for it in barrier mode, so that wait naps from the start.
            let mut nap: Option<Duration> = (beacons_only && barrier).then(|| Duration::from_micros(50));
            loop {
                drain_messages(&msg_subs, sensing.union(), &mut store, now)?;
                let pending = sensing
                    .union()
                    .iter()
                    .filter(|&&j| {
                        let j = j as usize;
                        if beacons_only {
                            !store.has_beacon(j, now.0)
                        } else {
                            !store.has(j, r, now.0, now.1)
                        }
                    })
                    .count();
                if pending == 0 {
                    break;
                }
                if gave_up {
                    missing += pending as u32;
                    break;
                }
                match deadline.remaining() {
                    Some(d) => {
                        let woken = match nap {
                            Some(t) => {
                                nap = Some((t * 2).min(Duration::from_millis(5)));
                                wake.timed_wait(|_| {}, d.min(t))
                            }
                            None => wake.timed_wait(|_| {}, d),
                        };
                        if barrier && nap.is_none() && woken.is_ok_and(|n| n > 0) {
                            nap = Some(Duration::from_micros(50));
                        }
                    }
                    None => {
                        gave_up = true;
                        missing += pending as u32;
                        break;
                    }
                }
            }
            round_done[r] = monotonic_ns();
        }

        {
            let inbox = Inbox { store: Some(&store), round: rounds.checked_sub(1), episode: now.0, step: now.1 };
            let s = act_pub.loan_slice_uninit(k).map_err(ipc)?;
            let mut s = s.write_from_fn(|_| ActionRow::default());
            brain.act(&ctx, &inbox, s.payload_mut());
            *s.user_header_mut() = ActionHeader {
                episode: now.0,
                weights_version: version,
                round_done_ns: round_done,
                sent_ns: monotonic_ns(),
                step: now.1,
                agent: me as u32,
                kind: ACTION_ACT,
                rounds: rounds as u32,
                missing_messages: missing,
                _pad: 0,
            };
            s.send().map_err(ipc)?;
            let _ = world_wake.notify();
        }
        drop(frame);
        served = Some(now);
        steps += 1;
        missing_total += missing as u64;
        if cfg.max_steps.is_some_and(|m| steps >= m) {
            return report(AgentExit::StepLimit, steps, missing_total, version);
        }
    }
}
