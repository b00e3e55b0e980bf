//! The nonlinear Gauss-Seidel (NLGS) solver of contact dynamics.
//!
//! Each sweep visits every contact, computes its local relative velocity
//! from the current body velocities, solves its 2x2 problem exactly (the
//! local Delassus block of two disks is diagonal) and pushes the change of
//! impulse to both bodies at once. Every `check_interval` sweeps, the sweep
//! is a check pass measuring the convergence in the manner of LMGC90's
//! 'QM/16' test: the quadratic mean of the local-velocity changes W dR over
//! the quadratic mean of the velocities W R the impulses produce must fall
//! below the tolerance, and the largest single change below 16.666 times it.
//!
//! The solver owns its rows, laid out contiguously in sweep order, so the
//! hot loop streams memory; body velocities are packed per body with a
//! zero-velocity sentinel body for walls, so the loop has no branch.

use rand::Rng;
use rand_pcg::Pcg64;

use crate::params::{FrictionCone, SweepOrder};

/// One contact as the solver sees it, in sweep order.
#[derive(Debug, Clone, Copy, Default)]
#[repr(C)]
pub struct SolverContact {
    pub bi: u32,
    pub bj: u32,
    pub nx: f64,
    pub ny: f64,
    pub ri: f64,
    pub rj: f64,
    /// 1/m of each body (0 for fixed bodies and walls).
    pub imi: f64,
    pub imj: f64,
    /// r/I of each body: the spin a unit tangential impulse gives.
    pub ki: f64,
    pub kj: f64,
    /// Local Delassus block, diagonal: W_nn and W_tt, and their inverses.
    pub w_nn: f64,
    pub w_tt: f64,
    pub inv_w_nn: f64,
    pub inv_w_tt: f64,
    /// u~_n = u_n + shift_n (gap correction or Newton restitution), m/s.
    pub shift_n: f64,
    /// h F_c, N s (0 when not cohesive).
    pub cohesion_impulse: f64,
    /// Shifted normal impulse R~_n = R_n + h F_c, N s.
    pub rn_shifted: f64,
    /// Tangential impulse R_t, N s.
    pub rt: f64,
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

/// The solver's scratch: rows in sweep order and their key-order index.
#[derive(Default)]
pub struct Nlgs {
    /// Rows in sweep order.
    pub rows: Vec<SolverContact>,
    /// `order[k]` is the key-order index of row `k`.
    pub order: Vec<u32>,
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
    pub fn apply_impulses(&self, vel: &mut [[f64; 3]]) {
        for c in &self.rows {
            let rn = c.rn_shifted - c.cohesion_impulse;
            push_impulse(c, vel, rn, c.rt);
        }
    }

    /// Runs the NLGS loop on `vel` (body velocities with the sentinel at the end).
    pub fn solve(&mut self, vel: &mut [[f64; 3]], s: &SolveSettings) -> SolveStats {
        let mut stats = SolveStats {
            converged: true,
            ..Default::default()
        };
        if self.rows.is_empty() {
            return stats;
        }
        stats.converged = false;
        let mut iter = 0u32;
        while iter < s.max_iterations {
            iter += 1;
            let backward = s.order == SweepOrder::ForwardBackward && iter.is_multiple_of(2);
            let check = iter.is_multiple_of(s.check_interval) || iter == s.max_iterations;
            if check {
                let acc = sweep::<true>(&mut self.rows, vel, s, backward);
                let n = self.rows.len() as f64;
                let (qm, max) = if acc.sum_wr2 > 0.0 {
                    let mean_wr = (acc.sum_wr2 / n).sqrt();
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
                if qm < s.tolerance && max < 16.666 * s.tolerance {
                    stats.converged = true;
                    break;
                }
            } else {
                sweep::<false>(&mut self.rows, vel, s, backward);
            }
        }
        stats.iterations = iter;
        stats
    }

    /// u~_n of each row from the final velocities (for the bond decision).
    pub fn final_normal_velocity(&self, vel: &[[f64; 3]], k: usize) -> f64 {
        let c = &self.rows[k];
        let (un, _) = local_velocity(c, vel);
        un + c.shift_n
    }
}

#[derive(Default)]
struct CheckAcc {
    sum_dw2: f64,
    max_dw2: f64,
    sum_wr2: f64,
}

#[inline(always)]
fn local_velocity(c: &SolverContact, vel: &[[f64; 3]]) -> (f64, f64) {
    let vi = vel[c.bi as usize];
    let vj = vel[c.bj as usize];
    let dvx = vi[0] - vj[0];
    let dvy = vi[1] - vj[1];
    // t = n turned by +90 degrees; a spin w at the contact point -r n moves it by -w r t.
    let un = dvx * c.nx + dvy * c.ny;
    let ut = -dvx * c.ny + dvy * c.nx - vi[2] * c.ri - vj[2] * c.rj;
    (un, ut)
}

#[inline(always)]
fn push_impulse(c: &SolverContact, vel: &mut [[f64; 3]], dn: f64, dt: f64) {
    // P = dn n + dt t on body i, -P on body j; both spin by -r dt / I.
    let px = dn * c.nx - dt * c.ny;
    let py = dn * c.ny + dt * c.nx;
    let vi = &mut vel[c.bi as usize];
    vi[0] += px * c.imi;
    vi[1] += py * c.imi;
    vi[2] -= dt * c.ki;
    let vj = &mut vel[c.bj as usize];
    vj[0] -= px * c.imj;
    vj[1] -= py * c.imj;
    vj[2] -= dt * c.kj;
}

#[inline(always)]
fn update<const CHECK: bool>(
    c: &mut SolverContact,
    vel: &mut [[f64; 3]],
    s: &SolveSettings,
    acc: &mut CheckAcc,
) {
    let (un, ut) = local_velocity(c, vel);
    // Free local velocities: without this contact's own impulse.
    let bn = un + c.shift_n - c.w_nn * c.rn_shifted;
    let bt = ut - c.w_tt * c.rt;
    let (mut rn, mut rt) = crate::laws::solve_local(
        bn,
        bt,
        c.inv_w_nn,
        c.inv_w_tt,
        s.friction,
        c.cohesion_impulse,
        s.cone,
    );
    if s.relaxation != 1.0 {
        let w = s.relaxation;
        rn = ((1.0 - w) * c.rn_shifted + w * rn).max(0.0);
        let bound = match s.cone {
            FrictionCone::Shifted => s.friction * rn,
            FrictionCone::Unshifted => s.friction * (rn - c.cohesion_impulse).max(0.0),
        };
        rt = ((1.0 - w) * c.rt + w * rt).clamp(-bound, bound);
    }
    let dn = rn - c.rn_shifted;
    let dt = rt - c.rt;
    c.rn_shifted = rn;
    c.rt = rt;
    push_impulse(c, vel, dn, dt);
    if CHECK {
        let dwn = c.w_nn * dn;
        let dwt = c.w_tt * dt;
        let d2 = dwn * dwn + dwt * dwt;
        acc.sum_dw2 += d2;
        acc.max_dw2 = acc.max_dw2.max(d2);
        let wrn = c.w_nn * (rn - c.cohesion_impulse);
        let wrt = c.w_tt * rt;
        acc.sum_wr2 += wrn * wrn + wrt * wrt;
    }
}

fn sweep<const CHECK: bool>(
    rows: &mut [SolverContact],
    vel: &mut [[f64; 3]],
    s: &SolveSettings,
    backward: bool,
) -> CheckAcc {
    let mut acc = CheckAcc::default();
    if backward {
        for c in rows.iter_mut().rev() {
            update::<CHECK>(c, vel, s, &mut acc);
        }
    } else {
        for c in rows.iter_mut() {
            update::<CHECK>(c, vel, s, &mut acc);
        }
    }
    acc
}
