//! The collapsed variational bound of one view with uncertain inputs and one noise variance,
//! assembled as GPy's `VarDTC.inference` does (spec 1.3, 2.1), plus the posterior pieces.
//!
//! Y enters raw: GPy's BayesianGPLVM/MRD use no normaliser by default (spec 1.5), so any
//! centring is the caller's business. Kmm gets GPy's fixed `1e-8` jitter and `jitchol`'s
//! escalation if its Cholesky still fails; the added jitter is silently kept, as in GPy.
//!
//! Every M x M intermediate lives in a [`VarDtcWorkspace`] kept between evaluations: fresh
//! matrices each time made the allocator grow and trim its heap around them, and the page
//! faults cost more than the algebra.
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::factor::{cholesky_in_place, cholesky_in_place_scratch};
use faer::linalg::matmul::matmul;
use faer::linalg::matmul::triangular::{matmul as triangular_matmul, BlockStructure};
use faer::linalg::triangular_inverse::invert_lower_triangular;
use faer::linalg::triangular_solve::{
    solve_lower_triangular_in_place, solve_upper_triangular_in_place,
};
use faer::{Accum, Mat, MatMut, MatRef, Par};

use crate::error::{Error, Result};

/// VarDTC's fixed diagonal jitter on Kmm (`const_jitter`).
pub const KMM_JITTER: f64 = 1e-8;
/// VarDTC's floor on the noise variance when forming the precision.
pub const NOISE_FLOOR: f64 = 1e-8;
const LOG_2PI: f64 = 1.837_877_066_409_345_5;

/// The bound of one view and its partial derivatives (GPy's `grad_dict`) and posterior; the
/// matrices are borrowed from the [`VarDtcWorkspace`].
#[derive(Clone, Copy, Debug)]
pub struct VarDtc<'w> {
    /// F_v, the view's part of the bound (without the KL).
    pub log_marginal: f64,
    /// dL/dpsi0[n], the same for every n.
    pub dl_dpsi0: f64,
    /// dL/dpsi1 (N x M, row-major).
    pub dl_dpsi1: &'w [f64],
    /// dL/dpsi2 (M x M, symmetric, row-major), the same for every n.
    pub dl_dpsi2: &'w [f64],
    /// dL/dKmm holding psi fixed (M x M).
    pub dl_dkmm: MatRef<'w, f64>,
    /// dL/d(noise variance).
    pub dl_dnoise: f64,
    /// `inv(Kmm + beta psi2) psi1' beta Y` (M x D).
    pub woodbury_vector: MatRef<'w, f64>,
    /// `inv(Kmm) - inv(Kmm + beta psi2)` (M x M).
    pub woodbury_inv: MatRef<'w, f64>,
}

/// The matrices of one view's [`var_dtc`], reused from one evaluation to the next.
#[derive(Clone, Debug)]
pub struct VarDtcWorkspace {
    kmm: Mat<f64>,
    lm: Mat<f64>,
    lm_inv: Mat<f64>,
    /// Left factor of the products `x l` (M x M).
    tmp: Mat<f64>,
    a: Mat<f64>,
    b: Mat<f64>,
    lb: Mat<f64>,
    lb_inv: Mat<f64>,
    b_inv: Mat<f64>,
    p: Mat<f64>,
    /// `I - inv(B)`.
    i_minus_binv: Mat<f64>,
    woodbury_inv: Mat<f64>,
    wvwv: Mat<f64>,
    kak: Mat<f64>,
    dl_dkmm: Mat<f64>,
    /// M x D.
    e: Mat<f64>,
    f: Mat<f64>,
    wv: Mat<f64>,
    dl_dpsi1: Vec<f64>,
    dl_dpsi2: Vec<f64>,
    cholesky: CholeskyScratch,
}

/// faer's scratch for the M x M Cholesky factorisations, allocated once per workspace.
struct CholeskyScratch {
    m: usize,
    buf: MemBuffer,
}

impl CholeskyScratch {
    fn new(m: usize) -> Self {
        let buf = MemBuffer::new(cholesky_in_place_scratch::<f64>(
            m,
            Par::Seq,
            Default::default(),
        ));
        Self { m, buf }
    }
}

impl Clone for CholeskyScratch {
    fn clone(&self) -> Self {
        Self::new(self.m)
    }
}

impl std::fmt::Debug for CholeskyScratch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CholeskyScratch")
            .field("m", &self.m)
            .finish()
    }
}

impl Default for VarDtcWorkspace {
    fn default() -> Self {
        Self::sized(0, 0, 0)
    }
}

impl VarDtcWorkspace {
    /// Sizes the buffers for `n` points, `m` inducing points and `d` outputs.
    fn ensure(&mut self, n: usize, m: usize, d: usize) {
        if self.e.nrows() != m || self.e.ncols() != d || self.dl_dpsi1.len() != n * m {
            *self = Self::sized(n, m, d);
        }
    }

    fn sized(n: usize, m: usize, d: usize) -> Self {
        let square = || Mat::zeros(m, m);
        Self {
            kmm: square(),
            lm: square(),
            lm_inv: square(),
            tmp: square(),
            a: square(),
            b: square(),
            lb: square(),
            lb_inv: square(),
            b_inv: square(),
            p: square(),
            i_minus_binv: square(),
            woodbury_inv: square(),
            wvwv: square(),
            kak: square(),
            dl_dkmm: square(),
            e: Mat::zeros(m, d),
            f: Mat::zeros(m, d),
            wv: Mat::zeros(m, d),
            dl_dpsi1: vec![0.0; n * m],
            dl_dpsi2: vec![0.0; m * m],
            cholesky: CholeskyScratch::new(m),
        }
    }
}

/// Lower Cholesky factor of `a` into `l` as GPy's `jitchol(A, maxtries=5)`: plain first; on
/// failure add `mean(diag A) * 1e-6 * 10^k` (k = 0..4) to the diagonal, and give up after that.
fn jitchol(
    l: &mut Mat<f64>,
    a: MatRef<'_, f64>,
    scratch: &mut CholeskyScratch,
    what: &'static str,
) -> Result<()> {
    if cholesky(l, a, 0.0, scratch) {
        return Ok(());
    }
    let n = a.nrows();
    let diag: Vec<f64> = (0..n).map(|i| a[(i, i)]).collect();
    if diag.iter().any(|&d| d <= 0.0 || !d.is_finite()) {
        return Err(Error::NotPositiveDefinite { what });
    }
    let mut jitter = diag.iter().sum::<f64>() / n as f64 * 1e-6;
    for _ in 0..5 {
        if cholesky(l, a, jitter, scratch) {
            tracing::warn!(
                what,
                jitter,
                "added jitter to make the matrix positive definite"
            );
            return Ok(());
        }
        jitter *= 10.0;
    }
    Err(Error::NotPositiveDefinite { what })
}

/// Lower Cholesky of `a + jitter I` into `l` (upper triangle zeroed); false if not positive
/// definite.
fn cholesky(
    l: &mut Mat<f64>,
    a: MatRef<'_, f64>,
    jitter: f64,
    scratch: &mut CholeskyScratch,
) -> bool {
    let n = a.nrows();
    l.copy_from_triangular_lower(a);
    for j in 0..n {
        l.col_as_slice_mut(j)[..j].fill(0.0);
        l[(j, j)] += jitter;
    }
    let ok = cholesky_in_place(
        l.as_mut(),
        Default::default(),
        Par::Seq,
        MemStack::new(&mut scratch.buf),
        Default::default(),
    )
    .is_ok();
    ok && (0..n).all(|i| l[(i, i)].is_finite() && l[(i, i)] > 0.0)
}

/// `dst = a * b`.
fn mul(dst: &mut Mat<f64>, a: MatRef<'_, f64>, b: MatRef<'_, f64>) {
    matmul(dst.as_mut(), Accum::Replace, a, b, 1.0, Par::Seq);
}

/// `dst = a b` where `a` and `b` have the given triangular `structure`s (the other half is
/// not read), written only where `dst_structure` says: products with the Cholesky factors'
/// inverses cost half of a full one, and a symmetric result's upper half is not formed.
fn mul_structured(
    dst: &mut Mat<f64>,
    dst_structure: BlockStructure,
    (a, a_structure): (MatRef<'_, f64>, BlockStructure),
    (b, b_structure): (MatRef<'_, f64>, BlockStructure),
) {
    triangular_matmul(
        dst.as_mut(),
        dst_structure,
        Accum::Replace,
        a,
        a_structure,
        b,
        b_structure,
        1.0,
        Par::Seq,
    );
}

/// The symmetric `dst = l' x l` from its lower half, for a triangular `l` of the given
/// `structure` (GPy's `backsub_both_sides(Lm, x)` with `l = inv(Lm)`); `tmp` holds `x l`.
fn sandwich(
    dst: &mut Mat<f64>,
    tmp: &mut Mat<f64>,
    (l, structure): (MatRef<'_, f64>, BlockStructure),
    x: MatRef<'_, f64>,
) {
    use BlockStructure::{Rectangular, TriangularLower, TriangularUpper};
    let transposed = match structure {
        TriangularLower => TriangularUpper,
        TriangularUpper => TriangularLower,
        other => other,
    };
    mul_structured(tmp, Rectangular, (x, Rectangular), (l, structure));
    mul_structured(
        dst,
        TriangularLower,
        (l.transpose(), transposed),
        (tmp.as_ref(), Rectangular),
    );
    mirror_lower(dst);
}

/// Copies the lower triangle of a symmetric result into its upper one.
fn mirror_lower(x: &mut Mat<f64>) {
    for j in 0..x.ncols() {
        for i in j + 1..x.nrows() {
            x[(j, i)] = x[(i, j)];
        }
    }
}

/// `x *= s`.
fn scale(x: &mut Mat<f64>, s: f64) {
    for j in 0..x.ncols() {
        x.col_as_slice_mut(j).iter_mut().for_each(|v| *v *= s);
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

/// GPy's `VarDTC.inference` for uncertain inputs and homoscedastic noise, in `ws`.
pub fn var_dtc<'w>(inp: &VarDtcInput<'_>, ws: &'w mut VarDtcWorkspace) -> Result<VarDtc<'w>> {
    let m = inp.kmm.nrows();
    let (n, d) = (inp.y.nrows(), inp.y.ncols() as f64);
    let beta = 1.0 / inp.noise_variance.max(NOISE_FLOOR);
    ws.ensure(n, m, inp.y.ncols());

    ws.kmm.copy_from(inp.kmm);
    for i in 0..m {
        ws.kmm[(i, i)] += KMM_JITTER;
    }
    jitchol(&mut ws.lm, ws.kmm.as_ref(), &mut ws.cholesky, "Kmm")?;
    invert_lower_triangular(ws.lm_inv.as_mut(), ws.lm.as_ref(), Par::Seq);
    let lm_inv = ws.lm_inv.as_ref();

    // A = inv(Lm) (beta psi2) inv(Lm)', B = I + A.
    let lm_inv_t = (lm_inv.transpose(), BlockStructure::TriangularUpper);
    sandwich(&mut ws.a, &mut ws.tmp, lm_inv_t, inp.psi2);
    scale(&mut ws.a, beta);
    ws.b.copy_from(&ws.a);
    for i in 0..m {
        ws.b[(i, i)] += 1.0;
    }
    jitchol(&mut ws.lb, ws.b.as_ref(), &mut ws.cholesky, "B")?;

    // E = inv(LB) inv(Lm) psi1' beta Y; wv = inv(Lm') inv(LB') E.
    mul(&mut ws.e, inp.psi1.transpose(), inp.y);
    scale(&mut ws.e, beta);
    solve_lower_triangular_in_place(ws.lm.as_ref(), ws.e.as_mut(), Par::Seq);
    solve_lower_triangular_in_place(ws.lb.as_ref(), ws.e.as_mut(), Par::Seq);
    ws.f.copy_from(&ws.e);
    solve_upper_triangular_in_place(ws.lb.transpose(), ws.f.as_mut(), Par::Seq);
    ws.wv.copy_from(&ws.f);
    solve_upper_triangular_in_place(ws.lm.transpose(), ws.wv.as_mut(), Par::Seq);
    let data_fit = ws.e.squared_norm_l2();

    // inv(B) from inv(LB); P = inv(LB') (D I + E E') inv(LB) = D inv(B) + F F'.
    invert_lower_triangular(ws.lb_inv.as_mut(), ws.lb.as_ref(), Par::Seq);
    mul_structured(
        &mut ws.b_inv,
        BlockStructure::TriangularLower,
        (ws.lb_inv.transpose(), BlockStructure::TriangularUpper),
        (ws.lb_inv.as_ref(), BlockStructure::TriangularLower),
    );
    mirror_lower(&mut ws.b_inv);
    mul(&mut ws.p, ws.f.as_ref(), ws.f.transpose());
    for j in 0..m {
        let b_inv = ws.b_inv.col_as_slice(j);
        for (p, &bi) in ws.p.col_as_slice_mut(j).iter_mut().zip(b_inv) {
            *p += d * bi;
        }
    }

    let a = ws.a.as_ref();
    let tr_a: f64 = (0..m).map(|i| a[(i, i)]).sum();
    let log_diag_lb: f64 = (0..m).map(|i| ws.lb[(i, i)].ln()).sum();
    let nd = n as f64 * d;
    let lik_1 = -0.5 * nd * (LOG_2PI - beta.ln()) - 0.5 * beta * inp.tr_yyt;
    let lik_2 = -0.5 * d * (beta * inp.psi0_sum - tr_a);
    let lik_3 = -d * log_diag_lb;
    let lik_4 = 0.5 * data_fit;
    let log_marginal = lik_1 + lik_2 + lik_3 + lik_4;

    // Winv = inv(Lm') (I - inv(B)) inv(Lm).
    for j in 0..m {
        let b_inv = ws.b_inv.col_as_slice(j);
        for (x, &bi) in ws.i_minus_binv.col_as_slice_mut(j).iter_mut().zip(b_inv) {
            *x = -bi;
        }
        ws.i_minus_binv[(j, j)] += 1.0;
    }
    sandwich(
        &mut ws.woodbury_inv,
        &mut ws.tmp,
        (lm_inv, BlockStructure::TriangularLower),
        ws.i_minus_binv.as_ref(),
    );
    mul(&mut ws.wvwv, ws.wv.as_ref(), ws.wv.transpose());
    // dL_dKmm = inv(Lm')(-P/2 - D B/2 + D I) inv(Lm) = D Winv/2 - wv wv'/2 - D inv(Lm') A inv(Lm)/2.
    sandwich(
        &mut ws.kak,
        &mut ws.tmp,
        (lm_inv, BlockStructure::TriangularLower),
        a,
    );
    // Column by column: faer's matrices are column-major. dL_dpsi2 is stored row-major, and
    // it is symmetric (Winv mirrored, wv wv' formed by the same sums either side), so its
    // row j is column j.
    for j in 0..m {
        let (wi, wvwv, kak) = (
            ws.woodbury_inv.col_as_slice(j),
            ws.wvwv.col_as_slice(j),
            ws.kak.col_as_slice(j),
        );
        let dl_dkmm = ws.dl_dkmm.col_as_slice_mut(j);
        let dl_dpsi2 = &mut ws.dl_dpsi2[j * m..(j + 1) * m];
        for i in 0..m {
            dl_dkmm[i] = 0.5 * d * wi[i] - 0.5 * wvwv[i] - 0.5 * d * kak[i];
            dl_dpsi2[i] = 0.5 * beta * (d * wi[i] - wvwv[i]);
        }
    }

    let p = ws.p.as_ref();
    let sum_ap: f64 = (0..m)
        .map(|j| {
            let (a, p) = (a.col(j), p.col(j));
            (0..m).map(|i| a[i] * p[i]).sum::<f64>()
        })
        .sum();
    let dl_dnoise = -0.5 * nd * beta
        + 0.5 * inp.tr_yyt * beta * beta
        + 0.5 * d * (beta * beta * inp.psi0_sum - beta * tr_a)
        + beta * (0.5 * sum_ap - data_fit);

    // dL_dpsi1 = beta Y wv' (N x M), stored row-major, i.e. its transpose beta wv Y'
    // column-major, which faer writes without a transposed store.
    matmul(
        MatMut::from_column_major_slice_mut(&mut ws.dl_dpsi1, m, n),
        Accum::Replace,
        ws.wv.as_ref(),
        inp.y.transpose(),
        beta,
        Par::Seq,
    );

    if !(log_marginal.is_finite() && dl_dnoise.is_finite()) {
        return Err(Error::NonFiniteBound);
    }
    Ok(VarDtc {
        log_marginal,
        dl_dpsi0: -0.5 * d * beta,
        dl_dpsi1: &ws.dl_dpsi1,
        dl_dpsi2: &ws.dl_dpsi2,
        dl_dkmm: ws.dl_dkmm.as_ref(),
        dl_dnoise,
        woodbury_vector: ws.wv.as_ref(),
        woodbury_inv: ws.woodbury_inv.as_ref(),
    })
}
