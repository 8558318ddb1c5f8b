//! `agent-proc --run RUN --agent I`: serves agent I of a swarm in all K worlds
//! (docs/DESIGN.md section 2). Hidden helpers for tests and scripts:
//! `agent-proc toy-world` (a world server over the toy world) and
//! `agent-proc bench` (decentralisation latency vs. the bare fan-out cycle).

use std::process::ExitCode;
use std::time::Duration;

use agent_proc::{PolicyBrain, Weights};
use clap::{Args, Parser, Subcommand};
use swarm::sensing::WorldSnapshot;
use swarm::toy::{ToyBrain, ToyWorld};
use swarm::{run_agent, run_world_server, AgentConfig, Ipc, WorldConfig, WorldSim};

/// One agent of an InforMARL swarm: reads the entities it senses, exchanges
/// GNN messages with the agents it senses, and sends its action to the world server.
#[derive(Parser, Debug)]
#[command(name = "agent-proc", version, args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    cmd: Option<Cmd>,
    #[command(flatten)]
    serve: ServeArgs,
}

#[derive(Args, Debug)]
struct ServeArgs {
    /// Run name shared by the world server and its agents ([A-Za-z0-9_-], up to 32).
    #[arg(long)]
    run: Option<String>,
    /// Agent index i (0-based) this process serves, in every world.
    #[arg(long)]
    agent: Option<usize>,
    /// Policy checkpoint file or trainer run folder (its newest checkpoint) to act
    /// with. Default: `policy::init_params` for --seed, exactly what the trainer
    /// starts from. Newer weights from the trainer replace either between episodes.
    #[arg(long)]
    checkpoint: Option<std::path::PathBuf>,
    /// Run seed: of the sampled actions' draws (the trainer's) and of the fresh initialisation.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Take the most likely action instead of sampling (evaluation).
    #[arg(long)]
    greedy: bool,
    /// With --greedy: pass every action through the contact shield (Target): the most
    /// likely action that what this agent senses, and the actions its sensed
    /// neighbours announce (one more message round per step), predict to cause no
    /// contact, as `trainer eval --shield` in process.
    #[arg(long)]
    shield: bool,
    /// With --shield: its settings as comma-separated name=value pairs over the defaults
    /// (as `trainer eval --shield-settings`), e.g. `goal_zone=0.2,patience=6`.
    #[arg(long = "shield-settings", value_name = "NAME=VALUE,...", requires = "shield")]
    shield_settings: Option<world_server::shield::ShieldConfig>,
    /// Per step, wait at most this many ms for the sensed agents' messages.
    #[arg(long, default_value_t = 100.0)]
    message_deadline_ms: f64,
    /// Wait at most this many seconds for the world server at startup.
    #[arg(long, default_value_t = 30.0)]
    startup_timeout_s: f64,
    /// Serve the toy brain instead of the policy (tests, benchmarks).
    #[arg(long, hide = true)]
    toy: bool,
    /// Message rounds of the toy brain.
    #[arg(long, default_value_t = 2, hide = true)]
    rounds: usize,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// World server over the toy world (for tests and scripts/launch-swarm.sh --toy).
    #[command(hide = true)]
    ToyWorld(ToyWorldArgs),
    /// Latency benchmark: bare fan-out cycle vs. whole step, real processes.
    Bench(BenchArgs),
    /// Remove what a finished or crashed run left in shared memory (refuses while any of its processes lives).
    Cleanup {
        /// Run name.
        #[arg(long)]
        run: String,
    },
}

#[derive(Args, Debug)]
struct ToyWorldArgs {
    /// Run name.
    #[arg(long)]
    run: String,
    /// Agents per world.
    #[arg(long, default_value_t = 3)]
    agents: usize,
    /// Worlds.
    #[arg(long, default_value_t = 1)]
    worlds: usize,
    /// Obstacles per world.
    #[arg(long, default_value_t = 3)]
    obstacles: usize,
    /// Episodes to run.
    #[arg(long, default_value_t = 10)]
    episodes: u64,
    /// Steps per episode.
    #[arg(long, default_value_t = 25)]
    steps: usize,
    /// Per step, wait at most this many ms for the live agents' actions.
    #[arg(long, default_value_t = 250.0)]
    step_deadline_ms: f64,
    /// Wait at most this many seconds for all agents to join.
    #[arg(long, default_value_t = 30.0)]
    join_timeout_s: f64,
    /// Sleep this many ms in every physics step (slows the run down for fault tests).
    #[arg(long, default_value_t = 0.0)]
    pace_ms: f64,
    /// Spread positions over scale * [-1, 1]^2.
    #[arg(long, default_value_t = 1.0)]
    scale: f32,
    /// Print the report as one JSON object.
    #[arg(long)]
    json: bool,
}

#[derive(Args, Debug)]
struct BenchArgs {
    /// Agent counts to measure.
    #[arg(long, value_delimiter = ',', default_value = "3,10,32")]
    agents: Vec<usize>,
    /// Steps per measurement.
    #[arg(long, default_value_t = 1000)]
    steps: usize,
    /// Message rounds of the toy brain's whole step.
    #[arg(long, default_value_t = 2)]
    rounds: usize,
    /// Measure the whole step with the real policy brain (2 UniMP layers; the goal
    /// round runs on an episode's first step only) instead of the toy brain.
    #[arg(long)]
    policy: bool,
    /// Keep every N in [-1, 1]^2 (every agent senses most others) instead of
    /// spreading the agents to the density of 3 agents in [-1, 1]^2.
    #[arg(long)]
    dense: bool,
    /// Print one JSON object per N (`agents`, `step_p50_us`, `bare_p50_us`, ...) instead of the table.
    #[arg(long)]
    json: bool,
}

/// The toy world with an optional sleep per step.
struct Paced {
    inner: ToyWorld,
    pace: Duration,
}

impl WorldSim for Paced {
    fn worlds(&self) -> usize {
        self.inner.worlds()
    }
    fn agents(&self) -> usize {
        self.inner.agents()
    }
    fn obstacles(&self) -> usize {
        self.inner.obstacles()
    }
    fn episode_len(&self) -> usize {
        self.inner.episode_len()
    }
    fn reset(&mut self, episode: u64) {
        self.inner.reset(episode)
    }
    fn snapshot(&self, w: usize, out: &mut WorldSnapshot) {
        self.inner.snapshot(w, out)
    }
    fn step(&mut self, actions: &[u32], rewards: &mut [f32]) {
        if !self.pace.is_zero() {
            std::thread::sleep(self.pace);
        }
        self.inner.step(actions, rewards)
    }
    fn episode_metrics(&self) -> shm_types::payload::EpisodeMetrics {
        self.inner.episode_metrics()
    }
}

fn fail(msg: impl std::fmt::Display) -> ExitCode {
    eprintln!("agent-proc: {msg}");
    ExitCode::from(2)
}

fn secs(field: &str, s: f64) -> Result<Duration, String> {
    swarm::runtime::duration_ms(field, s * 1000.0)
}

fn serve(a: ServeArgs) -> ExitCode {
    let (Some(run), Some(agent)) = (a.run, a.agent) else {
        return fail("--run and --agent are required (see --help)");
    };
    let mut cfg = AgentConfig::new(&run, agent);
    match (
        swarm::runtime::duration_ms("--message-deadline-ms", a.message_deadline_ms),
        secs("--startup-timeout-s", a.startup_timeout_s),
    ) {
        (Ok(m), Ok(s)) => {
            cfg.message_deadline = m;
            cfg.startup_timeout = s;
        }
        (Err(e), _) | (_, Err(e)) => return fail(e),
    }
    let report = if a.toy {
        run_agent(&Ipc::new(), &cfg, &mut ToyBrain::new(a.rounds))
    } else {
        let weights = match a.checkpoint {
            Some(c) => Weights::Checkpoint(c),
            None => Weights::Fresh,
        };
        let mut brain = match PolicyBrain::new(&weights, a.seed, a.greedy) {
            Ok(b) => b,
            Err(e) => return fail(format!("--checkpoint: {e}")),
        };
        if a.shield {
            let settings = a.shield_settings.unwrap_or_default();
            brain = match brain.with_shield(settings) {
                Ok(b) => b,
                Err(e) => return fail(format!("--shield: {e}")),
            };
            // The settings in effect, in the form --shield-settings reads (launch-swarm reports them).
            eprintln!("agent-proc {agent}: contact shield {settings}");
        }
        run_agent(&Ipc::new(), &cfg, &mut brain)
    };
    match report {
        Ok(r) => {
            eprintln!(
                "agent-proc {agent}: {:?} after {} steps ({} missing neighbour messages, {} waits for messages in {} rounds, {} lost wake-ups, goal round on {} steps, weights v{}, farthest sensed {} )",
                r.exit.unwrap_or(swarm::AgentExit::Shutdown),
                r.steps,
                r.missing_messages,
                r.message_waits,
                r.rounds_waited,
                r.lost_wakeups,
                r.beacon_rounds,
                r.weights_version,
                r.max_sensed_distance
            );
            ExitCode::SUCCESS
        }
        Err(e) => fail(e),
    }
}

fn toy_world(a: ToyWorldArgs) -> ExitCode {
    let mut cfg = WorldConfig::new(&a.run, a.episodes);
    match (
        swarm::runtime::duration_ms("--step-deadline-ms", a.step_deadline_ms),
        secs("--join-timeout-s", a.join_timeout_s),
    ) {
        (Ok(d), Ok(j)) => {
            cfg.step_deadline = d;
            cfg.join_timeout = j;
        }
        (Err(e), _) | (_, Err(e)) => return fail(e),
    }
    if !a.pace_ms.is_finite() || a.pace_ms < 0.0 {
        return fail(format!("--pace-ms: must be >= 0, got {}", a.pace_ms));
    }
    let mut sim = Paced {
        inner: ToyWorld::new(a.worlds, a.agents, a.obstacles, a.steps, 1).with_scale(a.scale),
        pace: Duration::from_secs_f64(a.pace_ms / 1000.0),
    };
    match run_world_server(&Ipc::new(), &cfg, &mut sim) {
        Ok(r) => {
            if a.json {
                println!("{}", r.to_json());
            } else {
                print!("{}", r.to_text());
            }
            ExitCode::SUCCESS
        }
        Err(e) => fail(e),
    }
}

fn bench(a: BenchArgs) -> ExitCode {
    if let Some(&n) = a.agents.iter().find(|&&n| n == 0 || n > shm_types::payload::MAX_SWARM_AGENTS) {
        return fail(format!("--agents: {n} is outside 1..={}", shm_types::payload::MAX_SWARM_AGENTS));
    }
    if a.steps == 0 {
        return fail("--steps: must be at least 1");
    }
    let exe = match std::env::current_exe() {
        Ok(e) => e,
        Err(e) => return fail(format!("locating agent-proc itself: {e}")),
    };
    let brain = if a.policy { swarm::bench::BenchBrain::Policy } else { swarm::bench::BenchBrain::Toy(a.rounds) };
    let json = a.json;
    let res = swarm::bench::run_bench(&exe, &a.agents, a.steps, brain, a.dense, |row| {
        if json {
            println!("{}", row.to_json());
        }
    });
    match res {
        Ok(rows) => {
            if !json {
                print!("{}", swarm::bench::format_rows(&rows));
            }
            ExitCode::SUCCESS
        }
        Err(e) => fail(e),
    }
}

fn main() -> ExitCode {
    // Subnormal floats flushed to zero on every thread of the process (policy::fpmode).
    policy::fpmode::enable_for_this_thread();
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let code = if e.use_stderr() { 2 } else { 0 };
            let _ = e.print();
            return ExitCode::from(code);
        }
    };
    match cli.cmd {
        None => serve(cli.serve),
        Some(Cmd::ToyWorld(a)) => toy_world(a),
        Some(Cmd::Bench(a)) => bench(a),
        Some(Cmd::Cleanup { run }) => {
            match swarm::Run::new(&run).and_then(|r| r.cleanup::<iceoryx2::prelude::ipc::Service>()) {
                Ok(n) => {
                    eprintln!("agent-proc: run {run:?} cleaned ({n} dead nodes)");
                    ExitCode::SUCCESS
                }
                Err(e) => fail(e),
            }
        }
    }
}
