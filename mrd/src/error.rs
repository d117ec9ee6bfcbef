//! The crate's error type. One enum so callers (the CLI, the operators) match on one thing.
use thiserror::Error;

/// Everything that can go wrong in the MRD crate.
#[derive(Debug, Error)]
pub enum Error {
    /// The optimiser was called with inputs it cannot work with.
    #[error("optimiser: {0}")]
    Optimize(#[from] crate::optimize::OptimizeError),
}
