//! Categorical distribution over the discrete actions, from logits.

use rand::Rng;

/// `out = log_softmax(logits)`.
pub fn log_softmax(logits: &[f32], out: &mut [f32]) {
    let mx = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let lse = mx + logits.iter().map(|l| (l - mx).exp()).sum::<f32>().ln();
    for (o, l) in out.iter_mut().zip(logits) {
        *o = l - lse;
    }
}

/// `out = softmax(logits)`.
pub fn softmax(logits: &[f32], out: &mut [f32]) {
    log_softmax(logits, out);
    out.iter_mut().for_each(|v| *v = v.exp());
}

/// Index of the largest logit (the first on ties): the greedy action (`shm_types::argmax`).
pub use shm_types::argmax;

/// The greedy action (`argmax`) and its log-probability.
pub fn greedy(logits: &[f32]) -> (usize, f32) {
    let mut lp = [0.0f32; 16];
    assert!(logits.len() <= lp.len(), "categorical::greedy: at most 16 actions");
    let lp = &mut lp[..logits.len()];
    log_softmax(logits, lp);
    let a = argmax(logits);
    (a, lp[a])
}

/// Samples an action with probabilities `softmax(logits)` and returns it with its log-probability.
pub fn sample(logits: &[f32], rng: &mut impl Rng) -> (usize, f32) {
    sample_with(logits, rng.random::<f32>())
}

/// Samples by inverse CDF from the uniform draw `u` in `[0, 1)`; returns the action and its log-probability.
pub fn sample_with(logits: &[f32], u: f32) -> (usize, f32) {
    let mut lp = [0.0f32; 16];
    assert!(logits.len() <= lp.len(), "categorical::sample: at most 16 actions");
    let lp = &mut lp[..logits.len()];
    log_softmax(logits, lp);
    let mut acc = 0.0;
    for (i, &l) in lp.iter().enumerate() {
        acc += l.exp();
        if u < acc {
            return (i, l);
        }
    }
    let last = logits.len() - 1;
    (last, lp[last])
}

/// The uniform draw in `[0, 1)` behind the sampled action of `agent` in `world` at
/// `step` of rollout `iteration` of run `seed`: a counter-based hash (SplitMix64
/// finaliser) of the five keys, so that the in-process collector and every agent
/// process draw exactly the same action without sharing a random stream.
pub fn action_uniform(seed: u64, iteration: u64, world: u64, agent: u64, step: u64) -> f32 {
    let mut h = seed ^ 0x6A09_E667_F3BC_C909;
    for k in [iteration, world, agent, step] {
        h = splitmix(h ^ k.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    }
    // 24 random bits -> exactly representable f32 in [0, 1).
    (splitmix(h) >> 40) as f32 * (1.0 / (1u64 << 24) as f32)
}

fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Log-probability of action `a`.
pub fn log_prob(logits: &[f32], a: usize) -> f32 {
    let mx = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    logits[a] - mx - logits.iter().map(|l| (l - mx).exp()).sum::<f32>().ln()
}

/// Entropy `-sum p log p`.
pub fn entropy(logits: &[f32]) -> f32 {
    let mx = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let s: f32 = logits.iter().map(|l| (l - mx).exp()).sum();
    let lse = mx + s.ln();
    -logits.iter().map(|l| ((l - lse).exp()) * (l - lse)).sum::<f32>()
}

/// Adds `coef * d log p(a) / d logits = coef * (onehot(a) - p)` to `dlogits`.
pub fn log_prob_grad(logits: &[f32], a: usize, coef: f32, dlogits: &mut [f32]) {
    let lse = logits[a] - log_prob(logits, a);
    for (i, (d, l)) in dlogits.iter_mut().zip(logits).enumerate() {
        let p = (l - lse).exp();
        *d += coef * ((i == a) as u8 as f32 - p);
    }
}

/// Adds `coef * d H / d logits = -coef * p (log p + H)` to `dlogits`.
pub fn entropy_grad(logits: &[f32], coef: f32, dlogits: &mut [f32]) {
    let h = entropy(logits);
    let lse = logits[0] - log_prob(logits, 0);
    for (d, l) in dlogits.iter_mut().zip(logits) {
        let lp = l - lse;
        *d -= coef * lp.exp() * (lp + h);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::testutil::fd_check;
    use rand::SeedableRng;

    #[test]
    fn sampling_follows_the_probabilities() {
        let logits = [0.0f32, 1.0, -1.0, 2.0, 0.5];
        let mut p = [0.0; 5];
        softmax(&logits, &mut p);
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(4);
        let mut count = [0usize; 5];
        let n = 100_000;
        for _ in 0..n {
            let (a, lp) = sample(&logits, &mut rng);
            assert!((lp - p[a].ln()).abs() < 1e-5);
            count[a] += 1;
        }
        for i in 0..5 {
            assert!((count[i] as f32 / n as f32 - p[i]).abs() < 0.01, "{count:?} vs {p:?}");
        }
        assert_eq!(argmax(&logits), 3);
        let (a, lp) = greedy(&logits);
        assert!(a == 3 && (lp - p[3].ln()).abs() < 1e-5, "{a} {lp}");
    }

    #[test]
    fn entropy_of_uniform_is_ln5_and_gradients_match_finite_differences() {
        assert!((entropy(&[0.3; 5]) - 5f32.ln()).abs() < 1e-6);
        let mut logits = vec![0.2f32, -1.0, 0.7, 1.5, -0.3];
        let mut d = vec![0.0; 5];
        entropy_grad(&logits, 1.0, &mut d);
        fd_check("entropy", &mut logits, &d, 0..5, 1e-3, 1e-3, |l| entropy(l) as f64);
        let mut d = vec![0.0; 5];
        log_prob_grad(&logits, 2, 1.0, &mut d);
        fd_check("log_prob", &mut logits, &d, 0..5, 1e-3, 1e-3, |l| log_prob(l, 2) as f64);
    }

    #[test]
    fn action_uniform_is_uniform_and_key_sensitive() {
        let n = 100_000u64;
        let mut buckets = [0u32; 10];
        for k in 0..n {
            let u = action_uniform(7, k / 1000, k % 1000, 2, 3);
            assert!((0.0..1.0).contains(&u));
            buckets[(u * 10.0) as usize] += 1;
        }
        for b in buckets {
            assert!((b as f64 - 10_000.0).abs() < 500.0, "{buckets:?}");
        }
        let base = action_uniform(1, 2, 3, 4, 5);
        for other in [
            action_uniform(0, 2, 3, 4, 5),
            action_uniform(1, 0, 3, 4, 5),
            action_uniform(1, 2, 0, 4, 5),
            action_uniform(1, 2, 3, 0, 5),
            action_uniform(1, 2, 3, 4, 0),
        ] {
            assert_ne!(base, other);
        }
    }
}
