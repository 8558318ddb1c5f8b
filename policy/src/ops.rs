//! Dense building blocks with their backward passes: linear (faer matmul), LayerNorm,
//! ReLU, tanh, ELU, sigmoid.
//!
//! Convention for every activation buffer: row-major `[rows, width]`, i.e. one
//! sample's features are contiguous. In faer terms that is a column-major
//! `(width x rows)` matrix, so a linear layer is `Y (out x rows) = W (out x in) X (in x rows)`
//! with the PyTorch weight `W: [out, in]` row-major.
//!
//! Every kernel adds the floating-point operations it performs to a per-thread
//! counter ([`flops_take`]) so the benchmark reports an honest GFLOP/s.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use std::cell::Cell;

thread_local! {
    static FLOPS: Cell<u64> = const { Cell::new(0) };
    static SHAPES: std::cell::RefCell<Option<Vec<[usize; 3]>>> = const { std::cell::RefCell::new(None) };
    /// Whether `SHAPES` records (a plain flag, so that `note` costs one load when off).
    static RECORDING: Cell<bool> = const { Cell::new(false) };
}

/// Starts (or with `false` stops) recording this thread's matmul shapes `[m, k, n]`.
pub fn record_shapes(on: bool) {
    SHAPES.with(|s| *s.borrow_mut() = if on { Some(Vec::new()) } else { None });
    RECORDING.with(|r| r.set(on));
}

/// The matmul shapes `[m, k, n]` recorded since [`record_shapes`]`(true)`; keeps recording.
pub fn take_shapes() -> Vec<[usize; 3]> {
    SHAPES.with(|s| s.borrow_mut().as_mut().map(std::mem::take).unwrap_or_default())
}

#[inline]
fn note(m: usize, k: usize, n: usize) {
    if !RECORDING.with(|r| r.get()) {
        return;
    }
    SHAPES.with(|s| {
        if let Some(v) = s.borrow_mut().as_mut() {
            v.push([m, k, n]);
        }
    });
}

/// True when the CPU has AVX2 and FMA (checked once, then cached by std).
#[inline]
pub fn has_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Evaluates an expression compiled for AVX2 when the CPU has it (runtime dispatch),
/// else as is. The build targets baseline x86-64 (SSE2); this lets the elementwise loops
/// use 8-wide vectors. No FMA contraction happens implicitly, so results are identical.
#[macro_export]
macro_rules! with_avx2 {
    ($body:expr) => {{
        #[cfg(target_arch = "x86_64")]
        {
            #[target_feature(enable = "avx2,fma")]
            unsafe fn run<R>(f: impl FnOnce() -> R) -> R {
                f()
            }
            if $crate::ops::has_avx2() {
                // SAFETY: the CPU supports the features `run` was compiled for.
                // The closure must be inlined into `run` to be compiled for AVX2: without the
                // attribute LLVM kept large bodies (the attention layers) as a separate
                // baseline (SSE2) function.
                unsafe {
                    run(
                        #[inline(always)]
                        || $body,
                    )
                }
            } else {
                $body
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            $body
        }
    }};
}

/// Adds `n` floating-point operations to this thread's counter.
#[inline]
pub fn flops_add(n: usize) {
    FLOPS.with(|f| f.set(f.get() + n as u64));
}

/// Returns this thread's operation count since the last call and resets it.
pub fn flops_take() -> u64 {
    FLOPS.with(|f| f.replace(0))
}

/// `(width x rows)` column-major view of a row-major `[rows, width]` buffer.
#[inline]
pub fn view(buf: &[f32], width: usize, rows: usize) -> MatRef<'_, f32> {
    MatRef::from_column_major_slice(&buf[..width * rows], width, rows)
}

/// Mutable `(width x rows)` view of a row-major `[rows, width]` buffer.
#[inline]
pub fn view_mut(buf: &mut [f32], width: usize, rows: usize) -> MatMut<'_, f32> {
    MatMut::from_column_major_slice_mut(&mut buf[..width * rows], width, rows)
}

/// `(width x rows)` view of rows whose features start every `stride` elements.
#[inline]
pub fn view_strided(buf: &[f32], width: usize, rows: usize, stride: usize) -> MatRef<'_, f32> {
    if rows == 0 {
        return MatRef::from_column_major_slice(&[], width, 0);
    }
    MatRef::from_column_major_slice_with_stride(&buf[..(rows - 1) * stride + width], width, rows, stride)
}

/// `a . b` with 8 independent partial sums, so that it vectorises (one serial sum ran
/// at scalar speed; the summation order differs from a sequential loop by rounding only).
#[inline(always)]
pub fn inner(a: &[f32], b: &[f32]) -> f32 {
    let n = a.len();
    let b = &b[..n];
    let m = n / 8 * 8;
    let mut acc = [0.0f32; 8];
    for (x, y) in a[..m].chunks_exact(8).zip(b[..m].chunks_exact(8)) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    let mut s = ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]));
    for k in m..n {
        s += a[k] * b[k];
    }
    s
}

/// `y += a x`. With `C > 0` the slices must be `C` long and the loop compiles to whole
/// vectors: the attention layers' per-head loops, written in place, stayed scalar (LLVM
/// unrolled their 16 iterations, then could not prove the rows apart to vectorise them;
/// the arguments of a function are known not to overlap).
#[inline(always)]
pub fn axpy<const C: usize>(y: &mut [f32], a: f32, x: &[f32]) {
    if C > 0 {
        let (y, x): (&mut [f32; C], &[f32; C]) = (y.try_into().unwrap(), x.try_into().unwrap());
        for k in 0..C {
            y[k] += a * x[k];
        }
    } else {
        for (v, &u) in y.iter_mut().zip(x) {
            *v += a * u;
        }
    }
}

/// Mean and (two-pass) variance of one row, with 8 partial sums.
#[inline(always)]
fn mean_var(x: &[f32]) -> (f32, f32) {
    let n = x.len();
    let m = n / 8 * 8;
    let mut acc = [0.0f32; 8];
    for ch in x[..m].chunks_exact(8) {
        for l in 0..8 {
            acc[l] += ch[l];
        }
    }
    let mut s = ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]));
    for v in &x[m..] {
        s += v;
    }
    let mean = s / n as f32;
    let mut acc = [0.0f32; 8];
    for ch in x[..m].chunks_exact(8) {
        for l in 0..8 {
            acc[l] += (ch[l] - mean) * (ch[l] - mean);
        }
    }
    let mut v2 = ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]));
    for v in &x[m..] {
        v2 += (v - mean) * (v - mean);
    }
    (mean, v2 / n as f32)
}

/// Linear layer forward. Shapes: `x [rows, din]`, `w [dout, din]`, `b [dout]`, `y [rows, dout]`.
/// `y = x W^T + b`.
pub fn linear_fwd(x: MatRef<'_, f32>, w: &[f32], b: Option<&[f32]>, y: &mut [f32]) {
    let (din, rows) = (x.nrows(), x.ncols());
    let dout = w.len() / din.max(1);
    debug_assert_eq!(w.len(), dout * din);
    let wv = MatRef::from_row_major_slice(w, dout, din);
    matmul(view_mut(y, dout, rows), Accum::Replace, wv, x, 1.0f32, Par::Seq);
    flops_add(2 * rows * din * dout);
    note(dout, din, rows);
    if let Some(b) = b {
        let b = &b[..dout];
        crate::with_avx2!(for row in y[..rows * dout].chunks_exact_mut(dout) {
            for (v, bb) in row.iter_mut().zip(b) {
                *v += bb;
            }
        });
        flops_add(rows * dout);
    }
}

/// Linear layer backward. Shapes: `x [rows, din]` (the forward input), `w [dout, din]`,
/// `dy [rows, dout]`; accumulates `dw [dout, din] += dy^T x` and `db [dout] += sum_rows dy`;
/// writes (or, with `Accum::Add`, adds) `dx [rows, din] = dy W` when given.
pub fn linear_bwd(
    x: MatRef<'_, f32>,
    w: &[f32],
    dy: MatRef<'_, f32>,
    dw: &mut [f32],
    db: Option<&mut [f32]>,
    dx: Option<(&mut [f32], Accum)>,
) {
    let (din, rows) = (x.nrows(), x.ncols());
    let dout = dy.nrows();
    debug_assert_eq!(dy.ncols(), rows);
    // dW^T (din x dout), column-major over the row-major dW memory, += X dY^T.
    let dwt = MatMut::from_column_major_slice_mut(&mut dw[..din * dout], din, dout);
    matmul(dwt, Accum::Add, x, dy.transpose(), 1.0f32, Par::Seq);
    flops_add(2 * rows * din * dout);
    note(din, rows, dout);
    if let Some(db) = db {
        // Row by row, in row order (the same sums as an indexed loop), over contiguous
        // columns so that the adds vectorise.
        let db = &mut db[..dout];
        match dy.try_as_col_major() {
            Some(dyc) => crate::with_avx2!(for r in 0..rows {
                for (d, &v) in db.iter_mut().zip(dyc.col(r).as_slice()) {
                    *d += v;
                }
            }),
            None => {
                for r in 0..rows {
                    let col = dy.col(r);
                    for o in 0..dout {
                        db[o] += col[o];
                    }
                }
            }
        }
        flops_add(rows * dout);
    }
    if let Some((dx, acc)) = dx {
        let wt = MatRef::from_column_major_slice(&w[..din * dout], din, dout);
        matmul(view_mut(dx, din, rows), acc, wt, dy, 1.0f32, Par::Seq);
        flops_add(2 * rows * din * dout);
        note(din, dout, rows);
    }
}

/// Input gradient of a linear layer only: `dx [rows, din] (=|+=) dy W`, `w [dout, din]`,
/// `dy [rows, dout]`.
pub fn linear_dx(w: &[f32], din: usize, dy: MatRef<'_, f32>, dx: &mut [f32], acc: Accum) {
    let (dout, rows) = (dy.nrows(), dy.ncols());
    let wt = MatRef::from_column_major_slice(&w[..din * dout], din, dout);
    matmul(view_mut(dx, din, rows), acc, wt, dy, 1.0f32, Par::Seq);
    flops_add(2 * rows * din * dout);
    note(din, dout, rows);
}

/// LayerNorm epsilon (PyTorch default).
pub const LN_EPS: f32 = 1e-5;

/// LayerNorm over the last dimension. Shapes: `x, y, xhat [rows, w]`, `rstd [rows]`, `g, b [w]`.
/// Keeps `xhat` and `rstd` for the backward pass.
pub fn layernorm_fwd(x: &[f32], w: usize, g: &[f32], b: &[f32], y: &mut [f32], xhat: &mut [f32], rstd: &mut [f32]) {
    // The network's widths (the GNN's 16, the trunk's 64) as constants, so that each row's
    // loops unroll into whole vectors without trip-count checks; the same arithmetic in the
    // same order for every width, so the results do not depend on the path taken.
    match w {
        16 => crate::with_avx2!(layernorm_fwd_impl::<16>(x, w, g, b, y, xhat, rstd)),
        64 => crate::with_avx2!(layernorm_fwd_impl::<64>(x, w, g, b, y, xhat, rstd)),
        _ => crate::with_avx2!(layernorm_fwd_impl::<0>(x, w, g, b, y, xhat, rstd)),
    }
    flops_add(rstd.len() * w * 8);
}

/// Rows per block of [`layernorm_fwd_impl`]: their `1 / sqrt(var + eps)` go through one
/// vector square root and division (a scalar `vdivss` per row was the function's hottest
/// instruction in a profile). Both are correctly rounded, so the results are bit for bit
/// those of one row at a time.
const LN_BLOCK: usize = 8;

/// [`layernorm_fwd`] with the width `W` known at compile time (0: `w` at run time).
#[inline(always)]
fn layernorm_fwd_impl<const W: usize>(
    x: &[f32],
    w: usize,
    g: &[f32],
    b: &[f32],
    y: &mut [f32],
    xhat: &mut [f32],
    rstd: &mut [f32],
) {
    let w = if W > 0 { W } else { w };
    let rows = rstd.len();
    let (g, b) = (&g[..w], &b[..w]);
    let (x, y, xhat) = (&x[..rows * w], &mut y[..rows * w], &mut xhat[..rows * w]);
    for r0 in (0..rows).step_by(LN_BLOCK) {
        let nb = LN_BLOCK.min(rows - r0);
        let (mut mean, mut var) = ([0.0f32; LN_BLOCK], [0.0f32; LN_BLOCK]);
        for j in 0..nb {
            (mean[j], var[j]) = mean_var(&x[(r0 + j) * w..(r0 + j + 1) * w]);
        }
        let mut rs = [0.0f32; LN_BLOCK];
        for j in 0..LN_BLOCK {
            rs[j] = 1.0 / (var[j] + LN_EPS).sqrt();
        }
        rstd[r0..r0 + nb].copy_from_slice(&rs[..nb]);
        for j in 0..nb {
            let r = r0 + j;
            let (xr, yr, hr) = (&x[r * w..(r + 1) * w], &mut y[r * w..(r + 1) * w], &mut xhat[r * w..(r + 1) * w]);
            for ((((yk, hk), &xk), &gk), &bk) in yr.iter_mut().zip(hr.iter_mut()).zip(xr).zip(g).zip(b) {
                let h = (xk - mean[j]) * rs[j];
                *hk = h;
                *yk = h * gk + bk;
            }
        }
    }
}

/// LayerNorm backward. Shapes as [`layernorm_fwd`]; `dy [rows, w]`; writes `dx`,
/// accumulates `dg`, `db`.
// `% 8 == 0`: `is_multiple_of` is newer than the workspace's declared Rust 1.85.
#[allow(clippy::too_many_arguments, clippy::manual_is_multiple_of)]
pub fn layernorm_bwd(
    dy: &[f32],
    w: usize,
    g: &[f32],
    xhat: &[f32],
    rstd: &[f32],
    dx: &mut [f32],
    dg: &mut [f32],
    db: &mut [f32],
) {
    // (Constant widths as in the forward pass compiled to scalar code here: slower.)
    if cfg!(target_arch = "x86_64") && w % 8 == 0 && has_avx2() {
        #[cfg(target_arch = "x86_64")]
        {
            let n = rstd.len() * w;
            let (dy, xhat, dx, g, dg, db) = (&dy[..n], &xhat[..n], &mut dx[..n], &g[..w], &mut dg[..w], &mut db[..w]);
            // SAFETY: the CPU has AVX2 and FMA; every slice was cut to the length the loops read.
            unsafe { layernorm_bwd_avx2(dy, w, g, xhat, rstd, dx, dg, db) };
        }
    } else {
        crate::with_avx2!(layernorm_bwd_impl(dy, w, g, xhat, rstd, dx, dg, db));
    }
    flops_add(rstd.len() * w * 11);
}

/// [`layernorm_bwd_impl`] in AVX intrinsics for widths that are a multiple of 8 (the
/// network's 16 and 64): written out because LLVM compiled the row sums of the portable
/// form to scalar multiplies and lane inserts (a profile's hottest lines of the function).
/// The same operations in the same order (no fused multiply-add, the eight lanes summed
/// left to right), so the results are bit for bit those of the portable form.
///
/// # Safety
/// The CPU must have AVX2; `dy`, `xhat`, `dx` hold `rstd.len() * w` values, `g`, `dg`,
/// `db` hold `w`, and `w % 8 == 0`.
#[cfg(target_arch = "x86_64")]
#[allow(clippy::too_many_arguments, clippy::manual_is_multiple_of)]
#[target_feature(enable = "avx2,fma")]
unsafe fn layernorm_bwd_avx2(
    dy: &[f32],
    w: usize,
    g: &[f32],
    xhat: &[f32],
    rstd: &[f32],
    dx: &mut [f32],
    dg: &mut [f32],
    db: &mut [f32],
) {
    use std::arch::x86_64::*;
    debug_assert!(w % 8 == 0 && dy.len() >= rstd.len() * w && xhat.len() >= rstd.len() * w);
    debug_assert!(dx.len() >= rstd.len() * w && g.len() >= w && dg.len() >= w && db.len() >= w);
    let inv = 1.0 / w as f32;
    let (gp, dgp, dbp) = (g.as_ptr(), dg.as_mut_ptr(), db.as_mut_ptr());
    for (r, &rs) in rstd.iter().enumerate() {
        let (dyr, hr, dxr) = (dy.as_ptr().add(r * w), xhat.as_ptr().add(r * w), dx.as_mut_ptr().add(r * w));
        let (mut a1, mut a2) = (_mm256_setzero_ps(), _mm256_setzero_ps());
        for c in (0..w).step_by(8) {
            let (d, h, gv) = (_mm256_loadu_ps(dyr.add(c)), _mm256_loadu_ps(hr.add(c)), _mm256_loadu_ps(gp.add(c)));
            _mm256_storeu_ps(dgp.add(c), _mm256_add_ps(_mm256_loadu_ps(dgp.add(c)), _mm256_mul_ps(d, h)));
            _mm256_storeu_ps(dbp.add(c), _mm256_add_ps(_mm256_loadu_ps(dbp.add(c)), d));
            let dh = _mm256_mul_ps(d, gv);
            a1 = _mm256_add_ps(a1, dh);
            a2 = _mm256_add_ps(a2, _mm256_mul_ps(dh, h));
        }
        let (mut t1, mut t2) = ([0.0f32; 8], [0.0f32; 8]);
        _mm256_storeu_ps(t1.as_mut_ptr(), a1);
        _mm256_storeu_ps(t2.as_mut_ptr(), a2);
        let (s1, s2) = (t1.iter().sum::<f32>(), t2.iter().sum::<f32>());
        let (m1, m2, vrs) = (_mm256_set1_ps(s1 * inv), _mm256_set1_ps(s2 * inv), _mm256_set1_ps(rs));
        for c in (0..w).step_by(8) {
            let (d, h, gv) = (_mm256_loadu_ps(dyr.add(c)), _mm256_loadu_ps(hr.add(c)), _mm256_loadu_ps(gp.add(c)));
            let o = _mm256_sub_ps(_mm256_sub_ps(_mm256_mul_ps(d, gv), m1), _mm256_mul_ps(h, m2));
            _mm256_storeu_ps(dxr.add(c), _mm256_mul_ps(vrs, o));
        }
    }
}

#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn layernorm_bwd_impl(
    dy: &[f32],
    w: usize,
    g: &[f32],
    xhat: &[f32],
    rstd: &[f32],
    dx: &mut [f32],
    dg: &mut [f32],
    db: &mut [f32],
) {
    let rows = rstd.len();
    let inv = 1.0 / w as f32;
    let (g, dg, db) = (&g[..w], &mut dg[..w], &mut db[..w]);
    let m = w / 8 * 8;
    // Zipped loops and 8 partial sums (no indexing, no serial sum) so that each vectorises.
    for r in 0..rows {
        let (dyr, hr) = (&dy[r * w..(r + 1) * w], &xhat[r * w..(r + 1) * w]);
        for (((dgk, dbk), &d), &h) in dg.iter_mut().zip(db.iter_mut()).zip(dyr).zip(hr) {
            *dgk += d * h;
            *dbk += d;
        }
        let (mut a1, mut a2) = ([0.0f32; 8], [0.0f32; 8]);
        for ((dc, gc), hc) in dyr[..m].chunks_exact(8).zip(g[..m].chunks_exact(8)).zip(hr[..m].chunks_exact(8)) {
            for l in 0..8 {
                let dh = dc[l] * gc[l];
                a1[l] += dh;
                a2[l] += dh * hc[l];
            }
        }
        let (mut s1, mut s2) = (a1.iter().sum::<f32>(), a2.iter().sum::<f32>());
        for k in m..w {
            let dh = dyr[k] * g[k];
            s1 += dh;
            s2 += dh * hr[k];
        }
        let (m1, m2, rs) = (s1 * inv, s2 * inv, rstd[r]);
        for (((o, &d), &gk), &h) in dx[r * w..(r + 1) * w].iter_mut().zip(dyr).zip(g).zip(hr) {
            *o = rs * (d * gk - m1 - h * m2);
        }
    }
}

/// In-place ReLU.
pub fn relu_fwd(x: &mut [f32]) {
    crate::with_avx2!(for v in x.iter_mut() {
        *v = v.max(0.0);
    });
    flops_add(x.len());
}

/// ReLU backward in place: `dy *= (y > 0)` where `y` is the ReLU output.
pub fn relu_bwd(dy: &mut [f32], y: &[f32]) {
    // A select, not a conditional store: the branchy form compiled to per-element
    // mask extraction and jumps (7% of an update's samples in a profile).
    crate::with_avx2!(for (d, &v) in dy.iter_mut().zip(y) {
        *d = if v > 0.0 { *d } else { 0.0 };
    });
    flops_add(dy.len());
}

/// In-place tanh.
pub fn tanh_fwd(x: &mut [f32]) {
    crate::with_avx2!(x.iter_mut().for_each(|v| *v = tanh(*v)));
    flops_add(x.len() * 10);
}

/// tanh backward in place: `dy *= 1 - y^2` where `y` is the tanh output.
pub fn tanh_bwd(dy: &mut [f32], y: &[f32]) {
    crate::with_avx2!(for (d, &v) in dy.iter_mut().zip(y) {
        *d *= 1.0 - v * v;
    });
    flops_add(dy.len() * 3);
}

/// In-place ELU (alpha 1, PyTorch `F.elu`): `x` for `x > 0`, else `e^x - 1`.
pub fn elu_fwd(x: &mut [f32]) {
    crate::with_avx2!(x.iter_mut().for_each(|v| *v = if *v > 0.0 { *v } else { exp(*v) - 1.0 }));
    flops_add(x.len() * 10);
}

/// ELU backward in place from its output `y`: `dy *= 1` where `y > 0`, else `dy *= y + 1` (= e^x).
pub fn elu_bwd(dy: &mut [f32], y: &[f32]) {
    crate::with_avx2!(for (d, &v) in dy.iter_mut().zip(y) {
        *d *= if v > 0.0 { 1.0 } else { v + 1.0 };
    });
    flops_add(dy.len() * 2);
}

/// `e^x` in f32 to about 2 ulp (Cephes `expf`: `x = n ln 2 + r`, |r| <= ln 2 / 2, degree-6 polynomial,
/// `2^n` by exponent bits), branch-free so that loops over it vectorise. Inputs are
/// clamped to [-87, 88] (results stay finite and normal).
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    // round to nearest with the 1.5 * 2^23 trick (no floor instruction on baseline x86-64)
    const ROUND: f32 = 12_582_912.0;
    let x = x.clamp(-87.0, 88.0);
    let n = (x * LOG2E + ROUND) - ROUND;
    let r = x - n * LN2_HI - n * LN2_LO;
    let y =
        ((((1.987_569_1e-4 * r + 1.398_2e-3) * r + 8.333_452e-3) * r + 4.166_579_6e-2) * r + 1.666_666_5e-1) * r + 0.5;
    let y = y * r * r + r + 1.0;
    y * f32::from_bits(((n as i32 + 127) as u32) << 23)
}

/// `tanh(x) = (e^2x - 1) / (e^2x + 1)` from [`exp`] (absolute error below 1e-6).
#[inline(always)]
pub fn tanh(x: f32) -> f32 {
    let e = exp(2.0 * x);
    (e - 1.0) / (e + 1.0)
}

/// Logistic sigmoid `1 / (1 + e^-x)` from [`exp`].
#[inline(always)]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

#[cfg(test)]
pub(crate) mod testutil {
    //! Central finite differences against analytic gradients.

    /// Checks `analytic[k]` against `(f(x + eps e_k) - f(x - eps e_k)) / 2 eps` for `idx`.
    /// f32 forward, f64 loss; the tolerance is relative with an absolute floor of 1.
    pub fn fd_check(
        name: &str,
        x: &mut [f32],
        analytic: &[f32],
        idx: impl IntoIterator<Item = usize>,
        eps: f32,
        tol: f64,
        f: impl FnMut(&[f32]) -> f64,
    ) {
        fd_check_floor(name, x, analytic, idx, eps, tol, 1.0, f)
    }

    /// [`fd_check`] with the error `|fd - an| / max(|fd|, |an|, floor)`.
    #[allow(clippy::too_many_arguments)]
    pub fn fd_check_floor(
        name: &str,
        x: &mut [f32],
        analytic: &[f32],
        idx: impl IntoIterator<Item = usize>,
        eps: f32,
        tol: f64,
        floor: f64,
        f: impl FnMut(&[f32]) -> f64,
    ) {
        fd_check_steps(name, x, analytic, idx, &[eps], tol, floor, f);
    }

    /// [`fd_check`] for functions with kinks (ReLU, `|.|`): each entry's error is the
    /// smallest over three step sizes (`eps`, `eps / 3`, `eps / 10`). A step that crosses a
    /// kink spoils one of them, a wrong gradient all.
    pub fn fd_check_kinked(
        name: &str,
        x: &mut [f32],
        analytic: &[f32],
        idx: impl IntoIterator<Item = usize>,
        eps: f32,
        tol: f64,
        f: impl FnMut(&[f32]) -> f64,
    ) {
        fd_check_steps(name, x, analytic, idx, &[eps, eps / 3.0, eps / 10.0], tol, 1.0, f);
    }

    /// Central differences at each step size in `steps`; an entry passes when its
    /// smallest error `|fd - an| / max(|fd|, |an|, floor)` is below `tol`.
    #[allow(clippy::too_many_arguments)]
    fn fd_check_steps(
        name: &str,
        x: &mut [f32],
        analytic: &[f32],
        idx: impl IntoIterator<Item = usize>,
        steps: &[f32],
        tol: f64,
        floor: f64,
        mut f: impl FnMut(&[f32]) -> f64,
    ) {
        let mut worst = 0.0f64;
        let mut n = 0;
        for k in idx {
            let x0 = x[k];
            let an = analytic[k] as f64;
            let mut best = (f64::INFINITY, 0.0);
            for &step in steps {
                x[k] = x0 + step;
                let fp = f(x);
                x[k] = x0 - step;
                let fm = f(x);
                x[k] = x0;
                let fd = (fp - fm) / (2.0 * step as f64);
                let err = (fd - an).abs() / floor.max(fd.abs().max(an.abs()));
                if err < best.0 {
                    best = (err, fd);
                }
            }
            worst = worst.max(best.0);
            assert!(
                best.0 < tol,
                "{name}[{k}]: finite difference {:.6} vs analytic {an:.6} (rel err {:.2e})",
                best.1,
                best.0
            );
            n += 1;
        }
        assert!(n > 0, "{name}: nothing checked");
        eprintln!("{name}: {n} entries, worst rel err {worst:.2e}");
    }

    /// Directional check per tensor of `layout`: for a random unit direction `d` over each
    /// tensor's entries, `(f(x + eps d) - f(x - eps d)) / 2 eps` against `analytic . d`.
    /// Aggregating over a tensor lifts the signal above the f32 rounding noise; the error
    /// is the smallest over four step sizes (`eps` down to `eps / 30`): a ReLU kink crossed or
    /// rounding noise spoils some of them, a wrong gradient all. Entry-wise checks
    /// ([`fd_check`]) catch indexing errors.
    #[allow(clippy::too_many_arguments)]
    pub fn fd_check_tensors(
        name: &str,
        layout: &crate::layout::ParamLayout,
        x: &mut [f32],
        analytic: &[f32],
        eps: f32,
        tol: f64,
        mut f: impl FnMut(&[f32]) -> f64,
    ) {
        let mut worst = (0.0f64, String::new());
        for (ti, e) in layout.entries().iter().enumerate() {
            let d = rand_vec(e.len(), 1000 + ti as u64);
            let norm = d.iter().map(|v| (*v as f64).powi(2)).sum::<f64>().sqrt();
            let x0: Vec<f32> = x[e.range()].to_vec();
            let an: f64 = e.range().zip(&d).map(|(k, v)| analytic[k] as f64 * *v as f64).sum::<f64>() / norm;
            let mut best = (f64::INFINITY, 0.0);
            for step in [eps, eps / 3.0, eps / 10.0, eps / 30.0] {
                let mut eval = |sign: f32, x: &mut [f32]| {
                    for (k, v) in e.range().zip(&d) {
                        x[k] = x0[k - e.offset] + sign * step * (*v as f64 / norm) as f32;
                    }
                    f(x)
                };
                let fp = eval(1.0, x);
                let fm = eval(-1.0, x);
                x[e.range()].copy_from_slice(&x0);
                let fd = (fp - fm) / (2.0 * step as f64);
                let err = (fd - an).abs() / fd.abs().max(an.abs()).max(0.05);
                if err < best.0 {
                    best = (err, fd);
                }
            }
            if best.0 > worst.0 {
                worst = (best.0, e.name.clone());
            }
            assert!(
                best.0 < tol,
                "{name} tensor {}: finite difference {:.6} vs analytic {an:.6} (rel err {:.2e})",
                e.name,
                best.1,
                best.0
            );
        }
        eprintln!("{name}: {} tensors, worst rel err {:.2e} ({})", layout.entries().len(), worst.0, worst.1);
    }

    /// Deterministic pseudo-random values in [-1, 1).
    pub fn rand_vec(n: usize, seed: u64) -> Vec<f32> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
        (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect()
    }

    /// `sum_k y[k] * c[k]` in f64: a loss whose gradient with respect to `y` is `c`.
    pub fn dot(y: &[f32], c: &[f32]) -> f64 {
        y.iter().zip(c).map(|(a, b)| *a as f64 * *b as f64).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::testutil::*;
    use super::*;

    #[test]
    fn linear_backward_matches_finite_differences() {
        let (rows, din, dout) = (7, 5, 4);
        let mut x = rand_vec(rows * din, 1);
        let mut w = rand_vec(dout * din, 2);
        let mut b = rand_vec(dout, 3);
        let c = rand_vec(rows * dout, 4);
        let fwd = |x: &[f32], w: &[f32], b: &[f32]| {
            let mut y = vec![0.0; rows * dout];
            linear_fwd(view(x, din, rows), w, Some(b), &mut y);
            dot(&y, &c)
        };
        let (mut dw, mut db, mut dx) = (vec![0.0; dout * din], vec![0.0; dout], vec![0.0; rows * din]);
        linear_bwd(
            view(&x, din, rows),
            &w,
            view(&c, dout, rows),
            &mut dw,
            Some(&mut db),
            Some((&mut dx, Accum::Replace)),
        );
        let (w0, b0) = (w.clone(), b.clone());
        fd_check("linear dx", &mut x, &dx, 0..rows * din, 1e-2, 1e-3, |x| fwd(x, &w0, &b0));
        let x0 = x.clone();
        fd_check("linear dw", &mut w, &dw, 0..dout * din, 1e-2, 1e-3, |w| fwd(&x0, w, &b0));
        fd_check("linear db", &mut b, &db, 0..dout, 1e-2, 1e-3, |b| fwd(&x0, &w0, b));
    }

    #[test]
    fn layernorm_backward_matches_finite_differences() {
        let (rows, w) = (6, 8);
        let mut x = rand_vec(rows * w, 5);
        let mut g = rand_vec(w, 6);
        let mut b = rand_vec(w, 7);
        let c = rand_vec(rows * w, 8);
        let fwd = |x: &[f32], g: &[f32], b: &[f32]| {
            let (mut y, mut h, mut r) = (vec![0.0; rows * w], vec![0.0; rows * w], vec![0.0; rows]);
            layernorm_fwd(x, w, g, b, &mut y, &mut h, &mut r);
            dot(&y, &c)
        };
        let (mut y, mut h, mut r) = (vec![0.0; rows * w], vec![0.0; rows * w], vec![0.0; rows]);
        layernorm_fwd(&x, w, &g, &b, &mut y, &mut h, &mut r);
        let (mut dx, mut dg, mut db) = (vec![0.0; rows * w], vec![0.0; w], vec![0.0; w]);
        layernorm_bwd(&c, w, &g, &h, &r, &mut dx, &mut dg, &mut db);
        let (g0, b0) = (g.clone(), b.clone());
        fd_check("layernorm dx", &mut x, &dx, 0..rows * w, 1e-3, 5e-3, |x| fwd(x, &g0, &b0));
        let x0 = x.clone();
        fd_check("layernorm dg", &mut g, &dg, 0..w, 1e-3, 5e-3, |g| fwd(&x0, g, &b0));
        fd_check("layernorm db", &mut b, &db, 0..w, 1e-3, 5e-3, |b| fwd(&x0, &g0, b));
    }

    #[test]
    fn layernorm_forward_is_one_row_at_a_time_bit_for_bit_at_every_width() {
        // The blocked, constant-width paths (16, 64) and the run-time one (13) against
        // the textbook row loop with the same summation order; row counts that leave
        // a partial block.
        for (w, rows) in [(16, 21), (64, 9), (13, 7), (16, 8)] {
            let x: Vec<f32> = rand_vec(rows * w, 11).iter().map(|v| v * 3.0 + 0.5).collect();
            let (g, b) = (rand_vec(w, 12), rand_vec(w, 13));
            let (mut y, mut h, mut r) = (vec![0.0; rows * w], vec![0.0; rows * w], vec![0.0; rows]);
            layernorm_fwd(&x, w, &g, &b, &mut y, &mut h, &mut r);
            for row in 0..rows {
                let xr = &x[row * w..(row + 1) * w];
                let (mean, var) = mean_var(xr);
                let rs = 1.0 / (var + LN_EPS).sqrt();
                assert_eq!(r[row].to_bits(), rs.to_bits(), "w {w} row {row}: rstd");
                for k in 0..w {
                    let hk = (xr[k] - mean) * rs;
                    assert_eq!(h[row * w + k].to_bits(), hk.to_bits(), "w {w} row {row} col {k}: xhat");
                    assert_eq!(y[row * w + k].to_bits(), (hk * g[k] + b[k]).to_bits(), "w {w} row {row} col {k}: y");
                }
            }
        }
    }

    #[test]
    fn layernorm_backward_intrinsics_are_the_portable_loop_bit_for_bit() {
        // `layernorm_bwd` (the AVX path at widths 16 and 64 where the CPU has it) against
        // the portable loop; dg and db start non-zero, as they do across a minibatch.
        for (w, rows) in [(16, 21), (64, 9), (16, 1)] {
            let dy = rand_vec(rows * w, 21);
            let h: Vec<f32> = rand_vec(rows * w, 22).iter().map(|v| v * 1.7).collect();
            let r: Vec<f32> = rand_vec(rows, 23).iter().map(|v| 1.0 + v.abs() * 4.0).collect();
            let g = rand_vec(w, 24);
            let (dg0, db0) = (rand_vec(w, 25), rand_vec(w, 26));
            let (mut dx, mut dg, mut db) = (vec![0.0; rows * w], dg0.clone(), db0.clone());
            layernorm_bwd(&dy, w, &g, &h, &r, &mut dx, &mut dg, &mut db);
            let (mut dx2, mut dg2, mut db2) = (vec![0.0; rows * w], dg0, db0);
            layernorm_bwd_impl(&dy, w, &g, &h, &r, &mut dx2, &mut dg2, &mut db2);
            for (name, a, b) in [("dx", &dx, &dx2), ("dg", &dg, &dg2), ("db", &db, &db2)] {
                for (k, (x, y)) in a.iter().zip(b.iter()).enumerate() {
                    assert_eq!(x.to_bits(), y.to_bits(), "w {w} rows {rows}: {name}[{k}] {x} vs {y}");
                }
            }
        }
    }

    #[test]
    fn activations_backward_match_finite_differences() {
        let n = 40;
        let c = rand_vec(n, 9);
        for (name, f, bw) in [
            ("relu", relu_fwd as fn(&mut [f32]), relu_bwd as fn(&mut [f32], &[f32])),
            ("tanh", tanh_fwd, tanh_bwd),
            ("elu", elu_fwd, elu_bwd),
        ] {
            // keep inputs away from the ReLU kink
            let mut x: Vec<f32> = rand_vec(n, 10).iter().map(|v| if v.abs() < 0.05 { 0.3 } else { *v }).collect();
            let mut y = x.clone();
            f(&mut y);
            let mut d = c.clone();
            bw(&mut d, &y);
            fd_check(name, &mut x, &d, 0..n, 1e-3, 1e-3, |x| {
                let mut y = x.to_vec();
                f(&mut y);
                dot(&y, &c)
            });
        }
    }

    #[test]
    fn fast_exp_tanh_sigmoid_match_std() {
        let (mut e_rel, mut t_abs, mut s_abs) = (0.0f64, 0.0f64, 0.0f64);
        for k in -200_000..=200_000 {
            let x = k as f32 * 4e-4; // [-80, 80]
            let ex = (x as f64).exp();
            e_rel = e_rel.max(((exp(x) as f64) - ex).abs() / ex);
            let xs = x / 8.0; // [-10, 10]
            t_abs = t_abs.max((tanh(xs) as f64 - (xs as f64).tanh()).abs());
            s_abs = s_abs.max((sigmoid(xs) as f64 - 1.0 / (1.0 + (-(xs as f64)).exp())).abs());
        }
        assert!(
            e_rel < 5e-7 && t_abs < 1e-6 && s_abs < 5e-7,
            "exp rel {e_rel:e} tanh abs {t_abs:e} sigmoid abs {s_abs:e}"
        );
        assert_eq!(tanh(0.0), 0.0);
        assert!(exp(-1000.0) > 0.0 && exp(1000.0).is_finite() && tanh(1000.0) == 1.0 && tanh(-1000.0) == -1.0);
    }

    #[test]
    fn strided_view_reads_a_column_block() {
        // rows of width 5; view the middle 2 features of each of 3 rows.
        let buf: Vec<f32> = (0..15).map(|v| v as f32).collect();
        let v = view_strided(&buf[1..], 2, 3, 5);
        assert_eq!(v[(0, 0)], 1.0);
        assert_eq!(v[(1, 2)], 12.0);
    }
}
