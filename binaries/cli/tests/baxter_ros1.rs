//! The Baxter bridge's `ros1` backend against a real ROS 1 master and ROS's own tools: joint
//! states from `rostopic pub` arrive on zenoh, our joint commands arrive at a rospy subscriber
//! built from the baxter_core_msgs definition, and both survive a master restart.
mod common;

use common::*;
use graph::LoadedGraph;
use msg::{
    ArmCommand, Body, CommandMode, Header, JointCommand, JointState, Sample, ARM_JOINTS,
    JOINT_NAMES,
};
use serde_json::Value;
use std::io::{BufRead, BufReader};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use zenoh::Wait;

/// The Python that Debian's ROS packages are installed for (not a pyenv one earlier on PATH).
const PYTHON: &str = "/usr/bin/python3";

/// baxter_common's baxter_core_msgs/msg/JointCommand.msg (devices.md).
const JOINT_COMMAND_MSG: &str = "\
int32 mode
float64[] command
string[] names
int32 POSITION_MODE=1
int32 VELOCITY_MODE=2
int32 TORQUE_MODE=3
int32 RAW_POSITION_MODE=4
";

/// Subscribes both limbs' joint_command, with a class genpy generates from the .msg file in
/// argv[1], and set_speed_ratio; prints one JSON line per message.
const LISTENER_PY: &str = r#"
import json, sys, threading, time
import genpy.dynamic
import rospy
from std_msgs.msg import Float64

JointCommand = genpy.dynamic.generate_dynamic(
    "baxter_core_msgs/JointCommand", open(sys.argv[1]).read()
)["baxter_core_msgs/JointCommand"]
out = threading.Lock()

def on(limb):
    def callback(m):
        line = json.dumps({"limb": limb, "mode": m.mode, "names": list(m.names),
                           "command": list(m.command), "t": time.monotonic()})
        with out:
            sys.stdout.write(line + "\n")
            sys.stdout.flush()
    return callback

def on_ratio(limb):
    def callback(m):
        with out:
            sys.stdout.write(json.dumps({"limb": limb, "speed_ratio": m.data}) + "\n")
            sys.stdout.flush()
    return callback

rospy.init_node("joint_command_listener", anonymous=True, disable_signals=True)
subs = [rospy.Subscriber("/robot/limb/%s/joint_command" % limb, JointCommand, on(limb),
                         queue_size=10, tcp_nodelay=True) for limb in ("left", "right")]
subs += [rospy.Subscriber("/robot/limb/%s/set_speed_ratio" % limb, Float64, on_ratio(limb))
         for limb in ("left", "right")]
rospy.spin()
"#;

/// What /robot/joint_states carries besides the arms.
const EXTRA_JOINTS: [&str; 5] = [
    "head_pan",
    "l_gripper_l_finger_joint",
    "l_gripper_r_finger_joint",
    "r_gripper_l_finger_joint",
    "r_gripper_r_finger_joint",
];

/// Fails (not skips) when the ROS tools are missing, saying how to get them.
fn require_ros_tools() {
    let tools = ["/usr/bin/rosmaster", "/usr/bin/rostopic"];
    let missing: Vec<&str> = tools
        .into_iter()
        .filter(|t| !Path::new(t).is_file())
        .collect();
    let python_ok = Command::new(PYTHON)
        .args(["-c", "import rospy, genpy, sensor_msgs.msg"])
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        missing.is_empty() && python_ok,
        "ROS 1 tools missing ({missing:?}, rospy/genpy importable: {python_ok}): run \
         `bash scripts/test.sh`, which installs them from Debian"
    );
}

/// Environment of the ROS tools: our master, loopback, logs in the test's directory.
struct RosEnv {
    port: u16,
    home: PathBuf,
}

impl RosEnv {
    fn uri(&self) -> String {
        format!("http://127.0.0.1:{}", self.port)
    }

    fn command(&self, program: &str) -> Command {
        let mut c = Command::new(program);
        c.env("ROS_MASTER_URI", self.uri())
            .env("ROS_IP", "127.0.0.1")
            .env_remove("ROS_HOSTNAME")
            .env("ROS_HOME", &self.home)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null());
        c
    }

    /// `rosmaster --core` on our port, accepting connections.
    fn master(&self) -> Proc {
        let master = Proc(
            self.command("/usr/bin/rosmaster")
                .args(["--core", "-p", &self.port.to_string()])
                .spawn()
                .expect("spawn rosmaster"),
        );
        eventually(Duration::from_secs(30), "rosmaster to listen", || {
            TcpStream::connect(("127.0.0.1", self.port)).ok()
        });
        master
    }

    /// `rostopic pub -r 50` of a Baxter joint state: the 19 names shuffled, arm joint `j`
    /// at `base + j / 100` rad moving at `-j` rad/s, the others at 9.
    fn publish_joint_states(&self, base: f64) -> Proc {
        let all: Vec<&str> = EXTRA_JOINTS.iter().chain(&JOINT_NAMES).copied().collect();
        // A fixed shuffle: every 7th name, wrapping (19 and 7 are coprime).
        let names: Vec<&str> = (0..all.len())
            .map(|i| all[(i * 7 + 3) % all.len()])
            .collect();
        let value = |n: &str, f: &dyn Fn(usize) -> f64| {
            JOINT_NAMES.iter().position(|j| *j == n).map_or(9.0, f)
        };
        let list = |f: &dyn Fn(usize) -> f64| {
            names
                .iter()
                .map(|n| value(n, f).to_string())
                .collect::<Vec<_>>()
                .join(", ")
        };
        let yaml = format!(
            "{{name: [{}], position: [{}], velocity: [{}]}}",
            names.join(", "),
            list(&|j| expected_position(base, j)),
            list(&|j| -(j as f64)),
        );
        Proc(
            self.command("/usr/bin/rostopic")
                .args(["pub", "-r", "50", "/robot/joint_states"])
                .args(["sensor_msgs/JointState", &yaml])
                .spawn()
                .expect("spawn rostopic pub"),
        )
    }

    /// The rospy listener; its lines are collected as JSON values.
    fn listen_joint_commands(&self, dir: &Path) -> (Proc, Arc<Mutex<Vec<Value>>>) {
        let msg = dir.join("JointCommand.msg");
        let script = dir.join("listener.py");
        std::fs::write(&msg, JOINT_COMMAND_MSG).unwrap();
        std::fs::write(&script, LISTENER_PY).unwrap();
        let mut child = self
            .command(PYTHON)
            .arg(&script)
            .arg(&msg)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn the rospy listener");
        let lines = Arc::new(Mutex::new(Vec::new()));
        let stdout = child.stdout.take().expect("listener stdout");
        let sink = lines.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if let Ok(v) = serde_json::from_str::<Value>(&line) {
                    sink.lock().unwrap().push(v);
                }
            }
        });
        (Proc(child), lines)
    }
}

fn expected_position(base: f64, joint: usize) -> f64 {
    base + joint as f64 / 100.0
}

const SPEED_RATIO: f64 = 0.4;

/// The bridge's graph: ros1 against `master_uri`, commands from an external key.
fn bridge_graph(dir: &Path, master_uri: &str) -> (PathBuf, LoadedGraph) {
    let body = format!(
        "clock: wall
nodes:
  - id: baxter-bridge
    operator: baxter-bridge
    inputs:
      command: external/arm_command
    outputs: [joint_state, range]
    params:
      range_topic: {RANGE_TOPIC}
      backend: ros1
      ros_master_uri: {master_uri}
      ros_ip: 127.0.0.1
      rate_hz: 100
      command_rate_hz: 50
      command_hold_ms: 1000
      speed_ratio: {SPEED_RATIO}
"
    );
    write_graph(dir, "baxter-ros1", &body, free_port())
}

/// The lab's range sensor, as the test graph names it.
const RANGE_TOPIC: &str = "/chair_range";

/// A command for both arms: joint `j` at `base - j / 100`.
fn arm_command(base: f64) -> Vec<u8> {
    let arm = |side: usize| ArmCommand {
        names: JOINT_NAMES[side * ARM_JOINTS..(side + 1) * ARM_JOINTS]
            .iter()
            .map(|s| s.to_string())
            .collect(),
        positions: (0..ARM_JOINTS)
            .map(|k| base - (side * ARM_JOINTS + k) as f64 / 100.0)
            .collect(),
        mode: CommandMode::Position,
    };
    Sample {
        header: Header {
            source: "safety-gate".into(),
            ..Default::default()
        },
        body: Body::JointCommand(JointCommand {
            left: arm(0),
            right: arm(1),
        }),
    }
    .encode()
}

/// The bridge's own status report.
fn link_status(session: &zenoh::Session, g: &LoadedGraph) -> Option<Value> {
    statuses(session, g)
        .into_iter()
        .find(|s| s.node == "baxter-bridge")
        .map(|s| s.operator_status)
}

struct Rig {
    dir: TempDir,
    ros: RosEnv,
    g: LoadedGraph,
    session: zenoh::Session,
    joint_states: Arc<Mutex<Option<JointState>>>,
}

impl Rig {
    /// Joint states at `base` reach zenoh, and commands at `base` reach rospy on both limbs,
    /// in position mode, at 10 Hz or more, after the latched speed ratio.
    fn check_both_directions(&self, base: f64) -> Vec<Proc> {
        let publisher = self.ros.publish_joint_states(base);
        let state = eventually(Duration::from_secs(30), "joint states on zenoh", || {
            self.joint_states
                .lock()
                .unwrap()
                .take()
                .filter(|s| s.positions[0] == expected_position(base, 0))
        });
        for (j, name) in JOINT_NAMES.iter().enumerate() {
            assert!(
                (state.positions[j] - expected_position(base, j)).abs() < 1e-12,
                "{name}: {} on zenoh, {} published",
                state.positions[j],
                expected_position(base, j)
            );
        }
        let velocities = state.velocities.expect("velocities were published");
        assert!(velocities
            .iter()
            .enumerate()
            .all(|(j, v)| *v == -(j as f64)));

        let (listener, lines) = self.ros.listen_joint_commands(self.dir.path());
        let commands = self
            .session
            .declare_publisher(format!("{}/external/arm_command", self.g.graph.prefix()))
            .wait()
            .unwrap();
        // The gate would send every 100 ms; the bridge fills in at 50 Hz.
        let received = eventually(Duration::from_secs(60), "40 commands per limb", || {
            commands.put(arm_command(base)).wait().unwrap();
            let lines = lines.lock().unwrap();
            let of = |limb: &str| -> Vec<Value> {
                lines
                    .iter()
                    .filter(|l| l["limb"] == limb && l["command"][0] == base - arm_offset(limb))
                    .cloned()
                    .collect()
            };
            let (left, right) = (of("left"), of("right"));
            (left.len() >= 40 && right.len() >= 40).then_some([left, right])
        });
        for side in ["left", "right"] {
            let ratio = lines
                .lock()
                .unwrap()
                .iter()
                .any(|l| l["limb"] == side && l["speed_ratio"] == SPEED_RATIO);
            assert!(ratio, "no speed ratio {SPEED_RATIO} on the {side} limb");
        }
        for (side, limb) in received.iter().enumerate() {
            let last = limb.last().unwrap();
            assert_eq!(last["mode"], 1, "POSITION_MODE");
            let names: Vec<&str> = last["names"]
                .as_array()
                .unwrap()
                .iter()
                .map(|n| n.as_str().unwrap())
                .collect();
            assert_eq!(
                names,
                JOINT_NAMES[side * ARM_JOINTS..(side + 1) * ARM_JOINTS]
            );
            for (k, q) in last["command"].as_array().unwrap().iter().enumerate() {
                let want = base - (side * ARM_JOINTS + k) as f64 / 100.0;
                assert!((q.as_f64().unwrap() - want).abs() < 1e-12, "{limb:?}");
            }
            // The last 20 messages came at 10 Hz or more (50 Hz is sent).
            let t = |v: &Value| v["t"].as_f64().unwrap();
            let recent = &limb[limb.len() - 21..];
            let rate = 20.0 / (t(&recent[20]) - t(&recent[0]));
            assert!(rate >= 10.0, "commands at {rate:.1} Hz");
        }

        // Without new commands the bridge stops within its hold time, so the arm holds.
        let count = || lines.lock().unwrap().len();
        eventually(Duration::from_secs(20), "republishing to stop", || {
            let before = count();
            std::thread::sleep(Duration::from_millis(500));
            (count() == before).then_some(())
        });
        vec![publisher, listener]
    }
}

fn arm_offset(limb: &str) -> f64 {
    if limb == "left" {
        0.0
    } else {
        ARM_JOINTS as f64 / 100.0
    }
}

#[test]
fn baxter_over_ros1_survives_a_master_restart() {
    require_ros_tools();
    operator_binary("dressflow-baxter-bridge");
    let dir = TempDir::new("ros1");
    let ros = RosEnv {
        port: free_port(),
        home: dir.path().join("ros-home"),
    };
    std::fs::create_dir_all(&ros.home).unwrap();
    let (path, g) = bridge_graph(dir.path(), &ros.uri());

    // The master is not up yet: the bridge is live anyway and says what it waits for.
    let mut launcher = launch(&path, &[]);
    let session = peer(&g);
    wait_ready(&session, &g, &["baxter-bridge"], Duration::from_secs(60));
    let waiting = eventually(Duration::from_secs(30), "a master error", || {
        link_status(&session, &g).filter(|s| s["last_error"].is_string())
    });
    let error = waiting["last_error"].as_str().unwrap();
    assert!(
        error.contains(&ros.uri()) && error.contains("roscore"),
        "{error}"
    );
    assert_eq!(waiting["registered"], false);

    let joint_states = Arc::new(Mutex::new(None));
    let sink = joint_states.clone();
    let _states = session
        .declare_subscriber(format!("{}/baxter-bridge/joint_state", g.graph.prefix()))
        .callback(move |s| {
            if let Ok(Sample {
                body: Body::JointState(j),
                ..
            }) = Sample::decode(&s.payload().to_bytes())
            {
                *sink.lock().unwrap() = Some(j);
            }
        })
        .wait()
        .unwrap();
    let rig = Rig {
        dir,
        ros,
        g,
        session,
        joint_states,
    };

    let mut master = rig.ros.master();
    let tools = rig.check_both_directions(0.1);

    // A new master on the same port knows nothing of the old one's nodes.
    drop(tools);
    master.terminate();
    let _master = rig.ros.master();
    eventually(Duration::from_secs(60), "a second registration", || {
        link_status(&rig.session, &rig.g).filter(|s| s["connections"] == 2)
    });
    let _tools = rig.check_both_directions(0.5);
    // The bridge stops while the master is still there to unregister from.
    launcher.terminate();
}

#[test]
fn without_a_master_address_the_bridge_says_how_to_give_one() {
    let dir = TempDir::new("ros1-nomaster");
    let body = "clock: wall
nodes:
  - id: baxter-bridge
    operator: baxter-bridge
    outputs: [joint_state]
    params: {backend: ros1}
";
    let (path, _) = write_graph(dir.path(), "baxter-nomaster", body, free_port());
    let out = Command::new(operator_binary("dressflow-baxter-bridge"))
        .args(["--node", "baxter-bridge", "--graph"])
        .arg(&path)
        .env_remove("ROS_MASTER_URI")
        .output()
        .expect("run the bridge");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("ros_master_uri") && err.contains("ROS_MASTER_URI"),
        "{err}"
    );
}

/// A `sensor_msgs/Range` topic, as a lab's sensor publishes it, arrives on the bridge's `range`
/// output: what the WHILL bridge takes to tighten its distance estimate.
#[test]
fn range_readings_from_ros_arrive_on_zenoh() {
    require_ros_tools();
    operator_binary("dressflow-baxter-bridge");
    let dir = TempDir::new("ros1-range");
    let ros = RosEnv {
        port: free_port(),
        home: dir.path().join("ros-home"),
    };
    std::fs::create_dir_all(&ros.home).unwrap();
    let (path, g) = bridge_graph(dir.path(), &ros.uri());
    let _master = ros.master();
    let _launcher = launch(&path, &[]);
    let session = peer(&g);
    let seen = Arc::new(Mutex::new(None));
    let sink = seen.clone();
    let _sub = session
        .declare_subscriber(format!("{}/baxter-bridge/range", g.graph.prefix()))
        .callback(move |s| {
            if let Ok(Sample {
                body: Body::Range(r),
                ..
            }) = Sample::decode(&s.payload().to_bytes())
            {
                *sink.lock().unwrap() = Some(r);
            }
        })
        .wait()
        .unwrap();
    let _publisher = Proc(
        ros.command("/usr/bin/rostopic")
            .args(["pub", "-r", "20", RANGE_TOPIC, "sensor_msgs/Range"])
            .arg("{radiation_type: 1, field_of_view: 0.1, min_range: 0.05, max_range: 2.5, range: 0.75}")
            .spawn()
            .expect("spawn rostopic pub"),
    );
    let r = eventually(Duration::from_secs(30), "range readings on zenoh", || {
        *seen.lock().unwrap()
    });
    // float32 on the ROS side.
    assert_eq!(
        (r.distance_m, r.min_m, r.max_m),
        (0.75, f64::from(0.05f32), 2.5),
        "{r:?}"
    );
    let status = eventually(Duration::from_secs(10), "the link's range count", || {
        link_status(&session, &g).filter(|s| s["ranges_received"].as_u64() > Some(0))
    });
    assert_eq!(status["registered"], true, "{status}");
}

/// Publishers and subscribers of every topic, as the master knows them: (publishers,
/// subscribers), each topic → node names.
fn system_state(ros: &RosEnv) -> (Value, Value) {
    let out = ros
        .command(PYTHON)
        .args([
            "-c",
            "import json, rosgraph; p, s, _ = rosgraph.Master('/probe').getSystemState(); \
             print(json.dumps([dict(p), dict(s)]))",
        ])
        .stdout(Stdio::piped())
        .output()
        .expect("ask the master for its state");
    assert!(out.status.success(), "rosgraph getSystemState failed");
    let v: Value = serde_json::from_slice(&out.stdout).expect("JSON from rosgraph");
    (v[0].clone(), v[1].clone())
}

/// The demonstration graph's Baxter bridge (dataflow.demo.yaml leaves its `command` input
/// unwired) on a real master: it reads the joint states the expert's hands make, and no joint
/// command is published, nor even advertised, so nothing fights the hands on the arms.
#[test]
fn in_the_demonstration_graph_the_bridge_never_commands_the_arms() {
    require_ros_tools();
    operator_binary("dressflow-baxter-bridge");
    let shipped: graph::Graph = serde_yaml::from_str(
        &std::fs::read_to_string(workspace_root().join("dataflow.demo.yaml")).unwrap(),
    )
    .unwrap();
    let node = shipped
        .nodes
        .iter()
        .find(|n| n.operator == "baxter-bridge")
        .expect("the demonstration graph has a Baxter bridge");
    assert!(node.inputs.is_empty(), "{:?}", node.inputs);

    let dir = TempDir::new("ros1-demonstration");
    let ros = RosEnv {
        port: free_port(),
        home: dir.path().join("ros-home"),
    };
    std::fs::create_dir_all(&ros.home).unwrap();
    let body = format!(
        "clock: wall
nodes:
  - id: {}
    operator: baxter-bridge
    outputs: [joint_state]
    params:
      backend: ros1
      ros_master_uri: {}
      ros_ip: 127.0.0.1
      speed_ratio: 0.4
",
        node.id,
        ros.uri()
    );
    let (path, g) = write_graph(dir.path(), "baxter-demonstration", &body, free_port());
    let _master = ros.master();
    let (_listener, commands) = ros.listen_joint_commands(dir.path());
    let _launcher = launch(&path, &[]);
    let _publisher = ros.publish_joint_states(0.2);
    let session = peer(&g);
    let bridge = format!("/dressflow_{}", node.id.replace('-', "_"));
    // 100 joint states at 50 Hz: two seconds in which a commanding bridge sends ~100 commands.
    eventually(Duration::from_secs(60), "100 joint states read", || {
        statuses(&session, &g)
            .into_iter()
            .find(|s| s.node == node.id)
            .filter(|s| s.operator_status["states_received"].as_u64() >= Some(100))
    });
    let (publishers, subscribers) = system_state(&ros);
    let of = |table: &Value, topic: &str| -> Vec<String> {
        table[topic]
            .as_array()
            .map(|a| {
                a.iter()
                    .filter_map(|n| n.as_str().map(String::from))
                    .collect()
            })
            .unwrap_or_default()
    };
    assert!(
        of(&subscribers, "/robot/joint_states").contains(&bridge),
        "{bridge} reads the joint states: {subscribers}"
    );
    for limb in ["left", "right"] {
        for topic in ["joint_command", "set_speed_ratio"] {
            let topic = format!("/robot/limb/{limb}/{topic}");
            assert!(
                !of(&publishers, &topic).contains(&bridge),
                "{bridge} advertises {topic}: {publishers}"
            );
        }
    }
    assert!(
        commands.lock().unwrap().is_empty(),
        "commands reached the arms: {:?}",
        commands.lock().unwrap()
    );
}
