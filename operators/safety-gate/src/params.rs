//! The safety gate's ports and params.
use msg::MsgType;
use operator::{positive, OperatorKind, Params, Port, Traits};
use serde::{Deserialize, Serialize};

/// Input `joints`.
pub const JOINTS: Port = Port::new("joints", MsgType::JointState);
/// Input `prediction`.
pub const PREDICTION: Port = Port::new("prediction", MsgType::WheelchairPrediction);
/// Input `arm_command`.
pub const ARM_COMMAND_IN: Port = Port::new("arm_command", MsgType::JointCommand);
/// Input `wheelchair_state`.
pub const WHEELCHAIR_STATE: Port = Port::new("wheelchair_state", MsgType::WheelchairState);
/// Input `control`.
pub const CONTROL: Port = Port::new("control", MsgType::Control);
/// Input `trajectory`.
pub const TRAJECTORY: Port = Port::new("trajectory", MsgType::LatentPoint);
/// Output `wheelchair_command`.
pub const WHEELCHAIR_COMMAND: Port = Port::new("wheelchair_command", MsgType::WheelchairCommand);
/// Output `arm_command`.
pub const ARM_COMMAND: Port = Port::new("arm_command", MsgType::JointCommand);
/// Output `status`.
pub const STATUS: Port = Port::new("status", MsgType::SafetyStatus);

/// The `safety-gate` kind as dataflow.yaml names it.
pub static KIND: OperatorKind = OperatorKind::new::<SafetyGateParams>(
    "safety-gate",
    &[
        JOINTS,
        PREDICTION,
        ARM_COMMAND_IN,
        WHEELCHAIR_STATE,
        CONTROL,
        TRAJECTORY,
    ],
    &[WHEELCHAIR_COMMAND, ARM_COMMAND, STATUS],
    Traits::COMPUTE,
);

#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct SafetyGateParams {
    /// Largest forward tilt ever commanded (0..=100).
    pub max_forward: i8,
    /// Largest change of the forward command per second.
    pub slew_per_s: f64,
    /// Inputs older than this (by stamps) stop the chair.
    pub stale_ms: u64,
    /// Predictions with a larger variance stop the chair.
    pub max_variance: f64,
    /// The chair is stopped before it comes closer than this to the robot base (m).
    pub clearance_m: f64,
    /// Once stopped there, it may move again only when its stop would end this much further
    /// out (m): the chair does not creep up on the clearance.
    pub clearance_release_m: f64,
    /// Braking the gate assumes when it predicts where a stop would end (m/s²).
    pub braking_mps2: f64,
    /// The chair's acceleration limit: how much faster it may be by the next decision (m/s²).
    pub accel_mps2: f64,
    /// The chair's largest speed under `max_forward` (its calibration's speed per unit × (1 +
    /// error) × `max_forward`), m/s: how fast the projection lets it get. Unset: no limit.
    pub max_speed_mps: Option<f64>,
    /// The chair's largest reaction delay to a command (its calibration's `delay_max_s`): a
    /// stop takes effect that much after the decision, so the projection looks that much
    /// further ahead.
    pub reaction_ms: u64,
    /// Control period of the command output.
    pub rate_hz: f64,
    /// Move the chair only while the latent sampler reports the trajectory playing (input
    /// `trajectory`): no motion while the arms home, pause or have finished.
    pub require_trajectory: bool,
}
impl Default for SafetyGateParams {
    fn default() -> Self {
        Self {
            max_forward: 15,
            slew_per_s: 20.0,
            stale_ms: 200,
            max_variance: 25.0,
            clearance_m: 0.35,
            clearance_release_m: 0.05,
            braking_mps2: 0.5,
            accel_mps2: 0.5,
            max_speed_mps: None,
            reaction_ms: 0,
            rate_hz: 20.0,
            require_trajectory: true,
        }
    }
}
impl SafetyGateParams {
    /// How far a chair moving at `v` may still roll if the decision to stop it takes effect
    /// only `h` seconds from when `v` was measured: accelerating at the limit until then (the
    /// last command may have asked for more), then braking.
    ///
    /// With `max_speed_mps` it accelerates only up to that speed (or `v`, if faster).
    pub fn worst_case_travel(&self, v: f64, h: f64) -> f64 {
        let a = self.accel_mps2;
        let cap = self.max_speed_mps.unwrap_or(f64::INFINITY).max(v);
        let accelerating = ((cap - v) / a).min(h);
        let v_then = v + a * accelerating;
        v * accelerating
            + 0.5 * a * accelerating * accelerating
            + v_then * (h - accelerating)
            + v_then * v_then / (2.0 * self.braking_mps2)
    }
}
impl Params for SafetyGateParams {
    fn check(&self) -> Result<(), (String, String)> {
        if !(0..=100).contains(&self.max_forward) {
            return Err(("max_forward".into(), "must be within 0..=100".into()));
        }
        positive("slew_per_s", self.slew_per_s)?;
        positive("max_variance", self.max_variance)?;
        positive("rate_hz", self.rate_hz)?;
        positive("braking_mps2", self.braking_mps2)?;
        positive("accel_mps2", self.accel_mps2)?;
        if let Some(v) = self.max_speed_mps {
            positive("max_speed_mps", v)?;
        }
        for (name, v) in [
            ("clearance_m", self.clearance_m),
            ("clearance_release_m", self.clearance_release_m),
        ] {
            if !(v >= 0.0 && v.is_finite()) {
                return Err((name.into(), "must be ≥ 0".into()));
            }
        }
        if self.stale_ms == 0 {
            return Err(("stale_ms".into(), "must be > 0".into()));
        }
        Ok(())
    }
}
