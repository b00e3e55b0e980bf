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
//! On with `energy_interval = 5, anderson_depth = 0` (off by default).
//! Against Anderson mixing (depth 2 every 4 sweeps, the default) on 100
//! steps of the reference collapse: 90.7 -> 54.6 sweeps per step at B = 0,
//! 121.7 -> 62.4 at B = 30; over the study's collapses 38 % fewer sweeps
//! and 1.18x less time, but its deposits took 34 % more steps to come to
//! rest (BENCHMARKS.md, "Session 13: the energy step"). The sums
//! are taken in slot and row order on one thread, so the bits do not
//! depend on the threads executing a solve. Guards (see the constants):
//! no step along rounding noise, the newer increment alone when the two
//! are parallel, a cap on the coefficients, and no more steps in a solve
//! that stalls.

use crate::nlgs::SolverBody;
use crate::params::FrictionCone;

/// The impulses and body velocities after one sweep.
#[derive(Default)]
struct Snapshot {
    rn: Vec<f64>,
    rt: Vec<f64>,
    bodies: Vec<SolverBody>,
}

impl Snapshot {
    fn take(&mut self, rn: &[f64], rt: &[f64], bodies: &[SolverBody]) {
        for (to, from) in [(&mut self.rn, rn), (&mut self.rt, rt)] {
            to.clear();
            to.extend_from_slice(from);
        }
        self.bodies.clear();
        self.bodies.extend_from_slice(bodies);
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
    /// Keeps the state before a sweep in `slot` (see [`Schedule::keeps_before`]).
    pub fn keep(&mut self, slot: Slot, rn: &[f64], rt: &[f64], bodies: &[SolverBody]) {
        match slot {
            Slot::Older => &mut self.older,
            Slot::Newer => &mut self.newer,
        }
        .take(rn, rt, bodies);
    }

    /// The step after a sweep: `rn`, `rt` and `bodies` are the state it
    /// left, the two kept states those of the sweeps before.
    pub fn step(
        &mut self,
        rows: &StepRows,
        rn: &mut [f64],
        rt: &mut [f64],
        bodies: &mut [SolverBody],
        friction: f64,
        cone: FrictionCone,
    ) {
        let (a, b) = (&self.older, &self.newer);
        let n = rn.len();
        assert!(rt.len() == n && a.rn.len() == n && b.rn.len() == n);
        assert!(rows.bi.len() == n && rows.shift_n.len() == n && rows.cohesion.len() == n);
        assert!(a.bodies.len() == bodies.len() && b.bodies.len() == bodies.len());
        // g[x][y] = D'_x^T W D_y, h[x] = D'_x^T u; increment 0 the newer.
        let mut g = [[0.0f64; 2]; 2];
        let mut h = [0.0f64; 2];
        for ((v, vb), va) in bodies.iter().zip(&b.bodies).zip(&a.bodies) {
            if v.inv_mass == 0.0 {
                continue;
            }
            let m = 1.0 / v.inv_mass;
            let d = [
                [v.vx - vb.vx, v.vy - vb.vy, v.rim - vb.rim],
                [vb.vx - va.vx, vb.vy - va.vy, vb.rim - va.rim],
            ];
            // The rim velocity w = omega r of a disk carries I / r^2 = m / 2.
            let dot =
                |x: &[f64; 3], y: [f64; 3]| m * (x[0] * y[0] + x[1] * y[1] + 0.5 * x[2] * y[2]);
            for x in 0..2 {
                for y in x..2 {
                    g[x][y] += dot(&d[x], d[y]);
                }
                h[x] += dot(&d[x], [v.vx, v.vy, v.rim]);
            }
        }
        g[1][0] = g[0][1];
        // The largest impulse and the largest change of the last sweep.
        let (mut largest, mut moved) = (0.0f64, 0.0f64);
        for k in 0..n {
            let dn = [rn[k] - b.rn[k], b.rn[k] - a.rn[k]];
            largest = largest.max(rn[k].abs()).max(rt[k].abs());
            moved = moved.max(dn[0].abs()).max((rt[k] - b.rt[k]).abs());
            h[0] += dn[0] * rows.shift_n[k];
            h[1] += dn[1] * rows.shift_n[k];
            let bound = match cone {
                FrictionCone::Shifted => friction * rn[k],
                FrictionCone::Unshifted => friction * (rn[k] - rows.cohesion[k]).max(0.0),
            };
            if !(rn[k] > 0.0 && rt[k].abs() >= bound * (1.0 - 1e-12)) {
                continue;
            }
            // Sliding: its tangential terms leave the test.
            let (i, j) = (rows.bi[k] as usize, rows.bj[k] as usize);
            let (nx, ny) = (rows.nx[k], rows.ny[k]);
            let ut = |s: &[SolverBody]| {
                let (p, q) = (&s[i], &s[j]);
                -(p.vx - q.vx) * ny + (p.vy - q.vy) * nx - p.rim - q.rim
            };
            let (u, ub, ua) = (ut(bodies), ut(&b.bodies), ut(&a.bodies));
            let du = [u - ub, ub - ua];
            let dt = [rt[k] - b.rt[k], b.rt[k] - a.rt[k]];
            for x in 0..2 {
                for y in 0..2 {
                    g[x][y] -= dt[x] * du[y];
                }
                h[x] -= dt[x] * u;
            }
        }
        if moved <= NOISE * largest || !moved.is_finite() {
            return; // at rest: the increments are rounding noise
        }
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
            return; // no increment at all
        }
        let size = c[0].abs().max(c[1].abs());
        if size > MAX_COEFFICIENT {
            c = c.map(|x| x * (MAX_COEFFICIENT / size));
        }
        for (r, (rb, ra)) in [(&mut *rn, (&b.rn, &a.rn)), (&mut *rt, (&b.rt, &a.rt))] {
            for ((x, &xb), &xa) in r.iter_mut().zip(rb.iter()).zip(ra.iter()) {
                *x += c[0] * (*x - xb) + c[1] * (xb - xa);
            }
        }
        for ((v, vb), va) in bodies.iter_mut().zip(&b.bodies).zip(&a.bodies) {
            v.vx += c[0] * (v.vx - vb.vx) + c[1] * (vb.vx - va.vx);
            v.vy += c[0] * (v.vy - vb.vy) + c[1] * (vb.vy - va.vy);
            v.rim += c[0] * (v.rim - vb.rim) + c[1] * (vb.rim - va.rim);
        }
    }
}
