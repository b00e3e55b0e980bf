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
