//! The ROS 1 messages the bridge speaks, hand-written: four small types do not justify the
//! codegen toolchain. Type names, definitions and md5sums are those of the real packages
//! (tests/ros_md5.rs checks them against genmsg), so rospy, rostopic and Baxter accept them.
use roslibrust::{MessageDescriptor, RosMessageType};
use serde::{Deserialize, Serialize};

/// Implements [`RosMessageType`] from a ROS 1 type name, md5sum and definition.
macro_rules! ros_message {
    ($ty:ident, $name:literal, $md5:literal, $definition:expr) => {
        impl RosMessageType for $ty {
            const DESCRIPTION: MessageDescriptor =
                MessageDescriptor::new::<Self>($name, $md5, $definition, "", &[0; 32]);
        }
    };
}

/// ROS `time`.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, Default, PartialEq)]
pub struct Time {
    pub secs: u32,
    pub nsecs: u32,
}

/// std_msgs/Header.
#[derive(Serialize, Deserialize, Clone, Debug, Default, PartialEq)]
pub struct Header {
    pub seq: u32,
    pub stamp: Time,
    pub frame_id: String,
}

/// sensor_msgs/JointState, as Baxter publishes on `/robot/joint_states`.
#[derive(Serialize, Deserialize, Clone, Debug, Default, PartialEq)]
pub struct JointState {
    pub header: Header,
    pub name: Vec<String>,
    pub position: Vec<f64>,
    pub velocity: Vec<f64>,
    pub effort: Vec<f64>,
}

/// A `gendeps --cat` text of a message with a std_msgs/Header: its fields, then the header's.
macro_rules! with_header {
    ($fields:literal) => {
        concat!(
            $fields,
            "================================================================================
MSG: std_msgs/Header
uint32 seq
time stamp
string frame_id
"
        )
    };
}

/// The `gendeps --cat` text of sensor_msgs/JointState.
pub const JOINT_STATE_DEFINITION: &str = with_header!(
    "Header header
string[] name
float64[] position
float64[] velocity
float64[] effort
"
);

ros_message!(
    JointState,
    "sensor_msgs/JointState",
    "3066dcd76a6cfaef579bd0f34173e9fd",
    JOINT_STATE_DEFINITION
);

/// baxter_core_msgs/JointCommand, what `/robot/limb/<side>/joint_command` takes.
#[derive(Serialize, Deserialize, Clone, Debug, Default, PartialEq)]
pub struct JointCommand {
    pub mode: i32,
    pub command: Vec<f64>,
    pub names: Vec<String>,
}

/// baxter_common's baxter_core_msgs/msg/JointCommand.msg.
pub const JOINT_COMMAND_DEFINITION: &str = "\
int32 mode
float64[] command
string[] names
int32 POSITION_MODE=1
int32 VELOCITY_MODE=2
int32 TORQUE_MODE=3
int32 RAW_POSITION_MODE=4
";

ros_message!(
    JointCommand,
    "baxter_core_msgs/JointCommand",
    "19bfec8434dd568ab3c633d187c36f2e",
    JOINT_COMMAND_DEFINITION
);

/// std_msgs/Float64, what `/robot/limb/<side>/set_speed_ratio` takes.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, Default, PartialEq)]
pub struct Float64 {
    pub data: f64,
}

ros_message!(
    Float64,
    "std_msgs/Float64",
    "fdb28210bfa9d7c91146260178d9a584",
    "float64 data\n"
);

/// sensor_msgs/Range: a distance sensor the lab mounts between the chair and the robot base.
#[derive(Serialize, Deserialize, Clone, Debug, Default, PartialEq)]
pub struct Range {
    pub header: Header,
    pub radiation_type: u8,
    pub field_of_view: f32,
    pub min_range: f32,
    pub max_range: f32,
    pub range: f32,
}

/// The `gendeps --cat` text of sensor_msgs/Range.
pub const RANGE_DEFINITION: &str = with_header!(
    "Header header
uint8 ULTRASOUND=0
uint8 INFRARED=1
uint8 radiation_type
float32 field_of_view
float32 min_range
float32 max_range
float32 range
"
);

ros_message!(
    Range,
    "sensor_msgs/Range",
    "c005c34273dc426c67a020a87bc24148",
    RANGE_DEFINITION
);

#[cfg(test)]
mod tests {
    use super::*;
    use roslibrust::md5sum::from_message_definition;

    /// The md5sums written above are the ones their definitions hash to.
    #[test]
    fn md5sums_match_definitions() {
        for d in [
            JointState::DESCRIPTION,
            JointCommand::DESCRIPTION,
            Float64::DESCRIPTION,
            Range::DESCRIPTION,
        ] {
            let computed = from_message_definition(d.ros_type_name, d.definition).unwrap();
            assert_eq!(computed, d.md5sum, "{}", d.ros_type_name);
        }
    }
}
