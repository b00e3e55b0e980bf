//! The energy step: an acceleration of the NLGS over its last two sweeps.
//!
//! Every `interval` sweeps the impulses move along the last two sweeps'
//! increments D = [R_g - R_(g-1), R_(g-1) - R_(g-2)], by the combination c
//! that makes the contact velocities orthogonal to those increments:
//!
//!   R <- R + D c,   (D'^T W D) c = -D'^T u(R),
//!
//! with W the Delassus operator and u(R) the contact velocities. That is a
//! Galerkin step on the linear problem of the contacts that stick; D' is D
//! but for the tangential components of the sliding contacts, set to zero
//! (Petrov-Galerkin): a sliding contact's equation is u_n = 0 with its
//! tangential impulse on the cone, not u_t = 0, and testing it on u_t would
//! pull it towards sticking (BENCHMARKS.md, "Session 11").
//!
//! Nothing of W is formed. The sweeps keep the body velocities consistent
//! with the impulses (v = v_free + M^-1 H^T R), so the velocity change of an
//! increment is dV = M^-1 H^T D, and the products are sums over the bodies:
//! D_a^T W D_b = dV_a^T M dV_b, D_a^T u = dV_a^T M v + D_a,n^T s, s the
//! normal velocity shift of each contact. Over immovable bodies (walls,
//! glued grains) H^T D is not M dV, but their velocities are zero, so
//! their terms of D^T H v vanish (were a wall ever to move, the step would
//! be slightly off: still an acceleration, the sweeps and the test
//! unchanged). Only the sliding contacts' tangential terms are gathered
//! row by row. The same
//! combination of the snapshots' body velocities is then exactly the
//! velocity of the new impulses, as for Anderson mixing; a new impulse may
//! leave its cone, and the next sweep projects it (a solve ends on a sweep).
//!
//! The default acceleration (`energy_interval = 5, anderson_depth = 0`)
//! since session 14. Against Anderson mixing (depth 2 every 4 sweeps, the
//! default before) on 100 steps of the reference collapse: 90.7 -> 54.6
//! sweeps per step at B = 0, 121.7 -> 62.4 at B = 30; over the study's
//! collapses 38 % fewer sweeps and 1.22x less time (its passes in
//! lanes); deposits come to rest in as many steps over 23 seeds, with
//! 8-36 % fewer sweeps each (BENCHMARKS.md, "Session 13: the energy
//! step" and "Session 14"). A sequential
//! solve sums over the bodies, then the rows, in order. A banded solve
//! (threads > 1) keeps, sums and moves each band's rows and each pair of
//! bands' body slots on the thread that sweeps them, and adds the sums in
//! one order ([`StepPass`], `BandedStep` in `nlgs/parallel.rs`), so the bits do not
//! depend on how many threads execute it. Guards (see the constants):
//! no step along rounding noise, the newer increment alone when the two
//! are parallel, a cap on the coefficients, and no more steps in a solve
//! that stalls.

use crate::nlgs::SolverBody;
use crate::params::FrictionCone;

#[cfg(target_arch = "x86_64")]
mod avx;

/// The impulses and body velocities after one sweep.
#[derive(Default)]
struct Snapshot {
    rn: Vec<f64>,
    rt: Vec<f64>,
    bodies: Vec<SolverBody>,
}

impl Snapshot {
    fn size(&mut self, n: usize, n_bodies: usize) {
        self.rn.resize(n, 0.0);
        self.rt.resize(n, 0.0);
        self.bodies.resize(n_bodies, SolverBody::default());
    }
}

/// A check that has not cut the residual by this factor since the best one
/// counts as no progress; after `STALL_CHECKS` of them in a row the energy
/// steps stop for the rest of the solve (the plain NLGS converges).
const PROGRESS: f64 = 0.9;
const STALL_CHECKS: u32 = 5;

/// Relative Tikhonov term of the 2 x 2 system (two parallel increments).
const REGULARISATION: f64 = 1e-12;

/// Increments no larger than this fraction of the impulses are rounding
/// noise (a packing at rest): their directions mean nothing, and a step
/// along them, with coefficients of 1e15 and more, blew a deposit up.
const NOISE: f64 = 1e-10;

/// Two increments this close to parallel (det G <= this g00 g11) make the
/// 2 x 2 system singular: the step then goes along the newer one alone.
const PARALLEL: f64 = 1e-8;

/// Largest coefficient of a step (a larger one is scaled down to it). In
/// the slow tail of a solve the steps extrapolate the last increment by
/// up to about 50; this only stops a runaway step.
const MAX_COEFFICIENT: f64 = 100.0;

/// Independent partial sums of the step's passes (see [`sum_lanes`]).
const LANES: usize = 4;

/// Item k of `from..n` (`from` a multiple of LANES) into lane k % LANES,
/// in steps of LANES so that each lane stays in registers.
#[inline(always)]
fn in_lanes<const F: usize>(
    from: usize,
    n: usize,
    lanes: &mut [[f64; F]; LANES],
    mut item: impl FnMut(&mut [f64; F], usize),
) {
    debug_assert!(from.is_multiple_of(LANES) && from <= n);
    let whole = n - n % LANES;
    for k0 in (from..whole).step_by(LANES) {
        for (l, lane) in lanes.iter_mut().enumerate() {
            item(lane, k0 + l);
        }
    }
    for (lane, k) in lanes.iter_mut().zip(whole.max(from)..n) {
        item(lane, k);
    }
}

/// Whether this thread must take the scalar passes (a test's switch).
#[cfg(all(not(test), target_arch = "x86_64"))]
#[inline(always)]
fn scalar_here() -> bool {
    false
}
#[cfg(all(test, target_arch = "x86_64"))]
use tests::scalar_here;

/// `$avx` (an unsafe call into [`avx`]) where the processor has AVX and
/// four-row updates are on ([`crate::nlgs::four_row_updates`]), `$scalar`
/// otherwise: the same bits either way.
macro_rules! avx_or {
    ($avx:expr, $scalar:expr) => {{
        #[cfg(target_arch = "x86_64")]
        let value = if crate::nlgs::four_row_updates() && !scalar_here() {
            // SAFETY: AVX is available.
            unsafe { $avx }
        } else {
            $scalar
        };
        #[cfg(not(target_arch = "x86_64"))]
        let value = $scalar;
        value
    }};
}

/// The lanes' partial sums, added in one fixed order.
fn sum_lanes<const F: usize>(lanes: &[[f64; F]; LANES]) -> [f64; F] {
    std::array::from_fn(|f| (lanes[0][f] + lanes[1][f]) + (lanes[2][f] + lanes[3][f]))
}

/// What the step reads of the rows besides their impulses (sweep order).
pub struct StepRows<'a> {
    pub bi: &'a [u32],
    pub bj: &'a [u32],
    pub nx: &'a [f64],
    pub ny: &'a [f64],
    pub shift_n: &'a [f64],
    pub cohesion: &'a [f64],
}

/// When a solve keeps states and takes steps: every thread of a parallel
/// solve holds its own copy, fed the same residuals, so all decide alike.
#[derive(Debug, Clone, Copy)]
pub struct Schedule {
    interval: u32,
    max_iterations: u32,
    best: f64,
    since_progress: u32,
    /// The steps stalled: the solve goes on with plain sweeps.
    pub gave_up: bool,
}

/// Which kept state (the older, after sweep g - 2, or the newer).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Slot {
    Older,
    Newer,
}

impl Schedule {
    /// A solve of at most `max_iterations` sweeps with a step every
    /// `interval` (>= 2) sweeps; None when `interval` is 0 (no steps).
    pub fn new(interval: u32, max_iterations: u32) -> Option<Schedule> {
        (interval > 0).then(|| {
            assert!(interval >= 2);
            Schedule {
                interval,
                max_iterations,
                best: f64::INFINITY,
                since_progress: 0,
                gave_up: false,
            }
        })
    }

    /// Whether the state must be kept before sweep `iter` (the state
    /// after sweep `iter - 1`), and where: the two states before a step.
    pub fn keeps_before(&self, iter: u32) -> Option<Slot> {
        let i = self.interval;
        let step = iter.next_multiple_of(i);
        if self.gave_up || step >= self.max_iterations || iter + 1 < i {
            return None;
        }
        match iter % i {
            0 => Some(Slot::Newer),
            r if r == i - 1 => Some(Slot::Older),
            _ => None,
        }
    }

    /// Whether a step follows sweep `iter` (never the last sweep a solve
    /// may do: a solve ends on a sweep).
    pub fn steps_after(&self, iter: u32) -> bool {
        !self.gave_up && iter.is_multiple_of(self.interval) && iter < self.max_iterations
    }

    /// Notes the residual of a check sweep that did not converge; the
    /// steps stop after `STALL_CHECKS` checks without progress.
    pub fn observe(&mut self, residual: f64) {
        if residual < PROGRESS * self.best {
            self.best = residual;
            self.since_progress = 0;
        } else {
            self.since_progress += 1;
            self.gave_up |= self.since_progress >= STALL_CHECKS;
        }
    }
}

/// The energy step's kept states, reused from solve to solve.
#[derive(Default)]
pub struct EnergyStep {
    /// The state after sweeps g - 2 and g - 1.
    older: Snapshot,
    newer: Snapshot,
}

impl EnergyStep {
    /// The kept states sized for a solve of `n` rows and `n_bodies` body
    /// slots, as raw parts that threads keep, sum and update by ranges.
    pub fn pass(&mut self, n: usize, n_bodies: usize) -> StepPass {
        self.older.size(n, n_bodies);
        self.newer.size(n, n_bodies);
        let parts =
            |s: &mut Snapshot| (s.rn.as_mut_ptr(), s.rt.as_mut_ptr(), s.bodies.as_mut_ptr());
        StepPass {
            n,
            n_bodies,
            older: parts(&mut self.older),
            newer: parts(&mut self.newer),
        }
    }

    /// Keeps the state before a sweep in `slot` (see [`Schedule::keeps_before`]).
    pub fn keep(&mut self, slot: Slot, rn: &[f64], rt: &[f64], bodies: &[SolverBody]) {
        let pass = self.pass(rn.len(), bodies.len());
        // SAFETY: the whole state, from an exclusive borrow of the kept states.
        unsafe {
            pass.keep_rows(slot, rn, rt, 0);
            pass.keep_bodies(slot, bodies, 0);
        }
    }

    /// The step after a sweep, on one thread: `rn`, `rt` and `bodies` are
    /// the state it left, the two kept states those of the sweeps before.
    /// The sums run over the bodies, then over the rows, in order.
    pub fn step(
        &mut self,
        rows: &StepRows,
        rn: &mut [f64],
        rt: &mut [f64],
        bodies: &mut [SolverBody],
        friction: f64,
        cone: FrictionCone,
    ) {
        let pass = self.pass(rn.len(), bodies.len());
        let mut sums = StepSums::default();
        // SAFETY: as in `keep`.
        unsafe {
            pass.body_sums(bodies, 0, &mut sums);
            pass.row_sums(rows, rn, rt, 0, bodies, friction, cone, &mut sums);
            if let Some(c) = sums.coefficients() {
                pass.update_rows(c, rn, rt, 0);
                pass.update_bodies(c, bodies, 0);
            }
        }
    }
}

/// What a step is solved from, summed over a range of bodies or rows:
/// `g[x][y] = D'_x^T W D_y` and `h[x] = D'_x^T u` (increment 0 the newer),
/// and the largest impulse and impulse change (the noise guard).
#[derive(Debug, Clone, Copy, Default)]
pub struct StepSums {
    g: [[f64; 2]; 2],
    h: [f64; 2],
    largest: f64,
    moved: f64,
}

impl StepSums {
    /// The sums of disjoint ranges, added in the order given (the one
    /// order, whichever threads summed them).
    pub fn total(parts: impl IntoIterator<Item = StepSums>) -> StepSums {
        parts
            .into_iter()
            .reduce(|a, b| StepSums {
                g: std::array::from_fn(|x| std::array::from_fn(|y| a.g[x][y] + b.g[x][y])),
                h: [a.h[0] + b.h[0], a.h[1] + b.h[1]],
                largest: a.largest.max(b.largest),
                moved: a.moved.max(b.moved),
            })
            .unwrap_or_default()
    }

    /// The step's coefficients c (None: no step, see the guards).
    pub fn coefficients(mut self) -> Option<[f64; 2]> {
        if self.moved <= NOISE * self.largest || !self.moved.is_finite() {
            return None; // at rest: the increments are rounding noise
        }
        let (g, h) = (&mut self.g, self.h);
        let shift = REGULARISATION * (g[0][0] + g[1][1]);
        g[0][0] += shift;
        g[1][1] += shift;
        let det = g[0][0] * g[1][1] - g[0][1] * g[1][0];
        let mut c = if det > PARALLEL * g[0][0] * g[1][1] {
            [
                (g[0][1] * h[1] - g[1][1] * h[0]) / det,
                (g[1][0] * h[0] - g[0][0] * h[1]) / det,
            ]
        } else {
            [-h[0] / g[0][0], 0.0]
        };
        if !(c[0].is_finite() && c[1].is_finite()) {
            return None; // no increment at all
        }
        let size = c[0].abs().max(c[1].abs());
        if size > MAX_COEFFICIENT {
            c = c.map(|x| x * (MAX_COEFFICIENT / size));
        }
        Some(c)
    }
}

/// The kept states of one solve as raw parts (see [`EnergyStep::pass`]),
/// so that threads can keep, sum and update disjoint ranges of rows and
/// body slots at once; valid until the next `pass`, `keep` or `step`.
#[derive(Clone, Copy)]
pub struct StepPass {
    n: usize,
    n_bodies: usize,
    older: (*mut f64, *mut f64, *mut SolverBody),
    newer: (*mut f64, *mut f64, *mut SolverBody),
}

unsafe impl Send for StepPass {}
unsafe impl Sync for StepPass {}

/// Elements `lo..lo + len` of the array at `p`.
///
/// SAFETY: `p` points to at least `lo + len` elements, and no thread
/// writes them while the slice lives.
unsafe fn part<'a, T>(p: *const T, lo: usize, len: usize) -> &'a [T] {
    unsafe { std::slice::from_raw_parts(p.add(lo), len) }
}

/// As [`part`], for writing (no other thread touches the elements).
#[allow(clippy::mut_from_ref)]
unsafe fn part_mut<'a, T>(p: *mut T, lo: usize, len: usize) -> &'a mut [T] {
    unsafe { std::slice::from_raw_parts_mut(p.add(lo), len) }
}

impl StepPass {
    fn state(&self, slot: Slot) -> (*mut f64, *mut f64, *mut SolverBody) {
        match slot {
            Slot::Older => self.older,
            Slot::Newer => self.newer,
        }
    }

    /// Keeps rows `lo..lo + rn.len()` of the impulses in `slot`.
    ///
    /// # Safety
    /// The rows lie within the pass's, and no other thread touches them in
    /// the kept states meanwhile.
    pub unsafe fn keep_rows(&self, slot: Slot, rn: &[f64], rt: &[f64], lo: usize) {
        let m = rn.len();
        assert!(rt.len() == m && lo + m <= self.n);
        let (to_n, to_t, _) = self.state(slot);
        unsafe {
            part_mut(to_n, lo, m).copy_from_slice(rn);
            part_mut(to_t, lo, m).copy_from_slice(rt);
        }
    }

    /// Keeps body slots `lo..lo + bodies.len()` in `slot`.
    ///
    /// # Safety
    /// As for [`StepPass::keep_rows`], for the slots.
    pub unsafe fn keep_bodies(&self, slot: Slot, bodies: &[SolverBody], lo: usize) {
        assert!(lo + bodies.len() <= self.n_bodies);
        let (_, _, to) = self.state(slot);
        unsafe { part_mut(to, lo, bodies.len()).copy_from_slice(bodies) };
    }

    /// Adds the body terms of slots `lo..lo + bodies.len()` to `sums`.
    ///
    /// # Safety
    /// The slots lie within the pass's; no thread writes them in the kept
    /// states meanwhile.
    pub unsafe fn body_sums(&self, bodies: &[SolverBody], lo: usize, sums: &mut StepSums) {
        let m = bodies.len();
        assert!(lo + m <= self.n_bodies);
        let (a, b) = unsafe { (part(self.older.2, lo, m), part(self.newer.2, lo, m)) };
        // Body k's terms go to lane k % LANES: independent chains of
        // additions, added in lane order at the end (one order for a range,
        // whichever thread sums it).
        let mut lanes = [[0.0f64; 5]; LANES]; // g00, g01, g11, h0, h1
        let body = |lane: &mut [f64; 5], k: usize| {
            let (v, vb, va) = (&bodies[k], &b[k], &a[k]);
            // Immovable bodies (1/m = 0) have no velocity and no terms.
            let mass = if v.inv_mass == 0.0 {
                0.0
            } else {
                1.0 / v.inv_mass
            };
            let d0 = [v.vx - vb.vx, v.vy - vb.vy, v.rim - vb.rim];
            let d1 = [vb.vx - va.vx, vb.vy - va.vy, vb.rim - va.rim];
            // The rim velocity w = omega r of a disk carries I / r^2 = m / 2.
            let dot =
                |x: [f64; 3], y: [f64; 3]| mass * (x[0] * y[0] + x[1] * y[1] + 0.5 * x[2] * y[2]);
            let vel = [v.vx, v.vy, v.rim];
            lane[0] += dot(d0, d0);
            lane[1] += dot(d0, d1);
            lane[2] += dot(d1, d1);
            lane[3] += dot(d0, vel);
            lane[4] += dot(d1, vel);
        };
        let from = avx_or!(avx::body_lanes(bodies, b, a, &mut lanes), 0);
        in_lanes(from, m, &mut lanes, body);
        let t = sum_lanes(&lanes);
        let (g, h) = (&mut sums.g, &mut sums.h);
        g[0][0] += t[0];
        g[0][1] += t[1];
        g[1][1] += t[2];
        h[0] += t[3];
        h[1] += t[4];
        g[1][0] = g[0][1];
    }

    /// Adds the row terms of rows `lo..lo + rn.len()` (`rows`, `rn`, `rt`
    /// those rows) to `sums`: the normal velocity shifts, and the sliding
    /// rows' tangential terms, which leave the test. `bodies` are all the
    /// solve's body slots.
    ///
    /// # Safety
    /// The rows lie within the pass's; no thread writes them, nor any body
    /// slot, in the solve or in the kept states meanwhile.
    #[allow(clippy::too_many_arguments)]
    pub unsafe fn row_sums(
        &self,
        rows: &StepRows,
        rn: &[f64],
        rt: &[f64],
        lo: usize,
        bodies: &[SolverBody],
        friction: f64,
        cone: FrictionCone,
        sums: &mut StepSums,
    ) {
        let n = rn.len();
        assert!(rt.len() == n && lo + n <= self.n && bodies.len() == self.n_bodies);
        assert!(rows.bi.len() == n && rows.bj.len() == n && rows.nx.len() == n);
        assert!(rows.ny.len() == n && rows.shift_n.len() == n && rows.cohesion.len() == n);
        let nb = self.n_bodies;
        let (a_rn, a_rt, a_bodies) = unsafe {
            let (rn, rt, bodies) = self.older;
            (part(rn, lo, n), part(rt, lo, n), part(bodies, 0, nb))
        };
        let (b_rn, b_rt, b_bodies) = unsafe {
            let (rn, rt, bodies) = self.newer;
            (part(rn, lo, n), part(rt, lo, n), part(bodies, 0, nb))
        };
        // Every row: the shift terms and the noise guard's extremes, row k
        // in lane k % LANES (no branch, no chain longer than n / LANES).
        let mut lanes = [[0.0f64; 4]; LANES]; // h0, h1, largest, moved
        let row = |lane: &mut [f64; 4], k: usize| {
            let dn = [rn[k] - b_rn[k], b_rn[k] - a_rn[k]];
            lane[0] += dn[0] * rows.shift_n[k];
            lane[1] += dn[1] * rows.shift_n[k];
            lane[2] = lane[2].max(rn[k].abs()).max(rt[k].abs());
            lane[3] = lane[3].max(dn[0].abs()).max((rt[k] - b_rt[k]).abs());
        };
        let from = avx_or!(
            avx::row_lanes([rn, rt], [b_rn, b_rt], a_rn, rows.shift_n, &mut lanes),
            0
        );
        in_lanes(from, n, &mut lanes, row);
        let t = sum_lanes(&lanes);
        sums.h[0] += t[0];
        sums.h[1] += t[1];
        let extreme = |i: usize| lanes.iter().fold(0.0f64, |m, l| m.max(l[i]));
        sums.largest = sums.largest.max(extreme(2));
        sums.moved = sums.moved.max(extreme(3));
        // The sliding rows, in row order: their tangential terms leave the
        // test.
        let (g, h) = (&mut sums.g, &mut sums.h);
        let sliding = |k: usize| {
            let bound = match cone {
                FrictionCone::Shifted => friction * rn[k],
                FrictionCone::Unshifted => friction * (rn[k] - rows.cohesion[k]).max(0.0),
            };
            // `&`, not `&&`: no branch.
            (rn[k] > 0.0) & (rt[k].abs() >= bound * (1.0 - 1e-12))
        };
        // Which rows of a block of 64 slide, without a branch per row (the
        // sliding rows lie at random), then those rows one by one.
        for first in (0..n).step_by(64) {
            let end = (first + 64).min(n);
            let scalar = || (first..end).fold(0u64, |m, k| m | (sliding(k) as u64) << (k - first));
            let mut mask = if end - first == 64 {
                avx_or!(
                    avx::sliding_block(rn, rt, rows.cohesion, friction, cone, first),
                    scalar()
                )
            } else {
                scalar()
            };
            while mask != 0 {
                let k = first + mask.trailing_zeros() as usize;
                mask &= mask - 1;
                let (i, j) = (rows.bi[k] as usize, rows.bj[k] as usize);
                let (nx, ny) = (rows.nx[k], rows.ny[k]);
                let ut = |s: &[SolverBody]| {
                    let (p, q) = (&s[i], &s[j]);
                    -(p.vx - q.vx) * ny + (p.vy - q.vy) * nx - p.rim - q.rim
                };
                let (u, ub, ua) = (ut(bodies), ut(b_bodies), ut(a_bodies));
                let du = [u - ub, ub - ua];
                let dt = [rt[k] - b_rt[k], b_rt[k] - a_rt[k]];
                for x in 0..2 {
                    for y in 0..2 {
                        g[x][y] -= dt[x] * du[y];
                    }
                    h[x] -= dt[x] * u;
                }
            }
        }
    }

    /// Moves rows `lo..lo + rn.len()` by the step `c`.
    ///
    /// # Safety
    /// As for [`StepPass::keep_rows`].
    pub unsafe fn update_rows(&self, c: [f64; 2], rn: &mut [f64], rt: &mut [f64], lo: usize) {
        let m = rn.len();
        assert!(rt.len() == m && lo + m <= self.n);
        let (older, newer) = unsafe {
            (
                [part(self.older.0, lo, m), part(self.older.1, lo, m)],
                [part(self.newer.0, lo, m), part(self.newer.1, lo, m)],
            )
        };
        for ((r, rb), ra) in [rn, rt].into_iter().zip(newer).zip(older) {
            let from = avx_or!(avx::update_lanes(c, r, rb, ra), 0);
            let rest = r[from..].iter_mut().zip(&rb[from..]).zip(&ra[from..]);
            for ((x, &xb), &xa) in rest {
                *x += c[0] * (*x - xb) + c[1] * (xb - xa);
            }
        }
    }

    /// Moves body slots `lo..lo + bodies.len()` by the step `c`: the same
    /// combination as the impulses, so the velocities stay theirs.
    ///
    /// # Safety
    /// As for [`StepPass::keep_bodies`].
    pub unsafe fn update_bodies(&self, c: [f64; 2], bodies: &mut [SolverBody], lo: usize) {
        let m = bodies.len();
        assert!(lo + m <= self.n_bodies);
        let (a, b) = unsafe { (part(self.older.2, lo, m), part(self.newer.2, lo, m)) };
        avx_or!(avx::update_body_lanes(c, bodies, b, a), {
            for ((v, vb), va) in bodies.iter_mut().zip(b).zip(a) {
                v.vx += c[0] * (v.vx - vb.vx) + c[1] * (vb.vx - va.vx);
                v.vy += c[0] * (v.vy - vb.vy) + c[1] * (vb.vy - va.vy);
                v.rim += c[0] * (v.rim - vb.rim) + c[1] * (vb.rim - va.rim);
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::cell::Cell;

    thread_local! {
        /// The scalar passes on this test's thread alone (the process-wide
        /// switch would reach the tests running beside it).
        static SCALAR: Cell<bool> = const { Cell::new(false) };
    }

    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    pub(super) fn scalar_here() -> bool {
        SCALAR.with(Cell::get)
    }

    /// bi, bj, nx, ny, shift_n, cohesion.
    type Rows = (Vec<u32>, Vec<u32>, Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>);

    /// A solve's state after a few sweeps, made up: `n` rows on `m` body
    /// slots (every seventh immovable), a third of the pressed rows on
    /// their cone, some rows open, some at -0.
    struct Made {
        rows: Rows,
        states: [(Vec<f64>, Vec<f64>, Vec<SolverBody>); 3],
    }

    fn made(n: usize, m: usize, seed: u64) -> Made {
        let mut x = seed;
        let mut next = move || {
            // xorshift64*: reproducible, no dependency.
            x ^= x >> 12;
            x ^= x << 25;
            x ^= x >> 27;
            (x.wrapping_mul(0x2545F4914F6CDD1D) >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut bi = Vec::new();
        let mut bj = Vec::new();
        let (mut nx, mut ny, mut shift, mut cohesion) = (vec![], vec![], vec![], vec![]);
        for k in 0..n {
            let i = (next() * m as f64) as u32 % m as u32;
            bi.push(i);
            bj.push((i + 1 + (next() * (m - 1) as f64) as u32) % m as u32);
            let a = next() * std::f64::consts::TAU;
            nx.push(a.cos());
            ny.push(a.sin());
            shift.push(if k % 5 == 0 { 0.0 } else { next() - 0.5 });
            cohesion.push(if k % 3 == 0 { 0.0 } else { 0.2 * next() });
        }
        let mut state = |scale: f64| {
            let mut rn = Vec::new();
            let mut rt = Vec::new();
            for k in 0..n {
                let r = match k % 11 {
                    0 => 0.0,
                    1 => -0.0,
                    2 => -0.1 * next(),
                    _ => scale * next(),
                };
                rn.push(r);
                // On the cone of friction 0.5 for a third of the rows.
                rt.push(if k % 3 == 1 {
                    0.5 * r
                } else {
                    (next() - 0.5) * r
                });
            }
            let bodies = (0..m)
                .map(|k| SolverBody {
                    vx: scale * (next() - 0.5),
                    vy: scale * (next() - 0.5),
                    rim: scale * (next() - 0.5),
                    inv_mass: if k % 7 == 3 { 0.0 } else { 1.0 + next() },
                })
                .collect::<Vec<_>>();
            (rn, rt, bodies)
        };
        let states = [state(1.0), state(1.1), state(1.25)];
        Made {
            rows: (bi, bj, nx, ny, shift, cohesion),
            states,
        }
    }

    /// The sums and the moved state of one energy step on `made`.
    fn step_on(made: &Made, cone: FrictionCone, scalar: bool) -> (String, Made) {
        SCALAR.with(|s| s.set(scalar));
        let (bi, bj, nx, ny, shift_n, cohesion) = &made.rows;
        let rows = StepRows {
            bi,
            bj,
            nx,
            ny,
            shift_n,
            cohesion,
        };
        let [older, newer, now] = &made.states;
        let mut energy = EnergyStep::default();
        energy.keep(Slot::Older, &older.0, &older.1, &older.2);
        energy.keep(Slot::Newer, &newer.0, &newer.1, &newer.2);
        let (mut rn, mut rt, mut bodies) = now.clone();
        let pass = energy.pass(rn.len(), bodies.len());
        let mut sums = StepSums::default();
        // SAFETY: this thread's own states.
        unsafe {
            pass.body_sums(&bodies, 0, &mut sums);
            pass.row_sums(&rows, &rn, &rt, 0, &bodies, 0.5, cone, &mut sums);
        }
        energy.step(&rows, &mut rn, &mut rt, &mut bodies, 0.5, cone);
        SCALAR.with(|s| s.set(false));
        let moved = Made {
            rows: made.rows.clone(),
            states: [older.clone(), newer.clone(), (rn, rt, bodies)],
        };
        (format!("{sums:?}"), moved)
    }

    fn bits(made: &Made) -> Vec<u64> {
        let (rn, rt, bodies) = &made.states[2];
        let body = bodies.iter().flat_map(|b| [b.vx, b.vy, b.rim, b.inv_mass]);
        rn.iter()
            .chain(rt)
            .copied()
            .chain(body)
            .map(f64::to_bits)
            .collect()
    }

    #[test]
    fn the_passes_in_four_lanes_give_the_scalar_bits() {
        if !crate::nlgs::four_row_updates() {
            eprintln!("no AVX here: only the scalar passes run");
        }
        // Row and body counts off and on the lanes' and the blocks' sizes.
        for (n, m) in [(1003, 257), (1024, 256), (61, 9), (3, 2)] {
            for cone in [FrictionCone::Shifted, FrictionCone::Unshifted] {
                let made = made(n, m, 7 + n as u64);
                let (sums, scalar) = step_on(&made, cone, true);
                let (sums4, lanes) = step_on(&made, cone, false);
                assert_eq!(sums, sums4, "n = {n}, m = {m}, {cone:?}");
                assert_eq!(bits(&scalar), bits(&lanes), "n = {n}, m = {m}, {cone:?}");
                // The step moved the state, so the comparison compared
                // something.
                assert_ne!(bits(&scalar), bits(&made), "n = {n}, {cone:?}: no step");
            }
        }
    }

    #[test]
    fn the_sliding_rows_are_found_alike() {
        // Both kinds of rows in every block, so the mask is not all ones
        // or all zeros, and the two tests agree row by row.
        let made = made(640, 100, 3);
        let (rn, rt, _) = &made.states[2];
        let cohesion = &made.rows.5;
        for cone in [FrictionCone::Shifted, FrictionCone::Unshifted] {
            for first in (0..640).step_by(64) {
                let scalar = (first..first + 64).fold(0u64, |mask, k| {
                    let bound = match cone {
                        FrictionCone::Shifted => 0.5 * rn[k],
                        FrictionCone::Unshifted => 0.5 * (rn[k] - cohesion[k]).max(0.0),
                    };
                    let sliding = (rn[k] > 0.0) & (rt[k].abs() >= bound * (1.0 - 1e-12));
                    mask | (sliding as u64) << (k - first)
                });
                assert!(
                    scalar != 0 && scalar != u64::MAX,
                    "block {first}: {scalar:x}"
                );
                #[cfg(target_arch = "x86_64")]
                if std::arch::is_x86_feature_detected!("avx") {
                    // SAFETY: AVX is available.
                    let lanes = unsafe { avx::sliding_block(rn, rt, cohesion, 0.5, cone, first) };
                    assert_eq!(lanes, scalar, "block {first}, {cone:?}");
                }
            }
        }
    }
}
