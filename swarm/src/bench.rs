//! Latency benchmark with real processes: the bare fan-out cycle (world
//! publishes, N agent processes answer at once: the toy brain with 0 rounds)
//! next to a whole decentralised step (the toy brain with message rounds, or
//! the real policy brain: `agent-proc` without `--toy`), both on the toy world
//! with positions uniform in `s * [-1, 1]^2`, `s = sqrt(N / 3)`: the density of
//! the paper's 3 agents in `[-1, 1]^2` at every N (about two sensed agents
//! each), as a swarm that grows by covering more ground. `--dense` keeps
//! `s = 1` (every agent senses most others: the cost then grows with N).

use std::path::Path;
use std::process::{Child, Command, Stdio};

use crate::stats::Percentiles;
use crate::toy::ToyWorld;
use crate::world::{run_world_server, WorldConfig};

/// Which brain the whole-step measurement runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BenchBrain {
    /// The toy brain with this many message rounds.
    Toy(usize),
    /// The real policy brain (default model: 2 UniMP layers = 3 rounds).
    Policy,
}

/// One benchmark line.
#[derive(Clone, Debug)]
pub struct BenchRow {
    /// Agents N.
    pub agents: usize,
    /// Message rounds of the full step.
    pub rounds: usize,
    /// Bare fan-out cycle: publish -> N actions (us).
    pub bare: Percentiles,
    /// Whole step with `rounds` message rounds (us).
    pub step: Percentiles,
}

impl BenchRow {
    /// The row as one JSON object: `agents`, `step_p50_us`, `bare_p50_us`, and the other percentiles.
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "agents": self.agents,
            "rounds": self.rounds,
            "step_p50_us": self.step.p50,
            "bare_p50_us": self.bare.p50,
            "ratio": self.step.p50 / self.bare.p50.max(1e-9),
            "step_us": self.step,
            "bare_us": self.bare,
        })
    }
}

fn spawn_agents(exe: &Path, run: &str, n: usize, brain: BenchBrain) -> Result<Vec<Child>, String> {
    let mut extra: Vec<String> = match brain {
        BenchBrain::Toy(r) => vec!["--toy".into(), "--rounds".into(), r.to_string()],
        BenchBrain::Policy => vec![],
    };
    extra.extend(["--message-deadline-ms".into(), (500 + 10 * n).to_string()]);
    extra.extend(["--startup-timeout-s".into(), (30 + n / 2).to_string()]);
    (0..n)
        .map(|i| {
            Command::new(exe)
                .args(["--run", run, "--agent", &i.to_string()])
                .args(&extra)
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .map_err(|e| format!("starting {}: {e}", exe.display()))
        })
        .collect()
}

fn one(exe: &Path, n: usize, brain: BenchBrain, episodes: u64, dense: bool) -> Result<Percentiles, String> {
    let tag = match brain {
        BenchBrain::Toy(r) => format!("r{r}"),
        BenchBrain::Policy => "p".into(),
    };
    let run = format!("bench{}n{n}{tag}", std::process::id());
    let mut children = spawn_agents(exe, &run, n, brain)?;
    let scale = if dense { 1.0 } else { (n as f32 / 3.0).sqrt().max(1.0) };
    let mut sim = ToyWorld::new(1, n, 3, 25, 11).with_scale(scale);
    let mut cfg = WorldConfig::new(&run, episodes).scaled_for(n);
    cfg.step_deadline = core::time::Duration::from_millis(2000 + 20 * n as u64);
    let res = run_world_server(&crate::Ipc::new(), &cfg, &mut sim);
    // The agents end with the world's shutdown; a wait with a deadline, then a kill (also at once
    // when this process was asked to stop), so a bench that was interrupted or went wrong never
    // hangs on its children.
    let stop_by = std::time::Instant::now() + core::time::Duration::from_secs(10 + n as u64 / 8);
    for c in children.iter_mut() {
        loop {
            match c.try_wait() {
                Ok(None) => {}
                Ok(Some(_)) | Err(_) => break,
            }
            if crate::runtime::termination_requested() || std::time::Instant::now() >= stop_by {
                let _ = c.kill();
                let _ = c.wait();
                break;
            }
            std::thread::sleep(core::time::Duration::from_millis(20));
        }
    }
    if let Ok(r) = crate::runtime::Run::new(&run) {
        let _ = r.cleanup::<iceoryx2::prelude::ipc::Service>();
    }
    let rep = res.map_err(|e| e.to_string())?;
    if !rep.faults.is_empty() {
        eprintln!("bench N={n} {brain:?}: {} faults (first {:?})", rep.faults.len(), rep.faults[0]);
    }
    Ok(rep.latency_us)
}

/// Runs, for each N in `agents`, `steps` steps of the bare cycle and of the
/// whole step with `brain`, spawning `agent_exe` processes; `dense` keeps every
/// N in `[-1, 1]^2`. `each` sees every row as soon as it is measured.
pub fn run_bench(
    agent_exe: &Path,
    agents: &[usize],
    steps: usize,
    brain: BenchBrain,
    dense: bool,
    mut each: impl FnMut(&BenchRow),
) -> Result<Vec<BenchRow>, String> {
    let episodes = steps.div_ceil(25).max(1) as u64;
    let rounds = match brain {
        BenchBrain::Toy(r) => r,
        BenchBrain::Policy => 3,
    };
    let mut rows = Vec::new();
    for &n in agents {
        let bare = one(agent_exe, n, BenchBrain::Toy(0), episodes, dense)?;
        if crate::runtime::termination_requested() {
            return Err(format!("interrupted while measuring N = {n}"));
        }
        let step = one(agent_exe, n, brain, episodes, dense)?;
        if crate::runtime::termination_requested() {
            return Err(format!("interrupted while measuring N = {n}"));
        }
        let row = BenchRow { agents: n, rounds, bare, step };
        each(&row);
        rows.push(row);
    }
    Ok(rows)
}

/// The benchmark table as text.
pub fn format_rows(rows: &[BenchRow]) -> String {
    let mut s = String::from(
        "    N | bare fan-out cycle (us)         | whole step (us)                 | step/bare\n      |   p50     p90     p99     max   |   p50     p90     p99     max   |  (p50)\n",
    );
    for r in rows {
        s += &format!(
            "{:5} | {:6.1} {:7.1} {:7.1} {:7.1} | {:6.1} {:7.1} {:7.1} {:7.1} | {:5.2}  ({} rounds, {} steps)\n",
            r.agents,
            r.bare.p50,
            r.bare.p90,
            r.bare.p99,
            r.bare.max,
            r.step.p50,
            r.step.p90,
            r.step.p99,
            r.step.max,
            r.step.p50 / r.bare.p50.max(1e-9),
            r.rounds,
            r.step.n
        );
    }
    s
}
