//! The architecture description shared by actor, critic, checkpoints and the trainer.

use serde::{Deserialize, Serialize};
use shm_types::{LOCAL_OBS_DIM, NUM_ENTITY_TYPES};

/// Which network family to build.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum ModelKind {
    /// InforMARL: GNN over the agent-entity graph, actor input `[o_i (6), x_agg_i]`,
    /// critic input the mean over agents of its own GNN's `x_agg`.
    InforMarl,
    /// RMAPPO baselines (no GNN): the actor reads a flat observation of width
    /// `obs_dim` per agent; the critic reads the concatenation of all `agents`
    /// observations of a world (width `agents * obs_dim`).
    Mlp {
        /// Width of one agent's flat observation.
        obs_dim: usize,
        /// Agents per world (fixes the critic's input width `agents * obs_dim`).
        agents: usize,
    },
}

/// The edge feature `e_ij` used in the keys and values of the attention layers
/// and at the end of the layer-0 input.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum EdgeFeatures {
    /// The paper's form: the distance `|p_j - p_i|` (1 number).
    Distance,
    /// `[p_j - p_i (2), |p_j - p_i|]` (3 numbers): a neighbour's message arrives with its direction.
    RelPosDistance,
}

impl EdgeFeatures {
    /// Width of the edge feature vector.
    pub fn dim(self) -> usize {
        match self {
            EdgeFeatures::Distance => 1,
            EdgeFeatures::RelPosDistance => 3,
        }
    }

    /// Writes the edge feature of an edge with receiver-relative features `feat` and distance `dist`.
    #[inline]
    pub fn write(self, feat: &[f32; shm_types::EDGE_FEAT_DIM], dist: f32, out: &mut [f32]) {
        match self {
            EdgeFeatures::Distance => out[0] = dist,
            EdgeFeatures::RelPosDistance => {
                out[0] = feat[2];
                out[1] = feat[3];
                out[2] = dist;
            }
        }
    }
}

/// How layer 0 aggregates the messages of a receiver's sensed entities.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Layer0Agg {
    /// The paper's form: the sum (its scale grows with the number of sensed entities).
    Sum,
    /// The mean over the sensed entities (scale independent of the count; zero when none).
    Mean,
    /// The sum divided by the square root of the count.
    SqrtScaled,
    /// Attention pooling: weights `softmax_j(w . m_ij)` with a learned vector `w`
    /// (`gnn.embed.attn.weight`, zero at init: the mean), so an agent can weigh its
    /// nearest entities above the rest whatever their number.
    Attention,
}

impl Layer0Agg {
    /// The factor applied to the sum of `deg` messages.
    #[inline]
    /// (Attention: not a fixed factor; 1.)
    pub fn scale(self, deg: usize) -> f32 {
        match (self, deg) {
            (_, 0) | (Layer0Agg::Sum, _) | (Layer0Agg::Attention, _) => 1.0,
            (Layer0Agg::Mean, d) => 1.0 / d as f32,
            (Layer0Agg::SqrtScaled, d) => 1.0 / (d as f32).sqrt(),
        }
    }
}

/// The layer-0 state `h^0` of goals and obstacles (senders without incoming edges).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum EntityState0 {
    /// The paper's form: zero (an empty sum), so from layer 1 on goals and obstacles look alike.
    Zero,
    /// A learned vector per entity type (goal, obstacle).
    PerType,
}

/// Architecture of the actor and critic networks. Defaults are the paper's InforMARL.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ModelConfig {
    /// Network family: InforMARL (GNN) or the plain MLP/GRU baselines.
    pub kind: ModelKind,
    /// Number of UniMP / TransformerConv layers after the embedding layer (paper table: 2).
    pub gnn_layers: usize,
    /// Width of every GNN state `h^l` (paper: 16).
    pub gnn_hidden: usize,
    /// Attention heads per TransformerConv layer, averaged (paper: 3).
    pub heads: usize,
    /// Width of the entity-type embedding in layer 0 (authors' code: 2, so that the
    /// layer-0 input is 6 + 2 + 1 = 9; the paper's table says 3).
    pub type_embed: usize,
    /// Width of the actor/critic MLP layers and of the GRU state (paper: 64).
    pub hidden: usize,
    /// GRU between the MLP and the output head (RMAPPO / InforMARL: true).
    pub recurrent: bool,
    /// Edge features in layer 0 and in the attention keys and values.
    pub edge_features: EdgeFeatures,
    /// Layer-0 state of goals and obstacles.
    pub entity_state0: EntityState0,
    /// Layer-0 aggregation over the sensed entities (checkpoints from before this
    /// option read as the paper's sum).
    pub layer0_agg: Layer0Agg,
    /// InforMARL only: `Some(n)` gives the critic the concatenation of the `n`
    /// agents' local observations instead of its own GNN's aggregation (the paper's
    /// critic ablation; fixes N for the critic, the actor still runs with any N).
    /// `None` (default): the graph critic.
    pub critic_concat_agents: Option<usize>,
}

impl Default for ModelConfig {
    fn default() -> Self {
        ModelConfig {
            kind: ModelKind::InforMarl,
            gnn_layers: 2,
            gnn_hidden: 16,
            heads: 3,
            type_embed: 2,
            hidden: 64,
            recurrent: true,
            edge_features: EdgeFeatures::Distance,
            entity_state0: EntityState0::Zero,
            layer0_agg: Layer0Agg::Sum,
            critic_concat_agents: None,
        }
    }
}

impl ModelConfig {
    /// The baseline RMAPPO configuration for flat observations of width `obs_dim` and `agents` agents.
    pub fn mlp(obs_dim: usize, agents: usize) -> Self {
        ModelConfig { kind: ModelKind::Mlp { obs_dim, agents }, ..Default::default() }
    }

    /// Width of one agent's observation row in [`crate::SeqInput::obs`].
    pub fn obs_dim(&self) -> usize {
        match self.kind {
            ModelKind::InforMarl => LOCAL_OBS_DIM,
            ModelKind::Mlp { obs_dim, .. } => obs_dim,
        }
    }

    /// Checks that the configuration describes a buildable network; the error names the field.
    pub fn validate(&self) -> Result<(), String> {
        if self.hidden == 0 {
            return Err("hidden must be > 0".into());
        }
        match self.kind {
            ModelKind::InforMarl => {
                if self.gnn_hidden == 0 {
                    return Err("gnn_hidden must be > 0".into());
                }
                if self.heads == 0 {
                    return Err("heads must be > 0".into());
                }
                if self.type_embed == 0 {
                    return Err("type_embed must be > 0".into());
                }
            }
            ModelKind::Mlp { obs_dim, agents } => {
                if obs_dim == 0 {
                    return Err("kind.Mlp.obs_dim must be > 0".into());
                }
                if agents == 0 {
                    return Err("kind.Mlp.agents must be > 0".into());
                }
            }
        }
        if self.critic_concat_agents == Some(0) {
            return Err("critic_concat_agents must be at least 1".into());
        }
        if self.critic_concat_agents.is_some() && !matches!(self.kind, ModelKind::InforMarl) {
            return Err("critic_concat_agents is an InforMARL option (the MLP critic always concatenates)".into());
        }
        if self.gnn_hidden > 4096 || self.hidden > 4096 || self.heads > 64 || self.gnn_layers > 64 {
            return Err("gnn_hidden / hidden / heads / gnn_layers implausibly large".into());
        }
        Ok(())
    }

    /// Width of the layer-0 input per edge: `[x_ij (6), Emb(type) (type_embed), e_ij]`.
    pub fn layer0_in(&self) -> usize {
        shm_types::EDGE_FEAT_DIM + self.type_embed + self.edge_features.dim()
    }

    /// Number of entity types the embedding table covers.
    pub fn num_types(&self) -> usize {
        NUM_ENTITY_TYPES
    }
}
