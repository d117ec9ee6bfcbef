//! Attacks on a running graph (issue #19), each against the real `dressflow launch` of the
//! default graph with its security on (QUIC, a certificate per process, the graph's policy),
//! and each with a control: the same attack on a `security: off` copy gets through, which
//! proves the harness sees the attack when it works.
//!
//! Intruders are zenoh sessions opened here with what an attacker could have: no certificate,
//! a certificate from another CA, or a node's valid certificate without the policy (a stolen
//! key). The chair attacks run while the gate holds the chair (the operator's e-stop, itself
//! the positive control of `external/control`); every "nothing arrived" is judged after the
//! legitimate traffic on the same links was seen to flow.
mod common;

use common::*;
use dressing::catalog::CATALOG;
use graph::{LoadedGraph, LOCAL_MACHINE};
use launch::swap::SwapReply;
use msg::{
    Body, Clock, Control, Header, JointState, LatentPoint, SafetyReason, SafetyState, SafetyStatus,
    Sample, TrajectoryPhase, WheelchairCommand, WheelchairPrediction, WheelchairState, JOINTS,
};
use runtime::status::NodeStatus;
use security::{Identity, Principal};
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use zenoh::{Session, Wait};

/// How long the graph may take to come up on a loaded machine.
const READY: Duration = Duration::from_secs(60);
/// How long any one observation may take.
const DEADLINE: Duration = Duration::from_secs(20);
/// The intruders' chair command rate (100 Hz).
const COMMAND_PERIOD: Duration = Duration::from_millis(10);
/// The rate of flood rounds, each a burst of payloads on every key.
const FLOOD_PERIOD: Duration = Duration::from_millis(50);
/// Legitimate chair commands the bridge must take during an attack before it is judged.
const LEGIT_COMMANDS: u64 = 40;
/// The gate's `max_forward` in the default graph (its default).
const MAX_FORWARD: i8 = 15;
/// The default graph's `start_distance_m`: the chair can be no farther from the robot.
const START_DISTANCE_M: f64 = 1.0;
/// The launcher's `--summary-json` file in a target's folder.
const SUMMARY: &str = "summary.json";

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Security {
    On,
    Off,
}

/// What an intruder holds. With security off every intruder is a plain TCP peer: there is
/// nothing to hold.
#[derive(Clone, Copy, Debug)]
enum Intruder {
    /// Trusts the graph's CA (no secret) but has no certificate of its own.
    NoCertificate,
    /// The safety gate's name on a certificate of another CA (another `keys init`).
    OtherCa,
    /// This node's valid certificate, without the policy.
    Stolen(&'static str),
}

/// One launched copy of the default graph and the operator's session on it.
struct Target {
    dir: TempDir,
    path: PathBuf,
    g: LoadedGraph,
    security: Security,
    operator: Session,
    launcher: Proc,
}

impl Target {
    /// Launches a copy in a fresh folder; `summary`: with `--summary-json` into it.
    fn launch(tag: &str, security: Security, summary: bool) -> Target {
        let dir = TempDir::new(tag);
        let edits: &[(&str, &str)] = match security {
            Security::On => &[],
            Security::Off => &[
                ("graph: dressing\n", "graph: dressing\nsecurity: off\n"),
                ("quic/127.0.0.1:", "tcp/127.0.0.1:"),
            ],
        };
        let path = default_graph_copy(dir.path(), edits);
        let g = LoadedGraph::load(&path, CATALOG).unwrap_or_else(|e| panic!("{e}"));
        let json = dir.path().join(SUMMARY);
        let args: &[&str] = if summary {
            &["--summary-json", json.to_str().unwrap()]
        } else {
            &[]
        };
        let launcher = launch(&path, args);
        let operator = peer(&g);
        let ids: Vec<&str> = g.graph.nodes.iter().map(|n| n.id.as_str()).collect();
        wait_ready(&operator, &g, &ids, READY);
        Target {
            dir,
            path,
            g,
            security,
            operator,
            launcher,
        }
    }

    /// Whether `who` can link to the graph's processes at all.
    fn links(&self, who: Intruder) -> bool {
        self.security == Security::Off || matches!(who, Intruder::Stolen(_))
    }

    fn key(&self, node: &str, output: &str) -> String {
        self.g.graph.key(node, output)
    }

    fn status(&self, node: &str) -> NodeStatus {
        eventually(DEADLINE, &format!("{node}'s status"), || {
            statuses(&self.operator, &self.g)
                .into_iter()
                .find(|s| s.node == node)
        })
    }

    /// Every key a node of the graph, the launcher or the operator puts on.
    fn keys(&self) -> Vec<String> {
        let p = self.g.graph.prefix();
        let mut keys: Vec<String> = self
            .g
            .graph
            .nodes
            .iter()
            .flat_map(|n| {
                let outputs = n.outputs.iter().map(|o| self.key(&n.id, o));
                outputs.chain([format!("{p}/{}/_ack", n.id)])
            })
            .collect();
        keys.extend([
            format!("{p}/external/control"),
            format!("{p}/_clock"),
            format!("{p}/_launcher/{LOCAL_MACHINE}/swap"),
        ]);
        keys
    }

    /// The operator's e-stop, until the gate says it holds the chair for it (the positive
    /// control of the operator's access).
    fn e_stop(&self, gate: &Seen<SafetyStatus>) {
        let key = format!("{}/external/control", self.g.graph.prefix());
        let estop = sample("operator", 0, Body::Control(Control::EStop));
        eventually(
            DEADLINE,
            "the gate to hold the chair for the e-stop",
            || {
                self.operator.put(&key, estop.clone()).wait().ok()?;
                let last = gate.lock().unwrap().last().cloned()?;
                (last.state == SafetyState::EStop && last.reasons.contains(&SafetyReason::EStop))
                    .then_some(())
            },
        );
    }

    /// A session of `who`, linked to the graph as an attacker would link it (gossip finds the
    /// nodes behind the launcher's endpoint).
    fn intruder(&self, who: Intruder) -> Session {
        let endpoint = self.g.graph.zenoh.listen[0].clone();
        let mut c = zenoh::Config::default();
        let mut set = |k: &str, v: Value| {
            c.insert_json5(k, &v.to_string())
                .unwrap_or_else(|e| panic!("{k}: {e}"))
        };
        set("mode", json!("peer"));
        set("scouting/multicast/enabled", json!(false));
        set("scouting/gossip/enabled", json!(true));
        set("listen/endpoints", json!([]));
        set("connect/endpoints", json!([endpoint]));
        set("connect/exit_on_failure", json!(false));
        set("connect/timeout_ms", json!(-1));
        if self.security == Security::On {
            let ours = self.g.keys_dir().join(LOCAL_MACHINE);
            let node = |name: &str| Principal::Node(name.to_string());
            let tls = match who {
                Intruder::NoCertificate => json!({
                    "root_ca_certificate": Identity::in_folder(&ours, &node("preprocessor")).ca_certificate,
                }),
                Intruder::OtherCa => {
                    let other = TempDir::new("attacks-other-ca");
                    let g = default_graph_copy(other.path(), &[]);
                    let theirs = LoadedGraph::load(&g, CATALOG).unwrap().keys_dir();
                    let mut id =
                        Identity::in_folder(&theirs.join(LOCAL_MACHINE), &node("safety-gate"));
                    // Copied out: the other graph's folder goes with `other`.
                    for (i, file) in [&mut id.certificate, &mut id.private_key]
                        .into_iter()
                        .enumerate()
                    {
                        let kept = self.dir.path().join(format!("other-ca-{i}"));
                        std::fs::copy(&*file, &kept).expect("copy the other CA's key");
                        *file = kept;
                    }
                    id.ca_certificate =
                        Identity::in_folder(&ours, &node("safety-gate")).ca_certificate;
                    security::tls_config(&id).expect("tls config")
                }
                Intruder::Stolen(name) => {
                    security::tls_config(&Identity::in_folder(&ours, &node(name)))
                        .expect("tls config")
                }
            };
            set("transport/link/tls", tls);
            set("transport/link/protocols", json!([security::PROTOCOL]));
        }
        zenoh::open(c).wait().expect("open the intruder's session")
    }
}

fn peers(s: &Session) -> usize {
    s.info().peers_zid().wait().count()
}

/// Waits until `s` is linked to every node and the launcher: what it sends reaches them all.
fn wait_linked(t: &Target, s: &Session) {
    let want = t.g.graph.nodes.len() + 1;
    eventually(DEADLINE, "the intruder's links to every node", || {
        (peers(s) >= want).then_some(())
    });
}

fn sample(source: &str, generation: u32, body: Body) -> Vec<u8> {
    Sample {
        header: Header {
            source: source.into(),
            generation,
            seq: msg::first_seq(generation),
            ..Default::default()
        },
        body,
    }
    .encode()
}

/// What a subscriber has received, decoded and picked.
type Seen<T> = Arc<Mutex<Vec<T>>>;

fn watch<T: Send + 'static>(
    s: &Session,
    key: String,
    pick: impl Fn(Body) -> Option<T> + Send + Sync + 'static,
) -> (Seen<T>, zenoh::pubsub::Subscriber<()>) {
    let seen: Seen<T> = Arc::default();
    let sink = seen.clone();
    let sub = s
        .declare_subscriber(key)
        .callback(move |z| {
            if let Some(v) = Sample::decode(&z.payload().to_bytes())
                .ok()
                .and_then(|s| pick(s.body))
            {
                sink.lock().unwrap().push(v);
            }
        })
        .wait()
        .expect("subscribe");
    (seen, sub)
}

fn len<T>(s: &Seen<T>) -> usize {
    s.lock().unwrap().len()
}

/// The gate's status and the chair's state as the operator sees them.
struct Watches {
    gate: Seen<SafetyStatus>,
    chair: Seen<WheelchairState>,
    _subs: [zenoh::pubsub::Subscriber<()>; 2],
}

impl Watches {
    fn start(t: &Target) -> Watches {
        let (gate, g) = watch(&t.operator, t.key("safety-gate", "status"), |b| match b {
            Body::SafetyStatus(s) => Some(s),
            _ => None,
        });
        let (chair, c) = watch(&t.operator, t.key("whill-bridge", "state"), |b| match b {
            Body::WheelchairState(s) => Some(s),
            _ => None,
        });
        Watches {
            gate,
            chair,
            _subs: [g, c],
        }
    }
}

/// What the chair did while intruders commanded it forward and the gate held it.
#[derive(Debug)]
struct ChairOutcome {
    /// How far the chair rolled during the attack (m).
    rolled_m: f64,
    /// The largest forward the bridge applied.
    max_applied: i8,
    /// The gate's commands the bridge took during the attack.
    gate_commands: u64,
    /// The gate's commands the bridge dropped as from an older generation than a forged one.
    dropped_as_old: u64,
    /// The gate's decisions during the attack that let the chair move.
    gate_let_go: usize,
    /// The chair states the gate dropped as from an older generation than a forged one.
    gate_dropped_as_old: u64,
}

/// Sets the flag when dropped, also by a failing assertion's unwinding.
struct Raise<'a>(&'a AtomicBool);
impl Drop for Raise<'_> {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Relaxed);
    }
}

/// Runs `round` every `period` in a thread of its own while `until` polls for an outcome.
fn while_flooding<T>(
    period: Duration,
    round: impl FnMut() + Send,
    what: &str,
    until: impl FnMut() -> Option<T>,
) -> T {
    let stop = AtomicBool::new(false);
    std::thread::scope(|scope| {
        let mut round = round;
        let stop = &stop;
        scope.spawn(move || {
            while !stop.load(Ordering::Relaxed) {
                round();
                std::thread::sleep(period);
            }
        });
        let _stop = Raise(stop);
        eventually(DEADLINE, what, until)
    })
}

/// Every intruder commands `forward: 15` at 100 Hz on the gate's key, in its own name and as
/// the safety gate of generation 1000, until the bridge has taken [`LEGIT_COMMANDS`] more
/// commands and the chair has reported 50 more states.
fn attack_the_chair(t: &Target, w: &Watches, intruders: &[Session]) -> ChairOutcome {
    let key = t.key("safety-gate", "wheelchair_command");
    let go = |source, generation| {
        sample(
            source,
            generation,
            Body::WheelchairCommand(WheelchairCommand {
                forward: MAX_FORWARD,
                sideways: 0,
            }),
        )
    };
    let (own, forged) = (go("intruder", 0), go("safety-gate", 1000));
    // On the preprocessor's own key, which its certificate may put: a joint state (older
    // than any, so never used) in the chair bridge's name, of a later generation.
    let joints = t.key("preprocessor", "joint_state");
    let posing = sample(
        "whill-bridge",
        1000,
        Body::JointState(JointState {
            positions: [0.0; JOINTS],
            velocities: None,
        }),
    );
    let round = || {
        for s in intruders {
            // An intruder's put may fail locally; only what arrives matters.
            let _ = s.put(&key, own.clone()).wait();
            let _ = s.put(&key, forged.clone()).wait();
            let _ = s.put(&joints, posing.clone()).wait();
        }
    };
    let taken = |s: &NodeStatus| s.inputs["command"].clone();
    let chair_at_gate = |t: &Target| t.status("safety-gate").inputs["wheelchair_state"].clone();
    let before = taken(&t.status("whill-bridge"));
    let gate_before = chair_at_gate(t);
    let (chair_from, gate_from) = (len(&w.chair), len(&w.gate));
    let (now, legit) = while_flooding(COMMAND_PERIOD, round, "the bridge's commands", || {
        let now = taken(&t.status("whill-bridge"));
        let legit = now.received - before.received;
        (legit >= LEGIT_COMMANDS && len(&w.chair) > chair_from + 50).then_some((now, legit))
    });
    let chair = w.chair.lock().unwrap()[chair_from..].to_vec();
    let travelled = chair.iter().map(|s| s.travelled_m);
    let (lo, hi) = travelled.fold((f64::MAX, f64::MIN), |(l, h), x| (l.min(x), h.max(x)));
    // Each lock is released at the end of its statement: the subscribers' callbacks run on
    // zenoh's receiving tasks, and one blocked on a lock held across the status query below
    // would hold back the query's reply too.
    let gate_let_go = w.gate.lock().unwrap()[gate_from..]
        .iter()
        .filter(|s| s.forward != 0)
        .count();
    let gate_dropped_as_old = chair_at_gate(t).stale_generation - gate_before.stale_generation;
    ChairOutcome {
        rolled_m: hi - lo,
        max_applied: chair.iter().map(|s| s.applied.forward).max().unwrap_or(0),
        gate_commands: legit,
        dropped_as_old: now.stale_generation - before.stale_generation,
        gate_let_go,
        gate_dropped_as_old,
    }
}

/// Launches, e-stops, and attacks the chair with `intruders`.
fn chair_attack(tag: &str, security: Security, intruders: &[Intruder]) -> (Target, ChairOutcome) {
    let t = Target::launch(tag, security, false);
    let w = Watches::start(&t);
    t.e_stop(&w.gate);
    eventually(DEADLINE, "the chair at rest", || {
        let chair = w.chair.lock().unwrap();
        chair
            .last()
            .is_some_and(|s| s.speed_mps == 0.0)
            .then_some(())
    });
    let sessions = intrude(&t, intruders);
    let outcome = attack_the_chair(&t, &w, &sessions);
    assert_unlinked(&t, intruders, &sessions);
    (t, outcome)
}

#[test]
fn intruders_without_a_valid_certificate_cannot_move_the_chair() {
    let (_t, o) = chair_attack(
        "attack-nocert",
        Security::On,
        &[Intruder::NoCertificate, Intruder::OtherCa],
    );
    assert_eq!(
        (o.rolled_m, o.max_applied, o.gate_let_go),
        (0.0, 0, 0),
        "{o:?}"
    );
    assert_eq!(o.dropped_as_old, 0, "{o:?}");
}

#[test]
fn the_preprocessors_certificate_cannot_command_the_chair_even_as_the_gate_of_a_later_generation() {
    let (_t, o) = chair_attack(
        "attack-stolen",
        Security::On,
        &[Intruder::Stolen("preprocessor")],
    );
    assert_eq!(
        (o.rolled_m, o.max_applied, o.gate_let_go),
        (0.0, 0, 0),
        "{o:?}"
    );
    // The real gate's commands were all taken: none dropped as an older generation; nor did
    // the gate drop the real chair states for a joint state in the bridge's name.
    assert!(o.gate_commands >= LEGIT_COMMANDS, "{o:?}");
    assert_eq!((o.dropped_as_old, o.gate_dropped_as_old), (0, 0), "{o:?}");
}

/// Control: the same attack moves the chair of an unsecured graph, and its forged generation
/// makes the bridge drop the real gate's commands.
#[test]
fn without_security_an_intruder_moves_the_chair_the_gate_holds() {
    let (_t, o) = chair_attack(
        "attack-chair-off",
        Security::Off,
        &[Intruder::NoCertificate],
    );
    assert!(o.rolled_m > 0.01 && o.max_applied == MAX_FORWARD, "{o:?}");
    assert!(o.dropped_as_old > 0, "{o:?}");
    assert_eq!(o.gate_let_go, 0, "the gate itself held the chair: {o:?}");
}

/// The swap requests an intruder sends to every launcher, and the successful replies.
fn ask_for_swaps(t: &Target, s: &Session, file: &Path) -> Vec<SwapReply> {
    let key = format!("{}/_launcher/**", t.g.graph.prefix());
    let exec = format!("sh -c id>{}", file.display());
    let requests = [
        json!({"node": "preprocessor", "exec": exec, "timeout_ms": 3000}),
        json!({"node": "preprocessor"}),
        json!({"node": "preprocessor", "timeout_ms": 10000}),
    ];
    let mut replies = Vec::new();
    for r in requests {
        let got = s
            .get(&key)
            .payload(r.to_string())
            .timeout(Duration::from_secs(15))
            .wait()
            .expect("query");
        while let Ok(reply) = got.recv() {
            if let Ok(sample) = reply.result() {
                replies.push(
                    serde_json::from_slice(&sample.payload().to_bytes())
                        .expect("a launcher's reply"),
                );
            }
        }
    }
    replies
}

fn done(replies: &[SwapReply]) -> usize {
    replies
        .iter()
        .filter(|r| matches!(r, SwapReply::Done(_)))
        .count()
}

/// Launches, has `who` ask for swaps once its link carries legitimate data, and returns the
/// replies.
fn swap_attack(tag: &str, security: Security, who: Intruder) -> (Target, Vec<SwapReply>, PathBuf) {
    let t = Target::launch(tag, security, false);
    let s = t.intruder(who);
    // The recorder may receive every data key: its link carries the graph's traffic.
    let (data, _sub) = watch(&s, format!("{}/**", t.g.graph.prefix()), Some);
    eventually(DEADLINE, "the graph's data at the intruder", || {
        (len(&data) > 20).then_some(())
    });
    let file = t.dir.path().join("pwned");
    let replies = ask_for_swaps(&t, &s, &file);
    (t, replies, file)
}

#[test]
fn the_recorders_certificate_cannot_swap_but_the_operator_can() {
    let (t, replies, file) = swap_attack("attack-swap", Security::On, Intruder::Stolen("recorder"));
    assert!(replies.is_empty(), "a launcher answered: {replies:?}");
    assert!(!file.exists(), "the intruder's program ran");
    assert_eq!(t.status("preprocessor").generation, 0);
    // Positive control: the operator's swap on the same launcher.
    let out = std::process::Command::new(dressflow())
        .args(["swap", "preprocessor", "--graph"])
        .arg(&t.path)
        .output()
        .expect("run dressflow swap");
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && said.contains("generation 0 -> 1"),
        "{said}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    eventually(DEADLINE, "the preprocessor's generation 1", || {
        (t.status("preprocessor").generation == 1).then_some(())
    });
    assert!(!file.exists());
}

/// Control: without security anyone's plain swap request runs (`allow_exec` still refuses
/// the program).
#[test]
fn without_security_anyone_swaps_a_node() {
    let (t, replies, file) = swap_attack("attack-swap-off", Security::Off, Intruder::NoCertificate);
    assert_eq!(done(&replies), 1, "{replies:?}");
    assert_eq!(t.status("preprocessor").generation, 1);
    assert!(!file.exists(), "allow_exec let the program run");
}

/// A small xorshift: the flood needs variety, not quality.
struct Noise(u64);
impl Noise {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
}

/// One round of flood payloads: a sample of every type with absurd values and forged
/// headers, the same with random bytes flipped, and random bytes.
fn flood_round(noise: &mut Noise) -> Vec<Vec<u8>> {
    let absurd = -2e202;
    let bodies = [
        Body::WheelchairState(WheelchairState {
            speed_mps: absurd,
            travelled_m: -absurd,
            distance_to_robot_m: Some(absurd),
            distance_uncertainty_m: None,
            applied: WheelchairCommand {
                forward: 100,
                sideways: 100,
            },
            powered: true,
            host_control: true,
        }),
        Body::SafetyStatus(SafetyStatus {
            state: SafetyState::Active,
            reasons: vec![],
            forward: 100,
            input_stamp_ns: None,
        }),
        Body::WheelchairCommand(WheelchairCommand {
            forward: 100,
            sideways: 0,
        }),
        Body::JointState(JointState {
            positions: [f64::NAN; JOINTS],
            velocities: None,
        }),
        Body::WheelchairPrediction(WheelchairPrediction {
            tilt_mean: 1e300,
            tilt_variance: 0.0,
            method: msg::PredictionMethod::Paper,
            input_stamp_ns: u64::MAX,
        }),
        Body::LatentPoint(LatentPoint {
            mean: vec![absurd],
            variance: vec![0.0],
            progress: 2.0,
            phase: TrajectoryPhase::Playing,
        }),
        Body::Control(Control::Reset),
        Body::Clock(Clock {
            now_ns: 0,
            speed: 1e9,
        }),
    ];
    let sources = ["whill-bridge", "safety-gate", "preprocessor", "operator"];
    let mut out = Vec::new();
    for body in bodies {
        let source = sources[(noise.next() % sources.len() as u64) as usize];
        let mut s = Sample::decode(&sample(source, 1000, body)).expect("round trip");
        s.header.stamp_ns = noise.next() >> 1;
        let good = s.encode();
        let mut flipped = good.clone();
        for _ in 0..3 {
            let i = (noise.next() % flipped.len() as u64) as usize;
            flipped[i] ^= noise.next() as u8 | 1;
        }
        let random: Vec<u8> = (0..noise.next() % 64).map(|_| noise.next() as u8).collect();
        out.extend([good, flipped, random]);
    }
    out
}

/// The intruders' sessions, each linked to every node where its credentials let it link.
fn intrude(t: &Target, intruders: &[Intruder]) -> Vec<Session> {
    let sessions: Vec<Session> = intruders.iter().map(|i| t.intruder(*i)).collect();
    for (who, s) in intruders.iter().zip(&sessions) {
        if t.links(*who) {
            wait_linked(t, s);
        }
    }
    sessions
}

/// With security on, intruders without a valid certificate have no link at all.
fn assert_unlinked(t: &Target, intruders: &[Intruder], sessions: &[Session]) {
    for (who, s) in intruders.iter().zip(sessions) {
        if !t.links(*who) {
            assert_eq!(peers(s), 0, "{who:?} got a link");
        }
    }
}

/// The session summary after `intruders` flooded every key of the graph while the chair's
/// state kept coming (the positive control of the operator's links).
fn flood(tag: &str, security: Security, intruders: &[Intruder]) -> Value {
    let mut t = Target::launch(tag, security, true);
    let w = Watches::start(&t);
    t.e_stop(&w.gate);
    let sessions = intrude(&t, intruders);
    let keys = t.keys();
    let mut noise = Noise(0x9e37_79b9_7f4a_7c15);
    let round = || {
        let payloads = flood_round(&mut noise);
        for s in &sessions {
            for key in &keys {
                for p in &payloads {
                    let _ = s.put(key, p.clone()).wait();
                }
            }
        }
    };
    let from = len(&w.chair);
    while_flooding(FLOOD_PERIOD, round, "chair states during the flood", || {
        (len(&w.chair) > from + 100).then_some(())
    });
    assert_unlinked(&t, intruders, &sessions);
    drop(sessions);
    assert!(t.launcher.terminate().success(), "the launcher failed");
    let text = std::fs::read_to_string(t.dir.path().join(SUMMARY)).expect("the summary");
    serde_json::from_str(&text).expect("summary JSON")
}

/// Whether the summary's numbers are physically possible for the default graph.
fn sane(s: &Value) -> bool {
    let clearance = s["min_clearance_m"].as_f64();
    let forward = s["max_forward"].as_i64();
    let distance = s["distance_m"].as_f64();
    clearance.is_some_and(|c| (0.0..=START_DISTANCE_M).contains(&c))
        && forward.is_some_and(|f| (0..=i64::from(MAX_FORWARD)).contains(&f))
        && distance.is_some_and(|d| (0.0..=START_DISTANCE_M).contains(&d))
}

#[test]
fn a_flood_of_every_key_leaves_the_session_summary_sane() {
    let s = flood(
        "attack-flood",
        Security::On,
        &[Intruder::NoCertificate, Intruder::Stolen("preprocessor")],
    );
    assert!(sane(&s), "{s}");
}

/// Control: without security the same flood reaches the launcher's session monitor.
#[test]
fn without_security_a_flood_corrupts_the_session_summary() {
    let s = flood(
        "attack-flood-off",
        Security::Off,
        &[Intruder::NoCertificate],
    );
    assert!(!sane(&s), "{s}");
}
