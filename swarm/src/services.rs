//! Opening the services of a run, with limits sized for N agents.
//!
//! The world server creates every service (it knows N, K and the episode
//! length) and records N, K and T as attributes of the frame service; agents
//! and the trainer open what exists and read N, K, T from those attributes.
//!
//! | service | pattern | flow |
//! | --- | --- | --- |
//! | `world/frame` | pub/sub `[AgentStates]` + `FrameHeader` | world -> agents, every step |
//! | `world/entities` | pub/sub `[EntityStates]` + `EntitiesHeader`, history 1 | world -> agents, one way, per episode |
//! | `world/actions` | pub/sub `[ActionRow]` + `ActionHeader`, N publishers | agents -> world |
//! | `world/transitions` | pub/sub `[TransitionRow]` + `TransitionHeader` | world -> trainer |
//! | `world/metrics` | pub/sub `EpisodeMetrics` | world -> anyone |
//! | `agent/{i}/messages` | pub/sub `[MessageRow]` + `MessageHeader` | agent i -> agents that sense it |
//! | `trainer/weights` | pub/sub `[f32]` + `WeightsHeader`, history 1 | trainer -> agents, world |
//! | `world/wake`, `agent/{i}/wake`, `trainer/wake` | event | "look at your inputs" |

use iceoryx2::node::Node;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{AttributeVerifier, PortFactory as _, SemanticString, ZeroCopySend};
use iceoryx2::service::attribute::{AttributeKey, AttributeValue};
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use iceoryx2::service::Service;
use shm_types::payload::*;

use crate::runtime::{service_name, Limits, Run};

/// Publisher of a slice of rows with a header.
pub type RowPublisher<S, R, H> = Publisher<S, [R], H>;
/// Subscriber of a slice of rows with a header.
pub type RowSubscriber<S, R, H> = Subscriber<S, [R], H>;
/// A pub/sub service of row slices.
pub type RowService<S, R, H> = PubSubFactory<S, [R], H>;

/// Subscriber buffer of an agent-message connection (samples per publisher).
pub const MESSAGE_BUFFER: usize = 4;
/// Subscriber buffer of the world's action connections (samples per agent).
pub const ACTION_BUFFER: usize = 4;
/// Subscriber buffer of a frame connection (agents read the newest).
pub const FRAME_BUFFER: usize = 2;

/// The shape of a run, recorded on the frame service.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RunShape {
    /// Agents per world (N).
    pub agents: usize,
    /// World instances (K).
    pub worlds: usize,
    /// Steps per episode (T).
    pub episode_len: usize,
}

fn key(k: &str) -> AttributeKey {
    AttributeKey::new(k.as_bytes()).expect("attribute keys are short literals")
}

fn value(v: usize) -> AttributeValue {
    AttributeValue::new(v.to_string().as_bytes()).expect("a number is a valid attribute value")
}

impl RunShape {
    fn verifier(&self) -> Result<AttributeVerifier, String> {
        AttributeVerifier::new()
            .require(&key("agents"), &value(self.agents))
            .and_then(|v| v.require(&key("worlds"), &value(self.worlds)))
            .and_then(|v| v.require(&key("episode_len"), &value(self.episode_len)))
            .map_err(|e| format!("attributes: {e:?}"))
    }

    fn read<S: Service>(f: &RowService<S, AgentStates, FrameHeader>) -> Result<Self, String> {
        let get = |k: &str| -> Result<usize, String> {
            let v =
                f.attributes().key_value(&key(k), 0).ok_or_else(|| format!("frame service has no attribute {k:?}"))?;
            v.to_string().parse::<usize>().map_err(|e| format!("frame attribute {k:?}: {e}"))
        };
        Ok(RunShape { agents: get("agents")?, worlds: get("worlds")?, episode_len: get("episode_len")? })
    }
}

/// Every service of a run, opened by one node.
pub struct RunServices<S: Service> {
    /// Agent states per step.
    pub frame: RowService<S, AgentStates, FrameHeader>,
    /// Goals and obstacles per episode.
    pub entities: RowService<S, EntityStates, EntitiesHeader>,
    /// Actions of all agents.
    pub actions: RowService<S, ActionRow, ActionHeader>,
    /// Transitions for the trainer.
    pub transitions: RowService<S, TransitionRow, TransitionHeader>,
    /// Per-episode metrics.
    pub metrics: PubSubFactory<S, EpisodeMetrics, ()>,
    /// Weight blobs.
    pub weights: PubSubFactory<S, [f32], WeightsHeader>,
    /// Per agent: its message channel.
    pub messages: Vec<RowService<S, MessageRow, MessageHeader>>,
    /// Per agent: its wake-up event.
    pub agent_wake: Vec<EventFactory<S>>,
    /// The world server's wake-up event.
    pub world_wake: EventFactory<S>,
    /// The trainer's wake-up event.
    pub trainer_wake: EventFactory<S>,
    /// The run's shape.
    pub shape: RunShape,
}

macro_rules! ps {
    ($node:expr, $name:expr, $t:ty, $h:ty) => {
        $node.service_builder(&service_name(&$name)?).publish_subscribe::<$t>().user_header::<$h>()
    };
}

impl<S: Service> RunServices<S> {
    /// Creates (or re-opens, after a crash) every service of a run of this shape.
    /// Fails if a service of the same run exists with another shape.
    pub fn create(node: &Node<S>, run: &Run, shape: RunShape) -> Result<Self, String> {
        let lim = Limits::new(shape.agents)?;
        let names = &run.names;
        let (n_ports, n_nodes) = (lim.per_agent_ports(), lim.nodes());
        let e = |what: &str| {
            let what = what.to_string();
            move |err: &dyn core::fmt::Debug| format!("creating service {what}: {err:?}")
        };
        let frame = ps!(node, names.frame(), [AgentStates], FrameHeader)
            .max_publishers(2)
            .max_subscribers(n_ports + 2)
            .max_nodes(n_nodes)
            .subscriber_max_buffer_size(FRAME_BUFFER)
            .open_or_create_with_attributes(&shape.verifier()?)
            .map_err(|x| e("frame")(&x))?;
        let entities = ps!(node, names.entities(), [EntityStates], EntitiesHeader)
            .max_publishers(2)
            .max_subscribers(n_ports + 2)
            .max_nodes(n_nodes)
            .history_size(1)
            .subscriber_max_buffer_size(2)
            .open_or_create()
            .map_err(|x| e("entities")(&x))?;
        let actions = ps!(node, names.actions(), [ActionRow], ActionHeader)
            .max_publishers(n_ports)
            .max_subscribers(4)
            .max_nodes(n_nodes)
            .subscriber_max_buffer_size(ACTION_BUFFER)
            .open_or_create()
            .map_err(|x| e("actions")(&x))?;
        let transitions = ps!(node, names.transitions(), [TransitionRow], TransitionHeader)
            .max_publishers(2)
            .max_subscribers(4)
            .max_nodes(n_nodes)
            .subscriber_max_buffer_size(shape.episode_len + 4)
            .open_or_create()
            .map_err(|x| e("transitions")(&x))?;
        let metrics = node
            .service_builder(&service_name(&names.metrics())?)
            .publish_subscribe::<EpisodeMetrics>()
            .max_publishers(2)
            .max_subscribers(8)
            .max_nodes(n_nodes)
            .subscriber_max_buffer_size(16)
            .open_or_create()
            .map_err(|x| e("metrics")(&x))?;
        let weights = ps!(node, names.weights(), [f32], WeightsHeader)
            .max_publishers(2)
            .max_subscribers(n_ports + 2)
            .max_nodes(n_nodes)
            .history_size(1)
            .subscriber_max_buffer_size(2)
            .open_or_create()
            .map_err(|x| e("weights")(&x))?;
        let mut messages = Vec::with_capacity(shape.agents);
        let mut agent_wake = Vec::with_capacity(shape.agents);
        for i in 0..shape.agents {
            messages.push(
                ps!(node, names.agent_messages(i), [MessageRow], MessageHeader)
                    .max_publishers(2)
                    .max_subscribers(n_ports)
                    .max_nodes(n_nodes)
                    .subscriber_max_buffer_size(MESSAGE_BUFFER)
                    .open_or_create()
                    .map_err(|x| e("agent messages")(&x))?,
            );
            agent_wake.push(event(node, &names.agent_wake(i), n_ports + 4, 4, n_nodes)?);
        }
        let world_wake = event(node, &names.world_wake(), n_ports + 4, 4, n_nodes)?;
        let trainer_wake = event(node, &names.trainer_wake(), 8, 4, n_nodes)?;
        Ok(RunServices {
            frame,
            entities,
            actions,
            transitions,
            metrics,
            weights,
            messages,
            agent_wake,
            world_wake,
            trainer_wake,
            shape,
        })
    }

    /// Opens the services of a running swarm (created by its world server),
    /// reading N, K and T from the frame service. Fails if they do not exist yet.
    pub fn open(node: &Node<S>, run: &Run) -> Result<Self, String> {
        let names = &run.names;
        let frame = ps!(node, names.frame(), [AgentStates], FrameHeader)
            .open()
            .map_err(|x| format!("opening service frame: {x:?}"))?;
        let shape = RunShape::read(&frame)?;
        let o = |what: &str| {
            let what = what.to_string();
            move |err: &dyn core::fmt::Debug| format!("opening service {what}: {err:?}")
        };
        let entities =
            ps!(node, names.entities(), [EntityStates], EntitiesHeader).open().map_err(|x| o("entities")(&x))?;
        let actions = ps!(node, names.actions(), [ActionRow], ActionHeader).open().map_err(|x| o("actions")(&x))?;
        let transitions = ps!(node, names.transitions(), [TransitionRow], TransitionHeader)
            .open()
            .map_err(|x| o("transitions")(&x))?;
        let metrics = node
            .service_builder(&service_name(&names.metrics())?)
            .publish_subscribe::<EpisodeMetrics>()
            .open()
            .map_err(|x| o("metrics")(&x))?;
        let weights = ps!(node, names.weights(), [f32], WeightsHeader).open().map_err(|x| o("weights")(&x))?;
        let mut messages = Vec::with_capacity(shape.agents);
        let mut agent_wake = Vec::with_capacity(shape.agents);
        for i in 0..shape.agents {
            messages.push(
                ps!(node, names.agent_messages(i), [MessageRow], MessageHeader)
                    .open()
                    .map_err(|x| o("agent messages")(&x))?,
            );
            agent_wake.push(
                node.service_builder(&service_name(&names.agent_wake(i))?)
                    .event()
                    .open()
                    .map_err(|x| o("agent wake")(&x))?,
            );
        }
        let world_wake = node
            .service_builder(&service_name(&names.world_wake())?)
            .event()
            .open()
            .map_err(|x| o("world wake")(&x))?;
        let trainer_wake = node
            .service_builder(&service_name(&names.trainer_wake())?)
            .event()
            .open()
            .map_err(|x| o("trainer wake")(&x))?;
        Ok(RunServices {
            frame,
            entities,
            actions,
            transitions,
            metrics,
            weights,
            messages,
            agent_wake,
            world_wake,
            trainer_wake,
            shape,
        })
    }
}

fn event<S: Service>(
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

/// Creates a publisher of row slices for up to `rows` rows.
pub fn row_publisher<S: Service, R: core::fmt::Debug + ZeroCopySend, H: core::fmt::Debug + ZeroCopySend>(
    f: &RowService<S, R, H>,
    rows: usize,
) -> Result<RowPublisher<S, R, H>, String> {
    f.publisher_builder().initial_max_slice_len(rows).create().map_err(|x| format!("creating publisher: {x:?}"))
}

/// A notifier on an event service.
pub fn notifier<S: Service>(f: &EventFactory<S>) -> Result<Notifier<S>, String> {
    f.notifier_builder().create().map_err(|x| format!("creating notifier: {x:?}"))
}

/// A listener on an event service.
pub fn listener<S: Service>(f: &EventFactory<S>) -> Result<Listener<S>, String> {
    f.listener_builder().create().map_err(|x| format!("creating listener: {x:?}"))
}
