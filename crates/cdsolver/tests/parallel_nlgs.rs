//! The parallel NLGS (2k bands of grains, the even then the odd ones swept
//! in parallel, and a seam for contacts spanning more than two bands): the
//! analytic cases hold with threads on, every step converges to the same
//! tolerance as the sequential sweep, and results are bit-identical for a
//! fixed thread count.

use std::sync::OnceLock;

use cdsolver::scenario::{CollapseRun, DepositInfo, DepositRun, StepConfig};
use cdsolver::{Parameters, SweepOrder, World, WorldState};

mod common;
use common::R;

fn threaded(threads: u32) -> Parameters {
    Parameters {
        tolerance: 1e-10,
        max_iterations: 2000,
        threads,
        ..Parameters::default()
    }
}

#[test]
fn a_row_of_disks_on_an_incline_rolls_at_two_thirds_g_sin_a_with_threads() {
    common::assert_a_row_rolls_at_two_thirds_g_sin_a(threaded(2));
}

#[test]
fn side_by_side_hanging_chains_hold_or_break_at_one_bond_with_threads() {
    common::assert_hanging_chains_hold_or_break_at_one_bond(threaded(2), 10);
}

fn collapse_with(threads: u32) -> (Vec<u64>, Vec<(bool, f64, u32)>) {
    collapse_in_order(threads, SweepOrder::Interleaved)
}

fn small_step(threads: u32, order: SweepOrder) -> StepConfig {
    let mut cfg = StepConfig {
        grains: 400,
        width: 0.12,
        ..StepConfig::paper()
    };
    cfg.solver.threads = threads;
    cfg.solver.sweep_order = order;
    cfg
}

/// A deposit and its collapse, both at `threads` in `order`.
fn collapse_in_order(threads: u32, order: SweepOrder) -> (Vec<u64>, Vec<(bool, f64, u32)>) {
    let cfg = small_step(threads, order);
    let mut dep = DepositRun::new(&cfg, 9).unwrap();
    dep.run(|_, _, _| Ok(())).unwrap();
    collapse_of(dep.world, &cfg, &dep.info, threads, order, threads as usize)
}

/// One 1-thread deposit, made once, then collapsed at `threads` in `order`.
fn collapse_of_one_deposit(threads: u32, order: SweepOrder) -> (Vec<u64>, Vec<(bool, f64, u32)>) {
    collapse_of_one_deposit_capped(threads, order, None)
}

/// The same, with at most `cap` threads sweeping the `threads` layout.
fn collapse_of_one_deposit_capped(
    threads: u32,
    order: SweepOrder,
    cap: Option<u32>,
) -> (Vec<u64>, Vec<(bool, f64, u32)>) {
    collapse_of_one_deposit_tuned(threads, order, cap, |_| {})
}

/// The same, with the solver's parameters changed by `tune` first.
fn collapse_of_one_deposit_tuned(
    threads: u32,
    order: SweepOrder,
    cap: Option<u32>,
    tune: impl Fn(&mut Parameters),
) -> (Vec<u64>, Vec<(bool, f64, u32)>) {
    static DEPOSIT: OnceLock<(WorldState, DepositInfo)> = OnceLock::new();
    let (state, info) = DEPOSIT.get_or_init(|| {
        let mut dep = DepositRun::new(&small_step(1, SweepOrder::Interleaved), 9).unwrap();
        dep.run(|_, _, _| Ok(())).unwrap();
        (dep.world.state().clone(), dep.info)
    });
    let mut state = state.clone();
    state.params.threads = threads;
    state.params.sweep_order = order;
    tune(&mut state.params);
    let cfg = small_step(threads, order);
    let mut world = World::from_state(state);
    world.set_max_threads(cap).unwrap();
    let sweeping = cap.map_or(threads, |c| c.min(threads)) as usize;
    collapse_of(world, &cfg, info, threads, order, sweeping)
}

fn collapse_of(
    world: World,
    cfg: &StepConfig,
    info: &DepositInfo,
    threads: u32,
    order: SweepOrder,
    sweeping: usize,
) -> (Vec<u64>, Vec<(bool, f64, u32)>) {
    // The stages around the sweeps in parts even for these small systems
    // (the parts never change a result: the cap test compares their bits).
    cdsolver::fork::set_min_part(1);
    let mut c = CollapseRun::new(world, cfg.clone(), info.clone(), 5.0, 0.04).unwrap();
    let mut reports = Vec::new();
    let mut counts = Vec::new();
    let mut shared = 0;
    let mut stages_on_one_thread = Vec::new();
    c.run(|w, r, _| {
        reports.push((r.converged, r.residual, r.iterations));
        stages_on_one_thread.push(r.stages_on_one_thread);
        counts.extend([r.contacts, r.cohesive, r.bonds_broken].map(|n| n as u64));
        counts.push(r.max_overlap.to_bits());
        // No body slot is touched by two bands swept at once, and the grains
        // two threads share are all in the prefetched chunks.
        let layout = w.parallel_layout();
        assert_eq!(layout.conflicts, 0);
        assert_eq!(layout.shared_unprefetched, 0, "{layout:?}");
        assert_eq!(layout.unowned, 0, "{layout:?}");
        if threads > 1 {
            shared = shared.max(layout.shared);
        }
        let bands = match (threads, order) {
            (1, SweepOrder::Banded) => 4,
            (1, _) => 0,
            _ => 2 * threads as usize,
        };
        assert_eq!(layout.bands, bands);
        // (A step whose bands the sweep plan swept in turn: one thread.)
        let swept_by = if r.sweeps_on_one_thread { 1 } else { sweeping };
        assert_eq!(layout.threads, if bands > 0 { swept_by } else { 0 });
        Ok(())
    })
    .unwrap();
    if threads > 1 {
        assert!(shared > 0, "the two threads' bands share grains");
    }
    // One executing thread has no parts to choose between.
    if sweeping <= 1 {
        assert!(stages_on_one_thread.iter().all(|&s| !s));
    }
    // The positions, the contact store (impulses, thresholds, bonds), the
    // per-step counts of contacts, cohesive pairs and broken bonds and the
    // largest overlap:
    // each stage of a step that the threads share is in the bits.
    let b = c.world.bodies();
    let s = c.world.contacts();
    assert!(s.bonded_count() > 0, "a cohesive collapse keeps bonds");
    let bits =
        b.x.iter()
            .chain(&b.y)
            .chain(&b.vx)
            .chain(&s.normal_impulse)
            .chain(&s.tangent_impulse)
            .chain(&s.cohesion_threshold)
            .map(|v| v.to_bits())
            .chain(s.key.iter().copied())
            .chain(s.bonded.iter().map(|&b| b as u64))
            .chain(counts)
            .collect();
    (bits, reports)
}

#[test]
fn parallel_sweeps_converge_like_sequential_ones_and_are_deterministic() {
    let tol = Parameters::default().tolerance;
    let (seq, seq_reports) = collapse_with(1);
    let (par, par_reports) = collapse_with(2);
    for (converged, residual, _) in seq_reports.iter().chain(&par_reports) {
        assert!(
            *converged && *residual < tol,
            "every step converges: residual {residual}"
        );
    }
    let mean = |r: &[(bool, f64, u32)]| r.iter().map(|x| x.2 as f64).sum::<f64>() / r.len() as f64;
    let (ms, mp) = (mean(&seq_reports), mean(&par_reports));
    assert!(
        mp < 2.0 * ms + 20.0,
        "parallel iterations {mp} vs sequential {ms}"
    );
    assert_ne!(seq, par, "another sweep order: not the same bits");
    let (again, _) = collapse_with(2);
    assert_eq!(par, again, "bit-identical for a fixed thread count");
}

/// The banded order is the 2-thread sweep run on one thread: the same bits
/// at 1 and 2 threads, every step converged, and not the bits of the
/// default order at 1 thread.
#[test]
fn the_banded_order_gives_the_same_bits_at_one_and_two_threads() {
    let run = collapse_of_one_deposit;
    let (one, one_reports) = run(1, SweepOrder::Banded);
    let (two, two_reports) = run(2, SweepOrder::Banded);
    assert!(one == two, "banded: 1 and 2 threads differ");
    assert_eq!(one_reports, two_reports);
    assert!(one_reports.iter().all(|r| r.0));
    // At 2 threads the default order is the banded one.
    assert!(run(2, SweepOrder::Interleaved).0 == two);
    assert!(run(1, SweepOrder::Interleaved).0 != one);
}

/// The random order at 2 threads: the rows start in a shuffled order, not
/// in key order, and the band partition gathers each row's band through
/// it. The layout holds at every step (checked in `collapse_of`), every
/// step converges, the bits repeat, and one thread sweeping the 2-thread
/// layout gives them too.
#[test]
fn the_random_order_at_two_threads_keeps_its_layout_and_its_bits() {
    let (two, reports) = collapse_of_one_deposit(2, SweepOrder::Random);
    assert!(reports.iter().all(|r| r.0), "every step converges");
    let (again, _) = collapse_of_one_deposit(2, SweepOrder::Random);
    assert!(two == again, "random at 2 threads: not bit-identical");
    let (capped, _) = collapse_of_one_deposit_capped(2, SweepOrder::Random, Some(1));
    assert!(
        two == capped,
        "random at 2 threads, swept by one: other bits"
    );
    assert!(collapse_of_one_deposit(2, SweepOrder::Interleaved).0 != two);
}

/// Between two meetings of all threads a band thread may run sweeps
/// ahead of a far one: with four threads, a check every 2 sweeps and no
/// step or mixing in between, the check sums of one check must all be read
/// before any thread writes the next one's. Four threads on this machine's
/// cores (some of them descheduled at times, the far ones lagging) give
/// the bits of the same layout swept in turn.
#[test]
fn close_checks_with_four_threads_keep_the_bits_of_the_bands_in_turn() {
    let tune = |p: &mut Parameters| {
        p.check_interval = 2;
        p.energy_interval = 0;
        p.anderson_depth = 0;
    };
    let run = move |cap| collapse_of_one_deposit_tuned(4, SweepOrder::Interleaved, cap, tune);
    // Threads that decided differently would wait for each other for ever:
    // a watchdog turns that into a failure.
    let (done, finished) = std::sync::mpsc::channel();
    std::thread::spawn(move || done.send((run(None), run(Some(1)))).unwrap());
    let ((four, reports), (in_turn, turn_reports)) = finished
        .recv_timeout(std::time::Duration::from_secs(240))
        .expect("the band threads wait for each other for ever");
    assert!(
        four == in_turn,
        "4 threads against the bands in turn: other bits"
    );
    assert_eq!(reports, turn_reports);
}

/// The parallel sweeps wait for their neighbours alone between the
/// meetings that a check, a step or a mixing needs; meeting at a barrier
/// after every phase instead (the A/B switch of `probe_nlgs`) gives the
/// same bits, at 2 threads and at 3 (a pipeline of three).
#[test]
fn waiting_for_neighbours_alone_gives_the_bits_of_two_barriers_per_sweep() {
    for threads in [2, 3] {
        let (pipelined, reports) = collapse_of_one_deposit(threads, SweepOrder::Banded);
        cdsolver::nlgs::set_two_barriers_per_sweep(true);
        let (two_barriers, barrier_reports) = collapse_of_one_deposit(threads, SweepOrder::Banded);
        cdsolver::nlgs::set_two_barriers_per_sweep(false);
        assert!(pipelined == two_barriers, "{threads} threads: other bits");
        assert_eq!(reports, barrier_reports);
    }
}

/// The `threads` parameter sets the partition (and so the bits); a cap
/// on the threads (`World::set_max_threads`, `GRANSTEP_MAX_THREADS`) only
/// sets how many threads sweep it: a 3-thread layout (6 bands) swept by 1,
/// 2 or 3 threads gives the same bits and the same report at every step.
#[test]
fn a_cap_on_threads_keeps_the_bits_of_the_threads_parameter() {
    let run = |cap| collapse_of_one_deposit_capped(3, SweepOrder::Interleaved, cap);
    let (three, three_reports) = run(None);
    assert!(three_reports.iter().all(|r| r.0));
    for cap in [1, 2] {
        let (capped, reports) = run(Some(cap));
        assert!(
            capped == three,
            "3-thread layout swept by {cap}: other bits"
        );
        assert_eq!(reports, three_reports);
    }
    assert!(
        run(Some(4)).0 == three,
        "a cap above `threads` changes nothing"
    );
    let mut w = World::new(threaded(2)).unwrap();
    let err = w.set_max_threads(Some(0)).unwrap_err().to_string();
    assert!(err.contains("max_threads") && err.contains('0'), "{err}");
}

#[test]
fn the_thread_cap_from_the_environment_is_an_integer_or_an_error_naming_it() {
    use cdsolver::world::max_threads_from_env;
    assert_eq!(max_threads_from_env(None).unwrap(), None);
    assert_eq!(max_threads_from_env(Some("")).unwrap(), None);
    assert_eq!(max_threads_from_env(Some(" 2 ")).unwrap(), Some(2));
    for bad in ["0", "-1", "two", "1.5"] {
        let err = max_threads_from_env(Some(bad)).unwrap_err().to_string();
        assert!(
            err.contains("GRANSTEP_MAX_THREADS") && err.contains(bad),
            "{err}"
        );
    }
}

/// A column three grains wide on a floor, with 2 threads: its 4 bands are
/// narrower than a grain, so contacts spanning three bands go to the seam,
/// swept by one thread. Every step converges, overlaps stay below 1 % of
/// a diameter, and the bits are the same on a second run. Three threads (an
/// odd count, 6 bands) do the same.
#[test]
fn narrow_bands_sweep_a_seam_and_odd_thread_counts_converge() {
    let column = |threads: u32| {
        let p = Parameters {
            tolerance: Parameters::default().tolerance,
            max_iterations: 20_000,
            ..threaded(threads)
        };
        let mut w = World::new(p).unwrap();
        w.add_wall([0.0, 0.0], [0.0, 1.0]).unwrap();
        w.add_wall([0.0, 0.0], [1.0, 0.0]).unwrap();
        w.add_wall([6.1 * R, 0.0], [-1.0, 0.0]).unwrap();
        for row in 0..30 {
            for col in 0..3 {
                // Staggered rows a hair apart: contacts across the bands.
                let x = R + col as f64 * 2.0 * R * 1.0001 + if row % 2 == 1 { 1e-4 } else { 0.0 };
                w.add_disk(x, R + row as f64 * 2.0 * R * 1.0001, R, false)
                    .unwrap();
            }
        }
        let mut seam = 0;
        // Three threads on a 2-core machine oversubscribe it (slow spinning barriers): fewer steps.
        let steps = if threads == 2 { 150 } else { 15 };
        for _ in 0..steps {
            let r = w.step().unwrap();
            assert!(r.converged, "{threads} threads: residual {}", r.residual);
            let layout = w.parallel_layout();
            seam = seam.max(layout.seam_rows);
            assert_eq!(layout.bands, 2 * threads as usize);
            assert_eq!(layout.conflicts, 0, "{threads} threads: {layout:?}");
            assert_eq!(
                layout.shared_unprefetched, 0,
                "{threads} threads: {layout:?}"
            );
            assert_eq!(layout.unowned, 0, "{threads} threads: {layout:?}");
        }
        let b = w.bodies();
        let overlap = w.max_overlap();
        let bits: Vec<u64> =
            b.x.iter()
                .chain(&b.y)
                .chain(&b.vx)
                .map(|v| v.to_bits())
                .collect();
        (bits, seam, overlap)
    };
    for threads in [2u32, 3] {
        let (bits, seam, overlap) = column(threads);
        assert!(
            seam > 0,
            "{threads} threads: bands narrower than a grain leave a seam"
        );
        assert!(
            overlap < 0.01 * 2.0 * R,
            "{threads} threads: overlap {overlap} m"
        );
        assert_eq!(bits, column(threads).0, "{threads} threads: bit-identical");
    }
}

/// The stage plan's trial runs the stages around the sweeps in parts and
/// on one thread in turn, and the sweep plan's the bands on the threads
/// and in turn by pairs of steps, then each as it chose; a world whose
/// stages and sweeps always run on the threads (the plans off) ends with
/// the same bits.
#[test]
fn the_stage_and_sweep_plans_change_the_speed_only() {
    let cfg = small_step(2, SweepOrder::Interleaved);
    let mut dep = DepositRun::new(&cfg, 3).unwrap();
    dep.run(|_, _, _| Ok(())).unwrap();
    let (world, info) = (dep.world, dep.info);
    let trial = 2 * cdsolver::fork::STAGE_TRIAL_STEPS;
    let run = |planned: bool| {
        // Process-wide, but the plan never changes a bit: the other tests
        // of this binary keep theirs whatever it is.
        cdsolver::fork::set_stage_plan(planned);
        cdsolver::fork::set_min_part(1);
        let fresh = World::from_state(world.state().clone());
        let mut c = CollapseRun::new(fresh, cfg.clone(), info.clone(), 5.0, 1.0).unwrap();
        let mut flags = Vec::new();
        for _ in 0..trial + 8 {
            let r = c.step().unwrap().0;
            flags.push((r.stages_on_one_thread, r.sweeps_on_one_thread));
        }
        cdsolver::fork::set_stage_plan(true);
        let b = c.world.bodies();
        let bits: Vec<u64> = b.x.iter().chain(&b.y).map(|v| v.to_bits()).collect();
        (flags, bits)
    };
    let (planned, planned_bits) = run(true);
    let (parts, parts_bits) = run(false);
    let alternate: Vec<(bool, bool)> = (0..trial).map(|k| (k % 2 == 1, (k / 2) % 2 == 1)).collect();
    assert_eq!(planned[..trial], alternate[..]);
    assert!(parts.iter().all(|&s| s == (false, false)));
    assert!(planned_bits == parts_bits, "the plan changed a result");
}
