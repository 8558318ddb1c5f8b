//! Growable scratch buffers: they grow to the largest size asked for and never shrink,
//! so a warm cache allocates nothing.

/// Makes `v` at least `n` long (new elements zero) and returns its first `n` elements.
#[inline]
pub fn grow(v: &mut Vec<f32>, n: usize) -> &mut [f32] {
    if v.len() < n {
        v.resize(n, 0.0);
    }
    &mut v[..n]
}

/// Like [`grow`], then fills the first `n` elements with zeros.
#[inline]
pub fn zeroed(v: &mut Vec<f32>, n: usize) -> &mut [f32] {
    let s = grow(v, n);
    s.fill(0.0);
    s
}

/// [`grow`] for index buffers.
#[inline]
pub fn grow_u32(v: &mut Vec<u32>, n: usize) -> &mut [u32] {
    if v.len() < n {
        v.resize(n, 0);
    }
    &mut v[..n]
}
