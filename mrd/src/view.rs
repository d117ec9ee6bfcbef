//! One view's share of the MRD bound and its gradient (GPy's sub-model `parameters_changed`
//! without the KL): psi statistics of q(X), VarDTC, and the chain rule back to q(X), Z and
//! the view's kernel and noise; and the buffers kept between its evaluations.
use faer::MatRef;

use crate::error::Result;
use crate::kern::RbfGradient;
use crate::matrix::Matrix;
use crate::params::{MrdParams, ViewParams};
use crate::posterior::Posterior;
use crate::psi::{
    psi_gradients, psi_statistics, FlushSubnormals, PsiPartials, PsiPrep, PsiWorkspace,
};
use crate::vardtc::{var_dtc, VarDtcInput, VarDtcWorkspace};

/// One view's buffers, kept between evaluations so that an evaluation allocates little.
#[derive(Clone, Debug, Default)]
pub(crate) struct ViewWorkspace {
    psi: PsiWorkspace,
    vardtc: VarDtcWorkspace,
    /// psi1 (N x M row-major).
    psi1: Vec<f64>,
}

/// One view's share of the bound and gradient.
#[derive(Clone, Debug)]
pub(crate) struct ViewOutcome {
    pub(crate) bound: f64,
    pub(crate) dmu: Vec<f64>,
    pub(crate) ds: Vec<f64>,
    pub(crate) dz: Vec<f64>,
    pub(crate) kernel: RbfGradient,
    pub(crate) dnoise: f64,
    pub(crate) posterior: Posterior,
}

/// psi statistics, VarDTC and the chain rule for one view (GPy's sub-model
/// `parameters_changed` without the KL share).
pub(crate) fn view_outcome(
    prm: &MrdParams,
    view: &ViewParams,
    ws: &mut ViewWorkspace,
) -> Result<ViewOutcome> {
    // psi2's tiny entries reach VarDTC's products too (the chunks flush on their own threads).
    let _flush = FlushSubnormals::new();
    let (n, q, m) = (prm.num_data(), prm.input_dim(), prm.num_inducing());
    let kern = &view.kernel;
    let prep = PsiPrep::new(kern, &prm.z);
    let ViewWorkspace {
        psi: psi_ws,
        vardtc: vardtc_ws,
        psi1,
    } = ws;
    psi1.resize(n * m, 0.0);
    let psi2 = psi_statistics(&prep, &prm.mu, &prm.s, psi_ws, psi1);
    let kmm = kern.k_sym(&prm.z);
    let y = view.y.as_faer();
    let tr_yyt = view.y.data().iter().map(|v| v * v).sum();
    let vd = var_dtc(
        &VarDtcInput {
            kmm: kmm.as_ref(),
            psi0_sum: n as f64 * kern.variance,
            psi1: MatRef::from_row_major_slice(psi1, n, m),
            psi2: MatRef::from_row_major_slice(&psi2, m, m),
            y,
            tr_yyt,
            noise_variance: view.noise_variance,
        },
        vardtc_ws,
    )?;
    let mut dmu = vec![0.0; n * q];
    let mut ds = vec![0.0; n * q];
    let partials = PsiPartials {
        psi1,
        dl_dpsi1: vd.dl_dpsi1,
        dl_dpsi2: vd.dl_dpsi2,
    };
    let mut shared = psi_gradients(
        &prep,
        (&prm.mu, &prm.s),
        &partials,
        psi_ws,
        &mut dmu,
        &mut ds,
    );
    shared.kern.variance += n as f64 * vd.dl_dpsi0;
    kern.accumulate_kzz_gradients(
        vd.dl_dkmm,
        kmm.as_ref(),
        &prm.z,
        &mut shared.kern,
        &mut shared.z,
    );
    Ok(ViewOutcome {
        bound: vd.log_marginal,
        dmu,
        ds,
        dz: shared.z,
        kernel: shared.kern,
        dnoise: vd.dl_dnoise,
        posterior: Posterior {
            kernel: kern.clone(),
            noise_variance: view.noise_variance,
            z: prm.z.clone(),
            woodbury_vector: Matrix::from_faer(vd.woodbury_vector),
            woodbury_inv: Matrix::from_faer(vd.woodbury_inv),
        },
    })
}
