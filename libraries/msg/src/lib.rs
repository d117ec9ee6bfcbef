//! Typed messages for every edge of the graph, and their wire encoding.
//!
//! A sample on the wire is `MAGIC (2 bytes) | WIRE_VERSION (u16 LE) | postcard(Sample)`. The
//! version comes first and outside postcard so that a peer speaking another version is refused
//! by number instead of being misread: postcard is not self-describing, so a changed struct
//! would otherwise decode into garbage.
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// First two bytes of every dressflow sample ("DF").
pub const MAGIC: [u8; 2] = *b"DF";
/// Bumped whenever any message type below changes shape.
pub const WIRE_VERSION: u16 = 3;

/// Joints per arm.
pub const ARM_JOINTS: usize = 7;
/// Joints of both arms.
pub const JOINTS: usize = 2 * ARM_JOINTS;
/// One value per joint of both arms, in [`JOINT_NAMES`] order.
pub type JointVector = [f64; JOINTS];

/// Baxter's 14 arm joints in the order used everywhere in dressflow (Baxter's own order per arm).
pub const JOINT_NAMES: [&str; JOINTS] = [
    "left_s0", "left_s1", "left_e0", "left_e1", "left_w0", "left_w1", "left_w2", "right_s0",
    "right_s1", "right_e0", "right_e1", "right_w0", "right_w1", "right_w2",
];
/// Baxter's position limits (rad) per joint, in the per-arm order s0, s1, e0, e1, w0, w1, w2.
/// The values are Baxter's published ones (w1's -1.5708 is its spec, not π/2 rounded).
#[allow(clippy::approx_constant)]
pub const JOINT_LIMITS: [(f64, f64); ARM_JOINTS] = [
    (-1.7017, 1.7017),
    (-2.147, 1.047),
    (-3.0542, 3.0542),
    (-0.05, 2.618),
    (-3.059, 3.059),
    (-1.5708, 2.094),
    (-3.059, 3.059),
];
/// Baxter's velocity limits (rad/s) per joint, same order.
pub const JOINT_VELOCITY_LIMITS: [f64; ARM_JOINTS] = [1.5, 1.5, 1.5, 1.5, 4.0, 4.0, 4.0];

/// Identifies who sent a sample and when; carried by every sample.
#[derive(Serialize, Deserialize, JsonSchema, Clone, Debug, PartialEq, Eq, Default)]
pub struct Header {
    /// Per (instance, output) counter, starting at `first_seq(generation)`
    /// (0 for generation 0), so seqs never repeat across hot-swaps.
    pub seq: u64,
    /// Source time in nanoseconds: the graph clock (wall, simulator or recording) at emission.
    pub stamp_ns: u64,
    /// Node id of the producer, as in dataflow.yaml.
    pub source: String,
    /// Unique per process instance of a node (random at start).
    pub instance: u64,
    /// Increases with each hot-swap of the node; consumers drop older generations.
    pub generation: u32,
}

/// First sequence number of a generation's outputs: each generation counts in its own range,
/// above every earlier one's, so a consumer never sees a sequence number twice from one
/// node across swaps and seqs keep increasing through a swap.
pub fn first_seq(generation: u32) -> u64 {
    u64::from(generation) << 32
}

/// Joint positions of both arms in [`JOINT_NAMES`] order (radians).
#[derive(Serialize, Deserialize, JsonSchema, Clone, Debug, PartialEq)]
pub struct JointState {
    pub positions: JointVector,
    /// rad/s, when the source measures them.
    pub velocities: Option<JointVector>,
}

/// How Baxter interprets a joint command (baxter_core_msgs/JointCommand modes).
#[derive(Serialize, Deserialize, JsonSchema, Clone, Copy, Debug, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum CommandMode {
    Position,
    Velocity,
    Torque,
    RawPosition,
}

/// One arm's command: names and positions pair up by index, as on Baxter.
#[derive(Serialize, Deserialize, JsonSchema, Clone, Debug, PartialEq)]
pub struct ArmCommand {
    pub names: Vec<String>,
    pub positions: Vec<f64>,
    pub mode: CommandMode,
}

/// Commands for both arms in one sample, so they stay in step.
#[derive(Serialize, Deserialize, JsonSchema, Clone, Debug, PartialEq)]
pub struct JointCommand {
    pub left: ArmCommand,
    pub right: ArmCommand,
}

/// A point of the MRD latent space (mean and per-dim variance of q(x)).
#[derive(Serialize, Deserialize, JsonSchema, Clone, Debug, PartialEq)]
pub struct LatentPoint {
    pub mean: Vec<f64>,
    pub variance: Vec<f64>,
    /// Progress along the played trajectory, 0..1 (0 when not from a trajectory).
    pub progress: f64,
    pub phase: TrajectoryPhase,
}

/// Where the latent sampler is in its trajectory.
#[derive(Serialize, Deserialize, JsonSchema, Clone, Copy, Debug, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum TrajectoryPhase {
    /// Holding the first pose while the arms get there.
    #[default]
    Homing,
    /// The dressing motion is under way.
    Playing,
    Paused,
    /// Finished or aborted: the last pose is held and the session is over.
    Done,
}

/// Which cross-view predictor produced a prediction.
#[derive(Serialize, Deserialize, JsonSchema, Clone, Copy, Debug, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum PredictionMethod {
    /// Nearest training row in joint space (the authors' robot code).
    Nn,
    /// Infer x* from the joints, private dims from the nearest training latent (the paper).
    Paper,
    /// A person's input through the teleop operator (a demonstration), not a model.
    Teleop,
}

impl std::str::FromStr for PredictionMethod {
    type Err = String;

    /// The names params and the command line use: `paper`, `nn`, `teleop`.
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "paper" => Ok(PredictionMethod::Paper),
            "nn" => Ok(PredictionMethod::Nn),
            "teleop" => Ok(PredictionMethod::Teleop),
            _ => Err(format!(
                "unknown method `{s}`: use `paper`, `nn` or `teleop`"
            )),
        }
    }
}

/// The MRD's prediction of the joystick forward tilt.
#[derive(Serialize, Deserialize, JsonSchema, Clone, Debug, PartialEq)]
pub struct WheelchairPrediction {
    pub tilt_mean: f64,
    pub tilt_variance: f64,
    pub method: PredictionMethod,
    /// Stamp of the joint state this prediction was computed from.
    pub input_stamp_ns: u64,
}

/// Joystick command for the WHILL (-100..100 each; the safety gate is the only producer).
#[derive(Serialize, Deserialize, JsonSchema, Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct WheelchairCommand {
    pub forward: i8,
    pub sideways: i8,
}

/// What the wheelchair bridge knows about the chair.
#[derive(Serialize, Deserialize, JsonSchema, Clone, Debug, PartialEq)]
pub struct WheelchairState {
    /// Forward speed (m/s), measured or simulated.
    pub speed_mps: f64,
    /// Distance travelled forward since start (m).
    pub travelled_m: f64,
    /// Estimated distance from the chair's front to the robot base (m), when known: for a
    /// chair without a sensor of it, the smallest distance consistent with what it was sent.
    pub distance_to_robot_m: Option<f64>,
    /// How far apart the largest and smallest estimates of the distance are (m); `None` when
    /// the distance is measured (the simulator's) or unknown.
    pub distance_uncertainty_m: Option<f64>,
    /// Joystick values last sent to the chair.
    pub applied: WheelchairCommand,
    pub powered: bool,
    /// True while the host (not the user's joystick) has control.
    pub host_control: bool,
}

/// A distance measured by a range sensor the lab mounts between the chair and the robot base
/// (as ROS 1 `sensor_msgs/Range` has it).
#[derive(Serialize, Deserialize, JsonSchema, Clone, Copy, Debug, PartialEq)]
pub struct Range {
    pub distance_m: f64,
    /// The sensor's valid range: readings outside it are not distances.
    pub min_m: f64,
    pub max_m: f64,
}

/// The safety gate's verdict.
#[derive(Serialize, Deserialize, JsonSchema, Clone, Copy, Debug, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum SafetyState {
    /// Commands pass (possibly limited).
    Active,
    /// The chair is held at zero for the reasons given.
    Stopped,
    /// Latched emergency stop; only an explicit reset releases it.
    EStop,
}

/// Why the safety gate intervened.
#[derive(
    Serialize, Deserialize, JsonSchema, Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash,
)]
#[serde(rename_all = "snake_case")]
pub enum SafetyReason {
    StaleJointState,
    StalePrediction,
    HighVariance,
    NonFiniteInput,
    Clearance,
    UpstreamLost,
    EStop,
    ForwardClamped,
    SlewLimited,
    ArmClamped,
    NoInput,
    /// The arm trajectory is not playing (homing, paused, finished, aborted, or silent).
    NotPlaying,
}

#[derive(Serialize, Deserialize, JsonSchema, Clone, Debug, PartialEq)]
pub struct SafetyStatus {
    pub state: SafetyState,
    pub reasons: Vec<SafetyReason>,
    /// The forward command sent with this status.
    pub forward: i8,
    /// Stamp of the (preprocessed) joint state behind the prediction this decision used (None:
    /// none yet), so the latency from a joint sample to the command it caused can be traced.
    pub input_stamp_ns: Option<u64>,
}

/// Graph time, published by whoever owns the clock (simulator or replay).
#[derive(Serialize, Deserialize, JsonSchema, Clone, Copy, Debug, PartialEq)]
pub struct Clock {
    pub now_ns: u64,
    /// Simulated seconds per wall second.
    pub speed: f64,
}

/// Operator requests anyone may put (e-stop, reset, pause, resume, abort).
#[derive(Serialize, Deserialize, JsonSchema, Clone, Copy, Debug, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum Control {
    EStop,
    Reset,
    Pause,
    Resume,
    Abort,
}

/// The payload of a sample: one variant per message type.
#[derive(Serialize, Deserialize, JsonSchema, Clone, Debug, PartialEq)]
#[serde(rename_all = "snake_case")]
pub enum Body {
    JointState(JointState),
    JointCommand(JointCommand),
    LatentPoint(LatentPoint),
    WheelchairPrediction(WheelchairPrediction),
    WheelchairCommand(WheelchairCommand),
    WheelchairState(WheelchairState),
    SafetyStatus(SafetyStatus),
    Clock(Clock),
    Control(Control),
    /// Flow-control punctuation of lockstep replay; handled by the runtime, never by operators.
    Barrier(Barrier),
    Range(Range),
}

/// "Everything up to epoch `epoch` (graph time `until_ns`) has been sent on this key."
#[derive(Serialize, Deserialize, JsonSchema, Clone, Copy, Debug, PartialEq, Eq)]
pub struct Barrier {
    pub epoch: u64,
    pub until_ns: u64,
}

/// A message type, as named in dataflow.yaml and in MCAP schemas.
#[derive(
    Serialize, Deserialize, JsonSchema, Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord,
)]
pub enum MsgType {
    JointState,
    JointCommand,
    LatentPoint,
    WheelchairPrediction,
    WheelchairCommand,
    WheelchairState,
    SafetyStatus,
    Clock,
    Control,
    Barrier,
    Range,
}

impl MsgType {
    pub const ALL: [MsgType; 11] = [
        MsgType::JointState,
        MsgType::JointCommand,
        MsgType::LatentPoint,
        MsgType::WheelchairPrediction,
        MsgType::WheelchairCommand,
        MsgType::WheelchairState,
        MsgType::SafetyStatus,
        MsgType::Clock,
        MsgType::Control,
        MsgType::Barrier,
        MsgType::Range,
    ];

    pub fn name(self) -> &'static str {
        match self {
            MsgType::JointState => "JointState",
            MsgType::JointCommand => "JointCommand",
            MsgType::LatentPoint => "LatentPoint",
            MsgType::WheelchairPrediction => "WheelchairPrediction",
            MsgType::WheelchairCommand => "WheelchairCommand",
            MsgType::WheelchairState => "WheelchairState",
            MsgType::SafetyStatus => "SafetyStatus",
            MsgType::Clock => "Clock",
            MsgType::Control => "Control",
            MsgType::Barrier => "Barrier",
            MsgType::Range => "Range",
        }
    }

    /// The fully qualified schema name used in recordings.
    pub fn schema_name(self) -> String {
        format!("dressflow.{}", self.name())
    }

    pub fn from_name(name: &str) -> Option<MsgType> {
        let short = name.strip_prefix("dressflow.").unwrap_or(name);
        MsgType::ALL.into_iter().find(|t| t.name() == short)
    }

    /// JSON schema of a whole sample whose body is this type (for MCAP and Foxglove).
    pub fn json_schema(self) -> serde_json::Value {
        let body = match self {
            MsgType::JointState => schemars::schema_for!(JointState),
            MsgType::JointCommand => schemars::schema_for!(JointCommand),
            MsgType::LatentPoint => schemars::schema_for!(LatentPoint),
            MsgType::WheelchairPrediction => schemars::schema_for!(WheelchairPrediction),
            MsgType::WheelchairCommand => schemars::schema_for!(WheelchairCommand),
            MsgType::WheelchairState => schemars::schema_for!(WheelchairState),
            MsgType::SafetyStatus => schemars::schema_for!(SafetyStatus),
            MsgType::Clock => schemars::schema_for!(Clock),
            MsgType::Control => schemars::schema_for!(Control),
            MsgType::Barrier => schemars::schema_for!(Barrier),
            MsgType::Range => schemars::schema_for!(Range),
        };
        let header = schemars::schema_for!(Header);
        serde_json::json!({
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": self.schema_name(),
            "type": "object",
            "properties": { "header": header, "body": body },
            "required": ["header", "body"],
            "x-dressflow-wire-version": WIRE_VERSION,
        })
    }
}

impl std::fmt::Display for MsgType {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl Body {
    pub fn msg_type(&self) -> MsgType {
        match self {
            Body::JointState(_) => MsgType::JointState,
            Body::JointCommand(_) => MsgType::JointCommand,
            Body::LatentPoint(_) => MsgType::LatentPoint,
            Body::WheelchairPrediction(_) => MsgType::WheelchairPrediction,
            Body::WheelchairCommand(_) => MsgType::WheelchairCommand,
            Body::WheelchairState(_) => MsgType::WheelchairState,
            Body::SafetyStatus(_) => MsgType::SafetyStatus,
            Body::Clock(_) => MsgType::Clock,
            Body::Control(_) => MsgType::Control,
            Body::Barrier(_) => MsgType::Barrier,
            Body::Range(_) => MsgType::Range,
        }
    }

    /// The body alone as JSON (the variant's content, without the enum tag), without the
    /// fields that have no value: `None`, and a non-finite float (which serde_json writes as
    /// `null`). Foxglove's schema reader takes one type per field, so the schema (see
    /// `record::sample_json_schema`) cannot admit `null`, while a field left out is valid if
    /// optional and shows as missing. Inside an array a non-finite float stays `null`, keeping
    /// the indices of the others.
    pub fn to_json(&self) -> serde_json::Value {
        let mut v = match serde_json::to_value(self) {
            Ok(serde_json::Value::Object(map)) if map.len() == 1 => {
                map.into_iter().next().map(|(_, v)| v).unwrap_or_default()
            }
            Ok(other) => other,
            Err(_) => serde_json::Value::Null,
        };
        drop_null_fields(&mut v);
        v
    }
}

/// Removes the `null` fields of every object in `v`.
fn drop_null_fields(v: &mut serde_json::Value) {
    match v {
        serde_json::Value::Object(map) => {
            map.retain(|_, x| !x.is_null());
            map.values_mut().for_each(drop_null_fields);
        }
        serde_json::Value::Array(items) => items.iter_mut().for_each(drop_null_fields),
        _ => {}
    }
}

/// One message on the wire: who/when plus the payload.
#[derive(Serialize, Deserialize, JsonSchema, Clone, Debug, PartialEq)]
pub struct Sample {
    pub header: Header,
    pub body: Body,
}

/// Why bytes could not be decoded as a sample.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum DecodeError {
    #[error("not a dressflow sample ({len} bytes, no 'DF' magic)")]
    BadMagic { len: usize },
    #[error(
        "sample speaks wire version {got}, this build speaks {expected}: run the same dressflow version on both ends"
    )]
    Version { got: u16, expected: u16 },
    #[error("malformed sample: {0}")]
    Malformed(String),
}

impl Sample {
    /// Encodes with the magic and version prefix.
    pub fn encode(&self) -> Vec<u8> {
        frame(self)
    }

    /// Decodes bytes produced by [`Sample::encode`], refusing other versions and trailing bytes.
    pub fn decode(bytes: &[u8]) -> Result<Sample, DecodeError> {
        unframe(bytes)
    }

    /// The sample as one JSON object (`header`, `type`, `body`), as `echo` and `export` print it.
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "header": self.header,
            "type": self.body.msg_type().name(),
            "body": self.body.to_json(),
        })
    }
}

/// A node's lockstep acknowledgement (replay flow control): epoch `epoch` is done and each
/// output has sent samples up to (not including) the seq in `sent`. Framed like a sample
/// (magic, version, postcard) on the node's `_ack` key, so a malformed one is refused by type.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Eq)]
pub struct Ack {
    pub node: String,
    pub epoch: u64,
    pub sent: std::collections::BTreeMap<String, u64>,
}

impl Ack {
    pub fn encode(&self) -> Vec<u8> {
        frame(self)
    }

    pub fn decode(bytes: &[u8]) -> Result<Ack, DecodeError> {
        unframe(bytes)
    }
}

/// `MAGIC | WIRE_VERSION | postcard(value)`.
fn frame<T: Serialize>(value: &T) -> Vec<u8> {
    let mut out = Vec::with_capacity(64);
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&WIRE_VERSION.to_le_bytes());
    // Serialising plain data into a Vec cannot fail.
    postcard::to_io(value, &mut out).expect("postcard into Vec");
    out
}

/// The inverse of [`frame`], refusing other versions and trailing bytes.
fn unframe<T: serde::de::DeserializeOwned>(bytes: &[u8]) -> Result<T, DecodeError> {
    let version = wire_version(bytes)?;
    if version != WIRE_VERSION {
        return Err(DecodeError::Version {
            got: version,
            expected: WIRE_VERSION,
        });
    }
    let (value, rest) = postcard::take_from_bytes::<T>(&bytes[4..])
        .map_err(|e| DecodeError::Malformed(e.to_string()))?;
    if !rest.is_empty() {
        return Err(DecodeError::Malformed(format!(
            "{} trailing bytes",
            rest.len()
        )));
    }
    Ok(value)
}

/// Reads the version of an encoded sample without decoding it.
pub fn wire_version(bytes: &[u8]) -> Result<u16, DecodeError> {
    if bytes.len() < 4 || bytes[..2] != MAGIC {
        return Err(DecodeError::BadMagic { len: bytes.len() });
    }
    Ok(u16::from_le_bytes([bytes[2], bytes[3]]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seq_ranges_of_generations_do_not_overlap() {
        assert_eq!(first_seq(0), 0);
        assert!(first_seq(1) > u64::from(u32::MAX));
        assert!(first_seq(2) > first_seq(1) + u64::from(u32::MAX));
    }

    fn sample() -> Sample {
        Sample {
            header: Header {
                seq: 7,
                stamp_ns: 1_000_000,
                source: "baxter-bridge".into(),
                instance: 42,
                generation: 1,
            },
            body: Body::JointState(JointState {
                positions: [0.5; 14],
                velocities: None,
            }),
        }
    }

    #[test]
    fn round_trip() {
        let s = sample();
        assert_eq!(Sample::decode(&s.encode()).unwrap(), s);
    }

    #[test]
    fn other_version_is_refused_by_number() {
        let mut bytes = sample().encode();
        bytes[2] = 9;
        assert_eq!(
            Sample::decode(&bytes),
            Err(DecodeError::Version {
                got: 9,
                expected: WIRE_VERSION
            })
        );
    }

    #[test]
    fn garbage_and_truncation_are_errors() {
        assert!(matches!(
            Sample::decode(b"hello"),
            Err(DecodeError::BadMagic { .. })
        ));
        let bytes = sample().encode();
        assert!(matches!(
            Sample::decode(&bytes[..bytes.len() - 3]),
            Err(DecodeError::Malformed(_))
        ));
        let mut long = bytes.clone();
        long.push(0);
        assert!(matches!(
            Sample::decode(&long),
            Err(DecodeError::Malformed(_))
        ));
    }

    #[test]
    fn json_leaves_out_fields_without_a_value_but_keeps_array_indices() {
        let state = Body::WheelchairState(WheelchairState {
            speed_mps: f64::NAN,
            travelled_m: 1.5,
            distance_to_robot_m: Some(0.8),
            distance_uncertainty_m: None,
            applied: WheelchairCommand::default(),
            powered: true,
            host_control: true,
        })
        .to_json();
        assert!(state.get("speed_mps").is_none(), "{state}");
        assert!(state.get("distance_uncertainty_m").is_none(), "{state}");
        assert_eq!(state["distance_to_robot_m"], 0.8);
        let latent = Body::LatentPoint(LatentPoint {
            mean: vec![1.0, f64::NAN],
            variance: vec![],
            progress: 0.0,
            phase: TrajectoryPhase::Playing,
        })
        .to_json();
        assert_eq!(latent["mean"], serde_json::json!([1.0, null]));
    }

    #[test]
    fn names_round_trip() {
        for t in MsgType::ALL {
            assert_eq!(MsgType::from_name(&t.schema_name()), Some(t));
        }
    }
}
