//! dressflow: a wheelchair and a dual-arm robot dress a person together, as a zenoh dataflow.
//!
//! The framework lives here: typed messages (`msg`), the operator catalog (`catalog`), the
//! graph file (`graph`), the operator runtime (`runtime`), the launcher (`launch`), recording
//! and replay (`record`, `replay`). The MRD math is its own crate (`dressflow-mrd`, imported
//! as `mrd`); each operator is its own crate under `operators/`.
pub mod catalog;
pub mod cli;
pub mod dataset;
pub mod graph;
pub mod launch;
pub mod model;
pub mod msg;
pub mod record;
pub mod replay;
pub mod runtime;
pub mod session;
pub mod signal;
pub mod swap;
pub mod synth;
pub mod whill;
