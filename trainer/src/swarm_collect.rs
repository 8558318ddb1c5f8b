//! `trainer train --collector swarm`: rollouts collected from real processes.
//!
//! The trainer starts `swarm serve --sync-weights` (with the run's environment
//! config) and one `agent-proc` per agent (binaries next to its own), publishes
//! the actor's weights before
//! every rollout, and receives each step's transition (the actions the agent
//! processes chose, their log-probabilities, the rewards). A mirror of the
//! same worlds (same seed, same world indices, same episode numbers) steps
//! in-process with the swarm's actions: it supplies the observations, graphs,
//! recurrent states and critic values the update needs, and checks every
//! reward against the swarm's, so a rollout is exactly what the in-process
//! collector would have stored for the same actions. The PPO ratio uses the
//! log-probabilities recomputed by the trainer's batched network (the
//! agents' own differ by float rounding; the largest gap is reported).
//!
//! `INFORMARL_SWARM_HOSTS=H` (default 1) spreads the agents over H hosts
//! simulated on this machine (each its own shared-memory domain), joined by one
//! `swarm bridge` per host over zenoh on loopback TCP; the world server and
//! the trainer share the first host.

use crate::model::Model;
use crate::rollout::{ActionSource, Collector, Rollout};
use shm_types::payload::TransitionRow;
use shm_types::NUM_ACTIONS;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;
use world_server::{EnvConfig, VecEnv};

/// How long one step's transition may take to arrive.
const STEP_TIMEOUT: Duration = Duration::from_secs(30);

/// The swarm processes of a training run and the trainer's client.
pub struct SwarmCollector {
    /// The trainer's client (an Option so that Drop can close it before cleaning the run's shared memory).
    client: Option<swarm::TrainerLink<<swarm::Ipc as swarm::Transport>::Trainer>>,
    children: Vec<(String, Child)>,
    run: String,
    bin_dir: PathBuf,
    rows: Vec<TransitionRow>,
    episode: u64,
    step: u32,
    /// Largest |logp_agent - logp_trainer| seen over the actions the agents chose.
    pub max_logp_gap: f32,
    /// Steps where the world acted for an agent that did not answer (no-op).
    pub missed_actions: u64,
    /// Agents per world (the rows of a transition).
    n: usize,
    /// Host tags of the simulated hosts (empty: one host, untagged).
    hosts: Vec<String>,
}

/// Per-step deadline of the served world when it collects for training (ms): long
/// enough that agents on a loaded machine still act themselves; a dead agent is
/// still noticed (its process exit, then this deadline).
pub const TRAINING_STEP_DEADLINE_MS: u64 = 10_000;

/// The simulated hosts of `INFORMARL_SWARM_HOSTS` (1: none).
fn swarm_hosts(agents: usize) -> Result<Vec<String>, String> {
    let h = match std::env::var("INFORMARL_SWARM_HOSTS") {
        Ok(v) if !v.is_empty() => {
            v.parse::<usize>().map_err(|_| format!("INFORMARL_SWARM_HOSTS: not a count: {v:?}"))?
        }
        _ => 1,
    };
    if h == 0 || h > agents {
        return Err(format!("INFORMARL_SWARM_HOSTS: must be 1..={agents}, got {h}"));
    }
    Ok(if h == 1 { Vec::new() } else { (0..h).map(|i| format!("h{i}")).collect() })
}

fn bin_dir() -> Result<PathBuf, String> {
    let exe = std::env::current_exe().map_err(|e| format!("cannot locate the trainer binary: {e}"))?;
    let dir = exe.parent().ok_or("trainer binary has no folder")?.to_path_buf();
    // Test binaries live one level down, in deps/.
    let dir = if dir.ends_with("deps") { dir.parent().unwrap().to_path_buf() } else { dir };
    for b in ["swarm", "agent-proc"] {
        if !dir.join(b).exists() {
            return Err(format!(
                "{} not found next to the trainer; build it with `cargo build --release --workspace`",
                dir.join(b).display()
            ));
        }
    }
    Ok(dir)
}

impl SwarmCollector {
    /// Starts the world server (episodes `first_episode ..`, `episodes` of them) and the agents of `env`.
    pub fn launch(
        env: &EnvConfig,
        seed: u64,
        worlds: usize,
        first_episode: u64,
        episodes: u64,
        logs: &Path,
    ) -> Result<Self, String> {
        let bin = bin_dir()?;
        std::fs::create_dir_all(logs).map_err(|e| format!("{}: {e}", logs.display()))?;
        let run = format!("tr{}x{}", std::process::id(), first_episode);
        let log = |name: &str| -> Result<Stdio, String> {
            let p = logs.join(format!("{name}.log"));
            std::fs::File::create(&p).map(Stdio::from).map_err(|e| format!("{}: {e}", p.display()))
        };
        let hosts = swarm_hosts(env.agents)?;
        let n = env.agents;
        let host_of = |i: usize| if hosts.is_empty() { 0 } else { i * hosts.len() / n };
        let tag = |h: usize| hosts.get(h).cloned().unwrap_or_default();
        let mut children = Vec::new();
        // The served worlds are the mirror's: the same environment config, whole.
        let env_file = logs.join("env.json");
        let env_json = serde_json::to_string_pretty(env).map_err(|e| format!("env config: {e}"))?;
        std::fs::write(&env_file, env_json).map_err(|e| format!("{}: {e}", env_file.display()))?;
        let world = Command::new(bin.join("swarm"))
            .args(["serve", "--run", &run, "--env-config"])
            .arg(&env_file)
            .args(["--worlds", &worlds.to_string()])
            .args(["--episodes", &episodes.to_string(), "--first-episode", &first_episode.to_string()])
            .args(["--seed", &seed.to_string(), "--sync-weights"])
            // Training wants every agent's own action, not a no-op filled in because a loaded
            // machine (or a bridge between hosts) was slow: a generous deadline, still a deadline.
            .args(["--step-deadline-ms", &TRAINING_STEP_DEADLINE_MS.to_string()])
            .env("INFORMARL_HOST", tag(0))
            .stdout(log("world-server")?)
            .stderr(log("world-server.err")?)
            .spawn()
            .map_err(|e| format!("cannot start swarm serve: {e}"))?;
        children.push(("swarm serve".to_string(), world));
        let port = 17000 + (std::process::id() % 20000) as u16;
        for h in 0..hosts.len() {
            let local: Vec<usize> = (0..n).filter(|&i| host_of(i) == h).collect();
            let range = format!("{}-{}", local[0], local[local.len() - 1]);
            let mut c = Command::new(bin.join("swarm"));
            c.args(["bridge", "--run", &run, "--local", &range, "--agents", &n.to_string()])
                .args(["--worlds", &worlds.to_string(), "--episode-len", &env.episode_len.to_string()])
                .args(["--listen", &format!("tcp/127.0.0.1:{}", port + h as u16)])
                .env("INFORMARL_HOST", tag(h))
                .stdout(log(&format!("bridge-{h}"))?)
                .stderr(log(&format!("bridge-{h}.err"))?);
            if h == 0 {
                c.arg("--world-host");
            } else {
                let to: Vec<String> = (0..h).map(|g| format!("tcp/127.0.0.1:{}", port + g as u16)).collect();
                c.args(["--connect", &to.join(",")]);
            }
            let b = c.spawn().map_err(|e| format!("cannot start swarm bridge: {e}"))?;
            children.push((format!("bridge {h}"), b));
        }
        let transport = if hosts.is_empty() { swarm::Ipc::new() } else { swarm::Ipc::on_host(&hosts[0]) };
        let mut me = SwarmCollector {
            hosts: hosts.clone(),
            client: match swarm::TrainerLink::connect(&transport, &run, Duration::from_secs(60)) {
                Ok(c) => Some(c),
                Err(e) => {
                    kill_all(&mut children);
                    return Err(format!("swarm: {e}"));
                }
            },
            children,
            run: run.clone(),
            bin_dir: bin.clone(),
            rows: Vec::new(),
            episode: 0,
            step: 0,
            max_logp_gap: 0.0,
            missed_actions: 0,
            n: env.agents,
        };
        for i in 0..env.agents {
            let c = Command::new(bin.join("agent-proc"))
                .args(["--run", &run, "--agent", &i.to_string(), "--seed", &seed.to_string()])
                .env("INFORMARL_HOST", tag(host_of(i)))
                .stdout(log(&format!("agent-{i}"))?)
                .stderr(log(&format!("agent-{i}.err"))?)
                .spawn()
                .map_err(|e| format!("cannot start agent-proc {i}: {e}"))?;
            me.children.push((format!("agent-proc {i}"), c));
        }
        Ok(me)
    }

    /// Collects one rollout with the current weights (published as `version`).
    pub fn collect(
        &mut self,
        mirror: &mut Collector,
        model: &Model,
        version: u64,
        t_len: usize,
        bootstrap: bool,
    ) -> Result<Rollout, String> {
        self.check_children()?;
        self.client
            .as_mut()
            .expect("client lives until drop")
            .publish_weights(version, &model.actor_params)
            .map_err(|e| format!("swarm: {e}"))?;
        mirror.collect_lockstep(model, t_len, bootstrap, self)
    }

    fn check_children(&mut self) -> Result<(), String> {
        if let Some((name, c)) = self.children.first_mut() {
            if let Ok(Some(st)) = c.try_wait() {
                return Err(format!(
                    "swarm: the {name} process exited ({st}); see its log in the run folder's swarm-logs/"
                ));
            }
        }
        Ok(())
    }

    fn receive(&mut self) -> Result<(), String> {
        let rows = &mut self.rows;
        let (mut ep, mut st) = (0, 0);
        let got = self
            .client
            .as_mut()
            .expect("client lives until drop")
            .recv_transition(STEP_TIMEOUT, |h, r| {
                rows.clear();
                rows.extend_from_slice(r);
                ep = h.episode;
                st = h.step;
            })
            .map_err(|e| format!("swarm: {e}"))?;
        if !got {
            self.check_children()?;
            return Err(format!("swarm: no transition within {STEP_TIMEOUT:?}"));
        }
        self.episode = ep;
        self.step = st;
        Ok(())
    }
}

impl ActionSource for SwarmCollector {
    fn choose(
        &mut self,
        env: &VecEnv,
        first: usize,
        logits: &[f32],
        actions: &mut [u8],
        logp: &mut [f32],
    ) -> Result<(), String> {
        if first == 0 {
            self.receive()?;
        }
        let n = env.agents();
        if self.episode != env.episode(0) || self.step as usize != env.steps_done(0) {
            return Err(format!(
                "swarm: transition of episode {} step {} arrived while the trainer is at episode {} step {}",
                self.episode,
                self.step,
                env.episode(0),
                env.steps_done(0)
            ));
        }
        let mut lp = [0.0f32; NUM_ACTIONS];
        for w in 0..env.worlds() {
            let row = self.rows.get(first + w).ok_or("swarm: transition has fewer worlds than the trainer")?;
            for i in 0..n {
                let a = row.action[i];
                if a as usize >= NUM_ACTIONS {
                    return Err(format!("swarm: action {a} out of range"));
                }
                let r = w * n + i;
                policy::categorical::log_softmax(&logits[r * NUM_ACTIONS..(r + 1) * NUM_ACTIONS], &mut lp);
                actions[r] = a as u8;
                logp[r] = lp[a as usize];
                if row.acted[i] != 0 {
                    self.max_logp_gap = self.max_logp_gap.max((row.logp[i] - lp[a as usize]).abs());
                } else {
                    self.missed_actions += 1;
                }
            }
        }
        Ok(())
    }

    fn check_rewards(&mut self, first: usize, rewards: &[f32]) -> Result<(), String> {
        let n = self.n.max(1);
        for (k, &mine) in rewards.iter().enumerate() {
            let (w, i) = (k / n, k % n);
            let theirs = self.rows[first + w].reward[i];
            if (mine - theirs).abs() > 1e-3 * (1.0 + mine.abs()) {
                return Err(format!(
                    "swarm and trainer disagree: world {} agent {i} episode {} step {}: reward {theirs} from the world server, {mine} in the trainer's mirror",
                    first + w,
                    self.episode,
                    self.step
                ));
            }
        }
        Ok(())
    }
}

impl Drop for SwarmCollector {
    fn drop(&mut self) {
        kill_all(&mut self.children);
        // Close our own node first: cleanup refuses while any node of the run lives.
        self.client = None;
        let tags = if self.hosts.is_empty() { vec![String::new()] } else { self.hosts.clone() };
        for t in tags {
            let _ = Command::new(self.bin_dir.join("swarm"))
                .args(["cleanup", "--run", &self.run])
                .env("INFORMARL_HOST", t)
                .output();
        }
    }
}

/// Stops the processes (SIGTERM, then SIGKILL after a deadline) and reaps them.
fn kill_all(children: &mut Vec<(String, Child)>) {
    for (_, c) in children.iter_mut() {
        // SAFETY: kill(2) on a child's pid has no memory effects.
        unsafe {
            libc_kill(c.id() as i32, 15);
        }
    }
    let until = std::time::Instant::now() + Duration::from_secs(5);
    for (_, c) in children.iter_mut() {
        while std::time::Instant::now() < until {
            if let Ok(Some(_)) = c.try_wait() {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = c.kill();
        let _ = c.wait();
    }
    children.clear();
}

extern "C" {
    #[link_name = "kill"]
    fn libc_kill(pid: i32, sig: i32) -> i32;
}
