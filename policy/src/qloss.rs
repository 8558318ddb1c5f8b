//! Temporal-difference targets and losses of the off-policy baselines, with twin Q heads
//! (MATD3: one critic trunk, two `Linear(hidden, 1)` heads side by side, i.e. a head of
//! width H = 2; MADDPG: H = 1).
//!
//! - target: `y = r + gamma (1 - done) min_h Q'_h(s', a')` (the minimum over the target
//!   critic's heads; no gradient flows into it);
//! - loss: `sum_h sum_b (Q_h(s, a)_b - y_b)^2 / count` (the authors sum the heads' mean
//!   squared errors), gradient `dQ_h = 2 (Q_h - y) / count`.
//!
//! Shapes: B samples, `q [B, H]` row-major, `y [B]`.

/// Writes `y [B] = r + gamma (1 - done) min_h qnext[b, h]` (`qnext [B, H]`).
pub fn td_targets(r: &[f32], done: &[bool], qnext: &[f32], heads: usize, gamma: f32, y: &mut [f32]) {
    assert!(r.len() == y.len() && done.len() == y.len() && qnext.len() == y.len() * heads, "td_targets: lengths");
    for (((yb, &rb), &d), qn) in y.iter_mut().zip(r).zip(done).zip(qnext.chunks_exact(heads)) {
        let m = qn.iter().copied().fold(f32::INFINITY, f32::min);
        *yb = if d { rb } else { rb + gamma * m };
    }
}

/// Adds `sum_h sum_b (q[b, h] - y[b])^2 / count` of these samples to the returned loss
/// (f64) and writes its gradient `dq [B, H]`. `count` is the sample count of the whole
/// batch (a shard of it passes the same count).
pub fn mse_heads(q: &[f32], y: &[f32], heads: usize, count: usize, dq: &mut [f32]) -> f64 {
    assert!(q.len() == y.len() * heads && dq.len() == q.len(), "mse_heads: lengths");
    let inv = 1.0 / count as f32;
    let mut loss = 0.0f64;
    for ((qb, &yb), db) in q.chunks_exact(heads).zip(y).zip(dq.chunks_exact_mut(heads)) {
        for (&qh, dh) in qb.iter().zip(db.iter_mut()) {
            let e = qh - yb;
            loss += (e as f64) * (e as f64);
            *dh = 2.0 * e * inv;
        }
    }
    loss / count as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layout::ParamLayout;
    use crate::ops::testutil::{fd_check, fd_check_tensors, rand_vec};
    use crate::trunk::{Activation, Trunk, TrunkCache};
    use rand::SeedableRng;

    #[test]
    fn targets_take_the_smaller_head_and_stop_at_terminals() {
        let mut y = [0.0; 3];
        td_targets(&[1.0, 2.0, 3.0], &[false, true, false], &[5.0, 4.0, 9.0, 9.0, -1.0, 2.0], 2, 0.5, &mut y);
        assert_eq!(y, [3.0, 2.0, 2.5]);
    }

    #[test]
    fn twin_head_critic_loss_matches_finite_differences() {
        // A ReLU critic trunk with two heads (MATD3's twin Q), the summed MSE of both heads
        // against fixed targets: parameters and input (the action part of it feeds the actor).
        let (din, hid, b, heads) = (6, 5, 9, 2);
        let mut layout = ParamLayout::new();
        let trunk = Trunk::with_activation("", din, hid, heads, 1.0, false, Activation::Relu, &mut layout);
        let mut params = vec![0.0; layout.len()];
        layout.init(&mut params, &mut rand_pcg::Pcg64Mcg::seed_from_u64(11));
        for (p, r) in params.iter_mut().zip(rand_vec(layout.len(), 12)) {
            *p += 0.1 * r;
        }
        let mut x = rand_vec(b * din, 13);
        let y = rand_vec(b, 14);
        let loss = |p: &[f32], x: &[f32], c: &mut TrunkCache| -> (f64, Vec<f32>) {
            c.input(b, din).copy_from_slice(x);
            trunk.forward(p, c, 1, b, &vec![false; b], 1, &[]);
            let mut dq = vec![0.0; b * heads];
            let l = mse_heads(c.out(), &y, heads, b, &mut dq);
            (l, dq)
        };
        let mut c = TrunkCache::default();
        let (_, dq) = loss(&params, &x, &mut c);
        let mut grads = vec![0.0; layout.len()];
        trunk.backward(&params, &mut c, &dq, &mut grads);
        let dx = c.dz().to_vec();
        let mut c2 = TrunkCache::default();
        let x0 = x.clone();
        fd_check("twin critic params", &mut params, &grads, 0..layout.len(), 1e-3, 5e-3, |p| loss(p, &x0, &mut c2).0);
        fd_check_tensors("twin critic tensors", &layout, &mut params, &grads, 1e-2, 2e-3, |p| loss(p, &x0, &mut c2).0);
        let p0 = params.clone();
        fd_check("twin critic input", &mut x, &dx, 0..b * din, 1e-3, 5e-3, |x| loss(&p0, x, &mut c2).0);
    }
}
