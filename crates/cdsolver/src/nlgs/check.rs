//! The check pass: LMGC90's 'QM/16' convergence test, summed over the
//! rows of a check sweep and decided once per check.

use super::*;

/// Sweep `iter` (from 1): whether it goes backward (every second sweep of
/// the forward-backward order), and whether it is a check pass: after the
/// first sweep, so that a warm-started quasi-static step stops at once,
/// then every `check_interval` sweeps, and at the cap.
#[inline]
pub(super) fn pass_kind(iter: u32, s: &SolveSettings) -> (bool, bool) {
    let backward = s.order == SweepOrder::ForwardBackward && iter.is_multiple_of(2);
    let check = iter == 1 || iter.is_multiple_of(s.check_interval) || iter == s.max_iterations;
    (backward, check)
}

#[derive(Default, Clone, Copy)]
pub(super) struct CheckAcc {
    pub(super) sum_dw2: f64,
    pub(super) max_dw2: f64,
    pub(super) sum_wr2: f64,
}

/// The QM/16 decision of a check pass: records the residuals in `stats`
/// and returns true when the tolerance is met.
pub(super) fn decide(acc: &CheckAcc, n: usize, s: &SolveSettings, stats: &mut SolveStats) -> bool {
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

impl CheckAcc {
    /// The sums of several ranges' sums, in the order given (every thread
    /// adds the bands' sums in band order, so all decide alike).
    pub(super) fn total(parts: impl Iterator<Item = CheckAcc>) -> CheckAcc {
        parts.fold(CheckAcc::default(), |t, p| CheckAcc {
            sum_dw2: t.sum_dw2 + p.sum_dw2,
            max_dw2: t.max_dw2.max(p.max_dw2),
            sum_wr2: t.sum_wr2 + p.sum_wr2,
        })
    }

    #[inline(always)]
    pub(super) fn add(&mut self, dw2: f64, wr2: f64) {
        self.sum_dw2 += dw2;
        self.max_dw2 = max(self.max_dw2, dw2);
        self.sum_wr2 += wr2;
    }
}
