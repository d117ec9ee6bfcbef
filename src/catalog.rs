//! The operator kinds dressflow knows: their typed ports and typed params.
//!
//! The catalog lives in the framework (not in each operator crate) so that `dressflow validate`
//! can check a graph without building or starting any operator, and so that the operator
//! crates and the framework agree on one definition of every param.
use crate::msg::MsgType;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Params of an operator kind: deserialised from the node's `params`, unknown keys refused.
pub trait Params: DeserializeOwned + Default {
    /// Checks beyond types (ranges, combinations). Returns (param name, problem).
    fn check(&self) -> Result<(), (String, String)> {
        Ok(())
    }
}

/// Ports and params of one operator kind.
pub struct OperatorKind {
    pub name: &'static str,
    pub inputs: &'static [(&'static str, MsgType)],
    pub outputs: &'static [(&'static str, MsgType)],
    /// Subscribes to every key of the graph instead of typed inputs (the recorder).
    pub records_all: bool,
    check_params: fn(&serde_yaml::Value) -> Result<(), ParamError>,
}

/// A param problem, with the dotted path of the offending param inside `params`.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamError {
    pub path: String,
    pub message: String,
}

impl OperatorKind {
    pub fn input(&self, port: &str) -> Option<MsgType> {
        self.inputs
            .iter()
            .find(|(n, _)| *n == port)
            .map(|(_, t)| *t)
    }
    pub fn output(&self, port: &str) -> Option<MsgType> {
        self.outputs
            .iter()
            .find(|(n, _)| *n == port)
            .map(|(_, t)| *t)
    }
    pub fn check_params(&self, params: &serde_yaml::Value) -> Result<(), ParamError> {
        (self.check_params)(params)
    }
    /// The binary that implements this kind, looked up beside `dressflow` and on PATH.
    pub fn binary_name(&self) -> String {
        format!("dressflow-{}", self.name)
    }
}

/// Deserialises params (null = all defaults), reporting the path of the first bad one.
pub fn parse_params<P: Params>(value: &serde_yaml::Value) -> Result<P, ParamError> {
    if value.is_null() {
        let p = P::default();
        return p
            .check()
            .map(|()| p)
            .map_err(|(path, message)| ParamError { path, message });
    }
    let p: P = serde_path_to_error::deserialize(value.clone()).map_err(|e| {
        let path = e.path().to_string();
        ParamError {
            path: if path == "." { String::new() } else { path },
            message: e.into_inner().to_string(),
        }
    })?;
    p.check()
        .map_err(|(path, message)| ParamError { path, message })?;
    Ok(p)
}

fn checker<P: Params>(v: &serde_yaml::Value) -> Result<(), ParamError> {
    parse_params::<P>(v).map(|_| ())
}

fn positive(name: &str, v: f64) -> Result<(), (String, String)> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err((name.into(), format!("must be a positive number, got {v}")))
    }
}

/// Which implementation a device bridge drives.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum Backend {
    /// Built-in simulator (the graph's clock should be `sim`).
    #[default]
    Sim,
    /// Baxter over a ROS 1 master.
    Ros1,
    /// WHILL Model CK over a serial port.
    Serial,
}

#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct BaxterBridgeParams {
    pub backend: Backend,
    /// Joint-state publication rate.
    pub rate_hz: f64,
    /// Standard deviation of simulated sensor noise (rad).
    pub noise_std: f64,
    pub seed: u64,
    /// ros1: the master, e.g. `http://baxter.local:11311` (default: env ROS_MASTER_URI).
    pub ros_master_uri: Option<String>,
    /// ros1: this machine's IPv4 address as the robot reaches it (default: env ROS_IP).
    pub ros_ip: Option<String>,
    /// ros1: how often the latest command is republished; Baxter drops a command after 0.2 s.
    pub command_rate_hz: f64,
    /// ros1: a command older than this is no longer republished, so the arm holds its pose.
    pub command_hold_ms: u64,
    /// ros1: Baxter's joint speed ratio (0..=1) set on every connection; none keeps the robot's.
    pub speed_ratio: Option<f64>,
}
impl Default for BaxterBridgeParams {
    fn default() -> Self {
        Self {
            backend: Backend::Sim,
            rate_hz: 100.0,
            noise_std: 0.0005,
            seed: 1,
            ros_master_uri: None,
            ros_ip: None,
            command_rate_hz: 50.0,
            command_hold_ms: 200,
            speed_ratio: None,
        }
    }
}
impl Params for BaxterBridgeParams {
    fn check(&self) -> Result<(), (String, String)> {
        if self.backend == Backend::Serial {
            return Err((
                "backend".into(),
                "Baxter has no serial backend: use sim or ros1".into(),
            ));
        }
        positive("rate_hz", self.rate_hz)?;
        if !(self.noise_std >= 0.0 && self.noise_std.is_finite()) {
            return Err(("noise_std".into(), "must be ≥ 0".into()));
        }
        if let Some(uri) = &self.ros_master_uri {
            check_master_uri(uri).map_err(|m| ("ros_master_uri".to_string(), m))?;
        }
        if let Some(ip) = &self.ros_ip {
            if ip.parse::<std::net::Ipv4Addr>().is_err() {
                return Err((
                    "ros_ip".into(),
                    format!("must be an IPv4 address such as 192.168.1.10, got `{ip}`"),
                ));
            }
        }
        if !(self.command_rate_hz.is_finite() && self.command_rate_hz >= 10.0) {
            return Err((
                "command_rate_hz".into(),
                format!(
                    "must be ≥ 10 (Baxter drops commands older than 0.2 s), got {}",
                    self.command_rate_hz
                ),
            ));
        }
        if self.command_hold_ms == 0 {
            return Err(("command_hold_ms".into(), "must be > 0".into()));
        }
        if let Some(r) = self.speed_ratio {
            if !(0.0..=1.0).contains(&r) {
                return Err((
                    "speed_ratio".into(),
                    format!("must be within 0..=1, got {r}"),
                ));
            }
        }
        Ok(())
    }
}

/// A ROS master URI as ROS expects it: `http://HOST:PORT`.
pub fn check_master_uri(uri: &str) -> Result<(), String> {
    let port = uri
        .strip_prefix("http://")
        .and_then(|rest| rest.trim_end_matches('/').rsplit_once(':'))
        .filter(|(host, _)| !host.is_empty())
        .map(|(_, port)| port);
    match port.map(str::parse::<u16>) {
        Some(Ok(_)) => Ok(()),
        _ => Err(format!(
            "must look like http://HOST:PORT (e.g. http://baxter.local:11311), got `{uri}`"
        )),
    }
}

#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct WhillBridgeParams {
    pub backend: Backend,
    /// Wheelchair-state publication rate (and the command watchdog's resolution).
    pub rate_hz: f64,
    /// Simulated distance from the chair's front to the robot base at start (m).
    pub start_distance_m: f64,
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
            start_distance_m: 1.0,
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
        if self.backend == Backend::Ros1 {
            return Err((
                "backend".into(),
                "the WHILL has no ros1 backend: use sim or serial".into(),
            ));
        }
        if self.backend == Backend::Serial && self.port.as_deref().is_none_or(str::is_empty) {
            return Err((
                "port".into(),
                "backend serial needs the serial device, e.g. `port: /dev/ttyUSB0`".into(),
            ));
        }
        if !crate::whill::serial::SUPPORTED_BAUDS.contains(&self.baud) {
            return Err((
                "baud".into(),
                format!(
                    "must be one of {:?} (the WHILL speaks 38400)",
                    crate::whill::serial::SUPPORTED_BAUDS
                ),
            ));
        }
        if !(1..=2).contains(&self.stop_bits) {
            return Err(("stop_bits".into(), "must be 1 or 2".into()));
        }
        if self.gate.is_empty() {
            return Err(("gate".into(), "must name the safety gate's node id".into()));
        }
        positive("rate_hz", self.rate_hz)?;
        positive("max_speed_mps", self.max_speed_mps)?;
        positive("max_accel_mps2", self.max_accel_mps2)
    }
}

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

#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    #[default]
    Paper,
    Nn,
}

#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct MrdInferencerParams {
    pub model: PathBuf,
    pub method: Method,
    /// `paper`: start each infer_newX from the previous sample's solution and optimiser
    /// curvature (false: from the nearest training row, as GPy's offline evaluation does).
    pub warm_start: bool,
}
impl Default for MrdInferencerParams {
    fn default() -> Self {
        Self {
            model: PathBuf::from("models/demo.mrd"),
            method: Method::Paper,
            warm_start: true,
        }
    }
}
impl Params for MrdInferencerParams {}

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
            rate_hz: 20.0,
            require_trajectory: true,
        }
    }
}
impl SafetyGateParams {
    /// How far a chair moving at `v` may still roll if the decision to stop it takes effect
    /// only `h` seconds from when `v` was measured: accelerating at the limit until then (the
    /// last command may have asked for more), then braking.
    pub fn worst_case_travel(&self, v: f64, h: f64) -> f64 {
        let v_then = v + self.accel_mps2 * h;
        v * h + 0.5 * self.accel_mps2 * h * h + v_then * v_then / (2.0 * self.braking_mps2)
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

use MsgType::*;

/// Every operator kind, by the name used in dataflow.yaml's `operator` field.
pub static KINDS: &[OperatorKind] = &[
    OperatorKind {
        name: "baxter-bridge",
        inputs: &[("command", JointCommand)],
        outputs: &[("joint_state", JointState)],
        records_all: false,
        check_params: checker::<BaxterBridgeParams>,
    },
    OperatorKind {
        name: "whill-bridge",
        inputs: &[("command", WheelchairCommand)],
        outputs: &[("state", WheelchairState)],
        records_all: false,
        check_params: checker::<WhillBridgeParams>,
    },
    OperatorKind {
        name: "preprocessor",
        inputs: &[("joints", JointState)],
        outputs: &[("joint_state", JointState)],
        records_all: false,
        check_params: checker::<PreprocessorParams>,
    },
    OperatorKind {
        name: "latent-sampler",
        inputs: &[("control", Control)],
        outputs: &[("joint_command", JointCommand), ("latent", LatentPoint)],
        records_all: false,
        check_params: checker::<LatentSamplerParams>,
    },
    OperatorKind {
        name: "mrd-inferencer",
        inputs: &[("joints", JointState)],
        outputs: &[("prediction", WheelchairPrediction)],
        records_all: false,
        check_params: checker::<MrdInferencerParams>,
    },
    OperatorKind {
        name: "safety-gate",
        inputs: &[
            ("joints", JointState),
            ("prediction", WheelchairPrediction),
            ("arm_command", JointCommand),
            ("wheelchair_state", WheelchairState),
            ("control", Control),
            ("trajectory", LatentPoint),
        ],
        outputs: &[
            ("wheelchair_command", WheelchairCommand),
            ("arm_command", JointCommand),
            ("status", SafetyStatus),
        ],
        records_all: false,
        check_params: checker::<SafetyGateParams>,
    },
    OperatorKind {
        name: "recorder",
        inputs: &[],
        outputs: &[],
        records_all: true,
        check_params: checker::<RecorderParams>,
    },
];

pub fn kind(name: &str) -> Option<&'static OperatorKind> {
    KINDS.iter().find(|k| k.name == name)
}
