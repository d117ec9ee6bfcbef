//! The Baxter bridge's ports and params.
use msg::MsgType;
use operator::{positive, OperatorKind, Params, Port, Traits};
use serde::{Deserialize, Serialize};

/// Input `command`.
pub const COMMAND: Port = Port::new("command", MsgType::JointCommand);
/// Output `joint_state`.
pub const JOINT_STATE: Port = Port::new("joint_state", MsgType::JointState);
/// Output `range`: readings of the range sensor on `range_topic` (ros1), for the WHILL bridge.
pub const RANGE: Port = Port::new("range", MsgType::Range);

/// The `baxter-bridge` kind as dataflow.yaml names it.
pub static KIND: OperatorKind = OperatorKind::new::<BaxterBridgeParams>(
    "baxter-bridge",
    &[COMMAND],
    &[JOINT_STATE, RANGE],
    Traits::DEVICE,
);

/// Which Baxter the bridge drives.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum Backend {
    /// Built-in simulator (the graph's clock should be `sim`).
    #[default]
    Sim,
    /// Baxter over a ROS 1 master.
    Ros1,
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
    /// ros1: a `sensor_msgs/Range` topic of a sensor measuring the chair's distance to the
    /// robot base, published on output `range` (Baxter's hand IR sensors are not it: 0.4 m
    /// at most, pointing where the hand points).
    pub range_topic: Option<String>,
    /// sim: an expert's hands move the simulated arms, as in a kinesthetic demonstration: they
    /// play the synthetic demonstrator's dressing from the first tick, then hold its last pose.
    /// Arm commands are ignored meanwhile (a demonstration graph sends none).
    pub sim_demonstrator: Option<SimDemonstrator>,
}

/// The synthetic demonstration the simulated arms play.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SimDemonstrator {
    /// The subject (as `dressflow synth-demo --seed`).
    pub seed: u64,
    /// How long the dressing takes (s).
    pub duration_s: f64,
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
            range_topic: None,
            sim_demonstrator: None,
        }
    }
}
impl Params for BaxterBridgeParams {
    fn check(&self) -> Result<(), (String, String)> {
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
        if let Some(d) = &self.sim_demonstrator {
            positive("sim_demonstrator.duration_s", d.duration_s)?;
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
