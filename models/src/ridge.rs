//! Ridge regression with the penalty chosen by efficient leave-one-out cross-validation,
//! as scikit-learn's `RidgeCV` / `RidgeClassifierCV` in their default (generalised
//! cross-validation) mode: one eigendecomposition serves every alpha.
//!
//! With centred, weight-scaled features `Xw` (n x p) and targets `Yw`, and the
//! eigendecomposition `Xw Xw' = U diag(l) U'` (computed from the smaller of the n x n Gram
//! matrix and the p x p covariance), the hat matrix of ridge with an unpenalised intercept is
//! `H = s s' / W + U diag(l / (l + alpha)) U'` (`s` = square roots of the weights, `W` their
//! sum), the leave-one-out residual of case i is `r_i / (1 - H_ii)`, and the coefficients are
//! `Xw' U diag(1 / (l + alpha)) U' Yw`.
//!
//! The tests check it against nalgebra's normal equations and refits by hand.

use faer::{Mat, MatRef, Side};

/// The alphas of aeon's MiniRocket classifier: `logspace(-3, 3, 10)`.
pub fn default_alphas() -> Vec<f64> {
    (0..10).map(|i| 10f64.powf(-3.0 + 6.0 * i as f64 / 9.0)).collect()
}

/// A fitted multi-target ridge regression.
#[derive(Debug, Clone, PartialEq)]
pub struct RidgeFit {
    /// The alpha of least leave-one-out squared error (the smallest among equals).
    pub alpha: f64,
    /// Leave-one-out sum of squared errors (weighted space) per alpha tried.
    pub loo_errors: Vec<f64>,
    /// `targets x p` coefficients, row-major.
    pub coef: Vec<f64>,
    /// Intercept per target.
    pub intercept: Vec<f64>,
}

/// Fits ridge regressions of the `k` targets `y` (n x k, row-major) on `x` (n x p,
/// row-major) with case weights `w`, choosing one alpha for all targets by leave-one-out
/// squared error. Errors are messages for the caller to wrap.
///
/// The dense algebra (the Gram or covariance product, its symmetric eigendecomposition) is
/// faer's, blocked and on every core: with nalgebra's unblocked eigensolver the 6495 x 6495
/// Gram matrix of the Table 1 training windows took most of MiniRocket's 11 minutes (issue 16).
pub fn fit_cv(x: &[f64], n: usize, p: usize, y: &[f64], k: usize, w: &[f64], alphas: &[f64]) -> Result<RidgeFit, String> {
    if n < 2 || p == 0 || k == 0 || x.len() != n * p || y.len() != n * k || w.len() != n || alphas.is_empty() {
        return Err(format!("ridge: inconsistent sizes (n {n}, p {p}, k {k}, x {}, y {}, w {})", x.len(), y.len(), w.len()));
    }
    if w.iter().any(|&v| !(v.is_finite() && v > 0.0)) || alphas.iter().any(|&a| !(a.is_finite() && a > 0.0)) {
        return Err("ridge: weights and alphas must be positive".into());
    }
    let total: f64 = w.iter().sum();
    let mut x_mean = vec![0.0; p];
    let mut y_mean = vec![0.0; k];
    for i in 0..n {
        for j in 0..p {
            x_mean[j] += w[i] * x[i * p + j];
        }
        for t in 0..k {
            y_mean[t] += w[i] * y[i * k + t];
        }
    }
    x_mean.iter_mut().chain(y_mean.iter_mut()).for_each(|m| *m /= total);
    let s: Vec<f64> = w.iter().map(|v| v.sqrt()).collect();
    let xw = Mat::<f64>::from_fn(n, p, |i, j| s[i] * (x[i * p + j] - x_mean[j]));
    let yw = Mat::<f64>::from_fn(n, k, |i, t| s[i] * (y[i * k + t] - y_mean[t]));
    let eig_err = |e| format!("ridge: the eigendecomposition did not converge ({e:?})");

    // U (n x r) and l (r) of Xw Xw' from the smaller side.
    let (u, l) = if n <= p {
        let gram = xw.as_ref() * xw.as_ref().transpose();
        let eig = gram.self_adjoint_eigen(Side::Lower).map_err(eig_err)?;
        keep_positive(eig.U(), &eigenvalues(&eig), None)
    } else {
        let cov = xw.as_ref().transpose() * xw.as_ref();
        let eig = cov.self_adjoint_eigen(Side::Lower).map_err(eig_err)?;
        // U = Xw V diag(1 / sqrt(l)).
        keep_positive(eig.U(), &eigenvalues(&eig), Some(xw.as_ref()))
    };
    let r = l.len();
    let uty = u.as_ref().transpose() * yw.as_ref(); // r x k
    let mut loo_errors = Vec::with_capacity(alphas.len());
    for &alpha in alphas {
        let shrink: Vec<f64> = l.iter().map(|&li| li / (li + alpha)).collect();
        let scaled = Mat::<f64>::from_fn(r, k, |j, t| uty[(j, t)] * shrink[j]);
        let fitted = u.as_ref() * scaled.as_ref(); // n x k: P_alpha Yw
        let mut err = 0.0;
        for i in 0..n {
            let hat: f64 = (0..r).map(|j| u[(i, j)] * u[(i, j)] * shrink[j]).sum();
            let denom = 1.0 - w[i] / total - hat;
            // A case that alone fixes its own fit (H_ii = 1) has no leave-one-out residual.
            let denom = if denom.abs() < 1e-12 { 1e-12 } else { denom };
            for t in 0..k {
                let res = (yw[(i, t)] - fitted[(i, t)]) / denom;
                err += res * res;
            }
        }
        loo_errors.push(err);
    }
    let mut best = 0;
    for (i, &e) in loo_errors.iter().enumerate() {
        if e < loo_errors[best] {
            best = i;
        }
    }
    let alpha = alphas[best];
    let inv = Mat::<f64>::from_fn(r, k, |j, t| uty[(j, t)] / (l[j] + alpha));
    let coef_m = xw.as_ref().transpose() * (u.as_ref() * inv.as_ref()); // p x k
    let mut coef = vec![0.0; k * p];
    let mut intercept = vec![0.0; k];
    for t in 0..k {
        let mut dot = 0.0;
        for j in 0..p {
            coef[t * p + j] = coef_m[(j, t)];
            dot += x_mean[j] * coef_m[(j, t)];
        }
        intercept[t] = y_mean[t] - dot;
    }
    if coef.iter().chain(&intercept).any(|v| !v.is_finite()) {
        return Err("ridge: the fit is not finite".into());
    }
    Ok(RidgeFit { alpha, loo_errors, coef, intercept })
}

fn eigenvalues(eig: &faer::linalg::solvers::SelfAdjointEigen<f64>) -> Vec<f64> {
    let d = eig.S().column_vector();
    (0..d.nrows()).map(|i| d[i]).collect()
}

/// Keeps the eigenpairs of clearly positive eigenvalue (the others carry no signal and only
/// rounding), as columns of U; with `xw`, maps covariance eigenvectors V to U = Xw V / sqrt(l).
fn keep_positive(vectors: MatRef<'_, f64>, values: &[f64], xw: Option<MatRef<'_, f64>>) -> (Mat<f64>, Vec<f64>) {
    let max = values.iter().fold(0.0f64, |m, &v| m.max(v));
    let keep: Vec<usize> = (0..values.len()).filter(|&j| values[j] > max * 1e-12 && values[j] > 0.0).collect();
    let l: Vec<f64> = keep.iter().map(|&j| values[j]).collect();
    let v = Mat::<f64>::from_fn(vectors.nrows(), keep.len(), |i, c| vectors[(i, keep[c])]);
    let u = match xw {
        None => v,
        Some(xw) => {
            let u = xw * v.as_ref();
            Mat::<f64>::from_fn(u.nrows(), u.ncols(), |i, c| u[(i, c)] / l[c].sqrt())
        }
    };
    (u, l)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use nalgebra::DMatrix;

    /// Ridge by the normal equations with an unpenalised intercept, for one alpha.
    fn direct(x: &[f64], n: usize, p: usize, y: &[f64], alpha: f64) -> (Vec<f64>, f64) {
        let xm: Vec<f64> = (0..p).map(|j| (0..n).map(|i| x[i * p + j]).sum::<f64>() / n as f64).collect();
        let ym = y.iter().sum::<f64>() / n as f64;
        let xc = DMatrix::from_fn(n, p, |i, j| x[i * p + j] - xm[j]);
        let yc = DMatrix::from_fn(n, 1, |i, _| y[i] - ym);
        let a = xc.transpose() * &xc + DMatrix::identity(p, p) * alpha;
        let b = xc.transpose() * yc;
        let c = a.lu().solve(&b).unwrap();
        let coef: Vec<f64> = c.iter().copied().collect();
        let b0 = ym - coef.iter().zip(&xm).map(|(c, m)| c * m).sum::<f64>();
        (coef, b0)
    }

    fn data(n: usize, p: usize) -> (Vec<f64>, Vec<f64>) {
        let x: Vec<f64> = (0..n * p).map(|i| ((i * 7919 % 101) as f64 / 50.0 - 1.0) + (i % 3) as f64 * 0.1).collect();
        let y: Vec<f64> = (0..n).map(|i| x[i * p] * 2.0 - x[i * p + 1] + 0.3 + ((i * 31 % 7) as f64 - 3.0) * 0.05).collect();
        (x, y)
    }

    #[test]
    fn matches_normal_equations_on_both_sides() {
        for (n, p) in [(30, 5), (8, 20)] {
            let (x, y) = data(n, p);
            let fit = fit_cv(&x, n, p, &y, 1, &vec![1.0; n], &[0.5]).unwrap();
            let (coef, b0) = direct(&x, n, p, &y, 0.5);
            for (a, b) in fit.coef.iter().zip(&coef) {
                assert!((a - b).abs() < 1e-8, "{n}x{p}: {a} vs {b}");
            }
            assert!((fit.intercept[0] - b0).abs() < 1e-8);
        }
    }

    #[test]
    fn leave_one_out_error_matches_refitting() {
        let (n, p) = (12, 4);
        let (x, y) = data(n, p);
        let alpha = 0.3;
        let fit = fit_cv(&x, n, p, &y, 1, &vec![1.0; n], &[alpha]).unwrap();
        let mut err = 0.0;
        for out in 0..n {
            let xs: Vec<f64> = (0..n).filter(|&i| i != out).flat_map(|i| x[i * p..(i + 1) * p].to_vec()).collect();
            let ys: Vec<f64> = (0..n).filter(|&i| i != out).map(|i| y[i]).collect();
            let (c, b0) = direct(&xs, n - 1, p, &ys, alpha);
            let pred = b0 + (0..p).map(|j| c[j] * x[out * p + j]).sum::<f64>();
            err += (y[out] - pred).powi(2);
        }
        assert!((fit.loo_errors[0] - err).abs() < 1e-8 * err.max(1.0), "{} vs {err}", fit.loo_errors[0]);
    }

    #[test]
    fn default_alphas_are_aeons() {
        let a = default_alphas();
        assert_eq!(a.len(), 10);
        assert!((a[0] - 1e-3).abs() < 1e-15 && (a[9] - 1e3).abs() < 1e-9);
    }
}
