//! `swarm`: the world side of the swarm runtime.
//!
//! - `swarm serve`: serve K worlds of any task to N agent processes
//!   (`agent-proc --run RUN --agent I`) over iceoryx2 shared memory, run E
//!   episodes, print the task metrics and the decentralisation latency.
//! - `swarm bridge`: join this host's part of a swarm to the other hosts over
//!   zenoh (one bridge per host; see `swarm::bridge`).
//! - `swarm cleanup --run RUN`: remove what a finished or crashed run left in
//!   shared memory (refuses while any of its processes lives).
//!
//! `INFORMARL_HOST=TAG` makes a process one of a simulated host's: its shared
//! memory is apart from the other hosts', as on another machine.

use std::process::ExitCode;

use clap::{Parser, Subcommand};
use swarm::sim::VecEnvSim;
use world_server::{ConfigError, EnvConfig, Task};

#[derive(Parser, Debug)]
#[command(name = "swarm", version, about)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Serve K worlds to a swarm of agent processes (one `agent-proc --run RUN
    /// --agent I` per agent index), run E episodes, print the task metrics and
    /// the decentralisation latency.
    Serve(ServeArgs),
    /// Join this host's agents (or its world server) to the other hosts over zenoh.
    Bridge(BridgeArgs),
    /// Remove what a finished or crashed run left in shared memory.
    Cleanup {
        /// Run name.
        #[arg(long)]
        run: String,
    },
}

/// Options of `swarm serve`.
#[derive(clap::Args, Debug)]
struct ServeArgs {
    /// Run name shared with the agent processes ([A-Za-z0-9_-], up to 32).
    #[arg(long)]
    run: String,
    /// Environment config file (JSON, as `world-server check-config` prints it);
    /// replaces --task, --agents, --obstacles and --spawn-scale.
    #[arg(long)]
    env_config: Option<std::path::PathBuf>,
    /// Task: target, coverage, formation or line.
    #[arg(long, default_value = "target")]
    task: Task,
    /// Agents per world N (one agent process each), 1..=256.
    #[arg(long, default_value_t = 3)]
    agents: usize,
    /// Worlds K (every agent process serves its index in all of them).
    #[arg(long, default_value_t = 1)]
    worlds: usize,
    /// Episodes to run.
    #[arg(long, default_value_t = 10)]
    episodes: u64,
    /// Obstacles per world: a count M or a range A..B drawn per episode.
    #[arg(long, default_value = "3")]
    obstacles: String,
    /// Run seed (world episodes are drawn from (seed, world, episode)).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Spawn scale of the worlds (1 = the paper's; sqrt(N / 3) keeps the N = 3 density).
    #[arg(long)]
    spawn_scale: Option<f32>,
    /// Number of the first episode (episode e of world w is the same whatever the start).
    #[arg(long, default_value_t = 1)]
    first_episode: u64,
    /// Per step, wait at most this many ms for the live agents' actions (default: 250 + 5 N).
    #[arg(long)]
    step_deadline_ms: Option<f64>,
    /// Wait at most this many seconds for all agents to join (default: 30 + N / 2).
    #[arg(long)]
    join_timeout_s: Option<f64>,
    /// Before each episode wait for a newer weights version from the trainer.
    #[arg(long)]
    sync_weights: bool,
    /// How long to wait for such weights (seconds).
    #[arg(long, default_value_t = 600.0)]
    weights_timeout_s: f64,
    /// Sleep this many ms in every physics step (slows the run down for fault tests).
    #[arg(long, default_value_t = 0.0, hide = true)]
    pace_ms: f64,
    /// Print the report as one JSON object.
    #[arg(long)]
    json: bool,
}

/// Options of `swarm bridge`.
#[derive(clap::Args, Debug)]
struct BridgeArgs {
    /// Run name.
    #[arg(long)]
    run: String,
    /// The world server runs on this host (else this host's bridge creates the
    /// run's services for its agents).
    #[arg(long)]
    world_host: bool,
    /// The agents that run on this host: indices and ranges, e.g. `0-3,7`.
    #[arg(long)]
    local: String,
    /// Agents per world N.
    #[arg(long)]
    agents: usize,
    /// Worlds K.
    #[arg(long, default_value_t = 1)]
    worlds: usize,
    /// Steps per episode T.
    #[arg(long, default_value_t = 25)]
    episode_len: usize,
    /// Zenoh endpoints to listen on (e.g. tcp/127.0.0.1:7447).
    #[arg(long, value_delimiter = ',')]
    listen: Vec<String>,
    /// Zenoh endpoints to connect to.
    #[arg(long, value_delimiter = ',')]
    connect: Vec<String>,
    /// Give up when the other side is silent (or the world absent) this many seconds.
    #[arg(long, default_value_t = 60.0)]
    peer_timeout_s: f64,
    /// Print the report (bridge round trip p50 in `rtt_us`) as one JSON object.
    #[arg(long)]
    json: bool,
}

/// Parses `0-3,7` into `[0, 1, 2, 3, 7]`.
fn parse_agents(s: &str) -> Result<Vec<usize>, String> {
    let mut v = Vec::new();
    for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let bad = || format!("--local: expected indices and ranges like 0-3,7, got {part:?}");
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b): (usize, usize) = (a.parse().map_err(|_| bad())?, b.parse().map_err(|_| bad())?);
                if a > b {
                    return Err(bad());
                }
                v.extend(a..=b);
            }
            None => v.push(part.parse().map_err(|_| bad())?),
        }
    }
    v.sort_unstable();
    v.dedup();
    Ok(v)
}

fn bridge(a: BridgeArgs) -> Result<(), String> {
    let host = std::env::var("INFORMARL_HOST").ok().filter(|h| !h.is_empty());
    if a.listen.is_empty() && a.connect.is_empty() {
        return Err("bridge: give --listen or --connect (zenoh endpoints such as tcp/127.0.0.1:7447)".into());
    }
    let cfg = swarm::bridge::BridgeConfig {
        run: a.run,
        host,
        world_host: a.world_host,
        local: parse_agents(&a.local)?,
        shape: swarm::RunShape { agents: a.agents, worlds: a.worlds, episode_len: a.episode_len },
        listen: a.listen,
        connect: a.connect,
        peer_timeout: swarm::runtime::duration_ms("--peer-timeout-s", a.peer_timeout_s * 1000.0)?,
    };
    let rep = swarm::bridge::run_bridge(&cfg)?;
    if a.json {
        println!("{}", serde_json::to_string(&rep).expect("plain data"));
    } else {
        eprintln!(
            "swarm bridge: {} (sent {}, received {}; round trip p50 {:.1} us over {})",
            rep.exit, rep.sent, rep.received, rep.rtt_us.p50, rep.rtt_us.n
        );
    }
    Ok(())
}

fn serve(a: ServeArgs) -> Result<(), ConfigError> {
    let cfg = match &a.env_config {
        Some(p) => EnvConfig::load(p)?,
        None => {
            let (lo, hi) = world_server::parse_obstacles(&a.obstacles)?;
            let mut cfg = EnvConfig { obstacles_min: lo, obstacles_max: hi, ..EnvConfig::new(a.task, a.agents, hi) };
            if let Some(s) = a.spawn_scale {
                cfg.spawn_scale = s;
            }
            cfg
        }
    };
    if !(a.pace_ms.is_finite() && a.pace_ms >= 0.0) {
        return Err(ConfigError::new("pace_ms", format!("must be >= 0, got {}", a.pace_ms)));
    }
    let mut sim =
        VecEnvSim::new(&cfg, a.seed, a.worlds)?.with_pace(std::time::Duration::from_secs_f64(a.pace_ms / 1000.0));
    let mut wc = swarm::WorldConfig::new(&a.run, a.episodes).scaled_for(cfg.agents);
    let ms = |field: &str, v: f64| swarm::runtime::duration_ms(field, v).map_err(|e| ConfigError::new(field, e));
    wc.first_episode = a.first_episode;
    wc.sensing_radius = cfg.sensing_radius;
    if let Some(d) = a.step_deadline_ms {
        wc.step_deadline = ms("step_deadline_ms", d)?;
    }
    if let Some(j) = a.join_timeout_s {
        wc.join_timeout = ms("join_timeout_s", j * 1000.0)?;
    }
    wc.weights_timeout = ms("weights_timeout_s", a.weights_timeout_s * 1000.0)?;
    wc.sync_weights = a.sync_weights;
    let report = swarm::run_world_server(&swarm::Ipc::new(), &wc, &mut sim).map_err(|e| match e {
        swarm::WorldError::Config(m) => ConfigError::new("serve", m),
        other => ConfigError::new("serve", other.to_string()),
    })?;
    if a.json {
        println!("{}", report.to_json());
    } else {
        print!("{}", report.to_text());
    }
    Ok(())
}

fn main() -> ExitCode {
    // Subnormal floats flushed to zero, as on every thread of the trainer that
    // steps worlds (policy::fpmode): the served worlds step exactly as its do.
    policy::fpmode::enable_for_this_thread();
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let code = if e.use_stderr() { 2 } else { 0 };
            let _ = e.print();
            return ExitCode::from(code);
        }
    };
    let res = match cli.cmd {
        Cmd::Serve(a) => serve(a).map_err(|e| e.to_string()),
        Cmd::Bridge(a) => bridge(a),
        Cmd::Cleanup { run } => swarm::Run::new(&run)
            .and_then(|r| r.cleanup::<iceoryx2::prelude::ipc::Service>())
            .map(|n| eprintln!("swarm: run {run:?} cleaned ({n} dead nodes)")),
    };
    match res {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("swarm: error: {e}");
            ExitCode::from(2)
        }
    }
}
