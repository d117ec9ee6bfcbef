//! The WHILL bridge's serial backend, run as its real binary against a pseudo-terminal whose
//! far end this test reads byte by byte with the chair's parser.
mod common;

use common::*;
use graph::LoadedGraph;
use msg::{Body, Header, Sample, WheelchairCommand, WheelchairState};
use runtime::net::{self, Role};
use std::io::{BufRead, BufReader, Read};
use std::path::Path;
use std::process::{Command as Process, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use whill::serial::{LineSettings, Pty, SerialPort};
use whill::{Command, Parsed, Parser};
use zenoh::Wait;

/// Least gap between frames accepted on receipt. The bridge keeps 5 ms on the wire, but a
/// reader woken late for one frame and on time for the next sees less (on a loaded machine,
/// several ms less); a bridge that does not pace puts frames microseconds apart, mostly into
/// one read.
const MIN_GAP_ON_RECEIPT: Duration = Duration::from_millis(1);

/// The chair's end of a pty: every frame or rejected run with the time its read returned.
struct Device {
    pty: Arc<Pty>,
    seen: Arc<Mutex<Vec<(Instant, Parsed)>>>,
    stop: Arc<AtomicBool>,
}

impl Device {
    fn start() -> Device {
        let pty = Arc::new(Pty::open().expect("a pseudo-terminal"));
        let seen = Arc::new(Mutex::new(Vec::new()));
        let stop = Arc::new(AtomicBool::new(false));
        let (p, s, st) = (pty.clone(), seen.clone(), stop.clone());
        std::thread::spawn(move || {
            let mut parser = Parser::new();
            let mut buf = [0u8; 256];
            while !st.load(Ordering::Relaxed) {
                let n = p
                    .read_timeout(&mut buf, Duration::from_millis(20))
                    .unwrap_or(0);
                let at = Instant::now();
                let items = if n == 0 {
                    parser.flush()
                } else {
                    parser.feed(&buf[..n])
                };
                s.lock()
                    .unwrap()
                    .extend(items.into_iter().map(|item| (at, item)));
            }
        });
        Device { pty, seen, stop }
    }

    fn path(&self) -> &Path {
        self.pty.path()
    }

    /// The frames received so far as commands; anything else on the line fails the test.
    fn frames(&self) -> Vec<(Instant, Command)> {
        self.seen
            .lock()
            .unwrap()
            .iter()
            .map(|(at, item)| {
                let payload = item.payload().unwrap_or_else(|| {
                    panic!("the bridge put a bad byte run on the line: {item:?}")
                });
                (
                    *at,
                    Command::decode(payload).expect("a command the bridge sends"),
                )
            })
            .collect()
    }

    /// Waits for the `n`-th frame (counting from 1) and returns the frames so far.
    fn wait_frames(&self, n: usize, what: &str) -> Vec<(Instant, Command)> {
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            let frames = self.frames();
            if frames.len() >= n {
                return frames;
            }
            assert!(
                Instant::now() < deadline,
                "timed out waiting for {what}; frames: {:?}",
                frames.iter().map(|f| f.1).collect::<Vec<_>>()
            );
            std::thread::sleep(Duration::from_millis(2));
        }
    }
}

impl Drop for Device {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

fn joystick(forward: i8, sideways: i8) -> Command {
    Command::Joystick {
        host_control: true,
        forward,
        sideways,
    }
}

const POWER_ON: Command = Command::Power { on: true };

/// A graph with only the bridge; the test's session listens where the launcher would.
fn bridge_graph(
    dir: &Path,
    name: &str,
    port: &Path,
    params: &str,
) -> (std::path::PathBuf, LoadedGraph) {
    let body = format!(
        "nodes:\n  - id: whill\n    operator: whill-bridge\n    inputs: {{command: external/wheelchair_command}}\n    outputs: [state]\n    params: {{backend: serial, port: '{}'{params}}}\n",
        port.display()
    );
    write_graph(dir, name, &body, free_port())
}

/// The bridge binary, its stderr collected.
fn start_bridge(graph: &Path) -> (Proc, Arc<Mutex<String>>) {
    let mut child = Process::new(operator_binary("dressflow-whill-bridge"))
        .arg("--graph")
        .arg(graph)
        .args(["--node", "whill"])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn dressflow-whill-bridge");
    let log = Arc::new(Mutex::new(String::new()));
    let sink = log.clone();
    let stderr = child.stderr.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            eprintln!("bridge: {line}");
            sink.lock().unwrap().push_str(&(line + "\n"));
        }
    });
    (Proc(child), log)
}

/// The test's zenoh end: commands out, the bridge's state in.
struct Peer {
    session: zenoh::Session,
    g: LoadedGraph,
    publisher: zenoh::pubsub::Publisher<'static>,
    states: Arc<Mutex<Vec<WheelchairState>>>,
    _sub: zenoh::pubsub::Subscriber<()>,
}

impl Peer {
    fn start(g: LoadedGraph) -> Peer {
        let session = net::open(
            &g.graph,
            Role::Launcher,
            &[],
            &runtime::secure::Transport::Plain,
        )
        .expect("test session");
        let publisher = session
            .declare_publisher(format!("{}/external/wheelchair_command", g.graph.prefix()))
            .wait()
            .unwrap();
        let states = Arc::new(Mutex::new(Vec::new()));
        let sink = states.clone();
        let sub = session
            .declare_subscriber(g.graph.key("whill", "state"))
            .callback(move |s| {
                if let Ok(Sample {
                    body: Body::WheelchairState(st),
                    ..
                }) = Sample::decode(&s.payload().to_bytes())
                {
                    sink.lock().unwrap().push(st);
                }
            })
            .wait()
            .unwrap();
        let peer = Peer {
            session,
            g,
            publisher,
            states,
            _sub: sub,
        };
        eventually(Duration::from_secs(60), "the bridge's status", || {
            peer.status().map(|_| ())
        });
        peer
    }

    fn put(&self, source: &str, forward: i8, sideways: i8) {
        let sample = Sample {
            header: Header {
                source: source.into(),
                ..Default::default()
            },
            body: Body::WheelchairCommand(WheelchairCommand { forward, sideways }),
        };
        self.publisher.put(sample.encode()).wait().unwrap();
    }

    /// The operator's own status figures.
    fn status(&self) -> Option<serde_json::Value> {
        statuses(&self.session, &self.g)
            .into_iter()
            .find(|s| s.node == "whill")
            .map(|s| s.operator_status)
    }

    fn wait_state(&self, what: &str, f: impl Fn(&WheelchairState) -> bool) {
        eventually(Duration::from_secs(20), what, || {
            self.states
                .lock()
                .unwrap()
                .iter()
                .rev()
                .take(3)
                .any(&f)
                .then_some(())
        });
    }
}

fn assert_paced(frames: &[(Instant, Command)]) {
    for w in frames.windows(2) {
        let gap = w[1].0 - w[0].0;
        assert!(
            gap >= MIN_GAP_ON_RECEIPT,
            "{:?} then {:?} only {gap:?} apart",
            w[0].1,
            w[1].1
        );
    }
}

#[test]
fn the_bridge_sends_exactly_the_gates_commands_paced_with_watchdog_and_shutdown() {
    let dir = TempDir::new("whill-serial");
    let device = Device::start();
    // Calibrated and with a start distance: the bridge passes the gate's commands on.
    let calibrated = format!(
        ", start_distance_m: 1.0, calibration: {}",
        write_calibration(dir.path(), WHILL_SIM_MPS_PER_UNIT)
    );
    let (path, g) = bridge_graph(dir.path(), "whillserial", device.path(), &calibrated);
    let (mut bridge, _log) = start_bridge(&path);
    let peer = Peer::start(g);

    // Start: power on twice (newer firmware), then take control at rest.
    let start = device.wait_frames(3, "the start sequence");
    let commands: Vec<Command> = start.iter().map(|f| f.1).collect();
    assert_eq!(commands, [POWER_ON, POWER_ON, Command::STOP]);
    assert!(start[1].0 - start[0].0 >= Duration::from_millis(150));
    peer.wait_state("a powered chair under host control", |s| {
        s.powered && s.host_control
    });

    // One command at a time, each seen before the next (well inside the 300 ms watchdog):
    // commands from another node and out of range ones are dropped.
    let mut want = commands;
    let steps: &[(&str, i8, i8, Option<Command>)] = &[
        ("safety-gate", 10, 0, Some(joystick(10, 0))),
        ("intruder", 100, 100, None),
        ("safety-gate", 20, -5, Some(joystick(20, -5))),
        ("safety-gate", -120, 0, None),
        ("safety-gate", -30, 40, Some(joystick(-30, 40))),
    ];
    for &(source, forward, sideways, expect) in steps {
        peer.put(source, forward, sideways);
        if let Some(c) = expect {
            want.push(c);
            let frames = device.wait_frames(want.len(), &format!("{c:?}"));
            assert_eq!(frames.iter().map(|f| f.1).collect::<Vec<_>>(), want);
        }
    }
    peer.wait_state("the last command applied", |s| {
        s.applied
            == WheelchairCommand {
                forward: -30,
                sideways: 40,
            }
    });

    // A burst faster than the line may carry: paced, in order, the newest last.
    let burst: Vec<Command> = (1..=10).map(|i| joystick(i, -i)).collect();
    let before = want.len();
    let mut last_put = Instant::now();
    for c in &burst {
        if let Command::Joystick {
            forward, sideways, ..
        } = *c
        {
            last_put = Instant::now();
            peer.put("safety-gate", forward, sideways);
        }
    }
    eventually(Duration::from_secs(10), "the burst's last command", || {
        (device.frames().last().map(|f| f.1) == burst.last().copied()).then_some(())
    });
    let sent: Vec<Command> = device.frames()[before..].iter().map(|f| f.1).collect();
    let mut rest = burst.iter();
    assert!(
        sent.iter().all(|c| rest.any(|b| b == c)),
        "burst frames {sent:?} are not an in-order subsequence of {burst:?}"
    );
    want.extend(sent);

    // Silence: the watchdog stops the chair once.
    let frames = device.wait_frames(want.len() + 1, "the watchdog's stop");
    let (at, stop) = frames[want.len()];
    assert_eq!(stop, Command::STOP);
    let after = at - last_put;
    assert!(
        (Duration::from_millis(300)..Duration::from_millis(800)).contains(&after),
        "watchdog stop {after:?} after the last command"
    );
    want.push(Command::STOP);
    let status = eventually(Duration::from_secs(10), "the drop counters", || {
        peer.status()
            .filter(|s| s["watchdog_stops"] == 1 && s["dropped_out_of_range"] == 1)
    });
    assert_eq!(status["dropped_foreign_source"]["intruder"], 1, "{status}");
    assert_eq!(status["connected"], true, "{status}");

    // SIGTERM: stop, then hand the chair back to the user's joystick; no power off.
    assert!(bridge.terminate().success());
    want.extend([Command::STOP, Command::RELEASE]);
    let frames = device.wait_frames(want.len(), "the shutdown sequence");
    assert_eq!(frames.iter().map(|f| f.1).collect::<Vec<_>>(), want);
    assert_paced(&frames);
}

#[test]
fn a_missing_port_is_retried_and_a_lost_line_reported() {
    let dir = TempDir::new("whill-missing");
    let link = dir.path().join("ttyWHILL");
    let (path, g) = bridge_graph(dir.path(), "whillmissing", &link, "");
    let (mut bridge, log) = start_bridge(&path);
    let peer = Peer::start(g);

    // No port: the node stays up, says what is wrong, and reports an unpowered chair.
    let status = eventually(Duration::from_secs(30), "a status naming the port", || {
        peer.status().filter(|s| s["last_error"].is_string())
    });
    assert_eq!(status["connected"], false, "{status}");
    peer.wait_state("an unpowered chair", |s| !s.powered && !s.host_control);
    let message = format!("cannot open serial port {}", link.display());
    eventually(Duration::from_secs(10), "the error in the log", || {
        let log = log.lock().unwrap();
        (log.contains(&message) && log.contains("plug in the USB-RS232 adapter")).then_some(())
    });

    // The port appears: the bridge connects and runs its start sequence.
    let device = Device::start();
    std::os::unix::fs::symlink(device.path(), &link).unwrap();
    let frames = device.wait_frames(3, "the start sequence after the port appeared");
    let commands: Vec<Command> = frames.iter().map(|f| f.1).collect();
    assert_eq!(commands, [POWER_ON, POWER_ON, Command::STOP]);
    peer.wait_state("a powered chair", |s| s.powered && s.host_control);

    // The line goes away (the chair's end hangs up): reported, and retried.
    drop(device);
    peer.put("safety-gate", 10, 0);
    peer.wait_state("the chair reported lost", |s| !s.powered && !s.host_control);
    eventually(Duration::from_secs(10), "the loss in the log", || {
        log.lock()
            .unwrap()
            .contains("WHILL serial line lost")
            .then_some(())
    });
    assert!(bridge.terminate().success());
}

#[test]
fn power_off_at_shutdown_keeps_five_seconds_from_the_power_on() {
    let dir = TempDir::new("whill-poweroff");
    let device = Device::start();
    let (path, g) = bridge_graph(
        dir.path(),
        "whillpoweroff",
        device.path(),
        ", power_off_at_shutdown: true, stop_bits: 1",
    );
    let (mut bridge, _log) = start_bridge(&path);
    let _peer = Peer::start(g);
    let start = device.wait_frames(3, "the start sequence");
    // Stop 3.5 s after the last power-on: the bridge waits out the rest of the 5 s.
    let powered_at = start[1].0;
    std::thread::sleep(
        (powered_at + Duration::from_millis(3500)).saturating_duration_since(Instant::now()),
    );
    assert!(bridge.terminate().success());
    let frames = device.wait_frames(6, "the shutdown sequence with power off");
    let commands: Vec<Command> = frames.iter().map(|f| f.1).collect();
    assert_eq!(
        commands,
        [
            POWER_ON,
            POWER_ON,
            Command::STOP,
            Command::STOP,
            Command::RELEASE,
            Command::Power { on: false }
        ]
    );
    let apart = frames[5].0 - powered_at;
    assert!(
        apart >= Duration::from_millis(4900),
        "power commands {apart:?} apart"
    );
    assert_paced(&frames);
}

/// `dressflow` on a command line; returns (success, stdout, stderr).
fn run(args: &[&str]) -> (bool, String, String) {
    let out = Process::new(dressflow()).args(args).output().unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn whill_frame_prints_the_bytes_to_wire() {
    for (args, want) in [
        (
            &["whill", "frame", "joystick", "10", "0"][..],
            "AF 05 03 00 0A 00 A3\n",
        ),
        (
            &["whill", "frame", "joystick", "-20", "0"],
            "AF 05 03 00 EC 00 45\n",
        ),
        (
            &["whill", "frame", "joystick", "0", "0", "--user-control"],
            "AF 05 03 01 00 00 A8\n",
        ),
        (&["whill", "frame", "power", "on"], "AF 03 02 01 AF\n"),
        (&["whill", "frame", "power", "off"], "AF 03 02 00 AE\n"),
    ] {
        let (ok, out, err) = run(args);
        assert!(ok, "{args:?}: {err}");
        assert_eq!(out, want, "{args:?}");
    }
    let (ok, _, err) = run(&["whill", "frame", "joystick", "101", "0"]);
    assert!(!ok);
    assert!(err.contains("forward 101 is outside -100..100"), "{err}");
}

#[test]
fn a_serial_bridge_without_a_port_is_refused_by_validate() {
    let dir = TempDir::new("whill-noport");
    let graph = dir.path().join("dataflow.yaml");
    std::fs::write(
        &graph,
        "graph: v\nnodes:\n  - id: whill\n    operator: whill-bridge\n    outputs: [state]\n    params: {backend: serial}\n",
    )
    .unwrap();
    let (ok, _, err) = run(&["validate", graph.to_str().unwrap()]);
    assert!(!ok);
    assert!(
        err.contains("port") && err.contains("/dev/ttyUSB0"),
        "{err}"
    );
}

#[test]
fn whill_sim_parses_frames_and_rejects_bad_bytes_on_its_pty() {
    let mut sim = Proc(
        Process::new(dressflow())
            .args(["whill-sim", "--pty"])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let mut line = String::new();
    BufReader::new(sim.0.stdout.as_mut().unwrap())
        .read_line(&mut line)
        .unwrap();
    let path = line.trim_end().to_string();
    assert!(path.starts_with("/dev/pts/"), "{line:?}");

    let mut port = SerialPort::open(Path::new(&path), LineSettings::default()).unwrap();
    let mut corrupted = joystick(30, 0).frame().unwrap();
    *corrupted.last_mut().unwrap() ^= 0xFF;
    for bytes in [
        Command::Power { on: true }.frame().unwrap(),
        b"hello".to_vec(),
        joystick(10, 0).frame().unwrap(),
        corrupted,
        vec![0xAF, 0x40],
    ] {
        port.send(&bytes).unwrap();
    }
    // The sim logs as it parses; it stops on SIGTERM once the log shows the last rejection.
    let mut stderr = sim.0.stderr.take().unwrap();
    let collected = Arc::new(Mutex::new(String::new()));
    let sink = collected.clone();
    std::thread::spawn(move || {
        let mut buf = [0u8; 1024];
        while let Ok(n) = stderr.read(&mut buf) {
            if n == 0 {
                break;
            }
            sink.lock()
                .unwrap()
                .push_str(&String::from_utf8_lossy(&buf[..n]));
        }
    });
    eventually(
        Duration::from_secs(20),
        "the sim's log of every item",
        || {
            collected
                .lock()
                .unwrap()
                .contains("length byte 64")
                .then_some(())
        },
    );
    assert!(sim.terminate().success());
    let log = collected.lock().unwrap().clone();
    for want in [
        "SetPower on frame=AF 03 02 01 AF",
        "rejected: no 0xAF sync byte bytes=68 65 6C 6C 6F",
        "SetJoystick forward 10 sideways 0 (host control) frame=AF 05 03 00 0A 00 A3 powered=true host_control=true",
        "rejected: checksum 0x48, expected 0xB7",
        "rejected: length byte 64 outside 2..=12 bytes=AF 40",
    ] {
        assert!(log.contains(want), "missing {want:?} in:\n{log}");
    }
}
