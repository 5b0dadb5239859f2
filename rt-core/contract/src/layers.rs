//! The factored form of a plan (docs/plans.md): T = fT_r = A′ B, with B = aT_r = aT_v vT_r block-diagonal (one
//! 6×6 block per arm, eq. 7's lower layers at θ0) and A′ the step's function matrix fT_a with the substituted rows
//! (a limit's mode t_PL = ĉ B, eq. 13, ĉ on one arm's coordinates). Then
//!
//! - x_f = x_f0 + A′ B (θ − θ0) and ẋ_f = A′ B ω (eq. 5),
//! - f_f = G′ (−B^{-T}) τ̂_reac (eq. 4, G′ the force rows over the arm coordinates),
//! - τ = M_n B⁻¹ A′⁻¹ u + τ̂_dis (eq. 8),
//!
//! where A′⁻¹ comes from the step's sparse LU of fT_a (constant for a step, factored once) and a Woodbury
//! correction for the substituted rows: A′⁻¹ u = A⁻¹ u − W (R u), W = A⁻¹ U (M×k), R = (I + Vᵀ W)⁻¹ Vᵀ A⁻¹ (k×M),
//! U the substituted rows' unit vectors and V their changes.
//!
//! Everything here is fixed-size, so that the plan stays one `#[repr(C)]` type in shared memory: every sparse
//! matrix has room for [`SPARSE_PER_ROW`] · M entries, and at most [`MAX_CORRECTIONS`] rows are corrected. A role
//! whose factors do not fit gets the dense form. Only the entries in use are hashed, checked and read.

use crate::Column;
use bytemuck::Zeroable;
use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;

/// Motors (and arm coordinates) per arm: the size of the blocks of B.
pub const ARM_BLOCK: usize = 6;
/// Room per row, on average, in each sparse matrix of a factored plan: the matrices hold up to this many entries
/// times M. The paper's role for N arms uses 2 M in fT_a and M in its LU factors.
pub const SPARSE_PER_ROW: usize = 8;
/// Most substituted rows a factored plan corrects.
pub const MAX_CORRECTIONS: usize = 8;

/// One column of an arm's 6×6 block, padded to 8 rows (rows 6 and 7 zero), so that a block's column is one
/// 64-byte stretch the kernel reads as two 256-bit loads.
#[repr(C)]
#[repr(align(32))]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Zeroable)]
pub struct BlockColumn(pub [f64; 8]);

/// A sparse M×M matrix as a list of entries (row, column, value), the first `entries` of the flattened arrays.
///
/// A list, not rows with their ends: the paper's factors have mostly empty or one-entry rows (an LU of an
/// arrowhead has its entries in one row per axis), and the cycle then spent its time on the rows, not the entries.
/// Products sum the entries in order. The LU's factors are ordered so that the solves can run down the list
/// ([`Layers::solve`]): L by rows ascending, U by rows descending.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend, Zeroable)]
pub struct Sparse<const M: usize> {
    /// Entries in use, at most [`Sparse::CAPACITY`].
    pub entries: u64,
    /// Zero.
    pub reserved: u64,
    pub row: [[u32; SPARSE_PER_ROW]; M],
    pub col: [[u32; SPARSE_PER_ROW]; M],
    pub value: [[f64; SPARSE_PER_ROW]; M],
}

impl<const M: usize> Sparse<M> {
    /// Room for entries.
    pub const CAPACITY: usize = SPARSE_PER_ROW * M;

    /// Entries in use, clamped to the room, so that a plan that was never validated cannot make a reader go out
    /// of bounds or panic.
    #[inline(always)]
    pub fn entries(&self) -> usize {
        (self.entries as usize).min(Self::CAPACITY)
    }

    /// The entries in use: rows, columns, values.
    #[inline(always)]
    pub fn used(&self) -> (&[u32], &[u32], &[f64]) {
        let n = self.entries();
        (
            &self.row.as_flattened()[..n],
            &self.col.as_flattened()[..n],
            &self.value.as_flattened()[..n],
        )
    }

    /// y = b + S x (S x alone for b = 0).
    #[inline(always)]
    pub fn mul_add(&self, b: &[f64; M], x: &[f64; M]) -> [f64; M] {
        let mut y = *b;
        let (rows, cols, values) = self.used();
        for ((&i, &j), &a) in rows.iter().zip(cols).zip(values) {
            let i = (i as usize).min(M - 1);
            y[i] = fma(a, x[(j as usize).min(M - 1)], y[i]);
        }
        y
    }

    /// Fills the matrix with `entries` (row, column, value), in their order. Returns how many, or `None` if they
    /// do not fit (the matrix is then left empty). The room past them is left as it was: nothing hashes or reads
    /// it, and clearing it cost a substitution at 288 motors 37 KB of writes per matrix.
    pub fn fill(
        &mut self,
        entries: impl IntoIterator<Item = (usize, usize, f64)>,
    ) -> Option<usize> {
        self.reserved = 0;
        let mut n = 0;
        for (i, j, v) in entries {
            if n == Self::CAPACITY {
                self.entries = 0;
                return None;
            }
            self.row.as_flattened_mut()[n] = i as u32;
            self.col.as_flattened_mut()[n] = j as u32;
            self.value.as_flattened_mut()[n] = v;
            n += 1;
        }
        self.entries = n as u64;
        Some(n)
    }
}

/// The layers of a factored plan (the module's doc).
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend, Zeroable)]
pub struct Layers<const M: usize> {
    /// B = aT_r at θ0: column j holds ∂x_a/∂θ_j on arm a's six coordinates 6a..6a+6, a = j / 6.
    pub arm_jacobian: [BlockColumn; M],
    /// M_n B⁻¹: column j (arm coordinate j of arm a) holds J_n,k (B_a⁻¹)_(k, j) for arm a's motors k.
    pub arm_gain: [BlockColumn; M],
    /// −B^{-T} (eq. 4's F̂_ext,a = −aT_r^{-T} τ̂_reac): column j (motor j) holds its torque's share of the forces on
    /// arm a's six coordinates.
    pub arm_force: [BlockColumn; M],
    /// R of the Woodbury correction, a row per corrected row (the first `corrections`).
    pub correction_rows: [Column<M>; MAX_CORRECTIONS],
    /// W of the Woodbury correction, a column per corrected row.
    pub correction_cols: [Column<M>; MAX_CORRECTIONS],
    /// A′: the function rows over the arm coordinates, substituted rows included.
    pub functions: Sparse<M>,
    /// G′: the force map's rows over the arm coordinates (substituted rows empty: a limit has no force term).
    pub forces: Sparse<M>,
    /// L of the step's LU, P A Q = L U, strictly below the diagonal (unit diagonal), in pivot order, by rows
    /// ascending.
    pub lower: Sparse<M>,
    /// U strictly above the diagonal, each row divided by its pivot, in pivot order, by rows descending.
    pub upper: Sparse<M>,
    /// 1 / U_ii.
    pub inv_pivot: [f64; M],
    /// P: pivot i is row `row_order[i]` of A.
    pub row_order: [u32; M],
    /// Q⁻¹: column (arm coordinate) c of A is pivot `col_position[c]`, so that the solve gathers its result
    /// (z_c = w at c's pivot) instead of scattering it into a cleared array.
    pub col_position: [u32; M],
    /// Corrected rows in use, at most [`MAX_CORRECTIONS`].
    pub corrections: u64,
    /// Zero. Makes the layers a multiple of 32 bytes.
    pub reserved: [u64; 3],
}

impl<const M: usize> Layers<M> {
    /// The corrections in use, clamped to the room there is.
    #[inline(always)]
    pub fn correction_count(&self) -> usize {
        (self.corrections as usize).min(MAX_CORRECTIONS)
    }

    /// A′⁻¹ u: the LU's two triangular solves, then the Woodbury correction.
    #[inline(always)]
    pub fn solve(&self, u: &[f64; M]) -> [f64; M] {
        let k = self.correction_count();
        // R u first: it depends on u alone, so its sums overlap the solves' chains.
        let mut ru = [0.0; MAX_CORRECTIONS];
        for (r, row) in ru.iter_mut().zip(&self.correction_rows[..k]) {
            *r = dot(row, u);
        }
        // L y = P u: L's entries by rows ascending, so each y_j is final before a later row reads it
        let mut y: [f64; M] = std::array::from_fn(|i| u[(self.row_order[i] as usize).min(M - 1)]);
        let (rows, cols, values) = self.lower.used();
        for ((&i, &j), &l) in rows.iter().zip(cols).zip(values) {
            let i = (i as usize).min(M - 1);
            y[i] = fma(-l, y[(j as usize).min(M - 1)], y[i]);
        }
        // U w = y with U's rows divided by their pivots: w_i = y_i / U_ii − Σ (U_ij / U_ii) w_j, rows descending
        let mut w: [f64; M] = std::array::from_fn(|i| y[i] * self.inv_pivot[i]);
        let (rows, cols, values) = self.upper.used();
        for ((&i, &j), &a) in rows.iter().zip(cols).zip(values) {
            let i = (i as usize).min(M - 1);
            w[i] = fma(-a, w[(j as usize).min(M - 1)], w[i]);
        }
        let mut z: [f64; M] =
            std::array::from_fn(|c| w[(self.col_position[c] as usize).min(M - 1)]);
        for (col, &r) in self.correction_cols[..k].iter().zip(&ru) {
            for (zi, &c) in z.iter_mut().zip(col.iter()) {
                *zi = fma(-c, r, *zi);
            }
        }
        z
    }

    /// A′ B x.
    pub fn jacobian_times(&self, x: &[f64; M]) -> [f64; M] {
        self.functions
            .mul_add(&[0.0; M], &blocks_times(&self.arm_jacobian, x))
    }

    /// M_n B⁻¹ A′⁻¹ y: the gain K applied to y.
    pub fn gain_times(&self, y: &[f64; M]) -> [f64; M] {
        blocks_times(&self.arm_gain, &self.solve(y))
    }
}

/// diag(B_0, B_1, …) x for the plan's block columns.
#[inline(always)]
pub fn blocks_times<const M: usize>(blocks: &[BlockColumn; M], x: &[f64; M]) -> [f64; M] {
    let mut y = [0.0; M];
    for (a, (cols, xs)) in blocks
        .chunks_exact(ARM_BLOCK)
        .zip(x.chunks_exact(ARM_BLOCK))
        .enumerate()
    {
        let mut acc = [0.0; 8];
        for (c, &xj) in cols.iter().zip(xs) {
            for (s, &b) in acc.iter_mut().zip(&c.0) {
                *s = fma(b, xj, *s);
            }
        }
        y[ARM_BLOCK * a..ARM_BLOCK * (a + 1)].copy_from_slice(&acc[..ARM_BLOCK]);
    }
    y
}

#[inline(always)]
fn dot<const M: usize>(a: &[f64; M], b: &[f64; M]) -> f64 {
    a.iter().zip(b).fold(0.0, |s, (&x, &y)| fma(x, y, s))
}

/// a b + c in one rounding where the build has FMA (as the kernel's `linalg::mul_add`).
#[inline(always)]
pub fn fma(a: f64, b: f64, c: f64) -> f64 {
    #[cfg(target_feature = "fma")]
    {
        a.mul_add(b, c)
    }
    #[cfg(not(target_feature = "fma"))]
    {
        a * b + c
    }
}
