//! The trained model as the trainer holds it: architecture, where its
//! observations come from, and the actor's and critic's flat parameters.

use policy::{Actor, Critic, ModelConfig, ModelKind};
use serde::{Deserialize, Serialize};
use world_server::{ObsMode, VecEnv};

/// What the actor reads each step.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum ObsSource {
    /// InforMARL: local observation (6) plus the agent-entity graph.
    Graph,
    /// RMAPPO baselines: a flat observation in one of the world's modes.
    Flat(ObsMode),
}

/// Actor and critic with their parameters.
pub struct Model {
    /// Architecture.
    pub cfg: ModelConfig,
    /// Observation source.
    pub source: ObsSource,
    /// Actor architecture and layout.
    pub actor: Actor,
    /// Critic architecture and layout.
    pub critic: Critic,
    /// Actor parameters (flat, in `actor`'s layout).
    pub actor_params: Vec<f32>,
    /// Critic parameters (flat, in `critic`'s layout).
    pub critic_params: Vec<f32>,
}

impl Model {
    /// A freshly initialised model (orthogonal init seeded by `seed`).
    pub fn new(cfg: ModelConfig, source: ObsSource, seed: u64) -> Result<Self, String> {
        cfg.validate()?;
        let (actor_params, critic_params) = policy::init_params(&cfg, seed);
        let (actor, critic) = (Actor::new(&cfg), Critic::new(&cfg));
        Ok(Model { cfg, source, actor, critic, actor_params, critic_params })
    }

    /// Rebuilds a model around loaded parameters, checking their sizes.
    pub fn from_params(
        cfg: ModelConfig,
        source: ObsSource,
        actor_params: Vec<f32>,
        critic_params: Vec<f32>,
    ) -> Result<Self, String> {
        cfg.validate()?;
        let actor = Actor::new(&cfg);
        let critic = Critic::new(&cfg);
        if actor.num_params() != actor_params.len() || critic.num_params() != critic_params.len() {
            return Err(format!(
                "parameter counts do not match the architecture: actor {} vs {}, critic {} vs {}",
                actor_params.len(),
                actor.num_params(),
                critic_params.len(),
                critic.num_params()
            ));
        }
        Ok(Model { cfg, source, actor, critic, actor_params, critic_params })
    }

    /// Whether the network reads the graph.
    pub fn uses_graph(&self) -> bool {
        matches!(self.cfg.kind, ModelKind::InforMarl)
    }

    /// Recurrent width of actor and critic.
    pub fn hidden(&self) -> usize {
        self.cfg.hidden
    }

    /// Width of one agent's observation row in `env`.
    pub fn obs_dim(&self, env: &VecEnv) -> usize {
        match self.source {
            ObsSource::Graph => shm_types::LOCAL_OBS_DIM,
            ObsSource::Flat(mode) => env.obs_dim(mode),
        }
    }
}
