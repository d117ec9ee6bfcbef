//! Prediction from a view's posterior, GPy's `infer_newX`, and the two cross-view predictors
//! (spec 4, 10).
//!
//! - [`Posterior::predict`] / [`Posterior::predict_uncertain`]: GPy's `_raw_predict` plus the
//!   Gaussian likelihood's noise, `full_cov=False` (certain inputs give one variance column
//!   shared by all outputs, uncertain inputs one per output).
//! - [`NewPointInference`]: GPy's `InferenceX` objective for a new point's q(x*) against a
//!   frozen posterior, optimised with L-BFGS-B from the nearest training row or a warm start.
//! - [`CrossView`]: `nn` (nearest training row in the source view, predict the target at its
//!   latent mean: the HSI2020 robot code) and `paper` (infer x* from the source view, take the
//!   target's private dims from the training latent nearest in the shared dims: the paper).
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::kern::Rbf;
use crate::matrix::Matrix;
use crate::model::{logexp, Mrd};
use crate::optimize::{minimize_with, Curvature, LbfgsbOptions, Objective};
use crate::psi::{
    chain_rule, pairs, psi1_row, psi2_packed, FlushSubnormals, Psi2GradScratch, Psi2Scratch,
    Psi2Weights, PsiPrep,
};

/// Predictive variances are clipped below at this (GPy `_raw_predict`).
const VAR_FLOOR: f64 = 1e-15;
/// InferenceX floors the noise variance at 1e-6 (VarDTC uses 1e-8).
const INFER_NOISE_FLOOR: f64 = 1e-6;

/// What prediction from one view needs: kernel, noise, Z and the Woodbury terms.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Posterior {
    pub kernel: Rbf,
    pub noise_variance: f64,
    /// Inducing inputs (M x Q).
    pub z: Matrix,
    /// `inv(Kmm + beta psi2) psi1' beta Y` (M x D).
    pub woodbury_vector: Matrix,
    /// `inv(Kmm) - inv(Kmm + beta psi2)` (M x M).
    pub woodbury_inv: Matrix,
}

/// Predictive mean (N* x D) and variance (N* x 1 for certain inputs, N* x D for uncertain).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Prediction {
    pub mean: Matrix,
    pub variance: Matrix,
}

fn check_len(what: &str, got: usize, expected: usize) -> Result<()> {
    if got == expected {
        Ok(())
    } else {
        Err(Error::Shape {
            what: what.into(),
            expected_rows: 1,
            expected_cols: expected,
            rows: 1,
            cols: got,
        })
    }
}

fn check_finite(what: &str, x: &[f64]) -> Result<()> {
    match x.iter().position(|v| !v.is_finite()) {
        Some(col) => Err(Error::NonFinite {
            what: what.into(),
            row: 0,
            col,
        }),
        None => Ok(()),
    }
}

/// Index of the row of `rows` nearest to `y` in squared Euclidean distance (first on ties,
/// like numpy's argmin); `dims` restricts the comparison to some columns.
fn nearest_row(rows: &Matrix, y: &[f64], dims: Option<&[usize]>) -> usize {
    let dist = |r: &[f64]| -> f64 {
        match dims {
            Some(ds) => ds.iter().map(|&d| (r[d] - y[d]) * (r[d] - y[d])).sum(),
            None => r.iter().zip(y).map(|(a, b)| (a - b) * (a - b)).sum(),
        }
    };
    let mut best = (0, f64::INFINITY);
    for i in 0..rows.rows() {
        let dv = dist(rows.row(i));
        if dv < best.1 {
            best = (i, dv);
        }
    }
    best.0
}

impl Posterior {
    pub fn output_dim(&self) -> usize {
        self.woodbury_vector.cols()
    }

    pub fn input_dim(&self) -> usize {
        self.z.cols()
    }

    fn check_point(&self, x: &[f64]) -> Result<()> {
        check_len("latent point", x.len(), self.input_dim())?;
        check_finite("latent point", x)
    }

    /// `kx[m] = k(z_m, x)`.
    fn kx(&self, inv_l2: &[f64], x: &[f64], kx: &mut [f64]) {
        for (m, k) in kx.iter_mut().enumerate() {
            *k = self.kernel.k_point(inv_l2, self.z.row(m), x);
        }
    }

    /// Predictive mean at one certain latent point into `out` (length D): `k(x, Z) wv`.
    pub fn predict_mean_into(&self, x: &[f64], out: &mut [f64]) -> Result<()> {
        self.check_point(x)?;
        check_len("prediction output", out.len(), self.output_dim())?;
        let mut kx = vec![0.0; self.z.rows()];
        self.kx(&self.kernel.inv_l2(), x, &mut kx);
        self.mean_from(&kx, out);
        Ok(())
    }

    fn mean_from(&self, weights: &[f64], out: &mut [f64]) {
        out.fill(0.0);
        for (m, &w) in weights.iter().enumerate() {
            for (o, &v) in out.iter_mut().zip(self.woodbury_vector.row(m)) {
                *o += w * v;
            }
        }
    }

    /// Means at a sequence of certain latent points (decoding a latent trajectory).
    pub fn decode(&self, latents: &Matrix) -> Result<Matrix> {
        let mut out = Matrix::zeros(latents.rows(), self.output_dim());
        for i in 0..latents.rows() {
            self.predict_mean_into(latents.row(i), out.row_mut(i))?;
        }
        Ok(out)
    }

    /// Prediction at certain inputs (GPy `predict(Xnew)`), variance one column shared by all
    /// outputs; `include_noise` adds the Gaussian noise as `GP.predict` does.
    pub fn predict(&self, x: &Matrix, include_noise: bool) -> Result<Prediction> {
        let m = self.z.rows();
        let inv_l2 = self.kernel.inv_l2();
        let mut mean = Matrix::zeros(x.rows(), self.output_dim());
        let mut variance = Matrix::zeros(x.rows(), 1);
        let mut kx = vec![0.0; m];
        for i in 0..x.rows() {
            self.check_point(x.row(i))?;
            self.kx(&inv_l2, x.row(i), &mut kx);
            self.mean_from(&kx, mean.row_mut(i));
            let quad: f64 = (0..m)
                .map(|a| {
                    kx[a]
                        * self
                            .woodbury_inv
                            .row(a)
                            .iter()
                            .zip(&kx)
                            .map(|(w, k)| w * k)
                            .sum::<f64>()
                })
                .sum();
            let var = (self.kernel.variance - quad).max(VAR_FLOOR);
            variance.row_mut(i)[0] = var
                + if include_noise {
                    self.noise_variance
                } else {
                    0.0
                };
        }
        Ok(Prediction { mean, variance })
    }

    /// Prediction at uncertain inputs q(x*) = N(mu, diag S) (GPy `predict(NormalPosterior)`),
    /// variance per output.
    pub fn predict_uncertain(
        &self,
        mu: &Matrix,
        s: &Matrix,
        include_noise: bool,
    ) -> Result<Prediction> {
        s.check_shape("uncertain input variance", mu.rows(), mu.cols())?;
        let (m, d) = (self.z.rows(), self.output_dim());
        let prep = PsiPrep::new(&self.kernel, &self.z);
        let mut scratch = Psi2Scratch::new(1, m, self.input_dim());
        let mut block = vec![0.0; prep.num_pairs()];
        let mut psi1 = vec![0.0; m];
        let mut psi2_wv = vec![0.0; d];
        let mut mean = Matrix::zeros(mu.rows(), d);
        let mut variance = Matrix::zeros(mu.rows(), d);
        let _flush = FlushSubnormals::new();
        for i in 0..mu.rows() {
            let (mu_i, s_i) = (mu.row(i), s.row(i));
            self.check_point(mu_i)?;
            if s_i.iter().any(|&v| !(v > 0.0 && v.is_finite())) {
                return Err(Error::NotPositive {
                    what: "uncertain input variance".into(),
                    value: f64::NAN,
                });
            }
            psi1_row(&prep, mu_i, s_i, &mut psi1);
            psi2_packed(&prep, mu_i, s_i, &mut scratch, &mut block, None);
            self.mean_from(&psi1, mean.row_mut(i));
            // sum_{m,m'} psi2n[m,m'] wv[m,d] wv[m',d] and sum psi2n .* Winv, each off-diagonal
            // pair standing for both of its entries.
            psi2_wv.fill(0.0);
            let mut tr = 0.0;
            for ((a, b), &p) in pairs(m).zip(&block) {
                let winv = &self.woodbury_inv;
                let (w, wi) = if a == b {
                    (p, winv.get(a, a))
                } else {
                    (2.0 * p, winv.get(a, b) + winv.get(b, a))
                };
                tr += p * wi;
                for ((acc, &x), &y) in psi2_wv
                    .iter_mut()
                    .zip(self.woodbury_vector.row(a))
                    .zip(self.woodbury_vector.row(b))
                {
                    *acc += w * x * y;
                }
            }
            let noise = if include_noise {
                self.noise_variance
            } else {
                0.0
            };
            let mean_i = mean.row(i).to_vec();
            for ((v, &q2), &mn) in variance.row_mut(i).iter_mut().zip(&psi2_wv).zip(&mean_i) {
                *v = (q2 - mn * mn + self.kernel.variance - tr).max(VAR_FLOOR) + noise;
            }
        }
        Ok(Prediction { mean, variance })
    }
}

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

/// The warm start of a stream of [`CrossView::paper_streaming`] calls: the previous
/// sample's q(x*) and a dense BFGS inverse Hessian carried from sample to sample. The
/// objective's scales differ by orders of magnitude between latent dims (lengthscales from
/// ~3 to ~1e15, and a noise precision in the thousands), which L-BFGS's ten pairs relearn
/// on every sample (median 15 evaluations on HSI2020 demo 1); the carried 16 x 16 estimate
/// keeps them (median 4).
#[derive(Clone, Debug)]
pub struct PaperStream {
    previous: Option<InferredX>,
    curvature: Curvature,
}

impl Default for PaperStream {
    fn default() -> Self {
        Self {
            previous: None,
            curvature: Curvature::dense(),
        }
    }
}

impl PaperStream {
    /// The next sample starts cold, as [`CrossView::paper`] does.
    pub fn reset(&mut self) {
        self.previous = None;
        self.curvature.clear();
    }
}

/// GPy's `MRD.factorize_space` for two views: per view the ARD weights `sf2 / l^2` divided by
/// their maximum; a dim is relevant where that exceeds `threshold`. Returns
/// `(shared, private to a, private to b)`.
pub fn factorize_space(
    sens_a: &[f64],
    sens_b: &[f64],
    threshold: f64,
) -> (Vec<usize>, Vec<usize>, Vec<usize>) {
    let relevant = |s: &[f64]| -> Vec<bool> {
        let max = s.iter().cloned().fold(f64::MIN, f64::max);
        s.iter().map(|v| v / max > threshold).collect()
    };
    let (ra, rb) = (relevant(sens_a), relevant(sens_b));
    let pick = |f: &dyn Fn(usize) -> bool| (0..ra.len()).filter(|&d| f(d)).collect::<Vec<_>>();
    (
        pick(&|d| ra[d] && rb[d]),
        pick(&|d| ra[d] && !rb[d]),
        pick(&|d| rb[d] && !ra[d]),
    )
}

/// `nn` prediction: the nearest training row of the source view and the target prediction at
/// that row's latent mean.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NnPrediction {
    pub train_row: usize,
    /// Target-view predictive mean (D_target).
    pub mean: Vec<f64>,
}

/// `paper` prediction: q(x*) inferred from the source view, the training row nearest in the
/// shared dims, the completed latent point and the target prediction there.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PaperPrediction {
    pub inferred: InferredX,
    pub nn_train_row_shared: usize,
    /// Inferred mean with the target's private dims taken from that training latent mean.
    pub latent: Vec<f64>,
    /// Target-view predictive mean (D_target) at `latent`.
    pub mean: Vec<f64>,
    /// Target-view predictive variance at `latent` including noise (one value: certain input).
    pub variance: f64,
}

/// Predicts one view of the MRD from another (HSI2020: joint angles -> WHILL tilt).
#[derive(Clone, Debug)]
pub struct CrossView {
    infer: NewPointInference,
    target: Posterior,
    y_source: Matrix,
    mu: Matrix,
    s: Matrix,
    shared: Vec<usize>,
    private_target: Vec<usize>,
    /// L-BFGS-B settings for infer_newX (paramz defaults: `max_iters = 1000`).
    pub options: LbfgsbOptions,
}

impl CrossView {
    /// Builds the predictor from the model's current posteriors; shared and private dims come
    /// from [`factorize_space`] with `threshold` (the paper uses 0.05).
    pub fn new(model: &mut Mrd, source: usize, target: usize, threshold: f64) -> Result<Self> {
        let source_post = model.posterior(source)?;
        let target_post = model.posterior(target)?;
        let (shared, _, private_target) = factorize_space(
            &model.input_sensitivity(source)?,
            &model.input_sensitivity(target)?,
            threshold,
        );
        let prm = model.params();
        Ok(Self::from_parts(
            &source_post,
            target_post,
            prm.views[source].y.clone(),
            prm.clone_latent(),
            shared,
            private_target,
        ))
    }

    /// Builds the predictor from given posteriors (e.g. exported from GPy), the source view's
    /// training data, the training q(X) as `(mu, S)`, and the shared / target-private dims.
    pub fn from_parts(
        source: &Posterior,
        target: Posterior,
        y_source: Matrix,
        (mu, s): (Matrix, Matrix),
        shared: Vec<usize>,
        private_target: Vec<usize>,
    ) -> Self {
        Self {
            infer: NewPointInference::new(source),
            target,
            y_source,
            mu,
            s,
            shared,
            private_target,
            options: LbfgsbOptions::gpy(1000),
        }
    }

    pub fn shared_dims(&self) -> &[usize] {
        &self.shared
    }

    pub fn private_target_dims(&self) -> &[usize] {
        &self.private_target
    }

    fn check_source(&self, y: &[f64]) -> Result<()> {
        check_len("source observation", y.len(), self.y_source.cols())?;
        check_finite("source observation", y)
    }

    /// Nearest training row in source space; the target predicted at its latent mean.
    pub fn nn(&self, y: &[f64]) -> Result<NnPrediction> {
        self.check_source(y)?;
        let train_row = nearest_row(&self.y_source, y, None);
        let mut mean = vec![0.0; self.target.output_dim()];
        self.target
            .predict_mean_into(self.mu.row(train_row), &mut mean)?;
        Ok(NnPrediction { train_row, mean })
    }

    /// infer_newX on the source view from the nearest training row (GPy's start), then the
    /// target's private dims from the training latent nearest in the shared dims, then the
    /// target prediction.
    pub fn paper(&self, y: &[f64]) -> Result<PaperPrediction> {
        self.paper_from(y, None, &mut Curvature::new(self.options.memory))
    }

    /// [`Self::paper`] for one sample of a stream: infer_newX starts from the previous
    /// sample's q(x*) with the optimiser's curvature from there (the first sample, or the
    /// first after [`PaperStream::reset`], starts as [`Self::paper`] does). On success the
    /// stream moves on to this sample's solution; on an error it is reset.
    pub fn paper_streaming(&self, y: &[f64], stream: &mut PaperStream) -> Result<PaperPrediction> {
        let result = self.paper_from(y, stream.previous.as_ref(), &mut stream.curvature);
        match &result {
            Ok(p) => stream.previous = Some(p.inferred.clone()),
            Err(_) => stream.reset(),
        }
        result
    }

    fn paper_from(
        &self,
        y: &[f64],
        start: Option<&InferredX>,
        curvature: &mut Curvature,
    ) -> Result<PaperPrediction> {
        self.check_source(y)?;
        let (mu0, s0) = match start {
            Some(w) => (&w.mean[..], &w.variance[..]),
            None => {
                let row = nearest_row(&self.y_source, y, None);
                (self.mu.row(row), self.s.row(row))
            }
        };
        let inferred = self
            .infer
            .infer_with(y, (mu0, s0), &self.options, curvature)?;
        let nn_train_row_shared = nearest_row(&self.mu, &inferred.mean, Some(&self.shared));
        let mut latent = inferred.mean.clone();
        for &d in &self.private_target {
            latent[d] = self.mu.get(nn_train_row_shared, d);
        }
        let pred = self
            .target
            .predict(&Matrix::new(1, latent.len(), latent.clone())?, true)?;
        Ok(PaperPrediction {
            inferred,
            nn_train_row_shared,
            latent,
            mean: pred.mean.row(0).to_vec(),
            variance: pred.variance.get(0, 0),
        })
    }
}
