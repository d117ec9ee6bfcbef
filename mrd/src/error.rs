//! The numerical core's error type: one enum of plain data, so callers (the CLI, the
//! operators) match on one thing and the modules that raise it depend on nothing here.
//! The file formats keep their own error types ([`crate::data::DataError`],
//! [`crate::recipe::ConfigError`], [`crate::file::ModelFileError`]): their loaders return
//! them, and none of them is raised under a numerical computation.
use thiserror::Error;

/// Everything that can go wrong in the MRD crate.
#[derive(Debug, Error)]
pub enum Error {
    /// The optimiser was called with inputs it cannot work with.
    #[error("optimiser: {0}")]
    Optimize(#[from] OptimizeError),
    /// A GPy-exported initialisation (`init` of a golden JSON) does not parse.
    #[error("GPy init JSON: {0}")]
    InitJson(String),
    /// A matrix or vector does not have the shape its role requires.
    #[error("{what}: expected {expected_rows} x {expected_cols}, got {rows} x {cols}")]
    Shape {
        what: String,
        expected_rows: usize,
        expected_cols: usize,
        rows: usize,
        cols: usize,
    },
    /// Data or a parameter holds NaN or an infinity.
    #[error("{what} has a non-finite value at row {row}, column {col}")]
    NonFinite {
        what: String,
        row: usize,
        col: usize,
    },
    /// The views do not describe the same points.
    #[error("view {view} has {rows} rows but view 0 has {expected}")]
    RowMismatch {
        view: usize,
        rows: usize,
        expected: usize,
    },
    /// The sparse approximation needs at least as many data points as inducing points.
    #[error("{rows} data rows are fewer than the {inducing} inducing points")]
    TooFewRows { rows: usize, inducing: usize },
    /// An MRD needs at least one view (and a model at least one latent dimension).
    #[error("{0}")]
    Empty(&'static str),
    /// A parameter that must be positive (a variance, a lengthscale) is not.
    #[error("{what} must be positive and finite, got {value}")]
    NotPositive { what: String, value: f64 },
    /// A view index past the number of views.
    #[error("view {view} does not exist (the model has {views} views)")]
    NoSuchView { view: usize, views: usize },
    /// Cholesky failed even after GPy's jitter escalation (`jitchol`).
    #[error("{what} is not positive definite, even with jitter")]
    NotPositiveDefinite { what: &'static str },
    /// The bound or its gradient came out NaN/infinite (parameters far out of range).
    #[error("the bound is not finite at these parameters")]
    NonFiniteBound,
}

/// Why the optimiser could not run.
#[derive(Debug, Error, PartialEq)]
pub enum OptimizeError {
    #[error("x0 has {got} entries but the objective has {expected} variables")]
    DimensionMismatch { expected: usize, got: usize },
    #[error("the objective is not finite at the starting point (f = {f})")]
    NonFiniteStart { f: f64 },
    #[error("memory must be at least 1")]
    ZeroMemory,
}

/// The crate's result type.
pub type Result<T> = std::result::Result<T, Error>;
