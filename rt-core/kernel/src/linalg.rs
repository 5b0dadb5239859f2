//! Mat-vec kernels for the cycle: column-major axpy over compile-time sizes, which LLVM unrolls and vectorises
//! over the rows (docs/design.md, "Numerics").
//!
//! Every multiply-add is one fused instruction where the build has FMA ([`mul_add`]): Rust never contracts
//! `a * b + c` on its own. At M = 18 the bare mat-vec got 1.2–1.4× faster; the whole cycle gained much less
//! (below), because its time is not the sum of its mat-vecs' arithmetic.
//!
//! The sums build up in a local array that is stored once at the end. Accumulating straight into the `&mut`
//! output was 1.5–3× slower once inlined into a caller (measured in `tools/benches/control.rs`): LLVM then kept
//! the output in memory and reloaded and stored it for every column.

use fbc_contract::ColMajor;
use std::borrow::Borrow;

/// Up to this many rows the mat-vecs use the forms tuned for registers (two partial sums, the AVX2 pair). Above
/// it their sums no longer fit in registers, and both forms were slower than the plain loop at M = 72.
const REGISTER_ROWS: usize = 32;

/// y = A x.
///
/// Up to 32 rows the columns go in pairs into two partial sums ([`mat_vec_parts`]), so each row's chain of
/// dependent FMAs is half as long. In the cycle, F τ̂_reac and K u each wait on the step before, and the shorter
/// chain made the whole cycle 3–8 % faster at M = 18 (interleaved A/B rounds), while a bare mat-vec ran at the same
/// speed. Larger matrices keep one sum: there the accumulators no longer fit in registers and the second set was
/// slower at 72.
///
/// `cols[j]` is column j: the plan's [`ColMajor::cols`], or plain `[[f64; M]; M]` (the benchmarks' reference).
#[inline]
pub fn mat_vec<const M: usize, C: Borrow<[f64; M]>>(cols: &[C; M], x: &[f64; M], y: &mut [f64; M]) {
    let (first, second) = mat_vec_parts(cols, x);
    if M > REGISTER_ROWS {
        *y = first;
        return;
    }
    for ((yi, &e), &o) in y.iter_mut().zip(&first).zip(&second) {
        *yi = e + o;
    }
}

/// A x as two partial sums, A x = first + second, for a caller that adds them in a pass of its own (the cycle adds
/// them where it uses them, so the product never goes through memory). Up to 32 rows, `first` holds the even
/// columns and `second` the odd ones; above, `first` holds all of them and `second` is zero.
#[inline(always)]
pub fn mat_vec_parts<const M: usize, C: Borrow<[f64; M]>>(
    cols: &[C; M],
    x: &[f64; M],
) -> ([f64; M], [f64; M]) {
    if M > REGISTER_ROWS {
        let mut acc = [0.0; M];
        for (col, &xj) in cols.iter().zip(x) {
            for (s, &aij) in acc.iter_mut().zip(col.borrow()) {
                *s = mul_add(aij, xj, *s);
            }
        }
        return (acc, [0.0; M]);
    }
    let (mut even, mut odd) = ([0.0; M], [0.0; M]);
    let (pairs, last) = cols.as_chunks::<2>();
    let (xpairs, xlast) = x.as_chunks::<2>();
    for ([c0, c1], &[x0, x1]) in pairs.iter().zip(xpairs) {
        let (c0, c1) = (c0.borrow(), c1.borrow());
        for (((s0, s1), &a0), &a1) in even.iter_mut().zip(odd.iter_mut()).zip(c0).zip(c1) {
            *s0 = mul_add(a0, x0, *s0);
            *s1 = mul_add(a1, x1, *s1);
        }
    }
    for (col, &xj) in last.iter().zip(xlast) {
        for (s, &aij) in even.iter_mut().zip(col.borrow()) {
            *s = mul_add(aij, xj, *s);
        }
    }
    (even, odd)
}

/// y1 = b1 + A x1 and y2 = A x2 in one pass over A: T is read once for positions and velocities.
///
/// The pass needs nothing but the motor state and the plan (b1 is the plan's intercept x_f0 − T θ0): the cycle runs
/// it first, ahead of the observers, whose chain the rest of the cycle waits on (see [`cycle`](super::cycle)).
///
/// With AVX2 and FMA (the build's x86-64-v3) this is written with intrinsics: left to itself, LLVM vectorised the
/// two interleaved sums with a `vperm2f128` shuffle per column (the two accumulators sit side by side, 2 lanes out
/// of step at M = 18). The intrinsic form made the cycle 7–11 % faster at M = 18 and gives the same bits; it is
/// used up to `REGISTER_ROWS` rows (at 72, with its sums in memory, it was 8 % slower).
#[inline]
pub fn mat_vec_pair<const M: usize>(
    a: &ColMajor<M>,
    b1: &[f64; M],
    x1: &[f64; M],
    x2: &[f64; M],
    y1: &mut [f64; M],
    y2: &mut [f64; M],
) {
    #[cfg(all(
        target_arch = "x86_64",
        target_feature = "avx2",
        target_feature = "fma"
    ))]
    if M <= REGISTER_ROWS {
        // SAFETY: the build enables AVX2 and FMA (cfg above); `pair_avx2` touches only the arrays it is given,
        // within their length M.
        unsafe { pair_avx2(a, b1, x1, x2, y1, y2) }
        return;
    }
    {
        let mut acc1 = *b1;
        let mut acc2 = [0.0; M];
        for ((col, &x1j), &x2j) in a.cols.iter().zip(x1).zip(x2) {
            for ((s1, s2), &aij) in acc1.iter_mut().zip(acc2.iter_mut()).zip(col) {
                *s1 = mul_add(aij, x1j, *s1);
                *s2 = mul_add(aij, x2j, *s2);
            }
        }
        *y1 = acc1;
        *y2 = acc2;
    }
}

/// Rows in blocks of four (ymm), then a pair, then a single row; the block loop's bounds are constants of M, so
/// LLVM unrolls it and keeps the sums in registers where they fit.
///
/// The pair of rows left over (M % 4 ≥ 2, as at M = 18) is one ymm for both vectors, [y1, y1, y2, y2], instead of
/// an xmm each: 18 fewer FMAs a cycle at M = 18, where this pass is limited by FMAs. The cycle took 0.959–0.965 of
/// its time with two xmm (five interleaved A/B rounds in one process; bit-identical results).
#[cfg(all(
    target_arch = "x86_64",
    target_feature = "avx2",
    target_feature = "fma"
))]
#[inline(always)]
unsafe fn pair_avx2<const M: usize>(
    a: &ColMajor<M>,
    b1: &[f64; M],
    x1: &[f64; M],
    x2: &[f64; M],
    y1: &mut [f64; M],
    y2: &mut [f64; M],
) {
    use std::arch::x86_64::*;
    let (blocks, rest) = (M / 4, M % 4);
    let mut acc1 = *b1;
    let mut acc2 = [0.0; M];
    let (p1, p2) = (acc1.as_mut_ptr(), acc2.as_mut_ptr());
    let pair = 4 * blocks;
    let single = pair + (rest & 2);
    // SAFETY (every access in this function): offsets 4c..4c+3 for c < M/4, then `pair` and `pair + 1` when
    // M % 4 ≥ 2, then `single` = M − 1 when M is odd: all below M, in `col`, `acc1` and `acc2` alike.
    let mut tail = if rest >= 2 {
        unsafe { _mm256_set_pd(0.0, 0.0, *p1.add(pair + 1), *p1.add(pair)) }
    } else {
        unsafe { _mm256_setzero_pd() }
    };
    // Each column takes its two scalars with one broadcast load each: with the plan's intercept, x1 is θ itself.
    // Before it (ABI 9), the pass took θ_j − θ0_j: in each column (a scalar load, a subtraction and a broadcast
    // from a register), the cycle took 1/0.968 of its time with the differences taken first, vectorised, into a
    // stack array; and that took 1/0.969 of this one's (`kernel_ratio`, 16 alternated pairs at M = 18).
    for ((col, x1j), &x2j) in a.cols.iter().zip(x1).zip(x2) {
        let col = col.as_ptr();
        unsafe {
            let (s1, s2) = (_mm256_broadcast_sd(x1j), _mm256_set1_pd(x2j));
            for c in 0..blocks {
                let v = _mm256_loadu_pd(col.add(4 * c));
                let (q1, q2) = (p1.add(4 * c), p2.add(4 * c));
                _mm256_storeu_pd(q1, _mm256_fmadd_pd(v, s1, _mm256_loadu_pd(q1)));
                _mm256_storeu_pd(q2, _mm256_fmadd_pd(v, s2, _mm256_loadu_pd(q2)));
            }
            if rest >= 2 {
                // [a_pair, a_pair+1] twice, against [x1j, x1j, x2j, x2j]
                // (an unaligned load: LLVM folds it into one vbroadcastf128 from memory)
                let v = _mm256_broadcast_pd(&_mm_loadu_pd(col.add(pair)));
                tail = _mm256_fmadd_pd(v, _mm256_blend_pd(s1, s2, 0b1100), tail);
            }
            if rest % 2 == 1 {
                let v = *col.add(single);
                *p1.add(single) = v.mul_add(*x1j, *p1.add(single));
                *p2.add(single) = v.mul_add(x2j, *p2.add(single));
            }
        }
    }
    if rest >= 2 {
        unsafe {
            _mm_storeu_pd(p1.add(pair), _mm256_castpd256_pd128(tail));
            _mm_storeu_pd(p2.add(pair), _mm256_extractf128_pd(tail, 1));
        }
    }
    *y1 = acc1;
    *y2 = acc2;
}

/// a b + c, rounded once, in one instruction when the build targets FMA (x86-64-v3, which `.cargo/config.toml`
/// sets and `platform::check_cpu` enforces); otherwise the plain expression, since `f64::mul_add` without FMA is a
/// libm call about 17× slower (docs/design.md, "Numerics").
#[inline(always)]
pub fn mul_add(a: f64, b: f64, c: f64) -> f64 {
    #[cfg(target_feature = "fma")]
    {
        a.mul_add(b, c)
    }
    #[cfg(not(target_feature = "fma"))]
    {
        a * b + c
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Deterministic entries of mixed sign and magnitude.
    fn entry(k: usize) -> f64 {
        let k = k as f64;
        (k * 0.618_033_988_7).fract() * 4.0 - 2.0 + (k * 0.1).sin()
    }

    fn check<const M: usize>() {
        let mut a = ColMajor::<M> {
            cols: [fbc_contract::Column([0.0; M]); M],
        };
        for j in 0..M {
            for i in 0..M {
                a.set(i, j, entry(i * 31 + j * 7 + 1));
            }
        }
        let x1: [f64; M] = std::array::from_fn(|j| entry(j + 1000));
        let x2: [f64; M] = std::array::from_fn(|j| entry(j + 2000));
        let b1: [f64; M] = std::array::from_fn(|j| entry(j + 3000));
        let naive = |x: &[f64; M], b: &[f64; M]| -> [f64; M] {
            std::array::from_fn(|i| b[i] + (0..M).map(|j| a.get(i, j) * x[j]).sum::<f64>())
        };
        let (want1, want2) = (naive(&x1, &b1), naive(&x2, &[0.0; M]));
        let (mut y, mut y1, mut y2) = ([f64::NAN; M], [f64::NAN; M], [f64::NAN; M]);
        mat_vec(&a.cols, &x2, &mut y);
        let mut plain = [f64::NAN; M];
        mat_vec(&a.cols.map(|c| c.0), &x2, &mut plain);
        assert_eq!(
            plain.map(f64::to_bits),
            y.map(f64::to_bits),
            "plain columns, M={M}"
        );
        mat_vec_pair(&a, &b1, &x1, &x2, &mut y1, &mut y2);
        // Summation order differs from the naive one (pairs of columns, fused multiply-adds): agreement to a few
        // ulps of the sum of magnitudes, on every row, including the rows past the last block of four.
        let tol = 1e-14 * (M as f64) * 4.0;
        for i in 0..M {
            assert!((y[i] - want2[i]).abs() <= tol, "mat_vec M={M} row {i}");
            assert!((y1[i] - want1[i]).abs() <= tol, "pair y1 M={M} row {i}");
            assert!((y2[i] - want2[i]).abs() <= tol, "pair y2 M={M} row {i}");
        }
    }

    #[test]
    fn mat_vecs_agree_with_the_definition_for_every_remainder_of_four() {
        check::<1>();
        check::<2>();
        check::<3>();
        check::<5>();
        check::<7>();
        check::<18>();
        check::<33>();
        check::<72>();
    }
}
