//! What every role of a run shares: the iceoryx2 configuration under the run
//! prefix, service limits sized for N agents, the system-wide monotonic clock,
//! and the termination-request latch.

use core::time::Duration;
use std::sync::atomic::{AtomicBool, Ordering};

use iceoryx2::config::Config;
use iceoryx2::node::{Node, NodeBuilder, NodeState, NodeView};
use iceoryx2::prelude::{CallbackProgression, FileName, LogLevel, NodeName, Path, SemanticString, ServiceName};
use iceoryx2::service::Service;
use iceoryx2_bb_posix::clock::{ClockType, Time};
use iceoryx2_bb_posix::signal::SignalHandler;
use shm_types::payload::MAX_SWARM_AGENTS;
use shm_types::payload_names::ServiceNames;

pub use crate::transport::Liveness;

/// Extra publisher/subscriber/node slots beyond N: ports of a killed process stay
/// registered until its dead node is cleaned up, and a restarted process needs room.
pub const SPARE_PORTS: usize = 4;

/// iceoryx2's root folder of every run unless `INFORMARL_IOX2_ROOT` says
/// otherwise (tmpfs; short, since event sockets live there and a socket path
/// has at most 108 bytes). Removed when the last process of the last run leaves.
pub const DEFAULT_ROOT: &str = "/dev/shm/informarl";

/// One run's identity: its name and the iceoryx2 configuration that keeps its
/// shared-memory files apart from every other run's.
#[derive(Clone, Debug)]
pub struct Run {
    /// The run name (`--run`).
    pub name: String,
    /// The file-name prefix of its shared memory (run and host).
    pub prefix: String,
    /// Its service names, `informarl/{run}/...`.
    pub names: ServiceNames,
    /// iceoryx2 configuration whose file prefix carries the run name.
    pub config: Config,
}

/// How long [`Run::node`] waits for another process's cleanup of one dead node.
pub const DEAD_NODE_CLEANUP_WAIT: Duration = Duration::from_secs(2);

impl Run {
    /// The run `name` (validated: 1..=32 of `[A-Za-z0-9_-]`) on the host named
    /// by `INFORMARL_HOST` (unset: the only host).
    pub fn new(name: &str) -> Result<Self, String> {
        let host = std::env::var("INFORMARL_HOST").ok().filter(|h| !h.is_empty());
        Self::on_host(name, host.as_deref())
    }

    /// The run `name` on simulated host `host` (1..=8 of `[a-z0-9]`): its
    /// shared memory is apart from every other host's, as on another machine;
    /// only a bridge (`swarm bridge`) joins them.
    pub fn on_host(name: &str, host: Option<&str>) -> Result<Self, String> {
        let names = ServiceNames::new(name)?;
        quiet_logs();
        let mut config = Config::global_config().clone();
        let prefix = match host {
            None => format!("iox2_informarl_{name}_"),
            Some(h) => {
                if h.is_empty() || h.len() > 8 || !h.bytes().all(|b| b.is_ascii_lowercase() || b.is_ascii_digit()) {
                    return Err(format!("host: must be 1 to 8 of [a-z0-9], got {h:?}"));
                }
                format!("iox2_informarl_{name}_.{h}_")
            }
        };
        config.global.prefix =
            FileName::new(prefix.as_bytes()).map_err(|e| format!("run: not usable in a file name ({e:?})"))?;
        // iceoryx2 keeps a few files per node and per opened service under its
        // root folder (default /tmp/iceoryx2/). `INFORMARL_IOX2_ROOT` moves it,
        // e.g. to a tmpfs; keep it short: event sockets live there and a Unix
        // socket path has at most 108 bytes.
        if let Some(root) = Run::root_dir() {
            let root_s = format!("{}/", root.display());
            config.global.set_root_path(
                &Path::new(root_s.as_bytes()).map_err(|e| format!("INFORMARL_IOX2_ROOT: not usable ({e:?})"))?,
            );
        }
        // By default every service open lists the service's nodes and reads each
        // one's details file to look for dead ones: O(N) file parses per open, and
        // O(N^3) for a swarm of N agents each opening O(N) services (49 s of
        // start-up at N = 64). Dead nodes are cleaned when a node is created
        // (`Run::node`) and when the world notices a dead agent instead.
        config.global.service.cleanup_dead_nodes_on_open = false;
        Ok(Run { name: name.to_string(), prefix, names, config })
    }

    /// iceoryx2's root folder: `INFORMARL_IOX2_ROOT` if set (set and empty:
    /// iceoryx2's default, /tmp/iceoryx2), else [`DEFAULT_ROOT`] where /dev/shm
    /// exists. On tmpfs a service opens in about 0.6 ms; on the ext4 /tmp of
    /// these machines, under load, about 17 ms (measured: 681 and 827 opens of
    /// a 32-agent run), which made opening a neighbour's board the largest
    /// cost of a step.
    pub fn root_dir() -> Option<std::path::PathBuf> {
        match std::env::var_os("INFORMARL_IOX2_ROOT") {
            Some(v) if v.is_empty() => None,
            Some(v) => Some(v.into()),
            None => std::path::Path::new("/dev/shm").is_dir().then(|| DEFAULT_ROOT.into()),
        }
    }

    /// Removes the iceoryx2 root folder of [`Run::root_dir`] if nothing
    /// is left in it (its sub-folders included); a no-op while any process keeps files there.
    pub fn remove_root_if_empty(&self) {
        let Some(root) = Run::root_dir() else { return };
        if let Ok(entries) = std::fs::read_dir(&root) {
            for e in entries.flatten() {
                let _ = std::fs::remove_dir(e.path());
            }
        }
        let _ = std::fs::remove_dir(&root);
    }

    /// The file-name prefix of every shared-memory / temp file of this run.
    pub fn file_prefix(&self) -> String {
        self.prefix.clone()
    }

    /// Creates this process's (or thread's) node, named `node_name`; cleans
    /// dead nodes of earlier crashed processes of the same run on creation,
    /// waiting (up to [`DEAD_NODE_CLEANUP_WAIT`] per node) for a dead node that
    /// another process of the run is cleaning at the same moment. Without that
    /// wait, a world restarted after a crash together with its agents sometimes
    /// found an agent's stale board still there (the agent's process was
    /// cleaning it) and refused to start: 1 run in 12 of
    /// `killed_world_lets_agents_exit_and_stale_memory_is_cleaned_next_start`
    /// on 2 loaded cores.
    pub fn node<S: Service>(&self, node_name: &str) -> Result<Node<S>, String> {
        quiet_logs();
        let name = NodeName::new(node_name).map_err(|e| format!("node name {node_name:?}: {e:?}"))?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(&self.config)
            .create::<S>()
            .map_err(|e| format!("creating node {node_name:?}: {e:?}"))?;
        node.blocking_cleanup_dead_nodes(DEAD_NODE_CLEANUP_WAIT);
        Ok(node)
    }

    /// Removes what a finished or crashed run left in shared memory: the
    /// resources of dead nodes and iceoryx2's per-prefix management segment.
    /// Refuses (and removes nothing) while any node of the run is alive.
    /// Returns the number of dead nodes cleaned.
    pub fn cleanup<S: Service>(&self) -> Result<usize, String> {
        let mut alive = 0usize;
        let mut dead = Vec::new();
        Node::<S>::list(&self.config, |state| {
            match state {
                NodeState::Alive(_) => alive += 1,
                NodeState::Dead(d) => dead.push(d),
                _ => {}
            }
            CallbackProgression::Continue
        })
        .map_err(|e| format!("listing nodes of run {:?}: {e:?}", self.name))?;
        if alive > 0 {
            return Err(format!("run {:?} still has {alive} live node(s); not cleaning", self.name));
        }
        let cleaned = dead.len();
        for d in dead {
            d.try_remove_stale_resources().map_err(|e| format!("removing a dead node's resources: {e:?}"))?;
        }
        // Safety: no node of this run's domain (its file prefix) is alive.
        unsafe { iceoryx2::testing::remove_global_mgmt_segment::<S>(&self.config) }
            .map_err(|e| format!("removing the management segment: {e:?}"))?;
        self.remove_root_if_empty();
        Ok(cleaned)
    }

    /// Liveness of the node called `node_name` in this run.
    pub fn node_liveness<S: Service>(&self, node_name: &str) -> Liveness {
        self.node_liveness_pid::<S>(node_name).0
    }

    /// [`Self::node_liveness`], and the process id of the node when it is alive.
    ///
    /// This lists every node of the run and reads each one's details: about a
    /// node's worth of file reads and parsing per node, so with 256 agents
    /// polling it once a second it kept both cores busy. Pollers that ask again
    /// and again use a [`LivenessWatch`].
    pub fn node_liveness_pid<S: Service>(&self, node_name: &str) -> (Liveness, Option<i32>) {
        let mut found = (Liveness::Absent, None);
        let _ = Node::<S>::list(&self.config, |state| {
            let (details, alive) = match &state {
                NodeState::Alive(v) => (v.details().as_ref(), true),
                NodeState::Dead(v) => (v.details().as_ref(), false),
                _ => (None, false),
            };
            if details.is_some_and(|d| d.name().as_str() == node_name) {
                if alive {
                    found = (Liveness::Alive, details.map(|d| d.process_id().value()));
                    return CallbackProgression::Stop;
                }
                found = (Liveness::Dead, None);
            }
            CallbackProgression::Continue
        });
        found
    }
}

/// A cheap repeated liveness check of one node: the run's node list is read
/// once to find the node's process; after that, as long as that process lives
/// (`/proc/PID` exists and is not a zombie), the node counts as alive without
/// listing. When the process is gone the node list is read again, which tells
/// a dead node from an absent one. A node of this very process (roles run as
/// threads) is listed every time, since its process outlives it. (Outside
/// Linux every check lists.)
#[derive(Debug, Default)]
pub struct LivenessWatch {
    pid: Option<i32>,
}

impl LivenessWatch {
    /// Liveness of the node called `node_name` in `run`.
    pub fn check<S: Service>(&mut self, run: &Run, node_name: &str) -> Liveness {
        if let Some(pid) = self.pid {
            if process_lives(pid) {
                return Liveness::Alive;
            }
            self.pid = None;
        }
        let (l, pid) = run.node_liveness_pid::<S>(node_name);
        self.pid = pid.filter(|&p| cfg!(target_os = "linux") && p != std::process::id() as i32);
        l
    }
}

/// Whether process `pid` exists and is not a zombie (Linux: `/proc/PID/stat`).
fn process_lives(pid: i32) -> bool {
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else { return false };
    // "pid (comm) S ...": the state follows the last ')'.
    match stat.rfind(')').and_then(|i| stat[i + 1..].trim_start().chars().next()) {
        Some(state) => state != 'Z' && state != 'X',
        None => false,
    }
}

/// Parses a service name (all of ours are valid; the error names the service).
pub(crate) fn service_name(name: &str) -> Result<ServiceName, String> {
    ServiceName::new(name).map_err(|e| format!("service name {name:?}: {e:?}"))
}

/// Sets iceoryx2's log level to Error (it otherwise prints a line per process
/// about its config file).
pub fn quiet_logs() {
    iceoryx2::prelude::set_log_level_from_env_or(LogLevel::Error);
}

/// Service limits of a run with `agents` agents (identical wherever computed).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Limits {
    /// Agents per world (N).
    pub agents: usize,
}

impl Limits {
    /// Limits for N agents; N must be in `1..=MAX_SWARM_AGENTS`.
    pub fn new(agents: usize) -> Result<Self, String> {
        if agents == 0 || agents > MAX_SWARM_AGENTS {
            return Err(format!("agents: must be 1..={MAX_SWARM_AGENTS}, got {agents}"));
        }
        Ok(Limits { agents })
    }

    /// Ports on a service every agent process touches (N + spare).
    pub fn per_agent_ports(&self) -> usize {
        self.agents + SPARE_PORTS
    }

    /// Nodes that may open one service: world, trainer, bridge, N agents, spares.
    pub fn nodes(&self) -> usize {
        self.agents + 3 + 2 * SPARE_PORTS
    }
}

/// System-wide monotonic clock in nanoseconds (CLOCK_MONOTONIC; comparable
/// between processes on one machine).
pub fn monotonic_ns() -> u64 {
    match Time::now_with_clock(ClockType::Monotonic) {
        Ok(t) => t.as_duration().as_nanos() as u64,
        Err(_) => 0,
    }
}

static TERMINATION: AtomicBool = AtomicBool::new(false);

/// True once SIGTERM or SIGINT was received by this process (latched: the
/// underlying iceoryx2 signal handler resets on read).
pub fn termination_requested() -> bool {
    if TERMINATION.load(Ordering::Relaxed) {
        return true;
    }
    if SignalHandler::termination_requested() {
        TERMINATION.store(true, Ordering::Relaxed);
        return true;
    }
    false
}

/// A point in time a wait must not pass.
#[derive(Clone, Copy, Debug)]
pub struct Deadline(std::time::Instant);

impl Deadline {
    /// `d` from now.
    pub fn after(d: Duration) -> Self {
        Deadline(std::time::Instant::now() + d)
    }
    /// Time left, `None` once passed.
    pub fn remaining(&self) -> Option<Duration> {
        let now = std::time::Instant::now();
        if now >= self.0 {
            None
        } else {
            Some(self.0 - now)
        }
    }
}

/// Milliseconds as a `Duration`, validated (> 0, finite) with the field named.
pub fn duration_ms(field: &str, ms: f64) -> Result<Duration, String> {
    if !ms.is_finite() || ms <= 0.0 {
        return Err(format!("{field}: must be a positive number of milliseconds, got {ms}"));
    }
    Ok(Duration::from_secs_f64(ms / 1000.0))
}

#[cfg(test)]
mod liveness_tests {
    use super::*;

    #[test]
    #[cfg(target_os = "linux")]
    fn a_process_lives_until_it_exits_and_a_zombie_does_not_count() {
        assert!(process_lives(std::process::id() as i32));
        let mut child = std::process::Command::new("sleep").arg("30").spawn().expect("spawning sleep");
        let pid = child.id() as i32;
        assert!(process_lives(pid));
        child.kill().unwrap();
        // Killed but not yet reaped: a zombie, which must not count as alive.
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(5);
        while process_lives(pid) && std::time::Instant::now() < deadline {
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        assert!(!process_lives(pid), "a killed, unreaped child counted as alive");
        child.wait().unwrap();
        assert!(!process_lives(pid));
    }
}
