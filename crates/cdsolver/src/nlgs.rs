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
//! The solver owns its rows, laid out contiguously in sweep order, so the
//! hot loop streams memory; body velocities are packed per body with a
//! zero-velocity sentinel body for walls, so the loop has no branch.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;

use rand::Rng;
use rand_pcg::Pcg64;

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
}

/// Number of blocks interleaved by the `Interleaved` order: consecutive
/// updates are a sixteenth of the contact list apart.
const INTERLEAVE_BLOCKS: usize = 16;

/// A slot of the solver bodies that holds no world body (a zero body that
/// keeps two strips' bodies off each other's cache lines).
pub const PADDING: u32 = u32::MAX;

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
    /// With threads: rows `strip_ends[s-1]..strip_ends[s]` are strip `s`'s
    /// interior; the rows after the last end are the seam.
    pub strip_ends: Vec<usize>,
    /// The thread pool of the parallel sweep (None: sequential).
    pub pool: Option<rayon::ThreadPool>,
}

impl Nlgs {
    /// The sweep order for `n` contacts: a permutation of key-order indices.
    pub fn make_order(&mut self, n: usize, order: SweepOrder, rng: &mut Pcg64) {
        self.order.clear();
        match order {
            SweepOrder::Natural => self.order.extend(0..n as u32),
            SweepOrder::Interleaved | SweepOrder::ForwardBackward => {
                let blocks = INTERLEAVE_BLOCKS.min(n.max(1));
                let block_len = n.div_ceil(blocks);
                for k in 0..block_len {
                    for b in 0..blocks {
                        let idx = b * block_len + k;
                        if idx < n {
                            self.order.push(idx as u32);
                        }
                    }
                }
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

    /// Applies the rows' current impulses to the velocities (the warm start):
    /// must be done before the first sweep, or the packing creeps.
    pub fn apply_impulses(&mut self) {
        for c in &self.rows {
            let rn = c.rn_shifted - c.cohesion_impulse;
            push_impulse(c, &mut self.bodies, rn, c.rt);
        }
    }

    /// Runs the NLGS loop on the solver bodies.
    pub fn solve(&mut self, s: &SolveSettings) -> SolveStats {
        assert!(self
            .rows
            .iter()
            .all(|c| (c.bi.max(c.bj) as usize) < self.bodies.len()));
        let vel = &mut self.bodies[..];
        let mut stats = SolveStats {
            converged: true,
            ..Default::default()
        };
        if self.rows.is_empty() {
            return stats;
        }
        if let Some(pool) = &self.pool {
            if self.strip_ends.len() > 1 {
                return solve_parallel(&mut self.rows, vel, &self.strip_ends, s, pool);
            }
        }
        stats.converged = false;
        let mut iter = 0u32;
        while iter < s.max_iterations {
            iter += 1;
            let backward = s.order == SweepOrder::ForwardBackward && iter.is_multiple_of(2);
            if is_check_pass(iter, s) {
                let acc = sweep::<true>(&mut self.rows, vel, s, backward);
                if decide(&acc, self.rows.len(), s, &mut stats) {
                    break;
                }
            } else {
                sweep::<false>(&mut self.rows, vel, s, backward);
            }
        }
        stats.iterations = iter;
        stats
    }

    /// u~_n of row `k` from the final velocities (for the bond decision).
    pub fn final_normal_velocity(&self, k: usize) -> f64 {
        let c = &self.rows[k];
        let (un, _) = local_velocity(c, &self.bodies);
        un + c.shift_n
    }
}

/// Whether sweep `iter` (from 1) is a check pass: after the first sweep,
/// so that a warm-started quasi-static step stops at once, then every
/// `check_interval` sweeps, and at the cap.
#[inline]
fn is_check_pass(iter: u32, s: &SolveSettings) -> bool {
    iter == 1 || iter.is_multiple_of(s.check_interval) || iter == s.max_iterations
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
/// view comes from an exclusive borrow. In the parallel sweep, threads only
/// write the movable bodies of their own strip (writes to immovable bodies,
/// shared by every strip, are skipped: `GUARD`), and read only those and
/// immovable ones, so no two threads touch the same memory.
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
    fn push<const GUARD: bool>(self, i: u32, px: f64, py: f64, dt: f64) {
        let b = unsafe { &mut *self.ptr.add(i as usize) };
        if GUARD && b.inv_mass == 0.0 {
            return;
        }
        b.vx += px * b.inv_mass;
        b.vy += py * b.inv_mass;
        b.rim -= 2.0 * dt * b.inv_mass;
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

#[inline(always)]
fn local_velocity_view(c: &SolverContact, b: BodyView) -> (f64, f64) {
    let (bi, bj) = (b.get(c.bi), b.get(c.bj));
    let dvx = bi.vx - bj.vx;
    let dvy = bi.vy - bj.vy;
    // t = n turned by +90 degrees; a spin w at the contact point -r n moves it by -w r t.
    let un = dvx * c.nx + dvy * c.ny;
    let ut = -dvx * c.ny + dvy * c.nx - bi.rim - bj.rim;
    (un, ut)
}

#[inline(always)]
fn local_velocity(c: &SolverContact, b: &[SolverBody]) -> (f64, f64) {
    assert!((c.bi.max(c.bj) as usize) < b.len());
    local_velocity_view(
        c,
        BodyView {
            ptr: b.as_ptr() as *mut SolverBody,
        },
    )
}

#[inline(always)]
fn push_impulse_view<const GUARD: bool>(c: &SolverContact, b: BodyView, dn: f64, dt: f64) {
    // P = dn n + dt t on body i, -P on body j; both rims by -r^2 dt / I = -2 dt / m.
    let px = dn * c.nx - dt * c.ny;
    let py = dn * c.ny + dt * c.nx;
    b.push::<GUARD>(c.bi, px, py, dt);
    b.push::<GUARD>(c.bj, -px, -py, dt);
}

fn push_impulse(c: &SolverContact, b: &mut [SolverBody], dn: f64, dt: f64) {
    assert!((c.bi.max(c.bj) as usize) < b.len() && c.bi != c.bj);
    push_impulse_view::<false>(
        c,
        BodyView {
            ptr: b.as_mut_ptr(),
        },
        dn,
        dt,
    );
}

/// Loop constants, hoisted out of the settings so the hot loop keeps them in registers.
#[derive(Clone, Copy)]
struct Hot {
    friction: f64,
    relaxation: f64,
}

#[inline(always)]
fn update<const CHECK: bool, const RELAX: bool, const SHIFTED: bool, const GUARD: bool>(
    c: &mut SolverContact,
    b: BodyView,
    s: Hot,
    acc: &mut CheckAcc,
) {
    // A compile-time cone, so the bound has no branch in the hot loop.
    let cone = if SHIFTED {
        FrictionCone::Shifted
    } else {
        FrictionCone::Unshifted
    };
    let (un, ut) = local_velocity_view(c, b);
    let inv_nn = c.inv_w_nn;
    let (mut rn, mut rt) = solve_local(
        c.rn_shifted,
        c.rt,
        un + c.shift_n,
        ut,
        inv_nn,
        inv_nn * (1.0 / 3.0),
        s.friction,
        c.cohesion_impulse,
        cone,
    );
    if RELAX {
        let w = s.relaxation;
        rn = max((1.0 - w) * c.rn_shifted + w * rn, 0.0);
        let bound = friction_bound(rn, c.cohesion_impulse, s.friction, cone);
        rt = min(max((1.0 - w) * c.rt + w * rt, -bound), bound);
    }
    let dn = rn - c.rn_shifted;
    let dt = rt - c.rt;
    c.rn_shifted = rn;
    c.rt = rt;
    push_impulse_view::<GUARD>(c, b, dn, dt);
    if CHECK {
        // Local velocities W dR and W R, with W_nn = 1 / inv_nn and W_tt = 3 W_nn.
        let w_nn = 1.0 / inv_nn;
        let dwn = w_nn * dn;
        let dwt = 3.0 * w_nn * dt;
        let d2 = dwn * dwn + dwt * dwt;
        acc.sum_dw2 += d2;
        acc.max_dw2 = max(acc.max_dw2, d2);
        let wrn = w_nn * (rn - c.cohesion_impulse);
        let wrt = 3.0 * w_nn * rt;
        acc.sum_wr2 += wrn * wrn + wrt * wrt;
    }
}

fn sweep<const CHECK: bool>(
    rows: &mut [SolverContact],
    vel: &mut [SolverBody],
    s: &SolveSettings,
    backward: bool,
) -> CheckAcc {
    let view = BodyView {
        ptr: vel.as_mut_ptr(),
    };
    sweep_view::<CHECK, false>(rows, view, s, backward)
}

/// One sweep over `rows` through a body view (dispatch on the compile-time variants).
fn sweep_view<const CHECK: bool, const GUARD: bool>(
    rows: &mut [SolverContact],
    view: BodyView,
    s: &SolveSettings,
    backward: bool,
) -> CheckAcc {
    let hot = Hot {
        friction: s.friction,
        relaxation: s.relaxation,
    };
    let shifted = s.cone == FrictionCone::Shifted;
    match (s.relaxation != 1.0, shifted) {
        (false, true) => sweep_with::<CHECK, false, true, GUARD>(rows, view, hot, backward),
        (false, false) => sweep_with::<CHECK, false, false, GUARD>(rows, view, hot, backward),
        (true, true) => sweep_with::<CHECK, true, true, GUARD>(rows, view, hot, backward),
        (true, false) => sweep_with::<CHECK, true, false, GUARD>(rows, view, hot, backward),
    }
}

#[inline(always)]
fn sweep_with<const CHECK: bool, const RELAX: bool, const SHIFTED: bool, const GUARD: bool>(
    rows: &mut [SolverContact],
    view: BodyView,
    s: Hot,
    backward: bool,
) -> CheckAcc {
    let mut acc = CheckAcc::default();
    if backward {
        for c in rows.iter_mut().rev() {
            update::<CHECK, RELAX, SHIFTED, GUARD>(c, view, s, &mut acc);
        }
    } else {
        for c in rows.iter_mut() {
            update::<CHECK, RELAX, SHIFTED, GUARD>(c, view, s, &mut acc);
        }
    }
    acc
}

/// A spinning barrier: sweeps last tens of microseconds, less than waking a
/// sleeping thread costs, so the strip threads wait by spinning (yielding
/// after a while, in case the machine is oversubscribed).
struct SpinBarrier {
    n: usize,
    count: AtomicUsize,
    generation: AtomicUsize,
}

impl SpinBarrier {
    fn wait(&self) {
        let g = self.generation.load(Ordering::Acquire);
        if self.count.fetch_add(1, Ordering::AcqRel) + 1 == self.n {
            self.count.store(0, Ordering::Relaxed);
            self.generation.fetch_add(1, Ordering::AcqRel);
        } else {
            let mut spins = 0u32;
            while self.generation.load(Ordering::Acquire) == g {
                spins += 1;
                if spins < 20_000 {
                    std::hint::spin_loop();
                } else {
                    std::thread::yield_now();
                }
            }
        }
    }
}

/// Rows shared by the strip threads, each taking its own disjoint range.
#[derive(Clone, Copy)]
struct RowsPtr(*mut SolverContact);
unsafe impl Send for RowsPtr {}
unsafe impl Sync for RowsPtr {}

impl RowsPtr {
    /// SAFETY: the caller guarantees that no other thread uses these rows meanwhile.
    #[allow(clippy::mut_from_ref)]
    unsafe fn rows<'a>(self, start: usize, end: usize) -> &'a mut [SolverContact] {
        unsafe { std::slice::from_raw_parts_mut(self.0.add(start), end - start) }
    }
}

/// The parallel NLGS: one thread per strip for the whole solve (rayon
/// scope on the world's pool). Each sweep: every thread sweeps its strip's
/// interior rows (they own the strip's movable bodies), a barrier, thread
/// 0 sweeps the seam rows and, on check passes, combines the partial sums
/// in strip order and decides; a barrier. The arithmetic depends only on
/// the partition (the thread count), never on the schedule.
fn solve_parallel(
    rows: &mut [SolverContact],
    bodies: &mut [SolverBody],
    strip_ends: &[usize],
    s: &SolveSettings,
    pool: &rayon::ThreadPool,
) -> SolveStats {
    let k = strip_ends.len();
    let n_rows = rows.len();
    let ranges: Vec<(usize, usize)> = (0..k)
        .map(|t| (if t == 0 { 0 } else { strip_ends[t - 1] }, strip_ends[t]))
        .collect();
    let seam = (strip_ends[k - 1], n_rows);
    let rows_ptr = RowsPtr(rows.as_mut_ptr());
    let view = BodyView {
        ptr: bodies.as_mut_ptr(),
    };
    let barrier = SpinBarrier {
        n: k,
        count: AtomicUsize::new(0),
        generation: AtomicUsize::new(0),
    };
    let stop = AtomicBool::new(false);
    let partial: Vec<Mutex<CheckAcc>> = (0..k).map(|_| Mutex::new(CheckAcc::default())).collect();
    let result = Mutex::new(SolveStats::default());
    let worker = |t: usize| {
        let (start, end) = ranges[t];
        // SAFETY: the strips' row ranges are disjoint; the seam is swept by
        // thread 0 only while the others wait at the barrier.
        let mine = unsafe { rows_ptr.rows(start, end) };
        let mut stats = SolveStats::default();
        let mut iter = 0u32;
        while iter < s.max_iterations {
            iter += 1;
            let backward = s.order == SweepOrder::ForwardBackward && iter.is_multiple_of(2);
            let check = is_check_pass(iter, s);
            let acc = if check {
                sweep_view::<true, true>(mine, view, s, backward)
            } else {
                sweep_view::<false, true>(mine, view, s, backward)
            };
            *partial[t].lock().unwrap() = acc;
            barrier.wait();
            if t == 0 {
                let seam_rows = unsafe {
                    std::slice::from_raw_parts_mut(rows_ptr.0.add(seam.0), seam.1 - seam.0)
                };
                let seam_acc = if check {
                    sweep_view::<true, false>(seam_rows, view, s, backward)
                } else {
                    sweep_view::<false, false>(seam_rows, view, s, backward)
                };
                if check {
                    let mut total = CheckAcc::default();
                    for p in partial
                        .iter()
                        .map(|m| *m.lock().unwrap())
                        .chain(std::iter::once(seam_acc))
                    {
                        total.sum_dw2 += p.sum_dw2;
                        total.max_dw2 = total.max_dw2.max(p.max_dw2);
                        total.sum_wr2 += p.sum_wr2;
                    }
                    if decide(&total, n_rows, s, &mut stats) {
                        stop.store(true, Ordering::Release);
                    }
                }
                stats.iterations = iter;
                *result.lock().unwrap() = stats;
            }
            barrier.wait();
            if stop.load(Ordering::Acquire) {
                break;
            }
        }
    };
    pool.scope(|scope| {
        for t in 1..k {
            let worker = &worker;
            scope.spawn(move |_| worker(t));
        }
        worker(0);
    });
    result.into_inner().unwrap()
}
