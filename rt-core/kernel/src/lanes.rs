//! Element-wise passes over M-long arrays in the widest registers that fit: blocks of four (ymm), then a pair
//! (xmm), then a single element, so that no part of an array goes through a scalar loop when a vector fits.
//!
//! A pass is written once, generic over [`Lane`], and [`run`] calls it at each offset with the lane type that fits
//! there. At M = 18 that is four ymm blocks and one xmm pair: five steps, where LLVM's own vectorisation of the same
//! loops gave four blocks and two scalar iterations (six steps, each as costly as a block), plus a runtime overlap
//! check of the two observer banks.
//!
//! Builds without AVX2 and FMA run every pass one element at a time, with the same arithmetic.

/// One SIMD register's worth of f64 lanes (or one f64), with the operations the cycle's passes use.
///
/// `min` and `max` have the x86 semantics (`minpd a, b` = `if a < b { a } else { b }`): with the limit first,
/// a NaN in the second operand passes through, so a non-finite value is never clamped into a finite one and the
/// finiteness test after the clamp still sees it.
pub(crate) trait Lane: Copy {
    /// # Safety
    /// `p` must be valid for reading as many f64 as the lane holds.
    unsafe fn load(p: *const f64) -> Self;
    /// # Safety
    /// `p` must be valid for writing as many f64 as the lane holds.
    unsafe fn store(self, p: *mut f64);
    fn splat(x: f64) -> Self;
    fn sub(self, b: Self) -> Self;
    fn add(self, b: Self) -> Self;
    fn mul(self, b: Self) -> Self;
    /// self · b + c, rounded once.
    fn mul_add(self, b: Self, c: Self) -> Self;
    /// c − self · b, rounded once.
    fn neg_mul_add(self, b: Self, c: Self) -> Self;
    /// `if self < b { self } else { b }`, lane by lane.
    fn min(self, b: Self) -> Self;
    /// `if self > b { self } else { b }`, lane by lane.
    fn max(self, b: Self) -> Self;
    /// −self (the sign bit flipped).
    fn neg(self) -> Self;
    /// Whether any lane is ±∞ or NaN.
    fn any_non_finite(self) -> bool;
    /// Whether any lane differs from b's (a NaN in either differs).
    fn any_ne(self, b: Self) -> bool;
}

impl Lane for f64 {
    #[inline(always)]
    unsafe fn load(p: *const f64) -> Self {
        // SAFETY: the caller guarantees p is readable.
        unsafe { *p }
    }
    #[inline(always)]
    unsafe fn store(self, p: *mut f64) {
        // SAFETY: the caller guarantees p is writable.
        unsafe { *p = self }
    }
    #[inline(always)]
    fn splat(x: f64) -> Self {
        x
    }
    #[inline(always)]
    fn sub(self, b: Self) -> Self {
        self - b
    }
    #[inline(always)]
    fn add(self, b: Self) -> Self {
        self + b
    }
    #[inline(always)]
    fn mul(self, b: Self) -> Self {
        self * b
    }
    #[inline(always)]
    fn mul_add(self, b: Self, c: Self) -> Self {
        super::linalg::mul_add(self, b, c)
    }
    #[inline(always)]
    fn neg_mul_add(self, b: Self, c: Self) -> Self {
        super::linalg::mul_add(-self, b, c)
    }
    #[inline(always)]
    fn min(self, b: Self) -> Self {
        if self < b { self } else { b }
    }
    #[inline(always)]
    fn max(self, b: Self) -> Self {
        if self > b { self } else { b }
    }
    #[inline(always)]
    fn neg(self) -> Self {
        -self
    }
    #[inline(always)]
    #[allow(clippy::eq_op)] // x − x is the point: it is 0 for every finite x, NaN for ±∞ and NaN
    fn any_non_finite(self) -> bool {
        self - self != 0.0
    }
    #[inline(always)]
    fn any_ne(self, b: Self) -> bool {
        self != b
    }
}

#[cfg(all(
    target_arch = "x86_64",
    target_feature = "avx2",
    target_feature = "fma"
))]
mod x86 {
    use super::Lane;
    use std::arch::x86_64::*;

    // SAFETY (every intrinsic below): the build enables AVX2 and FMA (the cfg of this module); the loads and
    // stores touch exactly the lanes their callers vouch for.
    macro_rules! lane {
        ($t:ty: $load:ident, $store:ident, $set1:ident, $setzero:ident, $sub:ident, $add:ident, $mul:ident, $fmadd:ident,
         $fnmadd:ident, $min:ident, $max:ident, $xor:ident, $cmp:ident, $movemask:ident) => {
            impl Lane for $t {
                #[inline(always)]
                unsafe fn load(p: *const f64) -> Self {
                    unsafe { $load(p) }
                }
                #[inline(always)]
                unsafe fn store(self, p: *mut f64) {
                    unsafe { $store(p, self) }
                }
                #[inline(always)]
                fn splat(x: f64) -> Self {
                    unsafe { $set1(x) }
                }
                #[inline(always)]
                fn sub(self, b: Self) -> Self {
                    unsafe { $sub(self, b) }
                }
                #[inline(always)]
                fn add(self, b: Self) -> Self {
                    unsafe { $add(self, b) }
                }
                #[inline(always)]
                fn mul(self, b: Self) -> Self {
                    unsafe { $mul(self, b) }
                }
                #[inline(always)]
                fn mul_add(self, b: Self, c: Self) -> Self {
                    unsafe { $fmadd(self, b, c) }
                }
                #[inline(always)]
                fn neg_mul_add(self, b: Self, c: Self) -> Self {
                    unsafe { $fnmadd(self, b, c) }
                }
                #[inline(always)]
                fn min(self, b: Self) -> Self {
                    unsafe { $min(self, b) }
                }
                #[inline(always)]
                fn max(self, b: Self) -> Self {
                    unsafe { $max(self, b) }
                }
                #[inline(always)]
                fn neg(self) -> Self {
                    unsafe { $xor(self, $set1(-0.0)) }
                }
                #[inline(always)]
                fn any_non_finite(self) -> bool {
                    // x − x is 0 for every finite x and NaN for ±∞ and NaN.
                    unsafe { $movemask($cmp::<_CMP_NEQ_UQ>($sub(self, self), $setzero())) != 0 }
                }
                #[inline(always)]
                fn any_ne(self, b: Self) -> bool {
                    unsafe { $movemask($cmp::<_CMP_NEQ_UQ>(self, b)) != 0 }
                }
            }
        };
    }

    lane!(__m256d: _mm256_loadu_pd, _mm256_storeu_pd, _mm256_set1_pd, _mm256_setzero_pd, _mm256_sub_pd, _mm256_add_pd,
        _mm256_mul_pd, _mm256_fmadd_pd, _mm256_fnmadd_pd, _mm256_min_pd, _mm256_max_pd, _mm256_xor_pd,
        _mm256_cmp_pd, _mm256_movemask_pd);
    lane!(__m128d: _mm_loadu_pd, _mm_storeu_pd, _mm_set1_pd, _mm_setzero_pd, _mm_sub_pd, _mm_add_pd, _mm_mul_pd,
        _mm_fmadd_pd, _mm_fnmadd_pd, _mm_min_pd, _mm_max_pd, _mm_xor_pd, _mm_cmp_pd, _mm_movemask_pd);
}

/// A pass over arrays of length M, run at each offset by [`run`].
pub(crate) trait Pass {
    /// Processes elements `i .. i + width of L`.
    ///
    /// # Safety
    /// `i + (lanes of L) ≤ M` for the M of the arrays the pass reads and writes.
    unsafe fn at<L: Lane>(&mut self, i: usize);
}

/// Runs `pass` over 0..M: ymm blocks, then an xmm pair, then one element (each bound a constant of M, so the
/// whole pass unrolls into straight-line code).
#[inline(always)]
pub(crate) fn run<const M: usize, P: Pass>(pass: &mut P) {
    #[cfg(all(
        target_arch = "x86_64",
        target_feature = "avx2",
        target_feature = "fma"
    ))]
    {
        use std::arch::x86_64::{__m128d, __m256d};
        let mut i = 0;
        while i + 4 <= M {
            // SAFETY: i + 4 ≤ M.
            unsafe { pass.at::<__m256d>(i) };
            i += 4;
        }
        if M - i >= 2 {
            // SAFETY: i + 2 ≤ M.
            unsafe { pass.at::<__m128d>(i) };
            i += 2;
        }
        if i < M {
            // SAFETY: i + 1 ≤ M.
            unsafe { pass.at::<f64>(i) };
        }
    }
    #[cfg(not(all(
        target_arch = "x86_64",
        target_feature = "avx2",
        target_feature = "fma"
    )))]
    for i in 0..M {
        // SAFETY: i + 1 ≤ M.
        unsafe { pass.at::<f64>(i) };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// y = max(−1, min(1, a·x − b)) and flags, through whatever lane types the build uses.
    struct Probe<const M: usize> {
        a: [f64; M],
        b: [f64; M],
        y: [f64; M],
        visits: [u32; M],
        non_finite: bool,
        clipped: bool,
    }

    impl<const M: usize> Pass for Probe<M> {
        unsafe fn at<L: Lane>(&mut self, i: usize) {
            unsafe {
                let a = L::load(self.a.as_ptr().add(i));
                let b = L::load(self.b.as_ptr().add(i));
                let t = a
                    .mul(L::splat(0.5))
                    .mul_add(L::splat(2.0), b.neg())
                    .sub(L::splat(0.0));
                let y = L::splat(1.0).neg().max(L::splat(1.0).min(t));
                self.non_finite |= t.any_non_finite();
                self.clipped |= y.any_ne(t);
                y.store(self.y.as_mut_ptr().add(i));
                // Count the visit of every element this lane covers (its width is what the store wrote).
                let ones = L::splat(1.0);
                let mut mark = [0.0f64; 4];
                ones.store(mark.as_mut_ptr());
                for (k, m) in mark.iter().enumerate() {
                    if *m == 1.0 {
                        self.visits[i + k] += 1;
                    }
                }
            }
        }
    }

    fn check<const M: usize>() {
        let a: [f64; M] = std::array::from_fn(|k| (k as f64 * 0.37).sin() * 3.0);
        let b: [f64; M] = std::array::from_fn(|k| (k as f64 * 0.11).cos());
        let mut p = Probe {
            a,
            b,
            y: [f64::NAN; M],
            visits: [0; M],
            non_finite: false,
            clipped: false,
        };
        run::<M, _>(&mut p);
        assert_eq!(p.visits, [1; M], "M = {M}: every element exactly once");
        let mut clipped = false;
        for k in 0..M {
            let t = super::super::linalg::mul_add(a[k] * 0.5, 2.0, -b[k]);
            assert_eq!(p.y[k], t.clamp(-1.0, 1.0), "M = {M}, element {k}");
            clipped |= t.abs() > 1.0;
        }
        assert_eq!(p.clipped, clipped);
        assert!(!p.non_finite);
        // A NaN or ±∞ anywhere, the last element included, is seen, and a NaN is not clamped into range.
        for (bad, k) in [
            (f64::NAN, M - 1),
            (f64::INFINITY, 0),
            (f64::NEG_INFINITY, M / 2),
        ] {
            let mut a = a;
            a[k] = bad;
            let mut p = Probe {
                a,
                b,
                y: [0.0; M],
                visits: [0; M],
                non_finite: false,
                clipped: false,
            };
            run::<M, _>(&mut p);
            assert!(p.non_finite, "M = {M}: {bad} at {k} not seen");
            if bad.is_nan() {
                assert!(p.y[k].is_nan(), "M = {M}: NaN clamped to {}", p.y[k]);
            }
        }
    }

    #[test]
    fn passes_cover_every_element_once_and_see_every_non_finite_value() {
        check::<1>();
        check::<2>();
        check::<3>();
        check::<5>();
        check::<6>();
        check::<7>();
        check::<18>();
        check::<72>();
    }
}
