//! Speed of the network on a minibatch the trainer really uses, next to faer's own matmul
//! rate on the same products. Wired by the trainer as `trainer bench network [--json]`.
//!
//! Minibatch: `worlds` x `steps` world-steps of random Target graphs cut into chunks of
//! `chunk` steps (default 128 x 25 in chunks of 10: C = 320 sequences, T = 10, N = 3,
//! 9600 agent-steps), actor and critic forward + backward, one thread, in passes of
//! `piece_chunks` sequences each as the trainer's update runs a large minibatch
//! (0: the whole minibatch in one pass).

use crate::config::ModelConfig;
use crate::model::{Actor, ActorCache, Critic, CriticCache, SeqInput};
use crate::ops;
use crate::testgraph::random_batch;
use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, Par};
use rand::SeedableRng;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// What to measure.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default)]
pub struct NetworkBenchOpts {
    /// Agents per world (N).
    pub agents: usize,
    /// Obstacles per world.
    pub obstacles: usize,
    /// Parallel worlds of a rollout.
    pub worlds: usize,
    /// Steps per rollout.
    pub steps: usize,
    /// Recurrent chunk length T (the minibatch has worlds * steps / chunk sequences).
    pub chunk: usize,
    /// Sequences per forward+backward pass (the trainer's gradient pieces; 0: all C at once).
    pub piece_chunks: usize,
    /// Timed repetitions (the median is reported).
    pub reps: usize,
    /// Seed of the random graphs and weights.
    pub seed: u64,
    /// Network architecture.
    pub model: ModelConfig,
    /// Also time faer alone on the network's products (`matmul_gflops`, `shapes`);
    /// off, only the network runs, for a profiler.
    pub matmul_reference: bool,
}

impl Default for NetworkBenchOpts {
    fn default() -> Self {
        NetworkBenchOpts {
            agents: 3,
            obstacles: 3,
            worlds: 128,
            steps: 25,
            chunk: 10,
            piece_chunks: 0,
            reps: 7,
            seed: 1,
            model: ModelConfig::default(),
            matmul_reference: true,
        }
    }
}

/// faer's rate on one product shape.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct MatmulShape {
    /// `(m x k) * (k x n)`.
    pub m: usize,
    /// Inner dimension.
    pub k: usize,
    /// Columns of the result.
    pub n: usize,
    /// How often the network performs this product per actor+critic forward+backward.
    pub count: usize,
    /// faer's median GFLOP/s on it (column-major operands, `Par::Seq`).
    pub gflops: f64,
}

/// Results (medians over `reps`).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct NetworkBenchReport {
    /// Agent-steps per second through actor + critic, forward + backward.
    pub samples_per_s: f64,
    /// Achieved GFLOP/s of actor + critic forward + backward (counted FLOPs of matmuls and
    /// elementwise work / median time).
    pub gflops: f64,
    /// faer's GFLOP/s on the same list of products the network runs, each timed alone
    /// (median over the repetitions; 0 without [`NetworkBenchOpts::matmul_reference`]).
    pub matmul_gflops: f64,
    /// `gflops / matmul_gflops` of each repetition, network and faer timed one after the
    /// other, median over the repetitions (0 without the reference): the share of faer's
    /// rate the network reaches, steadier on a shared host than the quotient of the two
    /// medians.
    pub ratio: f64,
    /// Achieved GFLOP/s of the backward passes alone (actor + critic).
    pub backward_gflops: f64,
    /// Agent-steps in the minibatch (T * C * N).
    pub samples: usize,
    /// Sequence length T.
    pub t: usize,
    /// Sequences C.
    pub c: usize,
    /// Sequences per pass (C when the minibatch runs in one pass).
    pub piece_chunks: usize,
    /// Agents N.
    pub n: usize,
    /// Edges of the minibatch graph.
    pub edges: usize,
    /// Median milliseconds: actor forward.
    pub actor_forward_ms: f64,
    /// Median milliseconds: actor backward.
    pub actor_backward_ms: f64,
    /// Median milliseconds: critic forward.
    pub critic_forward_ms: f64,
    /// Median milliseconds: critic backward.
    pub critic_backward_ms: f64,
    /// Counted GFLOP per actor+critic forward.
    pub forward_gflop: f64,
    /// Counted GFLOP per actor+critic backward.
    pub backward_gflop: f64,
    /// Of the counted FLOPs, the share done in matmuls.
    pub matmul_share: f64,
    /// faer's rate per distinct product shape.
    pub shapes: Vec<MatmulShape>,
}

/// faer's reference on one product shape of the network: operands, and the seconds per
/// product of each timing.
struct ShapeRef {
    /// `[m, k, n]`: `(m x k) * (k x n)`.
    dims: [usize; 3],
    /// How often the network performs this product per pass.
    count: usize,
    a: Mat<f32>,
    b: Mat<f32>,
    out: Mat<f32>,
    /// FLOPs of one product.
    flop: f64,
    /// Products per timing (about 2e7 FLOPs, so that small shapes time above the clock's grain).
    inner: usize,
    times: Vec<f64>,
}

impl ShapeRef {
    fn new([m, k, n]: [usize; 3]) -> Self {
        let flop = 2.0 * (m * k * n) as f64;
        ShapeRef {
            dims: [m, k, n],
            count: 1,
            a: Mat::<f32>::from_fn(m, k, |i, j| ((i * 7 + j * 3) % 11) as f32 * 0.1),
            b: Mat::<f32>::from_fn(k, n, |i, j| ((i * 5 + j) % 13) as f32 * 0.1),
            out: Mat::<f32>::zeros(m, n),
            flop,
            inner: ((2e7 / flop.max(1.0)) as usize).clamp(1, 10_000),
            times: vec![],
        }
    }

    /// Times `inner` products, records and returns the seconds per product.
    fn time(&mut self) -> f64 {
        let t0 = Instant::now();
        for _ in 0..self.inner {
            matmul(self.out.as_mut(), Accum::Replace, self.a.as_ref(), self.b.as_ref(), 1.0f32, Par::Seq);
        }
        let ts = t0.elapsed().as_secs_f64() / self.inner as f64;
        self.times.push(ts);
        ts
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

/// Runs the benchmark (takes a few seconds).
pub fn network(opts: &NetworkBenchOpts) -> NetworkBenchReport {
    let (n, t) = (opts.agents.max(1), opts.chunk.max(1));
    let c = (opts.worlds * opts.steps / t).max(1);
    let pc = if opts.piece_chunks == 0 { c } else { opts.piece_chunks.min(c) };
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(opts.seed);
    let cfg = &opts.model;
    let (actor, critic) = (Actor::new(cfg), Critic::new(cfg));
    let (mut pa, mut pc_params) = (vec![0.0; actor.num_params()], vec![0.0; critic.num_params()]);
    actor.init(&mut pa, &mut rng);
    critic.init(&mut pc_params, &mut rng);
    let (mut ga, mut gc) = (vec![0.0; actor.num_params()], vec![0.0; critic.num_params()]);
    let h = actor.state_dim();
    // The minibatch as passes of `pc` sequences each (the last may be shorter); each its
    // own graphs and reset flags, and output gradients sliced from one buffer per kind.
    let pieces: Vec<(usize, Vec<f32>, shm_types::GraphBatch, Vec<bool>)> = (0..c)
        .step_by(pc)
        .map(|c0| {
            let cp = pc.min(c - c0);
            let (obs, graph) = random_batch(&mut rng, t * cp, n, opts.obstacles, shm_types::DEFAULT_SENSING_RADIUS);
            (cp, obs, graph, (0..t * cp).map(|s| s < cp).collect())
        })
        .collect();
    let rows = t * c * n;
    let edges: usize = pieces.iter().map(|p| p.2.edges()).sum();
    let (h0a, h0c) = (vec![0.0; pc * n * h], vec![0.0; pc * h]);
    let dlogits = vec![0.01f32; t * pc * n * shm_types::NUM_ACTIONS];
    let dvalues = vec![0.01f32; t * pc];
    let (mut ca, mut cc) = (ActorCache::default(), CriticCache::default());
    let timed = |f: &mut dyn FnMut()| {
        let t0 = Instant::now();
        f();
        t0.elapsed().as_secs_f64()
    };
    // One forward + backward of actor and critic over every piece; adds each stage's
    // seconds to `times` and the counted forward / backward FLOPs to `flops`.
    let mut pass = |times: &mut [f64; 4], flops: &mut [u64; 2]| {
        for (cp, obs, graph, reset) in &pieces {
            let cp = *cp;
            let xa = SeqInput { t, c: cp, n, obs, graph: Some(graph), reset, h0: &h0a[..cp * n * h] };
            let xc = SeqInput { h0: &h0c[..cp * h], ..xa };
            let (dl, dv) = (&dlogits[..t * cp * n * shm_types::NUM_ACTIONS], &dvalues[..t * cp]);
            times[0] += timed(&mut || actor.forward(&pa, &mut ca, &xa));
            flops[0] += ops::flops_take();
            times[1] += timed(&mut || actor.backward(&pa, &mut ca, dl, &mut ga));
            flops[1] += ops::flops_take();
            times[2] += timed(&mut || critic.forward(&pc_params, &mut cc, &xc));
            flops[0] += ops::flops_take();
            times[3] += timed(&mut || critic.backward(&pc_params, &mut cc, dv, &mut gc));
            flops[1] += ops::flops_take();
        }
    };

    // Warm-up pass: grows the caches, counts FLOPs, records the matmul shapes.
    ops::flops_take();
    ops::record_shapes(true);
    let mut flops = [0u64; 2];
    pass(&mut [0.0; 4], &mut flops);
    let [fwd_flops, bwd_flops] = flops;
    let shapes = ops::take_shapes();
    ops::record_shapes(false);

    // faer alone on the same products (none without the reference): one entry per
    // distinct shape, with its operands and how many products one timing runs.
    let mut refs: Vec<ShapeRef> = vec![];
    for &[m, k, n] in shapes.iter().filter(|_| opts.matmul_reference) {
        match refs.iter_mut().find(|r| r.dims == [m, k, n]) {
            Some(r) => r.count += 1,
            None => refs.push(ShapeRef::new([m, k, n])),
        }
    }
    let mm_counted: f64 = shapes.iter().map(|[m, k, n]| 2.0 * (m * k * n) as f64).sum();
    let all_flops = (fwd_flops + bwd_flops) as f64;

    // Timed repetitions: each one network pass, then faer on every shape, so that the two
    // rates of a repetition come from the same seconds of the host (on a shared host the
    // rate drifts by a quarter within a minute; timed apart, their ratio drifted with it).
    let (mut af, mut ab, mut cf, mut cb) = (vec![], vec![], vec![], vec![]);
    let (mut mm_rates, mut ratios) = (vec![], vec![]);
    for _ in 0..opts.reps.max(1) {
        let mut times = [0.0f64; 4];
        pass(&mut times, &mut [0; 2]);
        af.push(times[0]);
        ab.push(times[1]);
        cf.push(times[2]);
        cb.push(times[3]);
        if refs.is_empty() {
            continue;
        }
        let mm_time: f64 = refs.iter_mut().map(|r| r.time() * r.count as f64).sum();
        let rate = mm_counted / mm_time / 1e9;
        mm_rates.push(rate);
        ratios.push(all_flops / times.iter().sum::<f64>() / 1e9 / rate);
    }
    ops::flops_take();
    let (af, ab, cf, cb) = (median(af), median(ab), median(cf), median(cb));
    let total = af + ab + cf + cb;
    let per_shape = refs
        .into_iter()
        .map(|r| {
            let [m, k, n] = r.dims;
            MatmulShape { m, k, n, count: r.count, gflops: r.flop / median(r.times) / 1e9 }
        })
        .collect();
    NetworkBenchReport {
        samples_per_s: rows as f64 / total,
        gflops: all_flops / total / 1e9,
        matmul_gflops: if mm_rates.is_empty() { 0.0 } else { median(mm_rates) },
        ratio: if ratios.is_empty() { 0.0 } else { median(ratios) },
        backward_gflops: bwd_flops as f64 / (ab + cb) / 1e9,
        samples: rows,
        t,
        c,
        piece_chunks: pc,
        n,
        edges,
        actor_forward_ms: af * 1e3,
        actor_backward_ms: ab * 1e3,
        critic_forward_ms: cf * 1e3,
        critic_backward_ms: cb * 1e3,
        forward_gflop: fwd_flops as f64 / 1e9,
        backward_gflop: bwd_flops as f64 / 1e9,
        matmul_share: mm_counted / all_flops,
        shapes: per_shape,
    }
}

impl NetworkBenchReport {
    /// A few human-readable lines.
    pub fn summary(&self) -> String {
        format!(
            "network bench: T={} x C={} x N={} = {} agent-steps, {} edges, in passes of {} sequences\n\
             actor fwd {:.1} ms, bwd {:.1} ms; critic fwd {:.1} ms, bwd {:.1} ms (medians)\n\
             {:.0} samples/s (actor+critic fwd+bwd), {:.2} GFLOP/s overall, backward {:.2} GFLOP/s\n\
             faer matmul on the same products: {}; matmul share of FLOPs {:.0}%",
            self.t,
            self.c,
            self.n,
            self.samples,
            self.edges,
            self.piece_chunks,
            self.actor_forward_ms,
            self.actor_backward_ms,
            self.critic_forward_ms,
            self.critic_backward_ms,
            self.samples_per_s,
            self.gflops,
            self.backward_gflops,
            if self.matmul_gflops > 0.0 {
                format!(
                    "{:.2} GFLOP/s (network / faer, timed in the same repetitions: {:.2})",
                    self.matmul_gflops, self.ratio
                )
            } else {
                "not measured".into()
            },
            self.matmul_share * 100.0
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiny_bench_reports_consistent_figures() {
        let r = network(&NetworkBenchOpts { worlds: 4, steps: 10, reps: 1, ..Default::default() });
        assert_eq!((r.t, r.c, r.n, r.samples), (10, 4, 3, 120));
        assert!(r.samples_per_s > 0.0 && r.gflops > 0.0 && r.matmul_gflops > 0.0);
        assert!(r.matmul_share > 0.0 && r.matmul_share < 1.0);
        assert!(!r.shapes.is_empty());
        assert_eq!(r.piece_chunks, 4);
        // One repetition: its ratio is the quotient of the two rates it reports.
        assert!(
            (r.ratio - r.gflops / r.matmul_gflops).abs() < 1e-9 * r.ratio,
            "{} {}",
            r.ratio,
            r.gflops / r.matmul_gflops
        );
        // In passes of 3 sequences (3 + 1): the same minibatch size, two passes' products.
        let p = network(&NetworkBenchOpts { worlds: 4, steps: 10, reps: 1, piece_chunks: 3, ..Default::default() });
        assert_eq!((p.t, p.c, p.n, p.samples, p.piece_chunks), (10, 4, 3, 120, 3));
        assert!(p.gflops > 0.0 && p.matmul_gflops > 0.0 && p.edges > 0);
        assert!(p.shapes.iter().map(|s| s.count).sum::<usize>() > r.shapes.iter().map(|s| s.count).sum::<usize>());
        // Without faer's reference: the network's own figures only.
        let q =
            network(&NetworkBenchOpts { worlds: 4, steps: 10, reps: 1, matmul_reference: false, ..Default::default() });
        assert!(q.gflops > 0.0 && q.samples_per_s > 0.0);
        assert_eq!((q.matmul_gflops, q.ratio, q.shapes.len()), (0.0, 0.0, 0));
    }
}
