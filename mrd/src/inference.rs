//! GPy's `infer_newX` (`InferenceX`): a new observation's q(x*) = N(mu, diag S) optimised
//! against a view's frozen posterior with L-BFGS-B, from the nearest training row or a warm
//! start (spec 4.3).
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::logexp;
use crate::matrix::{check_finite, check_len, Matrix};
use crate::optimize::{minimize_with, Curvature, LbfgsbOptions, Objective};
use crate::posterior::Posterior;
use crate::psi::{
    chain_rule, psi1_row, psi2_packed, FlushSubnormals, Psi2GradScratch, Psi2Scratch, Psi2Weights,
    PsiPrep,
};

/// InferenceX floors the noise variance at 1e-6 (VarDTC uses 1e-8).
const INFER_NOISE_FLOOR: f64 = 1e-6;

/// GPy's `InferenceX` for one view: the objective of a new point's q(x*) = N(mu, diag S)
/// with the kernel, Z, noise and posterior frozen (spec 4.3).
#[derive(Clone, Debug)]
pub struct NewPointInference {
    prep: PsiPrep,
    woodbury_vector: Matrix,
    /// dL_dpsi2 = `0.5 beta (D Winv - wv wv')` as the psi2 chain rule reads it: it is
    /// frozen, so it is formed once.
    weights: Psi2Weights,
    /// `-0.5 beta D`.
    dl_dpsi0: f64,
    beta: f64,
    variance: f64,
}

/// A new point's inferred q(x*) and GPy's objective there (maximised, not a bound).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct InferredX {
    pub mean: Vec<f64>,
    pub variance: Vec<f64>,
    pub objective: f64,
    pub evaluations: usize,
    pub converged: bool,
}

impl NewPointInference {
    pub fn new(post: &Posterior) -> Self {
        let m = post.z.rows();
        let d = post.output_dim() as f64;
        let beta = 1.0 / post.noise_variance.max(INFER_NOISE_FLOOR);
        let wv = &post.woodbury_vector;
        let mut dl_dpsi2 = vec![0.0; m * m];
        for a in 0..m {
            for b in 0..m {
                let wvwv: f64 = wv.row(a).iter().zip(wv.row(b)).map(|(x, y)| x * y).sum();
                dl_dpsi2[a * m + b] = 0.5 * beta * (d * post.woodbury_inv.get(a, b) - wvwv);
            }
        }
        let prep = PsiPrep::new(&post.kernel, &post.z);
        Self {
            weights: Psi2Weights::new(&prep, &dl_dpsi2),
            prep,
            woodbury_vector: wv.clone(),
            dl_dpsi0: -0.5 * beta * d,
            beta,
            variance: post.kernel.variance,
        }
    }

    fn point<'a>(&'a self, y: &[f64]) -> Result<PointObjective<'a>> {
        check_len("new observation", y.len(), self.woodbury_vector.cols())?;
        check_finite("new observation", y)?;
        let (m, q) = (self.prep.num_inducing(), self.prep.input_dim());
        let dl_dpsi1 = (0..m)
            .map(|a| {
                self.beta
                    * self
                        .woodbury_vector
                        .row(a)
                        .iter()
                        .zip(y)
                        .map(|(w, v)| w * v)
                        .sum::<f64>()
            })
            .collect();
        Ok(PointObjective {
            inf: self,
            dl_dpsi1,
            scratch: Psi2Scratch::new(1, m, q),
            grad_scratch: Psi2GradScratch::new(m, q),
            block: vec![0.0; self.prep.num_pairs()],
            psi1: vec![0.0; m],
            theta: vec![0.0; 2 * q],
        })
    }

    /// GPy's InferenceX objective at q(x*) = N(mu, diag s) for observation `y`.
    pub fn objective(&self, y: &[f64], mu: &[f64], s: &[f64]) -> Result<f64> {
        let q = self.prep.input_dim();
        check_len("latent mean", mu.len(), q)?;
        check_len("latent variance", s.len(), q)?;
        let mut point = self.point(y)?;
        let (mut dmu, mut ds) = (vec![0.0; q], vec![0.0; q]);
        Ok(point.value_and_grad(mu, s, &mut dmu, &mut ds))
    }

    /// Optimises q(x*) from (`mu0`, `s0`) with L-BFGS-B, as `InferenceX.optimize()`.
    pub fn infer(
        &self,
        y: &[f64],
        mu0: &[f64],
        s0: &[f64],
        opts: &LbfgsbOptions,
    ) -> Result<InferredX> {
        self.infer_with(y, (mu0, s0), opts, &mut Curvature::new(opts.memory))
    }

    /// [`Self::infer`] starting from, and leaving in, `curvature` the optimiser's correction
    /// pairs (see [`minimize_with`]).
    pub fn infer_with(
        &self,
        y: &[f64],
        (mu0, s0): (&[f64], &[f64]),
        opts: &LbfgsbOptions,
        curvature: &mut Curvature,
    ) -> Result<InferredX> {
        let q = self.prep.input_dim();
        check_len("initial latent mean", mu0.len(), q)?;
        check_len("initial latent variance", s0.len(), q)?;
        let mut point = self.point(y)?;
        let x0: Vec<f64> = mu0
            .iter()
            .copied()
            .chain(s0.iter().map(|&v| logexp::inverse(v)))
            .collect();
        let min = minimize_with(&mut point, &x0, opts, curvature, &mut |_| {})?;
        let mean = min.x[..q].to_vec();
        let variance: Vec<f64> = min.x[q..].iter().map(|&v| logexp::forward(v)).collect();
        Ok(InferredX {
            mean,
            variance,
            objective: -min.f,
            evaluations: min.evaluations,
            converged: min.converged,
        })
    }
}

/// The objective for one observation, with its buffers.
struct PointObjective<'a> {
    inf: &'a NewPointInference,
    dl_dpsi1: Vec<f64>,
    scratch: Psi2Scratch,
    grad_scratch: Psi2GradScratch,
    /// psi2n, packed.
    block: Vec<f64>,
    psi1: Vec<f64>,
    theta: Vec<f64>,
}

impl PointObjective<'_> {
    /// The objective (to maximise); its gradient w.r.t. mu and S is added into `dmu`, `ds`.
    fn value_and_grad(&mut self, mu: &[f64], s: &[f64], dmu: &mut [f64], ds: &mut [f64]) -> f64 {
        let inf = self.inf;
        let _flush = FlushSubnormals::new();
        psi1_row(&inf.prep, mu, s, &mut self.psi1);
        psi2_packed(&inf.prep, mu, s, &mut self.scratch, &mut self.block, None);
        // The psi2 term, sum dL_dpsi2 .* psi2n, comes with the chain rule.
        let psi2_term = chain_rule(
            &inf.prep,
            (mu, s),
            (&self.psi1, &self.dl_dpsi1),
            &self.block,
            &inf.weights,
            &mut self.grad_scratch,
            (&mut *dmu, &mut *ds),
            None,
        );
        let mut value = inf.dl_dpsi0 * inf.variance + psi2_term;
        value += self
            .dl_dpsi1
            .iter()
            .zip(&self.psi1)
            .map(|(a, b)| a * b)
            .sum::<f64>();
        for (((g_mu, g_s), &mv), &sv) in dmu.iter_mut().zip(ds.iter_mut()).zip(mu).zip(s) {
            value -= 0.5 * mv * mv + 0.5 * (sv - sv.ln()) - 0.5;
            *g_mu -= mv;
            *g_s -= 0.5 * (1.0 - 1.0 / sv);
        }
        value
    }
}

/// Optimiser space: `[mu (Q), logexp^-1(S) (Q)]`, minimising the negative objective.
impl Objective for PointObjective<'_> {
    fn dim(&self) -> usize {
        2 * self.inf.prep.input_dim()
    }

    fn evaluate(&mut self, x: &[f64], grad: &mut [f64]) -> Result<f64> {
        let q = self.inf.prep.input_dim();
        check_finite("optimizer array", x)?;
        let mut theta = std::mem::take(&mut self.theta);
        theta[..q].copy_from_slice(&x[..q]);
        for (t, &v) in theta[q..].iter_mut().zip(&x[q..]) {
            *t = logexp::forward(v);
        }
        grad.fill(0.0);
        let (g_mu, g_s) = grad.split_at_mut(q);
        let value = self.value_and_grad(&theta[..q], &theta[q..], g_mu, g_s);
        for g in g_mu.iter_mut() {
            *g = -*g;
        }
        for (g, &t) in g_s.iter_mut().zip(&theta[q..]) {
            *g = -*g * logexp::grad_factor(t);
        }
        self.theta = theta;
        if value.is_finite() {
            Ok(-value)
        } else {
            Err(Error::NonFiniteBound)
        }
    }
}
