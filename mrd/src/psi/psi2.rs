//! psi2's forward pass: which of the two forms of the exponent a set of points takes (the
//! row form of [`super::rows`] or the flat tiles of [`super::flat`]), each point's
//! coefficients for it.
use super::flat::psi2_tiles;
use super::prep::{Psi2Scratch, PsiPrep};
use super::rows::{psi2_rows, row_factors, RowExp};

/// Largest bound on the row form's cross term `|x|` for which `exp(x)` is
/// [`CROSS_COEFFS`](super::rows::CROSS_COEFFS)' polynomial.
pub(super) const CROSS_SHORT: f64 = 0.0625;
/// Largest bound on `|x|` for which `exp(x)` is the square of
/// [`HALF_COEFFS`](super::rows::HALF_COEFFS)' polynomial; above it, the range-reduced
/// [`exp_lanes`](crate::exp::exp_lanes).
pub(super) const CROSS_SQUARED: f64 = 1.0;
/// Largest bound on `|x|` for which the row form is used at all: below it, a row factor that
/// underflows belongs to entries under `exp(-708 + 64)`, negligible in every sum.
const CROSS_LIMIT: f64 = 64.0;

/// How [`psi2_packed`] forms a set of points' blocks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Psi2Form {
    /// Row form, with `exp(x)` as given.
    Rows(RowExp),
    /// Flat tiles of pairs, the whole exponent through `exp`.
    Flat,
}

/// Each point's cross coefficients `c_q = S_q d_q / l_q^2` (`s`: k x Q) into `cross`, and
/// the form their bound `max_n sum_q c_nq max_a z_aq^2` on `|x|` allows.
pub(super) fn cross_terms(prep: &PsiPrep, s: &[f64], cross: &mut [f64]) -> Psi2Form {
    let q = prep.q;
    let mut bound: f64 = 0.0;
    for (s_i, c_i) in s.chunks_exact(q).zip(cross.chunks_exact_mut(q)) {
        for (d, c) in c_i.iter_mut().enumerate() {
            *c = s_i[d] * prep.precision(s_i, d) * prep.inv_l2[d];
        }
        bound = bound.max(c_i.iter().zip(&prep.z_sq_max).map(|(c, z)| c * z).sum());
    }
    if bound <= CROSS_SHORT {
        Psi2Form::Rows(RowExp::Short)
    } else if bound <= CROSS_SQUARED {
        Psi2Form::Rows(RowExp::HalfSquared)
    } else if bound <= CROSS_LIMIT {
        Psi2Form::Rows(RowExp::Reduced)
    } else {
        Psi2Form::Flat
    }
}

/// The packed psi2n blocks of `k` points (`mu`, `s`: k x Q row-major) into `out` (k x P
/// row-major), each also added into `sum` if given (training sums them).
///
/// With `d_q = 1 / (2 S_q + l_q^2)` and `c_q = S_q d_q / l_q^2 = (1 / l_q^2 - d_q) / 2 >= 0`,
/// the exponent of entry `(a, b)` is `log sf^4 - sum_q log(1 + 2 S_q / l_q^2) / 2
/// - sum_q [d_q ((mu_q - z_aq)^2 + (mu_q - z_bq)^2) + c_q (z_aq - z_bq)^2] / 2`, so
/// `psi2n[a, b] = F[a] F[b] exp(x_ab)` with `x_ab = sum_q c_q z_aq z_bq` and per-row
/// factors `F`. `|x_ab| <= sum_q c_q max_a z_aq^2`; where that bound is at most
/// [`CROSS_LIMIT`] for every point, an entry costs Q FMAs and `exp(x)`, row by row
/// ([`psi2_rows`]), and where it is at most [`CROSS_SHORT`] (small variances against the
/// lengthscales, as late in training) or [`CROSS_SQUARED`] that `exp` is a polynomial
/// without range reduction ([`RowExp`]). Otherwise the
/// exponent is `kz[p] + shift_n + sum_q zs_q[p] (beta_q + alpha_q zs_q[p])` (`shift_n`
/// absorbing `-sum_q d_q mu_q^2`), tiled flat over pairs with a full `exp`.
pub fn psi2_packed(
    prep: &PsiPrep,
    mu: &[f64],
    s: &[f64],
    scratch: &mut Psi2Scratch,
    out: &mut [f64],
    sum: Option<&mut [f64]>,
) {
    let q = prep.q;
    let log_sf4 = 2.0 * prep.variance.ln();
    let points = mu.chunks_exact(q).zip(s.chunks_exact(q));
    let form = cross_terms(prep, s, &mut scratch.cross);
    if let Psi2Form::Rows(exp) = form {
        for (i, (mu_i, s_i)) in points.enumerate() {
            let half_log_c = 0.5 * log_sf4
                - 0.25
                    * (0..q)
                        .map(|d| (2.0 * s_i[d] * prep.inv_l2[d]).ln_1p())
                        .sum::<f64>();
            let factor = &mut scratch.factor[i * prep.mp..(i + 1) * prep.mp];
            let cross = &scratch.cross[i * q..(i + 1) * q];
            row_factors(prep, (mu_i, s_i, cross), half_log_c, &mut factor[..prep.m]);
        }
        return psi2_rows(prep, scratch, exp, out, sum);
    }
    let Psi2Scratch {
        alpha, beta, shift, ..
    } = scratch;
    for (i, (mu_i, s_i)) in points.enumerate() {
        shift[i] = log_sf4;
        for d in 0..q {
            let dd = prep.precision(s_i, d);
            alpha[i * q + d] = -0.25 * dd;
            beta[i * q + d] = dd * mu_i[d];
            shift[i] -= 0.5 * (2.0 * s_i[d] * prep.inv_l2[d]).ln_1p() + dd * mu_i[d] * mu_i[d];
        }
    }
    psi2_tiles(prep, scratch, out, sum);
}
