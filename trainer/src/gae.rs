//! Generalised advantage estimation (Schulman et al. 2016) over one rollout,
//! per world, with the time limit handled either as the authors do (treated
//! as terminal: no bootstrap) or by bootstrapping from the final state.

/// How the last step of an episode that ended on the time limit is treated.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum TimeLimit {
    /// As the authors' code: the step at the time limit is terminal, `V(s_T) = 0`.
    Terminal,
    /// Bootstrap from the critic's value of the state reached at the time limit.
    Bootstrap,
}

/// Computes advantages and returns for one world's rollout of `T` steps.
///
/// - `rewards[t]`, `values[t]` (denormalised), `t = 0..T`;
/// - `ends[t]`: an episode ended after step `t` (time limit), so no value
///   flows back across it except through `end_values[t]` when `mode` is
///   [`TimeLimit::Bootstrap`];
/// - `end_values[t]`: the critic's (denormalised) value of the state reached
///   after step `t` when `ends[t]`, read only then;
/// - `next_value`: value of the state after the last step when the rollout
///   stops mid-episode (read only when `!ends[T-1]`).
///
/// Writes `adv[t]` and `ret[t] = adv[t] + values[t]`.
#[allow(clippy::too_many_arguments)]
pub fn gae(
    rewards: &[f32],
    values: &[f32],
    ends: &[bool],
    end_values: &[f32],
    next_value: f32,
    gamma: f32,
    lambda: f32,
    mode: TimeLimit,
    adv: &mut [f32],
    ret: &mut [f32],
) {
    let t_len = rewards.len();
    let mut last = 0.0f32;
    for t in (0..t_len).rev() {
        let (boot, carry) = if ends[t] {
            let v = match mode {
                TimeLimit::Terminal => 0.0,
                TimeLimit::Bootstrap => end_values[t],
            };
            (v, 0.0)
        } else if t + 1 < t_len {
            (values[t + 1], 1.0)
        } else {
            (next_value, 1.0)
        };
        let delta = rewards[t] + gamma * boot - values[t];
        last = delta + gamma * lambda * carry * last;
        adv[t] = last;
        ret[t] = last + values[t];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The textbook definition: A_t = sum_k (gamma lambda)^k delta_{t+k}, the
    /// sum stopping at the end of the episode, evaluated term by term.
    fn naive(r: &[f32], v: &[f32], ends: &[bool], ev: &[f32], nv: f32, g: f32, l: f32, mode: TimeLimit) -> Vec<f32> {
        let n = r.len();
        let value_after = |t: usize| -> f32 {
            if ends[t] {
                if mode == TimeLimit::Bootstrap {
                    ev[t]
                } else {
                    0.0
                }
            } else if t + 1 < n {
                v[t + 1]
            } else {
                nv
            }
        };
        (0..n)
            .map(|t| {
                let mut a = 0.0f64;
                let mut w = 1.0f64;
                for k in t..n {
                    let delta = r[k] as f64 + g as f64 * value_after(k) as f64 - v[k] as f64;
                    a += w * delta;
                    if ends[k] {
                        break;
                    }
                    w *= (g * l) as f64;
                }
                a as f32
            })
            .collect()
    }

    #[test]
    fn matches_naive_sum_in_both_modes() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(7);
        for mode in [TimeLimit::Terminal, TimeLimit::Bootstrap] {
            for _ in 0..20 {
                let n = rng.random_range(1..60);
                let r: Vec<f32> = (0..n).map(|_| rng.random_range(-5.0..5.0)).collect();
                let v: Vec<f32> = (0..n).map(|_| rng.random_range(-20.0..20.0)).collect();
                let ends: Vec<bool> = (0..n).map(|_| rng.random_bool(0.1)).collect();
                let ev: Vec<f32> = (0..n).map(|_| rng.random_range(-20.0..20.0)).collect();
                let nv = rng.random_range(-20.0..20.0);
                let (mut adv, mut ret) = (vec![0.0; n], vec![0.0; n]);
                gae(&r, &v, &ends, &ev, nv, 0.99, 0.95, mode, &mut adv, &mut ret);
                let want = naive(&r, &v, &ends, &ev, nv, 0.99, 0.95, mode);
                for t in 0..n {
                    assert!(
                        (adv[t] - want[t]).abs() < 1e-3 * (1.0 + want[t].abs()),
                        "t={t}: {} vs {}",
                        adv[t],
                        want[t]
                    );
                    assert!((ret[t] - adv[t] - v[t]).abs() < 1e-4);
                }
            }
        }
    }

    #[test]
    fn terminal_and_bootstrap_differ_only_through_end_values() {
        let r = [1.0, 1.0, 1.0];
        let v = [0.5, 0.5, 0.5];
        let ends = [false, false, true];
        let (mut a1, mut r1, mut a2, mut r2) = ([0.0; 3], [0.0; 3], [0.0; 3], [0.0; 3]);
        gae(&r, &v, &ends, &[0.0, 0.0, 10.0], 0.0, 0.9, 1.0, TimeLimit::Terminal, &mut a1, &mut r1);
        gae(&r, &v, &ends, &[0.0, 0.0, 10.0], 0.0, 0.9, 1.0, TimeLimit::Bootstrap, &mut a2, &mut r2);
        // The last step's return gains gamma * V(s_T) = 9 under bootstrapping.
        assert!((r2[2] - r1[2] - 9.0).abs() < 1e-5);
        assert!((r1[2] - 1.0).abs() < 1e-6);
    }
}
