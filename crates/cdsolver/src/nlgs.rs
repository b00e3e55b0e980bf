//! The nonlinear Gauss-Seidel (NLGS) solver of contact dynamics.
//!
//! Each sweep visits every contact, computes its local relative velocity
//! from the current body velocities, solves its 2x2 problem exactly (the
//! local Delassus block of two disks is diagonal) and pushes the change of
//! impulse to both bodies at once. Every `check_interval` sweeps, the sweep
//! (and after the first) is a check pass measuring the convergence in the manner of LMGC90's
//! 'QM/16' test: the quadratic mean of the local-velocity changes W dR over
//! the quadratic mean of the velocities W R the impulses produce must fall
//! below the tolerance, and the largest single change below 16.666 times it.
//!
//! The solver owns its rows, laid out contiguously in sweep order, one
//! array per field ([`RowArrays`]) so that two consecutive rows load as one
//! register each, and the hot loop streams memory; body velocities are packed per body with a
//! zero-velocity sentinel body for walls, so the loop has no branch.

use std::sync::atomic::{AtomicBool, AtomicU32, AtomicUsize, Ordering};
use std::sync::{Condvar, Mutex};

use rand::Rng;
use rand_pcg::Pcg64;

use crate::anderson::{total_dots, Anderson, Dots, MixPass, MixStep};
use crate::energy::{EnergyStep, Schedule, Slot, StepPass, StepRows, StepSums};
use crate::fork;
use crate::lanes::{F64x2, Lanes};
use crate::laws::{friction_bound, max, min, solve_local};
use crate::params::{FrictionCone, SweepOrder};

/// One contact as the solver sees it, in sweep order: one cache line.
///
/// For disks the local Delassus block is diagonal with W_tt = 3 W_nn
/// (I = m r^2 / 2 gives r^2 / I = 2 / m), so one inverse is stored.
#[derive(Debug, Clone, Copy, Default)]
#[repr(C, align(64))]
pub struct SolverContact {
    pub bi: u32,
    pub bj: u32,
    pub nx: f64,
    pub ny: f64,
    /// 1 / W_nn, with W_nn = 1/m_i + 1/m_j.
    pub inv_w_nn: f64,
    /// u~_n = u_n + shift_n (gap correction or Newton restitution), m/s.
    pub shift_n: f64,
    /// h F_c, N s (0 when not cohesive).
    pub cohesion_impulse: f64,
    /// Shifted normal impulse R~_n = R_n + h F_c, N s.
    pub rn_shifted: f64,
    /// Tangential impulse R_t, N s.
    pub rt: f64,
}

/// A body as the solver sees it, on half a cache line: its velocity and
/// its inverse mass. Walls are a sentinel body with zeros.
///
/// The spin is kept as the rim velocity w = omega r: for a disk
/// (I = m r^2 / 2) a tangential impulse P changes it by -2 P / m, so the
/// loop needs neither the radius nor the inertia.
#[derive(Debug, Clone, Copy, Default)]
#[repr(C, align(32))]
pub struct SolverBody {
    pub vx: f64,
    pub vy: f64,
    /// omega r, m/s.
    pub rim: f64,
    /// 1/m (0 for fixed bodies and walls).
    pub inv_mass: f64,
}

/// The rows as the sweeps read them: one array per field, in sweep order,
/// so that a field of two consecutive rows is one 16-byte load. Filled from
/// [`Nlgs::rows`] at the start of a solve; the impulses go back at its end.
#[derive(Default)]
pub struct RowArrays {
    bi: Vec<u32>,
    bj: Vec<u32>,
    nx: Vec<f64>,
    ny: Vec<f64>,
    inv_nn: Vec<f64>,
    shift_n: Vec<f64>,
    cohesion: Vec<f64>,
    rn: Vec<f64>,
    rt: Vec<f64>,
}

impl RowArrays {
    /// Loads `rows`, in parts on the pool's threads (see [`crate::fork`]),
    /// and checks that each names two different bodies below `n_bodies`.
    fn load(&mut self, rows: &[SolverContact], n_bodies: usize, pool: Option<&rayon::ThreadPool>) {
        let n = rows.len();
        macro_rules! resize {
            ($($field:ident),*) => { $(self.$field.resize(n, Default::default());)* };
        }
        // Every element is overwritten below: resizing only fills what grows.
        resize!(bi, bj, nx, ny, inv_nn, shift_n, cohesion, rn, rt);
        let per = fork::part_len(pool, n);
        let a = self;
        let parts = rows
            .chunks(per)
            .zip(a.bi.chunks_mut(per).zip(a.bj.chunks_mut(per)))
            .zip(a.nx.chunks_mut(per).zip(a.ny.chunks_mut(per)))
            .zip(a.inv_nn.chunks_mut(per).zip(a.shift_n.chunks_mut(per)))
            .zip(a.cohesion.chunks_mut(per))
            .zip(a.rn.chunks_mut(per).zip(a.rt.chunks_mut(per)));
        let in_range = AtomicBool::new(true);
        fork::for_each_part(pool, parts, |_, part| {
            let (((((rows, (bi, bj)), (nx, ny)), (inv_nn, shift_n)), cohesion), (rn, rt)) = part;
            // One pass over the rows (nine would read them nine times).
            let (mut named, mut twice) = (0u32, false);
            for (k, c) in rows.iter().enumerate() {
                bi[k] = c.bi;
                bj[k] = c.bj;
                nx[k] = c.nx;
                ny[k] = c.ny;
                inv_nn[k] = c.inv_w_nn;
                shift_n[k] = c.shift_n;
                cohesion[k] = c.cohesion_impulse;
                rn[k] = c.rn_shifted;
                rt[k] = c.rt;
                named = named.max(c.bi.max(c.bj));
                twice |= c.bi == c.bj;
            }
            if named as usize >= n_bodies || twice {
                in_range.store(false, Ordering::Relaxed);
            }
        });
        assert!(
            in_range.into_inner(),
            "a row names a body beyond the {n_bodies} slots, or one body twice"
        );
    }

    /// The impulses back into `rows`, in parts like [`RowArrays::load`].
    fn store_impulses(&self, rows: &mut [SolverContact], pool: Option<&rayon::ThreadPool>) {
        let per = fork::part_len(pool, rows.len());
        let parts = rows
            .chunks_mut(per)
            .zip(self.rn.chunks(per).zip(self.rt.chunks(per)));
        fork::for_each_part(pool, parts, |_, (rows, (rn, rt))| {
            for ((c, &rn), &rt) in rows.iter_mut().zip(rn).zip(rt) {
                c.rn_shifted = rn;
                c.rt = rt;
            }
        });
    }

    fn view(&mut self) -> RowsView {
        let len = self.rn.len();
        assert!([
            self.bi.len(),
            self.bj.len(),
            self.nx.len(),
            self.ny.len(),
            self.inv_nn.len(),
            self.shift_n.len(),
            self.cohesion.len(),
            self.rt.len()
        ]
        .iter()
        .all(|&l| l == len));
        RowsView {
            bi: self.bi.as_ptr(),
            bj: self.bj.as_ptr(),
            nx: self.nx.as_ptr(),
            ny: self.ny.as_ptr(),
            inv_nn: self.inv_nn.as_ptr(),
            shift_n: self.shift_n.as_ptr(),
            cohesion: self.cohesion.as_ptr(),
            rn: self.rn.as_mut_ptr(),
            rt: self.rt.as_mut_ptr(),
            len,
        }
    }
}

/// Raw access to a range of the row arrays during a sweep. SAFETY
/// contract: made by [`RowArrays::view`] (every array `len` long) or
/// [`RowsView::range`] of one; the sweeps read index `k < len` only, and
/// only one thread writes a range's impulses at a time (see [`BodyView`]).
#[derive(Clone, Copy)]
struct RowsView {
    bi: *const u32,
    bj: *const u32,
    nx: *const f64,
    ny: *const f64,
    inv_nn: *const f64,
    shift_n: *const f64,
    cohesion: *const f64,
    rn: *mut f64,
    rt: *mut f64,
    len: usize,
}

unsafe impl Send for RowsView {}
unsafe impl Sync for RowsView {}

impl RowsView {
    /// The rows as the energy step reads them, and their impulses.
    ///
    /// SAFETY: between sweeps only, with no other thread touching these
    /// rows, and the slices dropped before the next sweep.
    unsafe fn step_rows<'a>(self) -> (StepRows<'a>, &'a mut [f64], &'a mut [f64]) {
        let n = self.len;
        let whole = |p: *const f64| unsafe { std::slice::from_raw_parts(p, n) };
        let rows = StepRows {
            bi: unsafe { std::slice::from_raw_parts(self.bi, n) },
            bj: unsafe { std::slice::from_raw_parts(self.bj, n) },
            nx: whole(self.nx),
            ny: whole(self.ny),
            shift_n: whole(self.shift_n),
            cohesion: whole(self.cohesion),
        };
        let (rn, rt) = unsafe { self.impulses_mut() };
        (rows, rn, rt)
    }

    /// The energy step on every row and body (see [`crate::energy`]).
    ///
    /// SAFETY: between sweeps only, with no other thread sweeping or
    /// touching the bodies.
    unsafe fn energy_step(
        self,
        energy: &mut EnergyStep,
        bodies: &mut [SolverBody],
        s: &SolveSettings,
    ) {
        let (rows, rn, rt) = unsafe { self.step_rows() };
        energy.step(&rows, rn, rt, bodies, s.friction, s.cone);
    }

    /// Keeps the state before a sweep for the energy step.
    ///
    /// SAFETY: as for [`RowsView::energy_step`].
    unsafe fn keep_for_energy(self, energy: &mut EnergyStep, slot: Slot, bodies: &[SolverBody]) {
        let (rn, rt) = unsafe { self.impulses_mut() };
        energy.keep(slot, rn, rt, bodies);
    }

    /// The impulses R~_n and R_t of every row, for the mixing.
    ///
    /// SAFETY: between sweeps only, with no other thread sweeping, and the
    /// slices dropped before the next sweep.
    unsafe fn impulses_mut<'a>(self) -> (&'a mut [f64], &'a mut [f64]) {
        unsafe {
            (
                std::slice::from_raw_parts_mut(self.rn, self.len),
                std::slice::from_raw_parts_mut(self.rt, self.len),
            )
        }
    }

    /// The impulse arrays, for the mixing's ranges (a method, so that a
    /// closure captures the whole view, which is Sync, not the pointer).
    fn rn_ptr(self) -> *mut f64 {
        self.rn
    }

    fn rt_ptr(self) -> *mut f64 {
        self.rt
    }

    /// Rows `lo..hi` of this view.
    fn range(self, lo: usize, hi: usize) -> RowsView {
        assert!(lo <= hi && hi <= self.len);
        unsafe {
            RowsView {
                bi: self.bi.add(lo),
                bj: self.bj.add(lo),
                nx: self.nx.add(lo),
                ny: self.ny.add(lo),
                inv_nn: self.inv_nn.add(lo),
                shift_n: self.shift_n.add(lo),
                cohesion: self.cohesion.add(lo),
                rn: self.rn.add(lo),
                rt: self.rt.add(lo),
                len: hi - lo,
            }
        }
    }
}

/// How a solve ended.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SolveStats {
    /// Sweeps done.
    pub iterations: u32,
    /// Quadratic-mean residual at the last check (0 without contacts).
    pub residual: f64,
    /// Largest single change at the last check, relative.
    pub max_change: f64,
    /// Whether the tolerance was met before the cap.
    pub converged: bool,
}

/// Settings of one solve.
#[derive(Debug, Clone, Copy)]
pub struct SolveSettings {
    pub friction: f64,
    pub cone: FrictionCone,
    pub tolerance: f64,
    pub check_interval: u32,
    pub max_iterations: u32,
    pub relaxation: f64,
    pub order: SweepOrder,
    /// Anderson mixing: sweeps mixed (0: plain NLGS) and sweeps between two mixings.
    pub anderson_depth: u32,
    pub anderson_interval: u32,
    /// The energy step every so many sweeps (0: off; see [`crate::energy`]).
    pub energy_interval: u32,
}

impl SolveSettings {
    /// Whether the impulses are mixed after sweep `iter` (never after the
    /// last sweep a solve may do: a solve ends on a sweep).
    #[inline]
    fn mixes_after(&self, iter: u32) -> bool {
        self.anderson_depth > 0
            && iter.is_multiple_of(self.anderson_interval)
            && iter < self.max_iterations
    }
}

/// Number of blocks interleaved by the `Interleaved` order: consecutive
/// updates are a sixteenth of the contact list apart.
const INTERLEAVE_BLOCKS: usize = 16;

/// Pushes `item(0..n)` to `out` in the interleaved order: `INTERLEAVE_BLOCKS`
/// blocks of consecutive items, one item of each block in turn.
pub fn interleave(n: usize, item: impl Fn(usize) -> u32, out: &mut Vec<u32>) {
    let blocks = INTERLEAVE_BLOCKS.min(n.max(1));
    let block_len = n.div_ceil(blocks);
    for k in 0..block_len {
        for b in 0..blocks {
            let idx = b * block_len + k;
            if idx < n {
                out.push(item(idx));
            }
        }
    }
}

/// A slot of the solver bodies that holds no world body (a zero body that
/// keeps two bands' bodies off each other's cache lines).
pub const PADDING: u32 = u32::MAX;

/// Padding slots between two threads' bodies: four 32-byte slots, a pair
/// of cache lines, which is what adjacent-line prefetch shares.
pub const PADDING_SLOTS: usize = 4;

/// The solver's scratch: rows in sweep order and their key-order index.
#[derive(Default)]
pub struct Nlgs {
    /// Rows in sweep order.
    pub rows: Vec<SolverContact>,
    /// Bodies in slot order, with the wall sentinel last.
    pub bodies: Vec<SolverBody>,
    /// `body_of_slot[s]` is the world body in slot `s` ([`PADDING`] for a
    /// padding slot); the rows name slots.
    pub body_of_slot: Vec<u32>,
    /// The slot of each world body.
    pub slot_of_body: Vec<u32>,
    /// `order[k]` is the key-order index of row `k`.
    pub order: Vec<u32>,
    /// With `k` threads, `2k` bands: rows `band_ends[b-1]..band_ends[b]`
    /// are band `b`'s (contacts within band `b` or between `b` and `b + 1`);
    /// the rows after the last end are the seam (bands further apart).
    pub band_ends: Vec<usize>,
    /// The first slot of the immovable bodies (then the wall sentinel) in
    /// the parallel layout; see [`private_immovables`].
    pub first_immovable: usize,
    /// `shared_slots[b]`: the slots of the bodies band `b` shares with
    /// another thread, contiguous (empty for bands 0 and `2k - 1`).
    pub shared_slots: Vec<(u32, u32)>,
    /// `pair_slots[p]`: the body slots of pair `p` of bands (bands `2p`
    /// and `2p + 1` with the padding after them) and of its copy of the
    /// immovable bodies ([`private_immovables`], with the padding after
    /// it): the slots its thread combines after a mixing. Both kinds of
    /// range tile theirs in pair order (checked by the parallel solve).
    pub pair_slots: Vec<[(u32, u32); 2]>,
    /// The rows in the sweeps' layout (see [`RowArrays`]).
    pub arrays: RowArrays,
    /// `pairs[k]`: rows `k` and `k + 1` may be updated together (see `mark_pairs`).
    pub pairs: Vec<bool>,
    /// The forward walks of the solve's ranges: the whole rows, or each
    /// band and the seam (see [`Walk`]).
    walks: Walks,
    /// The Anderson mixing scratch (see [`crate::anderson`]).
    anderson: Anderson,
    /// The energy step's kept states (see [`crate::energy`]).
    energy: EnergyStep,
    /// The pool of the parallel sweep's other threads: `threads - 1`, as
    /// the calling thread sweeps bands 0 and 1 (None: sequential).
    pub pool: Option<rayon::ThreadPool>,
}

impl Nlgs {
    /// The sweep order for `n` contacts: a permutation of key-order indices.
    pub fn make_order(&mut self, n: usize, order: SweepOrder, rng: &mut Pcg64) {
        self.order.clear();
        match order {
            // Banded rows start in key order and are interleaved band by band.
            SweepOrder::Natural | SweepOrder::Banded => self.order.extend(0..n as u32),
            SweepOrder::Interleaved | SweepOrder::ForwardBackward => {
                interleave(n, |idx| idx as u32, &mut self.order)
            }
            SweepOrder::Random => {
                self.order.extend(0..n as u32);
                for k in (1..n).rev() {
                    let j = rng.random_range(0..=k);
                    self.order.swap(k, j);
                }
            }
        }
    }

    /// Runs the NLGS loop on the solver bodies, from the rows' impulses
    /// (pushed to the bodies first, the warm start).
    pub fn solve(&mut self, s: &SolveSettings) -> SolveStats {
        let pool = self.pool.as_ref();
        let vel = &mut self.bodies[..];
        let mut stats = SolveStats {
            converged: true,
            ..Default::default()
        };
        if self.rows.is_empty() {
            return stats;
        }
        self.arrays.load(&self.rows, vel.len(), pool);
        let slots = Slots::of(&self.arrays);
        mark_pairs(slots, &mut self.pairs, pool);
        let n = self.rows.len();
        // The whole rows, or each band and then the seam.
        let banded = self.band_ends.len() >= 2;
        let ends = &self.band_ends;
        let ranges = (0..if banded { ends.len() + 1 } else { 1 }).map(|b| {
            if banded {
                band_rows(ends, n, b)
            } else {
                (0, n)
            }
        });
        self.walks.fill(slots, &self.pairs, ranges.clone());
        let rows = self.arrays.view();
        let view = BodyView {
            ptr: vel.as_mut_ptr(),
        };
        for (b, range) in ranges.enumerate() {
            let walk = self.walks.walk(&self.pairs, b, range);
            warm_start(rows.range(range.0, range.1), walk, view);
        }
        if s.anderson_depth > 0 {
            let (a, vel) = (&self.arrays, &*vel);
            self.anderson.start(s.anderson_depth, &a.rn, &a.rt, vel);
        }
        let anderson = &mut self.anderson;
        let energy = &mut self.energy;
        if self.band_ends.len() >= 2 {
            let stats = match &self.pool {
                Some(pool) => {
                    let layout = BandLayout {
                        ends: &self.band_ends,
                        shared_slots: &self.shared_slots,
                        pair_slots: &self.pair_slots,
                    };
                    let (pairs, walks) = (&self.pairs, &self.walks);
                    solve_parallel(rows, pairs, walks, vel, layout, s, anderson, energy, pool)
                }
                None => {
                    let layout = BandLayout {
                        ends: &self.band_ends,
                        shared_slots: &self.shared_slots,
                        pair_slots: &self.pair_slots,
                    };
                    let (pairs, walks) = (&self.pairs, &self.walks);
                    solve_bands_in_turn(rows, pairs, walks, vel, layout, s, anderson, energy)
                }
            };
            self.arrays.store_impulses(&mut self.rows, pool);
            return stats;
        }
        stats.converged = false;
        let walk = self.walks.walk(&self.pairs, 0, (0, n));
        let mut iter = 0u32;
        let mut schedule = Schedule::new(s.energy_interval, s.max_iterations);
        while iter < s.max_iterations {
            iter += 1;
            if let Some(slot) = schedule.as_ref().and_then(|p| p.keeps_before(iter)) {
                // SAFETY: between two sweeps, on this thread only.
                unsafe { rows.keep_for_energy(energy, slot, vel) };
            }
            let (backward, check) = pass_kind(iter, s);
            if check {
                let acc = sweep::<true>(rows, walk, vel, s, backward);
                if decide(&acc, self.rows.len(), s, &mut stats) {
                    break;
                }
                if let Some(p) = schedule.as_mut() {
                    p.observe(stats.residual);
                }
            } else {
                sweep::<false>(rows, walk, vel, s, backward);
            }
            if schedule.is_some_and(|p| p.steps_after(iter)) {
                // SAFETY: as above.
                unsafe { rows.energy_step(energy, vel, s) };
            }
            if s.mixes_after(iter) {
                // SAFETY: between two sweeps, on this thread only.
                let (rn, rt) = unsafe { rows.impulses_mut() };
                anderson.mix(rn, rt, vel, std::iter::once((0, n)));
            }
        }
        stats.iterations = iter;
        self.arrays.store_impulses(&mut self.rows, pool);
        stats
    }

    /// The parallel layout's race check (diagnostics and tests): the
    /// number of body slots that two bands swept at once (both even, or
    /// both odd) would both touch. The parallel sweep's safety rests on
    /// this being 0.
    pub fn phase_conflicts(&self) -> usize {
        let n_bands = self.band_ends.len();
        let mut conflicts = 0;
        let mut band_of_slot = vec![usize::MAX; self.bodies.len()];
        for phase in 0..2 {
            band_of_slot.fill(usize::MAX);
            for b in (phase..n_bands).step_by(2) {
                let lo = if b == 0 { 0 } else { self.band_ends[b - 1] };
                for c in &self.rows[lo..self.band_ends[b]] {
                    for slot in [c.bi, c.bj] {
                        let owner = &mut band_of_slot[slot as usize];
                        if *owner == usize::MAX {
                            *owner = b;
                        } else if *owner != b {
                            conflicts += 1;
                        }
                    }
                }
            }
        }
        conflicts
    }

    /// The slots the rows of each even band `2p` touch outside pair `p`'s
    /// [`Nlgs::pair_slots`] (diagnostics and tests: must be 0 when the
    /// layout has them, see the parallel solve's mixing).
    pub fn unowned_touches(&self) -> usize {
        let owned = &self.pair_slots;
        if owned.len() * 2 != self.band_ends.len() {
            return 0;
        }
        // The banded order at 1 thread has one set of immovable bodies, in
        // pair 0's range, and no thread to race with: only the bands count.
        let one_set = owned.iter().skip(1).all(|o| o[1].0 == o[1].1);
        let first_immovable = self.first_immovable as u32;
        let mut unowned = 0;
        for (p, ranges) in owned.iter().enumerate() {
            let b = 2 * p;
            let lo = if b == 0 { 0 } else { self.band_ends[b - 1] };
            for c in &self.rows[lo..self.band_ends[b]] {
                for slot in [c.bi, c.bj] {
                    if one_set && slot >= first_immovable {
                        continue;
                    }
                    if !ranges.iter().any(|&(lo, hi)| (lo..hi).contains(&slot)) {
                        unowned += 1;
                    }
                }
            }
        }
        unowned
    }

    /// The slots the rows of two threads both touch (the seam aside), and
    /// how many of them lie outside the prefetched shared chunks
    /// ([`Nlgs::shared_slots`]; diagnostics and tests: that must be 0).
    pub fn shared_bodies(&self) -> (usize, usize) {
        let n_bands = self.band_ends.len();
        let mut thread_of_slot = vec![usize::MAX; self.bodies.len()];
        let mut shared = vec![false; self.bodies.len()];
        for b in 0..n_bands {
            let lo = if b == 0 { 0 } else { self.band_ends[b - 1] };
            for c in &self.rows[lo..self.band_ends[b]] {
                for slot in [c.bi as usize, c.bj as usize] {
                    let t = &mut thread_of_slot[slot];
                    if *t == usize::MAX {
                        *t = b / 2;
                    } else if *t != b / 2 {
                        shared[slot] = true;
                    }
                }
            }
        }
        let prefetched = |slot: usize| {
            self.shared_slots
                .iter()
                .any(|&(lo, hi)| (lo as usize..hi as usize).contains(&slot))
        };
        let n_shared = shared.iter().filter(|&&s| s).count();
        let outside = (0..shared.len())
            .filter(|&slot| shared[slot] && !prefetched(slot))
            .count();
        (n_shared, outside)
    }

    /// u~_n of row `k` from the final velocities (for the bond decision).
    pub fn final_normal_velocity(&self, k: usize) -> f64 {
        let c = &self.rows[k];
        let (bi, bj) = (&self.bodies[c.bi as usize], &self.bodies[c.bj as usize]);
        let (un, _) = relative_velocity(c.nx, c.ny, &bi.as_array(), &bj.as_array());
        un + c.shift_n
    }
}

/// Sweep `iter` (from 1): whether it goes backward (every second sweep of
/// the forward-backward order), and whether it is a check pass: after the
/// first sweep, so that a warm-started quasi-static step stops at once,
/// then every `check_interval` sweeps, and at the cap.
#[inline]
fn pass_kind(iter: u32, s: &SolveSettings) -> (bool, bool) {
    let backward = s.order == SweepOrder::ForwardBackward && iter.is_multiple_of(2);
    let check = iter == 1 || iter.is_multiple_of(s.check_interval) || iter == s.max_iterations;
    (backward, check)
}

#[derive(Default, Clone, Copy)]
struct CheckAcc {
    sum_dw2: f64,
    max_dw2: f64,
    sum_wr2: f64,
}

/// Raw access to the solver bodies during a sweep.
///
/// SAFETY contract: `solve` checks once that every row's indices are in
/// bounds; rows never name the same body twice. In the sequential sweep the
/// view comes from an exclusive borrow. In the parallel sweep, the bands
/// swept at once (all even, or all odd) touch disjoint sets of movable
/// bodies (band b's rows touch bands b and b + 1 only), each thread's
/// rows name its own copy of the immovable bodies ([`private_immovables`]),
/// and the seam is swept by one thread while the others wait at a barrier,
/// so no two threads touch the same memory at once.
#[derive(Clone, Copy)]
struct BodyView {
    ptr: *mut SolverBody,
}

unsafe impl Send for BodyView {}
unsafe impl Sync for BodyView {}

impl BodyView {
    #[inline(always)]
    fn get(self, i: u32) -> SolverBody {
        unsafe { *self.ptr.add(i as usize) }
    }

    #[inline(always)]
    fn at(self, i: u32) -> *mut SolverBody {
        unsafe { self.ptr.add(i as usize) }
    }

    /// Writes a body's new velocity.
    #[inline(always)]
    fn set(self, i: u32, v: [f64; 3]) {
        let b = unsafe { &mut *self.ptr.add(i as usize) };
        b.vx = v[0];
        b.vy = v[1];
        b.rim = v[2];
    }
}

/// The QM/16 decision of a check pass: records the residuals in `stats`
/// and returns true when the tolerance is met.
fn decide(acc: &CheckAcc, n: usize, s: &SolveSettings, stats: &mut SolveStats) -> bool {
    let (qm, max) = if acc.sum_wr2 > 0.0 {
        let mean_wr = (acc.sum_wr2 / n as f64).sqrt();
        (
            (acc.sum_dw2 / acc.sum_wr2).sqrt(),
            acc.max_dw2.sqrt() / mean_wr,
        )
    } else if acc.sum_dw2 == 0.0 {
        (0.0, 0.0)
    } else {
        (f64::INFINITY, f64::INFINITY)
    };
    stats.residual = qm;
    stats.max_change = max;
    stats.converged = qm < s.tolerance && max < 16.666 * s.tolerance;
    stats.converged
}

/// A solver body as the update reads it: vx, vy, rim velocity, 1/m.
impl SolverBody {
    #[inline(always)]
    fn as_array(&self) -> [f64; 4] {
        [self.vx, self.vy, self.rim, self.inv_mass]
    }
}

/// The local relative velocity (u_n, u_t) of a contact with normal n
/// between bodies i and j (each vx, vy, rim velocity, 1/m).
#[inline(always)]
fn relative_velocity<L: Lanes>(nx: L, ny: L, bi: &[L; 4], bj: &[L; 4]) -> (L, L) {
    let dvx = bi[0] - bj[0];
    let dvy = bi[1] - bj[1];
    // t = n turned by +90 degrees; a spin w at the contact point -r n moves it by -w r t.
    let un = dvx * nx + dvy * ny;
    let ut = -dvx * ny + dvy * nx - bi[2] - bj[2];
    (un, ut)
}

/// The velocities (vx, vy, rim) of bodies i and j after the impulse change
/// (dn, drt) in the frame of normal n: P = dn n + drt t on body i, -P on
/// body j; both rims change by -r^2 drt / I = -2 drt / m.
#[inline(always)]
fn pushed<L: Lanes>(nx: L, ny: L, dn: L, drt: L, bi: &[L; 4], bj: &[L; 4]) -> ([L; 3], [L; 3]) {
    let px = dn * nx - drt * ny;
    let py = dn * ny + drt * nx;
    let two_drt = L::splat(2.0) * drt;
    (
        [
            bi[0] + px * bi[3],
            bi[1] + py * bi[3],
            bi[2] - two_drt * bi[3],
        ],
        [
            bj[0] + -px * bj[3],
            bj[1] + -py * bj[3],
            bj[2] - two_drt * bj[3],
        ],
    )
}

/// Loop constants, hoisted out of the settings so the hot loop keeps them in registers.
#[derive(Clone, Copy)]
struct Hot {
    friction: f64,
    relaxation: f64,
}

/// What one contact update reads: the contact's row and its two bodies,
/// one contact per lane.
#[derive(Clone, Copy)]
struct UpdateIn<L> {
    nx: L,
    ny: L,
    inv_nn: L,
    shift_n: L,
    cohesion: L,
    rn: L,
    rt: L,
    /// Body i: vx, vy, rim, 1/m.
    bi: [L; 4],
    /// Body j: vx, vy, rim, 1/m.
    bj: [L; 4],
}

/// What one contact update writes, and its terms of the convergence check.
#[derive(Clone, Copy)]
struct UpdateOut<L> {
    rn: L,
    rt: L,
    /// Body i: vx, vy, rim.
    bi: [L; 3],
    /// Body j: vx, vy, rim.
    bj: [L; 3],
    /// |W dR|^2 (check passes only).
    dw2: L,
    /// |W R|^2 (check passes only).
    wr2: L,
}

/// One contact update, written once for one contact (`f64`) or two
/// independent contacts at once ([`F64x2`]): the local velocity, the exact
/// local solve, and the change of impulse pushed to both bodies.
#[inline(always)]
fn local_update<L: Lanes, const CHECK: bool, const RELAX: bool, const SHIFTED: bool>(
    x: &UpdateIn<L>,
    s: Hot,
) -> UpdateOut<L> {
    // A compile-time cone, so the bound has no branch in the hot loop.
    let cone = if SHIFTED {
        FrictionCone::Shifted
    } else {
        FrictionCone::Unshifted
    };
    let friction = L::splat(s.friction);
    let (un, ut) = relative_velocity(x.nx, x.ny, &x.bi, &x.bj);
    let inv_nn = x.inv_nn;
    let (mut rn, mut rt) = solve_local(
        x.rn,
        x.rt,
        un + x.shift_n,
        ut,
        inv_nn,
        inv_nn * L::splat(1.0 / 3.0),
        friction,
        x.cohesion,
        cone,
    );
    if RELAX {
        let w = L::splat(s.relaxation);
        let keep = L::splat(1.0 - s.relaxation);
        rn = max(keep * x.rn + w * rn, L::splat(0.0));
        let bound = friction_bound(rn, x.cohesion, friction, cone);
        rt = min(max(keep * x.rt + w * rt, -bound), bound);
    }
    let dn = rn - x.rn;
    let drt = rt - x.rt;
    let (out_i, out_j) = pushed(x.nx, x.ny, dn, drt, &x.bi, &x.bj);
    let (mut dw2, mut wr2) = (L::splat(0.0), L::splat(0.0));
    if CHECK {
        // Local velocities W dR and W R, with W_nn = 1 / inv_nn and W_tt = 3 W_nn.
        let w_nn = L::splat(1.0) / inv_nn;
        let w_tt = L::splat(3.0) * w_nn;
        let dwn = w_nn * dn;
        let dwt = w_tt * drt;
        dw2 = dwn * dwn + dwt * dwt;
        let wrn = w_nn * (rn - x.cohesion);
        let wrt = w_tt * rt;
        wr2 = wrn * wrn + wrt * wrt;
    }
    UpdateOut {
        rn,
        rt,
        bi: out_i,
        bj: out_j,
        dw2,
        wr2,
    }
}

impl CheckAcc {
    /// The sums of several ranges' sums, in the order given (every thread
    /// adds the bands' sums in band order, so all decide alike).
    fn total(parts: impl Iterator<Item = CheckAcc>) -> CheckAcc {
        parts.fold(CheckAcc::default(), |t, p| CheckAcc {
            sum_dw2: t.sum_dw2 + p.sum_dw2,
            max_dw2: t.max_dw2.max(p.max_dw2),
            sum_wr2: t.sum_wr2 + p.sum_wr2,
        })
    }

    #[inline(always)]
    fn add(&mut self, dw2: f64, wr2: f64) {
        self.sum_dw2 += dw2;
        self.max_dw2 = max(self.max_dw2, dw2);
        self.sum_wr2 += wr2;
    }
}

/// Updates row `k`.
#[inline(always)]
fn update<const CHECK: bool, const RELAX: bool, const SHIFTED: bool>(
    r: RowsView,
    k: usize,
    b: BodyView,
    s: Hot,
    acc: &mut CheckAcc,
) {
    debug_assert!(k < r.len);
    // SAFETY: k < r.len (RowsView's contract).
    let (i, j) = unsafe { (*r.bi.add(k), *r.bj.add(k)) };
    let (bi, bj) = (b.get(i), b.get(j));
    let at = |p: *const f64| unsafe { *p.add(k) };
    let x = UpdateIn {
        nx: at(r.nx),
        ny: at(r.ny),
        inv_nn: at(r.inv_nn),
        shift_n: at(r.shift_n),
        cohesion: at(r.cohesion),
        rn: at(r.rn),
        rt: at(r.rt),
        bi: bi.as_array(),
        bj: bj.as_array(),
    };
    let y = local_update::<f64, CHECK, RELAX, SHIFTED>(&x, s);
    unsafe {
        *r.rn.add(k) = y.rn;
        *r.rt.add(k) = y.rt;
    }
    b.set(i, y.bi);
    b.set(j, y.bj);
    if CHECK {
        acc.add(y.dw2, y.wr2);
    }
}

/// The bodies of rows `k` and `k + 1` (which share none), for updates one
/// row per lane: `side[0]` the rows' bodies i, `side[1]` their bodies j.
#[derive(Clone, Copy)]
struct PairBodies {
    side: [[*mut SolverBody; 2]; 2],
}

impl PairBodies {
    #[inline(always)]
    fn of(r: RowsView, k: usize, b: BodyView) -> PairBodies {
        debug_assert!(k + 1 < r.len);
        // SAFETY: k + 1 < r.len (RowsView's contract); the slots are in
        // bounds (checked once per solve) and the four distinct (mark_pairs).
        let slot = |p: *const u32, l: usize| b.at(unsafe { *p.add(k + l) });
        PairBodies {
            side: [
                [slot(r.bi, 0), slot(r.bi, 1)],
                [slot(r.bj, 0), slot(r.bj, 1)],
            ],
        }
    }

    /// Side `s`'s vx, vy, rim and 1/m, one row per lane.
    #[inline(always)]
    fn gather(&self, s: usize) -> [F64x2; 4] {
        let [pa, pb] = self.side[s];
        // SAFETY: see `of`.
        unsafe {
            [
                F64x2::gather(&(*pa).vx, &(*pb).vx),
                F64x2::gather(&(*pa).vy, &(*pb).vy),
                F64x2::gather(&(*pa).rim, &(*pb).rim),
                F64x2::gather(&(*pa).inv_mass, &(*pb).inv_mass),
            ]
        }
    }

    /// Writes the new vx, vy, rim of bodies i and j.
    #[inline(always)]
    fn scatter(&self, vi: [F64x2; 3], vj: [F64x2; 3]) {
        for ([pa, pb], v) in self.side.into_iter().zip([vi, vj]) {
            // SAFETY: see `of`.
            unsafe {
                v[0].scatter(&mut (*pa).vx, &mut (*pb).vx);
                v[1].scatter(&mut (*pa).vy, &mut (*pb).vy);
                v[2].scatter(&mut (*pa).rim, &mut (*pb).rim);
            }
        }
    }
}

/// Updates rows `k` and `k + 1`, which share no body, one per lane: the
/// same bits as updating them one after the other (`k` first, or `k + 1`
/// first with `REVERSED`, the order of the convergence sums), in about half
/// the instructions.
#[inline(always)]
fn update_pair<const CHECK: bool, const RELAX: bool, const SHIFTED: bool, const REVERSED: bool>(
    r: RowsView,
    k: usize,
    b: BodyView,
    s: Hot,
    acc: &mut CheckAcc,
) {
    debug_assert!(k + 1 < r.len);
    let bodies = PairBodies::of(r, k, b);
    let l = |p: *const f64| unsafe { F64x2::load(p.add(k)) };
    let x = UpdateIn {
        nx: l(r.nx),
        ny: l(r.ny),
        inv_nn: l(r.inv_nn),
        shift_n: l(r.shift_n),
        cohesion: l(r.cohesion),
        rn: l(r.rn),
        rt: l(r.rt),
        bi: bodies.gather(0),
        bj: bodies.gather(1),
    };
    let y = local_update::<F64x2, CHECK, RELAX, SHIFTED>(&x, s);
    unsafe {
        y.rn.store(r.rn.add(k));
        y.rt.store(r.rt.add(k));
    }
    bodies.scatter(y.bi, y.bj);
    if CHECK {
        let (dw2, wr2) = (y.dw2.lanes(), y.wr2.lanes());
        let (first, second) = if REVERSED { (1, 0) } else { (0, 1) };
        acc.add(dw2[first], wr2[first]);
        acc.add(dw2[second], wr2[second]);
    }
}

/// Updates rows `k..k + 4`, which share no body, one per lane (AVX): the
/// same bits as updating them one after the other. Without AVX (not
/// x86-64), as two pairs.
#[inline(always)]
fn update_quad<const CHECK: bool, const RELAX: bool, const SHIFTED: bool>(
    r: RowsView,
    k: usize,
    b: BodyView,
    s: Hot,
    acc: &mut CheckAcc,
) {
    #[cfg(target_arch = "x86_64")]
    {
        use crate::lanes::F64x4;
        debug_assert!(k + 3 < r.len);
        // SAFETY: k + 3 < r.len (the forward walk's contract); the slots
        // are in bounds (checked once per solve) and the eight distinct
        // (Walks::fill); only a function compiled for AVX, called once it
        // is detected, runs this (sweep_quads).
        let slot = |p: *const u32, l: usize| unsafe { *p.add(k + l) };
        // A SolverBody is vx, vy, rim, 1/m: four f64.
        const _: () = assert!(std::mem::size_of::<SolverBody>() == 32);
        let pi: [*mut f64; 4] = std::array::from_fn(|l| b.at(slot(r.bi, l)).cast::<f64>());
        let pj: [*mut f64; 4] = std::array::from_fn(|l| b.at(slot(r.bj, l)).cast::<f64>());
        unsafe {
            let bi = F64x4::load_transposed(pi.map(|p| p.cast_const()));
            let bj = F64x4::load_transposed(pj.map(|p| p.cast_const()));
            let l = |p: *const f64| F64x4::load(p.add(k));
            let x = UpdateIn {
                nx: l(r.nx),
                ny: l(r.ny),
                inv_nn: l(r.inv_nn),
                shift_n: l(r.shift_n),
                cohesion: l(r.cohesion),
                rn: l(r.rn),
                rt: l(r.rt),
                bi,
                bj,
            };
            let y = local_update::<F64x4, CHECK, RELAX, SHIFTED>(&x, s);
            y.rn.store(r.rn.add(k));
            y.rt.store(r.rt.add(k));
            // 1/m goes back unchanged with the velocities.
            F64x4::store_transposed([y.bi[0], y.bi[1], y.bi[2], bi[3]], pi);
            F64x4::store_transposed([y.bj[0], y.bj[1], y.bj[2], bj[3]], pj);
            if CHECK {
                let (dw2, wr2) = (y.dw2.lanes(), y.wr2.lanes());
                for l in 0..4 {
                    acc.add(dw2[l], wr2[l]);
                }
            }
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        update_pair::<CHECK, RELAX, SHIFTED, false>(r, k, b, s, acc);
        update_pair::<CHECK, RELAX, SHIFTED, false>(r, k + 2, b, s, acc);
    }
}

/// Marks the rows that may be updated together with the next one:
/// `pairs[k]` when rows `k` and `k + 1` share no body slot. Read from the
/// rows' slot arrays (`bi`, `bj` of [`RowArrays`]: 8 bytes a row, still in
/// cache after the load, where a [`SolverContact`] is a cache line).
fn mark_pairs(slots: Slots, pairs: &mut Vec<bool>, pool: Option<&rayon::ThreadPool>) {
    let n = slots.len();
    pairs.resize(n, false);
    let per = fork::part_len(pool, n);
    fork::for_each_part(pool, pairs.chunks_mut(per), |t, part| {
        let first = t * per;
        // Rows first.. against rows first + 1.., as slices (vectorised);
        // the last row has no next one.
        let end = (first + part.len()).min(n - 1);
        let (bi, bj) = (&slots.bi[first..=end], &slots.bj[first..=end]);
        let next = bi[1..].iter().zip(&bj[1..]);
        for ((pair, (&ai, &aj)), (&ci, &cj)) in part.iter_mut().zip(bi.iter().zip(bj)).zip(next) {
            *pair = (ai != ci) & (ai != cj) & (aj != ci) & (aj != cj);
        }
        if first + part.len() == n {
            part[part.len() - 1] = false;
        }
    });
}

/// The body slots of the rows in sweep order (`bi[k]`, `bj[k]` of row `k`).
#[derive(Clone, Copy)]
struct Slots<'a> {
    bi: &'a [u32],
    bj: &'a [u32],
}

impl<'a> Slots<'a> {
    fn of(arrays: &'a RowArrays) -> Self {
        assert_eq!(arrays.bi.len(), arrays.bj.len());
        Slots {
            bi: &arrays.bi,
            bj: &arrays.bj,
        }
    }

    fn len(&self) -> usize {
        self.bi.len()
    }

    /// Whether rows `k` and `l` name four different body slots.
    #[inline]
    fn share_no_body(&self, k: usize, l: usize) -> bool {
        let (a, b) = ((self.bi[k], self.bj[k]), (self.bi[l], self.bj[l]));
        // `&`, not `&&`: no branch, so that loops over rows vectorise.
        (a.0 != b.0) & (a.0 != b.1) & (a.1 != b.0) & (a.1 != b.1)
    }
}

fn sweep<const CHECK: bool>(
    rows: RowsView,
    walk: Walk,
    vel: &mut [SolverBody],
    s: &SolveSettings,
    backward: bool,
) -> CheckAcc {
    let view = BodyView {
        ptr: vel.as_mut_ptr(),
    };
    sweep_view::<CHECK>(rows, walk, view, s, backward)
}

/// One sweep over `rows` through a body view (dispatch on the compile-time variants).
fn sweep_view<const CHECK: bool>(
    rows: RowsView,
    walk: Walk,
    view: BodyView,
    s: &SolveSettings,
    backward: bool,
) -> CheckAcc {
    let hot = Hot {
        friction: s.friction,
        relaxation: s.relaxation,
    };
    let shifted = s.cone == FrictionCone::Shifted;
    #[cfg(target_arch = "x86_64")]
    if quads_available() {
        // SAFETY: AVX is available.
        return unsafe { sweep_quads::<CHECK>(rows, walk, view, hot, shifted, backward) };
    }
    match (hot.relaxation != 1.0, shifted) {
        (false, true) => sweep_with::<CHECK, false, true, false>(rows, walk, view, hot, backward),
        (false, false) => sweep_with::<CHECK, false, false, false>(rows, walk, view, hot, backward),
        (true, true) => sweep_with::<CHECK, true, true, false>(rows, walk, view, hot, backward),
        (true, false) => sweep_with::<CHECK, true, false, false>(rows, walk, view, hot, backward),
    }
}

/// Whether sweeps update four rows at once (`F64x4`, AVX; std caches the
/// detection). The bits are the same either way.
#[cfg(target_arch = "x86_64")]
#[inline]
fn quads_available() -> bool {
    std::arch::is_x86_feature_detected!("avx") && !NO_QUADS.load(Ordering::Relaxed)
}

static NO_QUADS: AtomicBool = AtomicBool::new(false);

/// Whether this process's sweeps update four rows at once (the processor
/// has AVX and they were not turned off): for benchmark reports.
pub fn four_row_updates() -> bool {
    #[cfg(target_arch = "x86_64")]
    return quads_available();
    #[cfg(not(target_arch = "x86_64"))]
    return false;
}

/// Turns the four-row updates off (or back on) in this process: for
/// benchmarks that compare both in one run (`probe_nlgs`). Results are the
/// same bits either way.
pub fn set_four_row_updates(on: bool) {
    NO_QUADS.store(!on, Ordering::Relaxed);
}

static TWO_BARRIERS: AtomicBool = AtomicBool::new(false);

/// Makes the parallel sweeps of this process meet at a barrier after each
/// phase (true), as before session 15, instead of waiting for their
/// neighbours alone (`Pipeline`): for benchmarks that compare both in
/// one run (`probe_nlgs`). Results are the same bits either way.
pub fn set_two_barriers_per_sweep(on: bool) {
    TWO_BARRIERS.store(on, Ordering::Relaxed);
}

/// [`sweep_with`] with quads, compiled for AVX.
///
/// # Safety
/// AVX must be available.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
unsafe fn sweep_quads<const CHECK: bool>(
    rows: RowsView,
    walk: Walk,
    view: BodyView,
    hot: Hot,
    shifted: bool,
    backward: bool,
) -> CheckAcc {
    match (hot.relaxation != 1.0, shifted) {
        (false, true) => sweep_with::<CHECK, false, true, true>(rows, walk, view, hot, backward),
        (false, false) => sweep_with::<CHECK, false, false, true>(rows, walk, view, hot, backward),
        (true, true) => sweep_with::<CHECK, true, true, true>(rows, walk, view, hot, backward),
        (true, false) => sweep_with::<CHECK, true, false, true>(rows, walk, view, hot, backward),
    }
}

/// The rows in sweep order (or reversed), two at a time where the pairing
/// allows (four with `QUADS`, forward): the result is that of updating them
/// one by one.
#[inline(always)]
fn sweep_with<const CHECK: bool, const RELAX: bool, const SHIFTED: bool, const QUADS: bool>(
    rows: RowsView,
    walk: Walk,
    view: BodyView,
    s: Hot,
    backward: bool,
) -> CheckAcc {
    let pairs = walk.pairs;
    assert_eq!(rows.len, pairs.len());
    assert_eq!(rows.len, walk.quads.len());
    let mut acc = CheckAcc::default();
    let n = rows.len;
    if !backward {
        // Forward: pairs up to each row updated alone, with no test per
        // pair (the walk was found once per solve): 3 % faster a sweep.
        let mut k = 0;
        for &alone in walk.singles.iter().chain(std::iter::once(&(n as u32))) {
            let alone = alone as usize;
            // Upholds update_pair's contract: k + 1 < alone <= n.
            assert!(k <= alone && alone <= n && (alone - k).is_multiple_of(2));
            while k < alone {
                // Two pairs at once where they share no body either (the
                // same updates: the pairs are those of the walk).
                if QUADS && k + 3 < alone && walk.quads[k] {
                    update_quad::<CHECK, RELAX, SHIFTED>(rows, k, view, s, &mut acc);
                    k += 4;
                } else {
                    update_pair::<CHECK, RELAX, SHIFTED, false>(rows, k, view, s, &mut acc);
                    k += 2;
                }
            }
            if alone < n {
                update::<CHECK, RELAX, SHIFTED>(rows, alone, view, s, &mut acc);
            }
            k = alone + 1;
        }
        return acc;
    }
    {
        // Backward (the forward-backward order): pairs where they fit.
        let mut k = n;
        while k > 0 {
            if k >= 2 && pairs[k - 2] {
                update_pair::<CHECK, RELAX, SHIFTED, true>(rows, k - 2, view, s, &mut acc);
                k -= 2;
            } else {
                update::<CHECK, RELAX, SHIFTED>(rows, k - 1, view, s, &mut acc);
                k -= 1;
            }
        }
    }
    acc
}

/// The warm start: every row's impulse (R~_n - h F_c, R_t) pushed to its
/// two bodies, v = v_free + M^-1 H^T R, so that the first sweep starts
/// from the last step's impulses (without it the packing creeps). The rows
/// go in order along the walk, four or two at once where the walk updates
/// them so (rows that share no body): the bits of pushing them one by one.
fn warm_start(rows: RowsView, walk: Walk, view: BodyView) {
    #[cfg(target_arch = "x86_64")]
    if quads_available() {
        // SAFETY: AVX is available.
        return unsafe { warm_start_quads(rows, walk, view) };
    }
    warm_start_with::<false>(rows, walk, view)
}

/// [`warm_start_with`] with quads, compiled for AVX.
///
/// # Safety
/// AVX must be available.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
unsafe fn warm_start_quads(rows: RowsView, walk: Walk, view: BodyView) {
    warm_start_with::<true>(rows, walk, view)
}

#[inline(always)]
fn warm_start_with<const QUADS: bool>(rows: RowsView, walk: Walk, view: BodyView) {
    let n = rows.len;
    assert_eq!(n, walk.pairs.len());
    assert_eq!(n, walk.quads.len());
    let mut k = 0;
    for &alone in walk.singles.iter().chain(std::iter::once(&(n as u32))) {
        let alone = alone as usize;
        // Upholds push_pair's contract: k + 1 < alone <= n.
        assert!(k <= alone && alone <= n && (alone - k).is_multiple_of(2));
        while k < alone {
            if QUADS && k + 3 < alone && walk.quads[k] {
                push_quad(rows, k, view);
                k += 4;
            } else {
                push_pair(rows, k, view);
                k += 2;
            }
        }
        if alone < n {
            push_row(rows, alone, view);
        }
        k = alone + 1;
    }
}

/// Pushes row `k`'s impulse to its bodies.
#[inline(always)]
fn push_row(r: RowsView, k: usize, b: BodyView) {
    debug_assert!(k < r.len);
    // SAFETY: k < r.len (RowsView's contract).
    let (i, j) = unsafe { (*r.bi.add(k), *r.bj.add(k)) };
    let at = |p: *const f64| unsafe { *p.add(k) };
    let dn = at(r.rn) - at(r.cohesion);
    let (bi, bj) = (b.get(i).as_array(), b.get(j).as_array());
    let (vi, vj) = pushed(at(r.nx), at(r.ny), dn, at(r.rt), &bi, &bj);
    b.set(i, vi);
    b.set(j, vj);
}

/// Pushes the impulses of rows `k` and `k + 1`, which share no body, one
/// per lane.
#[inline(always)]
fn push_pair(r: RowsView, k: usize, b: BodyView) {
    let bodies = PairBodies::of(r, k, b);
    let l = |p: *const f64| unsafe { F64x2::load(p.add(k)) };
    let dn = l(r.rn) - l(r.cohesion);
    let (bi, bj) = (bodies.gather(0), bodies.gather(1));
    let (vi, vj) = pushed(l(r.nx), l(r.ny), dn, l(r.rt), &bi, &bj);
    bodies.scatter(vi, vj);
}

/// Pushes the impulses of rows `k..k + 4`, which share no body, one per
/// lane (AVX; without it, as two pairs).
#[inline(always)]
fn push_quad(r: RowsView, k: usize, b: BodyView) {
    #[cfg(target_arch = "x86_64")]
    {
        use crate::lanes::F64x4;
        debug_assert!(k + 3 < r.len);
        // SAFETY: as in update_quad.
        let slot = |p: *const u32, l: usize| unsafe { *p.add(k + l) };
        let pi: [*mut f64; 4] = std::array::from_fn(|l| b.at(slot(r.bi, l)).cast::<f64>());
        let pj: [*mut f64; 4] = std::array::from_fn(|l| b.at(slot(r.bj, l)).cast::<f64>());
        unsafe {
            let bi = F64x4::load_transposed(pi.map(|p| p.cast_const()));
            let bj = F64x4::load_transposed(pj.map(|p| p.cast_const()));
            let l = |p: *const f64| F64x4::load(p.add(k));
            let dn = l(r.rn) - l(r.cohesion);
            let (vi, vj) = pushed(l(r.nx), l(r.ny), dn, l(r.rt), &bi, &bj);
            F64x4::store_transposed([vi[0], vi[1], vi[2], bi[3]], pi);
            F64x4::store_transposed([vj[0], vj[1], vj[2], bj[3]], pj);
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        push_pair(r, k, b);
        push_pair(r, k + 2, b);
    }
}

/// How a forward sweep of a range of rows goes: `pairs` (see
/// [`mark_pairs`]) and, from them, the rows of the range updated alone,
/// in increasing order (positions within the range). `singles` must be
/// [`forward_singles`] of these `pairs` (or list every row): the rows
/// between two singles are updated two by two, which is sound only for
/// rows that share no body.
#[derive(Clone, Copy)]
struct Walk<'a> {
    pairs: &'a [bool],
    singles: &'a [u32],
    /// `quads[k]`, at a pair of the walk: rows `k..k + 4` share no body
    /// (found with the walk, [`Walks::fill`]; false elsewhere).
    quads: &'a [bool],
}

/// The rows a forward sweep of `pairs` updates alone: from the first row,
/// two rows together where `pairs` allows, else one (appended to `out`).
fn forward_singles(pairs: &[bool], out: &mut Vec<u32>) {
    let n = pairs.len();
    let mut k = 0;
    while k < n {
        if k + 1 < n && pairs[k] {
            k += 2;
        } else {
            out.push(k as u32);
            k += 1;
        }
    }
}

/// The walks of a solve's ranges `lo..hi` (the whole rows, or the bands
/// and the seam), their singles in one vector: `ends[b]` closes range
/// `b`'s.
#[derive(Default)]
struct Walks {
    singles: Vec<u32>,
    ends: Vec<usize>,
    quads: Vec<bool>,
}

impl Walks {
    /// The walks of `ranges` of the rows whose body slots are `slots` (in
    /// place: the vectors are reused).
    fn fill(&mut self, slots: Slots, pairs: &[bool], ranges: impl Iterator<Item = (usize, usize)>) {
        assert_eq!(slots.len(), pairs.len());
        self.singles.clear();
        self.ends.clear();
        self.quads.clear();
        self.quads.resize(slots.len(), false);
        // quads[g]: rows g..g + 4 share no body, for every g at once
        // (vectorised; the sweeps read it only where the walk takes two
        // pairs in a row within a range, see sweep_with).
        let n = slots.len();
        if n >= 4 {
            let free = |a, b| slots.share_no_body(a, b);
            for (g, quad) in self.quads[..n - 3].iter_mut().enumerate() {
                *quad = pairs[g]
                    & pairs[g + 1]
                    & pairs[g + 2]
                    & free(g, g + 2)
                    & free(g, g + 3)
                    & free(g + 1, g + 3);
            }
        }
        for (lo, hi) in ranges {
            forward_singles(&pairs[lo..hi], &mut self.singles);
            self.ends.push(self.singles.len());
        }
    }

    /// Range `b`'s walk, `pairs` being the whole rows' flags.
    fn walk<'a>(&'a self, pairs: &'a [bool], b: usize, (lo, hi): (usize, usize)) -> Walk<'a> {
        let start = if b == 0 { 0 } else { self.ends[b - 1] };
        Walk {
            pairs: &pairs[lo..hi],
            singles: &self.singles[start..self.ends[b]],
            quads: &self.quads[lo..hi],
        }
    }
}

/// How long a band thread spins at a barrier before it sleeps. Waits are
/// a few microseconds when every thread has its core; oversubscribed, a
/// longer spin holds the core the awaited thread needs: two 2-thread runs
/// side by side on 2 cores took 240 ms per collapse step each with 20,000
/// spins then yields, 29.5 ms with a 10 us spin then sleep (27.4 ms at
/// 5 us, 48.8 at 50 us); alone, 13.2-13.4 ms at any of these.
const SPIN_LIMIT: std::time::Duration = std::time::Duration::from_micros(SPIN_US);
const SPIN_US: u64 = 10;

/// Threads waiting for a condition that another thread makes true: they
/// spin [`SPIN_LIMIT`], then sleep until woken (the waits of
/// [`SpinBarrier`] and [`Pipeline`]).
struct Parking {
    sleepers: AtomicUsize,
    lock: Mutex<()>,
    wake: Condvar,
}

impl Parking {
    fn new() -> Self {
        Parking {
            sleepers: AtomicUsize::new(0),
            lock: Mutex::new(()),
            wake: Condvar::new(),
        }
    }

    /// Returns once `ready()` holds. `ready` reads with SeqCst what the
    /// thread making it true stores with SeqCst before [`Parking::wake`]:
    /// a thread about to sleep then either sees the store or is seen in
    /// the sleepers' count and woken.
    fn wait_until(&self, ready: impl Fn() -> bool) {
        let start = std::time::Instant::now();
        let mut spins = 0u32;
        while !ready() {
            spins += 1;
            if !spins.is_multiple_of(64) || start.elapsed() < SPIN_LIMIT {
                std::hint::spin_loop();
                continue;
            }
            let mut guard = self.lock.lock().unwrap_or_else(|e| e.into_inner());
            self.sleepers.fetch_add(1, Ordering::SeqCst);
            while !ready() {
                guard = self.wake.wait(guard).unwrap_or_else(|e| e.into_inner());
            }
            self.sleepers.fetch_sub(1, Ordering::SeqCst);
            break;
        }
    }

    /// Wakes the sleepers, if any: after the store that makes their
    /// condition true.
    fn wake(&self) {
        if self.sleepers.load(Ordering::SeqCst) > 0 {
            let _guard = self.lock.lock().unwrap_or_else(|e| e.into_inner());
            self.wake.notify_all();
        }
    }
}

/// A spinning barrier: sweeps last tens of microseconds, less than waking a
/// sleeping thread costs, so the band threads wait by spinning. A thread
/// that spins long (the machine is oversubscribed: its partner is not
/// running) sleeps until the last thread arrives, so that it gives its
/// core to the thread it waits for.
///
/// A thread that panics poisons the barrier (see [`PoisonOnPanic`]): the
/// others, spinning or asleep, are let through and told so, and stop,
/// instead of waiting for ever for a thread that will not come; the panic
/// then reaches the caller of the solve.
struct SpinBarrier {
    n: usize,
    count: AtomicUsize,
    generation: AtomicUsize,
    poisoned: AtomicBool,
    parking: Parking,
}

/// Poisons its barrier if dropped while its thread unwinds from a panic.
struct PoisonOnPanic<'a>(&'a SpinBarrier);

impl Drop for PoisonOnPanic<'_> {
    fn drop(&mut self) {
        if std::thread::panicking() {
            self.0.poison();
        }
    }
}

impl SpinBarrier {
    fn new(n: usize) -> Self {
        SpinBarrier {
            n,
            count: AtomicUsize::new(0),
            generation: AtomicUsize::new(0),
            poisoned: AtomicBool::new(false),
            parking: Parking::new(),
        }
    }

    /// Lets no thread through before all `n` have arrived. Returns false if
    /// the barrier was poisoned (a thread panicked): the caller must stop.
    #[must_use]
    fn wait(&self) -> bool {
        let g = self.generation.load(Ordering::Acquire);
        if self.poisoned.load(Ordering::SeqCst) {
            return false;
        }
        if self.count.fetch_add(1, Ordering::AcqRel) + 1 == self.n {
            self.count.store(0, Ordering::Relaxed);
            self.release();
            return !self.poisoned.load(Ordering::SeqCst);
        }
        self.parking
            .wait_until(|| self.generation.load(Ordering::SeqCst) != g);
        !self.poisoned.load(Ordering::SeqCst)
    }

    /// Opens the barrier: a new generation, and the sleepers woken.
    fn release(&self) {
        self.generation.fetch_add(1, Ordering::SeqCst);
        self.parking.wake();
    }

    /// Lets every waiting thread through, now and at every later wait.
    fn poison(&self) {
        self.poisoned.store(true, Ordering::SeqCst);
        self.release();
    }
}

/// How far each band thread of a parallel solve has come: the last sweep
/// whose even bands, and whose odd bands, it has finished. A thread's odd
/// bands reach the bodies of the next thread's first band, and its first
/// band the bodies the previous thread's odd bands reach; so before its
/// odd bands a thread waits for the next thread's even bands of the same
/// sweep, and before its even bands for the previous thread's odd bands of
/// the sweep before, and for nothing else. Every body then sees its rows in
/// the order of the two-phase sweep (the same bits), but a thread late in
/// one band delays only its neighbour, and only when that neighbour gets
/// there: one thread's odd bands overlap the other's even bands, where two
/// barriers per sweep made both wait for the slower twice.
///
/// Waits spin, then sleep ([`Parking`]); a thread that panics
/// poisons the pipeline (see [`PoisonPipelineOnPanic`]) and every wait
/// returns false.
struct Pipeline {
    done: Vec<[Progress; 2]>,
    poisoned: AtomicBool,
    parking: Parking,
}

/// One counter on a cache line of its own (the threads write their own).
#[repr(align(128))]
struct Progress(AtomicU32);

/// Poisons its pipeline if dropped while its thread unwinds from a panic.
struct PoisonPipelineOnPanic<'a>(&'a Pipeline);

impl Drop for PoisonPipelineOnPanic<'_> {
    fn drop(&mut self) {
        if std::thread::panicking() {
            self.0.poison();
        }
    }
}

/// The phases of a sweep, as indices of [`Pipeline`]'s counters.
const EVEN: usize = 0;
const ODD: usize = 1;

impl Pipeline {
    fn new(threads: usize) -> Self {
        Pipeline {
            done: (0..threads)
                .map(|_| [Progress(AtomicU32::new(0)), Progress(AtomicU32::new(0))])
                .collect(),
            poisoned: AtomicBool::new(false),
            parking: Parking::new(),
        }
    }

    /// Thread `t` has finished the bands of `phase` of sweep `iter`.
    fn advance(&self, t: usize, phase: usize, iter: u32) {
        self.done[t][phase].0.store(iter, Ordering::SeqCst);
        self.parking.wake();
    }

    /// Waits until thread `t` has finished the bands of `phase` of sweep
    /// `iter`. Returns false if the pipeline was poisoned: the caller must
    /// stop.
    #[must_use]
    fn wait(&self, t: usize, phase: usize, iter: u32) -> bool {
        let count = &self.done[t][phase].0;
        self.parking.wait_until(|| {
            count.load(Ordering::SeqCst) >= iter || self.poisoned.load(Ordering::SeqCst)
        });
        !self.poisoned.load(Ordering::SeqCst)
    }

    /// Lets every waiting thread through, now and at every later wait.
    fn poison(&self) {
        self.poisoned.store(true, Ordering::SeqCst);
        self.parking.wake();
    }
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
fn solve_bands_in_turn(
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
struct BandedStep<'a> {
    pass: StepPass,
    rows: RowsView,
    view: BodyView,
    n_bodies: usize,
    band_ends: &'a [usize],
    owned: &'a [[(u32, u32); 2]],
    /// Sums of pair `p`'s slots of kind `kind` at `kind * k + p`.
    body_sums: Vec<Mutex<StepSums>>,
    /// Sums of band `b`'s rows at `b`, the seam's last.
    row_sums: Vec<Mutex<StepSums>>,
}

impl<'a> BandedStep<'a> {
    fn new(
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
    fn bands<'s>(&'s self, share: &'s Share) -> impl Iterator<Item = (usize, (usize, usize))> + 's {
        let seam = share.seam.then_some(self.band_ends.len());
        (2 * share.pairs.start..2 * share.pairs.end)
            .chain(seam)
            .map(|b| (b, band_rows(self.band_ends, self.rows.len, b)))
    }

    /// The body slot ranges of `share`'s pairs, each with its place in
    /// `body_sums` (pair `p`'s range of kind `kind` at `kind * k + p`).
    fn slot_ranges<'s>(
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
    unsafe fn slots_mut<'s>(&self, (lo, hi): (usize, usize)) -> &'s mut [SolverBody] {
        unsafe { std::slice::from_raw_parts_mut(self.view.at(lo as u32), hi - lo) }
    }

    /// Keeps `share`'s rows and slots in `slot`.
    ///
    /// SAFETY: between sweeps; no other thread touches these rows and
    /// slots meanwhile.
    unsafe fn keep(&self, slot: Slot, share: &Share) {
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
    unsafe fn sum(&self, share: &Share, s: &SolveSettings) {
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
    fn coefficients(&self) -> Option<[f64; 2]> {
        let parts = self.body_sums.iter().chain(&self.row_sums);
        StepSums::total(parts.map(|x| *x.lock().unwrap())).coefficients()
    }

    /// Moves `share`'s rows and slots by the step `c`.
    ///
    /// SAFETY: as for [`BandedStep::keep`].
    unsafe fn update(&self, c: [f64; 2], share: &Share) {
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
struct Share {
    pairs: std::ops::Range<usize>,
    seam: bool,
}

/// Rows `lo..hi` of band `b`, or of the seam when `b` is the band count.
fn band_rows(band_ends: &[usize], n_rows: usize, b: usize) -> (usize, usize) {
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
fn sweep_rows(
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
struct BandLayout<'a> {
    ends: &'a [usize],
    shared_slots: &'a [(u32, u32)],
    pair_slots: &'a [[(u32, u32); 2]],
}

/// Asks for the cache line of `p` with the intent to write it (a hint: no
/// effect on any result).
#[inline(always)]
fn prefetch_for_write(p: *const SolverBody) {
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
fn solve_parallel(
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
    pool.in_place_scope(|scope| {
        for t in 1..threads {
            let worker = &worker;
            scope.spawn(move |_| worker(t));
        }
        worker(0);
    });
    result.into_inner().unwrap()
}

#[cfg(test)]
mod tests {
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
                let mut slots: Vec<u32> =
                    rows0[k..k + 4].iter().flat_map(|c| [c.bi, c.bj]).collect();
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
                let mut slots: Vec<u32> =
                    rows0[k..k + 4].iter().flat_map(|c| [c.bi, c.bj]).collect();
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
}
