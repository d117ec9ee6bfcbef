//! psi1: one point's row `psi1[n, m] = E_q(x_n)[k(x_n, z_m)]`, formed in log space and
//! exponentiated, as GPy does.
use super::prep::PsiPrep;
use crate::exp::exp_in_place;
use crate::lanes::Simd;

simd_dispatch! {
    /// One point's psi1 row: `out[m] = psi1[n, m]`.
    pub fn psi1_row => psi1_row_impl(
        prep: &'a PsiPrep, mu: &'a [f64], s: &'a [f64], out: &'a mut [f64],
    )
}

#[inline(always)]
fn psi1_row_impl<S: Simd>(simd: S, prep: &PsiPrep, mu: &[f64], s: &[f64], out: &mut [f64]) {
    let log_det: f64 = (0..prep.q).map(|d| (s[d] * prep.inv_l2[d]).ln_1p()).sum();
    out.fill(prep.variance.ln() - 0.5 * log_det);
    for d in 0..prep.q {
        let half_inv_den = 0.5 / (s[d] + prep.l2[d]);
        for (o, &zv) in out.iter_mut().zip(prep.z_col(d)) {
            let diff = mu[d] - zv;
            *o -= diff * diff * half_inv_den;
        }
    }
    exp_in_place(simd, out);
}
