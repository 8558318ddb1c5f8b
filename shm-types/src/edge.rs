//! The edge rule of the agent-entity graph (docs/DESIGN.md section 1), written
//! once for everyone who builds edges: the world's batched graph builder, the
//! agent process's sensed list, and the test graphs of the network.
//!
//! An entity's state is `[v_x, v_y, p_x, p_y, g_x, g_y]` ([`EntityState`]):
//! velocity, position and goal (an agent's assigned goal; a goal entity or an
//! obstacle has `v = 0`, `g = p`, see [`static_entity`]). Receiver i senses
//! sender j when `|p_j - p_i|^2 < rho^2` ([`senses`] on [`squared_distance`]),
//! and the edge `j -> i` then carries
//! `x_ij = [v_j - v_i, p_j - p_i, g_j - p_i]` ([`edge_features`]) and the
//! distance `sqrt(|p_j - p_i|^2)`. [`edge`] is the whole rule in one call.
//!
//! The test compares squared distances, never distances: `d2 < rho * rho`
//! and `sqrt(d2) < rho` disagree at a few pairs in a billion, and everyone
//! must agree bit for bit on which pairs are edges (an agent waits for the
//! messages of exactly the agents it senses). The squared distance is
//! bitwise symmetric in the two points, so two agents agree on whether they
//! sense each other.

use crate::EDGE_FEAT_DIM;

/// An entity as the edge rule reads it: `[v_x, v_y, p_x, p_y, g_x, g_y]`.
pub type EntityState = [f32; 6];

/// The state of a goal entity or an obstacle at `p`: `v = 0`, `g = p`.
#[inline]
pub fn static_entity(p: [f32; 2]) -> EntityState {
    [0.0, 0.0, p[0], p[1], p[0], p[1]]
}

/// `|p_j - p_i|^2`, computed as `dx * dx + dy * dy` with `d = p_j - p_i`
/// (bitwise the same with `p_i`, `p_j` swapped).
#[inline]
pub fn squared_distance(p_i: [f32; 2], p_j: [f32; 2]) -> f32 {
    let dx = p_j[0] - p_i[0];
    let dy = p_j[1] - p_i[1];
    dx * dx + dy * dy
}

/// Whether a sender at squared distance `d2` is sensed within radius `rho`: `d2 < rho * rho`.
#[inline]
pub fn senses(d2: f32, rho: f32) -> bool {
    d2 < rho * rho
}

/// The receiver-relative features `x_ij = [v_j - v_i, p_j - p_i, g_j - p_i]` of
/// sender `j` at receiver `i`.
#[inline]
pub fn edge_features(receiver: &EntityState, sender: &EntityState) -> [f32; EDGE_FEAT_DIM] {
    let (me, f) = (receiver, sender);
    [f[0] - me[0], f[1] - me[1], f[2] - me[2], f[3] - me[3], f[4] - me[2], f[5] - me[3]]
}

/// The edge `sender -> receiver` when the receiver senses the sender within
/// `rho`: its features ([`edge_features`]) and distance `|p_j - p_i|`.
#[inline]
pub fn edge(receiver: &EntityState, sender: &EntityState, rho: f32) -> Option<([f32; EDGE_FEAT_DIM], f32)> {
    let d2 = squared_distance([receiver[2], receiver[3]], [sender[2], sender[3]]);
    senses(d2, rho).then(|| (edge_features(receiver, sender), d2.sqrt()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn features_are_relative_to_the_receiver() {
        let me = [0.5, -0.5, 1.0, 2.0, 9.0, 9.0];
        let agent = [1.5, 0.5, 1.25, 2.5, 0.0, 3.0];
        let (f, d) = edge(&me, &agent, 1.0).unwrap();
        assert_eq!(f, [1.0, 1.0, 0.25, 0.5, -1.0, 1.0]);
        assert_eq!(d, (0.25f32 * 0.25 + 0.5 * 0.5).sqrt());
        // A goal or obstacle: its own position is its goal, it does not move.
        let (f, _) = edge(&me, &static_entity([1.5, 2.0]), 1.0).unwrap();
        assert_eq!(f, [-0.5, 0.5, 0.5, 0.0, 0.5, 0.0]);
        assert!(edge(&me, &static_entity([2.0, 2.0]), 1.0).is_none(), "at exactly rho: not sensed");
        assert!(edge(&me, &static_entity([1.0, 2.0 + 1.5]), 1.0).is_none());
    }

    #[test]
    fn the_test_is_on_squared_distances_and_symmetric() {
        // A pair where `sqrt(d2) < rho` and `d2 < rho^2` disagree: the rule is the latter.
        let mut s = 0x9e37_79b9u32;
        let mut r = || {
            s ^= s << 13;
            s ^= s >> 17;
            s ^= s << 5;
            (s as f32 / u32::MAX as f32) * 2.0 - 1.0
        };
        let mut disagree = 0;
        for _ in 0..10_000 {
            let (a, b) = ([r(), r()], [r(), r()]);
            let d2 = squared_distance(a, b);
            assert_eq!(d2.to_bits(), squared_distance(b, a).to_bits());
            // With rho = sqrt(d2) rounded, `sqrt(d2) < rho` is false, but rho^2 may round above d2.
            let rho = d2.sqrt();
            let got = edge(&[0.0, 0.0, a[0], a[1], 0.0, 0.0], &static_entity(b), rho).is_some();
            assert_eq!(got, d2 < rho * rho);
            disagree += (got != (d2.sqrt() < rho)) as usize;
        }
        assert!(disagree > 0, "some boundary pairs round differently under the two tests");
    }
}
