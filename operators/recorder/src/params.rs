//! The recorder's params (it has no typed ports: it records every data key).
use operator::{OperatorKind, Params, StopStage, Traits};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// The `recorder` kind as dataflow.yaml names it.
pub static KIND: OperatorKind = OperatorKind::new::<RecorderParams>(
    "recorder",
    &[],
    &[],
    Traits {
        device: false,
        records_all: true,
        // Records everyone else's stop.
        stop: StopStage::Last,
    },
);

#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct RecorderParams {
    /// Folder for recordings (created if missing); files are named by start time.
    pub dir: PathBuf,
    /// Exact output file instead of a generated name in `dir`.
    pub file: Option<PathBuf>,
    /// Uncompressed bytes per chunk before it is written out.
    pub chunk_bytes: usize,
    /// A chunk is also written when its oldest message is this old (bounds loss on SIGKILL).
    pub flush_ms: u64,
}
impl Default for RecorderParams {
    fn default() -> Self {
        Self {
            dir: PathBuf::from("recordings"),
            file: None,
            chunk_bytes: 256 * 1024,
            flush_ms: 500,
        }
    }
}
impl Params for RecorderParams {
    fn check(&self) -> Result<(), (String, String)> {
        if self.chunk_bytes < 1024 {
            return Err(("chunk_bytes".into(), "must be ≥ 1024".into()));
        }
        Ok(())
    }
}
