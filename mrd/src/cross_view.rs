//! Predicting one view of an MRD from another (spec 10), and the split of the latent dims
//! into shared and private ones that it rests on ([`factorize_space`]):
//!
//! - `nn`: the nearest training row in the source view, the target predicted at its latent
//!   mean (the HSI2020 robot code);
//! - `paper`: x* inferred from the source view ([`crate::inference`]), the target's private
//!   dims taken from the training latent nearest in the shared dims (the paper).
use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::inference::{InferredX, NewPointInference};
use crate::matrix::{check_finite, check_len, Matrix};
use crate::model::Mrd;
use crate::optimize::{Curvature, LbfgsbOptions};
use crate::posterior::{Posterior, Prediction};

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

/// The ARD relevance threshold of the paper (and of GPy's `factorize_space` calls in the
/// HSI2020 code): a latent dim is relevant to a view where its normalised weight exceeds it.
pub const ARD_THRESHOLD: f64 = 0.05;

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
    /// from [`factorize_space`] with `threshold` (the paper uses [`ARD_THRESHOLD`]).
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

    /// The target's predictive mean and variance (with noise) at training row `row`'s latent
    /// mean: [`nn`](Self::nn)'s prediction with its uncertainty.
    pub fn at_train_row(&self, row: usize) -> Result<Prediction> {
        let latent = self.mu.row(row).to_vec();
        self.target
            .predict(&Matrix::new(1, latent.len(), latent)?, true)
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
