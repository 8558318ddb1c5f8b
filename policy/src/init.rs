//! Weight initialisation: orthogonal matrices (PyTorch `nn.init.orthogonal_`) and normal samples.

use faer::Mat;
use rand::Rng;

/// One standard normal sample (Box-Muller).
pub fn standard_normal(rng: &mut impl Rng) -> f32 {
    let u1: f64 = 1.0 - rng.random::<f64>(); // (0, 1]
    let u2: f64 = rng.random::<f64>();
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}

/// Fills the row-major `[rows, cols]` matrix `w` with a (semi-)orthogonal matrix times `gain`,
/// as PyTorch does: QR of a Gaussian matrix (of the transpose when rows < cols),
/// Q's columns signed by diag(R).
pub fn orthogonal(w: &mut [f32], rows: usize, cols: usize, gain: f32, rng: &mut impl Rng) {
    assert_eq!(w.len(), rows * cols);
    if rows == 0 || cols == 0 {
        return;
    }
    // Work on a tall matrix m x n (m >= n) whose orthonormal columns we want.
    let (m, n, transposed) = if rows >= cols { (rows, cols, false) } else { (cols, rows, true) };
    let a = Mat::<f64>::from_fn(m, n, |_, _| standard_normal(rng) as f64);
    let qr = a.qr();
    let q = qr.compute_Q();
    let r = qr.R();
    for j in 0..n {
        let s = if r[(j, j)] < 0.0 { -1.0 } else { 1.0 };
        for i in 0..m {
            let v = (q[(i, j)] * s) as f32 * gain;
            // tall matrix element (i, j) is w[i, j] (or w[j, i] when transposed).
            if transposed {
                w[j * cols + i] = v;
            } else {
                w[i * cols + j] = v;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn check_orthonormal(rows: usize, cols: usize) {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(1);
        let mut w = vec![0.0; rows * cols];
        orthogonal(&mut w, rows, cols, 2.0, &mut rng);
        // The smaller Gram matrix must be 4 * identity.
        let k = rows.min(cols);
        for a in 0..k {
            for b in 0..k {
                let dot: f32 = if rows >= cols {
                    (0..rows).map(|i| w[i * cols + a] * w[i * cols + b]).sum()
                } else {
                    (0..cols).map(|j| w[a * cols + j] * w[b * cols + j]).sum()
                };
                let want = if a == b { 4.0 } else { 0.0 };
                assert!((dot - want).abs() < 1e-4, "{rows}x{cols} gram[{a},{b}] = {dot}");
            }
        }
    }

    #[test]
    fn orthogonal_tall_wide_and_square() {
        check_orthonormal(64, 22);
        check_orthonormal(5, 64);
        check_orthonormal(16, 16);
    }

    #[test]
    fn normal_has_unit_variance() {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(2);
        let xs: Vec<f32> = (0..20000).map(|_| standard_normal(&mut rng)).collect();
        let mean = xs.iter().sum::<f32>() / xs.len() as f32;
        let var = xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f32>() / xs.len() as f32;
        assert!(mean.abs() < 0.03 && (var - 1.0).abs() < 0.05, "mean {mean} var {var}");
    }
}
