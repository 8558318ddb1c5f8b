//! The trainer's side of the swarm (`trainer train --collector swarm`):
//! receives the world server's transitions and metrics, and publishes weights
//! with a version that the agents pick up between iterations.
//!
//! With `WorldConfig::sync_weights` the world waits for a newer version before
//! each episode, so one episode of K worlds is one on-policy iteration:
//! publish v1, receive T transitions, train, publish v2, ...

use core::time::Duration;

use shm_types::payload::*;

use crate::runtime::{termination_requested, Deadline};
use crate::transport::{OpenError, RunShape, TrainerPort, Transport};

/// Failures of the trainer link.
#[derive(Debug, thiserror::Error)]
pub enum TrainerLinkError {
    /// Impossible settings or arguments (names the field).
    #[error("trainer link config: {0}")]
    Config(String),
    /// The world server's services did not appear in time.
    #[error("trainer link startup: {0}")]
    Startup(String),
    /// Transitions were lost (the trainer read too slowly).
    #[error("trainer link: transitions lost: expected seq {expected}, got {got}")]
    Lost {
        /// Next expected sequence number.
        expected: u64,
        /// The one that arrived.
        got: u64,
    },
    /// No transition arrived within the timeout.
    #[error("trainer link: no transition within {0:?}")]
    Timeout(Duration),
    /// A transport operation failed.
    #[error("trainer link transport: {0}")]
    Ipc(String),
}

/// While waiting for transitions, wake up this often (the transport refreshes
/// the weights for late readers then).
const WEIGHTS_REFRESH: Duration = Duration::from_millis(10);

/// A connection of the trainer to a running swarm.
pub struct TrainerLink<P: TrainerPort> {
    port: P,
    next_seq: u64,
}

impl<P: TrainerPort> TrainerLink<P> {
    /// Connects to run `run` over `transport`, waiting up to `timeout` for its world server.
    pub fn connect<T: Transport<Trainer = P>>(
        transport: &T,
        run: &str,
        timeout: Duration,
    ) -> Result<Self, TrainerLinkError> {
        let until = Deadline::after(timeout);
        let port = loop {
            match transport.trainer(run) {
                Ok(p) => break p,
                Err(OpenError::Fatal(e)) => return Err(TrainerLinkError::Config(e)),
                Err(OpenError::NotYet(e)) => {
                    if until.remaining().is_none() || termination_requested() {
                        return Err(TrainerLinkError::Startup(format!("world server of run {run:?} not found: {e}")));
                    }
                    std::thread::sleep(Duration::from_millis(20));
                }
            }
        };
        Ok(TrainerLink { port, next_seq: 0 })
    }

    /// The run's shape (N, K, T).
    pub fn shape(&self) -> RunShape {
        self.port.shape()
    }

    /// Publishes `params` as weight version `version` (must increase) and wakes
    /// the world and the agents. The first call fixes the blob length.
    pub fn publish_weights(&mut self, version: u64, params: &[f32]) -> Result<(), TrainerLinkError> {
        if params.is_empty() || params.len() > MAX_WEIGHTS {
            return Err(TrainerLinkError::Config(format!(
                "weights: length must be 1..={MAX_WEIGHTS}, got {}",
                params.len()
            )));
        }
        if let Some(x) = params.iter().find(|x| !x.is_finite()) {
            return Err(TrainerLinkError::Config(format!("weights: non-finite parameter {x}")));
        }
        let h = WeightsHeader { version, len: params.len() as u64, checksum: weights_checksum(params) };
        self.port.send_weights(&h, params).map_err(TrainerLinkError::Ipc)
    }

    /// Waits up to `timeout` for the next transition and hands it to `f`
    /// (header, K rows). Returns false on timeout.
    pub fn recv_transition<F: FnOnce(&TransitionHeader, &[TransitionRow])>(
        &mut self,
        timeout: Duration,
        f: F,
    ) -> Result<bool, TrainerLinkError> {
        let until = Deadline::after(timeout);
        let mut f = Some(f);
        loop {
            let mut seq = None;
            let expected = self.next_seq;
            let got = self
                .port
                .take_transition(&mut |h, rows| {
                    seq = Some(h.seq);
                    if h.seq == expected {
                        if let Some(f) = f.take() {
                            f(h, rows);
                        }
                    }
                })
                .map_err(TrainerLinkError::Ipc)?;
            if got {
                let s = seq.expect("set by the callback");
                if s != expected {
                    return Err(TrainerLinkError::Lost { expected, got: s });
                }
                self.next_seq += 1;
                return Ok(true);
            }
            match until.remaining() {
                Some(d) => self.port.wait(d.min(WEIGHTS_REFRESH)).map_err(TrainerLinkError::Ipc)?,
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
    ) -> Result<EpisodeMetrics, TrainerLinkError> {
        loop {
            let mut last = None;
            let got = self.recv_transition(step_timeout, |h, rows| {
                f(h, rows);
                if h.flags & TRANSITION_LAST_STEP != 0 {
                    last = Some(h.metrics);
                }
            })?;
            if !got {
                return Err(TrainerLinkError::Timeout(step_timeout));
            }
            if let Some(e) = last {
                return Ok(e);
            }
        }
    }

    /// The next episode's metrics from `world/metrics`, if one has arrived (they
    /// may be lost once the world server exited: the last transition of each
    /// episode carries them too, see [`TrainerLink::recv_episode`]).
    pub fn try_recv_metrics(&mut self) -> Result<Option<EpisodeMetrics>, TrainerLinkError> {
        self.port.take_metrics().map_err(TrainerLinkError::Ipc)
    }
}
