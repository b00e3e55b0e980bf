//! The energy step's passes four rows or four bodies at a time (AVX,
//! detected at run time): the sums, the sliding rows' mask and the
//! updates. Each lane does exactly the IEEE operations of the scalar pass
//! in `mod.rs`, in the same order (no fused multiply-add), and item `k`
//! goes to lane `k % 4` there as here, so the sums and the moved state are
//! the same bits with AVX or without (tested). Before, these passes took
//! about a third of a collapse step's solve at one thread (BENCHMARKS.md,
//! "Session 24").
//!
//! Every function needs AVX: call it only after
//! `is_x86_feature_detected!("avx")`.

use std::arch::x86_64::*;

use crate::nlgs::SolverBody;
use crate::params::FrictionCone;

use super::LANES;

/// `|x|` lane by lane: the sign bit cleared, as `f64::abs` does.
#[inline(always)]
unsafe fn abs(x: __m256d) -> __m256d {
    unsafe { _mm256_andnot_pd(_mm256_set1_pd(-0.0), x) }
}

/// `acc.max(x)` of `f64` lane by lane where `acc` is never NaN: MAXPD
/// returns its second operand when either is NaN, so a NaN `x` leaves
/// `acc` as `f64::max` does.
#[inline(always)]
unsafe fn max_into(acc: __m256d, x: __m256d) -> __m256d {
    unsafe { _mm256_max_pd(x, acc) }
}

/// `lanes[l][f]` from lane `l` of `acc[f]`.
#[inline(always)]
unsafe fn to_lanes<const F: usize>(acc: [__m256d; F], lanes: &mut [[f64; F]; LANES]) {
    for (f, v) in acc.into_iter().enumerate() {
        let mut out = [0.0; LANES];
        unsafe { _mm256_storeu_pd(out.as_mut_ptr(), v) };
        for (lane, x) in lanes.iter_mut().zip(out) {
            lane[f] = x;
        }
    }
}

/// `acc[f]` from lane `l` of `lanes[l][f]`.
#[inline(always)]
unsafe fn from_lanes<const F: usize>(lanes: &[[f64; F]; LANES]) -> [__m256d; F] {
    std::array::from_fn(|f| unsafe {
        _mm256_setr_pd(lanes[0][f], lanes[1][f], lanes[2][f], lanes[3][f])
    })
}

/// The body terms of [`super::StepPass::body_sums`] of slots
/// `0..m - m % 4` into `lanes` (g00, g01, g11, h0, h1); returns where the
/// scalar pass goes on.
///
/// # Safety
/// AVX must be available; the three slices have the same length.
#[target_feature(enable = "avx")]
pub(super) unsafe fn body_lanes(
    bodies: &[SolverBody],
    newer: &[SolverBody],
    older: &[SolverBody],
    lanes: &mut [[f64; 5]; LANES],
) -> usize {
    let m = bodies.len();
    assert!(newer.len() == m && older.len() == m);
    let whole = m - m % LANES;
    unsafe {
        let mut acc = from_lanes(lanes);
        let (zero, half) = (_mm256_setzero_pd(), _mm256_set1_pd(0.5));
        let fields = |s: &[SolverBody], k: usize| {
            let p = std::array::from_fn(|l| &s[k + l] as *const SolverBody as *const f64);
            crate::lanes::load_fields(p)
        };
        for k in (0..whole).step_by(LANES) {
            let [vx, vy, rim, inv_mass] = fields(bodies, k);
            let [bx, by, brim, _] = fields(newer, k);
            let [ax, ay, arim, _] = fields(older, k);
            // Immovable bodies (1/m = 0) have no velocity and no terms.
            let fixed = _mm256_cmp_pd::<_CMP_EQ_OQ>(inv_mass, zero);
            let mass = _mm256_blendv_pd(_mm256_div_pd(_mm256_set1_pd(1.0), inv_mass), zero, fixed);
            let d0 = [
                _mm256_sub_pd(vx, bx),
                _mm256_sub_pd(vy, by),
                _mm256_sub_pd(rim, brim),
            ];
            let d1 = [
                _mm256_sub_pd(bx, ax),
                _mm256_sub_pd(by, ay),
                _mm256_sub_pd(brim, arim),
            ];
            let vel = [vx, vy, rim];
            // mass * (x0 y0 + x1 y1 + 0.5 x2 y2), in the scalar order.
            let dot = |x: [__m256d; 3], y: [__m256d; 3]| {
                let s = _mm256_add_pd(_mm256_mul_pd(x[0], y[0]), _mm256_mul_pd(x[1], y[1]));
                let r = _mm256_mul_pd(_mm256_mul_pd(half, x[2]), y[2]);
                _mm256_mul_pd(mass, _mm256_add_pd(s, r))
            };
            acc[0] = _mm256_add_pd(acc[0], dot(d0, d0));
            acc[1] = _mm256_add_pd(acc[1], dot(d0, d1));
            acc[2] = _mm256_add_pd(acc[2], dot(d1, d1));
            acc[3] = _mm256_add_pd(acc[3], dot(d0, vel));
            acc[4] = _mm256_add_pd(acc[4], dot(d1, vel));
        }
        to_lanes(acc, lanes);
    }
    whole
}

/// The row terms of [`super::StepPass::row_sums`] that every row has (h0,
/// h1, the largest impulse, the largest change) of rows `0..n - n % 4`
/// into `lanes`; returns where the scalar pass goes on.
///
/// # Safety
/// AVX must be available; the six slices have the same length.
#[target_feature(enable = "avx")]
pub(super) unsafe fn row_lanes(
    [rn, rt]: [&[f64]; 2],
    [b_rn, b_rt]: [&[f64]; 2],
    a_rn: &[f64],
    shift_n: &[f64],
    lanes: &mut [[f64; 4]; LANES],
) -> usize {
    let n = rn.len();
    assert!(rt.len() == n && b_rn.len() == n && b_rt.len() == n);
    assert!(a_rn.len() == n && shift_n.len() == n);
    let whole = n - n % LANES;
    unsafe {
        let [mut h0, mut h1, mut largest, mut moved] = from_lanes(lanes);
        let at = |s: &[f64], k: usize| _mm256_loadu_pd(s.as_ptr().add(k));
        for k in (0..whole).step_by(LANES) {
            let (r, b) = (at(rn, k), at(b_rn, k));
            let dn0 = _mm256_sub_pd(r, b);
            let dn1 = _mm256_sub_pd(b, at(a_rn, k));
            let s = at(shift_n, k);
            h0 = _mm256_add_pd(h0, _mm256_mul_pd(dn0, s));
            h1 = _mm256_add_pd(h1, _mm256_mul_pd(dn1, s));
            let t = at(rt, k);
            largest = max_into(max_into(largest, abs(r)), abs(t));
            let dt = _mm256_sub_pd(t, at(b_rt, k));
            moved = max_into(max_into(moved, abs(dn0)), abs(dt));
        }
        to_lanes([h0, h1, largest, moved], lanes);
    }
    whole
}

/// Which rows of `first..first + 64` (all within the slices) slide, bit
/// `k - first` for row `k`: as the scalar test of
/// [`super::StepPass::row_sums`].
///
/// # Safety
/// AVX must be available; the three slices have the same length, at
/// least `first + 64`.
#[target_feature(enable = "avx")]
pub(super) unsafe fn sliding_block(
    rn: &[f64],
    rt: &[f64],
    cohesion: &[f64],
    friction: f64,
    cone: FrictionCone,
    first: usize,
) -> u64 {
    assert!(first + 64 <= rn.len() && rt.len() == rn.len() && cohesion.len() == rn.len());
    let mut mask = 0u64;
    unsafe {
        let (zero, mu) = (_mm256_setzero_pd(), _mm256_set1_pd(friction));
        let near = _mm256_set1_pd(1.0 - 1e-12);
        for k in (first..first + 64).step_by(LANES) {
            let r = _mm256_loadu_pd(rn.as_ptr().add(k));
            let t = _mm256_loadu_pd(rt.as_ptr().add(k));
            let bound = match cone {
                FrictionCone::Shifted => _mm256_mul_pd(mu, r),
                FrictionCone::Unshifted => {
                    let c = _mm256_loadu_pd(cohesion.as_ptr().add(k));
                    // max(x, 0) with x NaN is 0, as f64::max gives.
                    _mm256_mul_pd(mu, _mm256_max_pd(_mm256_sub_pd(r, c), zero))
                }
            };
            let pressed = _mm256_cmp_pd::<_CMP_GT_OQ>(r, zero);
            let on_cone = _mm256_cmp_pd::<_CMP_GE_OQ>(abs(t), _mm256_mul_pd(bound, near));
            let bits = _mm256_movemask_pd(_mm256_and_pd(pressed, on_cone)) as u64;
            mask |= bits << (k - first);
        }
    }
    mask
}

/// `v + (c0 (v - b) + c1 (b - a))` lane by lane, in the scalar order: a
/// state moved by the step `c`.
#[inline(always)]
unsafe fn moved([c0, c1]: [__m256d; 2], v: __m256d, b: __m256d, a: __m256d) -> __m256d {
    unsafe {
        let d = _mm256_add_pd(
            _mm256_mul_pd(c0, _mm256_sub_pd(v, b)),
            _mm256_mul_pd(c1, _mm256_sub_pd(b, a)),
        );
        _mm256_add_pd(v, d)
    }
}

/// `x += c0 (x - xb) + c1 (xb - xa)` for elements `0..n - n % 4` of `x`;
/// returns where the scalar pass goes on.
///
/// # Safety
/// AVX must be available; the three slices have the same length.
#[target_feature(enable = "avx")]
pub(super) unsafe fn update_lanes(
    c: [f64; 2],
    x: &mut [f64],
    newer: &[f64],
    older: &[f64],
) -> usize {
    let n = x.len();
    assert!(newer.len() == n && older.len() == n);
    let whole = n - n % LANES;
    unsafe {
        let c = c.map(|x| _mm256_set1_pd(x));
        for k in (0..whole).step_by(LANES) {
            let p = x.as_mut_ptr().add(k);
            let v = _mm256_loadu_pd(p);
            let b = _mm256_loadu_pd(newer.as_ptr().add(k));
            let a = _mm256_loadu_pd(older.as_ptr().add(k));
            _mm256_storeu_pd(p, moved(c, v, b, a));
        }
    }
    whole
}

/// [`super::StepPass::update_bodies`] on every slot: one body (vx, vy,
/// rim, 1/m) per register, the inverse mass kept as it is.
///
/// # Safety
/// AVX must be available; the three slices have the same length.
#[target_feature(enable = "avx")]
pub(super) unsafe fn update_body_lanes(
    c: [f64; 2],
    bodies: &mut [SolverBody],
    newer: &[SolverBody],
    older: &[SolverBody],
) {
    let m = bodies.len();
    assert!(newer.len() == m && older.len() == m);
    unsafe {
        let c = c.map(|x| _mm256_set1_pd(x));
        for k in 0..m {
            let p = &mut bodies[k] as *mut SolverBody as *mut f64;
            let v = _mm256_loadu_pd(p);
            let b = _mm256_loadu_pd(&newer[k] as *const SolverBody as *const f64);
            let a = _mm256_loadu_pd(&older[k] as *const SolverBody as *const f64);
            // Lanes vx, vy, rim moved; lane 3 (1/m) from v unchanged.
            _mm256_storeu_pd(p, _mm256_blend_pd::<0b0111>(v, moved(c, v, b, a)));
        }
    }
}
