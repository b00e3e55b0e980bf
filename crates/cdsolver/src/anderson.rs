//! Anderson acceleration of the NLGS (type II, in the form of Walker and
//! Ni, SIAM J. Numer. Anal. 49, 2011).
//!
//! The NLGS sweep is a fixed-point map g = G(z) of the impulses. Its slow
//! mode in a dense packing is the redistribution of a hyperstatic
//! network's impulses, which every sweep shrinks by the same factor close
//! to 1; no ordering of the sweep changes that (BENCHMARKS.md, "Fewer
//! sweeps"). Every `interval` sweeps, Anderson mixing replaces the impulses
//! by the combination of the last `depth + 1` sweep outputs whose changes
//! f_j = g_j - z_(j-1) combine to the least residual:
//!
//!   gamma = argmin |f_k - sum_p gamma_p (f_k - f_(k-p))|,
//!   z     = g_k - sum_p gamma_p (g_k - g_(k-p)).
//!
//! The body velocities are affine in the impulses (v = v_free + M^-1 H R),
//! so the same combination of the velocities the sweeps left is exactly the
//! velocity of the mixed impulses: mixing keeps momentum balance, as a
//! sweep does. A mixed impulse may leave the friction cone; the next sweep
//! projects it back (its local solve is a projection of R - W^-1 u, valid
//! from any R), and a solve always ends on a sweep, so what the solver
//! returns satisfies the contact laws exactly. When the residual grows
//! (more than twice its last norm) the history is dropped and mixing starts
//! again: the safeguard of a nonsmooth map whose active set changed. So it
//! is when mixing stalls (see `PROGRESS`), unless it stalled before and has
//! not progressed since: the rest of the solve is then plain sweeps.
//!
//! The sums over the rows are taken range by range (the whole rows in a
//! sequential solve; each band, then the seam, in a banded one), each in
//! four fixed lanes, and the ranges' sums added in range order. In a
//! parallel solve each thread records and combines its own bands and a
//! share of the bodies ([`MixPass`]) and one thread solves the small
//! least-squares problem ([`Anderson::conclude`]): the bits are those of
//! the same layout mixed on one thread ([`Anderson::mix`]), whatever the
//! number of threads executing it.

use crate::nlgs::SolverBody;
use std::sync::atomic::{AtomicBool, Ordering};

/// Largest accepted depth (the small least-squares problem is dense).
pub const MAX_DEPTH: u32 = 8;

/// Room for the history's indices and coefficients (no allocation per mixing).
const M: usize = MAX_DEPTH as usize;

/// Growth of the squared residual norm past which the history is dropped.
const RESTART_GROWTH: f64 = 4.0;

/// A mixing that has not reduced the residual by this factor in
/// `STALL_MIXES` mixings has stalled. The first time, and whenever the
/// residual fell by the same factor since the last stall, the history is
/// dropped and mixing starts again from the sweeps' output: in the slow
/// tail of a tight solve an old history steers the combination off, and a
/// fresh one goes on converging (at a quarter of the default tolerance,
/// 14-31 % fewer sweeps than giving up at once; BENCHMARKS.md, session 10).
/// A stall without that progress is stagnation (the combination keeps
/// returning to the same point, a known failure of Anderson mixing on a
/// nonsmooth map): the rest of the solve is then the plain NLGS, which
/// converges.
const PROGRESS: f64 = 0.9;
const STALL_MIXES: u32 = 10;

/// Set: a stall gives up at once, as before session 10 (other bits), for
/// the probes' comparisons of both rules in one run.
static GIVE_UP_AT_FIRST_STALL: AtomicBool = AtomicBool::new(false);

/// Makes this process's mixings give up at their first stall (`true`, the
/// rule before session 10) or restart first (`false`, the default): for
/// benchmarks that compare both in one run (`probe_nlgs`). The results
/// differ.
pub fn set_give_up_at_first_stall(on: bool) {
    GIVE_UP_AT_FIRST_STALL.store(on, Ordering::Relaxed);
}

/// Relative Tikhonov term of the normal equations (keeps them solvable
/// when two sweeps' changes are parallel).
const REGULARISATION: f64 = 1e-12;

/// The mixing scratch of one solver, reused from solve to solve.
#[derive(Default)]
pub struct Anderson {
    depth: usize,
    n: usize,
    /// The impulses the last block of sweeps started from (rn then rt).
    z: Vec<f64>,
    /// Ring of the last `depth + 1` sweep outputs (rn then rt).
    g: Vec<Vec<f64>>,
    /// Their changes f_j = g_j - z_(j-1).
    f: Vec<Vec<f64>>,
    /// The body velocities left with each.
    v: Vec<Vec<SolverBody>>,
    /// gram[i * slots + j] = <f_i, f_j>.
    gram: Vec<f64>,
    newest: usize,
    count: usize,
    /// The slot of the mixing under way and its older slots, newest first.
    s: usize,
    older: [usize; M],
    /// The least |f|^2 of the solve so far, and the mixings since it fell
    /// by `PROGRESS`.
    best: f64,
    since_progress: u32,
    /// The least |f|^2 at the last stall (infinite before the first).
    best_at_stall: f64,
    /// Mixing stagnated: the solve goes on with plain sweeps.
    pub gave_up: bool,
    /// Bodies of this solve, and whether the history is sized for it.
    n_bodies: usize,
    sized: bool,
    /// Mixings done and histories dropped in this solve (diagnostics).
    pub mixes: u32,
    pub restarts: u32,
}

/// Runs `$body` with the const `$h` equal to the runtime `$n` (0..=MAX_DEPTH).
macro_rules! dispatch {
    ($n:expr, $h:ident => $body:block) => {
        match $n {
            0 => {
                const $h: usize = 0;
                $body
            }
            1 => {
                const $h: usize = 1;
                $body
            }
            2 => {
                const $h: usize = 2;
                $body
            }
            3 => {
                const $h: usize = 3;
                $body
            }
            4 => {
                const $h: usize = 4;
                $body
            }
            5 => {
                const $h: usize = 5;
                $body
            }
            6 => {
                const $h: usize = 6;
                $body
            }
            7 => {
                const $h: usize = 7;
                $body
            }
            8 => {
                const $h: usize = 8;
                $body
            }
            n => unreachable!("Anderson history of {n} > MAX_DEPTH"),
        }
    };
}

/// The sums a mixing needs from the new output: <f, f> then the
/// `<f, f_old[p]>`.
pub type Dots = [f64; M + 1];

/// One half (normal or tangential impulses) of a range of rows, as
/// [`record`] reads and writes it.
struct Half<'a, const H: usize> {
    out: &'a [f64],
    z: &'a [f64],
    g: &'a mut [f64],
    f: &'a mut [f64],
    f_old: [&'a [f64]; H],
}

/// One pass over a range of the sweeps' output (its normal then its
/// tangential impulses): stores it in `g` and its change since `z` in
/// `f`, and returns its [`Dots`], each summed in four fixed lanes.
fn record<const H: usize>(halves: [Half<'_, H>; 2]) -> Dots {
    // Lane l sums the elements i = l mod 4 (registers, not a chain).
    let (mut sq, mut cross) = ([0.0f64; 4], [[0.0f64; 4]; H]);
    for Half {
        out: src,
        z,
        g,
        f,
        f_old,
    } in halves
    {
        let n = src.len();
        assert!(z.len() == n && g.len() == n && f.len() == n);
        assert!(f_old.iter().all(|o| o.len() == n));
        let whole = n - n % 4;
        for base in (0..whole).step_by(4) {
            for l in 0..4 {
                let i = base + l;
                let d = src[i] - z[i];
                g[i] = src[i];
                f[i] = d;
                sq[l] += d * d;
                for p in 0..H {
                    cross[p][l] += d * f_old[p][i];
                }
            }
        }
        for i in whole..n {
            let d = src[i] - z[i];
            g[i] = src[i];
            f[i] = d;
            sq[0] += d * d;
            for p in 0..H {
                cross[p][0] += d * f_old[p][i];
            }
        }
    }
    let total = |a: [f64; 4]| (a[0] + a[1]) + (a[2] + a[3]);
    let mut dots = [0.0; M + 1];
    dots[0] = total(sq);
    for p in 0..H {
        dots[p + 1] = total(cross[p]);
    }
    dots
}

/// The [`Dots`] of a solve from those of its ranges, summed in range
/// order (the one order, whichever threads recorded them).
pub fn total_dots(ranges: impl IntoIterator<Item = Dots>) -> Dots {
    ranges
        .into_iter()
        .reduce(|a, b| std::array::from_fn(|p| a[p] + b[p]))
        .unwrap_or([0.0; M + 1])
}

/// `out[i] <- out[i] - sum_p gamma_p (out[i] - g_old[p][i])`, also into z.
fn combine<const H: usize>(out: &mut [f64], z: &mut [f64], g_old: [&[f64]; H], gamma: [f64; H]) {
    let n = out.len();
    assert!(z.len() == n && g_old.iter().all(|g| g.len() == n));
    for i in 0..n {
        let gs = out[i];
        let mut x = gs;
        for p in 0..H {
            x -= gamma[p] * (gs - g_old[p][i]);
        }
        out[i] = x;
        z[i] = x;
    }
}

/// The same combination of the body velocities (`bodies` holds the
/// newest, also stored into `v_new`).
fn combine_velocities<const H: usize>(
    bodies: &mut [SolverBody],
    v_new: &mut [SolverBody],
    v_old: [&[SolverBody]; H],
    gamma: [f64; H],
) {
    let n = bodies.len();
    assert!(v_new.len() == n && v_old.iter().all(|v| v.len() == n));
    for b in 0..n {
        let vs = bodies[b];
        v_new[b] = vs;
        let (mut vx, mut vy, mut rim) = (vs.vx, vs.vy, vs.rim);
        for p in 0..H {
            let vj = &v_old[p][b];
            vx -= gamma[p] * (vs.vx - vj.vx);
            vy -= gamma[p] * (vs.vy - vj.vy);
            rim -= gamma[p] * (vs.rim - vj.rim);
        }
        (bodies[b].vx, bodies[b].vy, bodies[b].rim) = (vx, vy, rim);
    }
}

/// What a mixing does with the sweeps' output once its residual is known.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MixStep {
    /// Mixing gave up: the output stands and nothing is stored.
    Stand,
    /// The output stands and starts the next block (z, and its velocities
    /// into the history).
    Keep,
    /// The output is replaced by the combination of it and its `h` older
    /// outputs with weights `gamma`.
    Mix { h: usize, gamma: [f64; M] },
}

/// One mixing under way: where the new output goes and which older ones it
/// is combined with. Raw pointers into the history, so that threads can
/// record and combine disjoint ranges of rows and bodies at once; valid
/// until the next [`Anderson::begin`] or [`Anderson::start`].
#[derive(Clone, Copy)]
pub struct MixPass {
    n: usize,
    n_bodies: usize,
    h: usize,
    z: *mut f64,
    g_new: *mut f64,
    f_new: *mut f64,
    v_new: *mut SolverBody,
    g_old: [*const f64; M],
    f_old: [*const f64; M],
    v_old: [*const SolverBody; M],
}

unsafe impl Send for MixPass {}
unsafe impl Sync for MixPass {}

/// Elements `lo..hi` of the array at `p`.
///
/// SAFETY: `p` points to at least `hi` elements, and no other thread
/// touches `lo..hi` while the slice lives.
unsafe fn part<'a, T>(p: *const T, lo: usize, hi: usize) -> &'a [T] {
    unsafe { std::slice::from_raw_parts(p.add(lo), hi - lo) }
}

/// As [`part`], mutable.
///
/// SAFETY: as [`part`].
#[allow(clippy::mut_from_ref)]
unsafe fn part_mut<'a, T>(p: *mut T, lo: usize, hi: usize) -> &'a mut [T] {
    unsafe { std::slice::from_raw_parts_mut(p.add(lo), hi - lo) }
}

impl MixPass {
    /// Records rows `lo..hi` of the sweeps' output (`rn`, `rt`: the solve's
    /// whole impulse arrays) and returns their [`Dots`].
    ///
    /// # Safety
    /// `rn` and `rt` hold the solve's `n` rows; no other thread
    /// touches rows `lo..hi` of them or of the history meanwhile.
    pub unsafe fn record(&self, rn: *const f64, rt: *const f64, (lo, hi): (usize, usize)) -> Dots {
        assert!(lo <= hi && hi <= self.n);
        let n = self.n;
        dispatch!(self.h, H => {
            let half = |src: *const f64, at: usize| unsafe {
                Half::<H> {
                    out: part(src, lo, hi),
                    z: part(self.z, at + lo, at + hi),
                    g: part_mut(self.g_new, at + lo, at + hi),
                    f: part_mut(self.f_new, at + lo, at + hi),
                    f_old: std::array::from_fn(|p| part(self.f_old[p], at + lo, at + hi)),
                }
            };
            record::<H>([half(rn, 0), half(rt, n)])
        })
    }

    /// Applies `step` to rows `lo..hi` of the impulses.
    ///
    /// # Safety
    /// As for [`MixPass::record`].
    pub unsafe fn combine_rows(
        &self,
        step: &MixStep,
        rn: *mut f64,
        rt: *mut f64,
        (lo, hi): (usize, usize),
    ) {
        assert!(lo <= hi && hi <= self.n);
        let n = self.n;
        for (out, at) in [(rn, 0), (rt, n)] {
            let (out, z) = unsafe { (part_mut(out, lo, hi), part_mut(self.z, at + lo, at + hi)) };
            match *step {
                MixStep::Stand => {}
                MixStep::Keep => z.copy_from_slice(out),
                MixStep::Mix { h, gamma } => dispatch!(h, H => {
                    let g_old: [&[f64]; H] =
                        std::array::from_fn(|p| unsafe { part(self.g_old[p], at + lo, at + hi) });
                    combine::<H>(out, z, g_old, std::array::from_fn(|p| gamma[p]));
                }),
            }
        }
    }

    /// Applies `step` to body slots `lo..hi` of the velocities.
    ///
    /// # Safety
    /// `bodies` holds the solve's bodies; no other thread touches
    /// slots `lo..hi` of them or of the history meanwhile.
    pub unsafe fn combine_bodies(
        &self,
        step: &MixStep,
        bodies: *mut SolverBody,
        (lo, hi): (usize, usize),
    ) {
        assert!(lo <= hi && hi <= self.n_bodies);
        let (bodies, v_new) = unsafe { (part_mut(bodies, lo, hi), part_mut(self.v_new, lo, hi)) };
        match *step {
            MixStep::Stand => {}
            MixStep::Keep => v_new.copy_from_slice(bodies),
            MixStep::Mix { h, gamma } => dispatch!(h, H => {
                let v_old: [&[SolverBody]; H] =
                    std::array::from_fn(|p| unsafe { part(self.v_old[p], lo, hi) });
                combine_velocities::<H>(bodies, v_new, v_old, std::array::from_fn(|p| gamma[p]));
            }),
        }
    }
}

impl Anderson {
    /// Starts a solve of `rn.len()` rows from impulses `rn`, `rt`.
    pub fn start(&mut self, depth: u32, rn: &[f64], rt: &[f64], bodies: &[SolverBody]) {
        assert!((1..=MAX_DEPTH).contains(&depth) && rn.len() == rt.len());
        let (n, slots) = (rn.len(), depth as usize + 1);
        self.depth = depth as usize;
        self.n = n;
        self.z.clear();
        self.z.extend_from_slice(rn);
        self.z.extend_from_slice(rt);
        // The history is sized at the first mixing: a solve that converges
        // before it (a quasi-static step) neither allocates nor touches it.
        self.n_bodies = bodies.len();
        self.sized = false;
        self.gram.clear();
        self.gram.resize(slots * slots, 0.0);
        self.newest = 0;
        self.count = 0;
        self.mixes = 0;
        self.restarts = 0;
        self.best = f64::INFINITY;
        self.best_at_stall = f64::INFINITY;
        self.since_progress = 0;
        self.gave_up = false;
    }

    fn slots(&self) -> usize {
        self.depth + 1
    }

    /// The ring of `depth + 1` outputs, changes and velocities for this
    /// solve's rows and bodies (allocations kept from solve to solve).
    fn size_history(&mut self) {
        let (n, slots) = (self.n, self.slots());
        self.g.resize_with(slots, Vec::new);
        self.f.resize_with(slots, Vec::new);
        self.v.resize_with(slots, Vec::new);
        for s in 0..slots {
            self.g[s].resize(2 * n, 0.0);
            self.f[s].resize(2 * n, 0.0);
            self.v[s].resize(self.n_bodies, SolverBody::default());
        }
        self.sized = true;
    }

    /// Records the sweeps' output (`rn`, `rt`, `bodies`) and replaces it
    /// with the mixed impulses and their velocities, on this thread: the
    /// sums over the rows are taken range by range in `ranges` (which must
    /// tile the rows in order), as the threads of a parallel solve take
    /// them, so that both give the same bits.
    pub fn mix(
        &mut self,
        rn: &mut [f64],
        rt: &mut [f64],
        bodies: &mut [SolverBody],
        ranges: impl Iterator<Item = (usize, usize)> + Clone,
    ) {
        // The ranges tile the rows, in order.
        let end = ranges
            .clone()
            .try_fold(0, |at, (lo, hi)| (lo == at && hi >= lo).then_some(hi));
        assert_eq!(
            end,
            Some(rn.len()),
            "the ranges must tile the rows in order"
        );
        let Some(pass) = self.begin() else {
            return;
        };
        assert!(rn.len() == self.n && rt.len() == self.n && bodies.len() == self.n_bodies);
        let (rn, rt, vel) = (rn.as_mut_ptr(), rt.as_mut_ptr(), bodies.as_mut_ptr());
        // SAFETY: the arrays are the solve's, borrowed here alone.
        let dots = total_dots(ranges.clone().map(|r| unsafe { pass.record(rn, rt, r) }));
        let step = self.conclude(&pass, dots);
        for r in ranges {
            unsafe { pass.combine_rows(&step, rn, rt, r) };
        }
        unsafe { pass.combine_bodies(&step, vel, (0, self.n_bodies)) };
    }

    /// Starts a mixing of the sweeps' output: None if mixing gave up in
    /// this solve. The output is then recorded ([`MixPass::record`]), its
    /// sums given to [`Anderson::conclude`], and the step it returns applied
    /// to every row and body ([`MixPass::combine_rows`], [`MixPass::combine_bodies`]).
    pub fn begin(&mut self) -> Option<MixPass> {
        if self.gave_up {
            return None;
        }
        if !self.sized {
            self.size_history();
        }
        let slots = self.slots();
        let s = if self.count == 0 {
            0
        } else {
            (self.newest + 1) % slots
        };
        // The slots of the older outputs, newest first.
        let h = self.count.min(self.depth);
        for p in 0..h {
            self.older[p] = (s + slots - (p + 1)) % slots;
        }
        self.s = s;
        let (g_new, f_new, v_new) = (
            self.g[s].as_mut_ptr(),
            self.f[s].as_mut_ptr(),
            self.v[s].as_mut_ptr(),
        );
        let z = self.z.as_mut_ptr();
        // (Unused pointers, past h, repeat the last older slot.)
        let older = |p: usize| self.older[p.min(h.max(1) - 1)];
        Some(MixPass {
            n: self.n,
            n_bodies: self.n_bodies,
            h,
            z,
            g_new,
            f_new,
            v_new,
            g_old: std::array::from_fn(|p| self.g[older(p)].as_ptr()),
            f_old: std::array::from_fn(|p| self.f[older(p)].as_ptr()),
            v_old: std::array::from_fn(|p| self.v[older(p)].as_ptr()),
        })
    }

    /// Decides what the mixing begun as `pass` does, from the sums of the
    /// whole output ([`total_dots`]).
    pub fn conclude(&mut self, pass: &MixPass, dots: Dots) -> MixStep {
        let (s, slots) = (self.s, self.slots());
        let mut stalled = false;
        if dots[0] < PROGRESS * PROGRESS * self.best {
            (self.best, self.since_progress) = (dots[0], 0);
        } else {
            self.since_progress += 1;
            if self.since_progress >= STALL_MIXES {
                let progressed = self.best <= PROGRESS * PROGRESS * self.best_at_stall;
                if !progressed || GIVE_UP_AT_FIRST_STALL.load(Ordering::Relaxed) {
                    // The sweeps' output stands, and the next sweeps are plain.
                    self.gave_up = true;
                    return MixStep::Stand;
                }
                // A fresh history from this output, as after a growth.
                (self.best_at_stall, self.since_progress) = (self.best, 0);
                stalled = true;
            }
        }
        let mut h = pass.h;
        let grew =
            self.count > 0 && dots[0] > RESTART_GROWTH * self.gram[self.newest * (slots + 1)];
        if grew || stalled {
            self.restarts += 1;
            h = 0;
        }
        let older: [usize; M] = self.older;
        let older = &older[..h];
        self.gram[s * (slots + 1)] = dots[0];
        for (&j, &d) in older.iter().zip(&dots[1..]) {
            self.gram[s * slots + j] = d;
            self.gram[j * slots + s] = d;
        }
        self.newest = s;
        self.count = older.len() + 1;
        if older.is_empty() {
            return MixStep::Keep;
        }
        match self.least_squares(s, older) {
            Some(gamma) => {
                self.mixes += 1;
                MixStep::Mix { h, gamma }
            }
            None => {
                // A degenerate history: dropped, the sweeps' output stands.
                self.restarts += 1;
                self.count = 1;
                MixStep::Keep
            }
        }
    }

    /// gamma minimising `|f_s - sum_p gamma_p (f_s - f_older[p])|`, from the
    /// Gram matrix of the f's (None if the system is degenerate).
    fn least_squares(&self, s: usize, older: &[usize]) -> Option<[f64; M]> {
        let (h, slots) = (older.len(), self.slots());
        let r = |i: usize, j: usize| self.gram[i * slots + j];
        // D_p = f_s - f_p: <D_p, D_q> and <D_p, f_s>.
        let (mut a_all, mut b) = ([0.0; M * M], [0.0; M]);
        let a = &mut a_all[..h * h];
        for (p, &jp) in older.iter().enumerate() {
            for (q, &jq) in older.iter().enumerate() {
                a[p * h + q] = r(s, s) - r(s, jq) - r(jp, s) + r(jp, jq);
            }
            b[p] = r(s, s) - r(jp, s);
        }
        let trace: f64 = (0..h).map(|p| a[p * h + p]).sum();
        if !(trace.is_finite() && trace > 0.0) {
            return None;
        }
        for p in 0..h {
            a[p * h + p] += REGULARISATION * trace;
        }
        solve_dense(a, &mut b[..h], h)?;
        b.iter().all(|x| x.is_finite()).then_some(b)
    }
}

/// Solves the h x h system `a x = b` in place (Gaussian elimination with
/// partial pivoting); None if singular.
fn solve_dense(a: &mut [f64], b: &mut [f64], h: usize) -> Option<()> {
    for c in 0..h {
        let piv = (c..h).max_by(|&i, &j| a[i * h + c].abs().total_cmp(&a[j * h + c].abs()))?;
        if a[piv * h + c] == 0.0 {
            return None;
        }
        if piv != c {
            for k in 0..h {
                a.swap(c * h + k, piv * h + k);
            }
            b.swap(c, piv);
        }
        for r in c + 1..h {
            let factor = a[r * h + c] / a[c * h + c];
            for k in c..h {
                a[r * h + k] -= factor * a[c * h + k];
            }
            b[r] -= factor * b[c];
        }
    }
    for c in (0..h).rev() {
        let mut x = b[c];
        for k in c + 1..h {
            x -= a[c * h + k] * b[k];
        }
        b[c] = x / a[c * h + c];
    }
    Some(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dense_solve_matches_a_known_system() {
        // A permutation is needed (zero first pivot).
        let mut a = vec![0.0, 2.0, 1.0, 1.0, 1.0, 0.0, 2.0, 0.0, 1.0];
        let mut b = vec![3.0, 3.0, 5.0];
        solve_dense(&mut a, &mut b, 3).unwrap();
        for (x, want) in b.iter().zip([2.0, 1.0, 1.0]) {
            assert!((x - want).abs() < 1e-14, "{b:?}");
        }
        let mut singular = vec![1.0, 2.0, 2.0, 4.0];
        assert!(solve_dense(&mut singular, &mut [1.0, 2.0], 2).is_none());
    }

    /// The mixing's residuals |f|^2, given one by one; returns, after
    /// each, (histories dropped, gave up).
    fn stalls(residuals: &[f64]) -> Vec<(u32, bool)> {
        let mut aa = Anderson::default();
        aa.start(2, &[0.0], &[0.0], &[SolverBody::default()]);
        residuals
            .iter()
            .map(|&r| {
                if let Some(pass) = aa.begin() {
                    // Orthogonal changes of squared norm r: a solvable history.
                    let mut dots = [0.0; M + 1];
                    dots[0] = r;
                    aa.conclude(&pass, dots);
                }
                (aa.restarts, aa.gave_up)
            })
            .collect()
    }

    /// A stall (`STALL_MIXES` mixings without the residual falling by
    /// `PROGRESS`) drops the history and mixing goes on; a second stall
    /// with no such fall since the first gives up; with it, mixing restarts
    /// again.
    #[test]
    fn a_stalled_mixing_restarts_then_gives_up_without_progress() {
        let n = STALL_MIXES as usize;
        // Flat from the start: restart after n + 1 mixings, give up after n more.
        let flat = stalls(&vec![1.0; 2 * n + 2]);
        assert_eq!(flat[n - 1], (0, false));
        assert_eq!(flat[n], (1, false));
        assert_eq!(flat[2 * n - 1], (1, false));
        assert_eq!(flat[2 * n], (1, true));
        // Once given up, the solve's mixings are over (nothing recorded).
        assert_eq!(flat[2 * n + 1], (1, true));
        // A fall by more than PROGRESS between two stalls: a second restart.
        let mut falling = vec![1.0; n + 1];
        falling.extend(vec![0.5; n + 1]);
        falling.extend(vec![0.5; n]);
        let fell = stalls(&falling);
        assert_eq!(fell[n], (1, false));
        assert_eq!(fell[2 * n + 1], (2, false));
        assert_eq!(*fell.last().unwrap(), (2, true));
    }

    /// On a linear contraction g = M z + c, Anderson mixing of depth 2
    /// finds the fixed point of a 2-dimensional problem in a few mixings,
    /// where the plain iteration (factor 0.95) needs hundreds.
    #[test]
    fn mixing_solves_a_linear_fixed_point_in_few_steps() {
        let m = [[0.95, 0.0], [0.0, 0.5]];
        let c = [1.0, 1.0];
        let fixed = [1.0 / 0.05, 1.0 / 0.5];
        let mut aa = Anderson::default();
        let (mut rn, mut rt) = (vec![0.0], vec![0.0]);
        let mut bodies = vec![SolverBody::default()];
        aa.start(2, &rn, &rt, &bodies);
        for _ in 0..6 {
            let (z0, z1) = (rn[0], rt[0]);
            rn[0] = m[0][0] * z0 + m[0][1] * z1 + c[0];
            rt[0] = m[1][0] * z0 + m[1][1] * z1 + c[1];
            // A body velocity affine in the impulses follows them.
            bodies[0].vx = 2.0 * rn[0] - rt[0];
            aa.mix(&mut rn, &mut rt, &mut bodies, std::iter::once((0, 1)));
            assert!((bodies[0].vx - (2.0 * rn[0] - rt[0])).abs() < 1e-9);
        }
        assert!((rn[0] - fixed[0]).abs() < 1e-9, "{rn:?}");
        assert!((rt[0] - fixed[1]).abs() < 1e-9, "{rt:?}");
        assert!(aa.mixes >= 4);
    }
}
