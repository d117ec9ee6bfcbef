//! The MRD's plain records: its parameters in natural form ([`MrdParams`], what a model
//! file stores), their gradient laid out alike ([`MrdGradient`]), and the parameter blocks
//! in GPy's order ([`Param`]).
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::kern::{Rbf, RbfGradient};
use crate::matrix::Matrix;

/// One view: its data and its own kernel and noise.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ViewParams {
    /// Data (N x D), used raw (GPy's MRD default has no normaliser).
    pub y: Matrix,
    pub kernel: Rbf,
    pub noise_variance: f64,
}

/// Everything that defines a trained or initial MRD: the plain record a model file stores.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MrdParams {
    /// Means of q(X) (N x Q).
    pub mu: Matrix,
    /// Variances of q(X) (N x Q), positive.
    pub s: Matrix,
    /// Inducing inputs (M x Q), shared by all views.
    pub z: Matrix,
    pub views: Vec<ViewParams>,
}

impl MrdParams {
    /// Refuses what GPy would reject or silently mishandle: mismatched shapes, non-finite
    /// values, non-positive variances, fewer points than inducing points.
    pub fn validate(&self) -> Result<()> {
        let first = self
            .views
            .first()
            .ok_or(Error::Empty("an MRD needs at least one view"))?;
        let n = first.y.rows();
        let q = self.mu.cols();
        if q == 0 {
            return Err(Error::Empty(
                "the latent space needs at least one dimension",
            ));
        }
        for (v, view) in self.views.iter().enumerate() {
            if view.y.rows() != n {
                return Err(Error::RowMismatch {
                    view: v,
                    rows: view.y.rows(),
                    expected: n,
                });
            }
            if view.y.cols() == 0 {
                return Err(Error::Empty("a view needs at least one column"));
            }
            view.y.check_finite(&format!("Y{v}"))?;
            view.kernel.validate()?;
            if view.kernel.input_dim() != q {
                return Err(Error::Shape {
                    what: format!("Y{v} lengthscales"),
                    expected_rows: 1,
                    expected_cols: q,
                    rows: 1,
                    cols: view.kernel.input_dim(),
                });
            }
            positive(|| format!("Y{v} noise variance"), view.noise_variance)?;
        }
        self.mu.check_shape("latent mean", n, q)?;
        self.s.check_shape("latent variance", n, q)?;
        let m = self.z.rows();
        if m == 0 {
            return Err(Error::Empty("at least one inducing point is needed"));
        }
        self.z.check_shape("inducing inputs", m, q)?;
        if n < m {
            return Err(Error::TooFewRows {
                rows: n,
                inducing: m,
            });
        }
        self.mu.check_finite("latent mean")?;
        self.z.check_finite("inducing inputs")?;
        for (k, &v) in self.s.data().iter().enumerate() {
            positive(|| format!("latent variance [{}, {}]", k / q, k % q), v)?;
        }
        Ok(())
    }

    pub fn num_data(&self) -> usize {
        self.mu.rows()
    }

    pub fn input_dim(&self) -> usize {
        self.mu.cols()
    }

    pub fn num_inducing(&self) -> usize {
        self.z.rows()
    }

    /// A copy of q(X) as `(mu, S)`.
    pub fn clone_latent(&self) -> (Matrix, Matrix) {
        (self.mu.clone(), self.s.clone())
    }
}

/// `what` names the value in the error only: it is formed on failure, since the optimiser
/// validates every latent variance at every evaluation.
pub(crate) fn positive<S: Into<String>>(what: impl FnOnce() -> S, value: f64) -> Result<()> {
    if value > 0.0 && value.is_finite() {
        Ok(())
    } else {
        Err(Error::NotPositive {
            what: what().into(),
            value,
        })
    }
}

/// One parameter block, in GPy's order of `m.optimizer_array`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Param {
    LatentMean,
    LatentVariance,
    Inducing,
    KernelVariance(usize),
    Lengthscale(usize),
    NoiseVariance(usize),
}

impl Param {
    /// Constrained positive (Logexp) in GPy.
    pub fn is_positive(self) -> bool {
        !matches!(self, Param::LatentMean | Param::Inducing)
    }

    /// GPy's parameter name (`m.parameter_names()`), for messages and logs.
    pub fn gpy_name(self) -> String {
        match self {
            Param::LatentMean => "latent space.mean".into(),
            Param::LatentVariance => "latent space.variance".into(),
            Param::Inducing => "inducing inputs".into(),
            Param::KernelVariance(v) => format!("Y{v}.rbf.variance"),
            Param::Lengthscale(v) => format!("Y{v}.rbf.lengthscale"),
            Param::NoiseVariance(v) => format!("Y{v}.Gaussian_noise.variance"),
        }
    }
}

/// Gradient of one view's kernel and noise (natural space).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ViewGradient {
    pub kernel: RbfGradient,
    pub noise_variance: f64,
}

/// Gradient of the bound (to maximise) with respect to the natural parameters; GPy's
/// `m.gradient` laid out like [`MrdParams`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MrdGradient {
    pub mu: Matrix,
    pub s: Matrix,
    pub z: Matrix,
    pub views: Vec<ViewGradient>,
}

/// A view's own parameters, in GPy's order.
pub(crate) fn own_params(v: usize) -> [Param; 3] {
    [
        Param::KernelVariance(v),
        Param::Lengthscale(v),
        Param::NoiseVariance(v),
    ]
}

/// The view whose own parameter `p` is, if any.
pub(crate) fn view_of(p: Param) -> Option<usize> {
    match p {
        Param::KernelVariance(v) | Param::Lengthscale(v) | Param::NoiseVariance(v) => Some(v),
        _ => None,
    }
}

/// A block's values in natural space.
pub(crate) fn param_values(prm: &MrdParams, p: Param) -> &[f64] {
    match p {
        Param::LatentMean => prm.mu.data(),
        Param::LatentVariance => prm.s.data(),
        Param::Inducing => prm.z.data(),
        Param::KernelVariance(v) => std::slice::from_ref(&prm.views[v].kernel.variance),
        Param::Lengthscale(v) => &prm.views[v].kernel.lengthscale,
        Param::NoiseVariance(v) => std::slice::from_ref(&prm.views[v].noise_variance),
    }
}

/// A block's gradient.
pub(crate) fn grad_values(g: &MrdGradient, p: Param) -> &[f64] {
    match p {
        Param::LatentMean => g.mu.data(),
        Param::LatentVariance => g.s.data(),
        Param::Inducing => g.z.data(),
        Param::KernelVariance(v) => std::slice::from_ref(&g.views[v].kernel.variance),
        Param::Lengthscale(v) => &g.views[v].kernel.lengthscale,
        Param::NoiseVariance(v) => std::slice::from_ref(&g.views[v].noise_variance),
    }
}
