//! The preprocessor's ports and params.
use msg::MsgType;
use operator::{positive, OperatorKind, Params, Port, Traits};
use serde::{Deserialize, Serialize};

/// Input `joints`.
pub const JOINTS: Port = Port::new("joints", MsgType::JointState);
/// Output `joint_state`.
pub const JOINT_STATE: Port = Port::new("joint_state", MsgType::JointState);

/// The `preprocessor` kind as dataflow.yaml names it.
pub static KIND: OperatorKind = OperatorKind::new::<PreprocessorParams>(
    "preprocessor",
    &[JOINTS],
    &[JOINT_STATE],
    Traits::COMPUTE,
);

#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct PreprocessorParams {
    /// Samples in the causal median filter (1 = pass-through).
    pub median_window: usize,
    /// Output rate, the control rate (Hz): the filtered stream resampled by a cubic spline.
    /// None: one output per input sample.
    pub rate_hz: Option<f64>,
}
impl Default for PreprocessorParams {
    fn default() -> Self {
        Self {
            median_window: 5,
            rate_hz: None,
        }
    }
}
impl Params for PreprocessorParams {
    fn check(&self) -> Result<(), (String, String)> {
        if self.median_window == 0 || self.median_window > 101 {
            return Err(("median_window".into(), "must be 1..=101".into()));
        }
        if let Some(r) = self.rate_hz {
            positive("rate_hz", r)?;
        }
        Ok(())
    }
}
