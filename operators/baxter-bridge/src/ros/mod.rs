//! Backend `ros1`: the real Baxter through its ROS 1 master.
//!
//! ROS I/O runs on a thread of its own with a small tokio runtime (the operator's step runs
//! inside a zenoh callback and must not block). Joint states from ROS wait in a slot that each
//! tick empties onto `joint_state`; commands from the safety gate go the other way through a
//! watch channel, and the ROS side republishes the latest one at `command_rate_hz` until it is
//! `command_hold_ms` old, after which Baxter's own 0.2 s timeout makes the arm hold its pose.
mod link;
pub mod msgs;

pub use link::pick_arm_joints;

use crate::{check_master_uri, BaxterBridgeParams, JOINT_STATE, RANGE};
use link::{LimbCommands, LinkConfig, LinkStatus, Shared};
use msg::{ArmCommand, Body, CommandMode, JointCommand};
use operator::{lock, Context, Event, Operator, StepError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::sync::watch;
use tracing::{error, warn};

/// How long `stop` waits for the ROS thread to unregister from the master.
const STOP_WAIT: Duration = Duration::from_secs(2);

/// Baxter over ROS 1.
pub struct RosBaxter {
    period_ns: u64,
    shared: Arc<Shared>,
    /// Dropped at stop, which ends the ROS thread.
    commands: Option<watch::Sender<Option<LimbCommands>>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

/// Where the master is and who we are to it: params first, then the ROS environment.
fn resolve_master(p: &BaxterBridgeParams) -> Result<String, StepError> {
    let uri = match (&p.ros_master_uri, std::env::var("ROS_MASTER_URI")) {
        (Some(uri), _) => uri.clone(),
        (None, Ok(uri)) => {
            check_master_uri(&uri).map_err(|m| format!("environment ROS_MASTER_URI {m}"))?;
            uri
        }
        (None, Err(_)) => {
            return Err(
                "backend ros1 needs the ROS master: set the param ros_master_uri \
                 (e.g. http://baxter.local:11311) or the environment variable ROS_MASTER_URI"
                    .into(),
            )
        }
    };
    match &p.ros_ip {
        // roslibrust reads ROS_IP itself, and ROS_HOSTNAME before it. This runs before the
        // node starts any thread, so changing the environment here is safe.
        Some(ip) => {
            std::env::remove_var("ROS_HOSTNAME");
            std::env::set_var("ROS_IP", ip);
        }
        None if std::env::var_os("ROS_HOSTNAME").is_some() => {}
        None if std::env::var_os("ROS_IP").is_some() => {
            let ip = std::env::var("ROS_IP").unwrap_or_default();
            if ip.parse::<std::net::Ipv4Addr>().is_err() {
                return Err(format!(
                    "environment ROS_IP must be an IPv4 address such as 192.168.1.10, got `{ip}`"
                )
                .into());
            }
        }
        None => {
            return Err(
                "backend ros1 needs this machine's address as the robot reaches it: \
                 set the param ros_ip (e.g. 192.168.1.10) or the environment variable ROS_IP"
                    .into(),
            )
        }
    }
    Ok(uri)
}

/// A ROS name for this node: `/dressflow_` and the node id with anything but letters and
/// digits as `_`.
fn ros_node_name(node_id: &str) -> String {
    let id: String = node_id
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect();
    format!("/dressflow_{id}")
}

impl RosBaxter {
    pub fn new(
        p: &BaxterBridgeParams,
        node_id: &str,
        commands: bool,
    ) -> Result<RosBaxter, StepError> {
        let master_uri = resolve_master(p)?;
        let cfg = LinkConfig {
            master_uri: master_uri.clone(),
            node_name: ros_node_name(node_id),
            command_period: Duration::from_secs_f64(1.0 / p.command_rate_hz),
            command_hold: Duration::from_millis(p.command_hold_ms),
            speed_ratio: p.speed_ratio,
            range_topic: p.range_topic.clone(),
            commands,
        };
        let shared = Arc::new(Shared {
            latest: Mutex::new(None),
            latest_range: Mutex::new(None),
            status: Mutex::new(LinkStatus {
                master_uri,
                ..Default::default()
            }),
        });
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(|e| format!("cannot start the ROS runtime: {e}"))?;
        let (commands, receiver) = watch::channel(None);
        let thread = {
            let shared = shared.clone();
            let span = tracing::Span::current();
            std::thread::Builder::new()
                .name("ros1".into())
                .spawn(move || {
                    let _enter = span.enter();
                    runtime.block_on(link::serve(cfg, receiver, shared));
                })
                .map_err(|e| format!("cannot start the ROS thread: {e}"))?
        };
        Ok(RosBaxter {
            period_ns: (1e9 / p.rate_hz) as u64,
            shared,
            commands: Some(commands),
            thread: Some(thread),
        })
    }
}

/// One arm's command for Baxter; joints with a non-finite value are left out.
fn limb_command(arm: &ArmCommand) -> msgs::JointCommand {
    let (names, command) = arm
        .names
        .iter()
        .zip(&arm.positions)
        .filter(|(_, q)| q.is_finite())
        .map(|(n, &q)| (n.clone(), q))
        .unzip();
    let mode = match arm.mode {
        CommandMode::Position => 1,
        CommandMode::Velocity => 2,
        CommandMode::Torque => 3,
        CommandMode::RawPosition => 4,
    };
    msgs::JointCommand {
        mode,
        command,
        names,
    }
}

/// Both arms' commands as the two ROS messages.
pub fn limb_commands(cmd: &JointCommand) -> [msgs::JointCommand; 2] {
    [limb_command(&cmd.left), limb_command(&cmd.right)]
}

impl Operator for RosBaxter {
    fn tick_period_ns(&self) -> Option<u64> {
        Some(self.period_ns)
    }

    fn step(&mut self, ctx: &mut Context, event: Event<'_>) -> Result<(), StepError> {
        match event {
            Event::Input { sample, .. } => {
                if let (Body::JointCommand(cmd), Some(commands)) = (&sample.body, &self.commands) {
                    commands.send_replace(Some(LimbCommands(limb_commands(cmd))));
                }
            }
            Event::Tick => {
                if let Some(state) = lock(&self.shared.latest).take() {
                    ctx.emit(JOINT_STATE, Body::JointState(state))?;
                }
                if let Some(range) = lock(&self.shared.latest_range).take() {
                    ctx.emit(RANGE, Body::Range(range))?;
                }
            }
            _ => {}
        }
        Ok(())
    }

    fn stop(&mut self, _ctx: &mut Context) {
        // Stops republishing (the arm holds) and unregisters from the master.
        self.commands = None;
        if let Some(thread) = self.thread.take() {
            let deadline = Instant::now() + STOP_WAIT;
            while !thread.is_finished() && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(10));
            }
            if !thread.is_finished() {
                warn!("the ROS thread did not end within {STOP_WAIT:?}");
            } else if thread.join().is_err() {
                error!("the ROS thread panicked");
            }
        }
    }

    fn status(&self) -> serde_json::Value {
        serde_json::to_value(&*lock(&self.shared.status)).unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn non_finite_joints_are_left_out() {
        let arm = ArmCommand {
            names: vec!["left_s0".into(), "left_s1".into(), "left_e0".into()],
            positions: vec![0.5, f64::NAN, f64::INFINITY],
            mode: CommandMode::Position,
        };
        let c = limb_command(&arm);
        assert_eq!(c.mode, 1);
        assert_eq!(c.names, vec!["left_s0".to_string()]);
        assert_eq!(c.command, vec![0.5]);
    }

    #[test]
    fn node_names_are_valid_ros_names() {
        assert_eq!(ros_node_name("baxter-bridge"), "/dressflow_baxter_bridge");
    }
}
