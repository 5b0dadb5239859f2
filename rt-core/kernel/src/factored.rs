//! The factored form's matrix passes (docs/plans.md): the same three products as the dense cycle's, T on the
//! state, F on τ̂_reac and K on u, each through the plan's layers instead of an M×M matrix. The observers, the laws
//! and the output are the dense cycle's own passes: only the products differ.

use fbc_contract::{ARM_BLOCK, BlockColumn, Plan, Telemetry};

/// x_f = (x_f0 − T θ0) + A′ (B θ) and ẋ_f = A′ (B ω): B's blocks once for both vectors, then A′ once for both.
#[inline(never)]
pub(crate) fn state_pass<const M: usize>(
    plan: &Plan<M>,
    theta: &[f64; M],
    omega: &[f64; M],
    x_f: &mut [f64; M],
    v_f: &mut [f64; M],
) {
    let l = &plan.layers;
    // θ's and ω's products side by side, [θ, ω] per coordinate: each entry of A′ then loads and stores one pair
    let y = blocks_pair(&l.arm_jacobian, theta, omega);
    let mut acc = [[0.0; 2]; M];
    for (a, &b) in acc.iter_mut().zip(&plan.x_f_intercept) {
        a[0] = b;
    }
    let (rows, cols, values) = l.functions.used();
    for ((&i, &j), &a) in rows.iter().zip(cols).zip(values) {
        let (i, j) = ((i as usize).min(M - 1), (j as usize).min(M - 1));
        let (s, p) = (&mut acc[i], y[j]);
        s[0] = crate::linalg::mul_add(a, p[0], s[0]);
        s[1] = crate::linalg::mul_add(a, p[1], s[1]);
    }
    for ((x, v), a) in x_f.iter_mut().zip(v_f.iter_mut()).zip(&acc) {
        *x = a[0];
        *v = a[1];
    }
}

/// G′ (−B^{-T} τ̂_reac): the function forces of eq. (4).
#[inline(always)]
pub(crate) fn forces<const M: usize>(plan: &Plan<M>, tau_reac: &[f64; M]) -> [f64; M] {
    let l = &plan.layers;
    l.forces.mul_add(
        &[0.0; M],
        &fbc_contract::blocks_times(&l.arm_force, tau_reac),
    )
}

/// K u = M_n B⁻¹ (A′⁻¹ u).
#[inline(always)]
pub(crate) fn gain<const M: usize>(plan: &Plan<M>, u: &[f64; M]) -> [f64; M] {
    let l = &plan.layers;
    fbc_contract::blocks_times(&l.arm_gain, &l.solve(u))
}

/// B x1 and B x2 in one pass over the blocks, as pairs [B x1, B x2] per row.
#[inline(always)]
fn blocks_pair<const M: usize>(
    blocks: &[BlockColumn; M],
    x1: &[f64; M],
    x2: &[f64; M],
) -> [[f64; 2]; M] {
    #[cfg(all(
        target_arch = "x86_64",
        target_feature = "avx2",
        target_feature = "fma"
    ))]
    {
        // SAFETY: the build enables AVX2 and FMA (cfg above); `blocks_pair_avx2` reads and writes only the arrays
        // it is given, within their lengths.
        unsafe { blocks_pair_avx2(blocks, x1, x2) }
    }
    #[cfg(not(all(
        target_arch = "x86_64",
        target_feature = "avx2",
        target_feature = "fma"
    )))]
    {
        let mut y = [[0.0; 2]; M];
        for (a, ((cols, p), q)) in blocks
            .chunks_exact(ARM_BLOCK)
            .zip(x1.chunks_exact(ARM_BLOCK))
            .zip(x2.chunks_exact(ARM_BLOCK))
            .enumerate()
        {
            let (mut s1, mut s2) = ([0.0; 8], [0.0; 8]);
            for ((c, &u), &v) in cols.iter().zip(p).zip(q) {
                for ((r1, r2), &b) in s1.iter_mut().zip(s2.iter_mut()).zip(&c.0) {
                    *r1 = crate::linalg::mul_add(b, u, *r1);
                    *r2 = crate::linalg::mul_add(b, v, *r2);
                }
            }
            for (k, out) in y[ARM_BLOCK * a..ARM_BLOCK * (a + 1)].iter_mut().enumerate() {
                *out = [s1[k], s2[k]];
            }
        }
        y
    }
}

/// [`blocks_pair`] in ymm registers: per block column two aligned loads, each times both vectors, the two sums
/// kept apart and paired only at the end of the block. LLVM's own code paired them at every column ([b_k, b_k,
/// b_k+1, b_k+1] by a shuffle per FMA), and the shuffles, not the FMAs, set the pass's speed. The same FMAs in the
/// same order: the same bits.
#[cfg(all(
    target_arch = "x86_64",
    target_feature = "avx2",
    target_feature = "fma"
))]
#[inline(always)]
unsafe fn blocks_pair_avx2<const M: usize>(
    blocks: &[BlockColumn; M],
    x1: &[f64; M],
    x2: &[f64; M],
) -> [[f64; 2]; M] {
    use std::arch::x86_64::*;
    let mut y = [[0.0; 2]; M];
    for (a, ((cols, p), q)) in blocks
        .chunks_exact(ARM_BLOCK)
        .zip(x1.chunks_exact(ARM_BLOCK))
        .zip(x2.chunks_exact(ARM_BLOCK))
        .enumerate()
    {
        // SAFETY: a BlockColumn is 8 f64 aligned to 32 bytes (two aligned ymm loads); the stores write the six
        // pairs (12 f64) of block a, within y.
        unsafe {
            let (mut lo1, mut hi1) = (_mm256_setzero_pd(), _mm256_setzero_pd());
            let (mut lo2, mut hi2) = (_mm256_setzero_pd(), _mm256_setzero_pd());
            for ((c, &u), &v) in cols.iter().zip(p).zip(q) {
                let lo = _mm256_load_pd(c.0.as_ptr());
                let hi = _mm256_load_pd(c.0.as_ptr().add(4));
                let (u, v) = (_mm256_set1_pd(u), _mm256_set1_pd(v));
                lo1 = _mm256_fmadd_pd(lo, u, lo1);
                hi1 = _mm256_fmadd_pd(hi, u, hi1);
                lo2 = _mm256_fmadd_pd(lo, v, lo2);
                hi2 = _mm256_fmadd_pd(hi, v, hi2);
            }
            // [r0 x1, r0 x2, r2 x1, r2 x2] and [r1 x1, r1 x2, r3 x1, r3 x2]; rows 4, 5 likewise in their low halves
            let (even, odd) = (_mm256_unpacklo_pd(lo1, lo2), _mm256_unpackhi_pd(lo1, lo2));
            let (r4, r5) = (_mm256_unpacklo_pd(hi1, hi2), _mm256_unpackhi_pd(hi1, hi2));
            let out = y[ARM_BLOCK * a..ARM_BLOCK * (a + 1)]
                .as_mut_ptr()
                .cast::<f64>();
            _mm256_storeu_pd(out, _mm256_permute2f128_pd(even, odd, 0x20));
            _mm256_storeu_pd(out.add(4), _mm256_permute2f128_pd(even, odd, 0x31));
            _mm_storeu_pd(out.add(8), _mm256_castpd256_pd128(r4));
            _mm_storeu_pd(out.add(10), _mm256_castpd256_pd128(r5));
        }
    }
    y
}

/// Fills the telemetry's x_f, ẋ_f (the state pass) for [`crate::function_state_and_laws`].
pub(crate) fn state_into<const M: usize>(
    plan: &Plan<M>,
    theta: &[f64; M],
    omega: &[f64; M],
    tel: &mut Telemetry<M>,
) {
    state_pass(plan, theta, omega, &mut tel.x_f, &mut tel.v_f);
}
