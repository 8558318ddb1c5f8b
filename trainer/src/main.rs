//! `trainer`: train InforMARL with MAPPO, evaluate, plot, benchmark.

use clap::builder::TypedValueParser;
use clap::{Args, Parser, Subcommand, ValueEnum};
use std::path::PathBuf;
use std::process::ExitCode;
use trainer::algo::AlgorithmKind;
use trainer::config::{Preset, TrainConfig};
use trainer::eval::evaluate_shielded;
use trainer::gae::TimeLimit;
use trainer::model::ObsSource;
use trainer::recipe::{self, Method};
use trainer::run::{CollectorKind, RunOptions, TrainError};
use trainer::stages::{train_staged, Refine};
use world_server::shield::ShieldConfig;
use world_server::MetricsSummary;
use world_server::{EnvConfig, MarginShape, ObsMode, Task};

#[derive(Parser)]
#[command(
    name = "trainer",
    version,
    about = "Train, evaluate and benchmark InforMARL (MAPPO over a shared GNN policy)"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Train a policy in-process over K worlds, then print the evaluation table.
    Train(TrainArgs),
    /// Evaluate a checkpoint with greedy actions: reward, T, #col, S% (the paper's table).
    Eval(EvalArgs),
    /// Render one greedy episode of a checkpoint as an animated GIF (circles: sensing
    /// radius, lines: graph edges); `world-server render` draws random actions.
    Render(RenderArgs),
    /// Plot learning curves (reward and success vs env-steps) of one or more runs as a PNG.
    Plot(PlotArgs),
    /// Run one of the paper's experiments (trains its jobs, evaluates, writes RESULTS.md and plots; resumable).
    Experiment(ExperimentArgs),
    /// What changes inside a policy and in its episodes as the agent count grows:
    /// degrees, GNN activations, where failures and collisions happen, greedy vs sampled.
    Diagnose(DiagnoseArgs),
    /// Benchmarks that print their figures.
    Bench {
        #[command(subcommand)]
        what: BenchCmd,
    },
}

#[derive(Subcommand)]
enum BenchCmd {
    /// Forward+backward samples/s and GFLOP/s of the network on a real minibatch, next to faer's matmul.
    Network {
        /// Print one JSON object instead of a table.
        #[arg(long)]
        json: bool,
        /// Sequences per forward+backward pass (default: the update's gradient pieces,
        /// `ppo::PIECE_CHUNKS`; 0: the whole 320-sequence minibatch in one pass)
        #[arg(long, default_value_t = trainer::ppo::PIECE_CHUNKS)]
        piece_chunks: usize,
    },
    /// Training env-steps/s at the authors' settings, split into rollout and update time.
    Train {
        /// Agents (obstacles = agents).
        #[arg(long, default_value_t = 3)]
        agents: usize,
        /// Iterations to time after one warm-up.
        #[arg(long, default_value_t = 3)]
        iterations: usize,
        /// Worker threads.
        #[arg(long, default_value_t = 2)]
        threads: usize,
        /// Settings preset.
        #[arg(long, value_enum, default_value_t = Preset::Paper)]
        preset: Preset,
        /// Where rollouts come from.
        #[arg(long, value_enum, default_value_t = CollectorKind::InProcess)]
        collector: CollectorKind,
        /// Trained weights to measure beside fresh ones (a run folder or checkpoint
        /// file; default: the trained N=3 Target policy built into the binary).
        #[arg(long)]
        init_from: Option<PathBuf>,
        /// Print one JSON object instead of a table.
        #[arg(long)]
        json: bool,
    },
}

/// Network family.
#[derive(Clone, Copy, ValueEnum, PartialEq)]
enum ModelArg {
    /// The paper's method: GNN over the agent-entity graph.
    Informarl,
    /// RMAPPO baseline: MLP/GRU over a flat observation (see --obs-mode).
    Rmappo,
    /// MADDPG baseline (MLP, off-policy, Gumbel-softmax actors; see --obs-mode).
    Maddpg,
    /// MATD3 baseline (MADDPG with twin Q heads, delayed actor, target smoothing).
    Matd3,
    /// QMIX baseline (MLP agent Q networks, hypernetwork mixer).
    Qmix,
    /// VDN baseline (MLP agent Q networks, summed).
    Vdn,
    /// Recurrent MADDPG baseline (GRU actors and critics over whole episodes; one network per agent by default).
    Rmaddpg,
    /// Recurrent MATD3 baseline (GRU actors and critics over whole episodes).
    Rmatd3,
    /// Recurrent QMIX baseline (GRU agent Q networks over whole episodes, hypernetwork mixer).
    Rqmix,
    /// Recurrent VDN baseline (GRU agent Q networks over whole episodes, summed).
    Rvdn,
}

impl ModelArg {
    /// The off-policy algorithm this names, if any.
    fn off_policy(self) -> Option<AlgorithmKind> {
        Some(match self {
            ModelArg::Informarl | ModelArg::Rmappo => return None,
            ModelArg::Maddpg => AlgorithmKind::Maddpg,
            ModelArg::Matd3 => AlgorithmKind::Matd3,
            ModelArg::Qmix => AlgorithmKind::Qmix,
            ModelArg::Vdn => AlgorithmKind::Vdn,
            ModelArg::Rmaddpg => AlgorithmKind::Rmaddpg,
            ModelArg::Rmatd3 => AlgorithmKind::Rmatd3,
            ModelArg::Rqmix => AlgorithmKind::Rqmix,
            ModelArg::Rvdn => AlgorithmKind::Rvdn,
        })
    }
}

/// Layer-0 aggregation (policy::Layer0Agg).
#[derive(Clone, Copy, ValueEnum)]
enum Layer0Arg {
    Sum,
    Mean,
    Sqrt,
    Attention,
}

impl Layer0Arg {
    fn agg(self) -> policy::Layer0Agg {
        match self {
            Layer0Arg::Sum => policy::Layer0Agg::Sum,
            Layer0Arg::Mean => policy::Layer0Agg::Mean,
            Layer0Arg::Sqrt => policy::Layer0Agg::SqrtScaled,
            Layer0Arg::Attention => policy::Layer0Agg::Attention,
        }
    }
}

/// Flat observation mode of the RMAPPO baseline.
#[derive(Clone, Copy, ValueEnum)]
enum ObsModeArg {
    Local,
    Global,
    /// Global without the other agents' goals (the authors' navigation observation).
    GlobalNoGoals,
    Nbd,
}

#[derive(Args)]
struct WorldArgs {
    /// Task: target, coverage, formation or line.
    #[arg(long, default_value = "target")]
    task: String,
    /// Agents per world.
    #[arg(long, default_value_t = 3)]
    agents: usize,
    /// Obstacles per world: a count `M`, or an inclusive range `A..B` drawn per episode
    /// (default: the preset's; paper and fast: 3, as the authors).
    #[arg(long)]
    obstacles: Option<String>,
    /// Sensing radius rho.
    #[arg(long)]
    sensing_radius: Option<f32>,
    /// `--obs-mode nbd` only: the distance within which other entities enter the observation (default 1).
    #[arg(long)]
    nbd_dist: Option<f32>,
    /// `--obs-mode nbd` only: the most entities in the observation, nearest first, zero padded (default 3).
    #[arg(long)]
    max_nbd_entities: Option<usize>,
    /// Scale of the spawn boxes (1: the paper's at every agent count; sqrt(N/3): the N = 3 density).
    #[arg(long)]
    spawn_scale: Option<f32>,
    /// Training worlds of several densities: world w spawns at the w-th scale of this
    /// comma-separated list, in turn (e.g. `1,1,0.6`); evaluations use --spawn-scale alone.
    #[arg(long, value_delimiter = ',')]
    spawn_scale_mix: Option<Vec<f32>>,
    /// Training reward per agent-agent overlap and for touching an obstacle (paper 5);
    /// evaluations always report the paper's reward.
    #[arg(long)]
    collision_penalty: Option<f32>,
    /// Training reward for touching an obstacle, where it should differ from
    /// --collision-penalty (default: the same); evaluations report the paper's reward.
    #[arg(long)]
    obstacle_penalty: Option<f32>,
    /// Training shaping: the collision penalty also applies within this distance beyond
    /// contact (near misses; 0..0.04, default 0); #col and evaluations count contacts only.
    #[arg(long)]
    collision_margin: Option<f32>,
    /// How the penalty falls off across the collision margin: `step` (the whole penalty
    /// inside it) or `linear` (the whole penalty at contact, falling to 0 at its edge).
    #[arg(long, value_parser = clap::builder::PossibleValuesParser::new(MarginShape::ALL.map(MarginShape::name))
        .map(|s| MarginShape::ALL.into_iter().find(|m| m.name() == s).expect("clap accepts only these names")))]
    margin_shape: Option<MarginShape>,
    /// Training shaping: an agent within 0.05 of its goal pays the obstacle penalty for
    /// contact only, not for a near miss inside the margin (agent-agent near misses still count).
    #[arg(long)]
    margin_waived_at_goal: bool,
    /// Training shaping: an agent closer than D to its goal pays the agent-agent penalty for
    /// contact only, not for a near miss inside the margin (its final approach beside a
    /// parked neighbour; 0: off, at most 0.5).
    #[arg(long, value_name = "D")]
    agent_margin_waiver: Option<f32>,
    /// Training shaping: each agent's collision penalties go to that agent alone, not into
    /// the shared team reward (MAPPO adds the agent's own advantage over them to the team's).
    #[arg(long)]
    penalties_own: bool,
}

#[derive(Args)]
struct TrainArgs {
    #[command(flatten)]
    world: WorldArgs,
    /// Settings preset: the authors' (paper), our faster one (fast), or the transfer recipe
    /// (transfer: 2M env-steps with 3 agents, then a refinement stage of 2.5M with 7 and
    /// shield distillation; see --refine-env-steps, --distill-shield and --agent-margin-waiver).
    #[arg(long, value_enum, default_value_t = Preset::Paper)]
    preset: Preset,
    /// Stop once a periodic greedy evaluation (see --eval-every) reaches this success rate (%).
    /// In a run with a refinement stage it ends the first stage.
    #[arg(long)]
    stop_at_success: Option<f32>,
    /// Env-steps of the refinement stage that follows the first (InforMARL only): the
    /// first stage's weights trained on with --refine-agents agents, a fresh optimiser,
    /// both learning rates decaying to 0 and the near-miss charge against obstacles
    /// waived at the goal. Default: the transfer preset's 2500000; none with the other
    /// presets. 0: no refinement (the transfer preset's first stage alone). The first
    /// stage lands in OUT/stage-1, the refined policy in OUT.
    #[arg(long)]
    refine_env_steps: Option<u64>,
    /// Agents per world in the refinement stage (default 7).
    #[arg(long)]
    refine_agents: Option<usize>,
    /// Environment-step budget (default: the authors' 2e6 for N <= 3, 5e6 above).
    #[arg(long)]
    env_steps: Option<u64>,
    /// Parallel worlds per rollout (default 128; 1 for the recurrent off-policy
    /// variants, as the authors').
    #[arg(long)]
    worlds: Option<usize>,
    /// Seed of the run.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Run folder (default: runs/<task>-n<agents>-s<seed>, numbered if it exists).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Continue the run in --out from its latest checkpoint.
    #[arg(long)]
    resume: bool,
    /// Start from the weights of this checkpoint (file or run folder; same network,
    /// any agent count: e.g. a policy trained with fewer agents), fresh optimiser.
    #[arg(long, conflicts_with = "resume")]
    init_from: Option<PathBuf>,
    /// Network family.
    #[arg(long, value_enum, default_value_t = ModelArg::Informarl)]
    model: ModelArg,
    /// Observation mode of the flat-observation baselines (RMAPPO and the off-policy ones).
    #[arg(long, value_enum, default_value_t = ObsModeArg::Global)]
    obs_mode: ObsModeArg,
    /// Off-policy baselines: one network shared by all agents (true) or one per agent
    /// (false); default the authors' (shared, except RMADDPG's one per agent).
    #[arg(long)]
    share_policy: Option<bool>,
    /// Off-policy baselines: replay capacity in transitions (default the authors': 500k
    /// MADDPG/MATD3, 5000 QMIX/VDN).
    #[arg(long)]
    buffer_size: Option<usize>,
    /// Off-policy baselines: minibatch in transitions (default the authors': 1000
    /// MADDPG/MATD3, 32 QMIX/VDN).
    #[arg(long)]
    batch_size: Option<usize>,
    /// Actor learning rate.
    #[arg(long)]
    lr: Option<f32>,
    /// Critic learning rate.
    #[arg(long)]
    critic_lr: Option<f32>,
    /// Weight of the policy's entropy bonus in the PPO loss (the authors': 0.01).
    #[arg(long)]
    entropy_coef: Option<f32>,
    /// PPO epochs per rollout.
    #[arg(long)]
    ppo_epochs: Option<usize>,
    /// Minibatches per epoch.
    #[arg(long)]
    num_mini_batch: Option<usize>,
    /// Time-limit handling in GAE.
    #[arg(long, value_enum)]
    time_limit: Option<TimeLimit>,
    /// Use the edge feature [p_j - p_i, |p_j - p_i|] instead of the distance alone.
    #[arg(long)]
    rel_pos_edges: bool,
    /// Give goals and obstacles a learned per-type layer-0 state.
    #[arg(long)]
    per_type_state: bool,
    /// UniMP (TransformerConv) layers after layer 0 (default 2, the paper's table; the
    /// authors' code runs 3). The swarm runs one message round per layer.
    #[arg(long)]
    gnn_layers: Option<usize>,
    /// Width of every GNN state (default 16, the paper's).
    #[arg(long)]
    gnn_hidden: Option<usize>,
    /// Agent counts to train with, one per iteration in turn, e.g. `3,5,7,10,15` (default: --agents only).
    #[arg(long, value_delimiter = ',')]
    agent_mix: Option<Vec<usize>>,
    /// Train on the team reward divided by the agent count (one return scale across agent counts).
    #[arg(long)]
    reward_per_agent: bool,
    /// Decay both learning rates linearly to 0 over the budget (the authors'
    /// `use_linear_lr_decay`; off in their runs).
    #[arg(long)]
    lr_decay: bool,
    /// Shield distillation: also train the actor, with cross-entropy of this weight,
    /// toward the contact shield's action wherever an agent within the shield's goal
    /// zone (0.15) of its goal would have its greedy action changed by the shield
    /// (`eval --shield`), so that the policy alone learns to avoid the contacts at goals
    /// that the shield avoids (Target; trainer/SCALING.md, section 7). In a run with a
    /// refinement stage it is the refinement's weight (transfer: 1); otherwise the run's
    /// (default 0, off).
    #[arg(long, value_name = "COEF")]
    distill_shield: Option<f32>,
    /// Layer-0 aggregation over the sensed entities: the paper's sum, the mean, sum / sqrt(count),
    /// or attention pooling
    /// (default: the preset's; paper and fast: sum).
    #[arg(long, value_enum)]
    layer0: Option<Layer0Arg>,
    /// Worker threads.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Iterations between checkpoints.
    #[arg(long)]
    checkpoint_every: Option<usize>,
    /// Iterations between greedy evaluations logged to metrics.jsonl (0: none).
    #[arg(long)]
    eval_every: Option<usize>,
    /// Episodes of the final evaluation.
    #[arg(long, default_value_t = 100)]
    eval_episodes: usize,
    /// Stop after this many iterations of this invocation (the budget still sets the schedule).
    #[arg(long, hide = true)]
    max_iterations: Option<u64>,
    /// No progress output.
    #[arg(long)]
    quiet: bool,
    /// Where rollouts come from: in-process worlds, or the swarm (world-server + one agent-proc per agent).
    #[arg(long, value_enum, default_value_t = CollectorKind::InProcess)]
    collector: CollectorKind,
}

#[derive(Args)]
struct EvalArgs {
    /// A checkpoint file, or a run folder (its latest checkpoint).
    #[arg(long)]
    checkpoint: PathBuf,
    /// Agents per world (default: as trained).
    #[arg(long)]
    agents: Option<usize>,
    /// Obstacles: a count `M` or an inclusive range `A..B` drawn per episode (default: as trained).
    #[arg(long)]
    obstacles: Option<String>,
    /// Scale of the spawn boxes (default: as trained; 1 = the paper's at every agent count).
    #[arg(long)]
    spawn_scale: Option<f32>,
    /// Episodes.
    #[arg(long, default_value_t = 100)]
    episodes: usize,
    /// Seed of the evaluation worlds.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Worker threads.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Print one JSON object {reward, T, col, S} instead of the table (with `"shield": true`
    /// and `"shield_settings"` under --shield).
    #[arg(long)]
    json: bool,
    /// Pass every greedy action through the contact shield (Target only): an agent takes
    /// its most likely action that its sensed surroundings, and its sensed neighbours'
    /// greedy actions, predict to cause no contact, as `agent-proc --shield` does in a
    /// swarm (trainer/SCALING.md, "A contact shield").
    #[arg(long)]
    shield: bool,
    #[command(flatten)]
    shield_settings: ShieldSettingsArg,
}

/// The contact shield's settings, for the commands that take `--shield`.
#[derive(Args)]
struct ShieldSettingsArg {
    /// With --shield: its settings as comma-separated name=value pairs over the defaults
    /// (agent_margin=0, goal_zone=0.15, crowd_radius=0.55, crowd_count=3, patience=4;
    /// world_server::shield), e.g. `goal_zone=0.2,patience=6`.
    #[arg(long = "shield-settings", value_name = "NAME=VALUE,...", requires = "shield")]
    settings: Option<ShieldConfig>,
}

impl ShieldSettingsArg {
    /// The shield to use: `None` without `--shield`, else these settings or the defaults.
    fn shield(&self, on: bool) -> Option<ShieldConfig> {
        on.then(|| self.settings.unwrap_or_default())
    }
}

#[derive(Args)]
struct ExperimentArgs {
    /// compare (Table 1), transfer (Table 2), tasks (Table 3), radius or critic (the appendix's ablations).
    #[arg(value_enum)]
    name: trainer::experiment::Name,
    /// Seeds per job (the paper used 5).
    #[arg(long, default_value_t = 3)]
    seeds: u64,
    /// Output folder (default: experiments/NAME).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Settings of every job (paper, fast, or transfer: the transfer recipe for every n,
    /// without `trainer train`'s refinement stage, which would change the n trained with).
    #[arg(long, value_enum, default_value_t = Preset::Fast)]
    preset: Preset,
    /// Env-step budget of every job (default: the preset's for the job's agent count).
    #[arg(long)]
    env_steps: Option<u64>,
    /// Greedy evaluation episodes per cell and seed.
    #[arg(long, default_value_t = 100)]
    episodes: usize,
    /// Worker threads.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// compare only: the methods to run, comma-separated (default: all of its rows):
    /// informarl, rmappo-global|local|nbd, and maddpg, rmaddpg, matd3, rmatd3, qmix,
    /// rqmix, vdn, rvdn, each with -global, -local or -nbd.
    #[arg(long, value_delimiter = ',')]
    methods: Vec<String>,
    /// compare and transfer only: the training agent counts, comma-separated (default: 3,7,10).
    #[arg(long, value_delimiter = ',')]
    agents: Vec<usize>,
    /// Layer-0 aggregation of every InforMARL job (default: the preset's; `mean` is the
    /// transfer preset's, which keeps a 3-agent policy working with more agents).
    #[arg(long, value_enum)]
    layer0: Option<Layer0Arg>,
    /// Evaluate every cell with the greedy actions through the contact shield (as
    /// `trainer eval --shield`; Target cells of MAPPO jobs; the trained jobs are the same).
    #[arg(long)]
    shield: bool,
    #[command(flatten)]
    shield_settings: ShieldSettingsArg,
    /// Print the jobs and the time estimate only.
    #[arg(long)]
    dry_run: bool,
}

#[derive(Args)]
struct RenderArgs {
    /// A checkpoint file, or a run folder (its latest checkpoint).
    #[arg(long)]
    checkpoint: PathBuf,
    /// Output GIF.
    #[arg(long, default_value = "episode.gif")]
    out: PathBuf,
    /// Agents per world (default: as trained).
    #[arg(long)]
    agents: Option<usize>,
    /// Obstacles: a count `M` or an inclusive range `A..B` drawn per episode (default: as trained).
    #[arg(long)]
    obstacles: Option<String>,
    /// Scale of the spawn boxes (default: as trained).
    #[arg(long)]
    spawn_scale: Option<f32>,
    /// Run seed of the world (world 0, its first episode).
    #[arg(long, default_value_t = 1)]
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
}

#[derive(Args)]
struct DiagnoseArgs {
    /// A checkpoint file, or a run folder (its latest checkpoint).
    #[arg(long)]
    checkpoint: PathBuf,
    /// Agent counts to diagnose, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "3,7,10,15")]
    agents: Vec<usize>,
    /// Obstacles: a count `M` or an inclusive range `A..B` drawn per episode.
    #[arg(long, default_value = "0..10")]
    obstacles: String,
    /// Scale of the spawn boxes (1: the paper's, at every agent count).
    #[arg(long)]
    spawn_scale: Option<f32>,
    /// Episodes per setting.
    #[arg(long, default_value_t = 100)]
    episodes: usize,
    /// Seed of the evaluation worlds.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Worker threads.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Print one JSON array (one object per setting) instead of the table.
    #[arg(long)]
    json: bool,
    /// Greedy episodes through the contact shield (Target; as `trainer eval --shield`).
    #[arg(long)]
    shield: bool,
    #[command(flatten)]
    shield_settings: ShieldSettingsArg,
}

#[derive(Args)]
struct PlotArgs {
    /// Run folders (several: the curves are their mean and spread).
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// Output PNG.
    #[arg(long, default_value = "learning-curves.png")]
    out: PathBuf,
}

/// A user error: printed, exit status 2.
struct Usage(String);

fn parse_obstacles(s: &str) -> Result<(usize, usize), Usage> {
    world_server::parse_obstacles(s).map_err(|e| Usage(format!("--obstacles {s:?}: {e}")))
}

/// Applies the world options of the command line over `env`.
fn apply_world_args(w: &WorldArgs, env: &mut EnvConfig) -> Result<(), Usage> {
    if let Some(s) = &w.obstacles {
        let (a, b) = parse_obstacles(s)?;
        env.obstacles_min = a;
        env.obstacles_max = b;
    }
    if let Some(r) = w.sensing_radius {
        env.sensing_radius = r;
    }
    if let Some(d) = w.nbd_dist {
        env.nbd_dist = d;
    }
    if let Some(k) = w.max_nbd_entities {
        env.max_nbd_entities = k;
    }
    if let Some(v) = w.spawn_scale {
        env.spawn_scale = v;
    }
    if let Some(v) = &w.spawn_scale_mix {
        env.spawn_scale_mix = v.clone();
    }
    if let Some(v) = w.collision_penalty {
        env.collision_penalty = Some(v);
    }
    if let Some(v) = w.obstacle_penalty {
        env.obstacle_penalty = Some(v);
    }
    if let Some(v) = w.collision_margin {
        env.collision_margin = v;
    }
    if let Some(v) = w.margin_shape {
        env.margin_shape = v;
    }
    if w.margin_waived_at_goal {
        env.margin_waived_at_goal = true;
    }
    if let Some(d) = w.agent_margin_waiver {
        env.agent_margin_waiver = d;
    }
    if w.penalties_own {
        env.penalties_own = true;
    }
    env.validate().map_err(|e| Usage(e.to_string()))
}

fn parse_task(s: &str) -> Result<Task, Usage> {
    s.parse().map_err(|e| Usage(format!("--task {s:?}: {e}")))
}

fn default_out(task: &str, agents: usize, seed: u64) -> PathBuf {
    let base = PathBuf::from("runs").join(format!("{task}-n{agents}-s{seed}"));
    if !base.exists() {
        return base;
    }
    (2..).map(|k| PathBuf::from(format!("{}-{k}", base.display()))).find(|p| !p.exists()).unwrap()
}

fn cmd_train(a: TrainArgs) -> Result<(), Usage> {
    let task = parse_task(&a.world.task)?;
    if a.world.agents == 0 {
        return Err(Usage("--agents must be at least 1".into()));
    }
    let mode = match a.obs_mode {
        ObsModeArg::Local => ObsMode::Local,
        ObsModeArg::Global => ObsMode::Global,
        ObsModeArg::GlobalNoGoals => ObsMode::GlobalNoGoals,
        ObsModeArg::Nbd => ObsMode::Neighbourhood,
    };
    let method = match (a.model, a.model.off_policy()) {
        (ModelArg::Informarl, _) => Method::Informarl,
        (_, Some(kind)) => Method::OffPolicy(kind, mode),
        _ => Method::Rmappo(mode),
    };
    // The preset's run, then the command line's overrides.
    let mut spec = recipe::spec(task, a.world.agents, method, a.preset, a.seed).map_err(Usage)?;
    apply_world_args(&a.world, &mut spec.env)?;
    let tc = &mut spec.train;
    // (The recipe's default: 128 worlds; one for the recurrent off-policy models.)
    if let Some(w) = a.worlds {
        tc.worlds = w;
    }
    tc.threads = a.threads;
    tc.eval_episodes = a.eval_episodes;
    tc.stop_at_success = a.stop_at_success;
    if let Some(v) = a.env_steps {
        tc.env_steps = v;
    }
    if let Some(v) = a.lr {
        tc.lr_actor = v;
    }
    if let Some(v) = a.critic_lr {
        tc.lr_critic = v;
    }
    if let Some(v) = a.entropy_coef {
        tc.entropy_coef = v;
    }
    if let Some(v) = a.ppo_epochs {
        tc.ppo_epochs = v;
    }
    if let Some(v) = a.num_mini_batch {
        tc.num_mini_batch = v;
    }
    if let Some(v) = a.time_limit {
        tc.time_limit = v;
    }
    if let Some(v) = a.checkpoint_every {
        tc.checkpoint_every = v;
    }
    if let Some(v) = a.eval_every {
        tc.eval_every = v;
    }
    if let Some(v) = &a.agent_mix {
        tc.agent_mix = v.clone();
    }
    if a.reward_per_agent {
        tc.reward_per_agent = true;
    }
    if a.lr_decay {
        tc.lr_decay = true;
    }
    if let Some(v) = a.distill_shield {
        tc.distill_shield = v;
    }
    if a.model.off_policy().is_some() {
        // MAPPO's minibatch split does not apply; one "minibatch" passes its check for any --worlds.
        tc.num_mini_batch = 1;
        tc.chunk_len = tc.rollout_len;
    }
    tc.validate().map_err(|e| Usage(e.to_string()))?;
    // The recipe gave the off-policy models their authors' config; the flags edit it.
    if let Some(oc) = spec.offpolicy.as_mut() {
        if let Some(v) = a.share_policy {
            oc.share_policy = v;
        }
        if let Some(v) = a.buffer_size {
            oc.buffer_size = v;
        }
        if let Some(v) = a.batch_size {
            oc.batch_size = v;
        }
        if let Some(v) = a.lr {
            oc.lr = v;
        }
        if a.lr_decay {
            return Err(Usage(
                "--lr-decay decays MAPPO's learning rates; the off-policy baselines keep theirs constant".into(),
            ));
        }
        if a.distill_shield.is_some_and(|c| c > 0.0) {
            return Err(Usage(
                "--distill-shield adds a term to MAPPO's actor loss; the off-policy baselines have none".into(),
            ));
        }
        if spec.env.penalties_own {
            return Err(Usage(
                "--penalties-own credits penalties in MAPPO's advantages; the off-policy baselines learn from the team reward".into(),
            ));
        }
        oc.validate().map_err(Usage)?;
    } else if a.share_policy.is_some() || a.buffer_size.is_some() || a.batch_size.is_some() {
        return Err(Usage("--share-policy, --buffer-size and --batch-size set the off-policy baselines only".into()));
    }
    if (a.world.nbd_dist.is_some() || a.world.max_nbd_entities.is_some())
        && spec.source != ObsSource::Flat(ObsMode::Neighbourhood)
    {
        return Err(Usage(
            "--nbd-dist and --max-nbd-entities shape the neighbourhood observation: pass --obs-mode nbd with a flat model (rmappo or an off-policy one)".into(),
        ));
    }
    if spec.source == ObsSource::Graph {
        let m = &mut spec.model;
        if a.rel_pos_edges {
            m.edge_features = policy::EdgeFeatures::RelPosDistance;
        }
        if a.per_type_state {
            m.entity_state0 = policy::EntityState0::PerType;
        }
        if let Some(l) = a.layer0 {
            m.layer0_agg = l.agg();
        }
        if let Some(l) = a.gnn_layers {
            m.gnn_layers = l;
        }
        if let Some(h) = a.gnn_hidden {
            m.gnn_hidden = h;
        }
    } else if let ObsSource::Flat(mode) = spec.source {
        let gnn_flags = a.rel_pos_edges
            || a.per_type_state
            || a.layer0.is_some()
            || a.gnn_layers.is_some()
            || a.gnn_hidden.is_some();
        if gnn_flags {
            return Err(Usage(
                "--rel-pos-edges, --per-type-state, --layer0, --gnn-layers and --gnn-hidden shape InforMARL's GNN; this model has none".into(),
            ));
        }
        if !spec.train.agent_mix.is_empty() {
            return Err(Usage("--agent-mix trains InforMARL only (an RMAPPO network's input fixes N)".into()));
        }
        // The flat observation's width depends on the world options (obstacle slots).
        let probe = world_server::VecEnv::new(&spec.env, 0, 0, 1).map_err(|e| Usage(e.to_string()))?;
        spec.model = policy::ModelConfig::mlp(probe.obs_dim(mode), spec.env.agents);
    }
    let refine = refinement(&a, &spec)?;
    if refine.is_some() {
        // In a staged run --distill-shield and --agent-margin-waiver are the refinement's;
        // the first stage has neither.
        spec.train.distill_shield = 0.0;
        spec.env.agent_margin_waiver = 0.0;
    }
    let (env, tc, source) = (spec.env.clone(), spec.train.clone(), spec.source);

    let out = match (&a.out, a.resume) {
        (Some(o), _) => o.clone(),
        (None, true) => return Err(Usage("--resume needs --out RUN_FOLDER".into())),
        (None, false) => default_out(&a.world.task, env.agents, a.seed),
    };
    eprintln!(
        "training {} on {} with {} agents, obstacles {}..={}, {} worlds, {} env-steps{} -> {}",
        if source == ObsSource::Graph {
            "InforMARL"
        } else if spec.algorithm.is_off_policy() {
            spec.algorithm.name()
        } else {
            "RMAPPO"
        },
        a.world.task,
        env.agents,
        env.obstacles_min,
        env.obstacles_max,
        tc.worlds,
        tc.env_steps,
        refine
            .map(|r| format!(", then a refinement with {} agents for {} env-steps", r.agents, r.env_steps))
            .unwrap_or_default(),
        out.display()
    );
    let opts = RunOptions {
        out: out.clone(),
        resume: a.resume,
        progress: !a.quiet,
        max_iterations: a.max_iterations,
        collector: a.collector,
        init_from: a.init_from.clone(),
    };
    let (done, first_stage) = match train_staged(&spec, refine.as_ref(), &opts) {
        Ok(d) => d,
        Err(TrainError::Invalid(m)) => return Err(Usage(m)),
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    };
    if let Some(f) = first_stage {
        eprintln!(
            "stage 1: {} iterations, {} env-steps in {:.1} s; stage 2 (refinement): {} iterations, {} env-steps in {:.1} s",
            f.iterations, f.env_steps, f.seconds, done.iterations, done.env_steps, done.run_seconds
        );
    }
    let (env_steps, seconds) = match first_stage {
        Some(f) => (f.env_steps + done.env_steps, f.seconds + done.run_seconds),
        None => (done.env_steps, done.run_seconds),
    };
    eprintln!(
        "trained {} env-steps in {:.1} s ({:.0} env-steps/s); evaluating {} greedy episodes with {} agents",
        env_steps,
        seconds,
        env_steps as f64 / seconds.max(1e-9),
        a.eval_episodes,
        env.agents
    );
    let rep = done.algorithm.evaluate(&env.with_paper_reward(), a.eval_episodes, a.seed, a.threads).map_err(Usage)?;
    let _ = trainer::run::write_atomic(&out.join("eval.json"), serde_json::to_string_pretty(&rep).unwrap().as_bytes());
    print_table(&rep, &env);
    Ok(())
}

/// The refinement stage of a `trainer train` run: the preset's (InforMARL only) with
/// the command line's changes; None for none.
fn refinement(a: &TrainArgs, spec: &trainer::run::RunSpec) -> Result<Option<Refine>, Usage> {
    let asked = a.refine_env_steps.is_some() || a.refine_agents.is_some();
    let base = if trainer::stages::refinable(spec) { a.preset.refine() } else { None };
    if a.refine_env_steps == Some(0) || (base.is_none() && !asked) {
        return Ok(None);
    }
    let base = base.unwrap_or(trainer::stages::TRANSFER_REFINE);
    let r = Refine {
        agents: a.refine_agents.unwrap_or(base.agents),
        env_steps: a.refine_env_steps.unwrap_or(base.env_steps),
        distill_shield: a.distill_shield.unwrap_or(base.distill_shield),
        agent_margin_waiver: a.world.agent_margin_waiver.unwrap_or(base.agent_margin_waiver),
    };
    r.check(spec).map_err(|e| Usage(format!("--refine-env-steps/--refine-agents: {e}")))?;
    Ok(Some(r))
}

/// The world an evaluation runs in: the training world with the paper's reward and
/// the agent count, obstacles and spawn scale overridden where given.
fn eval_env(
    trained: &EnvConfig,
    agents: Option<usize>,
    obstacles: Option<&str>,
    spawn_scale: Option<f32>,
) -> Result<EnvConfig, Usage> {
    let mut env = trained.with_paper_reward();
    if let Some(n) = agents {
        env.agents = n;
    }
    if let Some(v) = spawn_scale {
        env.spawn_scale = v;
    }
    if let Some(s) = obstacles {
        let (lo, hi) = parse_obstacles(s)?;
        env.obstacles_min = lo;
        env.obstacles_max = hi;
    }
    env.validate().map_err(|e| Usage(e.to_string()))?;
    Ok(env)
}

/// Prints the evaluation table: header and row (task, agents, obstacle counts), after a
/// line that names the spawn boxes' scale where it is not the paper's (a run trained with
/// `--spawn-scale` evaluates in its own boxes unless `trainer eval --spawn-scale 1` says
/// otherwise).
fn print_table(rep: &MetricsSummary, env: &EnvConfig) {
    if env.spawn_scale != 1.0 {
        println!("spawn boxes scaled by {} (the paper's: --spawn-scale 1)", env.spawn_scale);
    }
    println!("{}", MetricsSummary::header());
    println!(
        "{}",
        rep.row(&format!("{} N={} M={}..{}", env.task.name(), env.agents, env.obstacles_min, env.obstacles_max))
    );
}

/// Prints an evaluation: one JSON object, or the summary table's header and row.
fn print_eval(rep: &MetricsSummary, env: &EnvConfig, json: bool, shield: Option<&ShieldConfig>) {
    if json {
        let mut j = serde_json::json!({"reward": rep.reward, "T": rep.t, "col": rep.col, "S": rep.s});
        if let Some(c) = shield {
            j["shield"] = true.into();
            j["shield_settings"] = c.to_string().into();
        }
        println!("{j}");
    } else {
        if let Some(c) = shield {
            let how = if *c == ShieldConfig::default() { "its default settings" } else { "--shield-settings" };
            println!("greedy actions through the contact shield (world_server::shield, {how}: {c})");
        }
        print_table(rep, env);
    }
}

fn load_for_eval(
    checkpoint: &std::path::Path,
    agents: Option<usize>,
    obstacles: Option<&str>,
    spawn_scale: Option<f32>,
) -> Result<(trainer::model::Model, EnvConfig), Usage> {
    let path = trainer::ckpt::resolve(checkpoint).map_err(|e| Usage(format!("--checkpoint: {e}")))?;
    let (spec, model) = trainer::ckpt::load_model(&path).map_err(|e| Usage(format!("--checkpoint: {e}")))?;
    let env = eval_env(&spec.env, agents, obstacles, spawn_scale)?;
    if !model.uses_graph() && env.agents != spec.env.agents {
        return Err(Usage(format!(
            "this RMAPPO checkpoint was trained with {} agents and its critic and global observation fix that number; only InforMARL transfers to other N",
            spec.env.agents
        )));
    }
    Ok((model, env))
}

fn cmd_eval(a: EvalArgs) -> Result<(), Usage> {
    if trainer::offpolicy::ckpt::is_offpolicy(&a.checkpoint) {
        return eval_offpolicy(a);
    }
    let (model, env) = load_for_eval(&a.checkpoint, a.agents, a.obstacles.as_deref(), a.spawn_scale)?;
    if a.episodes == 0 {
        return Err(Usage("--episodes must be at least 1".into()));
    }
    let shield = a.shield_settings.shield(a.shield);
    let rep = evaluate_shielded(&model, &env, a.episodes, a.seed, a.threads, shield).map_err(Usage)?;
    print_eval(&rep, &env, a.json, shield.as_ref());
    Ok(())
}

/// `trainer eval` of an off-policy checkpoint (the agent count and the observation
/// width are fixed by its networks).
fn eval_offpolicy(a: EvalArgs) -> Result<(), Usage> {
    let path = trainer::offpolicy::ckpt::resolve(&a.checkpoint).map_err(|e| Usage(format!("--checkpoint: {e}")))?;
    let (spec, algo, _) = trainer::offpolicy::ckpt::load(&path).map_err(|e| Usage(format!("--checkpoint: {e}")))?;
    if a.shield {
        return Err(Usage(format!("--shield: not for off-policy ({}) checkpoints", spec.algorithm.name())));
    }
    if a.episodes == 0 {
        return Err(Usage("--episodes must be at least 1".into()));
    }
    if let Some(n) = a.agents {
        if n != spec.env.agents {
            return Err(Usage(format!(
                "this {} checkpoint was trained with {} agents; its networks fix that number",
                spec.algorithm.name(),
                spec.env.agents
            )));
        }
    }
    let env = eval_env(&spec.env, None, a.obstacles.as_deref(), a.spawn_scale)?;
    let rep = algo.evaluate_greedy(&env, a.episodes, a.seed).map_err(Usage)?;
    print_eval(&rep, &env, a.json, None);
    Ok(())
}

fn cmd_experiment(a: ExperimentArgs) -> Result<(), Usage> {
    if a.seeds == 0 || a.episodes == 0 {
        return Err(Usage("--seeds and --episodes must be at least 1".into()));
    }
    let methods = a
        .methods
        .iter()
        .map(|m| trainer::recipe::Method::parse(m.trim()))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| Usage(format!("--methods: {e}")))?;
    let o = trainer::experiment::Options {
        name: a.name,
        seeds: a.seeds,
        out: a.out.clone().unwrap_or_else(|| PathBuf::from("experiments").join(a.name.as_str())),
        preset: a.preset,
        env_steps: a.env_steps,
        episodes: a.episodes,
        threads: a.threads,
        methods,
        agents: a.agents,
        layer0: a.layer0.map(Layer0Arg::agg),
        shield: a.shield_settings.shield(a.shield),
        dry_run: a.dry_run,
        command: std::iter::once("trainer".to_string()).chain(std::env::args().skip(1)).collect::<Vec<_>>().join(" "),
    };
    trainer::experiment::run(&o).map_err(Usage)
}

fn cmd_render(a: RenderArgs) -> Result<(), Usage> {
    use world_server::render::{write_gif, RenderOptions};
    let (model, env) = load_for_eval(&a.checkpoint, a.agents, a.obstacles.as_deref(), a.spawn_scale)?;
    let ep = trainer::render::greedy_episode(&model, &env, a.seed).map_err(Usage)?;
    let opts =
        RenderOptions { size: a.size, show_edges: !a.no_edges, show_sensing: !a.no_sensing, ..Default::default() };
    write_gif(&a.out, &ep.frames, &opts).map_err(|e| Usage(format!("--out: cannot write {}: {e}", a.out.display())))?;
    let m = ep.metrics;
    eprintln!(
        "wrote {} ({} frames); reward {:.2}, T {:.2}, #col {}, success {}",
        a.out.display(),
        ep.frames.len(),
        m.reward,
        m.t,
        m.col,
        m.success
    );
    Ok(())
}

fn cmd_diagnose(a: DiagnoseArgs) -> Result<(), Usage> {
    let path = trainer::ckpt::resolve(&a.checkpoint).map_err(Usage)?;
    let (spec, model) = trainer::ckpt::load_model(&path).map_err(Usage)?;
    if a.episodes == 0 {
        return Err(Usage("--episodes must be at least 1".into()));
    }
    let (lo, hi) = parse_obstacles(&a.obstacles)?;
    let shield = a.shield_settings.shield(a.shield);
    let mut out = vec![];
    for &m in &a.agents {
        let mut env = spec.env.with_paper_reward();
        env.agents = m;
        env.obstacles_min = lo;
        env.obstacles_max = hi;
        if let Some(s) = a.spawn_scale {
            env.spawn_scale = s;
        }
        env.validate().map_err(|e| Usage(e.to_string()))?;
        eprintln!("diagnosing m = {m} ({} episodes)", a.episodes);
        out.push(trainer::diagnose::diagnose(&model, &env, a.episodes, a.seed, a.threads, shield).map_err(Usage)?);
    }
    if a.json {
        println!("{}", serde_json::to_string(&out).unwrap());
    } else {
        let how = match shield {
            Some(c) => format!("; greedy actions through the contact shield, {c}"),
            None => String::new(),
        };
        println!("{} (trained with {} agents{how})", path.display(), spec.env.agents);
        print!("{}", trainer::diagnose::table(&out));
    }
    Ok(())
}

fn cmd_bench(b: BenchCmd) -> Result<(), Usage> {
    match b {
        BenchCmd::Network { json, piece_chunks } => {
            let r = policy::bench::network(&policy::bench::NetworkBenchOpts { piece_chunks, ..Default::default() });
            if json {
                println!("{}", serde_json::to_string(&r).unwrap());
            } else {
                println!("{}", r.summary());
            }
        }
        BenchCmd::Train { agents, iterations, threads, preset, collector, init_from, json } => {
            let env = EnvConfig { agents, obstacles_min: agents, obstacles_max: agents, ..EnvConfig::default() };
            let cfg = TrainConfig { threads, ..preset.config() };
            let (from, model) = match &init_from {
                Some(p) => {
                    let path = trainer::ckpt::resolve(p).map_err(|e| Usage(format!("--init-from: {e}")))?;
                    let (_, m) = trainer::ckpt::load_model(&path).map_err(|e| Usage(format!("--init-from: {e}")))?;
                    (path.display().to_string(), m)
                }
                None => {
                    let what = "the built-in trained N=3 Target policy";
                    let (_, m) =
                        trainer::ckpt::load_model_bytes(trainer::bench::REFERENCE_TRAINED, what).map_err(Usage)?;
                    (what.to_string(), m)
                }
            };
            let r = trainer::bench::train_bench_pair(
                &env,
                &cfg,
                iterations.max(1),
                collector == CollectorKind::Swarm,
                model,
                from,
            )
            .map_err(Usage)?;
            if json {
                println!("{}", serde_json::to_string(&r).unwrap());
            } else {
                let f = &r.fresh;
                println!(
                    "train bench ({}): N={} K={} epochs={} minibatches={} threads={} (median of {} iterations)",
                    f.collector, f.agents, f.worlds, f.ppo_epochs, f.num_mini_batch, f.threads, f.iterations
                );
                println!("{:<14} {:>12} {:>10} {:>10}", "weights", "env-steps/s", "rollout s", "update s");
                for (name, b) in [("fresh", &r.fresh), ("trained", &r.trained)] {
                    println!("{:<14} {:>12.0} {:>10.3} {:>10.3}", name, b.env_steps_per_s, b.rollout_s, b.update_s);
                }
                println!("trained / fresh: {:.2} (trained weights: {})", r.trained_over_fresh, r.trained_from);
            }
        }
    }
    Ok(())
}

extern "C" {
    fn signal(sig: i32, handler: usize) -> usize;
}

/// Restores the default SIGPIPE action, so `trainer eval --json | head` ends quietly
/// instead of panicking on a closed stdout.
fn default_sigpipe() {
    const SIGPIPE: i32 = 13;
    const SIG_DFL: usize = 0;
    // SAFETY: setting a signal disposition to the default has no memory effects.
    unsafe {
        signal(SIGPIPE, SIG_DFL);
    }
}

fn main() -> ExitCode {
    default_sigpipe();
    // Subnormal floats flushed to zero on every thread of the process (policy::fpmode).
    policy::fpmode::enable_for_this_thread();
    let cli = Cli::parse();
    let res = match cli.cmd {
        Cmd::Train(a) => cmd_train(a),
        Cmd::Eval(a) => cmd_eval(a),
        Cmd::Render(a) => cmd_render(a),
        Cmd::Plot(a) => {
            trainer::plot::plot(&a.runs, &a.out).map(|_| println!("wrote {}", a.out.display())).map_err(Usage)
        }
        Cmd::Bench { what } => cmd_bench(what),
        Cmd::Diagnose(a) => cmd_diagnose(a),
        Cmd::Experiment(a) => cmd_experiment(a),
    };
    match res {
        Ok(()) => ExitCode::SUCCESS,
        Err(Usage(m)) => {
            eprintln!("error: {m}");
            ExitCode::from(2)
        }
    }
}
