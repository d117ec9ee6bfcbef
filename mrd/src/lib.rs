//! Manifold Relevance Determination (Damianou et al. 2012) as GPy computes it.
//!
//! The module split mirrors GPy so each piece can be checked against its GPy counterpart,
//! and imports run one way, lowest first: `simd` (the SIMD tiers and their dispatch; `cpuid`
//! hides AVX-512 from the whole process below that tier), `lanes`
//! (eight-lane blocks on any tier), `error`, `matrix`, `exp` (vectorised `exp`),
//! `kern` (RBF-ARD), `psi` (psi statistics of q(X) and their chain rule), `vardtc` (the
//! collapsed bound of one view), `posterior` (prediction from a view), `params` (the plain
//! parameter record), `logexp` (paramz's transform), `view` (one view's share of the bound),
//! `model` (the MRD: views sharing q(X) and Z, fixing, the optimiser's view), `inference`
//! (infer_newX), `cross_view` (predicting one view from another). `optimize` (L-BFGS-B as
//! scipy runs it) knows nothing of the model. On top: `data` (demonstration CSVs), `init`
//! (GPy's initialisation), `recipe` (the training recipe as data), `file` (the model file)
//! and `train` (the phased trainer).

#[macro_use]
pub mod simd;
pub mod cpuid;
mod lanes;

pub mod cross_view;
pub mod data;
pub mod error;
mod exp;
pub mod file;
pub mod inference;
pub mod init;
pub mod kern;
pub mod logexp;
pub mod matrix;
pub mod model;
pub mod optimize;
pub mod params;
pub mod posterior;
pub mod psi;
pub mod recipe;
pub mod train;
pub mod vardtc;
pub mod view;

pub use error::{Error, Result};
pub use matrix::Matrix;
pub use model::Mrd;
pub use params::{MrdParams, Param, ViewParams};
