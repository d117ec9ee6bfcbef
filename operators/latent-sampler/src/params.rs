//! The latent sampler's ports and params.
use msg::MsgType;
use operator::{positive, OperatorKind, Params, Port, Traits};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
/// Input `control`.
pub const CONTROL: Port = Port::new("control", MsgType::Control);
/// Output `joint_command`.
pub const JOINT_COMMAND: Port = Port::new("joint_command", MsgType::JointCommand);
/// Output `latent`.
pub const LATENT: Port = Port::new("latent", MsgType::LatentPoint);

/// The `latent-sampler` kind as dataflow.yaml names it.
pub static KIND: OperatorKind = OperatorKind::new::<LatentSamplerParams>(
    "latent-sampler",
    &[CONTROL],
    &[JOINT_COMMAND, LATENT],
    Traits::COMPUTE,
);

#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct LatentSamplerParams {
    /// The MRD model whose latent trajectory is played.
    pub model: PathBuf,
    /// Length of the played trajectory (s).
    pub duration_s: f64,
    /// Command rate (≥ 10 Hz keeps Baxter's 0.2 s command timeout from firing).
    pub rate_hz: f64,
    /// Latent dims that follow the training trajectory; the others stay at their training
    /// mean. Default: the dims relevant to the joints (shared ones, as the authors play, and
    /// joint-private ones).
    pub dims: Option<Vec<usize>>,
    /// Moving-average window (training rows) that smooths the trajectory.
    pub smoothing: usize,
    /// Time spent moving to the trajectory's first pose before playing it (s).
    pub home_s: f64,
}
impl Default for LatentSamplerParams {
    fn default() -> Self {
        Self {
            model: PathBuf::from("models/demo.mrd"),
            duration_s: 40.0,
            rate_hz: 10.0,
            dims: None,
            smoothing: 5,
            home_s: 4.0,
        }
    }
}
impl Params for LatentSamplerParams {
    fn check(&self) -> Result<(), (String, String)> {
        positive("duration_s", self.duration_s)?;
        positive("rate_hz", self.rate_hz)?;
        if !(self.home_s >= 0.0 && self.home_s.is_finite()) {
            return Err(("home_s".into(), "must be ≥ 0".into()));
        }
        if self.smoothing == 0 {
            return Err(("smoothing".into(), "must be ≥ 1".into()));
        }
        Ok(())
    }
}
