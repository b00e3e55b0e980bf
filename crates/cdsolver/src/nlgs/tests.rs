use super::*;
use rand::SeedableRng;

/// The forward walk pairs greedily from the first row: a row is alone
/// when it cannot pair with the next (or is the last), and a pair is
/// never split across the end.
#[test]
fn a_forward_walk_lists_the_rows_updated_alone() {
    let walk = |pairs: &[bool]| {
        let mut out = Vec::new();
        forward_singles(pairs, &mut out);
        out
    };
    assert_eq!(walk(&[]), Vec::<u32>::new());
    assert_eq!(walk(&[true, false]), Vec::<u32>::new());
    assert_eq!(walk(&[false, true, false]), vec![0]);
    // Rows 0-1 and 2-3 pair (row 1 never pairs with row 2), row 4 is last.
    assert_eq!(walk(&[true, true, true, false, false]), vec![4]);
    assert_eq!(walk(&[false, false, true, false, true]), vec![0, 1, 4]);
    // The last row's flag is never used (it has no next row).
    assert_eq!(walk(&[true, true, true]), vec![2]);
}

/// A thread that panics between two barriers releases the others, which
/// spin or sleep there (they are told to stop), so that the solve ends
/// with the panic instead of hanging.
#[test]
fn a_panicking_thread_releases_the_others_at_the_barrier() {
    let n = 3;
    let (done, finished) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let barrier = SpinBarrier::new(n);
        let stopped = AtomicUsize::new(0);
        let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            std::thread::scope(|scope| {
                for t in 0..n {
                    let (barrier, stopped) = (&barrier, &stopped);
                    scope.spawn(move || {
                        let _poison = PoisonOnPanic(barrier);
                        for round in 0..1000 {
                            if t == 1 && round == 7 {
                                // Late, so that the others sleep first.
                                std::thread::sleep(std::time::Duration::from_millis(2));
                                panic!("injected");
                            }
                            if !barrier.wait() {
                                stopped.fetch_add(1, Ordering::SeqCst);
                                return;
                            }
                        }
                    });
                }
            })
        }));
        done.send((outcome.is_err(), stopped.load(Ordering::SeqCst)))
            .unwrap();
    });
    let (panicked, stopped) = finished
        .recv_timeout(std::time::Duration::from_secs(60))
        .expect("the other threads still wait at the barrier");
    assert!(panicked, "the panic reaches the caller");
    assert_eq!(stopped, n - 1, "every other thread was told to stop");
}

/// The barrier lets no thread through before all have arrived, whether
/// the others spin or sleep (a late thread makes them sleep), round
/// after round.
#[test]
fn barrier_holds_every_thread_until_the_last_arrives() {
    let n = 3;
    let rounds = 200;
    let barrier = SpinBarrier::new(n);
    let arrived: Vec<AtomicUsize> = (0..rounds).map(|_| AtomicUsize::new(0)).collect();
    std::thread::scope(|scope| {
        for t in 0..n {
            let (barrier, arrived) = (&barrier, &arrived);
            scope.spawn(move || {
                for (round, count) in arrived.iter().enumerate() {
                    if round % 5 == t {
                        // Late: the others spin past the limit and sleep.
                        std::thread::sleep(std::time::Duration::from_micros(300));
                    }
                    count.fetch_add(1, Ordering::SeqCst);
                    assert!(barrier.wait());
                    assert_eq!(count.load(Ordering::SeqCst), n, "round {round}");
                }
            });
        }
    });
    assert_eq!(barrier.parking.sleepers.load(Ordering::SeqCst), 0);
}

/// A wait in the pipeline returns only once the awaited thread has
/// finished that phase of that sweep, whether the waiter spins or
/// sleeps (a late neighbour makes it sleep).
#[test]
fn pipeline_holds_a_thread_until_its_neighbour_has_done_the_phase() {
    let pipeline = Pipeline::new(2);
    let finished = [AtomicU32::new(0), AtomicU32::new(0)];
    let sweeps = 300;
    std::thread::scope(|scope| {
        let (pipeline, finished) = (&pipeline, &finished);
        scope.spawn(move || {
            for iter in 1..=sweeps {
                if iter % 7 == 0 {
                    // Late: the other thread spins past the limit and sleeps.
                    std::thread::sleep(std::time::Duration::from_micros(200));
                }
                for phase in [EVEN, ODD] {
                    finished[phase].store(iter, Ordering::SeqCst);
                    pipeline.advance(0, phase, iter);
                }
            }
        });
        scope.spawn(move || {
            for iter in 1..=sweeps {
                for phase in [EVEN, ODD] {
                    assert!(pipeline.wait(0, phase, iter));
                    let seen = finished[phase].load(Ordering::SeqCst);
                    assert!(seen >= iter, "phase {phase} of sweep {iter}: {seen}");
                }
            }
        });
    });
    assert_eq!(pipeline.parking.sleepers.load(Ordering::SeqCst), 0);
}

/// A thread that panics in the pipeline lets its neighbour, waiting
/// for it (asleep by then), through with false, so that the solve ends
/// with the panic instead of hanging.
#[test]
fn a_panicking_thread_releases_its_neighbour_in_the_pipeline() {
    let (done, finished) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let pipeline = Pipeline::new(2);
        let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            std::thread::scope(|scope| {
                let pipeline = &pipeline;
                scope.spawn(move || {
                    let _poison = PoisonPipelineOnPanic(pipeline);
                    pipeline.advance(0, EVEN, 1);
                    std::thread::sleep(std::time::Duration::from_millis(2));
                    panic!("injected");
                });
                scope.spawn(move || {
                    assert!(pipeline.wait(0, EVEN, 1));
                    // Never advanced: released by the poison.
                    assert!(!pipeline.wait(0, ODD, 1));
                });
            })
        }));
        done.send(outcome.is_err()).unwrap();
    });
    let panicked = finished
        .recv_timeout(std::time::Duration::from_secs(60))
        .expect("the other thread still waits in the pipeline");
    assert!(panicked, "the panic reaches the caller");
}

/// Runs `f` on `rows` in the sweeps' layout, then writes the impulses back.
/// The rows' arrays as a solve loads them (for their slots).
fn loaded(rows: &[SolverContact]) -> RowArrays {
    let mut arrays = RowArrays::default();
    arrays.load(rows, usize::MAX, None);
    arrays
}

fn with_arrays<R>(rows: &mut [SolverContact], f: impl FnOnce(RowsView) -> R) -> R {
    let mut arrays = RowArrays::default();
    arrays.load(rows, usize::MAX, None);
    let out = f(arrays.view());
    arrays.store_impulses(rows, None);
    out
}

/// The row arrays, the pair marks and the impulses written back are the
/// same in parts on threads as in one pass; a row naming a body beyond
/// the slots is refused either way.
#[test]
fn row_arrays_and_pair_marks_in_parts_are_the_one_pass_ones() {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let (rows0, bodies) = problem(3);
    let fields = |a: &RowArrays| {
        let ints = a.bi.iter().chain(&a.bj).map(|&i| i as u64);
        let floats = [
            &a.nx,
            &a.ny,
            &a.inv_nn,
            &a.shift_n,
            &a.cohesion,
            &a.rn,
            &a.rt,
        ];
        ints.chain(floats.into_iter().flatten().map(|v| v.to_bits()))
            .collect::<Vec<u64>>()
    };
    let (mut one, mut parts) = (RowArrays::default(), RowArrays::default());
    one.load(&rows0, bodies.len(), None);
    // A longer problem first: the reload must overwrite every element.
    parts.load(&problem(4).0.repeat(2), bodies.len(), Some(&pool));
    parts.load(&rows0, bodies.len(), Some(&pool));
    assert_eq!(fields(&one), fields(&parts));
    assert_eq!(one.rn.len(), rows0.len());
    let (mut pairs_one, mut pairs_parts) = (Vec::new(), vec![true; 1000]);
    mark_pairs(Slots::of(&loaded(&rows0)), &mut pairs_one, None);
    mark_pairs(Slots::of(&loaded(&rows0)), &mut pairs_parts, Some(&pool));
    assert_eq!(pairs_one, pairs_parts);
    assert!(!pairs_one[rows0.len() - 1], "the last row has no next row");
    let (mut back_one, mut back_parts) = (rows0.clone(), rows0.clone());
    for (k, (rn, rt)) in parts.rn.iter_mut().zip(&mut parts.rt).enumerate() {
        (*rn, *rt) = (k as f64, -(k as f64));
    }
    one.rn.clone_from(&parts.rn);
    one.rt.clone_from(&parts.rt);
    one.store_impulses(&mut back_one, None);
    parts.store_impulses(&mut back_parts, Some(&pool));
    assert_eq!(bits(&back_one, &bodies), bits(&back_parts, &bodies));
    assert_eq!(back_parts[7].rt, -7.0);
    let named = rows0.iter().map(|c| c.bi.max(c.bj)).max().unwrap() as usize;
    for pool in [None, Some(&pool)] {
        let refused = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            RowArrays::default().load(&rows0, named, pool)
        }));
        assert!(
            refused.is_err(),
            "a row names body {named} of {named} slots"
        );
    }
}

/// Random contacts among a few bodies (some immovable, the last one a
/// wall sentinel), with impulses, shifts and cohesion.
fn problem(seed: u64) -> (Vec<SolverContact>, Vec<SolverBody>) {
    let mut rng = Pcg64::seed_from_u64(seed);
    let n_bodies = 200;
    let bodies: Vec<SolverBody> = (0..n_bodies)
        .map(|i| SolverBody {
            vx: rng.random_range(-1.0..1.0),
            vy: rng.random_range(-1.0..1.0),
            rim: rng.random_range(-1.0..1.0),
            inv_mass: if i % 9 == 0 {
                0.0
            } else {
                rng.random_range(0.5..2.0)
            },
        })
        .collect();
    let rows = (0..300)
        .map(|_| {
            let bi = rng.random_range(1..n_bodies as u32);
            let mut bj = rng.random_range(0..n_bodies as u32);
            while bj == bi {
                bj = rng.random_range(0..n_bodies as u32);
            }
            let angle: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            let w_nn = bodies[bi as usize].inv_mass + bodies[bj as usize].inv_mass;
            let cohesion = if rng.random_bool(0.5) {
                rng.random_range(0.0..0.2)
            } else {
                0.0
            };
            SolverContact {
                bi,
                bj,
                nx: angle.cos(),
                ny: angle.sin(),
                inv_w_nn: 1.0 / w_nn,
                shift_n: rng.random_range(-0.1..0.3),
                cohesion_impulse: cohesion,
                rn_shifted: rng.random_range(0.0..0.5),
                rt: rng.random_range(-0.1..0.1),
            }
        })
        .collect();
    (rows, bodies)
}

fn bits(rows: &[SolverContact], bodies: &[SolverBody]) -> Vec<u64> {
    rows.iter()
        .flat_map(|c| [c.rn_shifted, c.rt])
        .chain(bodies.iter().flat_map(|b| [b.vx, b.vy, b.rim]))
        .map(f64::to_bits)
        .collect()
}

/// The bits of rows and bodies after five sweeps of a walk over
/// `pairs` (and `quads`), check passes and plain ones in turn, with the
/// check passes' sums.
fn five_sweeps(
    rows0: &[SolverContact],
    bodies0: &[SolverBody],
    pairs: &[bool],
    quads: &[bool],
    s: &SolveSettings,
    backward: bool,
) -> (Vec<u64>, Vec<u64>) {
    let mut singles = Vec::new();
    forward_singles(pairs, &mut singles);
    let walk = Walk {
        pairs,
        singles: &singles,
        quads,
    };
    let (mut rows, mut bodies) = (rows0.to_vec(), bodies0.to_vec());
    let view = BodyView {
        ptr: bodies.as_mut_ptr(),
    };
    let mut sums = Vec::new();
    for sweep in 0..5 {
        let acc = with_arrays(&mut rows, |r| {
            if sweep % 2 == 0 {
                sweep_view::<true>(r, walk, view, s, backward)
            } else {
                sweep_view::<false>(r, walk, view, s, backward)
            }
        });
        sums.extend([acc.sum_dw2, acc.max_dw2, acc.sum_wr2].map(f64::to_bits));
    }
    (bits(&rows, &bodies), sums)
}

/// Updating two independent contacts at once gives the bits of updating
/// them one after the other, for every variant of the sweep (check
/// pass, over-relaxation, either cone, backward), and the convergence
/// sums too.
#[test]
fn paired_sweep_is_the_sequential_sweep_bit_for_bit() {
    for seed in 0..4 {
        let (rows0, bodies0) = problem(seed);
        let mut pairs = Vec::new();
        mark_pairs(Slots::of(&loaded(&rows0)), &mut pairs, None);
        let paired = pairs.iter().filter(|&&p| p).count();
        assert!(
            paired > rows0.len() / 2,
            "{paired} pairs of {}",
            rows0.len()
        );
        let none = vec![false; rows0.len()];
        for (relaxation, cone, backward) in [
            (1.0, FrictionCone::Shifted, false),
            (1.0, FrictionCone::Unshifted, false),
            (1.3, FrictionCone::Shifted, true),
            (0.8, FrictionCone::Unshifted, true),
        ] {
            let s = SolveSettings {
                friction: 0.3,
                cone,
                tolerance: 1e-4,
                check_interval: 10,
                max_iterations: 100,
                relaxation,
                order: SweepOrder::Natural,
                anderson_depth: 0,
                anderson_interval: 2,
                energy_interval: 0,
            };
            let run = |pairs: &[bool]| {
                let no_quads = vec![false; pairs.len()];
                five_sweeps(&rows0, &bodies0, pairs, &no_quads, &s, backward)
            };
            let (a, b) = (run(&pairs), run(&none));
            assert!(a == b, "seed {seed} w {relaxation} {cone:?}");
            // The sweep did change the state.
            assert_ne!(a.0, bits(&rows0, &bodies0));
        }
    }
}

/// The warm start along the walk (four and two rows at once) gives the
/// bits of pushing each row's impulse to its bodies one row after the
/// other, and the walk's quads are rows that share no body.
#[test]
fn warm_start_along_the_walk_is_the_row_by_row_push_bit_for_bit() {
    let velocities = |b: &[SolverBody]| -> Vec<u64> {
        b.iter()
            .flat_map(|b| [b.vx, b.vy, b.rim])
            .map(f64::to_bits)
            .collect()
    };
    for seed in 0..4 {
        let (rows0, bodies0) = problem(seed);
        let mut expected = bodies0.clone();
        for c in &rows0 {
            let (i, j) = (c.bi as usize, c.bj as usize);
            let rn = c.rn_shifted - c.cohesion_impulse;
            let (bi, bj) = (expected[i].as_array(), expected[j].as_array());
            let (vi, vj) = pushed(c.nx, c.ny, rn, c.rt, &bi, &bj);
            for (k, v) in [(i, vi), (j, vj)] {
                (expected[k].vx, expected[k].vy, expected[k].rim) = (v[0], v[1], v[2]);
            }
        }
        let mut arrays = loaded(&rows0);
        let mut pairs = Vec::new();
        mark_pairs(Slots::of(&arrays), &mut pairs, None);
        let mut walks = Walks::default();
        let whole = (0, rows0.len());
        walks.fill(Slots::of(&arrays), &pairs, std::iter::once(whole));
        let quads = walks.quads.iter().filter(|&&q| q).count();
        assert!(quads > rows0.len() / 4, "{quads} quads");
        for k in (0..rows0.len()).filter(|&k| walks.quads[k]) {
            let mut slots: Vec<u32> = rows0[k..k + 4].iter().flat_map(|c| [c.bi, c.bj]).collect();
            slots.sort_unstable();
            slots.dedup();
            assert_eq!(slots.len(), 8, "quad at {k}");
        }
        let mut bodies = bodies0.clone();
        let view = BodyView {
            ptr: bodies.as_mut_ptr(),
        };
        warm_start(arrays.view(), walks.walk(&pairs, 0, whole), view);
        assert_eq!(velocities(&bodies), velocities(&expected), "seed {seed}");
        assert_ne!(velocities(&bodies), velocities(&bodies0));
    }
}

/// Updating four independent contacts at once (AVX, where the machine
/// has it) gives the bits of updating them two by two and one by one,
/// for every variant of the sweep and the convergence sums too.
#[test]
fn four_rows_at_once_are_the_sequential_sweep_bit_for_bit() {
    #[cfg(target_arch = "x86_64")]
    assert_eq!(
        four_row_updates(),
        std::arch::is_x86_feature_detected!("avx")
    );
    eprintln!("four-row updates: {}", four_row_updates());
    for seed in 0..4 {
        let (rows0, bodies0) = problem(seed);
        let mut pairs = Vec::new();
        mark_pairs(Slots::of(&loaded(&rows0)), &mut pairs, None);
        let mut walks = Walks::default();
        walks.fill(
            Slots::of(&loaded(&rows0)),
            &pairs,
            std::iter::once((0, rows0.len())),
        );
        let quads = walks.quads.clone();
        assert!(quads.iter().filter(|&&q| q).count() > rows0.len() / 4);
        // A quad's rows share no body.
        for k in (0..rows0.len()).filter(|&k| quads[k]) {
            let mut slots: Vec<u32> = rows0[k..k + 4].iter().flat_map(|c| [c.bi, c.bj]).collect();
            slots.sort_unstable();
            slots.dedup();
            assert_eq!(slots.len(), 8, "row {k}");
        }
        let (none, no_quads) = (vec![false; rows0.len()], vec![false; rows0.len()]);
        for (relaxation, cone) in [
            (1.0, FrictionCone::Shifted),
            (1.0, FrictionCone::Unshifted),
            (1.3, FrictionCone::Shifted),
            (0.8, FrictionCone::Unshifted),
        ] {
            let s = SolveSettings {
                friction: 0.3,
                cone,
                tolerance: 1e-4,
                check_interval: 10,
                max_iterations: 100,
                relaxation,
                order: SweepOrder::Natural,
                anderson_depth: 0,
                anderson_interval: 2,
                energy_interval: 0,
            };
            let run = |pairs: &[bool], quads: &[bool]| {
                five_sweeps(&rows0, &bodies0, pairs, quads, &s, false)
            };
            let four = run(&pairs, &quads);
            assert!(
                four == run(&pairs, &no_quads),
                "seed {seed} w {relaxation} {cone:?}"
            );
            assert!(
                four == run(&none, &none),
                "seed {seed} w {relaxation} {cone:?}"
            );
            // The sweeps compiled without AVX (those of a processor
            // without it). Other tests running meanwhile get the same
            // bits either way.
            set_four_row_updates(false);
            let without = run(&pairs, &quads);
            set_four_row_updates(true);
            assert!(
                four == without,
                "seed {seed} w {relaxation} {cone:?}, no AVX"
            );
            assert_ne!(four.0, bits(&rows0, &bodies0));
        }
    }
}

/// Anderson mixing in a parallel solve (each thread records and
/// combines its own bands and a share of the bodies, the sums taken
/// band by band in band order) gives the bits of the mixing in turn,
/// whatever the number of threads executing the layout: through
/// mixings, restarts and the giving up of a stagnating solve.
#[test]
fn parallel_mixing_is_the_mixing_in_turn_bit_for_bit() {
    let mut rng = Pcg64::seed_from_u64(5);
    let (per_band, n_bands) = (40u32, 6u32);
    let bodies0: Vec<SolverBody> = (0..per_band * n_bands)
        .map(|_| SolverBody {
            vx: rng.random_range(-1.0..1.0),
            vy: rng.random_range(-1.0..1.0),
            rim: rng.random_range(-1.0..1.0),
            inv_mass: rng.random_range(0.5..2.0),
        })
        .collect();
    let mut row = |bi: u32, bj: u32| {
        let angle: f64 = rng.random_range(0.0..std::f64::consts::TAU);
        let w_nn = bodies0[bi as usize].inv_mass + bodies0[bj as usize].inv_mass;
        SolverContact {
            bi,
            bj,
            nx: angle.cos(),
            ny: angle.sin(),
            inv_w_nn: 1.0 / w_nn,
            shift_n: rng.random_range(-0.3..0.1),
            cohesion_impulse: rng.random_range(0.0..0.05),
            rn_shifted: rng.random_range(0.0..0.5),
            rt: rng.random_range(-0.1..0.1),
        }
    };
    // Band b: contacts within b and with b + 1; the seam: b with b + 2.
    let (mut rows0, mut band_ends) = (Vec::new(), Vec::new());
    for b in 0..n_bands {
        for _ in 0..25 {
            let bi = b * per_band + (row(0, 1).rt.to_bits() % per_band as u64) as u32;
            let other = if b + 1 < n_bands && rows0.len() % 3 == 0 {
                b + 1
            } else {
                b
            };
            let bj = other * per_band + (row(0, 1).rt.to_bits() % per_band as u64) as u32;
            if bi != bj {
                rows0.push(row(bi, bj));
            }
        }
        band_ends.push(rows0.len());
    }
    for k in 0..30u32 {
        let b = k % (n_bands - 2);
        rows0.push(row(b * per_band + k, (b + 2) * per_band + k));
    }
    let solve = |threads: usize, depth: u32, interval: u32, iterations: u32, friction: f64| {
        let pool = (threads > 1).then(|| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads - 1)
                .build()
                .unwrap()
        });
        let mut nlgs = Nlgs {
            rows: rows0.clone(),
            bodies: bodies0.clone(),
            band_ends: band_ends.clone(),
            shared_slots: vec![(0, 0); n_bands as usize],
            // Pair p: the bodies of bands 2p and 2p + 1; no immovable ones.
            pair_slots: (0..n_bands / 2)
                .map(|p| {
                    let end = n_bands * per_band;
                    [(2 * p * per_band, (2 * p + 2) * per_band), (end, end)]
                })
                .collect(),
            pool,
            ..Default::default()
        };
        assert_eq!(nlgs.phase_conflicts(), 0);
        let s = SolveSettings {
            friction,
            cone: FrictionCone::Shifted,
            tolerance: 0.0,
            check_interval: 5,
            max_iterations: iterations,
            relaxation: 1.0,
            order: SweepOrder::Banded,
            anderson_depth: depth,
            anderson_interval: interval,
            energy_interval: 0,
        };
        let stats = nlgs.solve(&s);
        let a = &nlgs.anderson;
        let diagnostics = (a.mixes, a.restarts, a.gave_up);
        (bits(&nlgs.rows, &nlgs.bodies), stats, diagnostics)
    };
    let mut gave_up = Vec::new();
    for (depth, interval, iterations, friction) in [
        (2, 2, 40, 0.4),
        (3, 1, 60, 0.4),
        (8, 1, 400, 0.0),
        (2, 4, 400, 0.4),
    ] {
        let (in_turn, stats, diagnostics) = solve(1, depth, interval, iterations, friction);
        eprintln!(
            "depth {depth} mu {friction}: {stats:?}, mixes, restarts, gave up: {diagnostics:?}"
        );
        assert!(diagnostics.0 > 0, "the solve mixed");
        gave_up.push(diagnostics.2);
        for threads in [2, 3] {
            let (parallel, p_stats, p_diagnostics) =
                solve(threads, depth, interval, iterations, friction);
            assert!(parallel == in_turn, "depth {depth}, {threads} threads");
            assert_eq!((p_stats, p_diagnostics), (stats, diagnostics));
        }
        // And mixing changed the answer (it is not a no-op).
        assert!(solve(1, 0, 2, iterations, friction).0 != in_turn);
    }
    // Both ends of a solve were met: mixing to the cap, and giving up.
    assert!(
        gave_up.contains(&true) && gave_up.contains(&false),
        "{gave_up:?}"
    );
}

/// The parallel solve on 2 threads is, bit for bit, the sequential
/// sweep of its bands in phase order (even bands, then odd bands, then
/// the seam): bands of one phase share no body, so the schedule cannot
/// matter, and every row is swept once per sweep, the seam's included.
#[test]
fn parallel_bands_are_the_sequential_sweep_in_phase_order() {
    let mut rng = Pcg64::seed_from_u64(11);
    let (per_band, n_bands, n_fixed) = (60u32, 4u32, 8u32);
    let movable = per_band * n_bands;
    let bodies0: Vec<SolverBody> = (0..movable + n_fixed)
        .map(|i| SolverBody {
            vx: rng.random_range(-1.0..1.0),
            vy: rng.random_range(-1.0..1.0),
            rim: rng.random_range(-1.0..1.0),
            inv_mass: if i < movable {
                rng.random_range(0.5..2.0)
            } else {
                0.0
            },
        })
        .collect();
    let row = |rng: &mut Pcg64, bi: u32, bj: u32| {
        let angle: f64 = rng.random_range(0.0..std::f64::consts::TAU);
        SolverContact {
            bi,
            bj,
            nx: angle.cos(),
            ny: angle.sin(),
            inv_w_nn: 1.0 / (bodies0[bi as usize].inv_mass + bodies0[bj as usize].inv_mass),
            shift_n: rng.random_range(-0.1..0.3),
            cohesion_impulse: rng.random_range(0.0..0.1),
            rn_shifted: rng.random_range(0.0..0.5),
            rt: rng.random_range(-0.1..0.1),
        }
    };
    // Band b: contacts within b, with b + 1, and with fixed bodies; then the seam (b, b + 2).
    let mut bands: Vec<Vec<SolverContact>> = vec![Vec::new(); n_bands as usize + 1];
    for b in 0..n_bands {
        for _ in 0..150 {
            let bi = b * per_band + rng.random_range(0..per_band);
            let bj = match rng.random_range(0..3) {
                0 if b + 1 < n_bands => (b + 1) * per_band + rng.random_range(0..per_band),
                1 => movable + rng.random_range(0..n_fixed),
                _ => b * per_band + rng.random_range(0..per_band),
            };
            if bi != bj {
                bands[b as usize].push(row(&mut rng, bi, bj));
            }
        }
    }
    for _ in 0..20 {
        let b = rng.random_range(0..2);
        let bi = b * per_band + rng.random_range(0..per_band);
        let bj = (b + 2) * per_band + rng.random_range(0..per_band);
        bands[n_bands as usize].push(row(&mut rng, bi, bj));
    }
    let rows0: Vec<SolverContact> = bands.concat();
    let mut band_ends = Vec::new();
    let mut end = 0;
    for b in &bands[..n_bands as usize] {
        end += b.len();
        band_ends.push(end);
    }
    let s = SolveSettings {
        friction: 0.3,
        cone: FrictionCone::Shifted,
        tolerance: 0.0,
        check_interval: 3,
        max_iterations: 7,
        relaxation: 1.0,
        order: SweepOrder::Natural,
        anderson_depth: 0,
        anderson_interval: 2,
        energy_interval: 0,
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    // Shared fixed bodies: bands of one phase would both write them.
    let conflicts = |rows: &[SolverContact], bodies: &[SolverBody]| {
        let nlgs = Nlgs {
            rows: rows.to_vec(),
            bodies: bodies.to_vec(),
            band_ends: band_ends.clone(),
            ..Default::default()
        };
        nlgs.phase_conflicts()
    };
    assert!(conflicts(&rows0, &bodies0) > 0);
    let (mut rows, mut bodies) = (rows0.clone(), bodies0.clone());
    // Thread 1's rows name its own copy of the fixed bodies.
    private_immovables(&mut rows, &mut bodies, &band_ends, movable as usize);
    assert_eq!(conflicts(&rows, &bodies), 0);
    assert_eq!(
        bodies.len(),
        bodies0.len() + PADDING_SLOTS + n_fixed as usize
    );
    let renamed = |c: &SolverContact| c.bi.max(c.bj) as usize >= bodies0.len();
    assert!(rows[..band_ends[1]].iter().all(|c| !renamed(c)));
    assert!(rows[band_ends[1]..band_ends[3]].iter().any(renamed));
    assert!(rows[band_ends[3]..].iter().all(|c| !renamed(c)));
    let mut pairs = Vec::new();
    mark_pairs(Slots::of(&loaded(&rows)), &mut pairs, None);
    let layout = BandLayout {
        ends: &band_ends,
        shared_slots: &[
            (0, 0),
            (per_band, per_band + 20),
            (per_band, per_band + 20),
            (0, 0),
        ],
        pair_slots: &[
            [
                (0, 2 * per_band),
                (movable, movable + n_fixed + PADDING_SLOTS as u32),
            ],
            [
                (2 * per_band, movable),
                (
                    movable + n_fixed + PADDING_SLOTS as u32,
                    bodies.len() as u32,
                ),
            ],
        ],
    };
    // The even bands touch their pair's slots only (what lets a thread
    // go from a mixing's combination to the next sweep unhindered);
    // with the pairs' slots swapped, they do not.
    let unowned = |pair_slots: &[[(u32, u32); 2]]| {
        let nlgs = Nlgs {
            rows: rows.clone(),
            band_ends: band_ends.clone(),
            pair_slots: pair_slots.to_vec(),
            ..Default::default()
        };
        nlgs.unowned_touches()
    };
    assert_eq!(unowned(layout.pair_slots), 0);
    assert!(unowned(&[layout.pair_slots[1], layout.pair_slots[0]]) > 0);
    let mut walks = Walks::default();
    let ranges = (0..=band_ends.len()).map(|b| band_rows(&band_ends, rows0.len(), b));
    walks.fill(Slots::of(&loaded(&rows)), &pairs, ranges);
    let stats = with_arrays(&mut rows, |r| {
        let mut anderson = Anderson::default();
        let mut energy = EnergyStep::default();
        solve_parallel(
            r,
            &pairs,
            &walks,
            &mut bodies,
            layout,
            &s,
            &mut anderson,
            &mut energy,
            &pool,
        )
    });
    assert_eq!(stats.iterations, 7);
    // The copies were written (as the originals were) and kept their bits.
    let copy = &bodies[bodies0.len() + PADDING_SLOTS..];
    assert!(bits(&[], copy) == bits(&[], &bodies[movable as usize..bodies0.len()]));
    assert!(bits(&[], copy) == bits(&[], &bodies0[movable as usize..]));
    // Rows back to the original slots, for comparison.
    for (c, c0) in rows.iter_mut().zip(&rows0) {
        (c.bi, c.bj) = (c0.bi, c0.bj);
    }
    bodies.truncate(bodies0.len());
    // The same sweeps, one row at a time, bands in phase order.
    let phase_order = [0usize, 2, 1, 3, 4];
    let mut seq_rows: Vec<SolverContact> =
        phase_order.iter().flat_map(|&b| bands[b].clone()).collect();
    let mut seq_bodies = bodies0.clone();
    let view = BodyView {
        ptr: seq_bodies.as_mut_ptr(),
    };
    let n_seam = bands[4].len();
    let split = seq_rows.len() - n_seam;
    for _ in 0..7 {
        let (banded, seam) = seq_rows.split_at_mut(split);
        // One row at a time: every row a single.
        let one_by_one = |n: usize| (vec![false; n], (0..n as u32).collect::<Vec<_>>());
        let (p, singles) = one_by_one(split);
        let walk = Walk {
            pairs: &p,
            singles: &singles,
            quads: &p,
        };
        with_arrays(banded, |r| sweep_view::<false>(r, walk, view, &s, false));
        let (p, singles) = one_by_one(n_seam);
        let walk = Walk {
            pairs: &p,
            singles: &singles,
            quads: &p,
        };
        with_arrays(seam, |r| sweep_view::<false>(r, walk, view, &s, false));
    }
    let by_band = |rows: &[SolverContact], order: &[usize]| {
        // Rows back into band order, for comparison.
        let mut out: Vec<Vec<SolverContact>> = vec![Vec::new(); 5];
        let mut k = 0;
        for &b in order {
            out[b] = rows[k..k + bands[b].len()].to_vec();
            k += bands[b].len();
        }
        out.concat()
    };
    assert!(
        bits(&rows, &bodies) == bits(&by_band(&seq_rows, &phase_order), &seq_bodies),
        "parallel solve differs from the phase-order sweep"
    );
    assert_ne!(bits(&rows, &bodies), bits(&rows0, &bodies0));
}
