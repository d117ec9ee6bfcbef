//! L-BFGS-B as `scipy.optimize.fmin_l_bfgs_b` runs it when paramz calls it.
//!
//! GPy trains with paramz's `lbfgsb` optimiser, which calls scipy's Fortran L-BFGS-B 3.0 with
//! `m = 10`, `factr = 1e7`, `pgtol = 1e-5`, and `maxfun = maxiter = max_iters`, and with no
//! bounds (positivity comes from the Logexp transform). Results of a training run depend on
//! those stopping rules, so this module reproduces them rather than using a generic L-BFGS:
//!
//! - the first step along `-g` has length `1 / ||g||` (later steps start at 1);
//! - Moré–Thuente line search (MINPACK-2 `dcsrch`, ftol 1e-3, gtol 0.9, xtol 0.1), at most
//!   20 evaluations per line search; a failed search restarts from steepest descent with
//!   the memory cleared, and fails the run only if the memory was already empty;
//! - a correction pair is skipped when `s'y <= eps * (-g_old'd) * stp`;
//! - after every iteration: stop on the evaluation budget (`evaluations > max_evaluations`,
//!   checked only between iterations, like scipy, so a run may overshoot by one line search),
//!   then on `max_iterations`, then `||g||_inf <= pgtol`, then
//!   `(f_k - f_{k+1}) / max(|f_k|, |f_{k+1}|, 1) <= factr * eps`.
//!
//! Without bounds L-BFGS-B's generalised Cauchy point plus subspace minimisation reduce to the
//! L-BFGS direction `-H g` with `H0 = (s'y / y'y) I`; the two-loop recursion computes the same
//! vector as L-BFGS-B's compact representation. Bounds are not supported because nothing here
//! needs them.
mod lbfgsb;
mod linesearch;

pub use lbfgsb::{minimize_observed, minimize_with, Curvature};

use crate::error::Error;

/// A differentiable function to minimise.
pub trait Objective {
    /// Number of variables.
    fn dim(&self) -> usize;
    /// Returns f(x) and writes its gradient into `grad` (length `dim()`).
    fn evaluate(&mut self, x: &[f64], grad: &mut [f64]) -> Result<f64, Error>;
}

/// Settings of one L-BFGS-B run; the defaults are scipy's.
#[derive(Debug, Clone, PartialEq)]
pub struct LbfgsbOptions {
    /// Number of correction pairs kept (scipy `m`).
    pub memory: usize,
    /// Relative-reduction tolerance in units of machine epsilon (scipy `factr`).
    pub factr: f64,
    /// Tolerance on the infinity norm of the projected gradient (scipy `pgtol`).
    pub pgtol: f64,
    /// Budget of function+gradient evaluations (scipy `maxfun`, GPy's `max_iters`).
    pub max_evaluations: usize,
    /// Budget of iterations (scipy `maxiter`).
    pub max_iterations: usize,
}

impl Default for LbfgsbOptions {
    fn default() -> Self {
        Self {
            memory: 10,
            factr: 1e7,
            pgtol: 1e-5,
            max_evaluations: 15000,
            max_iterations: 15000,
        }
    }
}

impl LbfgsbOptions {
    /// What paramz passes for `m.optimize(max_iters=budget)`: the same number as both budgets.
    pub fn gpy(budget: usize) -> Self {
        Self {
            max_evaluations: budget,
            max_iterations: budget,
            ..Self::default()
        }
    }
}

/// Why a run stopped (scipy's `task` message).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum StopReason {
    /// `||g||_inf <= pgtol`.
    ProjectedGradient,
    /// Relative reduction of f below `factr * eps`.
    RelativeReduction,
    /// More than `max_evaluations` evaluations.
    MaxEvaluations,
    /// `max_iterations` iterations.
    MaxIterations,
    /// The line search failed from steepest descent (`ABNORMAL_TERMINATION_IN_LNSRCH`).
    AbnormalLineSearch,
}

impl StopReason {
    /// True for the two convergence tests (scipy's `warnflag == 0`).
    pub fn converged(self) -> bool {
        matches!(
            self,
            StopReason::ProjectedGradient | StopReason::RelativeReduction
        )
    }
}

/// The result of a run: the last accepted iterate, as scipy returns it (the line search
/// only accepts decreases, so it is also the best point unless `dcsrch` gave up on rounding).
#[derive(Debug, Clone)]
pub struct Minimum {
    pub x: Vec<f64>,
    pub f: f64,
    /// Gradient at `x`.
    pub grad: Vec<f64>,
    /// Function+gradient evaluations, the one at `x0` included.
    pub evaluations: usize,
    pub iterations: usize,
    pub converged: bool,
    pub stop: StopReason,
}

/// What the observer sees after every accepted iterate (scipy's `NEW_X`).
#[derive(Debug, Clone, Copy)]
pub struct Iteration<'a> {
    pub iteration: usize,
    pub evaluations: usize,
    pub f: f64,
    /// `||g||_inf` at `x`.
    pub projected_gradient: f64,
    pub x: &'a [f64],
}

/// Minimises `obj` from `x0`; see the module docs for the exact rules.
pub fn minimize(
    obj: &mut dyn Objective,
    x0: &[f64],
    opts: &LbfgsbOptions,
) -> Result<Minimum, Error> {
    minimize_observed(obj, x0, opts, &mut |_| {})
}
