//! The factored plan's arithmetic on the supervisor's side (docs/plans.md): a step's sparse LU of fT_a, computed
//! once per step, the Woodbury correction of the substituted rows, and the certificate's bounds from the layers.

use nalgebra::DMatrix;

/// A sparse row: (column, value) pairs.
pub type Row = Vec<(usize, f64)>;

/// The rows of a dense matrix, zeros dropped.
pub fn sparse_rows(a: &DMatrix<f64>) -> Vec<Row> {
    (0..a.nrows())
        .map(|i| {
            (0..a.ncols())
                .filter(|&j| a[(i, j)] != 0.0)
                .map(|j| (j, a[(i, j)]))
                .collect()
        })
        .collect()
}

/// Σ_j row_j x_j.
pub fn row_dot(row: &[(usize, f64)], x: &[f64]) -> f64 {
    row.iter().map(|&(j, a)| a * x[j]).sum()
}

/// P A Q = L U for a square sparse A, by Gaussian elimination with Markowitz's pivot order and threshold
/// pivoting: each pivot is the entry with the fewest (r − 1)(c − 1) among those at least a tenth of their
/// column's largest. For the paper's function matrices this gives factors with no fill-in: a sum row
/// x_1 + … + x_N over N − 1 differences x_1 − x_k is an arrowhead once the sum row goes last.
#[derive(Debug, Clone, PartialEq)]
pub struct SparseLu {
    /// L below the diagonal, row k in pivot order, columns in pivot positions.
    pub lower: Vec<Row>,
    /// U above the diagonal, likewise.
    pub upper: Vec<Row>,
    /// U's diagonal.
    pub pivot: Vec<f64>,
    /// Pivot k is row `row_order[k]` of A.
    pub row_order: Vec<usize>,
    /// Pivot k is column `col_order[k]` of A.
    pub col_order: Vec<usize>,
}

/// Pivots at least this fraction of their column's largest active entry (threshold pivoting).
const PIVOT_THRESHOLD: f64 = 0.1;

impl SparseLu {
    /// The factors of `a`, or `None` if `a` is not square or is singular to working precision.
    pub fn factor(a: &DMatrix<f64>) -> Option<SparseLu> {
        let n = a.nrows();
        if a.ncols() != n || n == 0 {
            return None;
        }
        let scale = a.amax();
        let tiny = f64::EPSILON * n as f64 * scale;
        let mut w = a.clone();
        let (mut row_done, mut col_done) = (vec![false; n], vec![false; n]);
        let mut row_count: Vec<usize> = (0..n)
            .map(|i| (0..n).filter(|&j| w[(i, j)] != 0.0).count())
            .collect();
        let mut col_count: Vec<usize> = (0..n)
            .map(|j| (0..n).filter(|&i| w[(i, j)] != 0.0).count())
            .collect();
        let mut lower_by_row: Vec<Row> = vec![Vec::new(); n];
        let mut upper_by_col: Vec<Row> = Vec::with_capacity(n);
        let (mut row_order, mut col_order, mut pivot) = (
            Vec::with_capacity(n),
            Vec::with_capacity(n),
            Vec::with_capacity(n),
        );
        for k in 0..n {
            let mut best: Option<(usize, usize, usize, f64)> = None;
            for j in (0..n).filter(|&j| !col_done[j]) {
                let big = (0..n)
                    .filter(|&i| !row_done[i])
                    .fold(0.0f64, |m, i| m.max(w[(i, j)].abs()));
                if big <= tiny {
                    continue;
                }
                for i in (0..n).filter(|&i| !row_done[i]) {
                    let v = w[(i, j)].abs();
                    if v == 0.0 || v < PIVOT_THRESHOLD * big {
                        continue;
                    }
                    let cost = (row_count[i] - 1) * (col_count[j] - 1);
                    if best.is_none_or(|(_, _, c, b)| cost < c || (cost == c && v > b)) {
                        best = Some((i, j, cost, v));
                    }
                }
            }
            let (pi, pj, _, _) = best?;
            let p = w[(pi, pj)];
            row_done[pi] = true;
            col_done[pj] = true;
            row_order.push(pi);
            col_order.push(pj);
            pivot.push(p);
            let urow: Row = (0..n)
                .filter(|&c| !col_done[c] && w[(pi, c)] != 0.0)
                .map(|c| (c, w[(pi, c)]))
                .collect();
            for c in (0..n).filter(|&c| w[(pi, c)] != 0.0) {
                col_count[c] -= 1;
            }
            let below: Vec<usize> = (0..n)
                .filter(|&r| !row_done[r] && w[(r, pj)] != 0.0)
                .collect();
            for r in below {
                let l = w[(r, pj)] / p;
                lower_by_row[r].push((k, l));
                w[(r, pj)] = 0.0;
                row_count[r] -= 1;
                for &(c, u) in &urow {
                    let before = w[(r, c)];
                    let after = before - l * u;
                    w[(r, c)] = after;
                    match (before == 0.0, after == 0.0) {
                        (true, false) => {
                            row_count[r] += 1;
                            col_count[c] += 1;
                        }
                        (false, true) => {
                            row_count[r] -= 1;
                            col_count[c] -= 1;
                        }
                        _ => {}
                    }
                }
            }
            upper_by_col.push(urow);
        }
        let mut col_position = vec![0; n];
        for (k, &c) in col_order.iter().enumerate() {
            col_position[c] = k;
        }
        let lower = row_order
            .iter()
            .map(|&r| std::mem::take(&mut lower_by_row[r]))
            .collect();
        let upper = upper_by_col
            .into_iter()
            .map(|row| {
                let mut row: Row = row.into_iter().map(|(c, v)| (col_position[c], v)).collect();
                row.sort_by_key(|&(c, _)| c);
                row
            })
            .collect();
        Some(SparseLu {
            lower,
            upper,
            pivot,
            row_order,
            col_order,
        })
    }

    /// Entries of L and U off the diagonal.
    pub fn entries(&self) -> (usize, usize) {
        (
            self.lower.iter().map(Vec::len).sum(),
            self.upper.iter().map(Vec::len).sum(),
        )
    }

    /// A⁻¹ b.
    pub fn solve(&self, b: &[f64]) -> Vec<f64> {
        let n = self.pivot.len();
        let mut y = vec![0.0; n];
        for k in 0..n {
            y[k] = b[self.row_order[k]] - row_dot(&self.lower[k], &y);
        }
        let mut w = vec![0.0; n];
        for k in (0..n).rev() {
            w[k] = (y[k] - row_dot(&self.upper[k], &w)) / self.pivot[k];
        }
        let mut z = vec![0.0; n];
        for (k, &c) in self.col_order.iter().enumerate() {
            z[c] = w[k];
        }
        z
    }

    /// A⁻ᵀ b.
    pub fn solve_transposed(&self, b: &[f64]) -> Vec<f64> {
        let n = self.pivot.len();
        let mut c: Vec<f64> = self.col_order.iter().map(|&q| b[q]).collect();
        let mut v = vec![0.0; n];
        for k in 0..n {
            v[k] = c[k] / self.pivot[k];
            for &(p, u) in &self.upper[k] {
                c[p] -= u * v[k];
            }
        }
        let mut z = vec![0.0; n];
        for k in (0..n).rev() {
            let t = v[k];
            for &(p, l) in &self.lower[k] {
                v[p] -= l * t;
            }
            z[self.row_order[k]] = t;
        }
        z
    }
}

/// A′ = A + U Vᵀ for rows `rows` of A replaced (row r_k gains V_k), and A′⁻¹ = A⁻¹ − W R by Woodbury:
/// W = A⁻¹ U, R = (I + Vᵀ W)⁻¹ Vᵀ A⁻¹.
#[derive(Debug, Clone, PartialEq)]
pub struct Correction {
    /// W's columns.
    pub cols: Vec<Vec<f64>>,
    /// R's rows.
    pub rows: Vec<Vec<f64>>,
    /// ‖V‖_F: bounds how far A′'s largest singular value is from A's.
    pub change_norm: f64,
    /// ‖W‖_F ‖R‖_F: bounds ‖A′⁻¹ − A⁻¹‖₂.
    pub inverse_change_norm: f64,
}

impl Correction {
    /// The correction for rows `rows` of A, row `rows[k]` replaced by `new_rows[k]`. `None` if A′ is singular
    /// (I + Vᵀ W is: det A′ = det A · det(I + Vᵀ W)).
    pub fn new(lu: &SparseLu, a: &[Row], rows: &[usize], new_rows: &[Row]) -> Option<Correction> {
        let n = lu.pivot.len();
        let k = rows.len();
        let changes: Vec<Vec<f64>> = rows
            .iter()
            .zip(new_rows)
            .map(|(&r, new)| {
                let mut v = vec![0.0; n];
                for &(j, x) in new {
                    v[j] += x;
                }
                for &(j, x) in &a[r] {
                    v[j] -= x;
                }
                v
            })
            .collect();
        let cols: Vec<Vec<f64>> = rows
            .iter()
            .map(|&r| {
                let mut e = vec![0.0; n];
                e[r] = 1.0;
                lu.solve(&e)
            })
            .collect();
        let s = DMatrix::from_fn(k, k, |i, j| {
            (i == j) as u8 as f64
                + changes[i]
                    .iter()
                    .zip(&cols[j])
                    .map(|(a, b)| a * b)
                    .sum::<f64>()
        });
        let s_inv = s.clone().try_inverse()?;
        // det S = det A′ / det A: a substitution that makes A′ singular shows here as a tiny or huge S⁻¹
        if !s_inv.iter().all(|x| x.is_finite()) {
            return None;
        }
        let y: Vec<Vec<f64>> = changes.iter().map(|v| lu.solve_transposed(v)).collect();
        let rows_r: Vec<Vec<f64>> = (0..k)
            .map(|i| {
                (0..n)
                    .map(|c| (0..k).map(|j| s_inv[(i, j)] * y[j][c]).sum())
                    .collect()
            })
            .collect();
        let frob = |m: &[Vec<f64>]| m.iter().flatten().map(|x| x * x).sum::<f64>().sqrt();
        Some(Correction {
            change_norm: frob(&changes),
            inverse_change_norm: frob(&cols) * frob(&rows_r),
            cols,
            rows: rows_r,
        })
    }

    /// A′⁻¹ b given A⁻¹ b.
    pub fn apply(&self, solved: &mut [f64], b: &[f64]) {
        for (w, r) in self.cols.iter().zip(&self.rows) {
            let s: f64 = r.iter().zip(b).map(|(x, y)| x * y).sum();
            for (z, &c) in solved.iter_mut().zip(w) {
                *z -= c * s;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn test_matrix(n: usize) -> DMatrix<f64> {
        // an arrowhead (a sum row over differences) and some scattered entries
        DMatrix::from_fn(n, n, |i, j| match (i, j) {
            (0, _) => 1.0,
            (i, 0) => 1.0 + 0.1 * i as f64,
            (i, j) if i == j => -1.0 - 0.01 * j as f64,
            (i, j) if (i * 7 + j * 3) % 11 == 0 => 0.3,
            _ => 0.0,
        })
    }

    #[test]
    fn lu_solves_and_transposed_solves_agree_with_a_dense_inverse() {
        for n in [1, 2, 5, 12, 30] {
            let a = test_matrix(n);
            let lu = SparseLu::factor(&a).expect("regular");
            let inv = a.clone().try_inverse().unwrap();
            let b: Vec<f64> = (0..n).map(|k| (k as f64 * 0.7).sin()).collect();
            let x = lu.solve(&b);
            let xt = lu.solve_transposed(&b);
            let bv = nalgebra::DVector::from_vec(b.clone());
            let want = &inv * &bv;
            let want_t = inv.transpose() * &bv;
            for i in 0..n {
                assert!((x[i] - want[i]).abs() < 1e-12, "n {n} row {i}");
                assert!(
                    (xt[i] - want_t[i]).abs() < 1e-12,
                    "n {n} row {i} (transposed)"
                );
            }
        }
    }

    #[test]
    fn arrowheads_factor_without_fill_in() {
        let n = 48;
        let a = DMatrix::from_fn(n, n, |i, j| match (i, j) {
            (0, _) => 1.0,
            (_, 0) => 1.0,
            (i, j) if i == j => -1.0,
            _ => 0.0,
        });
        let lu = SparseLu::factor(&a).unwrap();
        let (l, u) = lu.entries();
        assert!(l + u <= 2 * (n - 1), "{l} + {u} entries off the diagonal");
    }

    #[test]
    fn singular_matrices_are_not_factored() {
        let mut a = test_matrix(6);
        let r0: Vec<f64> = a.row(1).iter().copied().collect();
        for (j, v) in r0.into_iter().enumerate() {
            a[(2, j)] = 2.0 * v;
        }
        assert!(SparseLu::factor(&a).is_none());
    }

    #[test]
    fn woodbury_gives_the_inverse_of_the_substituted_matrix() {
        let n = 12;
        let a = test_matrix(n);
        let lu = SparseLu::factor(&a).unwrap();
        let rows = sparse_rows(&a);
        let subs = [3usize, 7];
        let new_rows: Vec<Row> = vec![vec![(3, 2.0), (4, 0.5)], vec![(1, 1.0), (7, -3.0)]];
        let c = Correction::new(&lu, &rows, &subs, &new_rows).unwrap();
        let mut a2 = a.clone();
        for (&r, new) in subs.iter().zip(&new_rows) {
            a2.row_mut(r).fill(0.0);
            for &(j, v) in new {
                a2[(r, j)] = v;
            }
        }
        let inv2 = a2.try_inverse().unwrap();
        let b: Vec<f64> = (0..n).map(|k| 1.0 + k as f64).collect();
        let mut x = lu.solve(&b);
        c.apply(&mut x, &b);
        let want = inv2 * nalgebra::DVector::from_vec(b);
        for i in 0..n {
            assert!(
                (x[i] - want[i]).abs() < 1e-11,
                "row {i}: {} vs {}",
                x[i],
                want[i]
            );
        }
    }
}
