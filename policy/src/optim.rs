//! Adam (PyTorch semantics, no weight decay) and global gradient-norm clipping over one
//! flat parameter buffer.

/// Adam optimiser state for one flat parameter buffer.
#[derive(Clone, Debug, PartialEq)]
pub struct Adam {
    /// Learning rate.
    pub lr: f32,
    /// First-moment decay (0.9).
    pub beta1: f32,
    /// Second-moment decay (0.999).
    pub beta2: f32,
    /// Denominator epsilon (authors: 1e-5).
    pub eps: f32,
    /// Steps taken so far.
    pub t: u64,
    /// First moments, same layout as the parameters.
    pub m: Vec<f32>,
    /// Second moments, same layout as the parameters.
    pub v: Vec<f32>,
}

impl Adam {
    /// Fresh state for `n` parameters.
    pub fn new(n: usize, lr: f32, eps: f32) -> Self {
        Adam { lr, beta1: 0.9, beta2: 0.999, eps, t: 0, m: vec![0.0; n], v: vec![0.0; n] }
    }

    /// One update `params -= lr * m_hat / (sqrt(v_hat) + eps)` from `grads`.
    pub fn step(&mut self, params: &mut [f32], grads: &[f32]) {
        assert!(params.len() == self.m.len() && grads.len() == self.m.len(), "Adam::step: buffer lengths");
        crate::fpmode::note_compute();
        self.t += 1;
        let bc1 = 1.0 - (self.beta1 as f64).powi(self.t as i32);
        let bc2 = 1.0 - (self.beta2 as f64).powi(self.t as i32);
        let step = (self.lr as f64 / bc1) as f32;
        let rbc2 = (1.0 / bc2.sqrt()) as f32;
        let (b1, b2, eps) = (self.beta1, self.beta2, self.eps);
        let (ms, vs) = (&mut self.m, &mut self.v);
        // Zipped iterators (no bounds checks) so that the loop vectorises.
        crate::with_avx2!(for (((p, &g), m), v) in params.iter_mut().zip(grads).zip(ms.iter_mut()).zip(vs.iter_mut()) {
            let mn = b1 * *m + (1.0 - b1) * g;
            let vn = b2 * *v + (1.0 - b2) * g * g;
            *m = mn;
            *v = vn;
            *p -= step * mn / (vn.sqrt() * rbc2 + eps);
        })
    }
}

/// Scales `grads` so that their global L2 norm is at most `max` (PyTorch
/// `clip_grad_norm_`: factor `max / (norm + 1e-6)` when `norm > max`). Returns the norm
/// before clipping. A non-finite norm leaves `grads` untouched and is returned as is,
/// for the caller to report.
pub fn clip_grad_norm(grads: &mut [f32], max: f32) -> f32 {
    // Sum of squares in f64, in 8 partial sums so that it vectorises.
    let sumsq = crate::with_avx2!({
        let mut acc = [0.0f64; 8];
        let chunks = grads.chunks_exact(8);
        let rest = chunks.remainder();
        for c in chunks {
            for l in 0..8 {
                acc[l] += c[l] as f64 * c[l] as f64;
            }
        }
        acc.iter().sum::<f64>() + rest.iter().map(|&g| g as f64 * g as f64).sum::<f64>()
    });
    let norm = sumsq.sqrt() as f32;
    if norm.is_finite() && norm > max {
        let s = max / (norm + 1e-6);
        grads.iter_mut().for_each(|g| *g *= s);
    }
    norm
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn adam_minimises_a_quadratic() {
        // f(x) = sum (x - c)^2
        let c = [1.0f32, -2.0, 0.5];
        let mut x = vec![0.0f32; 3];
        let mut adam = Adam::new(3, 0.05, 1e-5);
        for _ in 0..2000 {
            let g: Vec<f32> = x.iter().zip(&c).map(|(x, c)| 2.0 * (x - c)).collect();
            adam.step(&mut x, &g);
        }
        for (a, b) in x.iter().zip(&c) {
            assert!((a - b).abs() < 1e-2, "{x:?}");
        }
    }

    #[test]
    fn adam_first_step_is_lr_times_sign() {
        let mut x = vec![0.0f32; 2];
        let mut adam = Adam::new(2, 0.1, 1e-8);
        adam.step(&mut x, &[3.0, -0.2]);
        assert!((x[0] + 0.1).abs() < 1e-5 && (x[1] - 0.1).abs() < 1e-5, "{x:?}");
    }

    #[test]
    fn clipping_scales_to_the_max_norm() {
        let mut g = vec![3.0f32, 4.0];
        let n = clip_grad_norm(&mut g, 1.0);
        assert!((n - 5.0).abs() < 1e-6);
        assert!((g[0] - 0.6).abs() < 1e-5 && (g[1] - 0.8).abs() < 1e-5);
        let mut small = vec![0.3f32, 0.4];
        assert!((clip_grad_norm(&mut small, 1.0) - 0.5).abs() < 1e-6);
        assert_eq!(small, vec![0.3, 0.4]);
    }
}
