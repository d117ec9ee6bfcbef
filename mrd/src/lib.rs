//! Manifold Relevance Determination (Damianou et al. 2012) as GPy computes it.
//!
//! The module split mirrors GPy so each piece can be checked against its GPy counterpart:
//! `kern` (RBF-ARD), `psi` (psi statistics of q(X)), `vardtc` (the collapsed bound of one view
//! and its partial derivatives), `model` (the MRD: views sharing q(X) and Z, parameters,
//! transforms, fixing), `inference` (prediction, infer_newX, cross-view predictors),
//! `optimize` (L-BFGS-B as scipy runs it), `init` (GPy's initialisation), `train` (the
//! phased recipe), `file` (the model file).

#[macro_use]
mod simd;

pub mod data;
pub mod error;
pub mod file;
pub mod inference;
pub mod init;
pub mod kern;
pub mod matrix;
pub mod model;
pub mod optimize;
pub mod psi;
pub mod train;
pub mod vardtc;

pub use error::{Error, Result};
pub use matrix::Matrix;
pub use model::{Mrd, MrdParams, Param, ViewParams};
