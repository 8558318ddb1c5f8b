//! The particle physics of the authors' environment (docs/REFERENCE.md "Physics"):
//! constants, the soft contact model, and semi-implicit integration.
//!
//! Step order, per world: (1) action force `F = mass * 5 * u`; (2) contact
//! forces from the distances at the start of the step (see
//! [`contact_penetration`]); (3) per movable entity `v *= 1 - damping`,
//! `v += F / m * dt`, clamp `|v| <= max_speed`, `p += v * dt`. Only agents
//! move; goals do not collide; obstacles collide and stay put.

/// Integration time step (s).
pub const DT: f32 = 0.1;
/// Velocity damping per step.
pub const DAMPING: f32 = 0.25;
/// Contact stiffness.
pub const CONTACT_FORCE: f32 = 100.0;
/// Softplus width k of the contact model.
pub const CONTACT_MARGIN: f32 = 1.0e-3;
/// Speed limit of agents.
pub const MAX_SPEED: f32 = 2.0;
/// Action sensitivity (acceleration per unit action).
pub const ACCEL: f32 = 5.0;
/// Mass of every entity.
pub const MASS: f32 = 1.0;
/// Radius of agents (the authors' environment; a task may use another, see
/// [`crate::scenarios::Scenario::agent_radius`]).
pub const AGENT_RADIUS: f32 = 0.05;
/// Radius of goals and obstacles.
pub const ENTITY_RADIUS: f32 = 0.05;
/// Goal-reached threshold on the distance to the goal (every task).
pub const GOAL_DIST: f32 = 0.05;
/// The paper's penalty per collision event in Target (the authors' code).
pub const COLLISION_PENALTY: f32 = 5.0;

/// Beyond `(d - dmin) / k > SOFTPLUS_CUTOFF` the contact force is below
/// `CONTACT_FORCE * k * e^-40 ~ 4e-19`: far under f32 resolution of any
/// velocity here, so such pairs are skipped.
pub const SOFTPLUS_CUTOFF: f32 = 40.0;

/// Centre distance below which the contact direction is undefined.
pub const MIN_CONTACT_DIST: f32 = 1e-9;

/// Unit action vectors: 0 no-op, 1 +x, 2 -x, 3 +y, 4 -y.
pub const ACTION_DIRS: [[f32; 2]; shm_types::NUM_ACTIONS] =
    [[0.0, 0.0], [1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]];

/// Distance up to which a pair with contact distance `dmin` feels a force.
#[inline]
pub fn contact_range(dmin: f32) -> f32 {
    dmin + SOFTPLUS_CUTOFF * CONTACT_MARGIN
}

/// The same constants in f64, for the f64 replay path (values identical to
/// the f32 ones up to f32 rounding; checked in a test).
pub mod exact {
    /// See [`super::DT`].
    pub const DT: f64 = 0.1;
    /// See [`super::DAMPING`].
    pub const DAMPING: f64 = 0.25;
    /// See [`super::CONTACT_FORCE`].
    pub const CONTACT_FORCE: f64 = 100.0;
    /// See [`super::CONTACT_MARGIN`].
    pub const CONTACT_MARGIN: f64 = 1.0e-3;
    /// See [`super::MAX_SPEED`].
    pub const MAX_SPEED: f64 = 2.0;
    /// See [`super::ACCEL`].
    pub const ACCEL: f64 = 5.0;
    /// See [`super::MASS`].
    pub const MASS: f64 = 1.0;
    /// See [`super::SOFTPLUS_CUTOFF`].
    pub const SOFTPLUS_CUTOFF: f64 = 40.0;
    /// See [`super::MIN_CONTACT_DIST`].
    pub const MIN_CONTACT_DIST: f64 = 1e-9;
    /// See [`super::AGENT_RADIUS`].
    pub const AGENT_RADIUS: f64 = 0.05;
    /// See [`super::ENTITY_RADIUS`].
    pub const ENTITY_RADIUS: f64 = 0.05;
    /// See [`super::GOAL_DIST`].
    pub const GOAL_DIST: f64 = 0.05;
    /// See [`crate::scenarios::target::GOAL_REWARD`].
    pub const GOAL_REWARD: f64 = 5.0;
    /// See [`super::COLLISION_PENALTY`].
    pub const COLLISION_PENALTY: f64 = 5.0;
}

/// Floating-point types the physics kernels run in: `f32` (the worlds) and
/// `f64` (replays, which must track the authors' f64 environment closely).
pub trait Real:
    Copy
    + PartialOrd
    + std::ops::Add<Output = Self>
    + std::ops::Sub<Output = Self>
    + std::ops::Mul<Output = Self>
    + std::ops::Div<Output = Self>
    + std::ops::Neg<Output = Self>
    + std::ops::AddAssign
{
    /// A constant given in f64.
    fn c(v: f64) -> Self;
    /// Square root.
    fn sqrt(self) -> Self;
    /// `e^self`.
    fn exp(self) -> Self;
    /// `ln(1 + self)`.
    fn ln_1p(self) -> Self;
    /// Absolute value.
    fn abs(self) -> Self;
    /// Larger of the two.
    fn max(self, o: Self) -> Self;
}

macro_rules! impl_real {
    ($t:ty) => {
        impl Real for $t {
            #[inline]
            fn c(v: f64) -> Self {
                v as $t
            }
            #[inline]
            fn sqrt(self) -> Self {
                <$t>::sqrt(self)
            }
            #[inline]
            fn exp(self) -> Self {
                <$t>::exp(self)
            }
            #[inline]
            fn ln_1p(self) -> Self {
                <$t>::ln_1p(self)
            }
            #[inline]
            fn abs(self) -> Self {
                <$t>::abs(self)
            }
            #[inline]
            fn max(self, o: Self) -> Self {
                <$t>::max(self, o)
            }
        }
    };
}
impl_real!(f32);
impl_real!(f64);

/// Soft penetration `k * ln(1 + exp(-(d - dmin) / k))`, exactly 0 beyond the cutoff.
#[inline]
pub fn contact_penetration<R: Real>(d: R, dmin: R) -> R {
    let k = R::c(exact::CONTACT_MARGIN);
    let x = -(d - dmin) / k;
    if x < -R::c(exact::SOFTPLUS_CUTOFF) {
        return R::c(0.0);
    }
    // Stable softplus: max(x, 0) + ln(1 + e^-|x|).
    k * (x.max(R::c(0.0)) + (-x.abs()).exp().ln_1p())
}

/// Contact force on `a` from `b` given `delta = p_a - p_b` and `d = |delta|`
/// (b receives the opposite). Zero when the centres (nearly) coincide,
/// `d < MIN_CONTACT_DIST`: the reference divides by zero there, and f32
/// would overflow to a non-finite force.
#[inline]
pub fn contact_force<R: Real>(dx: R, dy: R, d: R, dmin: R) -> (R, R) {
    let pen = contact_penetration(d, dmin);
    if pen == R::c(0.0) || d < R::c(exact::MIN_CONTACT_DIST) {
        return (R::c(0.0), R::c(0.0));
    }
    let s = R::c(exact::CONTACT_FORCE) * pen / d;
    (s * dx, s * dy)
}

/// Integrates one movable entity with total force `f`: damping, force,
/// speed clamp, position update, in the reference order.
#[inline]
pub fn integrate_one<R: Real>(p: &mut [R; 2], v: &mut [R; 2], f: [R; 2]) {
    let dt = R::c(exact::DT);
    let keep = R::c(1.0 - exact::DAMPING);
    let inv_m = R::c(1.0 / exact::MASS);
    let max = R::c(exact::MAX_SPEED);
    let mut ux = v[0] * keep + f[0] * inv_m * dt;
    let mut uy = v[1] * keep + f[1] * inv_m * dt;
    let s2 = ux * ux + uy * uy;
    if s2 > max * max {
        let s = s2.sqrt();
        ux = ux / s * max;
        uy = uy / s * max;
    }
    *v = [ux, uy];
    p[0] += ux * dt;
    p[1] += uy * dt;
}

/// Integrates agents with total forces `fx, fy` (shape `[A]` for A agents),
/// struct-of-arrays; see [`integrate_one`].
#[inline]
pub fn integrate(px: &mut [f32], py: &mut [f32], vx: &mut [f32], vy: &mut [f32], fx: &[f32], fy: &[f32]) {
    let n = px.len();
    let (py, vx, vy, fx, fy) = (&mut py[..n], &mut vx[..n], &mut vy[..n], &fx[..n], &fy[..n]);
    for i in 0..n {
        let (mut p, mut v) = ([px[i], py[i]], [vx[i], vy[i]]);
        integrate_one(&mut p, &mut v, [fx[i], fy[i]]);
        [px[i], py[i]] = p;
        [vx[i], vy[i]] = v;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn softplus_matches_naive_formula_and_vanishes_far_away() {
        for &d in &[0.0f32, 0.05, 0.099, 0.1, 0.101, 0.11, 0.13] {
            let naive = CONTACT_MARGIN as f64 * (1.0 + (-(d as f64 - 0.1) / CONTACT_MARGIN as f64).exp()).ln();
            let got = contact_penetration(d, 0.1) as f64;
            assert!((got - naive).abs() <= 1e-6 * naive.max(1e-3), "d={d}: {got} vs {naive}");
        }
        assert_eq!(contact_penetration(0.1 + 0.0401, 0.1), 0.0);
        assert!(contact_penetration(0.1 + 0.039, 0.1) > 0.0);
        assert!(contact_range(0.1) > 0.139 && contact_range(0.1) < 0.141);
    }

    #[test]
    fn f64_constants_match_the_f32_ones() {
        assert_eq!(exact::DT as f32, DT);
        assert_eq!(exact::DAMPING as f32, DAMPING);
        assert_eq!(exact::CONTACT_FORCE as f32, CONTACT_FORCE);
        assert_eq!(exact::CONTACT_MARGIN as f32, CONTACT_MARGIN);
        assert_eq!(exact::MAX_SPEED as f32, MAX_SPEED);
        assert_eq!(exact::ACCEL as f32, ACCEL);
        assert_eq!(exact::MASS as f32, MASS);
        assert_eq!(exact::SOFTPLUS_CUTOFF as f32, SOFTPLUS_CUTOFF);
        assert_eq!(exact::MIN_CONTACT_DIST as f32, MIN_CONTACT_DIST);
        assert_eq!(exact::AGENT_RADIUS as f32, AGENT_RADIUS);
        assert_eq!(exact::ENTITY_RADIUS as f32, ENTITY_RADIUS);
        assert_eq!(exact::GOAL_DIST as f32, GOAL_DIST);
        assert_eq!(exact::GOAL_REWARD as f32, crate::scenarios::target::GOAL_REWARD);
        assert_eq!(exact::COLLISION_PENALTY as f32, COLLISION_PENALTY);
    }

    #[test]
    fn deep_contact_is_linear_in_overlap() {
        // Deep inside, pen ~ dmin - d, force = 100 * overlap along the normal.
        let (fx, fy) = contact_force(0.06, 0.0, 0.06, 0.1);
        assert!((fx - 100.0 * 0.04).abs() < 1e-4 && fy == 0.0, "{fx}");
        assert_eq!(contact_force(0.0, 0.0, 0.0, 0.1), (0.0, 0.0));
    }

    #[test]
    fn integration_follows_reference_order_and_clamps_speed() {
        let (mut px, mut py, mut vx, mut vy) = (vec![0.0f32; 2], vec![0.0f32; 2], vec![1.0f32, 1.9], vec![0.0f32; 2]);
        integrate(&mut px, &mut py, &mut vx, &mut vy, &[5.0, 5.0], &[0.0, 0.0]);
        // agent 0: 1 * 0.75 + 5 * 0.1 = 1.25; agent 1: 1.425 + 0.5 = 1.925 < 2.
        assert!((vx[0] - 1.25).abs() < 1e-6 && (px[0] - 0.125).abs() < 1e-6);
        assert!((vx[1] - 1.925).abs() < 1e-6);
        integrate(&mut px, &mut py, &mut vx, &mut vy, &[5.0, 50.0], &[0.0, 50.0]);
        let s = (vx[1] * vx[1] + vy[1] * vy[1]).sqrt();
        assert!((s - MAX_SPEED).abs() < 1e-5, "{s}");
        // Under full thrust from rest the speed tends to 0.5 / 0.25 = 2.
        let (mut px, mut py, mut vx, mut vy) = (vec![0.0f32], vec![0.0f32], vec![0.0f32], vec![0.0f32]);
        for _ in 0..100 {
            integrate(&mut px, &mut py, &mut vx, &mut vy, &[5.0], &[0.0]);
        }
        assert!(vx[0] <= MAX_SPEED && vx[0] > 1.999, "{}", vx[0]);
    }
}
