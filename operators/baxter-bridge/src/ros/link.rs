//! The ROS side of the bridge: one task that registers with the master, forwards joint states
//! and republishes the held command, and registers again whenever the master forgets it.
//!
//! roslibrust does not re-register after a master restart (nor do rospy and roscpp), so a
//! watchdog asks the master every second whether it still knows this node; when it does not
//! (a new master on the same URI), the node handle is rebuilt from scratch.
use super::msgs;
use msg::{JointState, Range, JOINT_NAMES};
use operator::lock;
use roslibrust::ros1::{MasterClient, NodeHandle, Publisher, Subscriber};
use serde::Serialize;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::watch;
use tokio::time::{timeout, Instant, MissedTickBehavior};
use tracing::{error, info, warn};

pub const JOINT_STATES: &str = "/robot/joint_states";
const LIMBS: [&str; 2] = ["left", "right"];

/// A master that does not answer within this is treated as absent.
const MASTER_TIMEOUT: Duration = Duration::from_secs(5);
/// How often the master is asked whether it still knows this node.
const WATCHDOG_PERIOD: Duration = Duration::from_secs(1);
/// Bounds of the retry backoff while the master is absent.
const FIRST_RETRY: Duration = Duration::from_millis(250);
const LAST_RETRY: Duration = Duration::from_secs(8);

/// How to reach the master and what to do there.
#[derive(Clone, Debug)]
pub struct LinkConfig {
    pub master_uri: String,
    /// This node's ROS name, e.g. `/dressflow_baxter_bridge`.
    pub node_name: String,
    pub command_period: Duration,
    pub command_hold: Duration,
    pub speed_ratio: Option<f64>,
    pub range_topic: Option<String>,
    /// Whether the bridge commands the arms (its `command` input is wired). A demonstration
    /// graph leaves it unwired: then no command topic is even advertised, so nothing can
    /// fight the expert's hands on the arms.
    pub commands: bool,
}

/// Both limbs' commands, ready for ROS.
#[derive(Clone, Debug, PartialEq)]
pub struct LimbCommands(pub [msgs::JointCommand; 2]);

/// What the operator reports about the link (status queryable).
#[derive(Serialize, Clone, Debug, Default)]
pub struct LinkStatus {
    pub master_uri: String,
    pub registered: bool,
    /// Registrations so far (a master restart adds one).
    pub connections: u64,
    pub last_error: Option<String>,
    pub states_received: u64,
    pub commands_published: u64,
    pub ranges_received: u64,
}

/// What the task shares with the operator.
pub struct Shared {
    /// Newest joint state not yet emitted.
    pub latest: Mutex<Option<JointState>>,
    /// Newest range reading not yet emitted.
    pub latest_range: Mutex<Option<Range>>,
    pub status: Mutex<LinkStatus>,
}

/// The last command and when it arrived.
struct Held {
    at: Instant,
    commands: LimbCommands,
}

/// Why a registration ended.
enum Ended {
    Shutdown,
    Forgotten(String),
}

/// Runs until the operator drops its command sender.
pub async fn serve(
    cfg: LinkConfig,
    mut commands: watch::Receiver<Option<LimbCommands>>,
    shared: Arc<Shared>,
) {
    let mut held: Option<Held> = None;
    let mut retry = FIRST_RETRY;
    loop {
        let open = timeout(MASTER_TIMEOUT, Registration::open(&cfg));
        let Some(opened) = holding(open, &mut commands, &mut held).await else {
            return;
        };
        let opened = opened.unwrap_or_else(|_| Err(format!("no answer within {MASTER_TIMEOUT:?}")));
        let registration = match opened {
            Ok(r) => r,
            Err(e) => {
                let message = format!(
                    "cannot register with the ROS master at {} ({e}): start roscore there or fix \
                     ROS_MASTER_URI / the node's ros_master_uri param; retrying in {retry:?}",
                    cfg.master_uri
                );
                error!("{message}");
                set_unregistered(&shared, message);
                let pause = tokio::time::sleep(retry);
                if holding(pause, &mut commands, &mut held).await.is_none() {
                    return;
                }
                retry = (retry * 2).min(LAST_RETRY);
                continue;
            }
        };
        retry = FIRST_RETRY;
        {
            let mut s = lock(&shared.status);
            s.registered = true;
            s.connections += 1;
            s.last_error = None;
        }
        info!(master = %cfg.master_uri, node = %cfg.node_name, "registered with the ROS master");
        match registration
            .run(&cfg, &mut commands, &mut held, &shared)
            .await
        {
            Ended::Shutdown => return,
            Ended::Forgotten(why) => {
                warn!(master = %cfg.master_uri, "{why}: registering again");
                set_unregistered(&shared, why);
            }
        }
    }
}

/// Takes the newest command, stamped now. False when the operator has stopped.
fn take_command(
    changed: Result<(), watch::error::RecvError>,
    commands: &mut watch::Receiver<Option<LimbCommands>>,
    held: &mut Option<Held>,
) -> bool {
    if changed.is_err() {
        return false;
    }
    *held = commands.borrow_and_update().clone().map(|commands| Held {
        at: Instant::now(),
        commands,
    });
    true
}

/// Awaits `until` while keeping the held command current; None when the operator stopped.
async fn holding<T>(
    until: impl std::future::Future<Output = T>,
    commands: &mut watch::Receiver<Option<LimbCommands>>,
    held: &mut Option<Held>,
) -> Option<T> {
    tokio::pin!(until);
    loop {
        tokio::select! {
            done = &mut until => return Some(done),
            changed = commands.changed() => {
                if !take_command(changed, commands, held) {
                    return None;
                }
            }
        }
    }
}

/// The next range message, or never without a range topic.
async fn next_range(
    sub: &mut Option<Subscriber<msgs::Range>>,
) -> Option<Result<msgs::Range, String>> {
    match sub {
        Some(s) => s.next().await.map(|r| r.map_err(|e| e.to_string())),
        None => std::future::pending().await,
    }
}

fn set_unregistered(shared: &Shared, error: String) {
    let mut s = lock(&shared.status);
    s.registered = false;
    s.last_error = Some(error);
}

/// One registration with a master: the node and its topics.
struct Registration {
    _node: NodeHandle,
    master: MasterClient,
    joint_states: Subscriber<msgs::JointState>,
    range: Option<Subscriber<msgs::Range>>,
    joint_commands: Option<[Publisher<msgs::JointCommand>; 2]>,
    /// Latched, so Baxter keeps the ratio; held so the latch lives as long as the registration.
    _speed_ratio: Vec<Publisher<msgs::Float64>>,
}

impl Registration {
    async fn open(cfg: &LinkConfig) -> Result<Registration, String> {
        let text = |e: roslibrust::ros1::NodeError| e.to_string();
        let node = NodeHandle::new(&cfg.master_uri, &cfg.node_name)
            .await
            .map_err(text)?;
        let joint_states = node.subscribe(JOINT_STATES, 1).await.map_err(text)?;
        let range = match &cfg.range_topic {
            Some(topic) => Some(node.subscribe(topic, 1).await.map_err(text)?),
            None => None,
        };
        let mut joint_commands = Vec::new();
        let mut speed_ratio = Vec::new();
        if cfg.commands {
            for limb in LIMBS {
                let topic = format!("/robot/limb/{limb}/joint_command");
                joint_commands.push(node.advertise(&topic, 1, false).await.map_err(text)?);
            }
        }
        if let Some(ratio) = cfg.speed_ratio.filter(|_| cfg.commands) {
            for limb in LIMBS {
                let topic = format!("/robot/limb/{limb}/set_speed_ratio");
                let p = node.advertise(&topic, 1, true).await.map_err(text)?;
                p.publish(&msgs::Float64 { data: ratio })
                    .await
                    .map_err(|e| e.to_string())?;
                speed_ratio.push(p);
            }
        }
        let client_uri = node.get_client_uri().await.map_err(text)?;
        let master = MasterClient::new(&cfg.master_uri, client_uri, &cfg.node_name)
            .await
            .map_err(|e| e.to_string())?;
        let joint_commands = match cfg.commands {
            true => Some(
                joint_commands
                    .try_into()
                    .map_err(|_| "one publisher per limb".to_string())?,
            ),
            false => None,
        };
        Ok(Registration {
            _node: node,
            master,
            joint_states,
            range,
            joint_commands,
            _speed_ratio: speed_ratio,
        })
    }

    async fn run(
        mut self,
        cfg: &LinkConfig,
        commands: &mut watch::Receiver<Option<LimbCommands>>,
        held: &mut Option<Held>,
        shared: &Shared,
    ) -> Ended {
        let mut republish = tokio::time::interval(cfg.command_period);
        republish.set_missed_tick_behavior(MissedTickBehavior::Skip);
        let mut watchdog = tokio::time::interval(WATCHDOG_PERIOD);
        watchdog.set_missed_tick_behavior(MissedTickBehavior::Skip);
        let mut master_lost = false;
        let mut warned_names = false;
        loop {
            tokio::select! {
                changed = commands.changed() => {
                    if !take_command(changed, commands, held) {
                        return Ended::Shutdown;
                    }
                }
                msg = self.joint_states.next() => match msg {
                    Some(Ok(m)) => match pick_arm_joints(&m) {
                        Ok(state) => {
                            *lock(&shared.latest) = Some(state);
                            lock(&shared.status).states_received += 1;
                        }
                        Err(missing) if !warned_names => {
                            warned_names = true;
                            warn!("{JOINT_STATES} lacks arm joint `{missing}`: such messages are dropped");
                        }
                        Err(_) => {}
                    },
                    Some(Err(e)) => warn!("bad message on {JOINT_STATES}: {e}"),
                    None => return Ended::Forgotten(format!("the subscription to {JOINT_STATES} closed")),
                },
                msg = next_range(&mut self.range) => match msg {
                    Some(Ok(r)) => {
                        *lock(&shared.latest_range) = Some(Range {
                            distance_m: f64::from(r.range),
                            min_m: f64::from(r.min_range),
                            max_m: f64::from(r.max_range),
                        });
                        lock(&shared.status).ranges_received += 1;
                    }
                    Some(Err(e)) => warn!("bad range message: {e}"),
                    None => return Ended::Forgotten("the range subscription closed".to_string()),
                },
                _ = republish.tick() => {
                    let fresh = held.as_ref().filter(|h| h.at.elapsed() <= cfg.command_hold);
                    if let (Some(h), Some(publishers)) = (fresh, &self.joint_commands) {
                        for (publisher, command) in publishers.iter().zip(&h.commands.0) {
                            if let Err(e) = publisher.publish(command).await {
                                error!("publishing a joint command failed: {e}");
                            }
                        }
                        lock(&shared.status).commands_published += 1;
                    }
                }
                _ = watchdog.tick() => {
                    let answer = timeout(MASTER_TIMEOUT, self.master.get_system_state())
                        .await
                        .map_err(|_| format!("no answer within {MASTER_TIMEOUT:?}"))
                        .and_then(|r| r.map_err(|e| e.to_string()));
                    match answer {
                        Ok(state) if !state.is_subscribed(JOINT_STATES, &cfg.node_name) => {
                            return Ended::Forgotten("the ROS master no longer knows this node (it restarted?)".into());
                        }
                        Ok(_) if master_lost => {
                            info!(master = %cfg.master_uri, "the ROS master answers again");
                            master_lost = false;
                        }
                        Err(e) if !master_lost => {
                            master_lost = true;
                            warn!(master = %cfg.master_uri, "the ROS master does not answer ({e}); topics already connected keep working");
                        }
                        _ => {}
                    }
                }
            }
        }
    }
}

/// Baxter's 14 arm joints out of a joint-state message (which also carries the head and the
/// grippers, in any order). Err names the first arm joint missing.
pub fn pick_arm_joints(m: &msgs::JointState) -> Result<JointState, &'static str> {
    let index = |joint: &'static str| m.name.iter().position(|n| n == joint).ok_or(joint);
    let mut positions = [0.0; 14];
    let mut velocities = [0.0; 14];
    let has_velocities = m.velocity.len() == m.name.len();
    for (j, joint) in JOINT_NAMES.iter().enumerate() {
        let i = index(joint)?;
        positions[j] = *m.position.get(i).ok_or(*joint)?;
        if has_velocities {
            velocities[j] = m.velocity[i];
        }
    }
    Ok(JointState {
        positions,
        velocities: has_velocities.then_some(velocities),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn baxter_names() -> Vec<String> {
        let mut names: Vec<String> = [
            "head_pan",
            "l_gripper_l_finger_joint",
            "l_gripper_r_finger_joint",
            "r_gripper_l_finger_joint",
            "r_gripper_r_finger_joint",
        ]
        .iter()
        .chain(JOINT_NAMES.iter())
        .map(|s| s.to_string())
        .collect();
        names.reverse();
        names
    }

    #[test]
    fn picks_arm_joints_by_name_in_any_order() {
        let name = baxter_names();
        let position: Vec<f64> = (0..name.len()).map(|i| i as f64).collect();
        let m = msgs::JointState {
            name: name.clone(),
            position: position.clone(),
            ..Default::default()
        };
        let s = pick_arm_joints(&m).unwrap();
        for (j, joint) in JOINT_NAMES.iter().enumerate() {
            let i = name.iter().position(|n| n == joint).unwrap();
            assert_eq!(s.positions[j], position[i], "{joint}");
        }
        assert_eq!(s.velocities, None, "no velocities were sent");
    }

    #[test]
    fn a_missing_arm_joint_is_named() {
        let mut m = msgs::JointState {
            name: baxter_names(),
            position: vec![0.0; 19],
            velocity: vec![1.0; 19],
            ..Default::default()
        };
        assert_eq!(pick_arm_joints(&m).unwrap().velocities, Some([1.0; 14]));
        let i = m.name.iter().position(|n| n == "right_w1").unwrap();
        m.name.remove(i);
        m.position.pop();
        assert_eq!(pick_arm_joints(&m), Err("right_w1"));
    }
}
