//! A training run end to end, for any [`Algorithm`]: set up or resume, then
//! per iteration collect and learn (the algorithm) -> log -> checkpoint ->
//! evaluate -> stop?, then the final evaluation.
//!
//! Everything of a run lives in its folder: `spec.json` (what was asked),
//! `metrics.jsonl` (one line per iteration, fixed names), `checkpoints/`
//! (`iter-NNNNNN.safetensors`, written atomically), `eval.json` (final table).

use crate::algo::{AlgoStats, Algorithm, AlgorithmKind};
use crate::config::TrainConfig;
use crate::model::ObsSource;
use policy::ModelConfig;
use serde::{Deserialize, Serialize};
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;
use world_server::EnvConfig;
use world_server::MetricsSummary;

/// What a run is: the world, the algorithm, the network.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct RunSpec {
    /// The worlds trained in.
    pub env: EnvConfig,
    /// The training algorithm (spec.json files from before this field read as MAPPO).
    #[serde(default)]
    pub algorithm: AlgorithmKind,
    /// The network.
    pub model: ModelConfig,
    /// Where the actor's observations come from.
    pub source: ObsSource,
    /// MAPPO settings (the off-policy runs use its seed, worlds, budget, evaluation
    /// and checkpoint fields).
    pub train: TrainConfig,
    /// Settings of the off-policy baselines (None: MAPPO, or an off-policy run with the
    /// authors' defaults of its algorithm).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub offpolicy: Option<crate::offpolicy::OffPolicyConfig>,
}

/// One line of `metrics.jsonl`.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct MetricsLine {
    /// Iterations done (rollout + update).
    pub iteration: u64,
    /// Environment steps (world steps) done.
    pub env_steps: u64,
    /// Agents per world in this iteration's rollout.
    #[serde(default)]
    pub agents: usize,
    /// Wall-clock seconds of the run so far, across resumes (a resumed run goes on from the
    /// last line it kept; time between the kill and the resume is not counted).
    pub time_s: f64,
    /// Environment steps per second of this iteration.
    pub env_steps_per_s: f64,
    /// Seconds spent collecting this iteration's rollout.
    pub rollout_s: f64,
    /// Seconds spent in this iteration's update.
    pub update_s: f64,
    /// Mean team return of the rollout's episodes (sampled actions).
    pub train_reward: f32,
    /// Percent of the rollout's episodes in which every agent reached its goal.
    pub train_success: f32,
    /// Mean collisions of the rollout's episodes.
    pub train_col: f32,
    /// The algorithm's own statistics (MAPPO: losses, entropy, KL, clip fraction, gradient norms).
    #[serde(flatten)]
    pub stats: AlgoStats,
    /// Greedy evaluation, when one ran at this iteration.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub eval: Option<MetricsSummary>,
}

/// Why a run stopped early.
#[derive(Debug)]
pub enum TrainError {
    /// The request cannot run (bad config, mismatched checkpoint): exit 2.
    Invalid(String),
    /// Reading or writing the run folder failed.
    Io(String),
    /// A non-finite number appeared; names the term.
    Numeric(String),
}

impl std::fmt::Display for TrainError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            TrainError::Invalid(m) | TrainError::Io(m) | TrainError::Numeric(m) => f.write_str(m),
        }
    }
}

/// The outcome of a completed run.
pub struct TrainOutcome {
    /// The trained algorithm (its policy: [`Algorithm::evaluate`], [`Algorithm::model`]).
    pub algorithm: Box<dyn Algorithm>,
    /// Iterations done.
    pub iterations: u64,
    /// Iterations done by this invocation (the rest were done before a resume).
    pub iterations_here: u64,
    /// Environment steps done.
    pub env_steps: u64,
    /// Wall-clock seconds of this invocation.
    pub seconds: f64,
    /// Wall-clock seconds of the whole run, across resumes (the `time_s` of its last line).
    pub run_seconds: f64,
    /// Whether the run is over: its budget spent or its `stop_at_success` goal met (not
    /// stopped by `max_iterations`).
    pub finished: bool,
}

fn io(e: impl std::fmt::Display, what: &Path) -> TrainError {
    TrainError::Io(format!("{}: {e}", what.display()))
}

/// Options of one invocation that do not change what is computed (`Default`:
/// no folder, fresh start, no progress output, in-process, to the budget).
#[derive(Default)]
pub struct RunOptions {
    /// Run folder.
    pub out: PathBuf,
    /// Continue from the latest checkpoint in `out`.
    pub resume: bool,
    /// Show progress: a bar on a terminal, else a line every 10 iterations and at each
    /// evaluation (false: nothing).
    pub progress: bool,
    /// Stop after this many iterations of this invocation (tests; None: run to the budget).
    pub max_iterations: Option<u64>,
    /// Where rollouts come from.
    pub collector: CollectorKind,
    /// Start a new run from the actor and critic weights of this checkpoint (a
    /// file or a run folder) instead of a fresh initialisation; the optimiser
    /// state, value normaliser and iteration count start fresh. Not with `resume`.
    pub init_from: Option<PathBuf>,
}

/// Where rollouts come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum CollectorKind {
    /// In-process worlds and batched network on both cores.
    #[default]
    InProcess,
    /// A world-server process and one agent-proc per agent over iceoryx2 (Target only).
    Swarm,
}

/// Trains `spec` into `opts.out`.
pub fn train(spec: &RunSpec, opts: &RunOptions) -> Result<TrainOutcome, TrainError> {
    // Subnormals flushed on this thread for the run (restored on return); the
    // compute threads set it themselves (policy::fpmode).
    let _flush = policy::fpmode::FlushGuard::new();
    spec.env.validate().map_err(|e| TrainError::Invalid(format!("environment config: {e}")))?;
    spec.train.validate().map_err(|e| TrainError::Invalid(format!("training config: {e}")))?;
    if spec.train.rollout_len % spec.env.episode_len != 0 {
        return Err(TrainError::Invalid(format!(
            "training config: rollout_len = {} must be a multiple of the episode length {}",
            spec.train.rollout_len, spec.env.episode_len
        )));
    }
    let cfg = &spec.train;
    let out = &opts.out;
    std::fs::create_dir_all(out.join("checkpoints")).map_err(|e| io(e, out))?;
    let spec_path = out.join("spec.json");
    if opts.resume {
        let saved: RunSpec = serde_json::from_str(&std::fs::read_to_string(&spec_path).map_err(|e| io(e, &spec_path))?)
            .map_err(|e| TrainError::Invalid(format!("{}: {e}", spec_path.display())))?;
        if saved.env != spec.env
            || saved.algorithm != spec.algorithm
            || saved.model != spec.model
            || saved.source != spec.source
            || saved.offpolicy != spec.offpolicy
            || !same_algorithm(&saved.train, cfg)
        {
            return Err(TrainError::Invalid(format!(
                "--resume: the run in {} was started with other settings; pass the same ones (see spec.json) or use a new --out",
                out.display()
            )));
        }
    }

    // Set up: fresh, resumed from the latest checkpoint, or from another run's weights.
    let (mut algo, mut iteration) = crate::algo::start(spec, opts)?;
    write_atomic(&spec_path, serde_json::to_string_pretty(spec).unwrap().as_bytes())?;
    let metrics_path = out.join("metrics.jsonl");
    // The run's clock goes on from the last kept line, so that `time_s` counts the whole
    // run's training time across resumes.
    let time_before = truncate_metrics(&metrics_path, iteration)?;
    let mut metrics =
        std::fs::OpenOptions::new().create(true).append(true).open(&metrics_path).map_err(|e| io(e, &metrics_path))?;

    let per_iter = algo.env_steps_per_iteration();
    let total_iters = cfg.env_steps / per_iter;
    let start = Instant::now();
    let start_iter = iteration;
    let bar = progress_bar(opts.progress, total_iters, iteration);
    let eval_env = spec.env.with_paper_reward();
    let mut finished = true;
    while iteration < total_iters {
        if let Some(max) = opts.max_iterations {
            if iteration - start_iter >= max {
                finished = false;
                break;
            }
        }
        let rep = algo.iterate(iteration)?;
        iteration += 1;
        let train = MetricsSummary::from_episodes(&rep.episodes);
        let mut line = MetricsLine {
            iteration,
            env_steps: iteration * per_iter,
            agents: rep.agents,
            time_s: time_before + start.elapsed().as_secs_f64(),
            env_steps_per_s: rep.env_steps as f64 / (rep.rollout_s + rep.update_s),
            rollout_s: rep.rollout_s,
            update_s: rep.update_s,
            train_reward: train.reward,
            train_success: train.s,
            train_col: train.col,
            stats: rep.stats,
            eval: None,
        };
        if cfg.eval_every > 0 && iteration % cfg.eval_every as u64 == 0 {
            line.eval =
                Some(algo.evaluate(&eval_env, cfg.eval_episodes, cfg.seed, cfg.threads).map_err(TrainError::Invalid)?);
        }
        writeln!(metrics, "{}", serde_json::to_string(&line).unwrap()).map_err(|e| io(e, &metrics_path))?;
        if iteration % cfg.checkpoint_every as u64 == 0 || iteration == total_iters {
            metrics.flush().map_err(|e| io(e, &metrics_path))?;
            algo.save(out, iteration, iteration * per_iter)?;
        }
        if opts.progress {
            report_progress(&bar, &line, total_iters, start.elapsed().as_secs_f64(), iteration - start_iter);
        }
        if let (Some(goal), Some(e)) = (cfg.stop_at_success, line.eval) {
            if e.s >= goal {
                if iteration % cfg.checkpoint_every as u64 != 0 {
                    algo.save(out, iteration, iteration * per_iter)?;
                }
                if let Some(b) = &bar {
                    b.println(format!(
                        "greedy evaluation reached S = {:.0}% >= {goal}% at iteration {iteration}: stopping",
                        e.s
                    ));
                } else {
                    eprintln!(
                        "greedy evaluation reached S = {:.0}% >= {goal}% at iteration {iteration}: stopping",
                        e.s
                    );
                }
                break;
            }
        }
    }
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    algo.finish();
    let seconds = start.elapsed().as_secs_f64();
    Ok(TrainOutcome {
        algorithm: algo,
        iterations: iteration,
        iterations_here: iteration - start_iter,
        env_steps: iteration * per_iter,
        seconds,
        run_seconds: time_before + seconds,
        finished,
    })
}

/// Whether two training configs compute the same run (bookkeeping fields may differ).
fn same_algorithm(a: &TrainConfig, b: &TrainConfig) -> bool {
    let strip = |c: &TrainConfig| TrainConfig {
        env_steps: 0,
        threads: 0,
        checkpoint_every: 0,
        eval_every: 0,
        eval_episodes: 0,
        stop_at_success: None,
        ..c.clone()
    };
    strip(a) == strip(b)
}

/// Drops metrics lines past `iteration` (work lost since the last checkpoint of a killed run);
/// returns the largest `time_s` of the lines kept (0 for none).
fn truncate_metrics(path: &Path, iteration: u64) -> Result<f64, TrainError> {
    let Ok(text) = std::fs::read_to_string(path) else { return Ok(0.0) };
    let mut time_s = 0.0f64;
    let kept: Vec<&str> = text
        .lines()
        .filter(|l| match serde_json::from_str::<MetricsLine>(l) {
            Ok(m) if m.iteration <= iteration => {
                time_s = time_s.max(m.time_s);
                true
            }
            _ => false,
        })
        .collect();
    let mut s = kept.join("\n");
    if !s.is_empty() {
        s.push('\n');
    }
    write_atomic(path, s.as_bytes())?;
    Ok(time_s)
}

/// Whether run folder `dir` holds any checkpoint file (a run to resume, or not to overwrite).
pub fn has_checkpoints(dir: &Path) -> bool {
    dir.join("checkpoints").read_dir().map(|mut d| d.next().is_some()).unwrap_or(false)
}

/// Writes `bytes` to `path` through a temporary file and a rename, so a kill leaves the old or the new file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), TrainError> {
    let tmp = path.with_extension("tmp");
    let mut f = std::fs::File::create(&tmp).map_err(|e| io(e, &tmp))?;
    f.write_all(bytes).map_err(|e| io(e, &tmp))?;
    f.sync_all().map_err(|e| io(e, &tmp))?;
    std::fs::rename(&tmp, path).map_err(|e| io(e, path))
}

fn progress_bar(enabled: bool, total: u64, pos: u64) -> Option<indicatif::ProgressBar> {
    if !enabled || !std::io::stderr().is_terminal() {
        return None;
    }
    let b = indicatif::ProgressBar::new(total);
    b.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} it {pos}/{len} | {msg} | left {eta}")
            .expect("static template")
            .progress_chars("=> "),
    );
    b.set_position(pos);
    Some(b)
}

fn report_progress(bar: &Option<indicatif::ProgressBar>, l: &MetricsLine, total: u64, elapsed: f64, done_here: u64) {
    let msg = format!(
        "steps {} | {:.0} steps/s | reward {:.1} | S {:.0}%{}",
        l.env_steps,
        l.env_steps_per_s,
        l.train_reward,
        l.train_success,
        l.eval.map(|e| format!(" | eval S {:.0}%", e.s)).unwrap_or_default()
    );
    match bar {
        Some(b) => {
            b.set_position(l.iteration);
            b.set_message(msg);
        }
        None => {
            if l.iteration % 10 == 0 || l.iteration == total || l.eval.is_some() {
                let left = elapsed / done_here.max(1) as f64 * (total - l.iteration) as f64;
                eprintln!("it {}/{} | {msg} | left {:.0}s", l.iteration, total, left);
            }
        }
    }
}
