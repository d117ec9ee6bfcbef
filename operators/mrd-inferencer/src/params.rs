//! The MRD inferencer's ports and params.
use msg::MsgType;
use msg::PredictionMethod;
use operator::{OperatorKind, Params, Port, Traits};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
/// Input `joints`.
pub const JOINTS: Port = Port::new("joints", MsgType::JointState);
/// Output `prediction`.
pub const PREDICTION: Port = Port::new("prediction", MsgType::WheelchairPrediction);

/// The `mrd-inferencer` kind as dataflow.yaml names it.
pub static KIND: OperatorKind = OperatorKind::new::<MrdInferencerParams>(
    "mrd-inferencer",
    &[JOINTS],
    &[PREDICTION],
    Traits::COMPUTE,
);

#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct MrdInferencerParams {
    pub model: PathBuf,
    pub method: PredictionMethod,
    /// `paper`: start each infer_newX from the previous sample's solution and optimiser
    /// curvature (false: from the nearest training row, as GPy's offline evaluation does).
    pub warm_start: bool,
}
impl Default for MrdInferencerParams {
    fn default() -> Self {
        Self {
            model: PathBuf::from("models/demo.mrd"),
            method: PredictionMethod::Paper,
            warm_start: true,
        }
    }
}
impl Params for MrdInferencerParams {
    /// `teleop` names a person's input (the teleop operator), which no model can produce.
    fn check(&self) -> Result<(), (String, String)> {
        if self.method == PredictionMethod::Teleop {
            return Err((
                "method".into(),
                "`teleop` is a person's input through the teleop operator, not a model: use `paper` or `nn`".into(),
            ));
        }
        Ok(())
    }
}
