//! psi2's row form, taken where the points' variances are small against the lengthscales:
//! `psi2n[a, b] = F[a] F[b] exp(x_ab)` from per-row factors `F` and a small cross term
//! `x_ab`, whose `exp` is a short polynomial where its bound allows ([`RowExp`]). Portable
//! kernels, four points at a time; [`super::avx512::row_points`] takes eight.
use super::prep::{Psi2Scratch, PsiPrep};
use crate::exp::{exp_in_place, exp_lanes, EXP_COEFFS};

/// `exp(x) = sum_k x^k / k!` to degree 8, highest first (the tail of [`EXP_COEFFS`]): for
/// `|x| <= CROSS_SHORT` the remainder is below 4e-17 relative, so no range reduction is
/// needed.
pub(super) const CROSS_COEFFS: &[f64] = EXP_COEFFS.split_at(3).1;
/// `exp(x / 2) = sum_k x^k / (2^k k!)` to degree 14, highest first: for `|x| <= 1` the
/// remainder is below 4e-17 relative, and the square is `exp(x)` within about 2 ulp, as
/// [`exp_lanes`], in 15 operations instead of 19.
pub(super) const HALF_COEFFS: [f64; 15] = {
    let mut c = [0.0; 15];
    let (mut k, mut term) = (0, 1.0);
    while k < 15 {
        c[14 - k] = term;
        k += 1;
        term /= 2.0 * k as f64;
    }
    c
};

/// How the row form evaluates `exp(x)` of its cross term, by the bound on `|x|` (the
/// kernels take it as a `u8` const parameter).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum RowExp {
    /// [`CROSS_COEFFS`]' polynomial.
    Short,
    /// The square of [`HALF_COEFFS`]' polynomial.
    HalfSquared,
    /// Range-reduced ([`exp_lanes`]).
    Reduced,
}

/// `exp` of a row form's lanes as `EXP` ([`RowExp`] as `u8`) says.
#[inline(always)]
pub(super) fn row_exp<const EXP: u8, const NP: usize, const L: usize>(
    x: &[[f64; L]; NP],
) -> [[f64; L]; NP] {
    let horner = |coeffs: &[f64]| {
        let mut h = [[coeffs[0]; L]; NP];
        for c in &coeffs[1..] {
            for (hj, xj) in h.iter_mut().zip(x) {
                for l in 0..L {
                    hj[l] = hj[l].mul_add(xj[l], *c);
                }
            }
        }
        h
    };
    if EXP == RowExp::Reduced as u8 {
        let mut e = *x;
        e.iter_mut().for_each(exp_lanes);
        e
    } else if EXP == RowExp::HalfSquared as u8 {
        let mut h = horner(&HALF_COEFFS);
        h.iter_mut().flatten().for_each(|v| *v *= *v);
        h
    } else {
        horner(CROSS_COEFFS)
    }
}

simd_dispatch! {
    /// One point's row factors `F[a] = exp(half_log_c - sum_q [d_q (mu_q - z_aq)^2 +
    /// c_q z_aq^2] / 2)` into `out` (M), from its mean, variance and cross coefficients `c`
    /// ([`cross_terms`](super::psi2::cross_terms)); `half_log_c` is half the log of the
    /// constant factor.
    pub fn row_factors => row_factors_impl(
        prep: &PsiPrep, point: (&[f64], &[f64], &[f64]), half_log_c: f64, out: &mut [f64],
    )
}

#[inline(always)]
fn row_factors_impl(
    prep: &PsiPrep,
    (mu, s, cross): (&[f64], &[f64], &[f64]),
    half_log_c: f64,
    out: &mut [f64],
) {
    out.fill(half_log_c);
    for d in 0..prep.q {
        let dd = prep.precision(s, d);
        let (half_d, half_c) = (0.5 * dd, 0.5 * cross[d]);
        for (o, &zv) in out.iter_mut().zip(prep.z_col(d)) {
            let u = mu[d] - zv;
            *o -= half_d * u * u + half_c * zv * zv;
        }
    }
    exp_in_place(out);
}

simd_dispatch! {
    /// The row form of [`psi2_packed`](super::psi2_packed) for the points from `first`, four
    /// at a time.
    pub fn psi2_rows_from => psi2_rows_impl(
        prep: &PsiPrep, scratch: &mut Psi2Scratch, first: usize, exp: RowExp,
        out: &mut [f64], sum: Option<&mut [f64]>,
    )
}

#[inline(always)]
pub(super) fn psi2_rows_impl(
    prep: &PsiPrep,
    scratch: &mut Psi2Scratch,
    first: usize,
    exp: RowExp,
    out: &mut [f64],
    sum: Option<&mut [f64]>,
) {
    const SHORT: u8 = RowExp::Short as u8;
    const HALF_SQUARED: u8 = RowExp::HalfSquared as u8;
    const REDUCED: u8 = RowExp::Reduced as u8;
    match exp {
        RowExp::Short => psi2_row_groups::<SHORT>(prep, scratch, first, out, sum),
        RowExp::HalfSquared => psi2_row_groups::<HALF_SQUARED>(prep, scratch, first, out, sum),
        RowExp::Reduced => psi2_row_groups::<REDUCED>(prep, scratch, first, out, sum),
    }
}

#[inline(always)]
fn psi2_row_groups<const EXP: u8>(
    prep: &PsiPrep,
    scratch: &mut Psi2Scratch,
    first: usize,
    out: &mut [f64],
    mut sum: Option<&mut [f64]>,
) {
    let k = out.len() / prep.num_pairs();
    let mut start = first;
    while start + 4 <= k {
        psi2_row_points::<4, EXP>(prep, scratch, start, out, sum.as_deref_mut());
        start += 4;
    }
    while start < k {
        psi2_row_points::<1, EXP>(prep, scratch, start, out, sum.as_deref_mut());
        start += 1;
    }
}

/// The row form for the `NP` points from `start`: row `a` of every point, eight entries
/// `b..b + 8` at a time (the last block of a row reads into the zero padding and stores
/// only the row's entries), each added into `sum` in point order. Per lane:
/// `x = sum_q (c_q z_aq) z_bq` from `q = 0` up, `exp(x)` by [`row_exp`], then
/// `(F[a] F[b]) exp(x)`: [`row_points`](super::avx512::row_points)
/// performs the same operations.
#[inline(always)]
fn psi2_row_points<const NP: usize, const EXP: u8>(
    prep: &PsiPrep,
    scratch: &mut Psi2Scratch,
    start: usize,
    out: &mut [f64],
    mut sum: Option<&mut [f64]>,
) {
    const L: usize = 8;
    let (m, q, mp, p_len) = (prep.m, prep.q, prep.mp, prep.num_pairs());
    let Psi2Scratch {
        cross,
        factor,
        row_coeffs,
        ..
    } = scratch;
    let factor: [&[f64]; NP] = std::array::from_fn(|j| &factor[(start + j) * mp..][..mp]);
    let mut row_start = 0;
    for a in 0..m {
        for j in 0..NP {
            for d in 0..q {
                row_coeffs[j * q + d] = cross[(start + j) * q + d] * prep.z[a * q + d];
            }
        }
        for b0 in (a..m).step_by(L) {
            let mut x = [[0.0; L]; NP];
            let zt = &prep.zt_pad()[b0..b0 + L];
            for (j, xj) in x.iter_mut().enumerate() {
                for l in 0..L {
                    xj[l] = row_coeffs[j * q] * zt[l];
                }
            }
            for d in 1..q {
                let zt = &prep.zt_pad()[d * mp + b0..][..L];
                for (j, xj) in x.iter_mut().enumerate() {
                    let c = row_coeffs[j * q + d];
                    for l in 0..L {
                        xj[l] = c.mul_add(zt[l], xj[l]);
                    }
                }
            }
            let mut p = row_exp::<EXP, NP, L>(&x);
            let (off, len) = (row_start + b0 - a, (m - b0).min(L));
            for (j, pj) in p.iter_mut().enumerate() {
                let (fa, fb) = (factor[j][a], &factor[j][b0..b0 + L]);
                for l in 0..L {
                    pj[l] *= fa * fb[l];
                }
                out[(start + j) * p_len + off..][..len].copy_from_slice(&pj[..len]);
            }
            if let Some(sum) = sum.as_deref_mut() {
                for (l, acc) in sum[off..off + len].iter_mut().enumerate() {
                    for pj in &p {
                        *acc += pj[l];
                    }
                }
            }
        }
        row_start += m - a;
    }
}
