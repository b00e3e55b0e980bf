//! The analytic cases of SPEC.md section 2: each compares the kernel with a
//! closed-form answer and a tolerance spelled out, and would fail if the
//! corresponding law were wrong.

use cdsolver::{CdError, CohesionModel, FrictionCone, Parameters, World};

const R: f64 = 0.0025;
const G: f64 = 9.81;

fn params() -> Parameters {
    Parameters {
        tolerance: 1e-10,
        max_iterations: 2000,
        ..Parameters::default()
    }
}

fn mass(r: f64) -> f64 {
    0.1 * std::f64::consts::PI * r * r
}

/// A disk resting a nanometre into a floor wall at y = 0.
fn disk_on_floor(p: Parameters) -> (World, usize) {
    let mut w = World::new(p).unwrap();
    w.add_wall([0.0, 0.0], [0.0, 1.0]).unwrap();
    let i = w.add_disk(0.0, R - 1e-9, R, false).unwrap();
    (w, i)
}

#[test]
fn disk_resting_on_the_floor_carries_its_weight() {
    let (mut w, i) = disk_on_floor(params());
    for _ in 0..50 {
        w.step().unwrap();
    }
    let f = w.contact_forces();
    assert_eq!(f.len(), 1);
    let expected = mass(R) * G;
    assert!(
        (f[0].normal_force - expected).abs() < 1e-9 * expected,
        "N = {} vs m g = {}",
        f[0].normal_force,
        expected
    );
    assert!(f[0].tangent_force.abs() < 1e-12 * expected);
    assert!(
        w.bodies().vy[i].abs() < 1e-12,
        "at rest: vy = {}",
        w.bodies().vy[i]
    );
}

#[test]
fn disk_in_a_frictionless_groove_carries_half_its_weight_over_cos_beta() {
    let p = Parameters {
        friction: 0.0,
        ..params()
    };
    let mut w = World::new(p).unwrap();
    let big = 0.004;
    let a = 0.003; // half the spacing of the two fixed disks
    w.add_disk(-a, 0.0, big, true).unwrap();
    w.add_disk(a, 0.0, big, true).unwrap();
    let reach = big + R - 1e-9;
    let y0 = (reach * reach - a * a).sqrt();
    w.add_disk(0.0, y0, R, false).unwrap();
    for _ in 0..50 {
        w.step().unwrap();
    }
    let cos_beta = y0 / reach;
    let expected = mass(R) * G / (2.0 * cos_beta);
    let f = w.contact_forces();
    assert_eq!(f.len(), 2);
    for c in f {
        assert!(
            (c.normal_force - expected).abs() < 1e-8 * expected,
            "N = {} vs {}",
            c.normal_force,
            expected
        );
    }
}

/// Velocity and spin of a disk on the floor after `steps`, gravity tilted by `angle`.
fn incline(
    angle: f64,
    friction: f64,
    bond: f64,
    cone: FrictionCone,
    steps: usize,
) -> (f64, f64, f64) {
    let p = Parameters {
        gravity: [G * angle.sin(), -G * angle.cos()],
        friction,
        bond_number: bond,
        cone,
        ..params()
    };
    let (mut w, i) = disk_on_floor(p);
    for _ in 0..steps {
        w.step().unwrap();
    }
    let t = w.time();
    let b = w.bodies();
    (b.vx[i] / t, b.omega[i], b.vx[i])
}

#[test]
fn disk_on_incline_rolls_without_slip_below_three_mu() {
    let mu = 0.2;
    let angle = (0.3f64).atan(); // tan a = 0.3 < 3 mu = 0.6
    let (acc, omega, vx) = incline(angle, mu, 0.0, FrictionCone::Shifted, 200);
    let expected = 2.0 / 3.0 * G * angle.sin();
    assert!(
        (acc - expected).abs() < 0.01 * expected,
        "a = {acc} vs (2/3) g sin a = {expected}"
    );
    // Rolling: the contact point does not slip, v + omega r = 0.
    assert!(
        (vx + omega * R).abs() < 1e-9 * vx.abs(),
        "slip velocity {}",
        vx + omega * R
    );
}

#[test]
fn disk_on_incline_slips_above_three_mu() {
    let mu = 0.2;
    let angle = (1.0f64).atan(); // tan a = 1 > 3 mu
    let (acc, omega, vx) = incline(angle, mu, 0.0, FrictionCone::Shifted, 200);
    let expected = G * (angle.sin() - mu * angle.cos());
    assert!(
        (acc - expected).abs() < 0.01 * expected,
        "a = {acc} vs g (sin a - mu cos a) = {expected}"
    );
    assert!((vx + omega * R).abs() > 0.1 * vx.abs(), "should slip");
}

#[test]
fn cohesion_widens_the_cone_only_when_shifted() {
    // tan a = 1 > 3 mu: without cohesion the disk slips. With B = 1 the
    // shifted cone bound mu (m g cos a + 2 m g) exceeds the (1/3) m g sin a
    // that rolling needs; the unshifted cone ignores the cohesion.
    let mu = 0.2;
    let angle = (1.0f64).atan();
    let (acc, _, _) = incline(angle, mu, 1.0, FrictionCone::Shifted, 200);
    let rolling = 2.0 / 3.0 * G * angle.sin();
    assert!(
        (acc - rolling).abs() < 0.01 * rolling,
        "shifted cone: a = {acc} vs rolling {rolling}"
    );
    let (acc, _, _) = incline(angle, mu, 1.0, FrictionCone::Unshifted, 200);
    let slipping = G * (angle.sin() - mu * angle.cos());
    assert!(
        (acc - slipping).abs() < 0.01 * slipping,
        "unshifted cone: a = {acc} vs slipping {slipping}"
    );
}

/// Drop of the lowest disk after `steps` of a chain of `n` disks hanging
/// under a ceiling at y = 0, each placed a nanometre into contact.
fn hanging_chain_drop(n: usize, bond: f64, model: CohesionModel, steps: usize) -> f64 {
    let p = Parameters {
        bond_number: bond,
        cohesion: model,
        ..params()
    };
    let mut w = World::new(p).unwrap();
    w.add_wall([0.0, 0.0], [0.0, -1.0]).unwrap();
    let mut y = -(R - 1e-9);
    let mut last = 0;
    for _ in 0..n {
        last = w.add_disk(0.0, y, R, false).unwrap();
        y -= 2.0 * R - 1e-9;
    }
    let y0 = w.bodies().y[last];
    for _ in 0..steps {
        w.step().unwrap();
    }
    y0 - w.bodies().y[last]
}

#[test]
fn cohesive_disk_under_a_ceiling_holds_above_half_a_bond() {
    for model in [
        CohesionModel::Bond,
        CohesionModel::Range,
        CohesionModel::Irreversible,
    ] {
        assert!(
            hanging_chain_drop(1, 0.55, model, 500) < 1e-8,
            "{model:?}: B = 0.55 must hold"
        );
        let fall = hanging_chain_drop(1, 0.45, model, 500);
        // Free of the ceiling it falls about g t^2 / 2 = 0.049 m in 0.1 s.
        assert!(fall > 0.04, "{model:?}: B = 0.45 must fall, fell {fall}");
    }
}

#[test]
fn two_disk_hanging_chain_holds_above_one_bond() {
    assert!(hanging_chain_drop(2, 1.05, CohesionModel::Bond, 500) < 1e-8);
    assert!(hanging_chain_drop(2, 0.95, CohesionModel::Bond, 500) > 0.04);
}

fn head_on(restitution: f64) -> (f64, f64) {
    let p = Parameters {
        gravity: [0.0, 0.0],
        restitution,
        ..params()
    };
    let mut w = World::new(p).unwrap();
    let a = w.add_disk(-R - 1e-5, 0.0, R, false).unwrap();
    let b = w.add_disk(R + 1e-5, 0.0, R, false).unwrap();
    w.set_velocity(a, 0.1, 0.0, 0.0).unwrap();
    w.set_velocity(b, -0.1, 0.0, 0.0).unwrap();
    for _ in 0..20 {
        w.step().unwrap();
    }
    (w.bodies().vx[a], w.bodies().vx[b])
}

#[test]
fn perfectly_inelastic_collision_stops_two_equal_disks() {
    let (va, vb) = head_on(0.0);
    assert!(
        va.abs() < 1e-12 && vb.abs() < 1e-12,
        "velocities {va}, {vb}"
    );
}

#[test]
fn elastic_collision_exchanges_velocities_and_keeps_momentum() {
    let (va, vb) = head_on(1.0);
    assert!(
        (va + 0.1).abs() < 1e-12 && (vb - 0.1).abs() < 1e-12,
        "velocities {va}, {vb}"
    );
    assert!((va + vb).abs() < 1e-15);
}

#[test]
fn collision_against_a_resting_disk_keeps_momentum() {
    for e in [0.0, 0.5, 1.0] {
        let p = Parameters {
            gravity: [0.0, 0.0],
            restitution: e,
            ..params()
        };
        let mut w = World::new(p).unwrap();
        let a = w.add_disk(-R - 1e-5, 0.0, R, false).unwrap();
        let b = w.add_disk(R + 1e-5, 0.0, R, false).unwrap();
        w.set_velocity(a, 0.2, 0.0, 0.0).unwrap();
        for _ in 0..20 {
            w.step().unwrap();
        }
        let (va, vb) = (w.bodies().vx[a], w.bodies().vx[b]);
        assert!(
            (va + vb - 0.2).abs() < 1e-12,
            "e = {e}: momentum {}",
            va + vb
        );
        assert!(
            (vb - va - e * 0.2).abs() < 1e-12,
            "e = {e}: separation speed {}",
            vb - va
        );
    }
}

#[test]
fn bad_input_is_refused_with_the_field_named() {
    let e = World::new(Parameters {
        dt: 0.0,
        ..Parameters::default()
    })
    .err()
    .unwrap();
    assert!(e.to_string().contains("`dt`"), "{e}");
    let e = World::new(Parameters {
        friction: -0.1,
        ..Parameters::default()
    })
    .err()
    .unwrap();
    assert!(
        e.to_string().contains("`friction`") && e.to_string().contains("-0.1"),
        "{e}"
    );
    let e = World::new(Parameters {
        bond_number: f64::NAN,
        ..Parameters::default()
    })
    .err()
    .unwrap();
    assert!(e.to_string().contains("`bond_number`"), "{e}");
    let mut w = World::new(Parameters::default()).unwrap();
    let e = w.add_disk(0.0, 0.0, -1.0, false).err().unwrap();
    assert!(
        e.to_string().contains("`radius`") && e.to_string().contains("-1"),
        "{e}"
    );
    assert!(w.add_disk(f64::NAN, 0.0, 1.0, false).is_err());
    assert!(w.add_wall([0.0, 0.0], [0.0, 0.0]).is_err());
    assert!(matches!(
        w.remove_wall(3),
        Err(CdError::NoSuchWall { index: 3, .. })
    ));
    assert!(w.set_bond_number(-1.0).is_err());
    w.add_disk(0.0, 0.0, 0.01, false).unwrap();
    w.add_disk(0.005, 0.0, 0.01, false).unwrap();
    assert!(matches!(
        w.step(),
        Err(CdError::InitialOverlap { i: 0, j: 1, .. })
    ));
}

#[test]
fn spinning_disk_without_contacts_keeps_its_spin_exactly() {
    // The solver carries spins as rim velocities omega r; a grain no
    // contact touches must come back with its omega bit for bit, not
    // omega r / r, while a grain in contact beside it takes its impulses.
    let mut w = World::new(params()).unwrap();
    w.add_wall([0.0, 0.0], [0.0, 1.0]).unwrap();
    let free = w.add_disk(0.5, 0.5, 0.0023, false).unwrap();
    let resting = w.add_disk(0.0, R - 1e-9, R, false).unwrap();
    let omega = 7.123_456_789_012_3;
    w.set_velocity(free, 0.0, 0.0, omega).unwrap();
    w.set_velocity(resting, 0.0, 0.0, omega).unwrap();
    // Friction (mu g h = 4e-4 m/s per step) ends the slip in about 15 steps.
    for _ in 0..60 {
        w.step().unwrap();
    }
    assert_eq!(w.bodies().omega[free], omega);
    // The resting disk ends rolling without slip, v + omega r = 0, and the angular
    // momentum about the contact point, I omega - m r v, is kept: v = -omega_0 r / 3.
    let b = w.bodies();
    let slip = b.vx[resting] + b.omega[resting] * R;
    assert!(slip.abs() < 1e-9, "slip {slip}");
    let v_expected = -omega * R / 3.0;
    assert!(
        (b.vx[resting] - v_expected).abs() < 1e-6 * v_expected.abs(),
        "vx {} expected {v_expected}",
        b.vx[resting]
    );
}

// ---- Mutation audit (session 18): laws no test above pinned down. ----

/// Two equal disks `gap0` apart closing at 0.1 m/s each, no gravity, e = 0.
/// Returns (vx_a, vx_b, final gap) after `steps`.
fn inelastic_head_on_from(gap0: f64, steps: usize) -> (f64, f64, f64) {
    let p = Parameters {
        gravity: [0.0, 0.0],
        ..params()
    };
    let mut w = World::new(p).unwrap();
    let a = w.add_disk(-R - gap0 / 2.0, 0.0, R, false).unwrap();
    let b = w.add_disk(R + gap0 / 2.0, 0.0, R, false).unwrap();
    w.set_velocity(a, 0.1, 0.0, 0.0).unwrap();
    w.set_velocity(b, -0.1, 0.0, 0.0).unwrap();
    for _ in 0..steps {
        w.step().unwrap();
    }
    let x = &w.bodies().x;
    (w.bodies().vx[a], w.bodies().vx[b], x[b] - x[a] - 2.0 * R)
}

#[test]
fn inelastic_collision_from_a_gap_stops_the_disks_exactly_touching() {
    // Open at 1.3e-4 m (inside the alert distance), closing at 0.2 m/s:
    // the gap on q_p = q + h/2 V is 1.1e-4, 0.7e-4 and then 0.3e-4 m,
    // which lets u_n = -0.15 m/s in step 3 (u~_n = u_n + g_p / h = 0); in
    // step 4 the predicted gap is 0 and the impulse stops both disks. They
    // end at the mean velocity, 0, touching: neither a gap left open (the
    // gap term absorbed too early) nor an overlap (the gap not predicted
    // from the velocity, or the wrong sign of its correction).
    let (va, vb, gap) = inelastic_head_on_from(1.3e-4, 10);
    assert!(
        va.abs() < 1e-12 && vb.abs() < 1e-12,
        "velocities {va}, {vb}"
    );
    assert!(gap.abs() < 1e-12, "final gap {gap} m");
}

/// Velocity along gravity of a disk under a ceiling perpendicular to
/// gravity (tilted by `tilt`), a nanometre into contact, after `steps`, and
/// whether any pair is still bonded then.
fn ceiling_release(bond: f64, tilt: f64, steps: usize) -> (f64, bool) {
    let down = [tilt.sin(), -tilt.cos()];
    let p = Parameters {
        gravity: [G * down[0], G * down[1]],
        bond_number: bond,
        ..params()
    };
    let mut w = World::new(p).unwrap();
    // The ceiling's normal (into the allowed side) points along gravity.
    w.add_wall([0.0, 0.0], down).unwrap();
    let c = R - 1e-9;
    let i = w.add_disk(c * down[0], c * down[1], R, false).unwrap();
    for _ in 0..steps {
        w.step().unwrap();
    }
    let b = w.bodies();
    let along = b.vx[i] * down[0] + b.vy[i] * down[1];
    (along, w.contacts().bonded.iter().any(|&b| b))
}

#[test]
fn a_bond_too_weak_for_its_grain_breaks_in_one_step_and_stays_broken() {
    // Against the fixed ceiling F_c = B (2 m) |g|. At B = 0.25 the bond
    // can carry h F_c = 0.5 m g h of the m g h the grain needs in the first
    // step: it opens at the tensile limit (R~_n = 0), breaks, and from then
    // on the grain falls freely (the pair opens, so it is not cohesive
    // again). After N steps its speed along gravity is (N - 2B) g h,
    // whatever the tilt of gravity (F_c uses |g|).
    let (bond, n) = (0.25, 10);
    let h = params().dt;
    for tilt in [0.0, 1.0] {
        let (along, bonded) = ceiling_release(bond, tilt, n);
        let expected = (n as f64 - 2.0 * bond) * G * h;
        assert!(
            (along - expected).abs() < 1e-9 * expected,
            "tilt {tilt}: v = {along} vs (N - 2B) g h = {expected}"
        );
        assert!(!bonded, "tilt {tilt}: the broken bond stays broken");
    }
}

#[test]
fn theta_method_integrates_a_free_fall_exactly() {
    // No contact: V_k = -k g h, and q_k = q_{k-1} + h ((1 - theta) V_{k-1}
    // + theta V_k), so y_N = y_0 - g h^2 (N (N - 1) / 2 + theta N): a
    // theta of 0.75 tells theta from 1 - theta and from 0.5.
    let theta = 0.75;
    let p = Parameters { theta, ..params() };
    let mut w = World::new(p).unwrap();
    let i = w.add_disk(0.0, 1.0, R, false).unwrap();
    let n = 40;
    for _ in 0..n {
        w.step().unwrap();
    }
    let h = params().dt;
    let nf = n as f64;
    let drop = G * h * h * (nf * (nf - 1.0) / 2.0 + theta * nf);
    let b = w.bodies();
    assert!(
        (b.vy[i] + nf * G * h).abs() < 1e-12,
        "vy = {} vs {}",
        b.vy[i],
        -nf * G * h
    );
    assert!(
        (1.0 - b.y[i] - drop).abs() < 1e-12 * drop + 1e-15,
        "drop {} vs {drop}",
        1.0 - b.y[i]
    );
}

#[test]
fn spinning_disk_hitting_a_disk_head_on_shares_its_spin_by_sticking_friction() {
    // Disks a (left, spinning at omega_0) and b (right) of mass m meet head
    // on at 0.1 m/s each (no gravity, e = 0); the predicted gap closes
    // exactly in step 1, so the normal impulse is m v0 and the friction
    // bound mu m v0. The slip of the contact points, s_0 = omega_0 r, is
    // cancelled by a tangential impulse P (on a, -P on b) with
    // s_0 + P (1/m + r^2/I + 1/m + r^2/I) = s_0 + 6 P / m = 0, i.e.
    // P = -m s_0 / 6, within the bound when s_0 < 6 mu v0 = 0.12 m/s.
    // Then v_ay = -s_0 / 6, v_by = s_0 / 6, omega_a = 2 omega_0 / 3 and
    // omega_b = -omega_0 / 3 (the spin of b enters the slip with the same
    // sign as that of a); total angular momentum is kept.
    let p = Parameters {
        gravity: [0.0, 0.0],
        ..params()
    };
    let mut w = World::new(p).unwrap();
    let a = w.add_disk(-R - 1e-5, 0.0, R, false).unwrap();
    let b = w.add_disk(R + 1e-5, 0.0, R, false).unwrap();
    let omega0 = 12.0; // s_0 = 0.03 m/s
    w.set_velocity(a, 0.1, 0.0, omega0).unwrap();
    w.set_velocity(b, -0.1, 0.0, 0.0).unwrap();
    w.step().unwrap();
    let s0 = omega0 * R;
    let bd = w.bodies();
    // Velocities to 1e-9 s_0, spins to 1e-9 omega_0.
    let close = |got: f64, want: f64, scale: f64, what: &str| {
        assert!(
            (got - want).abs() < 1e-9 * scale,
            "{what} = {got} vs {want}"
        );
    };
    close(bd.vx[a], 0.0, s0, "vx_a");
    close(bd.vx[b], 0.0, s0, "vx_b");
    close(bd.vy[a], -s0 / 6.0, s0, "vy_a");
    close(bd.vy[b], s0 / 6.0, s0, "vy_b");
    close(bd.omega[a], 2.0 * omega0 / 3.0, omega0, "omega_a");
    close(bd.omega[b], -omega0 / 3.0, omega0, "omega_b");
}

#[test]
fn irreversible_cohesion_bonds_only_the_pairs_in_contact_at_switch_on() {
    // cohesion = "irreversible", B = 0.9: F_c = 1.8 m g against the floor.
    // Disk A rests on the floor when cohesion is switched on (step 1) and
    // is bonded; disk B lands 23 steps later and must not be. With gravity
    // then turned upwards, A's bond (1.8 m g > m g) holds it on the floor and
    // B leaves it, rising about g t^2 / 2 = 4.9e-4 m in 50 steps.
    let p = Parameters {
        bond_number: 0.9,
        cohesion: CohesionModel::Irreversible,
        ..params()
    };
    let mut w = World::new(p.clone()).unwrap();
    w.add_wall([0.0, 0.0], [0.0, 1.0]).unwrap();
    let a = w.add_disk(0.0, R - 1e-9, R, false).unwrap();
    let b = w.add_disk(0.02, R + 1e-4, R, false).unwrap();
    for _ in 0..60 {
        w.step().unwrap();
    }
    assert!(w.bodies().vy[b].abs() < 1e-9, "B has landed");
    w.set_params(Parameters {
        gravity: [0.0, G],
        ..p
    })
    .unwrap();
    let (ya, yb) = (w.bodies().y[a], w.bodies().y[b]);
    for _ in 0..50 {
        w.step().unwrap();
    }
    let bd = w.bodies();
    assert!(
        (bd.y[a] - ya).abs() < 1e-8,
        "A held: moved {}",
        bd.y[a] - ya
    );
    assert!(bd.y[b] - yb > 4e-4, "B left: rose {}", bd.y[b] - yb);
}

#[test]
fn a_bounce_under_gravity_follows_newtons_law_on_the_velocity_at_the_start_of_the_step() {
    // A disk 5e-5 m above the floor falling at 0.5 m/s, e = 0.5: the contact
    // closes in step 1 (g_p + h u^- <= 0), where Newton's law
    // u = -e u^- acts on the approach velocity at the start of the step,
    // u^- = -0.5 m/s (not on the free velocity, which gravity has already
    // changed by g h): the disk leaves at 0.25 m/s, then flies freely,
    // v_N = e 0.5 - (N - 1) g h.
    let p = Parameters {
        restitution: 0.5,
        ..params()
    };
    let mut w = World::new(p).unwrap();
    w.add_wall([0.0, 0.0], [0.0, 1.0]).unwrap();
    let i = w.add_disk(0.0, R + 5e-5, R, false).unwrap();
    w.set_velocity(i, 0.0, -0.5, 0.0).unwrap();
    let n = 5;
    for _ in 0..n {
        w.step().unwrap();
    }
    let h = params().dt;
    let expected = 0.25 - (n - 1) as f64 * G * h;
    let vy = w.bodies().vy[i];
    assert!((vy - expected).abs() < 1e-12, "vy = {vy} vs {expected}");
}

#[test]
fn a_disk_has_mass_rho_pi_r2_and_inertia_half_m_r2() {
    // m = rho pi r^2 (rho = 0.1 kg/m^2) and I = m r^2 / 2: the body set's
    // 1/m and 1/I (zero for a glued disk), and the kinetic energy of a
    // disk spinning in place, (1/2) I omega^2.
    let mut w = World::new(params()).unwrap();
    let r = 0.003;
    let i = w.add_disk(0.0, 0.0, r, false).unwrap();
    let glued = w.add_disk(0.1, 0.0, r, true).unwrap();
    let omega = 10.0;
    w.set_velocity(i, 0.0, 0.0, omega).unwrap();
    let m = mass(r);
    let inertia = m * r * r / 2.0;
    let b = w.bodies();
    assert!((b.mass[i] - m).abs() < 1e-15 * m, "m = {}", b.mass[i]);
    assert!((b.inv_mass[i] * m - 1.0).abs() < 1e-15);
    assert!(
        (b.inv_inertia[i] * inertia - 1.0).abs() < 1e-12,
        "1/I = {}",
        b.inv_inertia[i]
    );
    assert_eq!((b.inv_mass[glued], b.inv_inertia[glued]), (0.0, 0.0));
    let e = 0.5 * inertia * omega * omega;
    assert!(
        (b.kinetic_energy() - e).abs() < 1e-12 * e,
        "E = {}",
        b.kinetic_energy()
    );
}

#[test]
fn cohesion_does_not_reach_across_an_open_gap() {
    // A disk 5e-7 m below a ceiling (inside the keep distance, 1e-6 m, but
    // open) at B = 5: with `bond` a pair becomes cohesive only once it
    // closes, and with `range` at a range of 0 only when g_p <= 0; so
    // neither pulls it up (F_c = 10 m g would), and it falls freely:
    // u_n = g h > 0 every step, no impulse, v_N = -N g h.
    for model in [CohesionModel::Bond, CohesionModel::Range] {
        let p = Parameters {
            bond_number: 5.0,
            cohesion: model,
            ..params()
        };
        let mut w = World::new(p).unwrap();
        w.add_wall([0.0, 0.0], [0.0, -1.0]).unwrap();
        let i = w.add_disk(0.0, -(R + 5e-7), R, false).unwrap();
        let n = 10;
        for _ in 0..n {
            w.step().unwrap();
        }
        let expected = -(n as f64) * G * params().dt;
        let vy = w.bodies().vy[i];
        assert!(
            (vy - expected).abs() < 1e-12,
            "{model:?}: vy = {vy} vs {expected}"
        );
        assert_eq!(w.contacts().bonded_count(), 0, "{model:?}: no bond");
    }
}

/// A state that leaves the floats stops the run at the step it happens,
/// naming the field and the disk (`CdError::NonFinite`), rather than
/// carrying NaN or infinity into the next step and the frames.
#[test]
fn a_state_gone_non_finite_is_refused_naming_the_field_and_the_disk() {
    for threads in [1, 2] {
        let mut w = World::new(Parameters {
            threads,
            ..Parameters::default()
        })
        .unwrap();
        w.add_disk(0.0, 0.0, R, false).unwrap();
        // Disk 1 far below and falling as fast as a double allows: its
        // height overflows to -inf within the step.
        let i = w.add_disk(1.0, -f64::MAX, R, false).unwrap();
        w.set_velocity(i, 0.0, -f64::MAX, 0.0).unwrap();
        let e = w.step().err().unwrap();
        match e {
            CdError::NonFinite {
                step,
                what,
                index,
                value,
            } => {
                assert_eq!((step, what, index), (1, "y", 1), "{e}");
                assert!(value.is_infinite() && value < 0.0, "{e}");
            }
            other => panic!("threads {threads}: {other}"),
        }
        assert!(e.to_string().contains("y of disk 1"), "{e}");
    }
}
