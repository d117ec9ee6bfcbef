//! The MRD model (GPy `models/mrd.py`): V views sharing one q(X) and one Z, each view with its
//! own RBF-ARD kernel and Gaussian noise; KL(q(X) || N(0, I)) counted once (spec 3.1).
//! A single view is exactly GPy's BayesianGPLVM. This module holds the model's state (which
//! parameters are fixed, the cached evaluation) and sums the views' shares ([`crate::view`]).
//!
//! Parameters are kept in natural form in [`MrdParams`] (plain data, serde). The optimiser sees
//! them as paramz does: in GPy's order (spec 3.2), positive ones through Logexp (spec 5.2),
//! fixed ones left out, and the objective is the negative bound.
//!
//! How a view whose kernel and noise are all fixed is evaluated is a choice ([`FixedViews`]):
//! paramz never re-evaluates such a view of GPy's MRD, and the published recipe was trained so.
use std::borrow::Cow;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::logexp;
use crate::matrix::{add_into, check_finite, check_len, Matrix};
use crate::optimize::Objective;
use crate::params::{
    grad_values, own_params, param_values, positive, view_of, MrdGradient, MrdParams, Param,
    ViewGradient,
};
use crate::posterior::Posterior;
use crate::view::{view_outcome, ViewOutcome, ViewWorkspace};

/// How an evaluation treats a view whose own parameters (kernel variance, lengthscales,
/// noise) are all fixed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FixedViews {
    /// Every view at every evaluation: the exact bound and gradient.
    #[default]
    Refreshed,
    /// As paramz updates GPy's MRD (`_trigger_params_changed` skips a child whose parameters
    /// are all fixed; each view carries 1/V of the KL): such a view is evaluated once and its
    /// share of the objective (its F_v minus KL/V) and of the q(X) and Z gradients is held
    /// while q(X) and Z move, until one of its parameters is freed or set. A phase then
    /// optimises the other views against a constant and a constant gradient, at their cost.
    Frozen,
}

/// The bound and everything computed with it at the current parameters.
#[derive(Clone, Debug)]
pub struct Evaluation {
    /// sum_v F_v - KL, with a frozen view's share as it was last computed.
    pub bound: f64,
    pub kl: f64,
    /// F_v of each view (its VarDTC bound, no KL; a frozen view's as last computed).
    pub view_bounds: Vec<f64>,
    pub gradient: MrdGradient,
    /// Each view's posterior (for prediction).
    pub posteriors: Vec<Posterior>,
}

/// The MRD: parameters, which of them are fixed, and the cached evaluation.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Mrd {
    params: MrdParams,
    fixed: Vec<Param>,
    #[serde(skip)]
    fixed_views: FixedViews,
    /// Per view, its held share while it is frozen ([`FixedViews::Frozen`]).
    #[serde(skip)]
    frozen: Vec<Option<FrozenView>>,
    #[serde(skip)]
    cache: Option<Evaluation>,
    #[serde(skip)]
    workspaces: Vec<ViewWorkspace>,
}

/// A frozen view's outcome as last computed, its 1/V of the KL folded into the q(X)
/// gradient, and its share of the bound (F_v - KL / V).
#[derive(Clone, Debug)]
struct FrozenView {
    outcome: ViewOutcome,
    share: f64,
}

impl FrozenView {
    /// Holds `outcome` with its 1/V of the KL at `prm`, as GPy's sub-model has it.
    fn hold(prm: &MrdParams, mut outcome: ViewOutcome) -> Self {
        let part = 1.0 / prm.views.len() as f64;
        let kl = add_kl_gradient(prm, part, &mut outcome.dmu, &mut outcome.ds);
        let share = outcome.bound - part * kl;
        Self { outcome, share }
    }
}

impl Mrd {
    /// Validates and wraps the parameters; nothing is fixed.
    pub fn new(params: MrdParams) -> Result<Self> {
        params.validate()?;
        Ok(Self {
            params,
            fixed: Vec::new(),
            fixed_views: FixedViews::default(),
            frozen: Vec::new(),
            cache: None,
            workspaces: Vec::new(),
        })
    }

    pub fn fixed_views(&self) -> FixedViews {
        self.fixed_views
    }

    /// Chooses how views whose parameters are all fixed are evaluated; held shares are
    /// dropped.
    pub fn set_fixed_views(&mut self, mode: FixedViews) {
        self.fixed_views = mode;
        self.frozen.clear();
        self.cache = None;
    }

    /// Whether view `v` is evaluated once and held ([`FixedViews::Frozen`]).
    fn is_frozen(&self, v: usize) -> bool {
        self.fixed_views == FixedViews::Frozen && own_params(v).iter().all(|&p| self.is_fixed(p))
    }

    /// View `v` is evaluated afresh next time (paramz refreshes a view whose parameter is set).
    fn thaw(&mut self, v: usize) {
        if let Some(held) = self.frozen.get_mut(v) {
            *held = None;
        }
        self.cache = None;
    }

    pub fn params(&self) -> &MrdParams {
        &self.params
    }

    /// Replaces all parameters (and data); the fixed set is kept.
    pub fn set_params(&mut self, params: MrdParams) -> Result<()> {
        params.validate()?;
        if params.views.len() != self.params.views.len() {
            self.fixed
                .retain(|p| view_of(*p).is_none_or(|v| v < params.views.len()));
        }
        self.params = params;
        self.frozen.clear();
        self.cache = None;
        Ok(())
    }

    pub fn num_views(&self) -> usize {
        self.params.views.len()
    }

    /// Every parameter block in GPy's order.
    pub fn blocks(&self) -> Vec<Param> {
        let mut out = vec![Param::LatentMean, Param::LatentVariance, Param::Inducing];
        for v in 0..self.num_views() {
            out.extend(own_params(v));
        }
        out
    }

    /// Fixes (`true`) or frees a block, as paramz's `.fix()` / `.unfix()`.
    pub fn set_fixed(&mut self, p: Param, fixed: bool) -> Result<()> {
        if let Some(v) = view_of(p) {
            self.check_view(v)?;
        }
        self.fixed.retain(|&f| f != p);
        if fixed {
            self.fixed.push(p);
        }
        if let Some(v) = view_of(p) {
            self.thaw(v);
        }
        Ok(())
    }

    pub fn is_fixed(&self, p: Param) -> bool {
        self.fixed.contains(&p)
    }

    /// Fixes or frees the kernel variance, lengthscales and noise of view `v` together.
    pub fn set_view_fixed(&mut self, v: usize, fixed: bool) -> Result<()> {
        for p in own_params(v) {
            self.set_fixed(p, fixed)?;
        }
        Ok(())
    }

    fn check_view(&self, v: usize) -> Result<()> {
        if v < self.num_views() {
            Ok(())
        } else {
            Err(Error::NoSuchView {
                view: v,
                views: self.num_views(),
            })
        }
    }

    /// Sets a view's kernel variance.
    pub fn set_kernel_variance(&mut self, v: usize, value: f64) -> Result<()> {
        self.check_view(v)?;
        positive(|| "kernel variance", value)?;
        self.params.views[v].kernel.variance = value;
        self.thaw(v);
        Ok(())
    }

    /// Sets a view's lengthscales.
    pub fn set_lengthscale(&mut self, v: usize, value: &[f64]) -> Result<()> {
        self.check_view(v)?;
        let mut kernel = self.params.views[v].kernel.clone();
        kernel.lengthscale = value.to_vec();
        kernel.validate()?;
        if kernel.input_dim() != self.params.input_dim() {
            return Err(Error::Shape {
                what: "lengthscales".into(),
                expected_rows: 1,
                expected_cols: self.params.input_dim(),
                rows: 1,
                cols: value.len(),
            });
        }
        self.params.views[v].kernel = kernel;
        self.thaw(v);
        Ok(())
    }

    /// Sets a view's noise variance.
    pub fn set_noise_variance(&mut self, v: usize, value: f64) -> Result<()> {
        self.check_view(v)?;
        positive(|| "noise variance", value)?;
        self.params.views[v].noise_variance = value;
        self.thaw(v);
        Ok(())
    }

    /// GPy's `input_sensitivity()` of view `v`: `sf2 / l_q^2`.
    pub fn input_sensitivity(&self, v: usize) -> Result<Vec<f64>> {
        self.check_view(v)?;
        Ok(self.params.views[v].kernel.input_sensitivity())
    }

    fn values(&self, p: Param) -> &[f64] {
        param_values(&self.params, p)
    }

    fn values_mut(&mut self, p: Param) -> &mut [f64] {
        let prm = &mut self.params;
        match p {
            Param::LatentMean => prm.mu.data_mut(),
            Param::LatentVariance => prm.s.data_mut(),
            Param::Inducing => prm.z.data_mut(),
            Param::KernelVariance(v) => std::slice::from_mut(&mut prm.views[v].kernel.variance),
            Param::Lengthscale(v) => &mut prm.views[v].kernel.lengthscale,
            Param::NoiseVariance(v) => std::slice::from_mut(&mut prm.views[v].noise_variance),
        }
    }

    fn free_blocks(&self) -> impl Iterator<Item = Param> + '_ {
        self.blocks().into_iter().filter(|p| !self.is_fixed(*p))
    }

    /// Number of free (optimised) scalars.
    pub fn num_free(&self) -> usize {
        self.free_blocks().map(|p| self.values(p).len()).sum()
    }

    /// The free parameters in optimiser space (paramz `m.optimizer_array`).
    pub fn optimizer_array(&self) -> Vec<f64> {
        let mut x = Vec::with_capacity(self.num_free());
        for p in self.free_blocks() {
            let vals = self.values(p);
            if p.is_positive() {
                x.extend(vals.iter().map(|&t| logexp::inverse(t)));
            } else {
                x.extend_from_slice(vals);
            }
        }
        x
    }

    /// Sets the free parameters from optimiser space; on error nothing changes.
    pub fn set_optimizer_array(&mut self, x: &[f64]) -> Result<()> {
        check_len("optimizer array", x.len(), self.num_free())?;
        check_finite("optimizer array", x)?;
        // Every value is finite (checked above) and positive ones pass through Logexp, which
        // is positive for every finite input, so the record stays valid: no copy to restore
        // and no validation at every evaluation.
        let mut offset = 0;
        for p in self.free_blocks().collect::<Vec<_>>() {
            let dst = self.values_mut(p);
            let src = &x[offset..offset + dst.len()];
            offset += dst.len();
            if p.is_positive() {
                // The latent variances' transform (N x Q log1p/exp pairs) is the largest
                // serial step between evaluations: split over the threads.
                dst.par_iter_mut()
                    .zip(src)
                    .with_min_len(512)
                    .for_each(|(d, &s)| *d = logexp::forward(s));
            } else {
                dst.copy_from_slice(src);
            }
        }
        debug_assert!(self.params.validate().is_ok());
        self.cache = None;
        Ok(())
    }

    /// The gradient of the bound w.r.t. every natural parameter, flat in GPy's order
    /// (`m.gradient`, fixed ones included).
    pub fn gradient_flat(&mut self) -> Result<Vec<f64>> {
        let blocks = self.blocks();
        let g = &self.evaluation()?.gradient;
        Ok(blocks
            .into_iter()
            .flat_map(|p| grad_values(g, p).to_vec())
            .collect())
    }

    /// The current bound, gradient and posteriors (computed once per parameter change).
    pub fn evaluation(&mut self) -> Result<&Evaluation> {
        if self.cache.is_none() {
            let ev = self.compute()?;
            self.cache = Some(ev);
        }
        Ok(self.cache.as_ref().expect("just filled"))
    }

    /// The posterior of view `v` at the current parameters.
    pub fn posterior(&mut self, v: usize) -> Result<Posterior> {
        self.check_view(v)?;
        Ok(self.evaluation()?.posteriors[v].clone())
    }

    fn compute(&mut self) -> Result<Evaluation> {
        let frozen_now: Vec<bool> = (0..self.num_views()).map(|v| self.is_frozen(v)).collect();
        let Self {
            params: prm,
            frozen,
            workspaces,
            ..
        } = self;
        let (n, q, m) = (prm.num_data(), prm.input_dim(), prm.num_inducing());
        let views_count = prm.views.len();
        workspaces.resize_with(views_count, ViewWorkspace::default);
        frozen.resize(views_count, None);
        let per_view: Vec<Option<Result<ViewOutcome>>> = prm
            .views
            .par_iter()
            .zip(workspaces.par_iter_mut())
            .zip(frozen.par_iter())
            .map(|((view, ws), held)| held.is_none().then(|| view_outcome(prm, view, ws)))
            .collect();

        let mut dmu = Matrix::zeros(n, q);
        let mut ds = Matrix::zeros(n, q);
        let mut dz = Matrix::zeros(m, q);
        let mut bound = 0.0;
        let mut fresh = 0;
        let mut views = Vec::with_capacity(views_count);
        let mut view_bounds = Vec::with_capacity(views_count);
        let mut posteriors = Vec::with_capacity(views_count);
        for (v, out) in per_view.into_iter().enumerate() {
            let out = match out.transpose()? {
                Some(out) if frozen_now[v] => {
                    frozen[v] = Some(FrozenView::hold(prm, out));
                    None
                }
                out => out,
            };
            let (out, share) = match out {
                Some(out) => {
                    fresh += 1;
                    let share = out.bound;
                    (Cow::Owned(out), share)
                }
                None => {
                    let held = frozen[v].as_ref().expect("held or just computed");
                    (Cow::Borrowed(&held.outcome), held.share)
                }
            };
            add_into(dmu.data_mut(), &out.dmu);
            add_into(ds.data_mut(), &out.ds);
            add_into(dz.data_mut(), &out.dz);
            bound += share;
            let out = out.into_owned();
            view_bounds.push(out.bound);
            views.push(ViewGradient {
                kernel: out.kernel,
                noise_variance: out.dnoise,
            });
            posteriors.push(out.posterior);
        }
        // KL(q(X) || N(0, I)) once, less the frozen views' shares, which they hold.
        let part = fresh as f64 / views_count as f64;
        let kl = add_kl_gradient(prm, part, dmu.data_mut(), ds.data_mut());
        let bound = bound - part * kl;
        let gradient = MrdGradient {
            mu: dmu,
            s: ds,
            z: dz,
            views,
        };
        let finite = bound.is_finite()
            && [&gradient.mu, &gradient.s, &gradient.z]
                .iter()
                .all(|g| g.check_finite("").is_ok());
        if !finite {
            return Err(Error::NonFiniteBound);
        }
        Ok(Evaluation {
            bound,
            kl,
            view_bounds,
            gradient,
            posteriors,
        })
    }
}

/// Adds `part` times the gradient of -KL(q(X) || N(0, I)) (NormalPrior's
/// `update_gradients_KL`) to `dmu` and `ds`, and returns the KL. `part` = 1 is exact: the
/// products with it change no bit.
fn add_kl_gradient(prm: &MrdParams, part: f64, dmu: &mut [f64], ds: &mut [f64]) -> f64 {
    let mut kl = -0.5 * (prm.num_data() * prm.input_dim()) as f64;
    for ((g_mu, g_s), (&mu, &s)) in dmu
        .iter_mut()
        .zip(ds)
        .zip(prm.mu.data().iter().zip(prm.s.data()))
    {
        kl += 0.5 * mu * mu + 0.5 * (s - s.ln());
        *g_mu -= part * mu;
        *g_s -= part * (0.5 * (1.0 - 1.0 / s));
    }
    kl
}

/// The negative bound (what paramz hands L-BFGS-B) and its gradient in optimiser space.
impl Objective for Mrd {
    fn dim(&self) -> usize {
        self.num_free()
    }

    fn evaluate(&mut self, x: &[f64], grad: &mut [f64]) -> Result<f64> {
        self.set_optimizer_array(x)?;
        let blocks: Vec<Param> = self.free_blocks().collect();
        let (params, ev) = {
            self.evaluation()?;
            (&self.params, self.cache.as_ref().expect("evaluated above"))
        };
        let mut offset = 0;
        for p in blocks {
            let g = grad_values(&ev.gradient, p);
            let out = &mut grad[offset..offset + g.len()];
            offset += g.len();
            if p.is_positive() {
                let theta = param_values(params, p);
                for ((o, &gv), &t) in out.iter_mut().zip(g).zip(theta) {
                    *o = -gv * logexp::grad_factor(t);
                }
            } else {
                for (o, &gv) in out.iter_mut().zip(g) {
                    *o = -gv;
                }
            }
        }
        Ok(-ev.bound)
    }
}
