//! Prints `policy::bench::network` with default options (the trainer's whole rollout as one
//! batch): `cargo run -p policy --release --example bench_network [-- --json] [-- --minibatch]`.
//! `--minibatch` times one paper minibatch instead (4 chunks of 10 steps, 120 agent-steps,
//! 301 repetitions), where per-call overheads rather than arithmetic dominate.
//! `--reps N` sets the timed repetitions (more make the network dominate a profile);
//! `--piece-chunks K` runs the minibatch in passes of K sequences (the trainer's update uses 8).
//! `--no-reference` skips faer's own timing of the same products, so that a sampling
//! profiler sees the network alone:
//! `cargo build --release -p policy --example bench_network`, then
//! `perf record -e cpu-clock target/release/examples/bench_network --reps 40 --piece-chunks 8 --no-reference`.

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let json = args.iter().any(|a| a == "--json");
    let mut opts = policy::bench::NetworkBenchOpts {
        matmul_reference: !args.iter().any(|a| a == "--no-reference"),
        ..Default::default()
    };
    if args.iter().any(|a| a == "--minibatch") {
        opts = policy::bench::NetworkBenchOpts { worlds: 4, steps: 10, chunk: 10, reps: 301, ..opts };
    }
    for (flag, field) in [("--reps", &mut opts.reps), ("--piece-chunks", &mut opts.piece_chunks)] {
        if let Some(n) = args.iter().position(|a| a == flag).and_then(|i| args.get(i + 1)) {
            match n.parse() {
                Ok(n) => *field = n,
                Err(_) => {
                    eprintln!("error: {flag} {n:?}: expected a whole number");
                    std::process::exit(2);
                }
            }
        }
    }
    let r = policy::bench::network(&opts);
    if json {
        println!("{}", serde_json::to_string_pretty(&r).expect("report serialises"));
    } else {
        println!("{}", r.summary());
        for s in &r.shapes {
            println!("  faer {:>4} x {:>5} x {:>6} (x{:>2}): {:6.1} GFLOP/s", s.m, s.k, s.n, s.count, s.gflops);
        }
    }
}
