//! The trainer's side of the swarm (`trainer train --collector swarm`):
//! receives the world server's transitions and metrics, and publishes weights
//! with a version that the agents pick up between iterations.
//!
//! With `WorldConfig::sync_weights` the world waits for a newer version before
//! each episode, so one episode of K worlds is one on-policy iteration:
//! publish v1, receive T transitions, train, publish v2, ...

use core::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::PortFactory as _;
use iceoryx2::service::Service;
use shm_types::payload::*;

use crate::runtime::{termination_requested, Deadline, Run};
use crate::services::*;

/// Failures of the collector.
#[derive(Debug, thiserror::Error)]
pub enum CollectorError {
    /// Impossible settings or arguments (names the field).
    #[error("collector config: {0}")]
    Config(String),
    /// The world server's services did not appear in time.
    #[error("collector startup: {0}")]
    Startup(String),
    /// Transitions were lost (the trainer read too slowly).
    #[error("collector: transitions lost: expected seq {expected}, got {got}")]
    Lost {
        /// Next expected sequence number.
        expected: u64,
        /// The one that arrived.
        got: u64,
    },
    /// No transition arrived within the timeout.
    #[error("collector: no transition within {0:?}")]
    Timeout(Duration),
    /// A shared-memory operation failed.
    #[error("collector ipc: {0}")]
    Ipc(String),
}

fn ipc(e: impl core::fmt::Debug) -> CollectorError {
    CollectorError::Ipc(format!("{e:?}"))
}

/// While waiting for transitions, refresh the weight publisher's connections this often.
const WEIGHTS_REFRESH: Duration = Duration::from_millis(10);

/// A connection of the trainer to a running swarm.
pub struct Collector<S: Service> {
    svc: RunServices<S>,
    tr_sub: Subscriber<S, [TransitionRow], TransitionHeader>,
    met_sub: Subscriber<S, EpisodeMetrics, ()>,
    w_pub: Option<Publisher<S, [f32], WeightsHeader>>,
    wake: Listener<S>,
    world_wake: Notifier<S>,
    agent_wake: Vec<Notifier<S>>,
    next_seq: u64,
    // Declared last: dropped after the ports.
    _node: iceoryx2::node::Node<S>,
}

impl<S: Service> Collector<S> {
    /// Connects to run `run`, waiting up to `timeout` for its world server.
    pub fn connect(run: &str, timeout: Duration) -> Result<Self, CollectorError> {
        let run = Run::new(run).map_err(CollectorError::Config)?;
        let node = run.node::<S>(&run.names.trainer_node()).map_err(CollectorError::Ipc)?;
        let until = Deadline::after(timeout);
        let svc = loop {
            match RunServices::open(&node, &run) {
                Ok(s) => break s,
                Err(e) => {
                    if until.remaining().is_none() || termination_requested() {
                        return Err(CollectorError::Startup(format!(
                            "world server of run {:?} not found: {e}",
                            run.name
                        )));
                    }
                    std::thread::sleep(Duration::from_millis(20));
                }
            }
        };
        let buf = svc.transitions.static_config().subscriber_max_buffer_size();
        let tr_sub = svc.transitions.subscriber_builder().buffer_size(buf).create().map_err(ipc)?;
        let met_sub = svc.metrics.subscriber_builder().create().map_err(ipc)?;
        let wake = listener(&svc.trainer_wake).map_err(CollectorError::Ipc)?;
        let world_wake = notifier(&svc.world_wake).map_err(CollectorError::Ipc)?;
        let agent_wake = svc.agent_wake.iter().map(notifier).collect::<Result<_, _>>().map_err(CollectorError::Ipc)?;
        Ok(Collector { svc, tr_sub, met_sub, w_pub: None, wake, world_wake, agent_wake, next_seq: 0, _node: node })
    }

    /// The run's shape (N, K, T).
    pub fn shape(&self) -> RunShape {
        self.svc.shape
    }

    /// Publishes `params` as weight version `version` (must increase) and wakes
    /// the world and the agents. The first call fixes the blob length.
    pub fn publish_weights(&mut self, version: u64, params: &[f32]) -> Result<(), CollectorError> {
        if params.is_empty() || params.len() > MAX_WEIGHTS {
            return Err(CollectorError::Config(format!(
                "weights: length must be 1..={MAX_WEIGHTS}, got {}",
                params.len()
            )));
        }
        if let Some(x) = params.iter().find(|x| !x.is_finite()) {
            return Err(CollectorError::Config(format!("weights: non-finite parameter {x}")));
        }
        if self.w_pub.is_none() {
            self.w_pub = Some(row_publisher(&self.svc.weights, params.len()).map_err(CollectorError::Ipc)?);
        }
        let p = self.w_pub.as_ref().expect("created above");
        let s = p.loan_slice_uninit(params.len()).map_err(ipc)?;
        let mut s = s.write_from_slice(params);
        *s.user_header_mut() = WeightsHeader { version, len: params.len() as u64, checksum: weights_checksum(params) };
        s.send().map_err(ipc)?;
        let _ = self.world_wake.notify();
        for w in &self.agent_wake {
            let _ = w.notify();
        }
        Ok(())
    }

    /// Waits up to `timeout` for the next transition and hands it to `f`
    /// (header, K rows, zero-copy). Returns false on timeout.
    pub fn recv_transition<F: FnOnce(&TransitionHeader, &[TransitionRow])>(
        &mut self,
        timeout: Duration,
        f: F,
    ) -> Result<bool, CollectorError> {
        let until = Deadline::after(timeout);
        loop {
            if let Some(s) = self.tr_sub.receive().map_err(ipc)? {
                let h = *s.user_header();
                if h.seq != self.next_seq {
                    return Err(CollectorError::Lost { expected: self.next_seq, got: h.seq });
                }
                self.next_seq += 1;
                f(&h, s.payload());
                return Ok(true);
            }
            // Hand the latest weights (history) to agents that subscribed after
            // they were published: iceoryx2 delivers history on the publisher's
            // connection update, so refresh it while waiting.
            if let Some(p) = &self.w_pub {
                let _ = p.update_connections();
            }
            match until.remaining() {
                Some(d) => {
                    let _ = self.wake.timed_wait(|_| {}, d.min(WEIGHTS_REFRESH));
                }
                None => return Ok(false),
            }
        }
    }

    /// Receives the transitions of one whole episode (until the one flagged
    /// `TRANSITION_LAST_STEP`), handing each to `f` in step order; waits up to
    /// `step_timeout` for each. Returns the episode's metrics (carried by its
    /// last transition, so never missed).
    pub fn recv_episode<F: FnMut(&TransitionHeader, &[TransitionRow])>(
        &mut self,
        step_timeout: Duration,
        mut f: F,
    ) -> Result<EpisodeMetrics, CollectorError> {
        loop {
            let mut last = None;
            let got = self.recv_transition(step_timeout, |h, rows| {
                f(h, rows);
                if h.flags & TRANSITION_LAST_STEP != 0 {
                    last = Some(h.metrics);
                }
            })?;
            if !got {
                return Err(CollectorError::Timeout(step_timeout));
            }
            if let Some(e) = last {
                return Ok(e);
            }
        }
    }

    /// The next episode's metrics from `world/metrics`, if one has arrived (they
    /// may be lost once the world server exited: the last transition of each
    /// episode carries them too, see [`Collector::recv_episode`]).
    pub fn try_recv_metrics(&mut self) -> Result<Option<EpisodeMetrics>, CollectorError> {
        Ok(self.met_sub.receive().map_err(ipc)?.map(|s| *s.payload()))
    }
}
