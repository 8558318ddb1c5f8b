//! Straight-through Gumbel-softmax over the discrete actions: the differentiable action
//! sample of MADDPG and MATD3 (their actor update and MATD3's target smoothing).
//!
//! Forward, per row of logits `z [A]` and uniform draws `u [A]`:
//! `g_k = -ln(-ln(u_k + 1e-20) + 1e-20)` (Gumbel(0, 1)), `y = softmax((z + g) / tau)`, and the
//! output is the one-hot of `argmax y` (the "hard" sample; `argmax y = argmax (z + g)`, so
//! it is an exact sample of `softmax(z)`, the Gumbel-max trick).
//! Backward (straight-through): the output is `hard + y - stop_gradient(y)`, so its
//! gradient reaches the logits as if the output were the soft `y`:
//! `dz = (1 / tau) y * (d - <y, d>)`.
//!
//! Shapes: `rows` rows of `A` entries, row-major `[rows, A]`.

use crate::ops::{exp, flops_add};

/// A Gumbel(0, 1) sample from a uniform draw `u` in `[0, 1)` (the authors' `sample_gumbel`, eps 1e-20).
#[inline]
pub fn gumbel(u: f32) -> f32 {
    -(-(u + 1e-20).ln() + 1e-20).ln()
}

/// Index of the largest entry (the first on ties; `shm_types::argmax`).
pub use shm_types::argmax;

/// Writes the one-hot of `argmax` of each row of `x [rows, A]` into `out [rows, A]`.
pub fn onehot_argmax(x: &[f32], a: usize, out: &mut [f32]) {
    for (xr, or) in x.chunks_exact(a).zip(out.chunks_exact_mut(a)) {
        or.fill(0.0);
        or[argmax(xr)] = 1.0;
    }
}

/// Forward of the straight-through sample. `logits, u, soft, hard: [rows, A]`; writes the soft
/// sample `y` (kept for the backward) and the hard one-hot sample.
pub fn st_fwd(logits: &[f32], u: &[f32], a: usize, tau: f32, soft: &mut [f32], hard: &mut [f32]) {
    let rows = logits.len() / a;
    assert!(u.len() == rows * a && soft.len() == rows * a && hard.len() == rows * a, "gumbel::st_fwd: lengths");
    let inv = 1.0 / tau;
    for r in 0..rows {
        let (z, ur) = (&logits[r * a..(r + 1) * a], &u[r * a..(r + 1) * a]);
        let y = &mut soft[r * a..(r + 1) * a];
        let mut mx = f32::NEG_INFINITY;
        for ((yk, &zk), &uk) in y.iter_mut().zip(z).zip(ur) {
            *yk = (zk + gumbel(uk)) * inv;
            mx = mx.max(*yk);
        }
        let mut s = 0.0;
        for yk in y.iter_mut() {
            *yk = exp(*yk - mx);
            s += *yk;
        }
        let is = 1.0 / s;
        y.iter_mut().for_each(|v| *v *= is);
        let h = &mut hard[r * a..(r + 1) * a];
        h.fill(0.0);
        h[argmax(y)] = 1.0;
    }
    flops_add(rows * a * 30);
}

/// Backward of [`st_fwd`]: from the soft samples `soft [rows, A]` and the gradient with
/// respect to the (hard) output `dout [rows, A]`, writes `dlogits [rows, A]`.
pub fn st_bwd(soft: &[f32], dout: &[f32], a: usize, tau: f32, dlogits: &mut [f32]) {
    let inv = 1.0 / tau;
    for ((y, d), dz) in soft.chunks_exact(a).zip(dout.chunks_exact(a)).zip(dlogits.chunks_exact_mut(a)) {
        let yd: f32 = y.iter().zip(d).map(|(p, q)| p * q).sum();
        for ((o, &p), &q) in dz.iter_mut().zip(y).zip(d) {
            *o = inv * p * (q - yd);
        }
    }
    flops_add(soft.len() * 4);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::testutil::{dot, fd_check, rand_vec};

    fn uniforms(n: usize, seed: u64) -> Vec<f32> {
        rand_vec(n, seed).iter().map(|v| 0.5 * (v + 1.0)).collect()
    }

    #[test]
    fn the_hard_sample_is_the_one_hot_of_the_perturbed_argmax() {
        let (rows, a) = (6, 5);
        let z = rand_vec(rows * a, 1);
        let u = uniforms(rows * a, 2);
        let (mut y, mut h) = (vec![0.0; rows * a], vec![0.0; rows * a]);
        st_fwd(&z, &u, a, 1.0, &mut y, &mut h);
        for r in 0..rows {
            let pert: Vec<f32> = (0..a).map(|k| z[r * a + k] + gumbel(u[r * a + k])).collect();
            let row = &h[r * a..(r + 1) * a];
            assert_eq!(row.iter().sum::<f32>(), 1.0);
            assert_eq!(row[argmax(&pert)], 1.0);
            assert!((y[r * a..(r + 1) * a].iter().sum::<f32>() - 1.0).abs() < 1e-6);
        }
    }

    #[test]
    fn the_straight_through_gradient_is_the_soft_samples_gradient() {
        // With the hard sample held fixed, out(z) = hard + y(z) - y(z0): its finite
        // differences at z0 are those of y, which the backward must reproduce (tau 1 and 0.5).
        let (rows, a) = (4, 5);
        let mut z = rand_vec(rows * a, 3);
        let u = uniforms(rows * a, 4);
        let c = rand_vec(rows * a, 5);
        for tau in [1.0f32, 0.5] {
            let (mut y, mut h) = (vec![0.0; rows * a], vec![0.0; rows * a]);
            st_fwd(&z, &u, a, tau, &mut y, &mut h);
            let mut dz = vec![0.0; rows * a];
            st_bwd(&y, &c, a, tau, &mut dz);
            fd_check("gumbel straight-through", &mut z, &dz, 0..rows * a, 1e-3, 2e-3, |z| {
                let (mut y, mut h) = (vec![0.0; rows * a], vec![0.0; rows * a]);
                st_fwd(z, &u, a, tau, &mut y, &mut h);
                dot(&y, &c)
            });
        }
    }

    #[test]
    fn hard_samples_follow_the_softmax_of_the_logits() {
        let z = [0.5f32, -1.0, 1.5, 0.0, -0.3];
        let mut p = [0.0; 5];
        crate::categorical::softmax(&z, &mut p);
        let n = 40_000;
        let mut count = [0usize; 5];
        let (mut y, mut h) = (vec![0.0; 5], vec![0.0; 5]);
        for k in 0..n {
            let u: Vec<f32> = (0..5).map(|j| crate::categorical::action_uniform(7, k, 0, j, 0)).collect();
            st_fwd(&z, &u, 5, 1.0, &mut y, &mut h);
            count[argmax(&h)] += 1;
        }
        for k in 0..5 {
            let f = count[k] as f64 / n as f64;
            let sd = (p[k] as f64 * (1.0 - p[k] as f64) / n as f64).sqrt();
            assert!((f - p[k] as f64).abs() < 5.0 * sd, "action {k}: {f} vs {}", p[k]);
        }
    }
}
