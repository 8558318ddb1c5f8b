//! Sizes and codes fixed by the task definition.

/// Width of an agent's local observation `[v_i (2), p_i (2), g_i - p_i (2)]`.
pub const LOCAL_OBS_DIM: usize = 6;

/// Width of an edge's receiver-relative entity features
/// `x_ij = [v_j - v_i (2), p_j - p_i (2), g_j - p_i (2)]` (docs/DESIGN.md section 1).
/// The entity type travels separately as an integer code.
pub const EDGE_FEAT_DIM: usize = 6;

/// Number of discrete actions: 0 no-op, 1 +x, 2 -x, 3 +y, 4 -y.
pub const NUM_ACTIONS: usize = 5;

/// Index of the largest entry, the first on ties: the greedy action of a row of
/// logits. One rule for the network (`policy::categorical::argmax`), the contact
/// shield's first choice and an agent's announced action, which must agree.
#[inline]
pub fn argmax(x: &[f32]) -> usize {
    let mut best = 0;
    for (i, &v) in x.iter().enumerate() {
        if v > x[best] {
            best = i;
        }
    }
    best
}

/// Number of entity types (agent, goal, obstacle).
pub const NUM_ENTITY_TYPES: usize = 3;

/// Entity type code of an agent.
pub const TYPE_AGENT: u8 = 0;
/// Entity type code of a goal (or landmark / formation target).
pub const TYPE_GOAL: u8 = 1;
/// Entity type code of an obstacle.
pub const TYPE_OBSTACLE: u8 = 2;

/// Default sensing radius rho (docs/DESIGN.md section 1).
pub const DEFAULT_SENSING_RADIUS: f32 = 1.0;

/// Default episode length in steps (a time limit, not a terminal state).
pub const DEFAULT_EPISODE_LEN: usize = 25;
