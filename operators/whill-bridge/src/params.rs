//! The WHILL bridge's ports and params.
use msg::MsgType;
use operator::{positive, OperatorKind, Params, Port, StopStage, Traits};
use serde::{Deserialize, Serialize};

/// Input `command`.
pub const COMMAND: Port = Port::new("command", MsgType::WheelchairCommand);
/// Input `range`: a distance to the robot measured by a sensor the lab mounts (optional).
pub const RANGE: Port = Port::new("range", MsgType::Range);
/// Output `state`.
pub const STATE: Port = Port::new("state", MsgType::WheelchairState);

/// The `whill-bridge` kind as dataflow.yaml names it.
pub static KIND: OperatorKind = OperatorKind::new::<WhillBridgeParams>(
    "whill-bridge",
    &[COMMAND, RANGE],
    &[STATE],
    Traits {
        // Its stop commands the chair to zero: before anything else goes.
        stop: StopStage::First,
        ..Traits::DEVICE
    },
);

/// Which WHILL the bridge drives.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum Backend {
    /// Built-in simulated chair (the graph's clock should be `sim`).
    #[default]
    Sim,
    /// WHILL Model CK over a serial port.
    Serial,
}

#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct WhillBridgeParams {
    pub backend: Backend,
    /// Wheelchair-state publication rate (and the command watchdog's resolution).
    pub rate_hz: f64,
    /// Distance from the chair's front to the robot base at start (m), as the person setting up
    /// measured it. Backend sim: the simulated world's, 1.0 when unset. Backend serial: without
    /// it the distance is unknown and the bridge holds the chair.
    pub start_distance_m: Option<f64>,
    /// The chair's calibration file (`dressflow whill calibrate`), relative to the graph file:
    /// the speed model the distance is dead-reckoned with. Backend serial: without it the
    /// bridge holds the chair. Backend sim: the distance published is dead-reckoned with it,
    /// and the simulated chair's true speed is off by `sim_speed_error`.
    pub calibration: Option<String>,
    /// Backend sim with a calibration: the simulated chair's true speed relative to the
    /// calibrated one (0.1: 10 % faster); keep it within the calibration's bound.
    pub sim_speed_error: f64,
    /// Backend sim with a calibration: a simulated range sensor reads the true distance at
    /// every tick, as input `range` would.
    pub sim_range_sensor: bool,
    /// Range readings (input `range`) older than this are ignored, as are readings outside
    /// the sensor's own range; a usable one can only lower the distance published.
    pub range_stale_ms: u64,
    /// Simulated distance at which the chair (its occupant's knees) hits the robot base and
    /// stops dead (m): what the gate's clearance exists to prevent.
    pub collision_distance_m: f64,
    /// Simulated speed at full forward tilt (100), m/s (the WHILL's slowest speed mode; the
    /// demonstrations' tilts of 0..~10 then roll the chair a few centimetres per second).
    pub max_speed_mps: f64,
    /// Simulated acceleration limit, m/s².
    pub max_accel_mps2: f64,
    /// Serial device of the USB-RS232 adapter (backend serial), e.g. /dev/ttyUSB0.
    pub port: Option<String>,
    /// Serial speed; the WHILL speaks 38400.
    pub baud: u32,
    /// 2 as in the WHILL manual and whillpy; 1 as the official drivers' default.
    pub stop_bits: u8,
    /// Switch the chair off at shutdown (it is always stopped and handed back to the user).
    pub power_off_at_shutdown: bool,
    /// The node whose wheelchair commands are obeyed; commands from any other are dropped.
    pub gate: String,
}
impl Default for WhillBridgeParams {
    fn default() -> Self {
        Self {
            backend: Backend::Sim,
            rate_hz: 50.0,
            start_distance_m: None,
            calibration: None,
            sim_speed_error: 0.0,
            sim_range_sensor: false,
            range_stale_ms: 200,
            collision_distance_m: 0.15,
            max_speed_mps: 0.5,
            max_accel_mps2: 0.5,
            port: None,
            baud: 38400,
            stop_bits: 2,
            power_off_at_shutdown: false,
            gate: "safety-gate".into(),
        }
    }
}
impl Params for WhillBridgeParams {
    fn check(&self) -> Result<(), (String, String)> {
        if self.backend == Backend::Serial && self.port.as_deref().is_none_or(str::is_empty) {
            return Err((
                "port".into(),
                "backend serial needs the serial device, e.g. `port: /dev/ttyUSB0`".into(),
            ));
        }
        if !whill::serial::SUPPORTED_BAUDS.contains(&self.baud) {
            return Err((
                "baud".into(),
                format!(
                    "must be one of {:?} (the WHILL speaks 38400)",
                    whill::serial::SUPPORTED_BAUDS
                ),
            ));
        }
        if !(1..=2).contains(&self.stop_bits) {
            return Err(("stop_bits".into(), "must be 1 or 2".into()));
        }
        if self
            .start_distance_m
            .is_some_and(|d| !(d.is_finite() && d > 0.0))
        {
            return Err((
                "start_distance_m".into(),
                "must be a positive distance in m".into(),
            ));
        }
        if !(self.sim_speed_error.is_finite() && self.sim_speed_error.abs() < 1.0) {
            return Err((
                "sim_speed_error".into(),
                "must be a fraction within -1..1".into(),
            ));
        }
        if self.gate.is_empty() {
            return Err(("gate".into(), "must name the safety gate's node id".into()));
        }
        positive("rate_hz", self.rate_hz)?;
        positive("max_speed_mps", self.max_speed_mps)?;
        positive("max_accel_mps2", self.max_accel_mps2)
    }
}
