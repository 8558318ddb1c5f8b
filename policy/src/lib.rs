#![warn(missing_docs)]
//! The InforMARL network: GNN (EmbedConv + UniMP layers), MLP/GRU actor and critic,
//! forward and backward written by hand over faer, one flat parameter buffer with a
//! named layout, Adam, gradient clipping, categorical helpers and checkpoints; and the
//! layers of the off-policy baselines (MADDPG, MATD3, QMIX, VDN): ReLU trunks, the
//! straight-through Gumbel-softmax ([`gumbel`]), the QMIX and VDN mixers ([`mixer`]), twin-Q
//! temporal-difference losses ([`qloss`]).
//!
//! Two entry points compute the same function: [`Actor::forward`] batched over the
//! worlds of a [`shm_types::GraphBatch`] (training, evaluation) and [`decentral`], one
//! agent at a time from what it senses and its neighbours' messages (agent processes).

pub mod bench;
pub mod categorical;
pub mod checkpoint;
pub mod config;
pub mod decentral;
pub mod fpmode;
pub mod gnn;
pub mod gumbel;
pub mod init;
pub mod layout;
pub mod mixer;
pub mod model;
pub mod ops;
pub mod optim;
pub mod qloss;
pub mod scratch;
pub mod testgraph;
pub mod trunk;

pub use config::{EdgeFeatures, EntityState0, Layer0Agg, ModelConfig, ModelKind};
pub use layout::{Init, ParamEntry, ParamLayout};
pub use model::{init_params, Actor, ActorCache, Critic, CriticCache, SeqInput};
pub use optim::{clip_grad_norm, Adam};
