//! The iceoryx2 implementation of the transport seam: zero-copy shared memory
//! between the processes (or, with `local::Service`, threads) of one host.
//!
//! The world server creates every service (it knows N, K and T) with limits
//! sized for N and records N, K, T as attributes of `world/actions`; the
//! others open what exists. The one exception is an agent's message board,
//! which the agent process creates itself, as generation `gen` (the lowest
//! free one): iceoryx2 0.10 keeps a killed writer's entries taken, so a
//! restarted agent writes a new board, and the world tells the agents that
//! sense it which generation to read (`SenseItem::gen`).
//!
//! | service | pattern | flow |
//! | --- | --- | --- |
//! | `agent/{i}/senses` | pub/sub `[SenseItem]` + `SensesHeader` | world -> agent i: what it senses, every step |
//! | `agent/{i}/board/{gen}` | blackboard, key `2w + round % 2` -> `BoardSlot` | agent i writes its messages; the agents that sense it read the keys they need |
//! | `agent/{i}/wake` | event | "look at your inputs" (packet, a neighbour's message, weights) |
//! | `world/actions` | pub/sub `[ActionRow]` + `ActionHeader`, N publishers | agents -> world |
//! | `world/transitions` | pub/sub `[TransitionRow]` + `TransitionHeader` | world -> trainer |
//! | `world/metrics` | pub/sub `EpisodeMetrics` | world -> anyone |
//! | `trainer/weights` | pub/sub `[f32]` + `WeightsHeader`, history 1 | trainer -> agents, world |
//! | `world/wake`, `trainer/wake` | event | "look at your inputs" |
//!
//! Per agent and round the cost follows the sensing graph: one board write per
//! world, one read per (sensed agent, world), one wake-up per sensed agent.
//! An agent opens a neighbour's board and wake-up event the first time it
//! senses it and keeps them; its start-up opens a fixed handful of services
//! whatever N.

use core::marker::PhantomData;
use core::time::Duration;

use iceoryx2::node::Node;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::reader::EntryHandle;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::port::writer::EntryHandleMut;
use iceoryx2::prelude::{AllocationStrategy, AttributeVerifier, PortFactory as _, SemanticString, ZeroCopySend};
use iceoryx2::service::attribute::{AttributeKey, AttributeValue};
use iceoryx2::service::port_factory::blackboard::PortFactory as BoardFactory;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use iceoryx2::service::Service;
use shm_types::payload::*;

use crate::runtime::{service_name, Limits, Run};
use crate::transport::*;

/// Subscriber buffer of the world's action connections (samples per agent).
pub const ACTION_BUFFER: usize = 4;
/// Subscriber buffer of a sensor-packet connection (agents read the newest).
pub const SENSES_BUFFER: usize = 2;

/// The iceoryx2 transport over service type `S` (`ipc::Service` between
/// processes, `local::Service` for roles as threads in tests).
pub struct Iox2<S: Service> {
    host: Option<String>,
    _s: PhantomData<S>,
}

impl<S: Service> Iox2<S> {
    /// The transport on the host named by `INFORMARL_HOST` (unset: the only host).
    pub fn new() -> Self {
        Iox2 { host: std::env::var("INFORMARL_HOST").ok().filter(|h| !h.is_empty()), _s: PhantomData }
    }

    /// The transport on simulated host `host` (see [`Run::on_host`]).
    pub fn on_host(host: &str) -> Self {
        Iox2 { host: Some(host.to_string()), _s: PhantomData }
    }

    fn run(&self, name: &str) -> Result<Run, String> {
        Run::on_host(name, self.host.as_deref())
    }
}

impl<S: Service> Default for Iox2<S> {
    fn default() -> Self {
        Self::new()
    }
}

impl<S: Service> Transport for Iox2<S> {
    type World = IoxWorld<S>;
    type Agent = IoxAgent<S>;
    type Trainer = IoxTrainer<S>;

    fn world(&self, run: &str, shape: RunShape) -> Result<IoxWorld<S>, String> {
        IoxWorld::create_with(self.run(run)?, shape)
    }
    fn agent(&self, run: &str, agent: usize) -> Result<IoxAgent<S>, OpenError> {
        IoxAgent::open_with(self.run(run)?, agent)
    }
    fn trainer(&self, run: &str) -> Result<IoxTrainer<S>, OpenError> {
        let run = self.run(run)?;
        let node = run.names.trainer_node();
        IoxTrainer::open_with(run, &node)
    }
}

/// Declared as the last field of a port: once every port and the node are
/// dropped, removes the run's iceoryx2 root folder if nobody uses it any more.
struct RootGuard(String);

impl Drop for RootGuard {
    fn drop(&mut self) {
        if let Ok(run) = Run::new(&self.0) {
            run.remove_root_if_empty();
        }
    }
}

/// Publisher of a slice of rows with a header.
pub type RowPublisher<S, R, H> = Publisher<S, [R], H>;
/// Subscriber of a slice of rows with a header.
pub type RowSubscriber<S, R, H> = Subscriber<S, [R], H>;
/// A pub/sub service of row slices.
pub type RowService<S, R, H> = PubSubFactory<S, [R], H>;
/// An agent's message board.
pub type Board<S> = BoardFactory<S, u32>;

fn key(k: &str) -> AttributeKey {
    AttributeKey::new(k.as_bytes()).expect("attribute keys are short literals")
}

fn value(v: usize) -> AttributeValue {
    AttributeValue::new(v.to_string().as_bytes()).expect("a number is a valid attribute value")
}

fn verifier(shape: &RunShape) -> Result<AttributeVerifier, String> {
    AttributeVerifier::new()
        .require(&key("agents"), &value(shape.agents))
        .and_then(|v| v.require(&key("worlds"), &value(shape.worlds)))
        .and_then(|v| v.require(&key("episode_len"), &value(shape.episode_len)))
        .map_err(|e| format!("attributes: {e:?}"))
}

pub(crate) fn read_shape<S: Service>(f: &RowService<S, ActionRow, ActionHeader>) -> Result<RunShape, String> {
    let get = |k: &str| -> Result<usize, String> {
        let v =
            f.attributes().key_value(&key(k), 0).ok_or_else(|| format!("actions service has no attribute {k:?}"))?;
        v.to_string().parse::<usize>().map_err(|e| format!("actions attribute {k:?}: {e}"))
    };
    Ok(RunShape { agents: get("agents")?, worlds: get("worlds")?, episode_len: get("episode_len")? })
}

/// Board key of an agent's [`WaitSlot`] in a run of `worlds` worlds.
pub fn wait_key(worlds: usize) -> u32 {
    2 * worlds as u32
}

/// Board key of world `w`'s message of a round with parity `round % 2`.
/// Two slots per world suffice: an agent is never more than one round ahead
/// of a neighbour that still needs its message (it needs that neighbour's
/// message of the same round first).
pub fn board_key(w: usize, round: usize) -> u32 {
    (2 * w + round % 2) as u32
}

/// A pub/sub service builder of row slices with a user header.
macro_rules! ps {
    ($node:expr, $name:expr, $t:ty, $h:ty) => {
        $node.service_builder(&$crate::runtime::service_name(&$name)?).publish_subscribe::<$t>().user_header::<$h>()
    };
}
pub(crate) use ps;

pub(crate) fn event<S: Service>(
    node: &Node<S>,
    name: &str,
    notifiers: usize,
    listeners: usize,
    nodes: usize,
) -> Result<EventFactory<S>, String> {
    node.service_builder(&service_name(name)?)
        .event()
        .max_notifiers(notifiers)
        .max_listeners(listeners)
        .max_nodes(nodes)
        .open_or_create()
        .map_err(|x| format!("creating event service {name}: {x:?}"))
}

pub(crate) fn open_event<S: Service>(node: &Node<S>, name: &str) -> Result<EventFactory<S>, String> {
    node.service_builder(&service_name(name)?)
        .event()
        .open()
        .map_err(|x| format!("opening event service {name}: {x:?}"))
}

pub(crate) fn open_board<S: Service>(node: &Node<S>, name: &str) -> Result<Board<S>, String> {
    node.service_builder(&service_name(name)?)
        .blackboard_opener::<u32>()
        .open()
        .map_err(|x| format!("opening board {name}: {x:?}"))
}

/// Creates a publisher of row slices for up to `rows` rows.
pub fn row_publisher<S: Service, R: core::fmt::Debug + ZeroCopySend, H: core::fmt::Debug + ZeroCopySend>(
    f: &RowService<S, R, H>,
    rows: usize,
) -> Result<RowPublisher<S, R, H>, String> {
    f.publisher_builder().initial_max_slice_len(rows).create().map_err(|x| format!("creating publisher: {x:?}"))
}

pub(crate) fn notifier<S: Service>(f: &EventFactory<S>) -> Result<Notifier<S>, String> {
    f.notifier_builder().create().map_err(|x| format!("creating notifier: {x:?}"))
}

pub(crate) fn listener<S: Service>(f: &EventFactory<S>) -> Result<Listener<S>, String> {
    f.listener_builder().create().map_err(|x| format!("creating listener: {x:?}"))
}

/// Waits on `l` for at most `timeout` (a zero timeout only looks); true if
/// woken. A signal that interrupts the wait is a spurious wake-up (the loops
/// check `termination_requested` themselves).
pub(crate) fn timed_wait<S: Service>(l: &Listener<S>, timeout: Duration) -> Result<bool, String> {
    let r = if timeout.is_zero() { l.try_wait(|_| {}) } else { l.timed_wait(|_| {}, timeout) };
    match r {
        Ok(n) => Ok(n > 0),
        Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => Ok(false),
        Err(x) => Err(format!("waiting: {x:?}")),
    }
}

pub(crate) fn e(what: &str) -> impl Fn(&dyn core::fmt::Debug) -> String + '_ {
    move |err| format!("{what}: {err:?}")
}

/// The run-wide services every role opens (besides its own).
struct Common<S: Service> {
    actions: RowService<S, ActionRow, ActionHeader>,
    transitions: RowService<S, TransitionRow, TransitionHeader>,
    metrics: PubSubFactory<S, EpisodeMetrics, ()>,
    weights: PubSubFactory<S, [f32], WeightsHeader>,
    world_wake: EventFactory<S>,
    trainer_wake: EventFactory<S>,
}

impl<S: Service> Common<S> {
    fn create(node: &Node<S>, run: &Run, shape: &RunShape, lim: &Limits) -> Result<Self, String> {
        let names = &run.names;
        let (ports, nodes) = (lim.per_agent_ports(), lim.nodes());
        let actions = ps!(node, names.actions(), [ActionRow], ActionHeader)
            .max_publishers(ports + 2)
            .max_subscribers(4)
            .max_nodes(nodes)
            .subscriber_max_buffer_size(ACTION_BUFFER)
            .open_or_create_with_attributes(&verifier(shape)?)
            .map_err(|x| e("creating service actions")(&x))?;
        let transitions = ps!(node, names.transitions(), [TransitionRow], TransitionHeader)
            .max_publishers(2)
            .max_subscribers(4)
            .max_nodes(nodes)
            .subscriber_max_buffer_size(shape.episode_len + 4)
            .open_or_create()
            .map_err(|x| e("creating service transitions")(&x))?;
        let metrics = node
            .service_builder(&service_name(&names.metrics())?)
            .publish_subscribe::<EpisodeMetrics>()
            .max_publishers(2)
            .max_subscribers(8)
            .max_nodes(nodes)
            .subscriber_max_buffer_size(16)
            .open_or_create()
            .map_err(|x| e("creating service metrics")(&x))?;
        let weights = ps!(node, names.weights(), [f32], WeightsHeader)
            .max_publishers(2)
            .max_subscribers(ports + 4)
            .max_nodes(nodes)
            .history_size(1)
            .subscriber_max_buffer_size(2)
            .open_or_create()
            .map_err(|x| e("creating service weights")(&x))?;
        let world_wake = event(node, &names.world_wake(), ports + 8, 4, nodes)?;
        let trainer_wake = event(node, &names.trainer_wake(), 8, 4, nodes)?;
        Ok(Common { actions, transitions, metrics, weights, world_wake, trainer_wake })
    }

    /// Opens what the world created; until it has, every failure means "not yet".
    fn open(node: &Node<S>, run: &Run) -> Result<(Self, RunShape), OpenError> {
        Self::try_open(node, run).map_err(OpenError::NotYet)
    }

    fn try_open(node: &Node<S>, run: &Run) -> Result<(Self, RunShape), String> {
        let names = &run.names;
        let o = |what: &'static str| move |x: &dyn core::fmt::Debug| format!("opening {what}: {x:?}");
        let actions =
            ps!(node, names.actions(), [ActionRow], ActionHeader).open().map_err(|x| o("service actions")(&x))?;
        let shape = read_shape(&actions)?;
        let transitions = ps!(node, names.transitions(), [TransitionRow], TransitionHeader)
            .open()
            .map_err(|x| o("transitions")(&x))?;
        let metrics = node
            .service_builder(&service_name(&names.metrics())?)
            .publish_subscribe::<EpisodeMetrics>()
            .open()
            .map_err(|x| o("metrics")(&x))?;
        let weights = ps!(node, names.weights(), [f32], WeightsHeader).open().map_err(|x| o("weights")(&x))?;
        // The world creates the wake-ups after the data services.
        let world_wake = open_event(node, &names.world_wake())?;
        let trainer_wake = open_event(node, &names.trainer_wake())?;
        Ok((Common { actions, transitions, metrics, weights, world_wake, trainer_wake }, shape))
    }
}

/// The world server's iceoryx2 port.
pub struct IoxWorld<S: Service> {
    run: Run,
    senses_pub: Vec<RowPublisher<S, SenseItem, SensesHeader>>,
    agent_wake: Vec<Notifier<S>>,
    act_sub: RowSubscriber<S, ActionRow, ActionHeader>,
    w_sub: Subscriber<S, [f32], WeightsHeader>,
    tr_pub: RowPublisher<S, TransitionRow, TransitionHeader>,
    met_pub: Publisher<S, EpisodeMetrics, ()>,
    wake: Listener<S>,
    trainer_wake: Notifier<S>,
    worlds: usize,
    // Services kept open (the world owns them for the run's lifetime); dropped after the ports.
    _boards: Vec<Board<S>>,
    _senses: Vec<RowService<S, SenseItem, SensesHeader>>,
    _wakes: Vec<EventFactory<S>>,
    _common: Common<S>,
    node: Node<S>,
    _root: RootGuard,
}

impl<S: Service> IoxWorld<S> {
    /// Creates the services of `run` (any host) with this shape.
    pub(crate) fn create_with(run: Run, shape: RunShape) -> Result<Self, String> {
        let run_name = run.name.clone();
        let run_name = run_name.as_str();
        let lim = Limits::new(shape.agents)?;
        let (n, k) = (shape.agents, shape.worlds);
        let node = run.node::<S>(&run.names.world_node())?;
        let (ports, nodes) = (lim.per_agent_ports(), lim.nodes());
        let mut senses = Vec::with_capacity(n);
        let mut wakes = Vec::with_capacity(n);
        let mut boards = Vec::with_capacity(n);
        // The agents' services first: once `world/actions` (in `Common`) exists,
        // an agent may open everything.
        for i in 0..n {
            boards.push(create_board(&node, &run, i, 0, &shape)?.ok_or_else(|| {
                format!("board {} exists: a process of run {:?} still holds it", run.names.agent_board(i, 0), run.name)
            })?);
            senses.push(
                ps!(node, run.names.agent_senses(i), [SenseItem], SensesHeader)
                    .max_publishers(2)
                    .max_subscribers(2 + 2 * crate::runtime::SPARE_PORTS)
                    .max_nodes(2 + 2 * crate::runtime::SPARE_PORTS)
                    .subscriber_max_buffer_size(SENSES_BUFFER)
                    .open_or_create()
                    .map_err(|x| e("creating service senses")(&x))?,
            );
            wakes.push(event(&node, &run.names.agent_wake(i), ports + 4, 2 + crate::runtime::SPARE_PORTS, nodes)?);
        }
        let common = Common::create(&node, &run, &shape, &lim)?;
        let pubs = senses
            .iter()
            .map(|s| {
                s.publisher_builder()
                    .initial_max_slice_len(k * 16)
                    .allocation_strategy(AllocationStrategy::PowerOfTwo)
                    .create()
                    .map_err(|x| format!("creating senses publisher: {x:?}"))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let agent_wake = wakes.iter().map(notifier).collect::<Result<Vec<_>, _>>()?;
        let act_sub = common
            .actions
            .subscriber_builder()
            .buffer_size(ACTION_BUFFER)
            .create()
            .map_err(|x| e("actions subscriber")(&x))?;
        let w_sub = common.weights.subscriber_builder().create().map_err(|x| e("weights subscriber")(&x))?;
        let tr_pub = row_publisher(&common.transitions, k)?;
        let met_pub = common.metrics.publisher_builder().create().map_err(|x| e("metrics publisher")(&x))?;
        let wake = listener(&common.world_wake)?;
        let trainer_wake = notifier(&common.trainer_wake)?;
        Ok(IoxWorld {
            run,
            senses_pub: pubs,
            agent_wake,
            act_sub,
            w_sub,
            tr_pub,
            met_pub,
            wake,
            trainer_wake,
            worlds: k,
            _boards: boards,
            _senses: senses,
            _wakes: wakes,
            _common: common,
            node,
            _root: RootGuard(run_name.to_string()),
        })
    }
}

impl<S: Service> WorldPort for IoxWorld<S> {
    fn send_senses(&mut self, agent: usize, header: &SensesHeader, items: &[SenseItem]) -> Result<(), String> {
        let p = &self.senses_pub[agent];
        let s = p.loan_slice_uninit(items.len()).map_err(|x| e("loaning a sensor packet")(&x))?;
        let mut s = s.write_from_slice(items);
        *s.user_header_mut() = *header;
        s.send().map_err(|x| e("sending a sensor packet")(&x))?;
        let _ = self.agent_wake[agent].notify();
        Ok(())
    }

    fn drain_actions(&mut self, f: &mut dyn FnMut(&ActionHeader, &[ActionRow])) -> Result<(), String> {
        while let Some(s) = self.act_sub.receive().map_err(|x| e("receiving actions")(&x))? {
            f(s.user_header(), s.payload());
        }
        Ok(())
    }

    fn drain_weights(&mut self) -> Result<Option<u64>, String> {
        let mut v = None;
        while let Some(s) = self.w_sub.receive().map_err(|x| e("receiving weights")(&x))? {
            v = Some(v.unwrap_or(0).max(s.user_header().version));
        }
        Ok(v)
    }

    fn send_transition(
        &mut self,
        header: &TransitionHeader,
        fill: &mut dyn FnMut(&mut [TransitionRow]),
    ) -> Result<(), String> {
        let s = self.tr_pub.loan_slice_uninit(self.worlds).map_err(|x| e("loaning a transition")(&x))?;
        let mut s = s.write_from_fn(|_| TransitionRow::default());
        fill(s.payload_mut());
        *s.user_header_mut() = *header;
        s.send().map_err(|x| e("sending a transition")(&x))?;
        let _ = self.trainer_wake.notify();
        Ok(())
    }

    fn send_metrics(&mut self, metrics: &EpisodeMetrics) -> Result<(), String> {
        self.met_pub.send_copy(*metrics).map_err(|x| e("sending metrics")(&x))?;
        let _ = self.trainer_wake.notify();
        Ok(())
    }

    fn wait(&mut self, timeout: Duration) -> Result<(), String> {
        timed_wait(&self.wake, timeout)?;
        Ok(())
    }

    fn agent_liveness(&mut self, agent: usize) -> Liveness {
        let l = self.run.node_liveness::<S>(&self.run.names.agent_node(agent));
        if l == Liveness::Dead {
            self.node.try_cleanup_dead_nodes();
        }
        l
    }
}

/// Creates generation `gen` of agent `me`'s board; None if it exists already.
pub(crate) fn create_board<S: Service>(
    node: &Node<S>,
    run: &Run,
    me: usize,
    gen: u32,
    shape: &RunShape,
) -> Result<Option<Board<S>>, String> {
    let lim = Limits::new(shape.agents)?;
    let name = run.names.agent_board(me, gen);
    let mut creator = node
        .service_builder(&service_name(&name)?)
        .blackboard_creator::<u32>()
        .max_readers(lim.per_agent_ports() + 2)
        .max_nodes(lim.nodes());
    for key in 0..2 * shape.worlds as u32 {
        creator = creator.add::<BoardSlot>(key, BoardSlot::default());
    }
    creator = creator.add::<WaitSlot>(wait_key(shape.worlds), WaitSlot::default());
    match creator.create() {
        Ok(b) => Ok(Some(b)),
        Err(iceoryx2::service::builder::blackboard::BlackboardCreateError::AlreadyExists) => Ok(None),
        Err(x) => Err(format!("creating board {name}: {x:?}")),
    }
}

/// An agent's own board, its writer and its entries.
pub(crate) type OwnBoard<S> = (
    Board<S>,
    iceoryx2::port::writer::Writer<S, u32>,
    Vec<EntryHandleMut<S, u32, BoardSlot>>,
    u32,
    EntryHandleMut<S, u32, WaitSlot>,
);

pub(crate) fn take_board<S: Service>(board: Board<S>, gen: u32, worlds: usize) -> Result<OwnBoard<S>, String> {
    let writer = board.writer_builder().create().map_err(|x| format!("creating own board writer: {x:?}"))?;
    let own = (0..2 * worlds as u32)
        .map(|k| writer.entry::<BoardSlot>(&k).map_err(|x| format!("board entry {k}: {x:?}")))
        .collect::<Result<Vec<_>, _>>()?;
    let wait = writer.entry::<WaitSlot>(&wait_key(worlds)).map_err(|x| format!("board wait entry: {x:?}"))?;
    Ok((board, writer, own, gen, wait))
}

/// Agent `me`'s own board: generation 0, created by the world, unless a killed
/// predecessor still holds its entries; then the lowest generation it can create.
fn own_board<S: Service>(node: &Node<S>, run: &Run, me: usize, shape: &RunShape) -> Result<OwnBoard<S>, String> {
    let first = open_board(node, &run.names.agent_board(me, 0)).and_then(|b| take_board(b, 0, shape.worlds));
    if let Ok(b) = first {
        return Ok(b);
    }
    for gen in 1..MAX_BOARD_GENERATIONS {
        if let Some(b) = create_board(node, run, me, gen, shape)? {
            return take_board(b, gen, shape.worlds);
        }
    }
    Err(format!("agent {me}: all {MAX_BOARD_GENERATIONS} board generations are taken (clean the run up)"))
}

/// A restarted agent process takes the next board generation; this many restarts per run at most.
pub const MAX_BOARD_GENERATIONS: u32 = 64;

/// A neighbour's board and wake-up, opened the first time it is sensed.
struct Peer<S: Service> {
    gen: u32,
    wait: EntryHandle<S, u32, WaitSlot>,
    entries: Vec<EntryHandle<S, u32, BoardSlot>>,
    wake: Notifier<S>,
    _reader: iceoryx2::port::reader::Reader<S, u32>,
    _board: Board<S>,
    _wake: EventFactory<S>,
}

/// One agent's iceoryx2 port.
pub struct IoxAgent<S: Service> {
    /// Wake every sensed agent after each write (the default), unless
    /// `INFORMARL_WAKE_LAST=1`: then only the last of the agents a waiter
    /// misses wakes it (its wait slot). Measured side by side on 2 loaded cores
    /// (3 alternating runs each, step p50 medians): 486 vs 672 us at N = 10,
    /// 2316 vs 3087 us at N = 32 for waking every agent: the announcement and the
    /// look before sleeping cost more than the wake-ups they save.
    wake_all: bool,
    own_wait: EntryHandleMut<S, u32, WaitSlot>,
    run: Run,
    me: usize,
    gen: u32,
    shape: RunShape,
    senses_sub: RowSubscriber<S, SenseItem, SensesHeader>,
    own: Vec<EntryHandleMut<S, u32, BoardSlot>>,
    act_pub: RowPublisher<S, ActionRow, ActionHeader>,
    w_sub: Subscriber<S, [f32], WeightsHeader>,
    wake: Listener<S>,
    world_wake: Notifier<S>,
    peers: Vec<Option<Peer<S>>>,
    _writer: iceoryx2::port::writer::Writer<S, u32>,
    _board: Board<S>,
    _senses: RowService<S, SenseItem, SensesHeader>,
    _wake: EventFactory<S>,
    _common: Common<S>,
    node: Node<S>,
    world_watch: crate::runtime::LivenessWatch,
    _root: RootGuard,
}

impl<S: Service> IoxAgent<S> {
    fn open_with(run: Run, me: usize) -> Result<Self, OpenError> {
        let run_name = run.name.clone();
        let run_name = run_name.as_str();
        let node = run.node::<S>(&run.names.agent_node(me)).map_err(OpenError::Fatal)?;
        let (common, shape) = Common::open(&node, &run)?;
        if me >= shape.agents {
            return Err(OpenError::Fatal(format!(
                "agent: index {me} out of range for a run with {} agents",
                shape.agents
            )));
        }
        // Until the world has created everything (or while a dead predecessor's
        // writer is still registered on the board), opening fails "not yet".
        let f = |x: String| OpenError::NotYet(x);
        let senses = ps!(node, run.names.agent_senses(me), [SenseItem], SensesHeader)
            .open()
            .map_err(|x| f(format!("opening own senses: {x:?}")))?;
        let (board, writer, own, gen, own_wait) = own_board(&node, &run, me, &shape).map_err(f)?;
        let wake_f = open_event(&node, &run.names.agent_wake(me)).map_err(f)?;
        let senses_sub = senses
            .subscriber_builder()
            .buffer_size(SENSES_BUFFER)
            .create()
            .map_err(|x| f(format!("senses subscriber: {x:?}")))?;
        let act_pub = row_publisher(&common.actions, shape.worlds).map_err(f)?;
        let w_sub =
            common.weights.subscriber_builder().create().map_err(|x| f(format!("weights subscriber: {x:?}")))?;
        let wake = listener(&wake_f).map_err(f)?;
        let world_wake = notifier(&common.world_wake).map_err(f)?;
        let peers = (0..shape.agents).map(|_| None).collect();
        Ok(IoxAgent {
            wake_all: std::env::var_os("INFORMARL_WAKE_LAST").is_none_or(|v| v != "1"),
            own_wait,
            run,
            me,
            gen,
            shape,
            senses_sub,
            own,
            act_pub,
            w_sub,
            wake,
            world_wake,
            peers,
            _writer: writer,
            _board: board,
            _senses: senses,
            _wake: wake_f,
            _common: common,
            node,
            world_watch: Default::default(),
            _root: RootGuard(run_name.to_string()),
        })
    }

    fn peer(&mut self, j: usize, gen: Option<u32>) -> Result<&Peer<S>, String> {
        if j >= self.peers.len() || j == self.me {
            return Err(format!("agent {}: no peer {j}", self.me));
        }
        let stale = match (&self.peers[j], gen) {
            (None, _) => true,
            (Some(p), Some(g)) => p.gen != g,
            (Some(_), None) => false,
        };
        if stale {
            let gen = gen.unwrap_or(0);
            self.peers[j] = None;
            let board = open_board(&self.node, &self.run.names.agent_board(j, gen))?;
            let reader = board.reader_builder().create().map_err(|x| format!("board {j} reader: {x:?}"))?;
            let entries = (0..2 * self.shape.worlds as u32)
                .map(|k| reader.entry::<BoardSlot>(&k).map_err(|x| format!("board {j} entry {k}: {x:?}")))
                .collect::<Result<Vec<_>, _>>()?;
            let wait = reader
                .entry::<WaitSlot>(&wait_key(self.shape.worlds))
                .map_err(|x| format!("board {j} wait entry: {x:?}"))?;
            let wake_f = open_event(&self.node, &self.run.names.agent_wake(j))?;
            let wake = notifier(&wake_f)?;
            self.peers[j] = Some(Peer { gen, wait, entries, wake, _reader: reader, _board: board, _wake: wake_f });
        }
        Ok(self.peers[j].as_ref().expect("opened above"))
    }
}

impl<S: Service> AgentPort for IoxAgent<S> {
    fn shape(&self) -> RunShape {
        self.shape
    }

    fn take_senses(&mut self, f: &mut dyn FnMut(&SensesHeader, &[SenseItem])) -> Result<bool, String> {
        let mut newest = None;
        while let Some(s) = self.senses_sub.receive().map_err(|x| e("receiving senses")(&x))? {
            newest = Some(s);
        }
        Ok(match newest {
            Some(s) => {
                f(s.user_header(), s.payload());
                true
            }
            None => false,
        })
    }

    fn write_messages(&mut self, slots: &[BoardSlot]) -> Result<(), String> {
        for (w, s) in slots.iter().enumerate() {
            self.own[board_key(w, s.round as usize) as usize].update_with_copy(*s);
        }
        Ok(())
    }

    /// Wakes agent j only if it announced that it waits for this round and
    /// every other agent it misses has written it too (Dekker-style: each side
    /// writes, fences, then reads the other's, so the last writer always sees
    /// the announcement and wakes it; two may both wake it, none can miss it).
    fn notify(&mut self, to: &[u16], episode: u64, step: u32, round: usize) -> Result<(), String> {
        std::sync::atomic::fence(std::sync::atomic::Ordering::SeqCst);
        for &j in to {
            if self.wake_all {
                let _ = self.peer(j as usize, None)?.wake.notify();
                continue;
            }
            let w = *self.peer(j as usize, None)?.wait.get();
            let agents = self.shape.agents;
            if (w.episode, w.step) != (episode, step) || (w.beacons == 0 && w.round as usize != round) {
                continue; // not waiting for this: it will look before it sleeps
            }
            let mut last = true;
            if w.beacons == 0 {
                'others: for k in 0..agents {
                    if k == self.me || w.missing[k / 64] & (1 << (k % 64)) == 0 {
                        continue;
                    }
                    let worlds = self.shape.worlds;
                    let p = self.peer(k, None)?;
                    for world in 0..worlds {
                        let s = *p.entries[board_key(world, round) as usize].get();
                        if (s.episode, s.step, s.round as usize) != (episode, step, round) {
                            last = false;
                            break 'others;
                        }
                    }
                }
            }
            if last {
                let _ = self.peer(j as usize, None)?.wake.notify();
            }
        }
        Ok(())
    }

    fn announce_wait(&mut self, episode: u64, step: u32, round: usize, beacons: bool, missing: &[u16]) {
        if self.wake_all {
            return;
        }
        let mut m = [0u64; MAX_SWARM_AGENTS / 64];
        for &k in missing {
            m[k as usize / 64] |= 1 << (k % 64);
        }
        self.own_wait.update_with_copy(WaitSlot {
            episode,
            step,
            round: round as u32,
            beacons: beacons as u32,
            _pad: 0,
            missing: m,
        });
        std::sync::atomic::fence(std::sync::atomic::Ordering::SeqCst);
    }

    fn read_message(&mut self, from: usize, gen: u32, world: usize, round: usize) -> Result<BoardSlot, String> {
        Ok(*self.peer(from, Some(gen))?.entries[board_key(world, round) as usize].get())
    }

    fn generation(&self) -> u32 {
        self.gen
    }

    /// Opens every other agent's board (generation 0, the world's) and wake-up:
    /// about 1.3 ms per agent on tmpfs, once, instead of in the step that first
    /// senses it (a restarted peer's new generation still opens in its step).
    fn open_peers(&mut self) {
        for j in 0..self.shape.agents {
            if j != self.me && self.peers[j].is_none() {
                let _ = self.peer(j, Some(0));
            }
        }
    }

    fn send_action(&mut self, header: &ActionHeader, rows: &[ActionRow]) -> Result<(), String> {
        let s = self.act_pub.loan_slice_uninit(rows.len()).map_err(|x| e("loaning an action")(&x))?;
        let mut s = s.write_from_slice(rows);
        *s.user_header_mut() = *header;
        s.send().map_err(|x| e("sending an action")(&x))?;
        let _ = self.world_wake.notify();
        Ok(())
    }

    fn take_weights(&mut self, have: u64, buf: &mut Vec<f32>) -> Result<Option<WeightsHeader>, String> {
        let mut got = None;
        while let Some(s) = self.w_sub.receive().map_err(|x| e("receiving weights")(&x))? {
            let h = *s.user_header();
            if h.version > have && h.len as usize == s.payload().len() {
                buf.clear();
                buf.extend_from_slice(s.payload());
                got = Some(h);
            }
        }
        Ok(got)
    }

    fn wait(&mut self, timeout: Duration) -> Result<bool, String> {
        timed_wait(&self.wake, timeout)
    }

    fn world_liveness(&mut self) -> Liveness {
        self.world_watch.check::<S>(&self.run, &self.run.names.world_node())
    }
}

/// The trainer's iceoryx2 port.
pub struct IoxTrainer<S: Service> {
    shape: RunShape,
    tr_sub: RowSubscriber<S, TransitionRow, TransitionHeader>,
    met_sub: Subscriber<S, EpisodeMetrics, ()>,
    w_pub: Option<Publisher<S, [f32], WeightsHeader>>,
    wake: Listener<S>,
    world_wake: Notifier<S>,
    agent_wake: Vec<Notifier<S>>,
    _agent_wakes: Vec<EventFactory<S>>,
    common: Common<S>,
    _node: Node<S>,
    _root: RootGuard,
}

impl<S: Service> IoxTrainer<S> {
    /// Opens the trainer's port of `run` (any host) under node name `node_name`.
    pub(crate) fn open_with(run: Run, node_name: &str) -> Result<Self, OpenError> {
        let run_name = run.name.clone();
        let run_name = run_name.as_str();
        let node = run.node::<S>(node_name).map_err(OpenError::Fatal)?;
        let (common, shape) = Common::open(&node, &run)?;
        let f = |x: String| OpenError::Fatal(x);
        let buf = common.transitions.static_config().subscriber_max_buffer_size();
        let tr_sub = common
            .transitions
            .subscriber_builder()
            .buffer_size(buf)
            .create()
            .map_err(|x| f(format!("transitions: {x:?}")))?;
        let met_sub = common.metrics.subscriber_builder().create().map_err(|x| f(format!("metrics: {x:?}")))?;
        let wake = listener(&common.trainer_wake).map_err(f)?;
        let world_wake = notifier(&common.world_wake).map_err(f)?;
        let agent_wakes = (0..shape.agents)
            .map(|i| open_event(&node, &run.names.agent_wake(i)).map_err(OpenError::NotYet))
            .collect::<Result<Vec<_>, _>>()?;
        let agent_wake = agent_wakes.iter().map(notifier).collect::<Result<Vec<_>, _>>().map_err(f)?;
        Ok(IoxTrainer {
            shape,
            tr_sub,
            met_sub,
            w_pub: None,
            wake,
            world_wake,
            agent_wake,
            _agent_wakes: agent_wakes,
            common,
            _node: node,
            _root: RootGuard(run_name.to_string()),
        })
    }
}

impl<S: Service> TrainerPort for IoxTrainer<S> {
    fn shape(&self) -> RunShape {
        self.shape
    }

    fn send_weights(&mut self, header: &WeightsHeader, params: &[f32]) -> Result<(), String> {
        if self.w_pub.is_none() {
            self.w_pub = Some(row_publisher(&self.common.weights, params.len())?);
        }
        let p = self.w_pub.as_ref().expect("created above");
        let s = p.loan_slice_uninit(params.len()).map_err(|x| e("loaning weights")(&x))?;
        let mut s = s.write_from_slice(params);
        *s.user_header_mut() = *header;
        s.send().map_err(|x| e("sending weights")(&x))?;
        let _ = self.world_wake.notify();
        for w in &self.agent_wake {
            let _ = w.notify();
        }
        Ok(())
    }

    fn take_transition(&mut self, f: &mut dyn FnMut(&TransitionHeader, &[TransitionRow])) -> Result<bool, String> {
        Ok(match self.tr_sub.receive().map_err(|x| e("receiving a transition")(&x))? {
            Some(s) => {
                f(s.user_header(), s.payload());
                true
            }
            None => false,
        })
    }

    fn take_metrics(&mut self) -> Result<Option<EpisodeMetrics>, String> {
        Ok(self.met_sub.receive().map_err(|x| e("receiving metrics")(&x))?.map(|s| *s.payload()))
    }

    fn wait(&mut self, timeout: Duration) -> Result<(), String> {
        // Hand the latest weights (history) to agents that subscribed after they
        // were published: iceoryx2 delivers history on the publisher's connection
        // update, so refresh it while waiting.
        if let Some(p) = &self.w_pub {
            let _ = p.update_connections();
        }
        timed_wait(&self.wake, timeout)?;
        Ok(())
    }
}
