//! The contact laws of SPEC.md section 2: Signorini with a cohesion
//! threshold, Coulomb friction with the cone shifted by the cohesion (or
//! not), Newton restitution, and where cohesion acts (bond memory).

use crate::lanes::Lanes;
use crate::params::{CohesionModel, FrictionCone};

/// Cohesion threshold F_c = B m_ij |g| with the reduced-type mass
/// m_ij = 2 / (1/m_i + 1/m_j); against a fixed body (1/m_j = 0) that is 2 m_i,
/// and for two equal grains it is m. In newtons (per unit depth).
#[inline]
pub fn cohesion_threshold(bond_number: f64, inv_mass_i: f64, inv_mass_j: f64, gravity: f64) -> f64 {
    let inv = inv_mass_i + inv_mass_j;
    if bond_number == 0.0 || inv == 0.0 {
        return 0.0;
    }
    bond_number * (2.0 / inv) * gravity
}

/// Whether a pair is cohesive in this step.
///
/// * `bonded`: the bond memory of the pair from the previous step;
/// * `gap`: its predicted gap;
/// * `may_form`: whether new bonds may form (false once an irreversible
///   run has switched cohesion on).
#[inline]
pub fn is_cohesive(
    model: CohesionModel,
    bonded: bool,
    gap: f64,
    keep_distance: f64,
    cohesion_range: f64,
    may_form: bool,
) -> bool {
    match model {
        CohesionModel::Bond => gap <= 0.0 || (bonded && gap <= keep_distance),
        CohesionModel::Range => gap <= cohesion_range,
        CohesionModel::Irreversible => (bonded || may_form) && gap <= keep_distance,
    }
}

/// The shift that turns the normal relative velocity u_n into the
/// complementarity variable u~_n = u_n + shift (SPEC.md section 2).
///
/// With restitution, in the step in which the contact closes
/// (g_p + h u_n^- <= 0 with u_n^- < 0 the approach velocity at the start of
/// the step), Newton's law u~_n = u_n + e u_n^- applies; otherwise the gap
/// correction max(0, g_p) / h lets an open contact close within the step
/// and never pushes an overlap back. The shift is in m/s.
#[inline]
pub fn normal_velocity_shift(gap: f64, approach_velocity: f64, restitution: f64, h: f64) -> f64 {
    if restitution > 0.0 && approach_velocity < 0.0 && gap + h * approach_velocity <= 0.0 {
        restitution * approach_velocity
    } else {
        gap.max(0.0) / h
    }
}

/// The Coulomb bound on |R_t| for a shifted normal impulse R~_n:
/// mu R~_n with the shifted cone, mu max(R~_n - h F_c, 0) = mu max(R_n, 0)
/// with the unshifted one.
#[inline(always)]
pub fn friction_bound<L: Lanes>(
    rn_shifted: L,
    cohesion_impulse: L,
    friction: L,
    cone: FrictionCone,
) -> L {
    match cone {
        FrictionCone::Shifted => friction * rn_shifted,
        FrictionCone::Unshifted => friction * (rn_shifted - cohesion_impulse).max(L::splat(0.0)),
    }
}

/// The larger of `a` and `b` as one `maxsd`: `f64::max` also orders NaNs,
/// which costs four more instructions per call in the hot loop (a NaN is
/// caught after the step by the finiteness check anyway).
#[inline(always)]
pub fn max<L: Lanes>(a: L, b: L) -> L {
    a.max(b)
}

/// The smaller of `a` and `b` as one `minsd` (see [`max`]).
#[inline(always)]
pub fn min<L: Lanes>(a: L, b: L) -> L {
    a.min(b)
}

/// The exact solution of one contact's 2x2 problem with a diagonal Delassus
/// block, written with the current impulses so that no W is needed:
/// the free local velocity is b~ = u~ - W R, so
/// R~_n = max(0, -b~_n / W_nn) = max(0, R~_n - u~_n / W_nn) and
/// R_t = clamp(-b_t / W_tt, -bound, bound) = clamp(R_t - u_t / W_tt, ...).
///
/// * `rn_shifted`, `rt`: the contact's current R~_n = R_n + h F_c and R_t;
/// * `un_shifted`: u~_n, the normal relative velocity with its gap or
///   restitution shift; `ut`: the tangential relative velocity;
/// * `cohesion_impulse`: h F_c, used by the unshifted cone.
///
/// Returns the new (R~_n, R_t).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub fn solve_local<L: Lanes>(
    rn_shifted: L,
    rt: L,
    un_shifted: L,
    ut: L,
    inv_w_nn: L,
    inv_w_tt: L,
    friction: L,
    cohesion_impulse: L,
    cone: FrictionCone,
) -> (L, L) {
    let rn = max(rn_shifted - un_shifted * inv_w_nn, L::splat(0.0));
    let bound = friction_bound(rn, cohesion_impulse, friction, cone);
    (rn, min(max(rt - ut * inv_w_tt, -bound), bound))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cohesion_threshold_uses_twice_the_mass_against_a_fixed_body() {
        let m = 0.3;
        assert_eq!(
            cohesion_threshold(2.0, 1.0 / m, 0.0, 10.0),
            2.0 * 2.0 * m * 10.0
        );
        let equal = cohesion_threshold(2.0, 1.0 / m, 1.0 / m, 10.0);
        assert!((equal - 2.0 * m * 10.0).abs() < 1e-12);
    }

    #[test]
    fn local_solve_sticks_inside_the_cone_and_slides_on_its_bound() {
        // From zero impulses, the free velocities are the current ones.
        let (rn, rt) = solve_local(
            0.0,
            0.0,
            -1.0,
            -0.1,
            1.0,
            1.0 / 3.0,
            0.5,
            0.0,
            FrictionCone::Shifted,
        );
        assert_eq!(rn, 1.0);
        assert!((rt - 0.1 / 3.0).abs() < 1e-15);
        // Large slip: the tangential impulse takes the bound mu R~_n against the slip.
        let (rn, rt) = solve_local(
            0.0,
            0.0,
            -1.0,
            6.0,
            1.0,
            1.0 / 3.0,
            0.5,
            0.0,
            FrictionCone::Shifted,
        );
        assert_eq!((rn, rt), (1.0, -0.5));
        // Separating contact: no impulse at all.
        assert_eq!(
            solve_local(
                0.0,
                0.0,
                0.2,
                1.0,
                1.0,
                1.0,
                0.5,
                0.0,
                FrictionCone::Shifted
            ),
            (0.0, 0.0)
        );
        // A solved contact is a fixed point: u~_n = 0 and u_t = 0 keep the impulses.
        assert_eq!(
            solve_local(
                0.7,
                0.1,
                0.0,
                0.0,
                1.0,
                1.0 / 3.0,
                0.5,
                0.0,
                FrictionCone::Shifted
            ),
            (0.7, 0.1)
        );
    }

    #[test]
    fn unshifted_cone_gives_no_friction_in_tension() {
        // Cohesion impulse 1; shifted normal 0.5 means R_n = -0.5 (tension).
        let (rn, rt) = solve_local(
            0.0,
            0.0,
            -0.5,
            1.0,
            1.0,
            1.0,
            0.5,
            1.0,
            FrictionCone::Unshifted,
        );
        assert_eq!((rn, rt), (0.5, 0.0));
        let (_, rt) = solve_local(
            0.0,
            0.0,
            -0.5,
            1.0,
            1.0,
            1.0,
            0.5,
            1.0,
            FrictionCone::Shifted,
        );
        assert_eq!(rt, -0.25);
    }

    #[test]
    fn restitution_acts_only_in_the_closing_step() {
        let h = 1e-3;
        // Closing within the step: Newton's law.
        assert_eq!(normal_velocity_shift(1e-4, -1.0, 0.5, h), -0.5);
        // Not closing this step: the gap correction.
        assert_eq!(normal_velocity_shift(5e-3, -1.0, 0.5, h), 5.0);
        // Overlap is never pushed back.
        assert_eq!(normal_velocity_shift(-1e-4, 0.0, 0.0, h), 0.0);
    }

    #[test]
    fn bond_memory_rules() {
        use CohesionModel::*;
        assert!(is_cohesive(Bond, false, 0.0, 1e-6, 0.0, true));
        assert!(!is_cohesive(Bond, false, 1e-9, 1e-6, 0.0, true));
        assert!(is_cohesive(Bond, true, 5e-7, 1e-6, 0.0, true));
        assert!(!is_cohesive(Bond, true, 2e-6, 1e-6, 0.0, true));
        assert!(is_cohesive(Range, false, 1e-8, 1e-6, 2e-8, true));
        assert!(!is_cohesive(Irreversible, false, -1e-9, 1e-6, 0.0, false));
        assert!(is_cohesive(Irreversible, true, -1e-9, 1e-6, 0.0, false));
    }
}
