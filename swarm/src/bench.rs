//! Latency benchmark with real processes: the bare fan-out cycle (world
//! publishes, N agent processes answer at once: the toy brain with 0 rounds)
//! next to a whole decentralised step (the toy brain with message rounds).

use std::path::Path;
use std::process::{Child, Command, Stdio};

use iceoryx2::prelude::ipc;

use crate::stats::Percentiles;
use crate::toy::ToyWorld;
use crate::world::{run_world_server, WorldConfig};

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

fn spawn_agents(exe: &Path, run: &str, n: usize, rounds: usize) -> Result<Vec<Child>, String> {
    (0..n)
        .map(|i| {
            Command::new(exe)
                .args(["--run", run, "--agent", &i.to_string(), "--toy", "--rounds", &rounds.to_string()])
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .map_err(|e| format!("starting {}: {e}", exe.display()))
        })
        .collect()
}

fn one(exe: &Path, n: usize, rounds: usize, episodes: u64) -> Result<Percentiles, String> {
    let run = format!("bench{}n{n}r{rounds}", std::process::id());
    let mut children = spawn_agents(exe, &run, n, rounds)?;
    let mut sim = ToyWorld::new(1, n, 3, 25, 11);
    let mut cfg = WorldConfig::new(&run, episodes);
    cfg.step_deadline = core::time::Duration::from_secs(2);
    let res = run_world_server::<ipc::Service, _>(&cfg, &mut sim);
    for c in children.iter_mut() {
        let _ = c.wait();
    }
    let rep = res.map_err(|e| e.to_string())?;
    if !rep.faults.is_empty() {
        eprintln!("bench N={n} rounds={rounds}: {} faults (first {:?})", rep.faults.len(), rep.faults[0]);
    }
    Ok(rep.latency_us)
}

/// Runs, for each N in `agents`, `steps` steps of the bare cycle and of the
/// full step with `rounds` rounds, spawning `agent_exe --toy` processes.
pub fn run_bench(agent_exe: &Path, agents: &[usize], steps: usize, rounds: usize) -> Result<Vec<BenchRow>, String> {
    let episodes = steps.div_ceil(25).max(1) as u64;
    let mut rows = Vec::new();
    for &n in agents {
        let bare = one(agent_exe, n, 0, episodes)?;
        let step = one(agent_exe, n, rounds, episodes)?;
        rows.push(BenchRow { agents: n, rounds, bare, step });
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
