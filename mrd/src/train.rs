//! The phased trainer: the recipe's ([`crate::recipe`]) training views, its starting model,
//! and its L-BFGS-B runs, each fixing a different set of kernel parameters.
use std::time::Instant;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::data::Demonstration;
use crate::error::{Error, Result};
use crate::init::Initialisation;
use crate::kern::Rbf;
use crate::matrix::Matrix;
use crate::model::Mrd;
use crate::optimize::{minimize, LbfgsbOptions, Objective};
use crate::params::{MrdParams, Param, ViewParams};
use crate::recipe::{PhaseReport, TrainConfig, ViewParam};

/// The recipe's procedural half, kept with the trainer so that the plain recipe (read by the
/// model file) needs neither the data loader nor a random generator.
impl TrainConfig {
    /// The two training views: the joints as they are, and the WHILL column tiled
    /// `whill_copies` times, each entry plus N(0, whill_noise_std^2) drawn from `seed`.
    pub fn views(&self, demo: &Demonstration, seed: u64) -> [Matrix; 2] {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ WHILL_NOISE_STREAM);
        let noise = Normal::new(0.0, self.whill_noise_std).expect("validated non-negative");
        let k = self.whill_copies;
        let data = demo
            .whill
            .iter()
            .flat_map(|&w| std::iter::repeat_n(w, k))
            .map(|w| w + noise.sample(&mut rng))
            .collect();
        let whill = Matrix::new(demo.whill.len(), k, data).expect("N * copies entries");
        [demo.joints.clone(), whill]
    }
}

/// Separates the WHILL-noise random stream from the initialisation's for the same seed.
const WHILL_NOISE_STREAM: u64 = 0x5748_494c_4c00_0001;

/// Population variance of all entries (numpy's `Y.var()`), which sets the starting kernel
/// variance and, divided by the SNR, the starting noise.
pub fn variance_of_entries(y: &Matrix) -> f64 {
    let n = y.data().len() as f64;
    let mean = y.data().iter().sum::<f64>() / n;
    y.data().iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n
}

/// Where training is, reported after every evaluation.
#[derive(Debug, Clone, Copy)]
pub struct Progress<'a> {
    /// 0-based phase index and the number of phases.
    pub phase: usize,
    pub phases: usize,
    pub phase_name: &'a str,
    /// Evaluations so far in this phase, and the phase's budget.
    pub evaluation: usize,
    pub max_evaluations: usize,
    /// The bound at this evaluation (`-inf` if the evaluation failed).
    pub bound: f64,
}

/// A trained model and what each phase did.
#[derive(Debug, Clone)]
pub struct Trained {
    pub model: Mrd,
    pub phases: Vec<PhaseReport>,
    /// The bound at the final parameters.
    pub bound: f64,
}

/// The model at the recipe's start: q(X), Z and lengthscales from `init`, each view's kernel
/// variance at var(Y_v) and noise at var(Y_v) / snr[v] (the SNR trick of spec 5.3).
pub fn initial_model(
    config: &TrainConfig,
    views: &[Matrix; 2],
    init: &Initialisation,
) -> Result<Mrd> {
    let views = views
        .iter()
        .zip(&config.snr)
        .map(|(y, snr)| {
            let var = variance_of_entries(y);
            Ok(ViewParams {
                y: y.clone(),
                kernel: Rbf::new(var, init.lengthscale.clone())?,
                noise_variance: var / snr,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    Mrd::new(MrdParams {
        mu: init.mu.clone(),
        s: init.s.clone(),
        z: init.z.clone(),
        views,
    })
}

/// Runs the recipe's phases on `model`, each a fresh L-BFGS-B run as paramz's `m.optimize`.
pub fn train(
    config: &TrainConfig,
    mut model: Mrd,
    progress: &mut dyn FnMut(&Progress),
) -> Result<Trained> {
    let mut reports = Vec::with_capacity(config.phases.len());
    let mode = model.fixed_views();
    model.set_fixed_views(config.fixed_views);
    for (k, phase) in config.phases.iter().enumerate() {
        for v in 0..model.num_views() {
            model.set_view_fixed(v, false)?;
        }
        for f in &phase.fixed {
            for p in &f.params {
                let param = match p {
                    ViewParam::Variance => Param::KernelVariance(f.view),
                    ViewParam::Lengthscale => Param::Lengthscale(f.view),
                    ViewParam::Noise => Param::NoiseVariance(f.view),
                };
                model.set_fixed(param, true)?;
            }
        }
        let started = Instant::now();
        let x0 = model.optimizer_array();
        let mut guarded = Guarded {
            model: &mut model,
            failures: 0,
            evaluations: 0,
            report: &mut |evaluation, bound| {
                progress(&Progress {
                    phase: k,
                    phases: config.phases.len(),
                    phase_name: &phase.name,
                    evaluation,
                    max_evaluations: phase.max_evaluations,
                    bound,
                })
            },
        };
        let min = minimize(
            &mut guarded,
            &x0,
            &LbfgsbOptions::gpy(phase.max_evaluations),
        )?;
        // The model holds the last point evaluated, which may be a rejected line-search trial.
        model.set_optimizer_array(&min.x)?;
        let report = PhaseReport {
            name: phase.name.clone(),
            max_evaluations: phase.max_evaluations,
            evaluations: min.evaluations,
            iterations: min.iterations,
            stop: min.stop,
            bound_after: -min.f,
            seconds: started.elapsed().as_secs_f64(),
        };
        tracing::info!(phase = %report.name, evaluations = report.evaluations, bound = report.bound_after, stop = ?report.stop, "phase done");
        reports.push(report);
    }
    for v in 0..model.num_views() {
        model.set_view_fixed(v, false)?;
    }
    model.set_fixed_views(mode);
    let bound = model.evaluation()?.bound;
    Ok(Trained {
        model,
        phases: reports,
        bound,
    })
}

/// paramz's failure handling (`Model._objective_grads`): an evaluation that fails numerically
/// (Cholesky, a parameter out of range) counts as f = +inf so the line search backs off, up to
/// 10 failures in a row; then the error is raised.
struct Guarded<'a> {
    model: &'a mut Mrd,
    failures: usize,
    evaluations: usize,
    report: &'a mut dyn FnMut(usize, f64),
}

const ALLOWED_FAILURES: usize = 10;

impl Objective for Guarded<'_> {
    fn dim(&self) -> usize {
        self.model.dim()
    }

    fn evaluate(&mut self, x: &[f64], grad: &mut [f64]) -> Result<f64> {
        self.evaluations += 1;
        match self.model.evaluate(x, grad) {
            Ok(f) => {
                self.failures = 0;
                (self.report)(self.evaluations, -f);
                Ok(f)
            }
            Err(
                e @ (Error::NotPositiveDefinite { .. }
                | Error::NotPositive { .. }
                | Error::NonFinite { .. }
                | Error::NonFiniteBound),
            ) if self.failures < ALLOWED_FAILURES => {
                self.failures += 1;
                tracing::debug!(error = %e, "evaluation failed; treated as +inf");
                grad.iter_mut().for_each(|g| *g = 0.0);
                (self.report)(self.evaluations, f64::NEG_INFINITY);
                Ok(f64::INFINITY)
            }
            Err(e) => Err(e),
        }
    }
}
