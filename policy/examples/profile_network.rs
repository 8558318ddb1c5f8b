//! The network's passes of `trainer bench network` alone (actor and critic, forward and
//! backward, 40 pieces of 8 sequences of 10 steps, N = 3, 3 obstacles), without faer's
//! reference timing of the same products, so that a sampling profiler sees only the
//! network:
//!
//! ```text
//! cargo build --release -p policy --example profile_network
//! perf record -e cpu-clock -o net.data target/release/examples/profile_network 40
//! perf report -i net.data --no-children --sort symbol
//! ```
//!
//! The argument is the number of passes (default 30); it prints the mean milliseconds
//! per pass of each of the four stages.
use policy::model::{Actor, ActorCache, Critic, CriticCache, SeqInput};
use policy::ModelConfig;
use rand::SeedableRng;

fn main() {
    let reps: usize = match std::env::args().nth(1).map(|s| s.parse::<usize>()) {
        None => 30,
        Some(Ok(r)) if r > 0 => r,
        _ => {
            eprintln!("usage: profile_network [PASSES]  (PASSES: a whole number of at least 1, default 30)");
            std::process::exit(2);
        }
    };
    let (n, t, c, pc) = (3usize, 10usize, 320usize, 8usize);
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(1);
    let cfg = ModelConfig::default();
    let (actor, critic) = (Actor::new(&cfg), Critic::new(&cfg));
    let (mut pa, mut pcp) = (vec![0.0; actor.num_params()], vec![0.0; critic.num_params()]);
    actor.init(&mut pa, &mut rng);
    critic.init(&mut pcp, &mut rng);
    let (mut ga, mut gc) = (vec![0.0; actor.num_params()], vec![0.0; critic.num_params()]);
    let h = actor.state_dim();
    let pieces: Vec<_> = (0..c)
        .step_by(pc)
        .map(|_| {
            let (obs, graph) =
                policy::testgraph::random_batch(&mut rng, t * pc, n, 3, shm_types::DEFAULT_SENSING_RADIUS);
            (obs, graph, (0..t * pc).map(|s| s < pc).collect::<Vec<bool>>())
        })
        .collect();
    let (h0a, h0c) = (vec![0.0; pc * n * h], vec![0.0; pc * h]);
    let dl = vec![0.01f32; t * pc * n * shm_types::NUM_ACTIONS];
    let dv = vec![0.01f32; t * pc];
    let (mut ca, mut cc) = (ActorCache::default(), CriticCache::default());
    let mut tt = [0.0f64; 4];
    for _ in 0..reps {
        for (obs, graph, reset) in &pieces {
            let xa = SeqInput { t, c: pc, n, obs, graph: Some(graph), reset, h0: &h0a };
            let xc = SeqInput { h0: &h0c, ..xa };
            let t0 = std::time::Instant::now();
            actor.forward(&pa, &mut ca, &xa);
            let t1 = std::time::Instant::now();
            actor.backward(&pa, &mut ca, &dl, &mut ga);
            let t2 = std::time::Instant::now();
            critic.forward(&pcp, &mut cc, &xc);
            let t3 = std::time::Instant::now();
            critic.backward(&pcp, &mut cc, &dv, &mut gc);
            let t4 = std::time::Instant::now();
            tt[0] += (t1 - t0).as_secs_f64();
            tt[1] += (t2 - t1).as_secs_f64();
            tt[2] += (t3 - t2).as_secs_f64();
            tt[3] += (t4 - t3).as_secs_f64();
        }
    }
    println!(
        "ms per pass: af {:.1} ab {:.1} cf {:.1} cb {:.1}",
        tt[0] * 1e3 / reps as f64,
        tt[1] * 1e3 / reps as f64,
        tt[2] * 1e3 / reps as f64,
        tt[3] * 1e3 / reps as f64
    );
}
