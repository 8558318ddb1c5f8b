//! `trainer experiment NAME`: the paper's experiments, one command each.
//!
//! An experiment is a set of training jobs (a method, a task, an agent
//! count, a seed) and a set of table cells (a group of jobs, i.e. one job
//! per seed, evaluated greedily in a test setting). The runner:
//! 1. lists the jobs and prints an estimate of the time left, measured by a
//!    short calibration run of each kind of job not done yet;
//! 2. trains the jobs one after another into `OUT/runs/<job>/` (a killed
//!    experiment resumes: finished jobs are skipped, a started one continues
//!    from its last checkpoint, bit for bit);
//! 3. evaluates every cell for every seed (cached in `OUT/cells/`);
//! 4. writes `OUT/RESULTS.md` (mean and spread over seeds, cell by cell beside
//!    the paper's numbers, with the command, env-steps, wall-clock and the
//!    machine), `OUT/plots/<group>.png` (learning curves: mean and min-max
//!    band over seeds) and, with several groups, `OUT/plots/NAME.png` (every
//!    group on one chart, as the paper draws its ablations).
//!
//! Experiments: `compare` (Table 1), `transfer` (Table 2), `tasks` (Table 3),
//! `radius` (the sensing-radius ablation), `critic` (graph aggregation vs
//! concatenated observations in the critic).

use crate::config::Preset;
use crate::recipe::{self, Method};
use crate::run::{train, RunOptions, RunSpec};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;
use world_server::{EnvConfig, MetricsSummary, ObsMode, Task};

/// The experiments.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Name {
    /// Table 1: InforMARL, RMAPPO (global, local, neighbourhood observations) and the off-policy baselines (global) on Target, N = 3, 7, 10.
    Compare,
    /// Table 2: trained with n = 3, 7, 10 agents, tested with m = 3, 7, 10, 15, obstacles 0..10.
    Transfer,
    /// Table 3: Coverage, Formation, Line; InforMARL trained with 3, tested with 3 and 7; RMAPPO trained and tested at 3 and 7.
    Tasks,
    /// The sensing-radius ablation: InforMARL at N = 3 with rho in {0.1, 0.2, 0.5, 1, 2, 5}.
    Radius,
    /// The critic ablation: InforMARL with its graph critic vs one on concatenated observations, N = 3.
    Critic,
}

impl Name {
    /// Lowercase name, as on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            Name::Compare => "compare",
            Name::Transfer => "transfer",
            Name::Tasks => "tasks",
            Name::Radius => "radius",
            Name::Critic => "critic",
        }
    }
}

/// Options of `trainer experiment`.
#[derive(Clone, Debug)]
pub struct Options {
    /// Which experiment.
    pub name: Name,
    /// Seeds 1..=seeds of every job.
    pub seeds: u64,
    /// Output folder.
    pub out: PathBuf,
    /// Settings of every job (`--preset transfer`: the transfer recipe for every n, its
    /// first stage only: a job trained with n agents is a row of the paper's table, and
    /// `trainer train`'s refinement with 7 agents would change that n).
    pub preset: Preset,
    /// Env-step budget of every job (default: the preset's for the job's N).
    pub env_steps: Option<u64>,
    /// Greedy evaluation episodes per cell and seed.
    pub episodes: usize,
    /// Worker threads.
    pub threads: usize,
    /// `compare` only: the methods to run (empty: all of its rows).
    pub methods: Vec<Method>,
    /// `compare` and `transfer` only: the training agent counts to run (empty: 3, 7 and 10).
    pub agents: Vec<usize>,
    /// Layer-0 aggregation of every graph (InforMARL) job (None: the preset's).
    pub layer0: Option<policy::Layer0Agg>,
    /// Evaluate every cell with the greedy actions through the contact shield of
    /// these settings (`trainer eval --shield`; Target cells of MAPPO jobs only;
    /// None: the policy's own actions). Its cells are cached apart from the
    /// unshielded ones and from other settings'.
    pub shield: Option<world_server::shield::ShieldConfig>,
    /// Only print the plan and the estimate.
    pub dry_run: bool,
    /// The command line, for RESULTS.md.
    pub command: String,
}

/// The paper's numbers for one cell (None: not reported for this cell).
#[derive(Clone, Copy, Debug, Default)]
pub struct Paper {
    /// Reward (per agent when the cell is per agent).
    pub reward: Option<f32>,
    /// T.
    pub t: Option<f32>,
    /// #col (per agent when the cell is per agent).
    pub col: Option<f32>,
    /// S%.
    pub s: Option<f32>,
}

fn paper(reward: f32, t: f32, col: f32, s: f32) -> Paper {
    Paper { reward: Some(reward), t: Some(t), col: Some(col), s: Some(s) }
}

/// One training job: one seed of a group.
#[derive(Clone, Debug)]
pub struct Job {
    /// Group (the job without its seed), e.g. `informarl-target-n3`.
    pub group: String,
    /// Folder name under `runs/`: the group and the seed.
    pub key: String,
    /// What to train.
    pub spec: RunSpec,
}

/// One table cell: a group evaluated in a test setting.
#[derive(Clone, Debug)]
pub struct Cell {
    /// The group whose seeds are evaluated.
    pub group: String,
    /// The row label (method and test setting).
    pub label: String,
    /// The test worlds.
    pub test: EnvConfig,
    /// Report reward and #col per agent (as the paper's transfer table).
    pub per_agent: bool,
    /// The paper's numbers.
    pub paper: Paper,
}

/// The jobs and cells of an experiment.
pub struct Plan {
    /// Training jobs, in the order they run.
    pub jobs: Vec<Job>,
    /// Table cells, in table order.
    pub cells: Vec<Cell>,
    /// A sentence under the table.
    pub note: &'static str,
}

fn job_spec(task: Task, n: usize, method: Method, o: &Options, seed: u64) -> Result<RunSpec, String> {
    let mut spec = recipe::spec(task, n, method, o.preset, seed)?;
    if let Some(s) = o.env_steps {
        spec.train.env_steps = s;
    }
    spec.train.threads = o.threads;
    if let (Some(agg), crate::model::ObsSource::Graph) = (o.layer0, spec.source) {
        spec.model.layer0_agg = agg;
    }
    Ok(spec)
}

/// The plan of `o.name`.
pub fn plan(o: &Options) -> Result<Plan, String> {
    let mut jobs = vec![];
    let mut cells = vec![];
    let mut add_group = |group: String, f: &dyn Fn(u64) -> Result<RunSpec, String>| -> Result<(), String> {
        for seed in 1..=o.seeds {
            jobs.push(Job { key: format!("{group}-s{seed}"), group: group.clone(), spec: f(seed)? });
        }
        Ok(())
    };
    let target_test = |n: usize, obstacles: (usize, usize)| EnvConfig {
        obstacles_min: obstacles.0,
        obstacles_max: obstacles.1,
        ..EnvConfig::new(Task::Target, n, 3)
    };
    let note;
    if !o.methods.is_empty() && o.name != Name::Compare {
        return Err("--methods applies to `compare` only".into());
    }
    if !o.agents.is_empty() && !matches!(o.name, Name::Compare | Name::Transfer) {
        return Err("--agents applies to `compare` and `transfer` only".into());
    }
    let train_ns: Vec<usize> = if o.agents.is_empty() { vec![3, 7, 10] } else { o.agents.clone() };
    if let Some(&n) = train_ns.iter().find(|&&n| n == 0) {
        return Err(format!("--agents {n}: an agent count must be at least 1"));
    }
    match o.name {
        Name::Compare => {
            let mut methods = vec![
                Method::Informarl,
                Method::Rmappo(ObsMode::Global),
                Method::Rmappo(ObsMode::Local),
                Method::Rmappo(ObsMode::Neighbourhood),
            ];
            methods.extend(recipe::OFF_POLICY_KINDS.iter().map(|&k| Method::OffPolicy(k, ObsMode::Global)));
            if !o.methods.is_empty() {
                methods = o.methods.clone();
            }
            for &n in &train_ns {
                for &m in &methods {
                    let group = format!("{}-target-n{n}", m.label());
                    add_group(group.clone(), &|s| job_spec(Task::Target, n, m, o, s))?;
                    let test = job_spec(Task::Target, n, m, o, 1)?.env.with_paper_reward();
                    cells.push(Cell {
                        group,
                        label: format!("{}, N={n}", compare_row_name(m)),
                        test,
                        per_agent: false,
                        paper: table1(m, n),
                    });
                }
            }
            note = "The paper reports RMAPPO's local and neighbourhood modes as learning curves only (its Figure 2); \
                    the off-policy rows' numbers are its appendix table's (global observations). \
                    Its T of 0.17 at N = 3 is below the physical bound of 0.30 (docs/REFERENCE.md).";
        }
        Name::Transfer => {
            let table2 = |n: usize, m: usize| -> Paper {
                let v = match (n, m) {
                    (3, 3) => (63.21, 0.39, 0.40, 100.0),
                    (3, 7) => (61.16, 0.38, 0.74, 100.0),
                    (3, 10) => (58.59, 0.38, 0.95, 100.0),
                    (3, 15) => (53.19, 0.39, 1.28, 100.0),
                    (7, 3) => (63.25, 0.40, 0.46, 100.0),
                    (7, 7) => (62.23, 0.40, 0.66, 100.0),
                    (7, 10) => (58.23, 0.40, 0.88, 99.0),
                    (7, 15) => (53.46, 0.40, 1.21, 99.0),
                    (10, 3) => (62.87, 0.40, 0.49, 99.0),
                    (10, 7) => (61.32, 0.40, 0.70, 100.0),
                    (10, 10) => (58.67, 0.39, 0.87, 100.0),
                    (10, 15) => (54.21, 0.40, 1.20, 99.0),
                    _ => return Paper::default(),
                };
                paper(v.0, v.1, v.2, v.3)
            };
            for &n in &train_ns {
                let group = format!("informarl-target-n{n}");
                add_group(group.clone(), &|s| job_spec(Task::Target, n, Method::Informarl, o, s))?;
                for m in [3usize, 7, 10, 15] {
                    cells.push(Cell {
                        group: group.clone(),
                        label: format!("trained n={n}, tested m={m}"),
                        test: target_test(m, (0, 10)),
                        per_agent: true,
                        paper: table2(n, m),
                    });
                }
            }
            note = "Reward and #col per agent (the paper's Table 2). Test obstacles drawn from 0..10 per episode, \
                    spawn boxes of the paper at every m.";
        }
        Name::Tasks => {
            let table3 = |task: Task, informarl: bool, m: usize| -> Paper {
                let (t, s) = match (task, informarl, m) {
                    (Task::Coverage, false, 3) => (0.34, 100.0),
                    (Task::Coverage, true, 3) => (0.36, 100.0),
                    (Task::Coverage, false, 7) => (0.42, 100.0),
                    (Task::Coverage, true, 7) => (0.43, 99.0),
                    (Task::Formation, false, 3) => (0.31, 100.0),
                    (Task::Formation, true, 3) => (0.30, 100.0),
                    (Task::Formation, false, 7) => (0.47, 100.0),
                    (Task::Formation, true, 7) => (0.43, 100.0),
                    (Task::Line, false, 3) => (0.24, 100.0),
                    (Task::Line, true, 3) => (0.21, 100.0),
                    (Task::Line, false, 7) => (0.38, 100.0),
                    (Task::Line, true, 7) => (0.36, 100.0),
                    _ => return Paper::default(),
                };
                Paper { t: Some(t), s: Some(s), ..Default::default() }
            };
            // InforMARL's jobs first (the table's subject; an interrupted run has them).
            for task in [Task::Coverage, Task::Formation, Task::Line] {
                add_group(format!("informarl-{}-n3", task.name()), &|s| job_spec(task, 3, Method::Informarl, o, s))?;
            }
            for task in [Task::Coverage, Task::Formation, Task::Line] {
                let g = format!("informarl-{}-n3", task.name());
                let base = job_spec(task, 3, Method::Informarl, o, 1)?.env.with_paper_reward();
                for m in [3usize, 7] {
                    cells.push(Cell {
                        group: g.clone(),
                        label: format!("{}: InforMARL trained n=3, tested m={m}", task.name()),
                        test: EnvConfig { agents: m, ..base.clone() },
                        per_agent: false,
                        paper: table3(task, true, m),
                    });
                }
                for n in [3usize, 7] {
                    let g = format!("rmappo-global-{}-n{n}", task.name());
                    let method = Method::Rmappo(ObsMode::Global);
                    add_group(g.clone(), &|s| job_spec(task, n, method, o, s))?;
                    let test = job_spec(task, n, method, o, 1)?.env.with_paper_reward();
                    cells.push(Cell {
                        group: g,
                        label: format!("{}: RMAPPO global trained and tested m={n}", task.name()),
                        test,
                        per_agent: false,
                        paper: table3(task, false, n),
                    });
                }
            }
            note = "The paper's Table 3 reports T and S% only.";
        }
        Name::Radius => {
            for rho in [0.1f32, 0.2, 0.5, 1.0, 2.0, 5.0] {
                let g = format!("informarl-target-n3-rho{rho}");
                let spec_of = |s| -> Result<RunSpec, String> {
                    let mut sp = job_spec(Task::Target, 3, Method::Informarl, o, s)?;
                    sp.env.sensing_radius = rho;
                    Ok(sp)
                };
                add_group(g.clone(), &spec_of)?;
                let test = spec_of(1)?.env.with_paper_reward();
                cells.push(Cell {
                    group: g,
                    label: format!("rho = {rho}"),
                    test,
                    per_agent: false,
                    paper: Paper::default(),
                });
            }
            note = "The paper shows this ablation as a figure, without table numbers: rho = 0.1 and 0.2 stay below the reward of rho = 0.5 to 5, and beyond rho = 0.5 the returns diminish.";
        }
        Name::Critic => {
            for (m, name) in [
                (Method::Informarl, "graph critic (mean of its GNN)"),
                (Method::InformarlConcatCritic, "concatenated observations"),
            ] {
                let g = format!("{}-target-n3", m.label());
                add_group(g.clone(), &|s| job_spec(Task::Target, 3, m, o, s))?;
                let test = job_spec(Task::Target, 3, m, o, 1)?.env.with_paper_reward();
                cells.push(Cell { group: g, label: name.into(), test, per_agent: false, paper: Paper::default() });
            }
            note =
                "The paper shows this ablation as learning curves (similar sample complexity), without table numbers.";
        }
    }
    if o.shield.is_some() {
        if let Some(c) = cells.iter().find(|c| c.test.task != Task::Target) {
            return Err(format!(
                "--shield: the contact shield is for the target task; cell `{}` tests {}",
                c.label,
                c.test.task.name()
            ));
        }
        if let Some(j) = jobs.iter().find(|j| j.spec.offpolicy.is_some()) {
            return Err(format!("--shield: the contact shield reads MAPPO's logits; `{}` is an off-policy baseline (pick --methods without it)", j.key));
        }
    }
    Ok(Plan { jobs, cells, note })
}

/// The row name of a method in the `compare` table.
fn compare_row_name(m: Method) -> String {
    match m {
        Method::Informarl => "InforMARL (local)".into(),
        Method::InformarlConcatCritic => "InforMARL, concatenated-observation critic".into(),
        Method::Rmappo(mode) => format!("RMAPPO {}", mode_words(mode)),
        Method::OffPolicy(k, mode) => format!("{} {}", k.name().to_uppercase(), mode_words(mode)),
    }
}

/// An observation mode in the `compare` table's row names.
fn mode_words(mode: ObsMode) -> &'static str {
    match mode {
        ObsMode::Global => "global",
        ObsMode::GlobalNoGoals => "global without goals",
        ObsMode::Local => "local",
        ObsMode::Neighbourhood => "neighbourhood",
    }
}

/// The paper's Table 1 (and, for the MLP off-policy variants, its appendix
/// table) on Target with `n` agents: reward, T, #col, S%.
fn table1(m: Method, n: usize) -> Paper {
    use crate::algo::AlgorithmKind as K;
    let rows: [(f32, f32, f32, f32); 3] = match m {
        Method::Informarl => [(205.24, 0.17, 1.45, 100.0), (399.01, 0.37, 3.72, 100.0), (429.14, 0.39, 4.73, 100.0)],
        Method::Rmappo(ObsMode::Global) => {
            [(173.13, 0.41, 0.67, 96.0), (327.39, 0.44, 4.29, 88.0), (366.81, 0.44, 6.93, 79.0)]
        }
        // The paper's off-policy rows ran on the authors' global observation, which is
        // `GlobalNoGoals` here; ours (`Global`) holds the other agents' goals too.
        Method::OffPolicy(k, ObsMode::Global | ObsMode::GlobalNoGoals) => match k {
            K::Maddpg => [(-100.73, 0.97, 1.60, 5.0), (-206.07, 0.98, 6.01, 0.0), (-210.43, 1.00, 9.26, 0.0)],
            K::Rmaddpg => [(10.73, 0.75, 1.72, 23.0), (-122.07, 0.95, 4.61, 3.0), (-127.98, 1.00, 7.39, 0.0)],
            K::Matd3 => [(-90.31, 0.98, 1.11, 5.0), (-169.08, 0.99, 1.98, 1.0), (-173.20, 1.00, 3.50, 0.0)],
            K::Rmatd3 => [(105.49, 0.51, 1.62, 67.0), (-128.93, 0.96, 3.67, 6.0), (-131.72, 0.99, 5.94, 1.0)],
            K::Qmix => [(-54.24, 0.84, 0.71, 7.0), (-288.81, 0.97, 3.92, 0.0), (-273.46, 1.00, 5.98, 0.0)],
            K::Rqmix => [(19.21, 0.77, 0.83, 28.0), (-83.41, 0.85, 5.83, 12.0), (-76.98, 0.96, 8.65, 2.0)],
            K::Vdn => [(18.86, 0.67, 1.56, 27.0), (39.87, 0.64, 4.62, 23.0), (43.23, 0.73, 5.79, 19.0)],
            K::Rvdn => [(64.04, 0.62, 0.57, 45.0), (140.94, 0.62, 3.42, 47.0), (157.63, 0.64, 4.93, 43.0)],
            K::Mappo => return Paper::default(),
        },
        _ => return Paper::default(),
    };
    match n {
        3 => rows[0],
        7 => rows[1],
        10 => rows[2],
        _ => return Paper::default(),
    }
    .into()
}

impl From<(f32, f32, f32, f32)> for Paper {
    fn from(v: (f32, f32, f32, f32)) -> Self {
        paper(v.0, v.1, v.2, v.3)
    }
}

/// What a finished job left in its folder (`done.json`).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct JobDone {
    /// Environment steps trained.
    pub env_steps: u64,
    /// Seconds of rollouts and updates, over all invocations (evaluations and checkpoints not counted).
    pub seconds: f64,
    /// The budget (`--env-steps`) it was trained for: `env_steps` is that rounded down to
    /// whole iterations (5M at 3,200 env-steps per iteration trains 4,998,400). 0 in
    /// files from before this field, whose budgets were whole iterations.
    #[serde(default)]
    pub budget: u64,
}

fn read_json<T: for<'de> Deserialize<'de>>(p: &Path) -> Option<T> {
    serde_json::from_str(&std::fs::read_to_string(p).ok()?).ok()
}

fn write_json<T: Serialize>(p: &Path, v: &T) -> Result<(), String> {
    crate::run::write_atomic(p, serde_json::to_string_pretty(v).unwrap().as_bytes()).map_err(|e| e.to_string())
}

/// The CPU model and the number of cores of this machine, for result tables.
pub fn machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string())
        })
        .unwrap_or_else(|| std::env::consts::ARCH.to_string());
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    format!("{cpu}, {cores} cores")
}

fn hms(s: f64) -> String {
    let s = s.max(0.0) as u64;
    if s >= 3600 {
        format!("{}h{:02}m", s / 3600, (s % 3600) / 60)
    } else {
        format!("{}m{:02}s", s / 60, s % 60)
    }
}

/// Seconds per env-step of each group kind not done yet, from a 2-iteration
/// calibration run of the group's first job (in a scratch folder).
fn calibrate(jobs: &[&Job], scratch: &Path) -> Result<std::collections::BTreeMap<String, f64>, String> {
    let mut rate = std::collections::BTreeMap::new();
    for j in jobs {
        if rate.contains_key(&j.group) {
            continue;
        }
        let dir = scratch.join(&j.group);
        let _ = std::fs::remove_dir_all(&dir);
        let mut spec = j.spec.clone();
        spec.train.eval_every = 0;
        let per_iter = spec.train.batch_world_steps() as u64;
        let t0 = Instant::now();
        train(&spec, &RunOptions { out: dir.clone(), max_iterations: Some(2), ..Default::default() })
            .map_err(|e| format!("calibrating {}: {e}", j.group))?;
        // One evaluation per eval_every iterations adds roughly one rollout of eval_episodes worlds.
        rate.insert(j.group.clone(), t0.elapsed().as_secs_f64() / (2 * per_iter) as f64);
        let _ = std::fs::remove_dir_all(&dir);
    }
    Ok(rate)
}

/// Runs (or resumes) the experiment of `o` and writes its results.
pub fn run(o: &Options) -> Result<(), String> {
    let _flush = policy::fpmode::FlushGuard::new();
    let plan = plan(o)?;
    let runs = o.out.join("runs");
    std::fs::create_dir_all(&runs).map_err(|e| format!("{}: {e}", runs.display()))?;
    // A job is done when it trained this plan's budget; one trained for less (an
    // earlier run with a smaller --env-steps) resumes from its checkpoint to it.
    let mut is_done = Vec::with_capacity(plan.jobs.len());
    for j in &plan.jobs {
        let d = read_json::<JobDone>(&runs.join(&j.key).join("done.json"));
        if let Some(d) = &d {
            if d.env_steps > j.spec.train.env_steps {
                return Err(format!(
                    "{}: trained for {} env-steps, more than this experiment's {}; pass the same --env-steps or another --out",
                    j.key, d.env_steps, j.spec.train.env_steps
                ));
            }
        }
        is_done.push(d.is_some_and(|d| d.budget == j.spec.train.env_steps || d.env_steps == j.spec.train.env_steps));
    }
    let todo: Vec<&Job> = plan.jobs.iter().zip(&is_done).filter(|(_, &d)| !d).map(|(j, _)| j).collect();
    let left_steps: u64 = todo.iter().map(|j| j.spec.train.env_steps).sum();
    eprintln!(
        "experiment {}: {} jobs ({} seeds), {} done, {} to train ({:.1}M env-steps); {} table cells; output {}",
        o.name.as_str(),
        plan.jobs.len(),
        o.seeds,
        plan.jobs.len() - todo.len(),
        todo.len(),
        left_steps as f64 / 1e6,
        plan.cells.len(),
        o.out.display()
    );
    if !todo.is_empty() {
        eprintln!("calibrating the time per env-step of each kind of job (2 iterations each)...");
        let rate = calibrate(&todo, &o.out.join("calibration"))?;
        let _ = std::fs::remove_dir_all(o.out.join("calibration"));
        let est: f64 = todo.iter().map(|j| rate[&j.group] * j.spec.train.env_steps as f64).sum();
        eprintln!("estimated training time on this machine ({}): {} (evaluations not counted)", machine(), hms(est));
        for (g, r) in &rate {
            eprintln!("  {g}: {:.0} env-steps/s", 1.0 / r);
        }
    }
    if o.dry_run {
        for (j, &d) in plan.jobs.iter().zip(&is_done) {
            eprintln!("  {} {} ({} env-steps)", if d { "done" } else { "todo" }, j.key, j.spec.train.env_steps);
        }
        return Ok(());
    }
    let t_start = Instant::now();
    let mut trained_steps = 0u64;
    for (k, j) in todo.iter().enumerate() {
        let dir = runs.join(&j.key);
        let resume = crate::run::has_checkpoints(&dir);
        eprintln!(
            "[{}/{}] {} {} ({} env-steps){}",
            k + 1,
            todo.len(),
            if resume { "resuming" } else { "training" },
            j.key,
            j.spec.train.env_steps,
            if trained_steps > 0 {
                let per_step = t_start.elapsed().as_secs_f64() / trained_steps as f64;
                let left: u64 = todo[k..].iter().map(|j| j.spec.train.env_steps).sum();
                format!(
                    " | experiment elapsed {}, about {} left",
                    hms(t_start.elapsed().as_secs_f64()),
                    hms(per_step * left as f64)
                )
            } else {
                String::new()
            }
        );
        let out = train(&j.spec, &RunOptions { out: dir.clone(), resume, progress: true, ..Default::default() })
            .map_err(|e| format!("{}: {e}", j.key))?;
        // Training time over every invocation (a killed and resumed job included):
        // the rollouts and updates its metrics lines record.
        let lines = crate::plot::read_metrics(&dir)?;
        let seconds = lines.iter().map(|l| l.rollout_s + l.update_s).sum();
        write_json(
            &dir.join("done.json"),
            &JobDone { env_steps: out.env_steps, seconds, budget: j.spec.train.env_steps },
        )?;
        trained_steps += j.spec.train.env_steps;
    }
    // Cells: every seed of the group in the test setting.
    let cells_dir = o.out.join("cells");
    std::fs::create_dir_all(&cells_dir).map_err(|e| format!("{}: {e}", cells_dir.display()))?;
    let mut rows = vec![];
    for c in &plan.cells {
        let mut per_seed = vec![];
        for seed in 1..=o.seeds {
            let key = format!("{}-s{seed}", c.group);
            // The budget is in the name: a job trained further gets evaluated again.
            let steps = plan.jobs.iter().find(|j| j.key == key).map_or(0, |j| j.spec.train.env_steps);
            let shielded = shield_suffix(o.shield.as_ref());
            let file = cells_dir.join(format!("{}--{}--{steps}{shielded}.json", key, slug(&c.label)));
            let m: MetricsSummary = match read_json(&file) {
                Some(m) => m,
                None => {
                    let m = evaluate_run(&runs.join(&key), &c.test, o.episodes, seed, o.threads, o.shield)
                        .map_err(|e| format!("{key}: {e}"))?;
                    write_json(&file, &m)?;
                    m
                }
            };
            per_seed.push(m);
        }
        rows.push((c, per_seed));
    }
    // Plots per group.
    let plots = o.out.join("plots");
    std::fs::create_dir_all(&plots).map_err(|e| format!("{}: {e}", plots.display()))?;
    let groups = group_names(&plan);
    for g in &groups {
        let dirs: Vec<PathBuf> = plan.jobs.iter().filter(|j| j.group == *g).map(|j| runs.join(&j.key)).collect();
        crate::plot::plot(&dirs, &plots.join(format!("{g}.png")))?;
    }
    // Every group on one chart, named as in the table (its first cell's label).
    if groups.len() > 1 {
        let all: Vec<(String, Vec<PathBuf>)> = groups
            .iter()
            .map(|g| {
                let label = plan.cells.iter().find(|c| c.group == *g).map_or(g.to_string(), |c| c.label.clone());
                let dirs = plan.jobs.iter().filter(|j| j.group == *g).map(|j| runs.join(&j.key)).collect();
                (label, dirs)
            })
            .collect();
        crate::plot::plot_groups(&all, &plots.join(format!("{}.png", o.name.as_str())))?;
    }
    let md = results_markdown(o, &plan, &rows, &runs)?;
    let path = o.out.join("RESULTS.md");
    crate::run::write_atomic(&path, md.as_bytes()).map_err(|e| e.to_string())?;
    print!("{md}");
    let n_plots = groups.len() + usize::from(groups.len() > 1);
    eprintln!("wrote {} and {n_plots} plots in {}", path.display(), plots.display());
    Ok(())
}

/// Greedy evaluation of the latest checkpoint of the run in `dir` (MAPPO or
/// off-policy) over `episodes` episodes of `test` (MAPPO: through the contact shield if `shield`).
fn evaluate_run(
    dir: &Path,
    test: &EnvConfig,
    episodes: usize,
    seed: u64,
    threads: usize,
    shield: Option<world_server::shield::ShieldConfig>,
) -> Result<MetricsSummary, String> {
    if crate::offpolicy::ckpt::is_offpolicy(dir) {
        let path = crate::offpolicy::ckpt::resolve(dir)?;
        let (_, algo, _) = crate::offpolicy::ckpt::load(&path)?;
        return algo.evaluate_greedy(test, episodes, seed);
    }
    let ck = crate::ckpt::resolve(dir)?;
    let (_, model) = crate::ckpt::load_model(&ck)?;
    crate::eval::evaluate_shielded(&model, test, episodes, seed, threads, shield)
}

/// The part of a cell's cache file name that says how its greedy actions were
/// chosen: nothing for the policy's own, `--shield` for the default shield, and
/// the settings for others (so that no shield's cell is read as another's).
fn shield_suffix(shield: Option<&world_server::shield::ShieldConfig>) -> String {
    match shield {
        None => String::new(),
        Some(c) if *c == world_server::shield::ShieldConfig::default() => "--shield".into(),
        Some(c) => format!("--shield-{}", slug(&c.to_string())),
    }
}

fn slug(s: &str) -> String {
    s.chars().map(|c| if c.is_ascii_alphanumeric() || c == '.' { c } else { '_' }).collect()
}

/// Mean and sample standard deviation.
fn mean_sd(v: &[f32]) -> (f32, f32) {
    let n = v.len() as f32;
    let m = v.iter().sum::<f32>() / n;
    let var = if v.len() > 1 { v.iter().map(|x| (x - m).powi(2)).sum::<f32>() / (n - 1.0) } else { 0.0 };
    (m, var.sqrt())
}

/// The plan's job groups in order, each once (a group's jobs are listed together).
fn group_names(plan: &Plan) -> Vec<&str> {
    let mut groups: Vec<&str> = plan.jobs.iter().map(|j| j.group.as_str()).collect();
    groups.dedup();
    groups
}

fn results_markdown(
    o: &Options,
    plan: &Plan,
    rows: &[(&Cell, Vec<MetricsSummary>)],
    runs: &Path,
) -> Result<String, String> {
    let mut md = format!("## trainer experiment {}\n\n", o.name.as_str());
    let (mut steps, mut secs) = (0u64, 0f64);
    for j in &plan.jobs {
        let d: JobDone = read_json(&runs.join(&j.key).join("done.json")).ok_or(format!("{}: not finished", j.key))?;
        steps += d.env_steps;
        secs += d.seconds;
    }
    md += &format!(
        "`{}`: {} jobs ({} seed{} each), {:.2}M env-steps of training in {} (rollouts and updates) on {}; greedy evaluation{} over {} episodes per cell and seed. Mean ± standard deviation over seeds; the paper's number in brackets.\n\n",
        o.command,
        plan.jobs.len(),
        o.seeds,
        if o.seeds == 1 { "" } else { "s" },
        steps as f64 / 1e6,
        hms(secs),
        machine(),
        match &o.shield {
            None => String::new(),
            Some(c) if *c == world_server::shield::ShieldConfig::default() =>
                " through the contact shield (`--shield`)".to_string(),
            Some(c) => format!(" through the contact shield (`--shield --shield-settings {c}`)"),
        },
        o.episodes
    );
    let first_per_agent = rows.first().map(|r| r.0.per_agent).unwrap_or(false);
    let (rw, cl) = if first_per_agent { ("reward / m", "#col / m") } else { ("reward", "#col") };
    md += &format!("| setting | env-steps | {rw} | T | {cl} | S% |\n| --- | --- | --- | --- | --- | --- |\n");
    for (c, per_seed) in rows {
        let m = c.test.agents.max(1) as f32;
        let scale = if c.per_agent { 1.0 / m } else { 1.0 };
        let f = |vals: Vec<f32>, p: Option<f32>, digits: usize| -> String {
            let (mean, sd) = mean_sd(&vals);
            let ours =
                if vals.len() > 1 { format!("{mean:.digits$} ± {sd:.digits$}") } else { format!("{mean:.digits$}") };
            match p {
                Some(p) => format!("{ours} [{p:.digits$}]"),
                None => ours,
            }
        };
        let env_steps = plan.jobs.iter().find(|j| j.group == c.group).map(|j| j.spec.train.env_steps).unwrap_or(0);
        md += &format!(
            "| {} | {:.2}M | {} | {} | {} | {} |\n",
            c.label,
            env_steps as f64 / 1e6,
            f(per_seed.iter().map(|x| x.reward * scale).collect(), c.paper.reward, 2),
            f(per_seed.iter().map(|x| x.t).collect(), c.paper.t, 2),
            f(per_seed.iter().map(|x| x.col * scale).collect(), c.paper.col, 2),
            f(per_seed.iter().map(|x| x.s).collect(), c.paper.s, 0),
        );
    }
    md += &format!("\n{}\n", plan.note);
    if group_names(plan).len() > 1 {
        let n = o.name.as_str();
        md += &format!("\n![learning curves of every setting, mean and min-max band over seeds](plots/{n}.png)\n");
    }
    Ok(md)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn opts(name: Name) -> Options {
        Options {
            name,
            seeds: 2,
            out: PathBuf::from("/nonexistent"),
            preset: Preset::Fast,
            env_steps: None,
            episodes: 100,
            threads: 2,
            methods: vec![],
            agents: vec![],
            layer0: None,
            shield: None,
            dry_run: true,
            command: String::new(),
        }
    }

    #[test]
    fn plans_have_one_job_per_group_and_seed_and_cells_over_known_groups() {
        for name in [Name::Compare, Name::Transfer, Name::Tasks, Name::Radius, Name::Critic] {
            let p = plan(&opts(name)).unwrap();
            let mut groups: Vec<&str> = p.jobs.iter().map(|j| j.group.as_str()).collect();
            groups.dedup();
            assert_eq!(p.jobs.len(), 2 * groups.len(), "{name:?}");
            let mut keys: Vec<&str> = p.jobs.iter().map(|j| j.key.as_str()).collect();
            keys.sort();
            keys.dedup();
            assert_eq!(keys.len(), p.jobs.len(), "{name:?}: job folders must be distinct");
            assert!(p.cells.iter().all(|c| groups.contains(&c.group.as_str())), "{name:?}");
            for j in &p.jobs {
                j.spec.env.validate().unwrap();
                j.spec.train.validate().unwrap();
            }
        }
        let t = plan(&opts(Name::Compare)).unwrap();
        assert_eq!(t.cells.len(), 36, "12 methods x N = 3, 7, 10");
        assert_eq!(t.cells[0].paper.s, Some(100.0));
        assert!(t
            .jobs
            .iter()
            .any(|j| j.spec.algorithm == crate::algo::AlgorithmKind::Rvdn && j.spec.train.worlds == 1));
        let tr = plan(&opts(Name::Transfer)).unwrap();
        assert!(tr.cells.iter().all(|c| c.test.obstacles_max == 10 && c.per_agent));
        let tasks = plan(&opts(Name::Tasks)).unwrap();
        assert!(tasks.jobs[..6].iter().all(|j| j.group.starts_with("informarl-")), "InforMARL's jobs run first");
        assert!(tasks.cells.iter().any(|c| c.test.task == Task::Coverage && c.test.agents == 7));
        let rad = plan(&opts(Name::Radius)).unwrap();
        assert_eq!(
            rad.cells.iter().map(|c| c.test.sensing_radius).collect::<Vec<_>>(),
            vec![0.1, 0.2, 0.5, 1.0, 2.0, 5.0]
        );
        let cr = plan(&opts(Name::Critic)).unwrap();
        assert_eq!(cr.jobs.iter().filter(|j| j.spec.model.critic_concat_agents == Some(3)).count(), 2);
    }

    #[test]
    fn the_transfer_plan_trains_each_n_with_the_presets_network_and_tests_every_m() {
        let fast = plan(&opts(Name::Transfer)).unwrap();
        assert_eq!(fast.cells.len(), 12);
        assert!(fast.jobs.iter().all(|j| j.spec.model.layer0_agg == policy::Layer0Agg::Sum));
        let tr = plan(&Options { preset: Preset::Transfer, ..opts(Name::Transfer) }).unwrap();
        assert_eq!(tr.cells.len(), 12);
        assert!(tr.jobs.iter().all(|j| j.spec.model.layer0_agg == policy::Layer0Agg::Mean
            && j.spec.env.obstacles_max == 10
            && j.spec.train.env_steps == Preset::Transfer.env_steps(j.spec.env.agents)));
        assert!(tr
            .jobs
            .iter()
            .any(|j| j.spec.env.agents == 3 && j.spec.train.env_steps == crate::config::TRANSFER_ENV_STEPS));
        assert!(tr.jobs.iter().any(|j| j.spec.env.agents == 7 && j.spec.train.env_steps == 5_000_000));
    }

    #[test]
    fn cells_of_different_shields_are_cached_apart() {
        use world_server::shield::ShieldConfig;
        let d = ShieldConfig::default();
        let wide = ShieldConfig { goal_zone: 0.2, ..d };
        assert_eq!(shield_suffix(None), "");
        assert_eq!(shield_suffix(Some(&d)), "--shield");
        let w = shield_suffix(Some(&wide));
        assert!(w.starts_with("--shield-") && w.contains("goal_zone_0.2"), "{w}");
        assert_ne!(w, shield_suffix(Some(&ShieldConfig { patience: 6, ..d })));
    }

    #[test]
    fn compare_takes_a_subset_of_methods_and_agent_counts_with_the_papers_numbers() {
        let o = Options {
            methods: vec![Method::parse("qmix-global").unwrap(), Method::parse("informarl").unwrap()],
            agents: vec![3, 7],
            ..opts(Name::Compare)
        };
        let p = plan(&o).unwrap();
        let labels: Vec<&str> = p.cells.iter().map(|c| c.label.as_str()).collect();
        assert_eq!(
            labels,
            ["QMIX global, N=3", "InforMARL (local), N=3", "QMIX global, N=7", "InforMARL (local), N=7"]
        );
        assert_eq!(p.cells[0].paper.reward, Some(-54.24));
        assert_eq!(p.cells[2].paper.s, Some(0.0));
        let q = p.jobs.iter().find(|j| j.group == "qmix-global-target-n3").unwrap();
        assert_eq!(q.spec.algorithm, crate::algo::AlgorithmKind::Qmix);
        assert!(q.spec.offpolicy.is_some() && q.spec.train.worlds == 128);
        assert!(plan(&Options { methods: o.methods.clone(), ..opts(Name::Tasks) }).is_err());
        assert!(plan(&Options { agents: vec![0], ..opts(Name::Transfer) }).is_err());
        // The shield: Target cells of MAPPO jobs only.
        assert!(plan(&Options { shield: Some(Default::default()), ..opts(Name::Transfer) }).is_ok());
        let e = plan(&Options { shield: Some(Default::default()), ..opts(Name::Tasks) }).err().unwrap();
        assert!(e.contains("target"), "{e}");
        let e = plan(&Options { shield: Some(Default::default()), ..opts(Name::Compare) }).err().unwrap();
        assert!(e.contains("off-policy"), "{e}");
        assert!(Method::parse("qmix-sideways").unwrap_err().contains("rvdn-nbd"));
        // Labels read back, the two-word mode too.
        let m = Method::parse("rqmix-global-no-goals").unwrap();
        assert_eq!(m, Method::OffPolicy(crate::algo::AlgorithmKind::Rqmix, ObsMode::GlobalNoGoals));
        for m in [m, Method::parse("rmappo-nbd").unwrap(), Method::parse("vdn-global").unwrap()] {
            assert_eq!(Method::parse(&m.label()).unwrap(), m);
        }
        assert!(Method::parse("rqmix-no-goals").is_err());
        let ng = Options { methods: vec![m], agents: vec![3], ..opts(Name::Compare) };
        let cell = &plan(&ng).unwrap().cells[0];
        assert_eq!((cell.label.as_str(), cell.paper.s), ("RQMIX global without goals, N=3", Some(28.0)));
        let mean = plan(&Options { layer0: Some(policy::Layer0Agg::Mean), ..opts(Name::Tasks) }).unwrap();
        for j in &mean.jobs {
            let graph = j.spec.source == crate::model::ObsSource::Graph;
            assert_eq!(j.spec.model.layer0_agg == policy::Layer0Agg::Mean, graph, "{}", j.key);
        }
        let tr = plan(&Options { agents: vec![7], ..opts(Name::Transfer) }).unwrap();
        assert_eq!(tr.cells.len(), 4);
        assert_eq!(tr.cells[1].paper.col, Some(0.66));
    }
}
