//! The collapsed variational bound of one view with uncertain inputs and one noise variance,
//! assembled as GPy's `VarDTC.inference` does (spec 1.3, 2.1), plus the posterior pieces.
//!
//! Y enters raw: GPy's BayesianGPLVM/MRD use no normaliser by default (spec 1.5), so any
//! centring is the caller's business. Kmm gets GPy's fixed `1e-8` jitter and `jitchol`'s
//! escalation if its Cholesky still fails; the added jitter is silently kept, as in GPy.
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::factor::{cholesky_in_place, cholesky_in_place_scratch};
use faer::linalg::matmul::matmul;
use faer::linalg::triangular_inverse::invert_lower_triangular;
use faer::linalg::triangular_solve::{
    solve_lower_triangular_in_place, solve_upper_triangular_in_place,
};
use faer::{Accum, Mat, MatRef, Par};

use crate::error::{Error, Result};

/// VarDTC's fixed diagonal jitter on Kmm (`const_jitter`).
pub const KMM_JITTER: f64 = 1e-8;
/// VarDTC's floor on the noise variance when forming the precision.
pub const NOISE_FLOOR: f64 = 1e-8;
const LOG_2PI: f64 = 1.837_877_066_409_345_5;

/// The bound of one view and its partial derivatives (GPy's `grad_dict`) and posterior.
#[derive(Clone, Debug)]
pub struct VarDtc {
    /// F_v, the view's part of the bound (without the KL).
    pub log_marginal: f64,
    /// dL/dpsi0[n], the same for every n.
    pub dl_dpsi0: f64,
    /// dL/dpsi1 (N x M, row-major).
    pub dl_dpsi1: Vec<f64>,
    /// dL/dpsi2 (M x M, symmetric, row-major), the same for every n.
    pub dl_dpsi2: Vec<f64>,
    /// dL/dKmm holding psi fixed (M x M).
    pub dl_dkmm: Mat<f64>,
    /// dL/d(noise variance).
    pub dl_dnoise: f64,
    /// `inv(Kmm + beta psi2) psi1' beta Y` (M x D).
    pub woodbury_vector: Mat<f64>,
    /// `inv(Kmm) - inv(Kmm + beta psi2)` (M x M).
    pub woodbury_inv: Mat<f64>,
}

/// Lower Cholesky factor as GPy's `jitchol(A, maxtries=5)`: plain first; on failure add
/// `mean(diag A) * 1e-6 * 10^k` (k = 0..4) to the diagonal, and give up after that.
pub fn jitchol(a: MatRef<'_, f64>, what: &'static str) -> Result<Mat<f64>> {
    if let Some(l) = cholesky(a, 0.0) {
        return Ok(l);
    }
    let n = a.nrows();
    let diag: Vec<f64> = (0..n).map(|i| a[(i, i)]).collect();
    if diag.iter().any(|&d| d <= 0.0 || !d.is_finite()) {
        return Err(Error::NotPositiveDefinite { what });
    }
    let mut jitter = diag.iter().sum::<f64>() / n as f64 * 1e-6;
    for _ in 0..5 {
        if let Some(l) = cholesky(a, jitter) {
            tracing::warn!(
                what,
                jitter,
                "added jitter to make the matrix positive definite"
            );
            return Ok(l);
        }
        jitter *= 10.0;
    }
    Err(Error::NotPositiveDefinite { what })
}

/// Lower Cholesky of `a + jitter I` (upper triangle zeroed), `None` if not positive definite.
fn cholesky(a: MatRef<'_, f64>, jitter: f64) -> Option<Mat<f64>> {
    let n = a.nrows();
    let mut l = Mat::from_fn(n, n, |i, j| match i.cmp(&j) {
        std::cmp::Ordering::Less => 0.0,
        std::cmp::Ordering::Equal => a[(i, i)] + jitter,
        std::cmp::Ordering::Greater => a[(i, j)],
    });
    let mut buf = MemBuffer::new(cholesky_in_place_scratch::<f64>(
        n,
        Par::Seq,
        Default::default(),
    ));
    let ok = cholesky_in_place(
        l.as_mut(),
        Default::default(),
        Par::Seq,
        MemStack::new(&mut buf),
        Default::default(),
    )
    .is_ok();
    (ok && (0..n).all(|i| l[(i, i)].is_finite() && l[(i, i)] > 0.0)).then_some(l)
}

/// `a * b` into a new matrix.
fn mul(a: MatRef<'_, f64>, b: MatRef<'_, f64>) -> Mat<f64> {
    let mut out = Mat::zeros(a.nrows(), b.ncols());
    matmul(out.as_mut(), Accum::Replace, a, b, 1.0, Par::Seq);
    out
}

/// `l' x l` (GPy's `backsub_both_sides(Lm, x)` with `l = inv(Lm)`).
fn sandwich(l: MatRef<'_, f64>, x: MatRef<'_, f64>) -> Mat<f64> {
    mul(l.transpose(), mul(x, l).as_ref())
}

/// `(x + x') / 2`, to remove rounding asymmetry where the math is symmetric.
fn symmetrise(x: &mut Mat<f64>) {
    for i in 0..x.nrows() {
        for j in 0..i {
            let v = 0.5 * (x[(i, j)] + x[(j, i)]);
            x[(i, j)] = v;
            x[(j, i)] = v;
        }
    }
}

/// Inputs of one view's bound.
pub struct VarDtcInput<'a> {
    /// K(Z, Z) without jitter (M x M).
    pub kmm: MatRef<'a, f64>,
    /// sum_n psi0[n] (= N sf2 for RBF).
    pub psi0_sum: f64,
    /// psi1 (N x M).
    pub psi1: MatRef<'a, f64>,
    /// psi2 = sum_n psi2n (M x M).
    pub psi2: MatRef<'a, f64>,
    /// The view's data (N x D), as the model sees it.
    pub y: MatRef<'a, f64>,
    /// trace(Y Y'), cached by the caller.
    pub tr_yyt: f64,
    pub noise_variance: f64,
}

/// GPy's `VarDTC.inference` for uncertain inputs and homoscedastic noise.
pub fn var_dtc(inp: &VarDtcInput<'_>) -> Result<VarDtc> {
    let m = inp.kmm.nrows();
    let (n, d) = (inp.y.nrows(), inp.y.ncols() as f64);
    let beta = 1.0 / inp.noise_variance.max(NOISE_FLOOR);

    let mut kmm = inp.kmm.to_owned();
    for i in 0..m {
        kmm[(i, i)] += KMM_JITTER;
    }
    let lm = jitchol(kmm.as_ref(), "Kmm")?;
    let mut lm_inv = Mat::zeros(m, m);
    invert_lower_triangular(lm_inv.as_mut(), lm.as_ref(), Par::Seq);

    // A = inv(Lm) (beta psi2) inv(Lm)', B = I + A.
    let mut a = mul(mul(lm_inv.as_ref(), inp.psi2).as_ref(), lm_inv.transpose());
    for v in a.col_iter_mut().flat_map(|c| c.iter_mut()) {
        *v *= beta;
    }
    let mut b = a.clone();
    for i in 0..m {
        b[(i, i)] += 1.0;
    }
    let lb = jitchol(b.as_ref(), "B")?;

    // E = inv(LB) inv(Lm) psi1' beta Y; wv = inv(Lm') inv(LB') E.
    let mut e = mul(inp.psi1.transpose(), inp.y);
    for v in e.col_iter_mut().flat_map(|c| c.iter_mut()) {
        *v *= beta;
    }
    solve_lower_triangular_in_place(lm.as_ref(), e.as_mut(), Par::Seq);
    solve_lower_triangular_in_place(lb.as_ref(), e.as_mut(), Par::Seq);
    let mut f = e.clone();
    solve_upper_triangular_in_place(lb.transpose(), f.as_mut(), Par::Seq);
    let mut wv = f.clone();
    solve_upper_triangular_in_place(lm.transpose(), wv.as_mut(), Par::Seq);
    let data_fit = e.squared_norm_l2();

    // inv(B) from inv(LB); P = inv(LB') (D I + E E') inv(LB) = D inv(B) + F F'.
    let mut lb_inv = Mat::zeros(m, m);
    invert_lower_triangular(lb_inv.as_mut(), lb.as_ref(), Par::Seq);
    let mut b_inv = mul(lb_inv.transpose(), lb_inv.as_ref());
    symmetrise(&mut b_inv);
    let mut p = mul(f.as_ref(), f.transpose());
    for j in 0..m {
        for i in 0..m {
            p[(i, j)] += d * b_inv[(i, j)];
        }
    }

    let tr_a: f64 = (0..m).map(|i| a[(i, i)]).sum();
    let log_diag_lb: f64 = (0..m).map(|i| lb[(i, i)].ln()).sum();
    let nd = n as f64 * d;
    let lik_1 = -0.5 * nd * (LOG_2PI - beta.ln()) - 0.5 * beta * inp.tr_yyt;
    let lik_2 = -0.5 * d * (beta * inp.psi0_sum - tr_a);
    let lik_3 = -d * log_diag_lb;
    let lik_4 = 0.5 * data_fit;
    let log_marginal = lik_1 + lik_2 + lik_3 + lik_4;

    // Winv = inv(Lm') (I - inv(B)) inv(Lm).
    let mut i_minus_binv = -b_inv;
    for i in 0..m {
        i_minus_binv[(i, i)] += 1.0;
    }
    let mut woodbury_inv = sandwich(lm_inv.as_ref(), i_minus_binv.as_ref());
    symmetrise(&mut woodbury_inv);
    let wvwv = mul(wv.as_ref(), wv.transpose());
    // dL_dKmm = inv(Lm')(-P/2 - D B/2 + D I) inv(Lm) = D Winv/2 - wv wv'/2 - D inv(Lm') A inv(Lm)/2.
    let mut kak = sandwich(lm_inv.as_ref(), a.as_ref());
    symmetrise(&mut kak);
    let mut dl_dkmm = Mat::zeros(m, m);
    let mut dl_dpsi2 = vec![0.0; m * m];
    for i in 0..m {
        for j in 0..m {
            let wi = woodbury_inv[(i, j)];
            dl_dkmm[(i, j)] = 0.5 * d * wi - 0.5 * wvwv[(i, j)] - 0.5 * d * kak[(i, j)];
            dl_dpsi2[i * m + j] = 0.5 * beta * (d * wi - wvwv[(i, j)]);
        }
    }

    let sum_ap: f64 = (0..m)
        .map(|j| (0..m).map(|i| a[(i, j)] * p[(i, j)]).sum::<f64>())
        .sum();
    let dl_dnoise = -0.5 * nd * beta
        + 0.5 * inp.tr_yyt * beta * beta
        + 0.5 * d * (beta * beta * inp.psi0_sum - beta * tr_a)
        + beta * (0.5 * sum_ap - data_fit);

    // dL_dpsi1 = beta Y wv' (N x M), stored row-major.
    let mut dl_dpsi1 = vec![0.0; n * m];
    {
        let mut out = faer::MatMut::from_row_major_slice_mut(&mut dl_dpsi1, n, m);
        matmul(
            out.as_mut(),
            Accum::Replace,
            inp.y,
            wv.transpose(),
            beta,
            Par::Seq,
        );
    }

    let out = VarDtc {
        log_marginal,
        dl_dpsi0: -0.5 * d * beta,
        dl_dpsi1,
        dl_dpsi2,
        dl_dkmm,
        dl_dnoise,
        woodbury_vector: wv,
        woodbury_inv,
    };
    if !(out.log_marginal.is_finite() && out.dl_dnoise.is_finite()) {
        return Err(Error::NonFiniteBound);
    }
    Ok(out)
}
