//! The PPO losses and their gradients with respect to the network outputs
//! (logits, values). The network's own backward takes it from there.

use shm_types::NUM_ACTIONS;

/// Statistics of one minibatch's actor loss.
#[derive(Clone, Copy, Debug, Default)]
pub struct PolicyStats {
    /// Clipped surrogate loss, `-mean(min(r A, clip(r) A))`.
    pub policy_loss: f32,
    /// Mean entropy of the action distributions.
    pub entropy: f32,
    /// Mean of `old_logp - new_logp` (a cheap KL estimate).
    pub approx_kl: f32,
    /// Fraction of samples whose ratio left `[1 - clip, 1 + clip]`.
    pub clip_frac: f32,
    /// Shield distillation: `coef * mean(-log p(target))` over all samples (a sample
    /// without a target adds 0); 0 when the run does not distil.
    pub distill_loss: f32,
    /// Shield distillation: fraction of samples with a target (the shield would have
    /// replaced the greedy action).
    pub distill_frac: f32,
}

impl PolicyStats {
    /// Adds `w` times `o`, field by field (weighted means over parts of a minibatch).
    pub fn add_scaled(&mut self, o: &PolicyStats, w: f32) {
        self.policy_loss += w * o.policy_loss;
        self.entropy += w * o.entropy;
        self.approx_kl += w * o.approx_kl;
        self.clip_frac += w * o.clip_frac;
        self.distill_loss += w * o.distill_loss;
        self.distill_frac += w * o.distill_frac;
    }
}

/// Actor loss `L = -mean(min(r A, clip(r, 1-eps, 1+eps) A)) - ent_coef * mean(H)`
/// over `M` samples, and `dL/dlogits` into `dlogits` `[M, 5]`.
///
/// `logits [M, 5]`, `actions [M]`, `old_logp [M]`, `adv [M]`.
pub fn policy_loss(
    logits: &[f32],
    actions: &[u8],
    old_logp: &[f32],
    adv: &[f32],
    clip: f32,
    ent_coef: f32,
    dlogits: &mut [f32],
) -> PolicyStats {
    const A: usize = NUM_ACTIONS;
    let m = actions.len();
    let inv_m = 1.0 / m as f32;
    let mut st = PolicyStats::default();
    // One exponential per logit and one for the ratio (the crate's branch-free `exp`, which
    // inlines and vectorises, instead of libm's `expf` called 16 times per sample):
    // p_k = e_k / sum e, log p_k = z_k - (max + ln sum e).
    for s in 0..m {
        let z: &[f32; A] = logits[s * A..(s + 1) * A].try_into().expect("logits [M, 5]");
        let mx = z.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let mut e = [0.0f32; A];
        for k in 0..A {
            e[k] = policy::ops::exp(z[k] - mx);
        }
        let sum = e.iter().sum::<f32>();
        let lse = mx + sum.ln();
        let inv_sum = 1.0 / sum;
        let (mut lp, mut p) = ([0.0f32; A], [0.0f32; A]);
        for k in 0..A {
            lp[k] = z[k] - lse;
            p[k] = e[k] * inv_sum;
        }
        let a = actions[s] as usize;
        let ratio = policy::ops::exp(lp[a] - old_logp[s]);
        let surr1 = ratio * adv[s];
        let clipped = ratio.clamp(1.0 - clip, 1.0 + clip);
        let surr2 = clipped * adv[s];
        // d(-min(surr1, surr2))/dlogp: the unclipped branch carries gradient
        // r A; the clipped one is constant in the parameters.
        let dlogp = if surr1 <= surr2 { -adv[s] * ratio } else { 0.0 };
        st.policy_loss -= surr1.min(surr2);
        st.approx_kl += old_logp[s] - lp[a];
        if (ratio - 1.0).abs() > clip {
            st.clip_frac += 1.0;
        }
        let mut h = 0.0;
        for k in 0..A {
            h -= p[k] * lp[k];
        }
        st.entropy += h;
        let d = &mut dlogits[s * A..(s + 1) * A];
        for k in 0..A {
            let onehot = if k == a { 1.0 } else { 0.0 };
            // dlogp_a/dz_k = 1[k=a] - p_k;  dH/dz_k = -p_k (log p_k + H)
            let dh = -p[k] * (lp[k] + h);
            d[k] = (dlogp * (onehot - p[k]) - ent_coef * dh) * inv_m;
        }
    }
    st.policy_loss *= inv_m;
    st.entropy *= inv_m;
    st.approx_kl *= inv_m;
    st.clip_frac *= inv_m;
    st
}

/// A sample of [`distill_loss`] without a target.
pub const NO_TARGET: u8 = u8::MAX;

/// Shield distillation: adds `L = coef * mean_s(-log p_s(target_s))` to the actor loss
/// over `M` samples, a sample whose target is [`NO_TARGET`] adding 0, and `dL/dlogits`
/// to `dlogits` `[M, 5]`; sets `st.distill_loss` and `st.distill_frac`.
///
/// `logits [M, 5]`, `targets [M]`. `d(-log p_a)/dz_k = p_k - 1[k = a]`.
pub fn distill_loss(logits: &[f32], targets: &[u8], coef: f32, dlogits: &mut [f32], st: &mut PolicyStats) {
    const A: usize = NUM_ACTIONS;
    let m = targets.len();
    let inv_m = 1.0 / m as f32;
    let (mut loss, mut count) = (0.0f32, 0usize);
    let mut lp = [0.0f32; A];
    for s in 0..m {
        let a = targets[s];
        if a == NO_TARGET {
            continue;
        }
        let a = a as usize;
        policy::categorical::log_softmax(&logits[s * A..(s + 1) * A], &mut lp);
        loss -= lp[a];
        count += 1;
        let d = &mut dlogits[s * A..(s + 1) * A];
        for k in 0..A {
            let onehot = if k == a { 1.0 } else { 0.0 };
            d[k] += coef * (lp[k].exp() - onehot) * inv_m;
        }
    }
    st.distill_loss = coef * loss * inv_m;
    st.distill_frac = count as f32 * inv_m;
}

/// Huber loss with threshold `delta` (quadratic inside, linear outside) and its derivative.
#[inline]
pub fn huber(e: f32, delta: f32) -> (f32, f32) {
    if e.abs() <= delta {
        (0.5 * e * e, e)
    } else {
        (delta * (e.abs() - 0.5 * delta), delta * e.signum())
    }
}

/// Clipped value loss `coef * mean(max(huber(R - V), huber(R - V_clip)))`,
/// `V_clip = V_old + clamp(V - V_old, -clip, clip)`, over `M` values, all in
/// normalised units; `dL/dV` into `dvalues`. Returns the loss.
pub fn value_loss(
    values: &[f32],
    old_values: &[f32],
    returns: &[f32],
    clip: f32,
    delta: f32,
    coef: f32,
    dvalues: &mut [f32],
) -> f32 {
    let m = values.len();
    let scale = coef / m as f32;
    let mut loss = 0.0;
    for s in 0..m {
        let dv = values[s] - old_values[s];
        let inside = dv.abs() <= clip;
        let v_clip = old_values[s] + dv.clamp(-clip, clip);
        let (l_orig, g_orig) = huber(returns[s] - values[s], delta);
        let (l_clip, g_clip) = huber(returns[s] - v_clip, delta);
        // d huber(R - V)/dV = -huber'(R - V); the clipped branch moves with V only inside the clip range.
        let (l, g) = if l_orig >= l_clip { (l_orig, -g_orig) } else { (l_clip, if inside { -g_clip } else { 0.0 }) };
        loss += l;
        dvalues[s] = g * scale;
    }
    loss * scale
}

#[cfg(test)]
mod tests {
    use super::*;
    use policy::categorical::log_softmax;
    use rand::{Rng, SeedableRng};

    fn total_policy(logits: &[f32], actions: &[u8], old: &[f32], adv: &[f32]) -> f64 {
        let mut d = vec![0.0; logits.len()];
        let st = policy_loss(logits, actions, old, adv, 0.2, 0.01, &mut d);
        st.policy_loss as f64 - 0.01 * st.entropy as f64
    }

    #[test]
    fn policy_gradient_matches_finite_differences() {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(3);
        let m = 16;
        let logits: Vec<f32> = (0..m * NUM_ACTIONS).map(|_| rng.random_range(-2.0..2.0)).collect();
        let actions: Vec<u8> = (0..m).map(|_| rng.random_range(0..NUM_ACTIONS as u8)).collect();
        let mut lp = [0.0; NUM_ACTIONS];
        // Old log-probs near the current ones so that some ratios fall inside, some outside the clip range.
        let old: Vec<f32> = (0..m)
            .map(|s| {
                log_softmax(&logits[s * 5..s * 5 + 5], &mut lp);
                lp[actions[s] as usize] + rng.random_range(-0.5..0.5)
            })
            .collect();
        let adv: Vec<f32> = (0..m).map(|_| rng.random_range(-2.0..2.0)).collect();
        let mut d = vec![0.0; logits.len()];
        policy_loss(&logits, &actions, &old, &adv, 0.2, 0.01, &mut d);
        let h = 1e-3;
        for k in 0..logits.len() {
            let (mut p, mut q) = (logits.clone(), logits.clone());
            p[k] += h;
            q[k] -= h;
            let fd =
                (total_policy(&p, &actions, &old, &adv) - total_policy(&q, &actions, &old, &adv)) / (2.0 * h as f64);
            assert!((fd - d[k] as f64).abs() < 2e-3, "logit {k}: fd {fd} vs {}", d[k]);
        }
    }

    #[test]
    fn distill_gradient_matches_finite_differences() {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(5);
        let m = 16;
        let logits: Vec<f32> = (0..m * NUM_ACTIONS).map(|_| rng.random_range(-2.0..2.0)).collect();
        // About a third of the samples without a target.
        let targets: Vec<u8> = (0..m)
            .map(|_| if rng.random_bool(0.3) { NO_TARGET } else { rng.random_range(0..NUM_ACTIONS as u8) })
            .collect();
        let coef = 1.7;
        let f = |z: &[f32]| {
            let (mut d, mut st) = (vec![0.0; z.len()], PolicyStats::default());
            distill_loss(z, &targets, coef, &mut d, &mut st);
            st.distill_loss as f64
        };
        let (mut d, mut st) = (vec![0.0; logits.len()], PolicyStats::default());
        distill_loss(&logits, &targets, coef, &mut d, &mut st);
        let with_target = targets.iter().filter(|&&a| a != NO_TARGET).count();
        assert!(with_target > 0 && with_target < m);
        assert_eq!(st.distill_frac, with_target as f32 / m as f32);
        let h = 1e-3;
        for k in 0..logits.len() {
            let (mut p, mut q) = (logits.clone(), logits.clone());
            p[k] += h;
            q[k] -= h;
            let fd = (f(&p) - f(&q)) / (2.0 * h as f64);
            assert!((fd - d[k] as f64).abs() < 2e-3, "logit {k}: fd {fd} vs {}", d[k]);
            if targets[k / NUM_ACTIONS] == NO_TARGET {
                assert_eq!(d[k], 0.0, "a sample without a target has no gradient");
            }
        }
    }

    #[test]
    fn value_gradient_matches_finite_differences() {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(4);
        let m = 64;
        let v: Vec<f32> = (0..m).map(|_| rng.random_range(-3.0..3.0)).collect();
        let old: Vec<f32> = v.iter().map(|x| x + rng.random_range(-0.5..0.5)).collect();
        let ret: Vec<f32> = (0..m).map(|_| rng.random_range(-30.0..30.0)).collect();
        let mut d = vec![0.0; m];
        value_loss(&v, &old, &ret, 0.2, 10.0, 1.0, &mut d);
        // The loss is a mean of independent per-sample terms: check each term on its own
        // (one-sample calls), so that f32 rounding of the others does not swamp the difference.
        let f = |k: usize, vk: f32| {
            let mut s = [0.0];
            value_loss(&[vk], &old[k..k + 1], &ret[k..k + 1], 0.2, 10.0, 1.0, &mut s) as f64
        };
        let h = 1e-3;
        for k in 0..m {
            let fd = (f(k, v[k] + h) - f(k, v[k] - h)) / (2.0 * h as f64);
            let g = d[k] as f64 * m as f64;
            assert!((fd - g).abs() < 1e-2 * g.abs().max(1.0), "value {k}: fd {fd} vs {g}");
        }
    }

    #[test]
    fn huber_is_linear_on_both_sides() {
        // The authors' Huber returned 0 below -delta; this one is symmetric.
        assert_eq!(huber(-20.0, 10.0).0, huber(20.0, 10.0).0);
        assert_eq!(huber(20.0, 10.0).0, 150.0);
        assert_eq!(huber(3.0, 10.0).0, 4.5);
    }
}
