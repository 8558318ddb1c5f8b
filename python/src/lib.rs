//! The Python package `informarl` (PyO3 + NumPy) over the Rust crates.
//!
//! The crate has two layers:
//! - a pure-Rust core, always built and tested by `cargo test --workspace`:
//!   [`worlds`] (K worlds as the Python `VecEnv` runs them: reset and
//!   auto-reset semantics, action checking), [`entity`] (the agent-entity
//!   graph with one node per entity, the layout PyTorch Geometric reads) and
//!   [`runner`] (a trained actor acting greedily with its recurrent state per
//!   agent, exactly as `trainer eval` runs it);
//! - the bindings (`py`, only with the `python` feature that maturin turns
//!   on), which convert NumPy arrays in and out and turn every error of the
//!   core into a Python exception.
//!
//! Keeping PyO3 behind a feature means the workspace's test binaries never
//! link libpython: `cargo test --workspace --release` needs no Python at all.

#![warn(missing_docs)]

pub mod entity;
pub mod runner;
pub mod worlds;

#[cfg(feature = "python")]
mod py;

/// Offset between the trainer's training and evaluation world seeds
/// (`trainer::eval::EVAL_SEED_OFFSET`): evaluation episode `w` of `trainer
/// eval --seed S` is world `w`, episode 1, of run seed `S + EVAL_SEED_OFFSET`.
pub const EVAL_SEED_OFFSET: u64 = trainer::eval::EVAL_SEED_OFFSET;
