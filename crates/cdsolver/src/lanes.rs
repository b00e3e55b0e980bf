//! Lanes of `f64` for the NLGS hot loop: one contact update is written
//! once, generic over [`Lanes`], and runs either on one contact (`f64`), on
//! two independent contacts at once ([`F64x2`], one SSE2 register) or, on
//! x86-64 processors with AVX (detected at run time), on four (`F64x4`).
//!
//! Each lane performs exactly the IEEE operations of the scalar code, in
//! the same order (no fused multiply-add, no reassociation), so updating
//! two or four contacts that share no body together gives the same bits as
//! updating them one after the other, with or without AVX.

use std::ops::{Add, Div, Mul, Neg, Sub};

/// The arithmetic the local contact law needs, lane by lane.
pub trait Lanes:
    Copy
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
{
    /// Every lane set to `x`.
    fn splat(x: f64) -> Self;
    /// `if self > other { self } else { other }` per lane (one `maxsd`/`maxpd`;
    /// unlike `f64::max` it does not order NaNs, which the step's finiteness
    /// check catches anyway).
    fn max(self, other: Self) -> Self;
    /// `if self < other { self } else { other }` per lane (`minsd`/`minpd`).
    fn min(self, other: Self) -> Self;
}

impl Lanes for f64 {
    #[inline(always)]
    fn splat(x: f64) -> Self {
        x
    }
    #[inline(always)]
    fn max(self, other: Self) -> Self {
        if self > other {
            self
        } else {
            other
        }
    }
    #[inline(always)]
    fn min(self, other: Self) -> Self {
        if self < other {
            self
        } else {
            other
        }
    }
}

/// [`Lanes`] and the arithmetic operators of a type wrapping one x86
/// register, each one intrinsic: the IEEE operations of the scalar code,
/// lane by lane. MAXPD/MINPD return the first operand where it is greater
/// (smaller), else the second, as `Lanes for f64` does; negation flips the
/// sign bit, as scalar negation does.
#[cfg(target_arch = "x86_64")]
macro_rules! register_lanes {
    ($t:ident, $set1:ident, $max:ident, $min:ident, $add:ident, $sub:ident, $mul:ident,
     $div:ident, $xor:ident) => {
        impl $crate::lanes::Lanes for $t {
            #[inline(always)]
            fn splat(x: f64) -> Self {
                unsafe { $t($set1(x)) }
            }
            #[inline(always)]
            fn max(self, other: Self) -> Self {
                unsafe { $t($max(self.0, other.0)) }
            }
            #[inline(always)]
            fn min(self, other: Self) -> Self {
                unsafe { $t($min(self.0, other.0)) }
            }
        }
        register_lanes!(@binary $t, Add, add, $add);
        register_lanes!(@binary $t, Sub, sub, $sub);
        register_lanes!(@binary $t, Mul, mul, $mul);
        register_lanes!(@binary $t, Div, div, $div);
        impl std::ops::Neg for $t {
            type Output = $t;
            #[inline(always)]
            fn neg(self) -> $t {
                unsafe { $t($xor(self.0, $set1(-0.0))) }
            }
        }
    };
    (@binary $t:ident, $trait:ident, $method:ident, $intrinsic:ident) => {
        impl std::ops::$trait for $t {
            type Output = $t;
            #[inline(always)]
            fn $method(self, rhs: $t) -> $t {
                unsafe { $t($intrinsic(self.0, rhs.0)) }
            }
        }
    };
}

#[cfg(target_arch = "x86_64")]
mod imp {
    use std::arch::x86_64::*;

    /// Two `f64` lanes in one SSE2 register (SSE2 is part of x86-64).
    #[derive(Clone, Copy)]
    pub struct F64x2(__m128d);

    impl F64x2 {
        /// Lane 0 from `*a`, lane 1 from `*b`.
        ///
        /// # Safety
        /// Both pointers must be valid for reads.
        #[inline(always)]
        pub unsafe fn gather(a: *const f64, b: *const f64) -> Self {
            unsafe { F64x2(_mm_loadh_pd(_mm_load_sd(a), b)) }
        }

        /// Lane 0 to `*a`, lane 1 to `*b`.
        ///
        /// # Safety
        /// Both pointers must be valid for writes.
        #[inline(always)]
        pub unsafe fn scatter(self, a: *mut f64, b: *mut f64) {
            unsafe {
                _mm_store_sd(a, self.0);
                _mm_storeh_pd(b, self.0);
            }
        }

        /// Lanes from `p[0]` and `p[1]` (one unaligned 16-byte load).
        ///
        /// # Safety
        /// `p` and `p + 1` must be valid for reads.
        #[inline(always)]
        pub unsafe fn load(p: *const f64) -> Self {
            unsafe { F64x2(_mm_loadu_pd(p)) }
        }

        /// Lanes to `p[0]` and `p[1]` (one unaligned 16-byte store).
        ///
        /// # Safety
        /// `p` and `p + 1` must be valid for writes.
        #[inline(always)]
        pub unsafe fn store(self, p: *mut f64) {
            unsafe { _mm_storeu_pd(p, self.0) }
        }

        /// The two lanes.
        #[inline(always)]
        pub fn lanes(self) -> [f64; 2] {
            let mut out = [0.0; 2];
            unsafe { _mm_storeu_pd(out.as_mut_ptr(), self.0) };
            out
        }
    }

    register_lanes!(
        F64x2,
        _mm_set1_pd,
        _mm_max_pd,
        _mm_min_pd,
        _mm_add_pd,
        _mm_sub_pd,
        _mm_mul_pd,
        _mm_div_pd,
        _mm_xor_pd
    );
}

/// Four `f64` lanes in one AVX register, for four contacts that share no
/// body. Every method needs AVX: use them only inside a function compiled
/// with `#[target_feature(enable = "avx")]`, called after
/// `is_x86_feature_detected!("avx")` (they are inlined into it).
#[cfg(target_arch = "x86_64")]
mod imp4 {
    use std::arch::x86_64::*;

    #[derive(Clone, Copy)]
    pub struct F64x4(__m256d);

    /// The 4 x 4 transpose: lane l of output f is element f of input l.
    #[inline(always)]
    unsafe fn transpose(r: [__m256d; 4]) -> [__m256d; 4] {
        unsafe {
            let t0 = _mm256_unpacklo_pd(r[0], r[1]);
            let t1 = _mm256_unpackhi_pd(r[0], r[1]);
            let t2 = _mm256_unpacklo_pd(r[2], r[3]);
            let t3 = _mm256_unpackhi_pd(r[2], r[3]);
            [
                _mm256_permute2f128_pd(t0, t2, 0x20),
                _mm256_permute2f128_pd(t1, t3, 0x20),
                _mm256_permute2f128_pd(t0, t2, 0x31),
                _mm256_permute2f128_pd(t1, t3, 0x31),
            ]
        }
    }

    /// [`F64x4::load_transposed`] as bare registers, for passes written
    /// with the intrinsics themselves (the energy step's).
    ///
    /// # Safety
    /// As for [`F64x4::load_transposed`].
    #[inline(always)]
    pub unsafe fn load_fields(p: [*const f64; 4]) -> [__m256d; 4] {
        unsafe { transpose(p.map(|q| _mm256_loadu_pd(q))) }
    }

    impl F64x4 {
        /// Four records of four `f64` (at `p[l]`, lane l) as four vectors of
        /// their fields: `out[f]` holds field `f` of each record.
        ///
        /// # Safety
        /// AVX must be available; each `p[l]` valid for reading 4 `f64`.
        #[inline(always)]
        pub unsafe fn load_transposed(p: [*const f64; 4]) -> [Self; 4] {
            unsafe { load_fields(p).map(F64x4) }
        }

        /// The inverse of [`F64x4::load_transposed`]: field f of record l
        /// from lane l of `fields[f]`.
        ///
        /// # Safety
        /// AVX must be available; each `p[l]` valid for writing 4 `f64`.
        #[inline(always)]
        pub unsafe fn store_transposed(fields: [Self; 4], p: [*mut f64; 4]) {
            unsafe {
                let r = transpose(fields.map(|f| f.0));
                for (q, v) in p.into_iter().zip(r) {
                    _mm256_storeu_pd(q, v);
                }
            }
        }

        /// Lanes from `p[0..4]` (one unaligned 32-byte load).
        ///
        /// # Safety
        /// AVX must be available; `p..p + 4` valid for reads.
        #[inline(always)]
        pub unsafe fn load(p: *const f64) -> Self {
            unsafe { F64x4(_mm256_loadu_pd(p)) }
        }

        /// Lanes to `p[0..4]`.
        ///
        /// # Safety
        /// AVX must be available; `p..p + 4` valid for writes.
        #[inline(always)]
        pub unsafe fn store(self, p: *mut f64) {
            unsafe { _mm256_storeu_pd(p, self.0) }
        }

        /// The four lanes.
        #[inline(always)]
        pub fn lanes(self) -> [f64; 4] {
            let mut out = [0.0; 4];
            unsafe { _mm256_storeu_pd(out.as_mut_ptr(), self.0) };
            out
        }
    }

    register_lanes!(
        F64x4,
        _mm256_set1_pd,
        _mm256_max_pd,
        _mm256_min_pd,
        _mm256_add_pd,
        _mm256_sub_pd,
        _mm256_mul_pd,
        _mm256_div_pd,
        _mm256_xor_pd
    );
}

#[cfg(target_arch = "x86_64")]
pub use imp4::{load_fields, F64x4};

#[cfg(not(target_arch = "x86_64"))]
mod imp {
    use super::Lanes;
    use std::ops::{Add, Div, Mul, Neg, Sub};

    /// Two `f64` lanes (portable fallback: the compiler vectorises what it can).
    #[derive(Clone, Copy)]
    pub struct F64x2([f64; 2]);

    impl F64x2 {
        /// Lane 0 from `*a`, lane 1 from `*b`.
        ///
        /// # Safety
        /// Both pointers must be valid for reads.
        #[inline(always)]
        pub unsafe fn gather(a: *const f64, b: *const f64) -> Self {
            unsafe { F64x2([*a, *b]) }
        }

        /// Lane 0 to `*a`, lane 1 to `*b`.
        ///
        /// # Safety
        /// Both pointers must be valid for writes.
        #[inline(always)]
        pub unsafe fn scatter(self, a: *mut f64, b: *mut f64) {
            unsafe {
                *a = self.0[0];
                *b = self.0[1];
            }
        }

        /// Lanes from `p[0]` and `p[1]`.
        ///
        /// # Safety
        /// `p` and `p + 1` must be valid for reads.
        #[inline(always)]
        pub unsafe fn load(p: *const f64) -> Self {
            unsafe { F64x2([*p, *p.add(1)]) }
        }

        /// Lanes to `p[0]` and `p[1]`.
        ///
        /// # Safety
        /// `p` and `p + 1` must be valid for writes.
        #[inline(always)]
        pub unsafe fn store(self, p: *mut f64) {
            unsafe {
                *p = self.0[0];
                *p.add(1) = self.0[1];
            }
        }

        /// The two lanes.
        #[inline(always)]
        pub fn lanes(self) -> [f64; 2] {
            self.0
        }
    }

    impl Lanes for F64x2 {
        #[inline(always)]
        fn splat(x: f64) -> Self {
            F64x2([x, x])
        }
        #[inline(always)]
        fn max(self, o: Self) -> Self {
            F64x2([self.0[0].max_lane(o.0[0]), self.0[1].max_lane(o.0[1])])
        }
        #[inline(always)]
        fn min(self, o: Self) -> Self {
            F64x2([self.0[0].min_lane(o.0[0]), self.0[1].min_lane(o.0[1])])
        }
    }

    trait Scalar {
        fn max_lane(self, o: f64) -> f64;
        fn min_lane(self, o: f64) -> f64;
    }
    impl Scalar for f64 {
        #[inline(always)]
        fn max_lane(self, o: f64) -> f64 {
            <f64 as Lanes>::max(self, o)
        }
        #[inline(always)]
        fn min_lane(self, o: f64) -> f64 {
            <f64 as Lanes>::min(self, o)
        }
    }

    macro_rules! binary {
        ($trait:ident, $method:ident, $op:tt) => {
            impl $trait for F64x2 {
                type Output = F64x2;
                #[inline(always)]
                fn $method(self, rhs: F64x2) -> F64x2 {
                    F64x2([self.0[0] $op rhs.0[0], self.0[1] $op rhs.0[1]])
                }
            }
        };
    }
    binary!(Add, add, +);
    binary!(Sub, sub, -);
    binary!(Mul, mul, *);
    binary!(Div, div, /);

    impl Neg for F64x2 {
        type Output = F64x2;
        #[inline(always)]
        fn neg(self) -> F64x2 {
            F64x2([-self.0[0], -self.0[1]])
        }
    }
}

pub use imp::F64x2;

#[cfg(test)]
mod tests {
    use super::*;

    /// Each lane of every operation gives the bits of the scalar operation,
    /// signed zeros and the order of max/min's operands included.
    #[test]
    fn lanes_match_scalar_bit_for_bit() {
        let values = [
            0.0,
            -0.0,
            1.0,
            -2.5,
            1e-300,
            3.7e12,
            0.1,
            -7.25e-5,
            f64::MIN_POSITIVE,
        ];
        for &a in &values {
            for &b in &values {
                let (x, y) = (F64x2::splat(a), F64x2::splat(b));
                let pairs: [(F64x2, f64); 8] = [
                    (x + y, a + b),
                    (x - y, a - b),
                    (x * y, a * b),
                    (x.max(y), Lanes::max(a, b)),
                    (x.min(y), Lanes::min(a, b)),
                    (-x, -a),
                    (x / F64x2::splat(3.0), a / 3.0),
                    (x.max(F64x2::splat(0.0)), Lanes::max(a, 0.0)),
                ];
                for (lanes, scalar) in pairs {
                    for lane in lanes.lanes() {
                        assert_eq!(lane.to_bits(), scalar.to_bits(), "{a} {b}");
                    }
                }
            }
        }
        let (mut out_a, mut out_b) = (0.0, 0.0);
        let v = unsafe { F64x2::gather(&1.5, &-4.0) };
        assert_eq!(v.lanes(), [1.5, -4.0]);
        unsafe { v.scatter(&mut out_a, &mut out_b) };
        assert_eq!((out_a, out_b), (1.5, -4.0));
        let mut pair = [0.0, 2.0, 3.0, 0.0];
        let w = unsafe { F64x2::load(pair.as_ptr().add(1)) };
        assert_eq!(w.lanes(), [2.0, 3.0]);
        unsafe { w.store(pair.as_mut_ptr()) };
        assert_eq!(pair, [2.0, 3.0, 3.0, 0.0]);
    }

    /// The four-lane type too, and its transposed loads and stores of
    /// four 4-field records (where the machine has AVX).
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn four_lanes_match_scalar_bit_for_bit() {
        if !std::arch::is_x86_feature_detected!("avx") {
            eprintln!("no AVX here: F64x4 is not used");
            return;
        }
        let values = [0.0, -0.0, 1.0, -2.5, 1e-300, 3.7e12, 0.1, -7.25e-5];
        for &a in &values {
            for &b in &values {
                let (x, y) = (F64x4::splat(a), F64x4::splat(b));
                let cases: [(F64x4, f64); 8] = [
                    (x + y, a + b),
                    (x - y, a - b),
                    (x * y, a * b),
                    (x.max(y), Lanes::max(a, b)),
                    (x.min(y), Lanes::min(a, b)),
                    (-x, -a),
                    (x / F64x4::splat(3.0), a / 3.0),
                    (x.max(F64x4::splat(0.0)), Lanes::max(a, 0.0)),
                ];
                for (lanes, scalar) in cases {
                    for lane in lanes.lanes() {
                        assert_eq!(lane.to_bits(), scalar.to_bits(), "{a} {b}");
                    }
                }
            }
        }
        // Record l holds 10 l + field.
        let mut records: Vec<[f64; 4]> = (0..4)
            .map(|l| std::array::from_fn(|f| (10 * l + f) as f64))
            .collect();
        let fields =
            unsafe { F64x4::load_transposed(std::array::from_fn(|l| records[l].as_ptr())) };
        for (f, v) in fields.iter().enumerate() {
            assert_eq!(v.lanes(), std::array::from_fn(|l| (10 * l + f) as f64));
        }
        let doubled = fields.map(|v| v + v);
        let ptrs: [*mut f64; 4] = std::array::from_fn(|l| records[l].as_mut_ptr());
        unsafe { F64x4::store_transposed(doubled, ptrs) };
        for (l, r) in records.iter().enumerate() {
            assert_eq!(*r, std::array::from_fn(|f| 2.0 * (10 * l + f) as f64));
        }
        let row = [1.0, 2.0, 3.0, 4.0, 5.0];
        let v = unsafe { F64x4::load(row.as_ptr().add(1)) };
        assert_eq!(v.lanes(), [2.0, 3.0, 4.0, 5.0]);
        let mut out = [0.0; 4];
        unsafe { v.store(out.as_mut_ptr()) };
        assert_eq!(out, [2.0, 3.0, 4.0, 5.0]);
    }
}
