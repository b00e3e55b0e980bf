//! Analytic cases shared by the test files that check them under other
//! solver settings (threads, the plain NLGS).

use cdsolver::{Parameters, World};

pub const R: f64 = 0.0025;
pub const G: f64 = 9.81;

/// A row of 40 disks on an incline of slope 0.3 (below 3 mu) rolls at
/// (2/3) g sin(a): every disk's acceleration within 1 %.
pub fn assert_a_row_rolls_at_two_thirds_g_sin_a(p: Parameters) {
    let angle = (0.3f64).atan();
    let p = Parameters {
        gravity: [G * angle.sin(), -G * angle.cos()],
        ..p
    };
    let mut w = World::new(p).unwrap();
    w.add_wall([0.0, 0.0], [0.0, 1.0]).unwrap();
    for k in 0..40 {
        w.add_disk(k as f64 * 3.0 * R, R - 1e-9, R, false).unwrap();
    }
    for _ in 0..200 {
        w.step().unwrap();
    }
    let expected = 2.0 / 3.0 * G * angle.sin();
    for &vx in &w.bodies().vx {
        let acc = vx / w.time();
        assert!(
            (acc - expected).abs() < 0.01 * expected,
            "a = {acc} vs {expected}"
        );
    }
}

/// `columns` chains of two disks side by side under a ceiling hold at
/// B = 1.05 and fall at B = 0.95 (the bond between the two disks carries
/// the lower one's weight, F_c = B m g).
pub fn assert_hanging_chains_hold_or_break_at_one_bond(p: Parameters, columns: usize) {
    for (bond, holds) in [(1.05, true), (0.95, false)] {
        let p = Parameters {
            bond_number: bond,
            ..p.clone()
        };
        let mut w = World::new(p).unwrap();
        w.add_wall([0.0, 0.0], [0.0, -1.0]).unwrap();
        let mut bottoms = Vec::new();
        for c in 0..columns {
            let x = c as f64 * 4.0 * R;
            w.add_disk(x, -(R - 1e-9), R, false).unwrap();
            bottoms.push(
                w.add_disk(x, -(R - 1e-9) - (2.0 * R - 1e-9), R, false)
                    .unwrap(),
            );
        }
        let y0: Vec<f64> = bottoms.iter().map(|&i| w.bodies().y[i]).collect();
        for _ in 0..500 {
            w.step().unwrap();
        }
        for (k, &i) in bottoms.iter().enumerate() {
            let drop = y0[k] - w.bodies().y[i];
            assert_eq!(drop < 1e-8, holds, "B = {bond}: chain {k} dropped {drop}");
        }
    }
}
