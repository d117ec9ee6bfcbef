//! The L-BFGS-B driver loop (`mainlb` + scipy's `_minimize_lbfgsb` wrapper) for the
//! unbounded case.
use std::collections::VecDeque;

use super::linesearch::{MoreThuente, Task};
use super::{Iteration, LbfgsbOptions, Minimum, Objective, StopReason};
use crate::error::{Error, OptimizeError};
use crate::lanes::Simd;

/// L-BFGS-B's `big`: the largest step a line search may take without bounds.
const STPMAX: f64 = 1e10;
/// L-BFGS-B 3.0's `maxls`, which scipy leaves at 20.
const MAX_LINE_SEARCH: usize = 20;

/// Like [`super::minimize`], calling `observer` after every accepted iterate.
pub fn minimize_observed(
    obj: &mut dyn Objective,
    x0: &[f64],
    opts: &LbfgsbOptions,
    observer: &mut dyn FnMut(&Iteration),
) -> Result<Minimum, Error> {
    minimize_with(obj, x0, opts, &mut Curvature::new(opts.memory), observer)
}

/// Like [`minimize_observed`], starting from (and leaving in) `curvature` the correction
/// pairs of an earlier run. For a stream of nearby problems (one new point per sample) the
/// previous problem's curvature is a good inverse Hessian, so the first step is a
/// quasi-Newton step of length 1 instead of steepest descent scaled to `1 / ||g||`. With an
/// empty `curvature` this is exactly scipy's run.
pub fn minimize_with(
    obj: &mut dyn Objective,
    x0: &[f64],
    opts: &LbfgsbOptions,
    curvature: &mut Curvature,
    observer: &mut dyn FnMut(&Iteration),
) -> Result<Minimum, Error> {
    let n = obj.dim();
    if x0.len() != n {
        return Err(OptimizeError::DimensionMismatch {
            expected: n,
            got: x0.len(),
        }
        .into());
    }
    if opts.memory == 0 {
        return Err(OptimizeError::ZeroMemory.into());
    }
    let mut x = x0.to_vec();
    let mut g = vec![0.0; n];
    let mut f = obj.evaluate(&x, &mut g)?;
    if !finite(f, &g) {
        return Err(OptimizeError::NonFiniteStart { f }.into());
    }
    let mut evaluations = 1;
    let mut iterations = 0;
    if !curvature.fits(n, opts.memory) {
        curvature.restart(opts.memory);
    }
    let memory = curvature;
    let tol = opts.factr * f64::EPSILON;

    let stop = loop {
        // mainlb tests the starting point's gradient before the first iteration.
        if iterations == 0 && inf_norm(&g) <= opts.pgtol {
            break StopReason::ProjectedGradient;
        }
        let d = memory.direction(&g);
        let gd = dot(&g, &d);
        // A dense estimate's Newton step would decrease f by about -g'd / 2: when that is
        // below the relative-reduction tolerance, no step can pass the test (and the line
        // search would only fight rounding), so this is the optimum that test looks for.
        if memory.is_dense() && gd < 0.0 && -0.5 * gd <= tol * f.abs().max(1.0) {
            break StopReason::RelativeReduction;
        }
        let stp0 = if iterations == 0 && memory.is_empty() {
            (1.0 / norm(&d)).min(STPMAX)
        } else {
            1.0
        };
        let accepted = if gd < 0.0 {
            line_search(obj, &x, f, &d, gd, stp0, &mut evaluations)?
        } else {
            None // "ascent direction in projection": L-BFGS-B treats it as a failed search.
        };
        let Some(trial) = accepted else {
            if memory.is_empty() {
                break StopReason::AbnormalLineSearch;
            }
            memory.clear();
            continue;
        };

        iterations += 1;
        let f_old = f;
        let s: Vec<f64> = trial.x.iter().zip(&x).map(|(a, b)| a - b).collect();
        let y: Vec<f64> = trial.g.iter().zip(&g).map(|(a, b)| a - b).collect();
        (x, f, g) = (trial.x, trial.f, trial.g);
        let pg = inf_norm(&g);
        observer(&Iteration {
            iteration: iterations,
            evaluations,
            f,
            projected_gradient: pg,
            x: &x,
        });

        // scipy checks its budgets at NEW_X, before mainlb's convergence tests.
        if iterations >= opts.max_iterations {
            break StopReason::MaxIterations;
        }
        if evaluations > opts.max_evaluations {
            break StopReason::MaxEvaluations;
        }
        if pg <= opts.pgtol {
            break StopReason::ProjectedGradient;
        }
        if f_old - f <= tol * f_old.abs().max(f.abs()).max(1.0) {
            break StopReason::RelativeReduction;
        }
        // Skip pairs without enough curvature, as mainlb does: s'y <= eps * (-g_old'd) * stp.
        if dot(&s, &y) > f64::EPSILON * (-gd * trial.stp) {
            memory.push(s, y);
        }
    };
    tracing::debug!(?stop, iterations, evaluations, f, "L-BFGS-B finished");
    Ok(Minimum {
        x,
        f,
        grad: g,
        evaluations,
        iterations,
        converged: stop.converged(),
        stop,
    })
}

/// An accepted line-search point.
struct Trial {
    x: Vec<f64>,
    f: f64,
    g: Vec<f64>,
    stp: f64,
}

/// Runs `dcsrch` along `d` from `x`; `None` when it needed more than `MAX_LINE_SEARCH`
/// evaluations.
fn line_search(
    obj: &mut dyn Objective,
    x: &[f64],
    f0: f64,
    d: &[f64],
    gd: f64,
    stp0: f64,
    evaluations: &mut usize,
) -> Result<Option<Trial>, Error> {
    let mut search = MoreThuente::start(f0, gd, stp0, STPMAX);
    let mut trial = Trial {
        x: vec![0.0; x.len()],
        f: f0,
        g: vec![0.0; x.len()],
        stp: stp0,
    };
    let mut stp = stp0;
    for _ in 0..MAX_LINE_SEARCH {
        for ((t, xi), di) in trial.x.iter_mut().zip(x).zip(d) {
            *t = xi + stp * di;
        }
        trial.f = obj.evaluate(&trial.x, &mut trial.g)?;
        trial.stp = stp;
        *evaluations += 1;
        let task = if finite(trial.f, &trial.g) {
            search.next(trial.f, dot(&trial.g, d))
        } else {
            search.retreat()
        };
        match task {
            Task::Done => return Ok(Some(trial)),
            Task::Evaluate(next) => stp = next,
        }
    }
    Ok(None)
}

/// The optimiser's inverse-Hessian estimate, which a run may start from and leaves behind.
#[derive(Clone, Debug)]
pub struct Curvature(Estimate);

#[derive(Clone, Debug)]
enum Estimate {
    /// L-BFGS: the last `capacity` correction pairs `(s, y, 1 / s'y)`, scipy's form.
    Limited {
        capacity: usize,
        pairs: VecDeque<(Vec<f64>, Vec<f64>, f64)>,
    },
    /// BFGS: the whole n x n inverse Hessian (row-major; empty until the first pair).
    /// For small problems solved again and again (one latent point per sample) it keeps
    /// every direction's scale, which ten pairs cannot when the scales differ by orders.
    Dense { h: Vec<f64> },
}

impl Curvature {
    /// No pairs yet, room for `capacity` (scipy's `m`).
    pub fn new(capacity: usize) -> Self {
        Self(Estimate::Limited {
            capacity,
            pairs: VecDeque::with_capacity(capacity),
        })
    }

    /// A dense BFGS estimate, empty.
    pub fn dense() -> Self {
        Self(Estimate::Dense { h: Vec::new() })
    }

    /// A dense estimate that has seen a pair: a real Hessian model, not steepest descent.
    fn is_dense(&self) -> bool {
        matches!(&self.0, Estimate::Dense { h } if !h.is_empty())
    }

    pub fn is_empty(&self) -> bool {
        match &self.0 {
            Estimate::Limited { pairs, .. } => pairs.is_empty(),
            Estimate::Dense { h } => h.is_empty(),
        }
    }

    /// Forgets everything (the next run starts as scipy's does).
    pub fn clear(&mut self) {
        match &mut self.0 {
            Estimate::Limited { pairs, .. } => pairs.clear(),
            Estimate::Dense { h } => h.clear(),
        }
    }

    /// Empty again, of the same kind, a limited one with room for `memory` pairs.
    fn restart(&mut self, memory: usize) {
        match &mut self.0 {
            Estimate::Limited { .. } => *self = Self::new(memory),
            Estimate::Dense { h } => h.clear(),
        }
    }

    /// Whether the estimate can serve a run of `n` variables with scipy memory `memory`.
    fn fits(&self, n: usize, memory: usize) -> bool {
        match &self.0 {
            Estimate::Limited { capacity, pairs } => {
                *capacity == memory && pairs.iter().all(|(s, _, _)| s.len() == n)
            }
            Estimate::Dense { h } => h.is_empty() || h.len() == n * n,
        }
    }

    fn push(&mut self, s: Vec<f64>, y: Vec<f64>) {
        let rho = 1.0 / dot(&s, &y);
        match &mut self.0 {
            Estimate::Limited { capacity, pairs } => {
                if pairs.len() == *capacity {
                    pairs.pop_front();
                }
                pairs.push_back((s, y, rho));
            }
            Estimate::Dense { h } => {
                let n = s.len();
                if h.is_empty() {
                    // Nocedal & Wright (6.20): scale H0 by s'y / y'y before the first update.
                    let gamma = 1.0 / (rho * dot(&y, &y));
                    *h = vec![0.0; n * n];
                    (0..n).for_each(|i| h[i * n + i] = gamma);
                }
                // H+ = (I - rho s y') H (I - rho y s') + rho s s', with hy = H y:
                // H+ = H - rho (s hy' + hy s') + (rho^2 y'Hy + rho) s s'.
                let hy: Vec<f64> = h.chunks_exact(n).map(|row| dot(row, &y)).collect();
                let yhy = dot(&y, &hy);
                let c = rho * rho * yhy + rho;
                for i in 0..n {
                    for j in 0..n {
                        h[i * n + j] += c * s[i] * s[j] - rho * (s[i] * hy[j] + hy[i] * s[j]);
                    }
                }
            }
        }
    }

    /// `-H g`: for L-BFGS by the two-loop recursion with `H0 = (s'y / y'y) I` of the newest
    /// pair (L-BFGS-B's `1 / theta`); `-g` with nothing stored.
    fn direction(&self, g: &[f64]) -> Vec<f64> {
        match &self.0 {
            Estimate::Limited { pairs, .. } => two_loop(pairs, g),
            Estimate::Dense { h } if !h.is_empty() => {
                h.chunks_exact(g.len()).map(|row| -dot(row, g)).collect()
            }
            Estimate::Dense { .. } => g.iter().map(|v| -v).collect(),
        }
    }
}

fn two_loop(pairs: &VecDeque<(Vec<f64>, Vec<f64>, f64)>, g: &[f64]) -> Vec<f64> {
    let mut q: Vec<f64> = g.iter().map(|v| -v).collect();
    let mut alpha = Vec::with_capacity(pairs.len());
    for (s, y, rho) in pairs.iter().rev() {
        let a = rho * dot(s, &q);
        axpy(-a, y, &mut q);
        alpha.push(a);
    }
    if let Some((_, y, rho)) = pairs.back() {
        let gamma = 1.0 / (rho * dot(y, y));
        q.iter_mut().for_each(|v| *v *= gamma);
    }
    for ((s, y, rho), a) in pairs.iter().zip(alpha.iter().rev()) {
        let b = rho * dot(y, &q);
        axpy(a - b, s, &mut q);
    }
    q
}

fn finite(f: f64, g: &[f64]) -> bool {
    f.is_finite() && g.iter().all(|v| v.is_finite())
}

simd_dispatch! {
    /// `a' b` in eight interleaved sums: one running sum is a chain of dependent additions,
    /// and the two-loop recursion takes 2m + 2 of these products over all n variables per
    /// iteration (with n in the thousands, that chain was most of the optimiser's own time).
    fn dot => dot_impl(a: &'a [f64], b: &'a [f64]) -> f64
}

#[inline(always)]
fn dot_impl<S: Simd>(_: S, a: &[f64], b: &[f64]) -> f64 {
    let (ac, bc) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f64 = ac
        .remainder()
        .iter()
        .zip(bc.remainder())
        .map(|(x, y)| x * y)
        .sum();
    let mut lanes = [0.0; 8];
    for (x, y) in ac.zip(bc) {
        for l in 0..8 {
            lanes[l] += x[l] * y[l];
        }
    }
    lanes.iter().sum::<f64>() + tail
}

fn norm(a: &[f64]) -> f64 {
    dot(a, a).sqrt()
}

fn inf_norm(a: &[f64]) -> f64 {
    a.iter().fold(0.0, |m, v| m.max(v.abs()))
}

simd_dispatch! {
    /// `y += a x`, vectorised.
    fn axpy => axpy_impl(a: f64, x: &'a [f64], y: &'a mut [f64])
}

#[inline(always)]
fn axpy_impl<S: Simd>(_: S, a: f64, x: &[f64], y: &mut [f64]) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi += a * xi;
    }
}
