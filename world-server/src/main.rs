//! `world-server`: replay recorded episodes, render episodes as GIFs, and
//! benchmark the worlds. Bad input exits with status 2 and names the field.

use clap::{Parser, Subcommand};
use rand::{Rng, SeedableRng};
use shm_types::GraphBatch;
use std::path::PathBuf;
use std::process::ExitCode;
use world_server::bench::{run_case, BenchCase};
use world_server::render::{write_gif, Frame, RenderOptions};
use world_server::replay::{self, ReplayInput};
use world_server::{ConfigError, EnvConfig, Task, VecEnv};

/// K parallel multi-agent particle worlds (InforMARL's environment).
#[derive(Parser, Debug)]
#[command(name = "world-server", version, about)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

/// Spawn geometry of the bench cases.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
enum Geometry {
    /// The authors' spawn boxes.
    Paper,
    /// Spawn boxes scaled by sqrt(N / 3).
    Scaled,
    /// Both.
    Both,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Replay FILE (an initial Target world plus actions, JSON) and print every
    /// step's positions, velocities, rewards, collision counts and `reached`
    /// flags as JSON on stdout.
    Replay {
        /// Replay input file (`*.input.json`).
        file: PathBuf,
    },
    /// Render one episode with random actions as an animated GIF (a trained
    /// policy's greedy episode: `trainer render --checkpoint RUN`).
    Render {
        /// Output GIF path.
        #[arg(long, default_value = "episode.gif")]
        out: PathBuf,
        /// Environment config file (JSON, every EnvConfig field); overrides
        /// --task, --agents and --obstacles.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Task when no --config is given.
        #[arg(long, default_value = "target")]
        task: Task,
        /// Agents when no --config is given.
        #[arg(long, default_value_t = 3)]
        agents: usize,
        /// Obstacles when no --config is given.
        #[arg(long, default_value_t = 3)]
        obstacles: usize,
        /// Run seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Image size in pixels.
        #[arg(long, default_value_t = 480)]
        size: u16,
        /// Do not draw graph edges.
        #[arg(long)]
        no_edges: bool,
        /// Do not draw sensing circles.
        #[arg(long)]
        no_sensing: bool,
    },
    /// Measure env-steps/s (stepping plus graph building, one thread) for
    /// Target with N = 3, 10, 100 agents (obstacles = N) and K = 1, 128 worlds.
    Bench {
        /// Print one JSON object per line per case.
        #[arg(long)]
        json: bool,
        /// Seconds per timed trial.
        #[arg(long, default_value_t = 0.5)]
        seconds: f64,
        /// Timed trials per case (the median is reported).
        #[arg(long, default_value_t = 5)]
        trials: usize,
        /// Agent counts to run.
        #[arg(long, value_delimiter = ',', default_values_t = [3usize, 10, 100])]
        agents: Vec<usize>,
        /// World counts to run.
        #[arg(long, value_delimiter = ',', default_values_t = [1usize, 128])]
        worlds: Vec<usize>,
        /// Spawn geometry: `paper` (spawn boxes as the authors'), `scaled`
        /// (boxes scaled by sqrt(N / 3): the N = 3 density at every N, so sensed
        /// pairs per agent stay flat), or `both`.
        #[arg(long, value_enum, default_value_t = Geometry::Both)]
        geometry: Geometry,
    },
    /// Check an environment config file and print it normalised.
    CheckConfig {
        /// Config file (JSON).
        file: PathBuf,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli.cmd) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("world-server: error: {e}");
            ExitCode::from(2)
        }
    }
}

fn run(cmd: Cmd) -> Result<(), ConfigError> {
    match cmd {
        Cmd::Replay { file } => {
            let input = ReplayInput::load(&file)?;
            let out = replay::run(&input)?;
            println!("{}", serde_json::to_string_pretty(&out).expect("serialising plain data"));
        }
        Cmd::CheckConfig { file } => {
            let cfg = EnvConfig::load(&file)?;
            println!("{}", serde_json::to_string_pretty(&cfg).expect("serialising plain data"));
        }
        Cmd::Render { out, config, task, agents, obstacles, seed, size, no_edges, no_sensing } => {
            let cfg = match config {
                Some(p) => EnvConfig::load(&p)?,
                None => EnvConfig::new(task, agents, obstacles),
            };
            let mut env = VecEnv::new(&cfg, seed, 0, 1)?;
            let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed ^ 0x5eed);
            let (mut graph, mut frames) = (GraphBatch::default(), Vec::new());
            let mut rewards = vec![0.0; env.agents()];
            let mut actions = vec![0u8; env.agents()];
            for _ in 0..cfg.episode_len {
                env.build_graph(&mut graph);
                frames.push(Frame::capture(&env, 0, Some(&graph)));
                actions.iter_mut().for_each(|a| *a = rng.random_range(0..5));
                env.step(&actions, &mut rewards);
            }
            env.build_graph(&mut graph);
            frames.push(Frame::capture(&env, 0, Some(&graph)));
            let opts = RenderOptions { size, show_edges: !no_edges, show_sensing: !no_sensing, ..Default::default() };
            write_gif(&out, &frames, &opts)
                .map_err(|e| ConfigError::new("out", format!("cannot write {}: {e}", out.display())))?;
            let m = env.episode_metrics(0);
            eprintln!(
                "wrote {} ({} frames); reward {:.2}, T {:.2}, #col {}, success {}",
                out.display(),
                frames.len(),
                m.reward,
                m.t,
                m.col,
                m.success
            );
        }
        Cmd::Bench { json, seconds, trials, agents, worlds, geometry } => {
            if !(seconds.is_finite() && seconds > 0.0) {
                return Err(ConfigError::new("seconds", "must be a positive finite number"));
            }
            for &n in &agents {
                if n == 0 {
                    return Err(ConfigError::new("agents", "must be at least 1"));
                }
                let scaled = (n as f32 / 3.0).sqrt();
                let scales: Vec<f32> = match geometry {
                    Geometry::Paper => vec![1.0],
                    Geometry::Scaled => vec![scaled],
                    Geometry::Both if n == 3 => vec![1.0],
                    Geometry::Both => vec![1.0, scaled],
                };
                for &scale in &scales {
                    for &k in &worlds {
                        if k == 0 {
                            return Err(ConfigError::new("worlds", "must be at least 1"));
                        }
                        let case =
                            BenchCase { task: Task::Target, agents: n, obstacles: n, worlds: k, spawn_scale: scale };
                        let r = run_case(&case, seconds, trials);
                        if json {
                            println!("{}", serde_json::to_string(&r).expect("serialising plain data"));
                        } else {
                            println!(
                                "target N={:>3} M={:>3} K={:>3} scale={:.2}: {:>12.0} env-steps/s  {:>7.1} ns/agent-step  {:>6.1} edges/agent  step/graph/reset {:?}",
                                r.agents,
                                r.obstacles,
                                r.worlds,
                                r.spawn_scale,
                                r.env_steps_per_s,
                                r.ns_per_agent_step,
                                r.edges_per_agent,
                                r.split_step_graph_reset
                            );
                        }
                    }
                }
            }
        }
    }
    Ok(())
}
