//! The dressing session's own pieces, above the operators: the catalog of the kinds dressflow
//! ships, demonstrations as recordings, the synthetic demonstrator, and the run monitor that
//! summarises a dressing run.
pub mod catalog;
pub mod dataset;
pub mod progress;
pub mod run;
pub mod synth;
