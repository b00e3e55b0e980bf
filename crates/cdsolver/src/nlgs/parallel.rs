//! The banded solve: the bands swept on the pool's threads
//! ([`solve_parallel`]) or in turn on one ([`solve_bands_in_turn`]), the
//! same bits either way, with each pair of bands' own copy of the
//! immovable bodies and its share of the energy step.

use super::*;

/// The schedule of the parallel sweeps of this process: a barrier after
/// each phase (true) or the pipeline (false, the default); see
/// [`set_two_barriers_per_sweep`].
pub(super) static TWO_BARRIERS: AtomicBool = AtomicBool::new(false);

/// Makes the parallel sweeps of this process meet at a barrier after each
/// phase (true), as before session 15, instead of waiting for their
/// neighbours alone (`Pipeline`): for benchmarks that compare both in
/// one run (`probe_nlgs`). Results are the same bits either way.
pub fn set_two_barriers_per_sweep(on: bool) {
    TWO_BARRIERS.store(on, Ordering::Relaxed);
}

/// Gives each pair of bands of the parallel sweep its own copy of the
/// immovable bodies (slots `first_immovable..` of `bodies`, the wall
/// sentinel included): the rows of pair `t >= 1` (bands `2t` and `2t + 1`,
/// swept by thread `t`, or by a thread that sweeps several pairs under a
/// cap) are renamed to copy `t`, appended after the originals; pair 0 and
/// the seam keep the originals. No two threads then write one slot, so the
/// sweeps need no guard and pair every row alike (a guard skipping the
/// writes cost 9-10 % of a sweep, and rows with a fixed body or a wall
/// could not be paired).
///
/// Writing an immovable body (1/m = 0) adds +-0 to its velocity, which
/// changes no bit once no component is -0 (made +0 here first): the copies
/// stay equal to the originals, and the solve is bit for bit the one with
/// shared immovable bodies.
pub fn private_immovables(
    rows: &mut [SolverContact],
    bodies: &mut Vec<SolverBody>,
    band_ends: &[usize],
    first_immovable: usize,
) {
    let n_bands = band_ends.len();
    assert!(n_bands.is_multiple_of(2) && first_immovable <= bodies.len());
    let originals = first_immovable..bodies.len();
    for b in &mut bodies[originals.clone()] {
        assert!(b.inv_mass == 0.0, "a movable body among the immovable ones");
        // -0 + 0 = +0; any other value is unchanged.
        (b.vx, b.vy, b.rim) = (b.vx + 0.0, b.vy + 0.0, b.rim + 0.0);
    }
    let mut lo = band_ends.get(1).copied().unwrap_or(0);
    for t in 1..n_bands / 2 {
        let hi = band_ends[2 * t + 1];
        bodies.resize(bodies.len() + PADDING_SLOTS, SolverBody::default());
        let offset = (bodies.len() - first_immovable) as u32;
        bodies.extend_from_within(originals.clone());
        for c in &mut rows[lo..hi] {
            for slot in [&mut c.bi, &mut c.bj] {
                if *slot as usize >= first_immovable {
                    *slot += offset;
                }
            }
        }
        lo = hi;
    }
}

/// The parallel sweep's arithmetic on one thread (the banded order at
/// `threads = 1`): the bands in phase order (even, odd, then the seam), the
/// check passes' sums per band added in band order, as every thread of
/// [`solve_parallel`] adds them. The same bits as the parallel solve on the
/// same bands (tested).
#[allow(clippy::too_many_arguments)]
pub(super) fn solve_bands_in_turn(
    rows: RowsView,
    pairs: &[bool],
    walks: &Walks,
    bodies: &mut [SolverBody],
    layout: BandLayout,
    s: &SolveSettings,
    anderson: &mut Anderson,
    energy: &mut EnergyStep,
) -> SolveStats {
    let band_ends = layout.ends;
    let n_bands = band_ends.len();
    assert!(n_bands >= 2 && band_ends[n_bands - 1] <= rows.len);
    let view = BodyView {
        ptr: bodies.as_mut_ptr(),
    };
    let (n_bodies, owned) = (bodies.len(), layout.pair_slots);
    let step = (s.energy_interval > 0)
        .then(|| BandedStep::new(energy, rows, view, n_bodies, band_ends, owned));
    let everything = Share {
        pairs: 0..owned.len(),
        seam: true,
    };
    let mut partial = vec![CheckAcc::default(); n_bands + 1];
    let mut stats = SolveStats::default();
    let mut iter = 0u32;
    let mut schedule = Schedule::new(s.energy_interval, s.max_iterations);
    while iter < s.max_iterations {
        iter += 1;
        if let Some(slot) = schedule.as_ref().and_then(|p| p.keeps_before(iter)) {
            let step = step.as_ref().unwrap();
            // SAFETY: between two sweeps, on this thread only.
            unsafe { step.keep(slot, &everything) };
        }
        let (backward, check) = pass_kind(iter, s);
        let phases = (0..n_bands).step_by(2).chain((1..n_bands).step_by(2));
        for b in phases.chain(std::iter::once(n_bands)) {
            let range = band_rows(band_ends, rows.len, b);
            let walk = walks.walk(pairs, b, range);
            let acc = sweep_rows(rows, walk, view, s, range, check, backward);
            if check {
                partial[b] = acc;
            }
        }
        if check {
            let total = CheckAcc::total(partial.iter().copied());
            if decide(&total, rows.len, s, &mut stats) {
                break;
            }
            if let Some(p) = schedule.as_mut() {
                p.observe(stats.residual);
            }
        }
        if schedule.is_some_and(|p| p.steps_after(iter)) {
            let step = step.as_ref().unwrap();
            // SAFETY: between two sweeps, on this thread only.
            unsafe {
                step.sum(&everything, s);
                if let Some(c) = step.coefficients() {
                    step.update(c, &everything);
                }
            }
        }
        if s.mixes_after(iter) {
            // SAFETY: between two sweeps, on this thread only.
            let (rn, rt) = unsafe { rows.impulses_mut() };
            // Range by range, as the parallel solve sums them (the same bits).
            let ranges = (0..=n_bands).map(|b| band_rows(band_ends, rows.len, b));
            anderson.mix(rn, rt, bodies, ranges);
        }
    }
    stats.iterations = iter;
    stats
}

/// The energy step on the bands' partition: each band's rows (the seam
/// last) and each pair's body slots are kept, summed and moved apart, by
/// the thread that sweeps them or by one thread in turn, and the sums are
/// added in one order (the slots of the bands, then those of the copies
/// of the immovable bodies, then the rows band by band): the same bits
/// whichever threads execute a solve.
pub(super) struct BandedStep<'a> {
    pub(super) pass: StepPass,
    pub(super) rows: RowsView,
    pub(super) view: BodyView,
    pub(super) n_bodies: usize,
    pub(super) band_ends: &'a [usize],
    pub(super) owned: &'a [[(u32, u32); 2]],
    /// Sums of pair `p`'s slots of kind `kind` at `kind * k + p`.
    pub(super) body_sums: Vec<Mutex<StepSums>>,
    /// Sums of band `b`'s rows at `b`, the seam's last.
    pub(super) row_sums: Vec<Mutex<StepSums>>,
}

impl<'a> BandedStep<'a> {
    pub(super) fn new(
        energy: &mut EnergyStep,
        rows: RowsView,
        view: BodyView,
        n_bodies: usize,
        band_ends: &'a [usize],
        owned: &'a [[(u32, u32); 2]],
    ) -> Self {
        assert_eq!(owned.len() * 2, band_ends.len());
        for kind in 0..2 {
            assert!(owned.windows(2).all(|w| w[0][kind].1 == w[1][kind].0));
        }
        let k = owned.len();
        assert!(owned[0][0].0 == 0 && owned[k - 1][0].1 == owned[0][1].0);
        assert_eq!(owned[k - 1][1].1 as usize, n_bodies);
        let sums = |m: usize| (0..m).map(|_| Mutex::new(StepSums::default())).collect();
        BandedStep {
            pass: energy.pass(rows.len, n_bodies),
            rows,
            view,
            n_bodies,
            band_ends,
            owned,
            body_sums: sums(2 * k),
            row_sums: sums(band_ends.len() + 1),
        }
    }

    /// Band `b`'s rows (the seam's at the band count) of `share`, with `b`.
    pub(super) fn bands<'s>(
        &'s self,
        share: &'s Share,
    ) -> impl Iterator<Item = (usize, (usize, usize))> + 's {
        let seam = share.seam.then_some(self.band_ends.len());
        (2 * share.pairs.start..2 * share.pairs.end)
            .chain(seam)
            .map(|b| (b, band_rows(self.band_ends, self.rows.len, b)))
    }

    /// The body slot ranges of `share`'s pairs, each with its place in
    /// `body_sums` (pair `p`'s range of kind `kind` at `kind * k + p`).
    pub(super) fn slot_ranges<'s>(
        &'s self,
        share: &'s Share,
    ) -> impl Iterator<Item = (usize, (usize, usize))> + 's {
        let k = self.owned.len();
        share.pairs.clone().flat_map(move |p| {
            (0..2).map(move |kind| {
                let (lo, hi) = self.owned[p][kind];
                (kind * k + p, (lo as usize, hi as usize))
            })
        })
    }

    /// Body slots `lo..hi`.
    ///
    /// SAFETY: no other thread touches them while the slice lives.
    #[allow(clippy::mut_from_ref)]
    pub(super) unsafe fn slots_mut<'s>(&self, (lo, hi): (usize, usize)) -> &'s mut [SolverBody] {
        unsafe { std::slice::from_raw_parts_mut(self.view.at(lo as u32), hi - lo) }
    }

    /// Keeps `share`'s rows and slots in `slot`.
    ///
    /// SAFETY: between sweeps; no other thread touches these rows and
    /// slots meanwhile.
    pub(super) unsafe fn keep(&self, slot: Slot, share: &Share) {
        for (_, (lo, hi)) in self.bands(share) {
            let (rn, rt) = unsafe { self.rows.range(lo, hi).impulses_mut() };
            unsafe { self.pass.keep_rows(slot, rn, rt, lo) };
        }
        for (_, range) in self.slot_ranges(share) {
            unsafe { self.pass.keep_bodies(slot, self.slots_mut(range), range.0) };
        }
    }

    /// Sums `share`'s rows and slots.
    ///
    /// SAFETY: after a sweep, with no thread writing any row or body.
    pub(super) unsafe fn sum(&self, share: &Share, s: &SolveSettings) {
        for (at, range) in self.slot_ranges(share) {
            let mut sums = StepSums::default();
            unsafe {
                self.pass
                    .body_sums(self.slots_mut(range), range.0, &mut sums)
            };
            *self.body_sums[at].lock().unwrap() = sums;
        }
        let all = unsafe { std::slice::from_raw_parts(self.view.ptr, self.n_bodies) };
        for (b, (lo, hi)) in self.bands(share) {
            let (rows, rn, rt) = unsafe { self.rows.range(lo, hi).step_rows() };
            let mut sums = StepSums::default();
            unsafe {
                self.pass
                    .row_sums(&rows, rn, rt, lo, all, s.friction, s.cone, &mut sums)
            };
            *self.row_sums[b].lock().unwrap() = sums;
        }
    }

    /// The step from every range's sums, in the one order.
    pub(super) fn coefficients(&self) -> Option<[f64; 2]> {
        let parts = self.body_sums.iter().chain(&self.row_sums);
        StepSums::total(parts.map(|x| *x.lock().unwrap())).coefficients()
    }

    /// Moves `share`'s rows and slots by the step `c`.
    ///
    /// SAFETY: as for [`BandedStep::keep`].
    pub(super) unsafe fn update(&self, c: [f64; 2], share: &Share) {
        for (_, (lo, hi)) in self.bands(share) {
            let (rn, rt) = unsafe { self.rows.range(lo, hi).impulses_mut() };
            unsafe { self.pass.update_rows(c, rn, rt, lo) };
        }
        for (_, range) in self.slot_ranges(share) {
            unsafe { self.pass.update_bodies(c, self.slots_mut(range), range.0) };
        }
    }
}

/// What one thread of a banded solve keeps, sums and moves in an energy
/// step: the rows of its pairs of bands (and the seam's, for thread 0)
/// and the body slots of those pairs.
pub(super) struct Share {
    pub(super) pairs: std::ops::Range<usize>,
    pub(super) seam: bool,
}

/// Rows `lo..hi` of band `b`, or of the seam when `b` is the band count.
pub(super) fn band_rows(band_ends: &[usize], n_rows: usize, b: usize) -> (usize, usize) {
    let lo = if b == 0 { 0 } else { band_ends[b - 1] };
    let hi = if b == band_ends.len() {
        n_rows
    } else {
        band_ends[b]
    };
    (lo, hi)
}

/// One sweep of rows `lo..hi` (a band or the seam); its convergence sums on
/// a check pass (zeros otherwise).
#[allow(clippy::too_many_arguments)]
pub(super) fn sweep_rows(
    rows: RowsView,
    walk: Walk,
    view: BodyView,
    s: &SolveSettings,
    (lo, hi): (usize, usize),
    check: bool,
    backward: bool,
) -> CheckAcc {
    let mine = rows.range(lo, hi);
    if check {
        sweep_view::<true>(mine, walk, view, s, backward)
    } else {
        sweep_view::<false>(mine, walk, view, s, backward)
    }
}

/// The bands of the parallel sweep (see [`Nlgs::band_ends`] and
/// [`Nlgs::shared_slots`]).
#[derive(Clone, Copy)]
pub(super) struct BandLayout<'a> {
    pub(super) ends: &'a [usize],
    pub(super) shared_slots: &'a [(u32, u32)],
    pub(super) pair_slots: &'a [[(u32, u32); 2]],
}

/// Asks for the cache line of `p` with the intent to write it (a hint: no
/// effect on any result).
#[inline(always)]
pub(super) fn prefetch_for_write(p: *const SolverBody) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch reads nothing and faults on no address.
    unsafe {
        std::arch::asm!("prefetchw [{0}]", in(reg) p, options(nostack, preserves_flags, readonly));
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = p;
}

/// The parallel NLGS on `2k` bands of bodies (by x), `k` pairs of bands:
/// band `b`'s rows touch bands `b` and `b + 1` only, so the even bands are
/// swept at once, a barrier, then the odd ones, a barrier: no two threads
/// touch one body at once, and no thread waits for a serial seam. Rows
/// spanning more than two bands (none unless the bands are narrower than a
/// grain) form a seam swept by thread 0 alone, between a third barrier and
/// the next sweep. With `k` threads, thread `t` sweeps pair `t` (bands
/// `2t`, `2t + 1`); with fewer (`GRANSTEP_MAX_THREADS`), each sweeps a run
/// of consecutive pairs, one band after the other.
///
/// On check passes the partial sums are stored per band, and after the
/// sweep every thread sums them in band order and decides alike: the
/// arithmetic depends only on the partition (the `threads` parameter),
/// never on the schedule nor on how many threads execute it. Partial sums
/// are kept per sweep parity, so a fast thread never overwrites a sum a
/// slow one is still reading.
///
/// The calling thread is thread 0 and the pool's threads the others (a
/// rayon `in_place_scope`: with `pool.scope` the caller slept and a third,
/// idle thread woke with every solve, and on 2 cores it took a band
/// thread's core for a millisecond at a time).
#[allow(clippy::too_many_arguments)]
pub(super) fn solve_parallel(
    rows: RowsView,
    pairs: &[bool],
    walks: &Walks,
    bodies: &mut [SolverBody],
    layout: BandLayout,
    s: &SolveSettings,
    anderson: &mut Anderson,
    energy: &mut EnergyStep,
    pool: &rayon::ThreadPool,
) -> SolveStats {
    let band_ends = layout.ends;
    let n_bands = band_ends.len();
    assert_eq!(layout.shared_slots.len(), n_bands);
    assert!(layout
        .shared_slots
        .iter()
        .all(|&(lo, hi)| lo <= hi && hi as usize <= bodies.len()));
    assert!(n_bands >= 2 && n_bands.is_multiple_of(2));
    assert!(band_ends.windows(2).all(|w| w[0] <= w[1]) && band_ends[n_bands - 1] <= rows.len);
    let k = n_bands / 2;
    let owned = layout.pair_slots;
    assert_eq!(owned.len(), k);
    for kind in 0..2 {
        assert!(owned.windows(2).all(|w| w[0][kind].1 == w[1][kind].0));
    }
    assert!(owned[0][0].0 == 0 && owned[k - 1][0].1 == owned[0][1].0);
    assert_eq!(owned[k - 1][1].1 as usize, bodies.len());
    let threads = pool.current_num_threads() + 1;
    assert!(threads <= k, "{threads} threads for {k} pairs of bands");
    // Thread t sweeps the pairs first_pair(t)..first_pair(t + 1).
    let first_pair = |t: usize| t * k / threads;
    let n_rows = rows.len;
    let band = |b: usize| band_rows(band_ends, n_rows, b);
    let seam = band(n_bands);
    let has_seam = seam.1 > seam.0;
    let view = BodyView {
        ptr: bodies.as_mut_ptr(),
    };
    // The mixing: the state is thread 0's alone (a lock never contended);
    // the pass and step it shares, the sums of each band (the seam last).
    let anderson = Mutex::new(anderson);
    let n_bodies = bodies.len();
    // The energy step: each thread keeps, sums and moves its bands and slots.
    let energy = (s.energy_interval > 0)
        .then(|| BandedStep::new(energy, rows, view, n_bodies, band_ends, owned));
    let mix_pass: Mutex<Option<MixPass>> = Mutex::new(None);
    let mix_step = Mutex::new(MixStep::Stand);
    let band_dots: Vec<Mutex<Dots>> = (0..=n_bands).map(|_| Mutex::new(Dots::default())).collect();
    let barrier = SpinBarrier::new(threads);
    let pipeline = Pipeline::new(threads);
    // Read once: every thread of the solve must meet at the same barriers.
    let two_barriers = TWO_BARRIERS.load(Ordering::Relaxed);
    // [parity][band], the seam last.
    let slots = n_bands + 1;
    let partial: Vec<Mutex<CheckAcc>> = (0..2 * slots)
        .map(|_| Mutex::new(CheckAcc::default()))
        .collect();
    let result = Mutex::new(SolveStats::default());
    // Bands and the seam are disjoint row ranges, each swept by one thread
    // between two barriers.
    let sweep_rows = |b: usize, check, backward| {
        let range = band(b);
        sweep_rows(
            rows,
            walks.walk(pairs, b, range),
            view,
            s,
            range,
            check,
            backward,
        )
    };
    // Thread 0 begins a mixing before the last barrier of the sweep it
    // follows: `begin` touches the mixing's own state only, and a solve
    // that stops at that sweep starts afresh at the next solve anyway.
    let begin_mixing = |t: usize, iter: u32| {
        if t == 0 && s.mixes_after(iter) {
            *mix_pass.lock().unwrap() = anderson.lock().unwrap().begin();
        }
    };
    let worker = |t: usize| {
        let _poison = PoisonOnPanic(&barrier);
        let _poison_pipeline = PoisonPipelineOnPanic(&pipeline);
        let mut stats = SolveStats::default();
        let mut iter = 0u32;
        // Every thread its own schedule, fed the same totals: all decide alike.
        let mut schedule = Schedule::new(s.energy_interval, s.max_iterations);
        let mine = Share {
            pairs: first_pair(t)..first_pair(t + 1),
            seam: t == 0,
        };
        while iter < s.max_iterations {
            iter += 1;
            // The previous thread's odd bands of the last sweep reach this
            // thread's first band (and its slots, which a keep reads).
            if t > 0 && !pipeline.wait(t - 1, ODD, iter - 1) {
                return; // another thread panicked
            }
            if let Some(slot) = schedule.as_ref().and_then(|p| p.keeps_before(iter)) {
                // SAFETY: each thread keeps its own bands (thread 0 the
                // seam too) and slots, and goes on without a barrier: its
                // even bands touch those alone, as after a mixing, and the
                // previous thread's odd bands are done (above).
                unsafe { energy.as_ref().unwrap().keep(slot, &mine) };
            }
            let (backward, check) = pass_kind(iter, s);
            let parity = (iter % 2) as usize * slots;
            // All threads meet after this sweep when they must read each
            // other's sums or rows (a check, a step, a mixing, the seam);
            // otherwise each goes on as its neighbours allow.
            let meet = two_barriers
                || check
                || has_seam
                || schedule.is_some_and(|p| p.steps_after(iter))
                || s.mixes_after(iter);
            for phase in [EVEN, ODD] {
                // This thread's odd bands reach the next thread's first band.
                if phase == ODD && two_barriers {
                    if !barrier.wait() {
                        return;
                    }
                } else if phase == ODD && t + 1 < threads && !pipeline.wait(t + 1, EVEN, iter) {
                    return;
                }
                for pair in first_pair(t)..first_pair(t + 1) {
                    let b = 2 * pair + phase;
                    let (lo, hi) = layout.shared_slots[b];
                    // The shared bodies were written by another thread in
                    // its last bands: fetched for writing all at once, their
                    // misses overlap, instead of stalling the updates one by
                    // one.
                    for slot in lo..hi {
                        prefetch_for_write(view.at(slot));
                    }
                    let acc = sweep_rows(b, check, backward);
                    if check {
                        *partial[parity + b].lock().unwrap() = acc;
                    }
                }
                pipeline.advance(t, phase, iter);
            }
            if meet {
                if !has_seam {
                    begin_mixing(t, iter);
                }
                if !barrier.wait() {
                    return; // another thread panicked
                }
            }
            if has_seam {
                if t == 0 {
                    let acc = sweep_rows(n_bands, check, backward);
                    if check {
                        *partial[parity + n_bands].lock().unwrap() = acc;
                    }
                }
                begin_mixing(t, iter);
                if !barrier.wait() {
                    return;
                }
            }
            if check {
                let parts = partial[parity..parity + slots].iter();
                let total = CheckAcc::total(parts.map(|p| *p.lock().unwrap()));
                if decide(&total, n_rows, s, &mut stats) {
                    break;
                }
                if let Some(p) = schedule.as_mut() {
                    p.observe(stats.residual);
                }
                // Every thread has read the sums before any writes the next
                // check's: between two meetings a thread may run sweeps
                // ahead of a far one (a neighbour at most one).
                if !barrier.wait() {
                    return;
                }
            }
            if schedule.is_some_and(|p| p.steps_after(iter)) {
                let step = energy.as_ref().unwrap();
                // SAFETY: after the sweep's last barrier no thread writes
                // until the next one; then each moves its own bands and
                // slots, and goes on as after a mixing.
                unsafe { step.sum(&mine, s) };
                if !barrier.wait() {
                    return;
                }
                if let Some(c) = step.coefficients() {
                    unsafe { step.update(c, &mine) };
                }
            }
            if s.mixes_after(iter) {
                // Every thread decided alike. Thread 0 began the mixing
                // (before the sweep's last barrier); each thread records
                // its bands (thread 0 the seam too), thread 0 concludes
                // from the sums in band order, and each combines its bands
                // and its share of the bodies: the bits of the mixing in
                // turn, whatever threads execute it.
                let Some(pass) = *mix_pass.lock().unwrap() else {
                    continue; // mixing gave up in this solve
                };
                let my_bands = 2 * first_pair(t)..2 * first_pair(t + 1);
                let seam_too = (t == 0).then_some(n_bands);
                for b in my_bands.clone().chain(seam_too) {
                    // SAFETY: band b's rows are this thread's alone here.
                    let dots = unsafe { pass.record(rows.rn_ptr(), rows.rt_ptr(), band(b)) };
                    *band_dots[b].lock().unwrap() = dots;
                }
                if !barrier.wait() {
                    return;
                }
                if t == 0 {
                    let dots = total_dots(band_dots.iter().map(|d| *d.lock().unwrap()));
                    *mix_step.lock().unwrap() = anderson.lock().unwrap().conclude(&pass, dots);
                }
                if !barrier.wait() {
                    return;
                }
                let step = *mix_step.lock().unwrap();
                for b in my_bands.chain(seam_too) {
                    // SAFETY: as for the recording.
                    unsafe { pass.combine_rows(&step, rows.rn_ptr(), rows.rt_ptr(), band(b)) };
                }
                // Each thread combines the slots of its own pairs of bands
                // and of their copies of the immovable bodies, and goes on
                // to the next sweep without a barrier: its first phase
                // (the even bands) touches those slots only, and the odd
                // bands and the seam, which reach other threads' slots,
                // come after the phase's barrier.
                let (first, last) = (first_pair(t), first_pair(t + 1) - 1);
                for (from, to) in owned[first].iter().zip(&owned[last]) {
                    let slots = (from.0 as usize, to.1 as usize);
                    // SAFETY: the threads' slot ranges are disjoint.
                    unsafe { pass.combine_bodies(&step, view.ptr, slots) };
                }
            }
        }
        stats.iterations = iter;
        if t == 0 {
            *result.lock().unwrap() = stats;
        }
    };
    // The pool's threads were kept awake by the last stage's fork, and
    // thread 0 waits for them to return before the scope's latch would put
    // it to sleep (crate::fork::WarmFork).
    let fork = crate::fork::WarmFork::begin();
    pool.in_place_scope(|scope| {
        for t in 1..threads {
            let (worker, done) = (&worker, fork.part());
            scope.spawn(move |_| {
                let _done = done;
                worker(t)
            });
        }
        worker(0);
        fork.await_parts();
    });
    fork.end(pool);
    result.into_inner().unwrap()
}
