//! The training recipe as plain data: what a config file (YAML) says and a model file's
//! header stores, and its checks. The published recipe of the HSI2020 authors (spec section
//! 10) is the default: joints and a 5x tiled WHILL column as two views, Q = 8 latent dims
//! (0-5 initialised from the joints' PCA, 6-7 from the WHILL view's), M = 100 inducing
//! points, kernel variances at var(Y_v) and noise at var(Y_v)/SNR, then four L-BFGS-B runs
//! that each fix a different set of kernel parameters. Unknown keys are refused so a typo
//! cannot silently fall back to a default. [`crate::train`] runs it.
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::model::FixedViews;
use crate::optimize::StopReason;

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
}

/// What one phase did, kept in the model file's header.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhaseReport {
    pub name: String,
    pub max_evaluations: usize,
    pub evaluations: usize,
    pub iterations: usize,
    pub stop: StopReason,
    /// The bound the phase ended at, as it optimised it (a frozen view counts as held).
    pub bound_after: f64,
    pub seconds: f64,
}
