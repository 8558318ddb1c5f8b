//! Running normalisation of value targets (MAPPO's `ValueNorm`): the critic
//! predicts normalised values; returns are normalised with debiased running
//! moments before the value loss, and predictions denormalised for GAE.
//!
//! Unlike the authors' code, this state is created once per run, updated
//! from every minibatch's returns, and saved in checkpoints.

use serde::{Deserialize, Serialize};

/// Debiased exponential running mean and mean square of the returns.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct ValueNorm {
    /// Decay of the running moments (MAPPO: 0.99999).
    pub beta: f64,
    /// Running mean (biased towards 0 at the start; see `debias`).
    pub mean: f64,
    /// Running mean of squares.
    pub mean_sq: f64,
    /// Debiasing term, `1 - beta^updates`.
    pub debias: f64,
}

impl Default for ValueNorm {
    fn default() -> Self {
        ValueNorm { beta: 0.99999, mean: 0.0, mean_sq: 0.0, debias: 0.0 }
    }
}

impl ValueNorm {
    const EPS: f64 = 1e-5;

    /// Folds a batch of returns into the running moments.
    pub fn update(&mut self, x: &[f32]) {
        if x.is_empty() {
            return;
        }
        let n = x.len() as f64;
        let m = x.iter().map(|&v| v as f64).sum::<f64>() / n;
        let sq = x.iter().map(|&v| (v as f64) * (v as f64)).sum::<f64>() / n;
        let w = self.beta;
        self.mean = self.mean * w + m * (1.0 - w);
        self.mean_sq = self.mean_sq * w + sq * (1.0 - w);
        self.debias = self.debias * w + (1.0 - w);
    }

    /// Debiased mean and variance (variance floored at 1e-2, as MAPPO).
    pub fn moments(&self) -> (f64, f64) {
        let d = self.debias.max(Self::EPS);
        let mean = self.mean / d;
        let var = (self.mean_sq / d - mean * mean).max(1e-2);
        (mean, var)
    }

    /// `(x - mean) / std`.
    pub fn normalize(&self, x: f32) -> f32 {
        let (m, v) = self.moments();
        ((x as f64 - m) / v.sqrt()) as f32
    }

    /// `x * std + mean`.
    pub fn denormalize(&self, x: f32) -> f32 {
        let (m, v) = self.moments();
        (x as f64 * v.sqrt() + m) as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn converges_to_the_moments_of_a_stationary_stream() {
        let mut vn = ValueNorm { beta: 0.99, ..Default::default() };
        let xs: Vec<f32> = (0..100).map(|i| 10.0 + if i % 2 == 0 { 3.0 } else { -3.0 }).collect();
        for _ in 0..2000 {
            vn.update(&xs);
        }
        let (m, v) = vn.moments();
        assert!((m - 10.0).abs() < 1e-6 && (v - 9.0).abs() < 1e-4, "{m} {v}");
        let y = 13.0;
        assert!((vn.normalize(y) - 1.0).abs() < 1e-5);
        assert!((vn.denormalize(vn.normalize(y)) - y).abs() < 1e-4);
    }

    #[test]
    fn debiasing_gives_the_batch_moments_after_one_update() {
        let mut vn = ValueNorm::default();
        vn.update(&[1.0, 3.0]);
        let (m, v) = vn.moments();
        assert!((m - 2.0).abs() < 1e-6 && (v - 1.0).abs() < 1e-6, "{m} {v}");
    }
}
