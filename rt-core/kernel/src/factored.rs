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

/// Fills the telemetry's x_f, ẋ_f (the state pass) for [`crate::function_state_and_laws`].
pub(crate) fn state_into<const M: usize>(
    plan: &Plan<M>,
    theta: &[f64; M],
    omega: &[f64; M],
    tel: &mut Telemetry<M>,
) {
    state_pass(plan, theta, omega, &mut tel.x_f, &mut tel.v_f);
}
