//! The broad phase against brute force on random packings of thousands of
//! disks with several size ranges: the candidate list must contain every
//! pair within the alert distance, and the contacts must not depend on the
//! pair finder.

use cdsolver::broad_phase::{brute_force_pairs, BroadPhase};
use cdsolver::{BroadPhaseKind, Parameters, World};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

/// A random loose packing: disks dropped at random spots, rejecting overlaps.
fn random_packing(
    n: usize,
    rmin: f64,
    rmax: f64,
    side: f64,
    seed: u64,
) -> (Vec<f64>, Vec<f64>, Vec<f64>, Vec<bool>) {
    let mut rng = Pcg64::seed_from_u64(seed);
    let (mut x, mut y, mut r): (Vec<f64>, Vec<f64>, Vec<f64>) =
        (Vec::new(), Vec::new(), Vec::new());
    let mut tries = 0;
    while x.len() < n && tries < 200 * n {
        tries += 1;
        let ri = if rmax > rmin {
            rng.random_range(rmin..rmax)
        } else {
            rmin
        };
        let (xi, yi) = (rng.random_range(0.0..side), rng.random_range(0.0..side));
        if (0..x.len()).all(|k| (x[k] - xi).hypot(y[k] - yi) > r[k] + ri) {
            x.push(xi);
            y.push(yi);
            r.push(ri);
        }
    }
    let fixed = (0..x.len()).map(|k| k % 17 == 0).collect();
    (x, y, r, fixed)
}

#[test]
fn broad_phase_contains_every_pair_within_the_alert_distance() {
    for (seed, (rmin, rmax)) in [(0.002, 0.003), (0.001, 0.006), (0.0025, 0.0025)]
        .into_iter()
        .enumerate()
    {
        let (x, y, r, fixed) = random_packing(2500, rmin, rmax, 0.35, seed as u64);
        assert!(x.len() > 2000, "packing too sparse: {}", x.len());
        let alert = 5e-4;
        let truth = brute_force_pairs(&x, &y, &r, &fixed, alert);
        for kind in [BroadPhaseKind::Bvh, BroadPhaseKind::Grid] {
            let mut bp = BroadPhase::new(kind, 1e-3);
            bp.update(&x, &y, &r, &fixed, alert);
            let found = bp.pairs();
            for p in &truth {
                assert!(found.binary_search(p).is_ok(), "{kind:?} missed pair {p:?}");
            }
            // And nothing beyond the enlarged reach (alert + 2 margin).
            let loose = brute_force_pairs(&x, &y, &r, &fixed, alert + 2.0 * 1e-3 + 1e-12);
            for p in &found {
                assert!(
                    loose.binary_search(p).is_ok(),
                    "{kind:?} reported far pair {p:?}"
                );
            }
        }
    }
}

#[test]
fn verlet_list_stays_valid_while_disks_move_less_than_the_margin() {
    let (mut x, mut y, r, fixed) = random_packing(2000, 0.002, 0.003, 0.3, 7);
    let alert = 2e-4;
    let margin = 1e-3;
    let mut bp = BroadPhase::new(BroadPhaseKind::Bvh, margin);
    assert!(bp.update(&x, &y, &r, &fixed, alert));
    let mut rng = Pcg64::seed_from_u64(3);
    for i in 0..x.len() {
        if !fixed[i] {
            let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            let s: f64 = rng.random_range(0.0..0.99 * margin);
            x[i] += s * a.cos();
            y[i] += s * a.sin();
        }
    }
    assert!(
        !bp.update(&x, &y, &r, &fixed, alert),
        "no rebuild below the margin"
    );
    let found = bp.pairs();
    for p in brute_force_pairs(&x, &y, &r, &fixed, alert) {
        assert!(found.binary_search(&p).is_ok(), "stale list missed {p:?}");
    }
    x[1] += 2.5 * margin;
    assert!(
        bp.update(&x, &y, &r, &fixed, alert),
        "rebuild beyond the margin"
    );
}

#[test]
fn contacts_and_results_do_not_depend_on_the_pair_finder() {
    let run = |kind: BroadPhaseKind| {
        let p = Parameters {
            broad_phase: kind,
            ..Parameters::default()
        };
        let mut w = World::new(p).unwrap();
        w.add_wall([0.0, 0.0], [0.0, 1.0]).unwrap();
        w.add_wall([0.0, 0.0], [1.0, 0.0]).unwrap();
        w.add_wall([0.1, 0.0], [-1.0, 0.0]).unwrap();
        let mut rng = Pcg64::seed_from_u64(11);
        for k in 0..300 {
            let (row, col) = (k / 15, k % 15);
            let r = rng.random_range(0.002..0.003);
            w.add_disk(
                0.0035 + col as f64 * 0.0066,
                0.004 + row as f64 * 0.0066,
                r,
                false,
            )
            .unwrap();
        }
        for _ in 0..400 {
            w.step().unwrap();
        }
        (
            w.bodies().x.clone(),
            w.bodies().y.clone(),
            w.contacts().key.clone(),
        )
    };
    let a = run(BroadPhaseKind::Bvh);
    let b = run(BroadPhaseKind::Grid);
    assert_eq!(a.2, b.2, "same contacts");
    assert!(
        a.0.iter()
            .zip(&b.0)
            .all(|(p, q)| p.to_bits() == q.to_bits()),
        "same x, bit for bit"
    );
    assert!(
        a.1.iter()
            .zip(&b.1)
            .all(|(p, q)| p.to_bits() == q.to_bits()),
        "same y, bit for bit"
    );
}

#[test]
fn refitted_bvh_finds_the_same_pairs_as_a_fresh_one_and_as_the_grid() {
    // Disks that drift a little further than the margin between updates:
    // every update rebuilds the Verlet list, the BVH mostly by refitting
    // its last tree (and afresh every few rebuilds). The pairs must be
    // exactly those of a grid built from scratch at each update.
    let (mut x, mut y, r, fixed) = random_packing(1500, 0.002, 0.003, 0.3, 7);
    let alert = 5e-4;
    let margin = 5e-4;
    let mut rng = Pcg64::seed_from_u64(3);
    let mut bvh = BroadPhase::new(BroadPhaseKind::Bvh, margin);
    for round in 0..40 {
        assert!(
            bvh.update(&x, &y, &r, &fixed, alert),
            "round {round} did not rebuild"
        );
        let mut grid = BroadPhase::new(BroadPhaseKind::Grid, margin);
        grid.update(&x, &y, &r, &fixed, alert);
        assert_eq!(bvh.pairs(), grid.pairs(), "round {round}");
        let truth = brute_force_pairs(&x, &y, &r, &fixed, alert);
        let found = bvh.pairs();
        assert!(truth.iter().all(|p| found.binary_search(p).is_ok()));
        // A steady drift (the tree's boxes move far from where they were
        // built) plus jitter; fixed disks stay put.
        for i in 0..x.len() {
            if !fixed[i] {
                x[i] += 1.2 * margin + rng.random_range(-2e-4..2e-4);
                y[i] += rng.random_range(-6e-4..6e-4);
            }
        }
    }
    assert_eq!(bvh.rebuilds, 40);
}

#[test]
fn bvh_rebuilt_in_parts_finds_the_same_pairs_as_one_tree() {
    // One tree per part of the disks (2 and 3 parts, on pools of 1 and 2
    // threads), refitted and traversed by its part, the pairs across the
    // trees found tree against tree: the pairs are exactly those of one
    // tree and of the grid, while the disks drift through rebuilds (the
    // trees' boxes, fixed to their id ranges, come to overlap more and
    // more) and through the fresh builds every 16 rebuilds.
    cdsolver::fork::set_min_part(1);
    let (mut x, mut y, r, fixed) = random_packing(1200, 0.002, 0.003, 0.25, 11);
    let (alert, margin) = (5e-4, 5e-4);
    let mut rng = Pcg64::seed_from_u64(5);
    let pools: Vec<rayon::ThreadPool> = (1..=2)
        .map(|k| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(k)
                .build()
                .unwrap()
        })
        .collect();
    let mut one = BroadPhase::new(BroadPhaseKind::Bvh, margin);
    let mut parted: Vec<BroadPhase> = pools
        .iter()
        .map(|_| BroadPhase::new(BroadPhaseKind::Bvh, margin))
        .collect();
    let mut across = 0;
    for round in 0..40 {
        assert!(one.update(&x, &y, &r, &fixed, alert));
        let mut grid = BroadPhase::new(BroadPhaseKind::Grid, margin);
        grid.update(&x, &y, &r, &fixed, alert);
        assert_eq!(one.pairs(), grid.pairs(), "round {round}");
        for (bp, pool) in parted.iter_mut().zip(&pools) {
            assert!(bp.update_on(Some(pool), &x, &y, &r, &fixed, alert));
            assert_eq!(
                bp.pairs(),
                one.pairs(),
                "round {round}, {} threads",
                pool.current_num_threads()
            );
        }
        // Pairs between the halves of the ids exist (the trees' seam is crossed).
        let half = x.len() as u32 / 2;
        across += one
            .pairs()
            .iter()
            .filter(|&&(i, j)| i < half && j >= half)
            .count();
        for i in 0..x.len() {
            if !fixed[i] {
                x[i] += 1.2 * margin + rng.random_range(-2e-4..2e-4);
                y[i] += rng.random_range(-6e-4..6e-4);
            }
        }
    }
    assert!(
        across > 0,
        "no pair across two trees: the test would not see a missed one"
    );
}

/// The broad phase's kind and Verlet margin change the speed only: a
/// deposit's first steps (grains falling, then piling up) give the same
/// bits with a BVH or a grid, with no margin, the default one, or a wide one.
#[test]
fn broad_phase_kind_and_margin_change_no_bit_of_a_run() {
    use cdsolver::scenario::{DepositRun, StepConfig};
    let run = |kind: BroadPhaseKind, margin: f64| {
        let mut cfg = StepConfig::demo();
        cfg.grains = 200;
        cfg.width = 0.08;
        cfg.solver.broad_phase = kind;
        cfg.solver.verlet_margin = margin;
        let mut dep = DepositRun::new(&cfg, 4).unwrap();
        let mut contacts = 0;
        for _ in 0..500 {
            contacts = contacts.max(dep.step().unwrap().0.contacts);
        }
        let s = dep.world.state();
        let bits: Vec<u64> = [&s.bodies.x, &s.bodies.y, &s.bodies.vx, &s.bodies.omega]
            .into_iter()
            .flatten()
            .chain(&s.contacts.normal_impulse)
            .map(|v| v.to_bits())
            .collect();
        (bits, contacts)
    };
    let (reference, contacts) = run(BroadPhaseKind::Bvh, Parameters::default().verlet_margin);
    assert!(contacts > 200, "the grains are in contact ({contacts})");
    for (kind, margin) in [
        (BroadPhaseKind::Bvh, 0.0),
        (BroadPhaseKind::Bvh, 3e-3),
        (BroadPhaseKind::Grid, 5e-4),
        (BroadPhaseKind::Grid, 0.0),
    ] {
        assert!(
            run(kind, margin).0 == reference,
            "{kind:?}, margin {margin}"
        );
    }
}

/// The parts of the narrow phase's work: ranges of disks that tile them in
/// order, each with near its share of the candidate pairs.
#[test]
fn parts_of_the_disks_tile_them_with_near_equal_pairs() {
    let (x, y, r, fixed) = random_packing(2000, 0.002, 0.003, 0.3, 7);
    let mut bp = BroadPhase::new(BroadPhaseKind::Bvh, 1e-3);
    bp.update(&x, &y, &r, &fixed, 5e-4);
    let total = bp.pair_count();
    let widest = (0..x.len()).map(|i| bp.partners(i).len()).max().unwrap();
    for parts in 1..5 {
        let mut next = 0;
        for t in 0..parts {
            let range = bp.rows_of_part(parts, t);
            assert_eq!(
                range.start, next,
                "{parts} parts: part {t} starts elsewhere"
            );
            next = range.end;
            let pairs: usize = range.map(|i| bp.partners(i).len()).sum();
            let share = total / parts;
            assert!(
                pairs.abs_diff(share) <= widest + 1,
                "{parts} parts: part {t} has {pairs} pairs, the share is {share}"
            );
        }
        assert_eq!(next, x.len(), "{parts} parts do not reach the last disk");
    }
}
