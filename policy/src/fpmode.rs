//! The floating-point mode of the threads that run the network: subnormal
//! (denormal) numbers flushed to zero.
//!
//! Why: as a policy trains, some activations, gradients and Adam moments decay
//! into the subnormal range (below 1.2e-38 in f32). Intel CPUs compute on
//! subnormals through a slow microcode path; a trained network's update was
//! measured 2.7x slower than a fresh one's on an AVX-512 Xeon. Flushing them
//! to zero costs nothing in accuracy at these magnitudes and keeps the speed
//! of a fresh network for the whole run.
//!
//! How: on x86_64 the MXCSR register's flush-to-zero (results) and
//! denormals-are-zero (inputs) bits; on aarch64 the FPCR's FZ bit (both);
//! elsewhere nothing. The mode is per thread. [`FlushGuard`] sets it for a
//! scope and restores the previous mode, so a library caller's own thread is
//! left as it was; binaries call [`enable_for_this_thread`] first thing in
//! `main` (threads created afterwards inherit it, as POSIX specifies) and
//! every compute thread the trainer spawns starts with a guard of its own.
//!
//! The network's entry points (batched forward and backward, the
//! decentralised layers, Adam) call [`note_compute`], which counts the calls
//! that ran without the mode, so a test can show that the threads that do
//! the work have it ([`compute_counts`]).
//!
//! Determinism: the mode changes results only where a subnormal occurs, and
//! every path that must agree (in-process and swarm, a run and its resume)
//! runs with it.

use std::sync::atomic::{AtomicU64, Ordering};

#[cfg(target_arch = "x86_64")]
mod imp {
    /// MXCSR flush-to-zero (bit 15) and denormals-are-zero (bit 6).
    const BITS: u32 = 0x8040;

    #[inline]
    pub fn read() -> u32 {
        let mut csr: u32 = 0;
        // SAFETY: stmxcsr stores the 32-bit MXCSR register into the given memory.
        unsafe { std::arch::asm!("stmxcsr [{}]", in(reg) &mut csr, options(nostack, preserves_flags)) };
        csr
    }

    #[inline]
    pub fn write(csr: u32) {
        // SAFETY: ldmxcsr loads MXCSR from memory; only the mode bits of a value read
        // from the register itself are changed, so no reserved bit is set.
        unsafe { std::arch::asm!("ldmxcsr [{}]", in(reg) &csr, options(nostack, readonly, preserves_flags)) };
    }

    #[inline]
    pub fn with_flush(v: u32) -> u32 {
        v | BITS
    }

    #[inline]
    pub fn flushing(v: u32) -> bool {
        v & BITS == BITS
    }
}

#[cfg(target_arch = "aarch64")]
mod imp {
    /// FPCR flush-to-zero (bit 24): subnormal inputs and results become zero.
    const BITS: u64 = 1 << 24;

    #[inline]
    pub fn read() -> u64 {
        let v: u64;
        // SAFETY: reading FPCR has no side effects.
        unsafe { std::arch::asm!("mrs {}, fpcr", out(reg) v, options(nomem, nostack, preserves_flags)) };
        v
    }

    #[inline]
    pub fn write(v: u64) {
        // SAFETY: writes back a value read from FPCR with only the FZ bit changed.
        unsafe { std::arch::asm!("msr fpcr, {}", in(reg) v, options(nomem, nostack, preserves_flags)) };
    }

    #[inline]
    pub fn with_flush(v: u64) -> u64 {
        v | BITS
    }

    #[inline]
    pub fn flushing(v: u64) -> bool {
        v & BITS == BITS
    }
}

#[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
mod imp {
    #[inline]
    pub fn read() -> u32 {
        0
    }
    #[inline]
    pub fn write(_: u32) {}
    #[inline]
    pub fn with_flush(v: u32) -> u32 {
        v
    }
    #[inline]
    pub fn flushing(_: u32) -> bool {
        true
    }
}

/// Whether this architecture has a flush mode that this module sets (x86_64, aarch64).
pub const SUPPORTED: bool = cfg!(any(target_arch = "x86_64", target_arch = "aarch64"));

/// True when subnormals are flushed to zero on this thread (always true where
/// the architecture has no such mode to set).
#[inline]
pub fn in_force() -> bool {
    imp::flushing(imp::read())
}

/// Sets the flush mode on this thread for good (binaries: first thing in `main`,
/// before any thread is spawned, so that every thread inherits it).
pub fn enable_for_this_thread() {
    let v = imp::read();
    if !imp::flushing(v) {
        imp::write(imp::with_flush(v));
    }
}

/// Sets the flush mode on this thread until dropped, then restores the previous mode.
#[must_use = "the mode is restored when the guard is dropped"]
pub struct FlushGuard {
    saved: Option<RawMode>,
}

#[cfg(target_arch = "aarch64")]
type RawMode = u64;
#[cfg(not(target_arch = "aarch64"))]
type RawMode = u32;

impl FlushGuard {
    /// Enters the flush mode (a no-op when it is already in force).
    #[inline]
    pub fn new() -> Self {
        let v = imp::read();
        if imp::flushing(v) {
            FlushGuard { saved: None }
        } else {
            imp::write(imp::with_flush(v));
            FlushGuard { saved: Some(v) }
        }
    }
}

impl Default for FlushGuard {
    fn default() -> Self {
        Self::new()
    }
}

impl Drop for FlushGuard {
    fn drop(&mut self) {
        if let Some(v) = self.saved {
            imp::write(v);
        }
    }
}

/// Runs `f` with the flush mode in force on this thread (the body of a compute thread).
#[inline]
pub fn flushed<R>(f: impl FnOnce() -> R) -> R {
    let _g = FlushGuard::new();
    f()
}

static CALLS: AtomicU64 = AtomicU64::new(0);
static UNFLUSHED: AtomicU64 = AtomicU64::new(0);

/// Called at the network's entry points: counts the call, and the call as
/// unflushed when the mode is not in force on this thread.
#[inline]
pub fn note_compute() {
    CALLS.fetch_add(1, Ordering::Relaxed);
    if !in_force() {
        UNFLUSHED.fetch_add(1, Ordering::Relaxed);
    }
}

/// `(calls, calls without the flush mode)` of the network's entry points in this process so far.
pub fn compute_counts() -> (u64, u64) {
    (CALLS.load(Ordering::Relaxed), UNFLUSHED.load(Ordering::Relaxed))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::hint::black_box;

    /// A product whose exact result (1e-40) is subnormal in f32.
    fn tiny_product() -> f32 {
        black_box(1e-20f32) * black_box(1e-20f32)
    }

    #[test]
    fn the_guard_flushes_subnormals_and_restores_the_mode() {
        // A fresh thread starts in the IEEE default mode (no flushing)...
        std::thread::spawn(|| {
            if !SUPPORTED {
                return;
            }
            assert!(!in_force());
            assert!(tiny_product() > 0.0, "IEEE mode keeps the subnormal result");
            {
                let _g = FlushGuard::new();
                assert!(in_force());
                assert_eq!(tiny_product(), 0.0, "the subnormal result is flushed to zero");
                // a subnormal input reads as zero (x86 DAZ, arm FZ)
                let sub = black_box(f32::from_bits(1));
                assert_eq!(sub * black_box(1e30f32), 0.0);
                let _nested = FlushGuard::new();
            }
            assert!(!in_force(), "the previous mode is restored");
            assert!(tiny_product() > 0.0);
        })
        .join()
        .unwrap();
    }

    #[test]
    fn threads_spawned_after_enabling_inherit_the_mode() {
        std::thread::spawn(|| {
            if !SUPPORTED {
                return;
            }
            enable_for_this_thread();
            let child = std::thread::spawn(in_force).join().unwrap();
            assert!(child, "a thread created after enable_for_this_thread inherits the mode");
            let scoped = std::thread::scope(|s| s.spawn(in_force).join().unwrap());
            assert!(scoped);
        })
        .join()
        .unwrap();
    }
}
