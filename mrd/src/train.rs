//! The training recipe as data, and the phased trainer.
//!
//! The recipe of the HSI2020 authors (spec section 10) is the default: joints and a 5x tiled
//! WHILL column as two views, Q = 8 latent dims (0-5 initialised from the joints' PCA, 6-7 from
//! the WHILL view's), M = 100 inducing points, kernel variances at var(Y_v) and noise at
//! var(Y_v)/SNR, then four L-BFGS-B runs that each fix a different set of kernel parameters.
//! A config file (YAML) can change any of it; unknown keys are refused so a typo cannot
//! silently fall back to a default.
use std::path::{Path, PathBuf};
use std::time::Instant;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::data::Demonstration;
use crate::error::{Error, Result};
use crate::init::Initialisation;
use crate::kern::Rbf;
use crate::matrix::Matrix;
use crate::model::{FixedViews, Mrd, MrdParams, Param, ViewParams};
use crate::optimize::{minimize, LbfgsbOptions, Objective};

/// A view's kernel or noise parameter that a phase can hold fixed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ViewParam {
    /// The RBF signal variance.
    Variance,
    /// All Q RBF lengthscales.
    Lengthscale,
    /// The Gaussian noise variance.
    Noise,
}

/// Parameters of one view held fixed during a phase.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Fixed {
    pub view: usize,
    pub params: Vec<ViewParam>,
}

/// One fresh L-BFGS-B run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Phase {
    pub name: String,
    /// GPy's `max_iters`: the evaluation budget (see [`crate::optimize::LbfgsbOptions::gpy`]).
    pub max_evaluations: usize,
    /// What stays at its current value; everything else (q(X), Z included) is optimised.
    #[serde(default)]
    pub fixed: Vec<Fixed>,
}

/// The whole recipe. `Default` is the published one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Latent dims initialised from each view's PCA, in view order (sum = Q).
    pub latent_blocks: Vec<usize>,
    /// Number of inducing points M.
    pub inducing: usize,
    /// Per view: the starting noise is var(Y_v) / snr[v] (and the kernel variance var(Y_v)).
    pub snr: Vec<f64>,
    /// The WHILL column is repeated this many times as the second view, each copy with its own
    /// noise, so the two views are not 14 against 1 columns.
    pub whill_copies: usize,
    /// Standard deviation of the noise added to each WHILL copy.
    pub whill_noise_std: f64,
    pub phases: Vec<Phase>,
    /// How a phase evaluates a view whose kernel and noise it fixes: `refreshed` (the
    /// default) at every evaluation, so every phase optimises the exact bound; `frozen` as
    /// GPy's paramz does, once at the phase's start and then held while q(X) and Z move
    /// ([`FixedViews::Frozen`]), to retrace GPy's training of the recipe.
    pub fixed_views: FixedViews,
    /// How recordings become training rows (`dressflow train REC.mcap`).
    pub preprocess: Preprocess,
}

/// The preprocessor's offline path: the live causal median filter, then cubic resampling of
/// each recording to `samples` rows (the HSI2020 data were prepared the same way).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Preprocess {
    pub median_window: usize,
    pub samples: usize,
}

impl Default for Preprocess {
    fn default() -> Self {
        Self {
            median_window: 5,
            samples: 200,
        }
    }
}

impl Default for TrainConfig {
    fn default() -> Self {
        let all = vec![
            ViewParam::Variance,
            ViewParam::Lengthscale,
            ViewParam::Noise,
        ];
        let scale = vec![ViewParam::Variance, ViewParam::Noise];
        let phase = |name: &str, max_evaluations, fixed| Phase {
            name: name.into(),
            max_evaluations,
            fixed,
        };
        Self {
            latent_blocks: vec![6, 2],
            inducing: 100,
            snr: vec![100.0, 50.0],
            whill_copies: 5,
            whill_noise_std: 1e-4,
            phases: vec![
                phase(
                    "snr_fixed",
                    6,
                    vec![
                        Fixed {
                            view: 0,
                            params: scale.clone(),
                        },
                        Fixed {
                            view: 1,
                            params: scale.clone(),
                        },
                    ],
                ),
                phase(
                    "view0_only",
                    200,
                    vec![
                        Fixed {
                            view: 0,
                            params: scale.clone(),
                        },
                        Fixed {
                            view: 1,
                            params: all.clone(),
                        },
                    ],
                ),
                phase(
                    "view1_only",
                    200,
                    vec![
                        Fixed {
                            view: 0,
                            params: all,
                        },
                        Fixed {
                            view: 1,
                            params: scale,
                        },
                    ],
                ),
                phase("free", 200, vec![]),
            ],
            fixed_views: FixedViews::Refreshed,
            preprocess: Preprocess::default(),
        }
    }
}

/// A recipe that cannot be used.
#[derive(Debug, Error)]
pub enum ConfigError {
    #[error("cannot read config {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("config {path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("config: {0}")]
    Invalid(String),
}

impl TrainConfig {
    /// Reads a YAML recipe; keys not given keep the published recipe's values.
    pub fn from_yaml_file(path: &Path) -> std::result::Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.to_owned(),
            source,
        })?;
        let config: Self = serde_yaml::from_str(&text).map_err(|e| ConfigError::Parse {
            path: path.to_owned(),
            message: e.to_string(),
        })?;
        config.validate()?;
        Ok(config)
    }

    /// Checks what serde cannot: the recipe is for two views (joints, WHILL) and consistent.
    pub fn validate(&self) -> std::result::Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));
        if self.latent_blocks.len() != 2 || self.snr.len() != 2 {
            return bad("latent_blocks and snr need one entry per view (joints, whill)".into());
        }
        if self.latent_blocks.contains(&0) {
            return bad("every view needs at least one latent dimension in latent_blocks".into());
        }
        if self.whill_copies == 0 || self.latent_blocks[1] > self.whill_copies {
            return bad(format!(
                "whill_copies ({}) must be at least latent_blocks[1] ({}): PCA of a view gives at most one dim per column",
                self.whill_copies, self.latent_blocks[1]
            ));
        }
        if self.inducing == 0 {
            return bad("inducing must be at least 1".into());
        }
        if self.snr.iter().any(|s| !(s.is_finite() && *s > 0.0))
            || !(self.whill_noise_std.is_finite() && self.whill_noise_std >= 0.0)
        {
            return bad("snr must be positive and whill_noise_std non-negative".into());
        }
        for p in &self.phases {
            if let Some(f) = p.fixed.iter().find(|f| f.view >= 2) {
                return bad(format!(
                    "phase {}: view {} does not exist (views are 0 and 1)",
                    p.name, f.view
                ));
            }
        }
        Ok(())
    }

    /// Q.
    pub fn latent_dims(&self) -> usize {
        self.latent_blocks.iter().sum()
    }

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

/// What one phase did, kept in the model file's header.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhaseReport {
    pub name: String,
    pub max_evaluations: usize,
    pub evaluations: usize,
    pub iterations: usize,
    pub stop: crate::optimize::StopReason,
    /// The bound the phase ended at, as it optimised it (a frozen view counts as held).
    pub bound_after: f64,
    pub seconds: f64,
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
