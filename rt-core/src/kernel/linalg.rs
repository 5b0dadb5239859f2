//! Mat-vec kernels for the cycle: column-major axpy over compile-time sizes, which LLVM unrolls and vectorises
//! over the rows (NOTES-numerics.md §3: about 50 ns at M = 18, 3–4× faster than faer's matmul there).

use crate::abi::ColMajor;

/// y = A x.
#[inline]
pub fn mat_vec<const M: usize>(a: &ColMajor<M>, x: &[f64; M], y: &mut [f64; M]) {
    *y = [0.0; M];
    for (col, &xj) in a.cols.iter().zip(x) {
        for (yi, &aij) in y.iter_mut().zip(col) {
            *yi += aij * xj;
        }
    }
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
    *y1 = *b1;
    *y2 = [0.0; M];
    for ((col, &x1j), &x2j) in a.cols.iter().zip(x1).zip(x2) {
        for ((y1i, y2i), &aij) in y1.iter_mut().zip(y2.iter_mut()).zip(col) {
            *y1i += aij * x1j;
            *y2i += aij * x2j;
        }
    }
}
