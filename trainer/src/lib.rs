#![warn(missing_docs)]
//! MAPPO training of the shared InforMARL policy (and the paper's RMAPPO
//! baselines), read top to bottom:
//!
//! - [`config`]: the one config struct, authors' defaults;
//! - [`rollout`]: in-process collection over K worlds on both cores;
//! - [`gae`], [`valuenorm`]: advantages, returns, value-target normalisation;
//! - [`loss`]: clipped surrogate, entropy, clipped Huber value loss, their gradients;
//! - [`ppo`]: the update (epochs of recurrent minibatches, clip, Adam);
//! - [`algo`]: the algorithm seam; [`mappo`]: MAPPO behind it; [`offpolicy`]: MADDPG, MATD3, QMIX, VDN behind it;
//! - [`run`]: a training run with metrics, checkpoints and resume, for any algorithm; [`ckpt`] MAPPO's files;
//! - [`stages`]: a run of two stages (the transfer preset's refinement) in one command;
//! - [`eval`]: greedy evaluation and the paper's table; [`plot`]: learning curves;
//! - [`render`]: one greedy episode as GIF frames;
//! - [`diagnose`]: what changes inside a policy and its episodes as the agent count grows;
//! - [`experiment`]: the paper's experiments as commands (runs, tables, plots);
//! - [`bench`]: training throughput.
//!
//! Every implementation detail and its source is listed in `trainer/DETAILS.md`.

pub mod algo;
pub mod bench;
pub mod ckpt;
pub mod config;
pub mod diagnose;
pub mod eval;
pub mod experiment;
pub mod gae;
pub mod loss;
pub mod mappo;
pub mod model;
pub mod offpolicy;
pub mod plot;
pub mod ppo;
pub mod recipe;
pub mod render;
pub mod rollout;
pub mod run;
pub mod stages;
pub mod swarm_collect;
pub mod valuenorm;
