//! One agent's decentralised step loop (`agent-proc`): serves agent `i` in all
//! K worlds of a run.
//!
//! The loop is a sequence of named stages over an [`AgentPort`] (the transport
//! seam): [`AgentLoop::next_packet`] (the newest sensor packet: what the world
//! says this agent senses), [`AgentLoop::episode_boundary`] (weights),
//! [`AgentLoop::message_rounds`] (per round: write the message, wake the
//! sensed agents, wait with the step's deadline for theirs) and
//! [`AgentLoop::act`]. It exits cleanly when the world shuts down or
//! disappears, or on SIGTERM/SIGINT.

use core::time::Duration;
use std::time::Instant;

use shm_types::payload::*;

use crate::runtime::{monotonic_ns, termination_requested, Deadline, Liveness};
use crate::sensing::Senses;
use crate::transport::{AgentPort, OpenError, Transport};

/// What a brain sees of one step, for all K worlds: only what this agent senses.
pub struct StepCtx<'a> {
    /// This agent's index i.
    pub agent: usize,
    /// Agents per world (N).
    pub agents: usize,
    /// Episode (from 1).
    pub episode: u64,
    /// Step within the episode (from 0).
    pub step: u32,
    /// This step's sensor packet: itself (with its assigned goal) and the agents,
    /// goal entities and obstacles within rho, per world.
    pub senses: &'a Senses,
}

impl StepCtx<'_> {
    /// Number of worlds K.
    pub fn worlds(&self) -> usize {
        self.senses.worlds()
    }
}

/// The messages the sensed agents sent in one round (or none, before round 0),
/// and the beacons they sent.
pub struct Inbox<'a> {
    store: Option<&'a MessageStore>,
    round: Option<usize>,
}

impl Inbox<'_> {
    /// An inbox with no messages and no beacons.
    pub fn empty() -> Inbox<'static> {
        Inbox { store: None, round: None }
    }

    /// Agent `j`'s message for world `w`, or `None` if it did not arrive before
    /// the deadline (treat the neighbour as absent).
    pub fn get(&self, j: usize, w: usize) -> Option<&MessageRow> {
        let (store, round) = (self.store?, self.round?);
        store.get(j, round, w)
    }

    /// Agent `j`'s beacon for world `w` (valid for this episode, or this step
    /// when goals are assigned every step), or `None` if none arrived.
    pub fn beacon(&self, j: usize, w: usize) -> Option<[f32; BEACON_WIDTH]> {
        let store = self.store?;
        store.beacon(j, w)
    }
}

/// Received messages, one slot per (sender, round, world) stamped with the
/// step; and per sender the beacons of its messages with their validity.
pub struct MessageStore {
    rounds: usize,
    worlds: usize,
    now: (u64, u32),
    per_step_beacons: bool,
    stamp: Vec<(u64, u32)>,
    rows: Vec<MessageRow>,
    beacon_stamp: Vec<(u64, u32)>,
    beacons: Vec<[f32; BEACON_WIDTH]>,
}

impl MessageStore {
    fn new(agents: usize, rounds: usize, worlds: usize) -> Self {
        let slots = agents * rounds.max(1) * worlds;
        MessageStore {
            rounds: rounds.max(1),
            worlds,
            now: (0, 0),
            per_step_beacons: false,
            stamp: vec![(0, 0); slots],
            rows: vec![MessageRow::default(); slots],
            beacon_stamp: vec![(0, 0); agents * worlds],
            beacons: vec![[0.0; BEACON_WIDTH]; agents * worlds],
        }
    }

    fn at(&self, j: usize, round: usize, w: usize) -> usize {
        (j * self.rounds + round) * self.worlds + w
    }

    fn get(&self, j: usize, round: usize, w: usize) -> Option<&MessageRow> {
        if round >= self.rounds || w >= self.worlds {
            return None;
        }
        let s = self.at(j, round, w);
        (self.stamp.get(s)? == &self.now).then(|| &self.rows[s])
    }

    /// Whether agent `j` sent round `round` of this step in every world.
    fn has(&self, j: usize, round: usize) -> bool {
        (0..self.worlds).all(|w| self.get(j, round, w).is_some())
    }

    fn beacon_valid(&self, stamp: (u64, u32)) -> bool {
        if self.per_step_beacons {
            stamp == self.now
        } else {
            stamp.0 == self.now.0
        }
    }

    /// Whether agent `j`'s beacons are in and still valid in every world.
    fn has_beacon(&self, j: usize) -> bool {
        (0..self.worlds).all(|w| self.beacon(j, w).is_some())
    }

    /// Agent `j`'s beacon for world `w` if in and still valid.
    fn beacon(&self, j: usize, w: usize) -> Option<[f32; BEACON_WIDTH]> {
        if w >= self.worlds {
            return None;
        }
        let s = j * self.worlds + w;
        let stamp = *self.beacon_stamp.get(s)?;
        (stamp.0 != 0 && self.beacon_valid(stamp)).then(|| self.beacons[s])
    }

    /// Takes a slot read from agent `j`'s board for world `w`: keeps its message
    /// if it is of this step, and its beacon if still valid.
    fn put(&mut self, j: usize, w: usize, slot: &BoardSlot) {
        let stamp = (slot.episode, slot.step);
        if slot.episode == 0 || w >= self.worlds {
            return;
        }
        if self.beacon_valid(stamp) {
            let b = j * self.worlds + w;
            self.beacons[b] = slot.row.beacon;
            self.beacon_stamp[b] = stamp;
        }
        if stamp == self.now && (slot.round as usize) < self.rounds {
            let s = self.at(j, slot.round as usize, w);
            self.rows[s] = slot.row;
            self.stamp[s] = stamp;
        }
    }
}

/// The decision-making part of an agent process: the GNN layers and the actor
/// (`agent_proc::PolicyBrain` over `policy::decentral`; [`crate::toy::ToyBrain`]
/// is a stand-in).
pub trait AgentBrain {
    /// Number of message rounds per step (0: act on the packet alone).
    fn rounds(&self) -> usize;

    /// Whether round 0 only exchanges beacons (see [`Self::beacon`]). The runtime
    /// then runs round 0 only when the beacon of a sensed agent is not in yet
    /// (an episode's first step; every step when goals are assigned every step;
    /// after a neighbour rejoins) and skips it otherwise: every message carries
    /// its sender's beacon.
    fn beacon_round(&self) -> bool {
        false
    }

    /// This agent's beacon for world `w` (e.g. its assigned goal), sent with
    /// every message it writes.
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

/// The longest nap between an agent's attempts to open the world's services at start-up.
pub const STARTUP_NAP_MAX: Duration = Duration::from_millis(500);

/// Settings of one agent process.
#[derive(Clone, Debug)]
pub struct AgentConfig {
    /// Run name.
    pub run: String,
    /// Agent index i.
    pub agent: usize,
    /// Wait this long for the world server's services and its first packet.
    pub startup_timeout: Duration,
    /// Per step, wait at most this long (from the packet) for neighbours' messages.
    pub message_deadline: Duration,
    /// While waiting for messages, look again after at most this long even if no
    /// wake-up came (a sender notifies after each write; this bounds what a lost
    /// notification costs).
    pub message_nap: Duration,
    /// With no new packet, wake up this often (to re-announce a join, check the world).
    pub idle_tick: Duration,
    /// With no new packet, check whether the world's process still lives this often
    /// (listing the nodes parses one file per process).
    pub liveness_interval: Duration,
    /// Give up when no packet arrived for this long while the world lives.
    pub idle_timeout: Duration,
    /// Wait this long for the weight version a packet asks for.
    pub weights_timeout: Duration,
    /// Leave after serving this many steps (tests: an agent that vanishes).
    pub max_steps: Option<u64>,
    /// Weight version already loaded into the brain (e.g. from a checkpoint).
    pub initial_weights_version: u64,
    /// Open the way to every other agent at start-up (before joining) instead of
    /// when first sensing it, in runs of at most this many agents: start-up grows
    /// with N (N - 1 boards and wake-ups per agent, N^2 in all), steps do not pay
    /// for meeting a neighbour. Above it each agent opens a peer the first time
    /// it senses it. (256 agents opening 255 peers each start in about 30 s on 2
    /// cores; what once kept the cores busy for minutes was every waiting agent
    /// listing all nodes once a second, see `runtime::LivenessWatch`. Measured
    /// with 256 agents: step p50 28 ms opening at start-up, 34 ms opening when first sensed.)
    pub open_peers_up_to: usize,
}

impl AgentConfig {
    /// Defaults for agent `agent` of run `run`.
    pub fn new(run: &str, agent: usize) -> Self {
        AgentConfig {
            run: run.to_string(),
            agent,
            startup_timeout: Duration::from_secs(30),
            message_deadline: Duration::from_millis(100),
            message_nap: Duration::from_millis(20),
            idle_tick: Duration::from_millis(100),
            liveness_interval: Duration::from_secs(1),
            idle_timeout: Duration::from_secs(600),
            weights_timeout: Duration::from_secs(30),
            max_steps: None,
            initial_weights_version: 0,
            open_peers_up_to: 256,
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
    /// No packet for `idle_timeout`.
    IdleTimeout,
    /// `max_steps` served.
    StepLimit,
}

/// What an agent loop did.
#[derive(Clone, Debug, Default)]
pub struct AgentReport {
    /// Why it ended (None while running).
    pub exit: Option<AgentExit>,
    /// Steps served.
    pub steps: u64,
    /// Neighbour messages given up on after the deadline.
    pub missing_messages: u64,
    /// Weight version in use at the end.
    pub weights_version: u64,
    /// Steps on which a beacons-only round 0 ran (see [`AgentBrain::beacon_round`]).
    pub beacon_rounds: u64,
    /// Times the agent slept waiting for neighbours' messages: once in every round
    /// it had to wait in ([`Self::rounds_waited`]), and again after each wake-up
    /// that still found one missing.
    pub message_waits: u64,
    /// Message rounds in which the agent slept at least once.
    pub rounds_waited: u64,
    /// Naps (see [`AgentConfig::message_nap`]) that ended by their timeout with a
    /// missing message in by then: a wake-up that was lost (or came late).
    pub lost_wakeups: u64,
    /// Largest distance from this agent of anything a packet handed it (tests:
    /// nothing beyond the sensing radius).
    pub max_sensed_distance: f32,
}

/// Failures of [`run_agent`].
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    /// Impossible settings (names the field).
    #[error("agent config: {0}")]
    Config(String),
    /// The world server's services did not appear, or no first packet came.
    #[error("agent startup: {0}")]
    Startup(String),
    /// A transport operation failed.
    #[error("agent transport: {0}")]
    Ipc(String),
    /// Weights the world asked for did not arrive or did not fit the brain.
    #[error("agent weights: {0}")]
    Weights(String),
}

/// Runs agent `cfg.agent` of run `cfg.run` over `transport` until the world
/// shuts down or goes away.
pub fn run_agent<T: Transport, B: AgentBrain>(
    transport: &T,
    cfg: &AgentConfig,
    brain: &mut B,
) -> Result<AgentReport, AgentError> {
    if brain.rounds() > MAX_ROUNDS {
        return Err(AgentError::Config(format!("rounds: {} exceeds MAX_ROUNDS {MAX_ROUNDS}", brain.rounds())));
    }
    let trace = std::env::var_os("INFORMARL_TRACE_STARTUP").is_some();
    let t_start = Instant::now();
    // The world server creates the services; wait for them, not spinning: naps that
    // double from 20 ms to STARTUP_NAP_MAX. (Fixed 20 ms naps let 256 agents try
    // about 12,800 failing opens a second while the world was still creating its
    // services; their cost alone was not measured apart from the liveness fix.)
    let startup = Deadline::after(cfg.startup_timeout);
    let mut nap = Duration::from_millis(20);
    let port = loop {
        match transport.agent(&cfg.run, cfg.agent) {
            Ok(p) => break p,
            Err(OpenError::Fatal(e)) => return Err(AgentError::Config(e)),
            Err(OpenError::NotYet(e)) => {
                if trace {
                    eprintln!("agent {}: open failed after {:?}: {e}", cfg.agent, t_start.elapsed());
                }
                if termination_requested() {
                    return Ok(AgentReport { exit: Some(AgentExit::Terminated), ..Default::default() });
                }
                let Some(left) = startup.remaining() else {
                    return Err(AgentError::Startup(format!("world server of run {:?} not found: {e}", cfg.run)));
                };
                std::thread::sleep(nap.min(left));
                nap = (nap * 2).min(STARTUP_NAP_MAX);
            }
        }
    };
    if trace {
        eprintln!("agent {}: ports open after {:?}", cfg.agent, t_start.elapsed());
    }
    let mut port = port;
    if port.shape().agents <= cfg.open_peers_up_to {
        port.open_peers();
        if trace {
            eprintln!("agent {}: peers open after {:?}", cfg.agent, t_start.elapsed());
        }
    }
    let mut lp = AgentLoop::new(cfg, port, brain);
    lp.send_join()?;
    loop {
        let Some(hdr) = lp.next_packet()? else { break };
        if !lp.episode_boundary(&hdr)? {
            continue;
        }
        if lp.report.exit.is_some() {
            break;
        }
        let round_done = lp.message_rounds(&hdr)?;
        lp.act(&hdr, round_done)?;
        if cfg.max_steps.is_some_and(|m| lp.report.steps >= m) {
            lp.report.exit = Some(AgentExit::StepLimit);
            break;
        }
    }
    lp.report.weights_version = lp.version;
    Ok(lp.report)
}

/// The state of one agent process, advanced stage by stage.
pub struct AgentLoop<'a, P: AgentPort, B: AgentBrain> {
    cfg: &'a AgentConfig,
    port: P,
    brain: &'a mut B,
    me: usize,
    n: usize,
    k: usize,
    rounds: usize,
    senses: Senses,
    store: MessageStore,
    slots: Vec<BoardSlot>,
    msg_rows: Vec<MessageRow>,
    act_rows: Vec<ActionRow>,
    weights_buf: Vec<f32>,
    version: u64,
    episode: u64,
    served: Option<(u64, u32)>,
    last_packet: Instant,
    last_check: Instant,
    last_join: Instant,
    missing: u32,
    /// What the agent did so far.
    pub report: AgentReport,
}

impl<'a, P: AgentPort, B: AgentBrain> AgentLoop<'a, P, B> {
    fn new(cfg: &'a AgentConfig, port: P, brain: &'a mut B) -> Self {
        let shape = port.shape();
        let (n, k, rounds) = (shape.agents, shape.worlds, brain.rounds());
        AgentLoop {
            cfg,
            me: cfg.agent,
            n,
            k,
            rounds,
            port,
            brain,
            senses: Senses::default(),
            store: MessageStore::new(n, rounds, k),
            slots: vec![BoardSlot::default(); k],
            msg_rows: vec![MessageRow::default(); k],
            act_rows: vec![ActionRow::default(); k],
            weights_buf: Vec::new(),
            version: cfg.initial_weights_version,
            episode: 0,
            served: None,
            last_packet: Instant::now(),
            last_check: Instant::now(),
            last_join: Instant::now(),
            missing: 0,
            report: AgentReport::default(),
        }
    }

    fn send_join(&mut self) -> Result<(), AgentError> {
        let h = ActionHeader {
            agent: self.me as u32,
            kind: ACTION_JOIN,
            board_gen: self.port.generation(),
            ..Default::default()
        };
        self.port.send_action(&h, &vec![ActionRow::default(); self.k]).map_err(AgentError::Ipc)
    }

    /// Stage: the newest sensor packet of a step not served yet (its items loaded
    /// into `senses`). None when the loop must end (`report.exit` says why).
    pub fn next_packet(&mut self) -> Result<Option<SensesHeader>, AgentError> {
        loop {
            if termination_requested() {
                self.report.exit = Some(AgentExit::Terminated);
                return Ok(None);
            }
            let mut got: Option<SensesHeader> = None;
            let mut bad = None;
            let (senses, k, n) = (&mut self.senses, self.k, self.n);
            self.port
                .take_senses(&mut |h, items| {
                    if h.flags & SENSES_SHUTDOWN == 0 {
                        if let Err(e) = senses.load(items, k, n) {
                            bad = Some(e.0);
                        }
                    }
                    got = Some(*h);
                })
                .map_err(AgentError::Ipc)?;
            if let Some(e) = bad {
                return Err(AgentError::Ipc(format!("malformed sensor packet: {e}")));
            }
            match got {
                Some(h) if h.flags & SENSES_SHUTDOWN != 0 => {
                    self.report.exit = Some(AgentExit::Shutdown);
                    return Ok(None);
                }
                Some(h) if Some((h.episode, h.step)) != self.served => {
                    if h.agents as usize != self.n || h.worlds as usize != self.k || h.agent as usize != self.me {
                        return Err(AgentError::Ipc(format!(
                            "packet for agent {} of {}x{} differs from this agent {} of {} agents x {} worlds",
                            h.agent, h.agents, h.worlds, self.me, self.n, self.k
                        )));
                    }
                    self.last_packet = Instant::now();
                    for it in self.senses.items() {
                        let me = self.senses.me(it.world as usize).pos;
                        let d = ((it.pos[0] - me[0]).powi(2) + (it.pos[1] - me[1]).powi(2)).sqrt();
                        if it.kind != SENSE_SELF && !(d <= self.report.max_sensed_distance) {
                            self.report.max_sensed_distance = d;
                        }
                    }
                    return Ok(Some(h));
                }
                _ => {}
            }
            let _ = self.port.wait(self.cfg.idle_tick).map_err(AgentError::Ipc)?;
            if self.served.is_none() && self.last_join.elapsed() > Duration::from_millis(200) {
                self.send_join()?;
                self.last_join = Instant::now();
            }
            if self.last_check.elapsed() >= self.cfg.liveness_interval
                && self.last_packet.elapsed() >= self.cfg.idle_tick
            {
                self.last_check = Instant::now();
                if self.port.world_liveness() != Liveness::Alive {
                    self.report.exit = Some(AgentExit::WorldGone);
                    return Ok(None);
                }
                if self.served.is_none() {
                    if self.last_packet.elapsed() > self.cfg.startup_timeout {
                        return Err(AgentError::Startup("no sensor packet from the world server".into()));
                    }
                } else if self.last_packet.elapsed() > self.cfg.idle_timeout {
                    self.report.exit = Some(AgentExit::IdleTimeout);
                    return Ok(None);
                }
            }
        }
    }

    /// Stage: at an episode's first packet, load the weights the world asks for
    /// and tell the brain. Returns false if the packet is to be skipped.
    pub fn episode_boundary(&mut self, hdr: &SensesHeader) -> Result<bool, AgentError> {
        self.store.now = (hdr.episode, hdr.step);
        self.store.per_step_beacons = hdr.flags & SENSES_GOALS_PER_STEP != 0;
        if hdr.episode == self.episode {
            return Ok(true);
        }
        let wait_until = Deadline::after(self.cfg.weights_timeout);
        let waited_from = Instant::now();
        loop {
            if let Some(h) = self.port.take_weights(self.version, &mut self.weights_buf).map_err(AgentError::Ipc)? {
                if weights_checksum(&self.weights_buf) != h.checksum {
                    return Err(AgentError::Weights(format!("weights v{}: checksum mismatch", h.version)));
                }
                self.brain.load_weights(h.version, &self.weights_buf).map_err(AgentError::Weights)?;
                self.version = h.version;
            }
            if self.version >= hdr.weights_version {
                // A long wait here is a step the world waits for: say so in the agent's log
                // (the two-host training test has seen agents miss a new episode's first step).
                let waited = waited_from.elapsed();
                if waited > Duration::from_secs(1) {
                    eprintln!(
                        "agent {}: waited {waited:?} at episode {} for weights v{} (now v{})",
                        self.me, hdr.episode, hdr.weights_version, self.version
                    );
                }
                break;
            }
            if termination_requested() {
                self.report.exit = Some(AgentExit::Terminated);
                return Ok(true);
            }
            match wait_until.remaining() {
                // Short naps: late subscribers get the blob when the trainer's
                // publisher refreshes its connections.
                Some(d) => {
                    let _ = self.port.wait(d.min(Duration::from_millis(10))).map_err(AgentError::Ipc)?;
                }
                None => {
                    return Err(AgentError::Weights(format!(
                        "weights v{} asked for by episode {} did not arrive (have v{})",
                        hdr.weights_version, hdr.episode, self.version
                    )))
                }
            }
        }
        let ctx =
            StepCtx { agent: self.me, agents: self.n, episode: hdr.episode, step: hdr.step, senses: &self.senses };
        self.brain.begin_episode(&ctx);
        self.episode = hdr.episode;
        Ok(true)
    }

    /// Reads what the agents `from` wrote in the board slots of `round`'s parity.
    fn read_boards(&mut self, from: &[u16], round: usize) -> Result<(), AgentError> {
        for &j in from {
            let gen = self.senses.generation(j as usize);
            for w in 0..self.k {
                let s = self.port.read_message(j as usize, gen, w, round).map_err(AgentError::Ipc)?;
                self.store.put(j as usize, w, &s);
            }
        }
        Ok(())
    }

    /// Stage: the message rounds. Per round: write this agent's message, wake the
    /// agents it senses, wait (until the step's deadline) for theirs. Returns when
    /// each round finished (monotonic ns).
    pub fn message_rounds(&mut self, hdr: &SensesHeader) -> Result<[u64; MAX_ROUNDS], AgentError> {
        let now = (hdr.episode, hdr.step);
        let deadline = Deadline::after(self.cfg.message_deadline);
        let union: Vec<u16> = self.senses.union().to_vec();
        let mut round_done = [0u64; MAX_ROUNDS];
        self.missing = 0;
        let mut gave_up = false;
        for r in 0..self.rounds {
            // Round 0 of a beacon-round brain: skipped when every sensed agent's
            // beacon is already in (from any of its messages still valid).
            let beacons_only = r == 0 && self.brain.beacon_round();
            if beacons_only {
                let missing: Vec<u16> = union.iter().copied().filter(|&j| !self.store.has_beacon(j as usize)).collect();
                self.read_boards(&missing, 0)?;
                self.read_boards(&missing, 1)?;
                if union.iter().all(|&j| self.store.has_beacon(j as usize)) {
                    round_done[0] = monotonic_ns();
                    continue;
                }
                self.report.beacon_rounds += 1;
            }
            {
                let ctx = StepCtx { agent: self.me, agents: self.n, episode: now.0, step: now.1, senses: &self.senses };
                let inbox = Inbox { store: Some(&self.store), round: r.checked_sub(1) };
                self.msg_rows.fill(MessageRow::default());
                self.brain.message(r, &ctx, &inbox, &mut self.msg_rows);
                for (w, row) in self.msg_rows.iter_mut().enumerate() {
                    row.beacon = self.brain.beacon(&ctx, w);
                    self.slots[w] = BoardSlot { episode: now.0, step: now.1, round: r as u32, row: *row };
                }
            }
            self.port.write_messages(&self.slots).map_err(AgentError::Ipc)?;
            self.port.notify(&union, now.0, now.1, r).map_err(AgentError::Ipc)?;
            // Wait for round r from every sensed agent (until the step's deadline).
            // A beacons-only round 0 accepts the beacon from any message of the
            // sender that is still valid (a neighbour that skipped the round sends
            // it with its round-1 message).
            let mut announced = false;
            let mut waited = false;
            let mut napped_with: Option<usize> = None;
            loop {
                let pending: Vec<u16> = union
                    .iter()
                    .copied()
                    .filter(|&j| {
                        let j = j as usize;
                        if beacons_only {
                            !self.store.has_beacon(j)
                        } else {
                            !self.store.has(j, r)
                        }
                    })
                    .collect();
                if !pending.is_empty() {
                    self.read_boards(&pending, r)?;
                    if beacons_only {
                        self.read_boards(&pending, r + 1)?;
                    }
                }
                let still: Vec<u16> = pending
                    .iter()
                    .copied()
                    .filter(|&j| {
                        if beacons_only {
                            !self.store.has_beacon(j as usize)
                        } else {
                            !self.store.has(j as usize, r)
                        }
                    })
                    .collect();
                let left = still.len();
                if let Some(before) = napped_with.take() {
                    // A message that came in during a nap no wake-up ended.
                    self.report.lost_wakeups += u64::from(left < before);
                }
                if left == 0 {
                    break;
                }
                if !announced && !gave_up {
                    // Say what is missing, then look once more: a sender that wrote
                    // before seeing the announcement is seen here.
                    self.port.announce_wait(now.0, now.1, r, beacons_only, &still);
                    announced = true;
                    continue;
                }
                announced = false;
                if gave_up {
                    self.missing += left as u32;
                    break;
                }
                match deadline.remaining() {
                    Some(d) => {
                        self.report.message_waits += 1;
                        self.report.rounds_waited += u64::from(!waited);
                        waited = true;
                        // Naps of at most `message_nap`: should a wake-up be lost, the
                        // next look comes after a nap, not at the deadline.
                        let nap = d.min(self.cfg.message_nap);
                        let t = Instant::now();
                        let woken = self.port.wait(nap).map_err(AgentError::Ipc)?;
                        if !woken && t.elapsed() >= nap {
                            napped_with = Some(left);
                        }
                    }
                    None => {
                        gave_up = true;
                        self.missing += left as u32;
                        break;
                    }
                }
            }
            round_done[r] = monotonic_ns();
        }
        Ok(round_done)
    }

    /// Stage: run the actor on the last round's messages and send the actions.
    pub fn act(&mut self, hdr: &SensesHeader, round_done: [u64; MAX_ROUNDS]) -> Result<(), AgentError> {
        let now = (hdr.episode, hdr.step);
        {
            let ctx = StepCtx { agent: self.me, agents: self.n, episode: now.0, step: now.1, senses: &self.senses };
            let inbox = Inbox { store: Some(&self.store), round: self.rounds.checked_sub(1) };
            self.act_rows.fill(ActionRow::default());
            self.brain.act(&ctx, &inbox, &mut self.act_rows);
        }
        let h = ActionHeader {
            episode: now.0,
            weights_version: self.version,
            round_done_ns: round_done,
            sent_ns: monotonic_ns(),
            step: now.1,
            agent: self.me as u32,
            kind: ACTION_ACT,
            rounds: self.rounds as u32,
            missing_messages: self.missing,
            board_gen: self.port.generation(),
        };
        self.port.send_action(&h, &self.act_rows).map_err(AgentError::Ipc)?;
        self.served = Some(now);
        self.report.steps += 1;
        self.report.missing_messages += self.missing as u64;
        Ok(())
    }
}
