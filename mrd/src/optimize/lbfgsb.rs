//! The L-BFGS-B driver loop (`mainlb` + scipy's `_minimize_lbfgsb` wrapper) for the
//! unbounded case.
use std::collections::VecDeque;

use super::linesearch::{MoreThuente, Task};
use super::{Iteration, LbfgsbOptions, Minimum, Objective, OptimizeError, StopReason};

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
) -> Result<Minimum, crate::Error> {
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
    let mut memory = Memory::new(opts.memory);
    let tol = opts.factr * f64::EPSILON;

    let stop = loop {
        // mainlb tests the starting point's gradient before the first iteration.
        if iterations == 0 && inf_norm(&g) <= opts.pgtol {
            break StopReason::ProjectedGradient;
        }
        let d = memory.direction(&g);
        let gd = dot(&g, &d);
        let stp0 = if iterations == 0 {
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
) -> Result<Option<Trial>, crate::Error> {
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

/// The last `m` correction pairs `(s, y, 1 / s'y)`.
struct Memory {
    capacity: usize,
    pairs: VecDeque<(Vec<f64>, Vec<f64>, f64)>,
}

impl Memory {
    fn new(capacity: usize) -> Self {
        Self {
            capacity,
            pairs: VecDeque::with_capacity(capacity),
        }
    }

    fn is_empty(&self) -> bool {
        self.pairs.is_empty()
    }

    fn clear(&mut self) {
        self.pairs.clear();
    }

    fn push(&mut self, s: Vec<f64>, y: Vec<f64>) {
        if self.pairs.len() == self.capacity {
            self.pairs.pop_front();
        }
        let rho = 1.0 / dot(&s, &y);
        self.pairs.push_back((s, y, rho));
    }

    /// `-H g` by the two-loop recursion with `H0 = (s'y / y'y) I` of the newest pair
    /// (L-BFGS-B's `1 / theta`); `-g` with no pairs.
    fn direction(&self, g: &[f64]) -> Vec<f64> {
        let mut q: Vec<f64> = g.iter().map(|v| -v).collect();
        let mut alpha = Vec::with_capacity(self.pairs.len());
        for (s, y, rho) in self.pairs.iter().rev() {
            let a = rho * dot(s, &q);
            axpy(-a, y, &mut q);
            alpha.push(a);
        }
        if let Some((_, y, rho)) = self.pairs.back() {
            let gamma = 1.0 / (rho * dot(y, y));
            q.iter_mut().for_each(|v| *v *= gamma);
        }
        for ((s, y, rho), a) in self.pairs.iter().zip(alpha.iter().rev()) {
            let b = rho * dot(y, &q);
            axpy(a - b, s, &mut q);
        }
        q
    }
}

fn finite(f: f64, g: &[f64]) -> bool {
    f.is_finite() && g.iter().all(|v| v.is_finite())
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn norm(a: &[f64]) -> f64 {
    dot(a, a).sqrt()
}

fn inf_norm(a: &[f64]) -> f64 {
    a.iter().fold(0.0, |m, v| m.max(v.abs()))
}

fn axpy(a: f64, x: &[f64], y: &mut [f64]) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi += a * xi;
    }
}
