//! Prints `policy::bench::network` with default options (the trainer's minibatch):
//! `cargo run -p policy --release --example bench_network [-- --json]`.

fn main() {
    let json = std::env::args().any(|a| a == "--json");
    let r = policy::bench::network(&policy::bench::NetworkBenchOpts::default());
    if json {
        println!("{}", serde_json::to_string_pretty(&r).expect("report serialises"));
    } else {
        println!("{}", r.summary());
        for s in &r.shapes {
            println!("  faer {:>4} x {:>5} x {:>6} (x{:>2}): {:6.1} GFLOP/s", s.m, s.k, s.n, s.count, s.gflops);
        }
    }
}
