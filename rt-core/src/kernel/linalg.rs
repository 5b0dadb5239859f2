//! Mat-vec kernels for the cycle: column-major axpy over compile-time sizes, which LLVM unrolls and vectorises
//! over the rows (NOTES-numerics.md §3).
//!
//! Every multiply-add is one fused instruction where the build has FMA ([`mul_add`]): Rust never contracts
//! `a * b + c` on its own. At M = 18 the bare mat-vec got 1.2–1.4× faster; the whole cycle gained much less
//! (below), because its time is not the sum of its mat-vecs' arithmetic.
//!
//! The sums build up in a local array that is stored once at the end. Accumulating straight into the `&mut`
//! output was 1.5–3× slower once inlined into a caller (measured in `tools/benches/control.rs`): LLVM then kept
//! the output in memory and reloaded and stored it for every column.

use crate::abi::ColMajor;

/// y = A x.
#[inline]
pub fn mat_vec<const M: usize>(a: &ColMajor<M>, x: &[f64; M], y: &mut [f64; M]) {
    let mut acc = [0.0; M];
    for (col, &xj) in a.cols.iter().zip(x) {
        for (s, &aij) in acc.iter_mut().zip(col) {
            *s = mul_add(aij, xj, *s);
        }
    }
    *y = acc;
}

/// y1 = b1 + A x1 and y2 = A x2 in one pass over A: T is read once for positions and velocities.
#[inline]
pub fn mat_vec_pair<const M: usize>(
    a: &ColMajor<M>,
    b1: &[f64; M],
    x1: &[f64; M],
    x2: &[f64; M],
    y1: &mut [f64; M],
    y2: &mut [f64; M],
) {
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

/// a b + c, rounded once, in one instruction when the build targets FMA (x86-64-v3, which `.cargo/config.toml`
/// sets and `platform::check_cpu` enforces); otherwise the plain expression, since `f64::mul_add` without FMA is a
/// libm call about 17× slower (NOTES-numerics.md).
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
