//! The supervisor's dense linear algebra: faer's SVD, single-threaded (faer is built without rayon), which gives
//! both the pseudo-inverse of eq. (8) and the singular values that certify condition (9). A plain LU inverse of a
//! rank-deficient T returns garbage without an error (docs/design.md, "Numerics"); the SVD never does.

use faer::Mat;
use nalgebra::DMatrix;

/// A singular value decomposition A = U Σ Vᵀ, singular values in non-increasing order.
pub struct Svd {
    inner: faer::linalg::solvers::Svd<f64>,
    sigma: Vec<f64>,
}

/// Computes the full SVD of `a`. faer's SVD does not fail to converge on finite input; a non-finite input is the
/// caller's defect, and gives singular values of NaN, which every rank test below treats as rank 0.
pub fn svd(a: &DMatrix<f64>) -> Svd {
    let m = Mat::from_fn(a.nrows(), a.ncols(), |i, j| a[(i, j)]);
    match m.svd() {
        Ok(inner) => {
            let sigma = (0..a.nrows().min(a.ncols()))
                .map(|k| inner.S()[k])
                .collect();
            Svd { inner, sigma }
        }
        Err(_) => {
            let z = Mat::<f64>::zeros(a.nrows(), a.ncols());
            let inner = z
                .svd()
                .unwrap_or_else(|_| unreachable!("the zero matrix always has an SVD"));
            Svd {
                inner,
                sigma: vec![f64::NAN; a.nrows().min(a.ncols())],
            }
        }
    }
}

impl Svd {
    /// The singular values, largest first.
    pub fn singular_values(&self) -> &[f64] {
        &self.sigma
    }

    /// σ_max.
    pub fn sigma_max(&self) -> f64 {
        self.sigma.first().copied().unwrap_or(0.0)
    }

    /// σ_min.
    pub fn sigma_min(&self) -> f64 {
        self.sigma.last().copied().unwrap_or(0.0)
    }

    /// Number of singular values above `tol` (NaN counts as zero).
    pub fn rank(&self, tol: f64) -> usize {
        self.sigma.iter().filter(|&&s| s > tol).count()
    }

    /// Column k of U: for k ≥ rank, a left null vector.
    pub fn left_vector(&self, k: usize) -> Vec<f64> {
        let u = self.inner.U();
        (0..u.nrows()).map(|i| u[(i, k)]).collect()
    }

    /// The pseudo-inverse V Σ⁺ Uᵀ (cut-off eps · max(m, n) · σ_max).
    pub fn pseudoinverse(&self) -> DMatrix<f64> {
        let p = self.inner.pseudoinverse();
        DMatrix::from_fn(p.nrows(), p.ncols(), |i, j| p[(i, j)])
    }
}
