//! `swarm`: the world side of the swarm runtime.
//!
//! - `swarm serve`: serve K worlds of any task to N agent processes
//!   (`agent-proc --run RUN --agent I`) over iceoryx2 shared memory, run E
//!   episodes, print the task metrics and the decentralisation latency.
//! - `swarm cleanup --run RUN`: remove what a finished or crashed run left in
//!   shared memory (refuses while any of its processes lives).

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

fn serve(a: ServeArgs) -> Result<(), ConfigError> {
    let cfg = match &a.env_config {
        Some(p) => EnvConfig::load(p)?,
        None => {
            let (lo, hi) = world_server::serve::parse_obstacles(&a.obstacles)?;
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
