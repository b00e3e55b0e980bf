//! Sweeps over the rows: the forward walk (the rows updated alone, the
//! pairs and quads between them), the warm start, and the switch between
//! the pair and four-row kernels.

use super::*;

/// One sweep over `rows` along `walk` on the bodies `vel` (the sequential
/// solve's), backward on the backward sweeps of the forward-backward
/// order; a check pass (`CHECK`) returns its convergence sums.
pub(super) fn sweep<const CHECK: bool>(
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
pub(super) fn sweep_view<const CHECK: bool>(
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
pub(super) fn quads_available() -> bool {
    std::arch::is_x86_feature_detected!("avx") && !NO_QUADS.load(Ordering::Relaxed)
}

/// Four-row updates turned off in this process ([`set_four_row_updates`]).
pub(super) static NO_QUADS: AtomicBool = AtomicBool::new(false);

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

/// [`sweep_with`] with quads, compiled for AVX.
///
/// # Safety
/// AVX must be available.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
pub(super) unsafe fn sweep_quads<const CHECK: bool>(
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
pub(super) fn sweep_with<
    const CHECK: bool,
    const RELAX: bool,
    const SHIFTED: bool,
    const QUADS: bool,
>(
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
pub(super) fn warm_start(rows: RowsView, walk: Walk, view: BodyView) {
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
pub(super) unsafe fn warm_start_quads(rows: RowsView, walk: Walk, view: BodyView) {
    warm_start_with::<true>(rows, walk, view)
}

#[inline(always)]
pub(super) fn warm_start_with<const QUADS: bool>(rows: RowsView, walk: Walk, view: BodyView) {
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
pub(super) fn push_row(r: RowsView, k: usize, b: BodyView) {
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
pub(super) fn push_pair(r: RowsView, k: usize, b: BodyView) {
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
pub(super) fn push_quad(r: RowsView, k: usize, b: BodyView) {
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
pub(super) struct Walk<'a> {
    pub(super) pairs: &'a [bool],
    pub(super) singles: &'a [u32],
    /// `quads[k]`, at a pair of the walk: rows `k..k + 4` share no body
    /// (found with the walk, [`Walks::fill`]; false elsewhere).
    pub(super) quads: &'a [bool],
}

/// The rows a forward sweep of `pairs` updates alone: from the first row,
/// two rows together where `pairs` allows, else one (appended to `out`).
pub(super) fn forward_singles(pairs: &[bool], out: &mut Vec<u32>) {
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
pub(super) struct Walks {
    pub(super) singles: Vec<u32>,
    pub(super) ends: Vec<usize>,
    pub(super) quads: Vec<bool>,
}

impl Walks {
    /// The walks of `ranges` of the rows whose body slots are `slots` (in
    /// place: the vectors are reused).
    pub(super) fn fill(
        &mut self,
        slots: Slots,
        pairs: &[bool],
        ranges: impl Iterator<Item = (usize, usize)>,
    ) {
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
    pub(super) fn walk<'a>(
        &'a self,
        pairs: &'a [bool],
        b: usize,
        (lo, hi): (usize, usize),
    ) -> Walk<'a> {
        let start = if b == 0 { 0 } else { self.ends[b - 1] };
        Walk {
            pairs: &pairs[lo..hi],
            singles: &self.singles[start..self.ends[b]],
            quads: &self.quads[lo..hi],
        }
    }
}
