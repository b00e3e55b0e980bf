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
//!
//! ## Where things are
//! * `mod.rs`: [`Nlgs`] and its [`Nlgs::solve`] (the warm start, then the
//!   sweeps on one thread, or the banded solve), the settings and stats;
//! * `rows.rs`: the rows and bodies as the sweeps read them, their raw
//!   views, the marks of consecutive rows that share no body;
//! * `update.rs`: one contact's update (the local problem, solved
//!   exactly), for one row, a pair in an SSE2 register, four rows in AVX;
//! * `sweep.rs`: a sweep over a walk of rows (singles, pairs, quads), the
//!   warm start, the four-row switch;
//! * `check.rs`: the check pass ('QM/16') and its decision;
//! * `parallel.rs`: the banded solve, on threads or in turn (same bits),
//!   and each thread's copy of the immovable bodies;
//! * `sync.rs`: the spinning barrier and the pipeline the band threads
//!   wait at;
//! * `tests.rs`: the unit tests (the bits of every sweep variant, the
//!   parallel schedules, the waits).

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

mod check;
mod parallel;
mod rows;
mod sweep;
mod sync;
mod update;

// The parts of the solver share one namespace: each `use super::*`.
use self::check::*;
use self::parallel::*;
use self::rows::*;
use self::sweep::*;
use self::sync::*;
use self::update::*;

pub use self::parallel::{private_immovables, set_two_barriers_per_sweep};
pub use self::rows::{RowArrays, SolverBody, SolverContact, PADDING, PADDING_SLOTS};
pub use self::sweep::{four_row_updates, set_four_row_updates};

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
    /// Run the solve's set-up (row arrays, pair marks) on the calling
    /// thread alone, not in parts on the pool: the same bits (the world's
    /// [`crate::fork::StagePlan`] decides).
    pub serial_setup: bool,
    /// The wall time of the last solve's set-up, before the sweeps, in
    /// seconds: what the world's stage plan weighs with its own stages.
    pub setup_seconds: f64,
    /// Sweep the bands in turn on the calling thread, though a pool is
    /// there: the same bits as the band threads (the world's sweep plan,
    /// a [`crate::fork::StagePlan`], decides).
    pub serial_sweeps: bool,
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

    /// The pool the stages around the sweeps split their parts on: none
    /// at one thread, or when running them on the calling thread is faster
    /// here (`serial_setup`, the world's [`crate::fork::StagePlan`]).
    pub(crate) fn stage_pool(&self) -> Option<&rayon::ThreadPool> {
        self.pool.as_ref().filter(|_| !self.serial_setup)
    }

    /// Runs the NLGS loop on the solver bodies, from the rows' impulses
    /// (pushed to the bodies first, the warm start).
    pub fn solve(&mut self, s: &SolveSettings) -> SolveStats {
        let setup = std::time::Instant::now();
        self.setup_seconds = 0.0;
        let pool = self.pool.as_ref().filter(|_| !self.serial_setup);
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
        self.setup_seconds = setup.elapsed().as_secs_f64();
        let anderson = &mut self.anderson;
        let energy = &mut self.energy;
        if self.band_ends.len() >= 2 {
            let stats = match self.pool.as_ref().filter(|_| !self.serial_sweeps) {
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

#[cfg(test)]
mod tests;
