//! Two machines for real: the robot graph's `baxter-pc` and `whill-pi` launches in two network
//! namespaces joined by a veth pair, over QUIC with the access policy on and each machine
//! holding only its own keys. The WHILL bridge runs its serial backend against
//! `dressflow whill-sim --pty` in the Pi's namespace, whose log shows every frame on the line.
//! Then the faults a real link has: the cable out, the Pi dying, the gate dying.
//!
//! The serial backend cannot measure the distance to the robot (the gate would hold the chair
//! all session), so the test graph gives it a start distance and a calibration for whill-sim's
//! chair, as a lab would after `dressflow whill calibrate`.
//!
//! Needs root and `ip netns` (CI runs as root); elsewhere each test says why it skips.
mod common;

use common::{
    collect, dressflow, keys_init, start_whill_sim, wait_line, workspace_root, write_calibration,
    Lines, Proc, TempDir, WhillSim, WHILL_SIM_MPS_PER_UNIT,
};
use dressing::catalog::CATALOG;
use graph::LoadedGraph;
use msg::{Body, SafetyReason, SafetyStatus};
use record::{RecordedMessage, RecordingReader};
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::OnceLock;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// The PC's address on the link; the Pi is `.2`.
const PC_IP: &str = "10.231.7.1";
const PI_IP: &str = "10.231.7.2";
/// The WHILL bridge's command watchdog.
const WATCHDOG: Duration = Duration::from_millis(300);
/// How much later than the watchdog its stop may reach the chair's log on a loaded machine
/// (the bridge's 20 ms tick, the line's pacing, the log's reader).
const WATCHDOG_SLACK: Duration = Duration::from_millis(400);

/// Why these tests cannot run here, if they cannot.
fn unavailable() -> Option<String> {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        return Some("not root: network namespaces need root".into());
    }
    match Command::new("ip").args(["netns", "list"]).output() {
        Ok(o) if o.status.success() => None,
        Ok(o) => Some(format!(
            "`ip netns list` failed: {}",
            String::from_utf8_lossy(&o.stderr).trim()
        )),
        Err(e) => Some(format!("cannot run `ip`: {e}")),
    }
}

fn ip(args: &[&str]) {
    let out = Command::new("ip").args(args).output().expect("run ip");
    assert!(
        out.status.success(),
        "ip {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Two namespaces, the PC's and the Pi's, joined by a veth pair on a private subnet. On drop
/// (also when a test fails) whatever still runs in them is killed and both are deleted.
struct Netns {
    pc: String,
    pi: String,
    /// The PC's end of the veth pair (the "cable").
    veth_pc: String,
}

impl Netns {
    /// The pair, or None (saying why) where namespaces cannot be made.
    fn create() -> Option<Netns> {
        if let Some(why) = unavailable() {
            eprintln!("SKIPPED: {why}");
            return None;
        }
        static N: AtomicU32 = AtomicU32::new(0);
        // Unique per test process and per test in it; interface names take 15 bytes at most.
        let id = format!(
            "{}x{}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        );
        let net = Netns {
            pc: format!("dfpc{id}"),
            pi: format!("dfpi{id}"),
            veth_pc: format!("dfpc{id}"),
        };
        let veth_pi = format!("dfpi{id}");
        for ns in [&net.pc, &net.pi] {
            ip(&["netns", "add", ns]);
        }
        ip(&[
            "link",
            "add",
            &net.veth_pc,
            "netns",
            &net.pc,
            "type",
            "veth",
            "peer",
            "name",
            &veth_pi,
            "netns",
            &net.pi,
        ]);
        for (ns, dev, addr) in [(&net.pc, &net.veth_pc, PC_IP), (&net.pi, &veth_pi, PI_IP)] {
            ip(&["-n", ns, "addr", "add", &format!("{addr}/24"), "dev", dev]);
            ip(&["-n", ns, "link", "set", dev, "up"]);
            ip(&["-n", ns, "link", "set", "lo", "up"]);
        }
        Some(net)
    }

    /// `dressflow ARGS` inside `ns`.
    fn dressflow(&self, ns: &str, args: &[&str]) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", ns]).arg(dressflow()).args(args);
        c
    }

    fn pids(&self, ns: &str) -> Vec<i32> {
        let out = Command::new("ip")
            .args(["netns", "pids", ns])
            .output()
            .expect("ip netns pids");
        String::from_utf8_lossy(&out.stdout)
            .split_whitespace()
            .filter_map(|p| p.parse().ok())
            .collect()
    }

    /// Plugs or unplugs the cable (the PC's end of the veth pair).
    fn cable(&self, up: bool) {
        let state = if up { "up" } else { "down" };
        ip(&["-n", &self.pc, "link", "set", &self.veth_pc, state]);
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        for ns in [&self.pc, &self.pi] {
            for pid in self.pids(ns) {
                // SAFETY: kill(2) has no memory effects; these are the test's own processes.
                unsafe {
                    libc::kill(pid, libc::SIGKILL);
                }
            }
            let _ = Command::new("ip").args(["netns", "del", ns]).status();
        }
    }
}

/// `at` on the wall clock, which is the graph's clock (`clock: wall`) on both machines.
fn wall_ns(at: Instant) -> u64 {
    static ANCHOR: OnceLock<(Instant, u64)> = OnceLock::new();
    let (i0, w0) = *ANCHOR.get_or_init(|| {
        let w = SystemTime::now().duration_since(UNIX_EPOCH).unwrap();
        (Instant::now(), w.as_nanos() as u64)
    });
    if at >= i0 {
        w0 + (at - i0).as_nanos() as u64
    } else {
        w0 - (i0 - at).as_nanos() as u64
    }
}

/// A joystick frame as the simulated chair parsed it: (read at, forward, sideways).
type Frame = (Instant, i8, i8);

/// `dressflow whill-sim --pty` in the Pi's namespace: the chair's end of the serial line.
struct Chair {
    proc: Proc,
    pty: String,
    log: Lines,
}

impl Chair {
    fn start(net: &Netns) -> Chair {
        let WhillSim { proc, pty, log } =
            start_whill_sim(net.dressflow(&net.pi, &["whill-sim", "--pty"]));
        Chair { proc, pty, log }
    }

    /// Every joystick frame so far, from the sim's log (`SetJoystick forward F sideways S`).
    fn frames(&self) -> Vec<Frame> {
        self.log
            .lock()
            .unwrap()
            .iter()
            .filter_map(|(at, line)| {
                let rest = line.split_once("SetJoystick forward ")?.1;
                let mut words = rest.split_whitespace();
                let forward = words.next()?.parse().ok()?;
                let sideways = words.nth(1)?.parse().ok()?;
                Some((*at, forward, sideways))
            })
            .collect()
    }

    /// Waits until the gate drives the chair forward (the torso phase); returns when.
    fn wait_moving(&self, timeout: Duration) -> Instant {
        wait_line(
            &self.log,
            Instant::now(),
            timeout,
            "the chair driven forward",
            |l| {
                l.contains("SetJoystick forward ")
                    && !l.contains("SetJoystick forward 0 ")
                    && !l.contains("SetJoystick forward -")
            },
        )
    }

    /// The watchdog's stop after `since`: the first (0, 0) frame that follows a silence of
    /// most of the watchdog time. Returns (the frame before the silence, the stop).
    fn watchdog_stop(&self, since: Instant, timeout: Duration) -> (Frame, Frame) {
        let deadline = Instant::now() + timeout;
        loop {
            let frames = self.frames();
            let found = frames.windows(2).find(|w| {
                w[1].0 >= since && (w[1].1, w[1].2) == (0, 0) && w[1].0 - w[0].0 >= WATCHDOG * 3 / 4
            });
            if let Some(w) = found {
                return (w[0], w[1]);
            }
            assert!(
                Instant::now() < deadline,
                "no watchdog stop within {timeout:?}; frames since: {:?}",
                frames
                    .iter()
                    .filter(|f| f.0 >= since)
                    .map(|f| (f.0 - since, f.1, f.2))
                    .collect::<Vec<_>>()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

/// The robot graph as the tests run it: simulated Baxter, the serial WHILL on the sim's pty,
/// the PC's address on the veth; one copy per machine, each beside a keys folder holding only
/// what that machine may hold (the PC's also the console's, for `dressflow ps`).
struct Robot {
    dir: TempDir,
    pc: PathBuf,
    pi: PathBuf,
}

impl Robot {
    fn new(chair: &Chair, duration_s: u32) -> Robot {
        let dir = TempDir::new("two-machines");
        let root = workspace_root();
        let model = root.join("models/demo.mrd");
        let mut text =
            std::fs::read_to_string(root.join("dataflow.robot.yaml")).expect("dataflow.robot.yaml");
        for (from, to) in [
            ("backend: ros1", "backend: sim".to_string()),
            ("port: /dev/ttyUSB0", format!("port: {}", chair.pty)),
            (
                "calibration: whill-calibration.json",
                // Absolute: each machine's graph copy is in a folder of its own.
                format!(
                    "calibration: {}",
                    dir.path()
                        .join(write_calibration(dir.path(), WHILL_SIM_MPS_PER_UNIT))
                        .display()
                ),
            ),
            (
                // The cap for whill-sim's chair: 0.01 m/s per unit × 1.15 × 15.
                "max_speed_mps: 0.08625",
                "max_speed_mps: 0.1725".to_string(),
            ),
            (
                "connect: [quic/baxter-pc.local:7447]",
                format!("connect: [quic/{PC_IP}:7447]"),
            ),
            (
                "model: models/demo.mrd",
                format!("model: {}", model.display()),
            ),
            (
                "duration_s: 40",
                format!("duration_s: {duration_s}\n      home_s: 1"),
            ),
            (
                "dir: recordings",
                format!("dir: {}", dir.path().join("rec").display()),
            ),
        ] {
            assert!(text.contains(from), "dataflow.robot.yaml has no `{from}`");
            text = text.replace(from, &to);
        }
        let write = |name: &str| {
            let d = dir.path().join(name);
            std::fs::create_dir_all(&d).unwrap();
            let g = d.join("dataflow.yaml");
            std::fs::write(&g, &text).unwrap();
            g
        };
        let all = write("all");
        std::fs::create_dir_all(dir.path().join("rec")).unwrap();
        keys_init(&all);
        let robot = Robot {
            pc: write("pc"),
            pi: write("pi"),
            dir,
        };
        for (graph, folders) in [
            (&robot.pc, &["baxter-pc", "operator"][..]),
            (&robot.pi, &["whill-pi"]),
        ] {
            let keys = keys_dir(graph);
            std::fs::create_dir_all(&keys).unwrap();
            for f in folders {
                let ok = Command::new("cp")
                    .arg("-a")
                    .arg(keys_dir(&all).join(f))
                    .arg(&keys)
                    .status()
                    .unwrap();
                assert!(ok.success(), "copying the {f} keys");
            }
        }
        robot
    }

    fn graph(&self) -> LoadedGraph {
        LoadedGraph::load(&self.pc, CATALOG).unwrap_or_else(|e| panic!("test graph invalid: {e}"))
    }

    /// The recorder's file on the PC.
    fn recording(&self) -> Vec<RecordedMessage> {
        let rec = self.dir.path().join("rec");
        let files: Vec<PathBuf> = std::fs::read_dir(&rec)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
            .collect();
        assert_eq!(
            files.len(),
            1,
            "one recording in {}: {files:?}",
            rec.display()
        );
        RecordingReader::open(&files[0])
            .and_then(|r| r.messages_by_time())
            .unwrap_or_else(|e| panic!("reading {}: {e}", files[0].display()))
    }
}

/// The keys folder a launch of `graph` uses (the default, beside it).
fn keys_dir(graph: &Path) -> PathBuf {
    graph.parent().unwrap().join(".dressflow/keys/dressing")
}

/// Every file under `dir`, relative to it, sorted.
fn files_under(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut todo = vec![dir.to_path_buf()];
    while let Some(d) = todo.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                todo.push(p);
            } else {
                out.push(p.strip_prefix(dir).unwrap().to_path_buf());
            }
        }
    }
    out.sort();
    out
}

/// `dressflow launch GRAPH --machine M --summary-json` in a namespace, its output collected.
struct Launch {
    proc: Proc,
    log: Lines,
    summary: PathBuf,
}

impl Launch {
    fn start(net: &Netns, ns: &str, graph: &Path, machine: &str, extra: &[&str]) -> Launch {
        let summary = graph.with_file_name(format!("summary-{machine}.json"));
        let mut args = vec!["launch", graph.to_str().unwrap(), "--machine", machine];
        args.extend(["--summary-json", summary.to_str().unwrap()]);
        args.extend(extra);
        let mut child = net
            .dressflow(ns, &args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn dressflow launch");
        let log = Lines::default();
        collect(child.stdout.take().unwrap(), &log, machine.into());
        collect(child.stderr.take().unwrap(), &log, machine.into());
        Launch {
            proc: Proc(child),
            log,
            summary,
        }
    }

    fn wait_exit(&mut self, timeout: Duration) -> ExitStatus {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(s) = self.proc.0.try_wait().unwrap() {
                // Let the readers take the last lines.
                std::thread::sleep(Duration::from_millis(200));
                return s;
            }
            assert!(
                Instant::now() < deadline,
                "launch still running after {timeout:?}"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    fn summary(&self) -> serde_json::Value {
        let text = std::fs::read_to_string(&self.summary)
            .unwrap_or_else(|e| panic!("{}: {e}", self.summary.display()));
        serde_json::from_str(&text).unwrap()
    }

    fn text(&self) -> String {
        let lines = self.log.lock().unwrap();
        lines
            .iter()
            .map(|(_, l)| l.as_str())
            .collect::<Vec<_>>()
            .join("\n")
    }

    /// No attempt to link to itself anywhere in the log (zenoh warns "Attempt to establish
    /// transport to itself" at each retry and closes with CONNECTION_TO_SELF), and no error
    /// among the launcher's own lines (its nodes' come prefixed `[node]`). Two zenoh errors are
    /// not the launcher's: its router's "Unknown id" and "Unknown token" when nodes, leaving,
    /// undeclare a queryable or a liveliness token whose declaration it did not keep (zenoh
    /// 1.10's `hat::peer::{queries,token}`, each seen in CI at the session's end).
    fn assert_never_dialled_itself(&self) {
        let text = self.text();
        let own: Vec<&str> = text
            .lines()
            .filter(|l| {
                l.contains("to itself")
                    || l.contains("CONNECTION_TO_SELF")
                    || (!l.starts_with('[') && l.contains("ERROR") && !undeclared_unknown(l))
            })
            .collect();
        assert!(
            own.is_empty(),
            "the launcher dialled itself or failed: {own:#?}"
        );
    }
}

/// zenoh's router logging the undeclaration of a queryable or token it has no record of.
fn undeclared_unknown(l: &str) -> bool {
    (l.contains("zenoh::net::routing::hat::peer::queries") && l.contains("Unknown id"))
        || (l.contains("zenoh::net::routing::hat::peer::token") && l.contains("Unknown token"))
}

/// The launcher's warning that nodes of another machine are not live.
fn absent_warning(l: &str) -> bool {
    l.contains("WARN")
        && l.contains("are not live")
        && l.contains("whill-pi")
        && l.contains("whill-bridge")
}

/// The gate's decisions recorded between two instants.
fn gate_statuses(
    g: &LoadedGraph,
    messages: &[RecordedMessage],
    from: Instant,
    to: Instant,
) -> Vec<SafetyStatus> {
    let key = g.graph.key("safety-gate", "status");
    let (from, to) = (wall_ns(from), wall_ns(to));
    messages
        .iter()
        .filter(|m| m.channel.key == key && (from..to).contains(&m.log_time_ns))
        .filter_map(|m| match m.sample().ok()?.body {
            Body::SafetyStatus(s) => Some(s),
            _ => None,
        })
        .collect()
}

/// The gate held the chair throughout, for want of a fresh chair state.
fn assert_held_for_stale_chair(statuses: &[SafetyStatus], what: &str) {
    assert!(
        statuses.len() >= 5,
        "{what}: only {} gate decisions recorded",
        statuses.len()
    );
    for s in statuses {
        assert!(
            s.forward == 0 && s.reasons.contains(&SafetyReason::NoInput),
            "{what}: the gate did not hold for the stale chair: {s:?}"
        );
    }
}

/// The PC and the Pi both up, the Pi holding none of the PC's keys.
fn start_both(net: &Netns, duration_s: u32) -> (Chair, Robot, Launch, Launch) {
    let chair = Chair::start(net);
    let robot = Robot::new(&chair, duration_s);
    let pc = Launch::start(net, &net.pc, &robot.pc, "baxter-pc", &[]);
    let pi = Launch::start(net, &net.pi, &robot.pi, "whill-pi", &[]);
    (chair, robot, pc, pi)
}

#[test]
fn a_session_over_two_machines_completes_and_the_pc_records_both() {
    let Some(net) = Netns::create() else { return };
    let (chair, robot, mut pc, mut pi) = start_both(&net, 10);

    // The Pi holds its own machine's keys and nothing of the PC's: not the gate's key.
    let pi_keys = keys_dir(&robot.pi);
    let held: Vec<String> = files_under(&pi_keys)
        .iter()
        .map(|p| p.display().to_string())
        .collect();
    assert_eq!(
        held,
        [
            "whill-pi/ca.crt",
            "whill-pi/launcher@whill-pi.crt",
            "whill-pi/launcher@whill-pi.key",
            "whill-pi/whill-bridge.crt",
            "whill-pi/whill-bridge.key"
        ]
    );
    let gate_key = std::fs::read(
        keys_dir(&robot.dir.path().join("all/dataflow.yaml")).join("baxter-pc/safety-gate.key"),
    )
    .unwrap();
    for f in &held {
        assert_ne!(
            std::fs::read(pi_keys.join(f)).unwrap(),
            gate_key,
            "{f} is the gate's key"
        );
    }

    chair.wait_moving(Duration::from_secs(60));
    assert!(
        pc.wait_exit(Duration::from_secs(60)).success(),
        "the PC's launch failed"
    );
    assert!(
        pi.wait_exit(Duration::from_secs(20)).success(),
        "the Pi's launch failed"
    );

    let s = pc.summary();
    assert_eq!(s["completed"], true, "{s}");
    assert_eq!(s["never_live"], serde_json::json!({}), "{s}");
    assert!(
        s["distance_m"].as_f64().unwrap() > 0.005,
        "the chair did not roll: {s}"
    );
    let clearance = s["min_clearance_m"]
        .as_f64()
        .expect("a clearance from the bench distance");
    assert!(clearance >= s["clearance_limit_m"].as_f64().unwrap(), "{s}");
    assert!(pc.text().contains("session    completed"));
    pc.assert_never_dialled_itself();
    pi.assert_never_dialled_itself();

    // Every output of both machines is in the PC's recording.
    let g = robot.graph();
    let messages = robot.recording();
    for n in &g.graph.nodes {
        for out in &n.outputs {
            let key = g.graph.key(&n.id, out);
            let count = messages.iter().filter(|m| m.channel.key == key).count();
            assert!(count > 10, "{key}: {count} messages recorded");
        }
    }
    // The chair's frames were the gate's: some forward, none beyond its limit.
    let frames = chair.frames();
    assert!(
        frames.iter().any(|f| f.1 > 0) && frames.iter().all(|f| f.1 <= 15),
        "{frames:?}"
    );
}

#[test]
fn a_pc_launch_without_its_pi_says_which_nodes_never_came_and_does_not_dial_itself() {
    let Some(net) = Netns::create() else { return };
    let chair = Chair::start(&net);
    let robot = Robot::new(&chair, 10);
    let started = Instant::now();
    let mut pc = Launch::start(&net, &net.pc, &robot.pc, "baxter-pc", &["--duration", "8"]);
    wait_line(
        &pc.log,
        started,
        Duration::from_secs(60),
        "the warning about the Pi's nodes",
        absent_warning,
    );
    assert!(pc.wait_exit(Duration::from_secs(60)).success());
    let s = pc.summary();
    assert_eq!(
        s["never_live"],
        serde_json::json!({"whill-pi": ["whill-bridge"]}),
        "{s}"
    );
    let text = pc.text();
    assert!(
        text.contains("absent     whill-bridge on whill-pi never became live"),
        "{text}"
    );
    pc.assert_never_dialled_itself();
}

#[test]
fn the_cable_out_stops_the_chair_by_watchdog_and_a_killed_pi_is_seen_gone() {
    let Some(net) = Netns::create() else { return };
    let (chair, robot, mut pc, _pi) = start_both(&net, 24);
    let g = robot.graph();

    // (a) The cable out while the chair rolls: the bridge hears no command and its watchdog
    // stops the chair; the gate holds, its chair state stale.
    chair.wait_moving(Duration::from_secs(60));
    let down = Instant::now();
    net.cable(false);
    let (before, stop) = chair.watchdog_stop(down, Duration::from_secs(5));
    assert!(
        before.1 > 0,
        "the chair was not moving when the cable went: {before:?}"
    );
    let silence = stop.0 - before.0;
    eprintln!(
        "measured: watchdog stop {silence:?} after the last command, {:?} after the cable went",
        stop.0 - down
    );
    assert!(
        (WATCHDOG * 3 / 4..WATCHDOG + WATCHDOG_SLACK).contains(&silence),
        "watchdog stop {silence:?} after the last command"
    );
    wait_line(
        &pc.log,
        down,
        Duration::from_secs(5),
        "the PC missing the Pi",
        absent_warning,
    );
    // Down for well over the 1 s lease, so the link is dropped, not just delayed.
    std::thread::sleep(Duration::from_secs(3).saturating_sub(down.elapsed()));
    let up = Instant::now();
    net.cable(true);
    let after_stop: Vec<Frame> = chair
        .frames()
        .into_iter()
        .filter(|f| f.0 > stop.0 && f.0 < up)
        .collect();
    assert!(
        after_stop.is_empty(),
        "frames while the cable was out: {after_stop:?}"
    );
    wait_line(
        &pc.log,
        up,
        Duration::from_secs(20),
        "the Pi's nodes live again",
        |l| l.contains("the nodes of every other machine are live"),
    );
    // The gate's commands reach the chair again, and the chair's state the PC.
    common::eventually(
        Duration::from_secs(20),
        "the gate's commands at the chair again",
        || chair.frames().iter().any(|f| f.0 > up).then_some(()),
    );
    let mut echo = net
        .dressflow(
            &net.pc,
            &[
                "echo",
                "--graph",
                robot.pc.to_str().unwrap(),
                "whill-bridge/state",
                "-n",
                "1",
            ],
        )
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let echoed = common::eventually(
        Duration::from_secs(20),
        "the chair's state on the PC again",
        || echo.try_wait().unwrap(),
    );
    assert!(echoed.success(), "dressflow echo failed: {echoed}");

    // (b) The Pi's launcher and all its nodes killed: the gate holds, and the PC sees them go.
    let killed = Instant::now();
    let sim = chair.proc.0.id() as i32;
    for pid in net.pids(&net.pi).into_iter().filter(|&p| p != sim) {
        // SAFETY: kill(2) on the test's own processes.
        unsafe {
            libc::kill(pid, libc::SIGKILL);
        }
    }
    let seen = wait_line(
        &pc.log,
        killed,
        Duration::from_secs(10),
        "the PC missing the killed Pi",
        absent_warning,
    );
    eprintln!(
        "measured: the PC saw the Pi's nodes gone {:?} after the kill",
        seen - killed
    );
    assert!(
        seen - killed < Duration::from_secs(2),
        "the PC saw the Pi's nodes gone only after {:?}",
        seen - killed
    );
    // `ps` asked within 2 s of the kill must list them gone.
    let asked = Instant::now();
    assert!(
        asked - killed < Duration::from_secs(2),
        "ps asked {:?} after the kill",
        asked - killed
    );
    let ps = net
        .dressflow(
            &net.pc,
            &["ps", "--graph", robot.pc.to_str().unwrap(), "--json"],
        )
        .output()
        .unwrap();
    assert!(
        ps.status.success(),
        "{}",
        String::from_utf8_lossy(&ps.stderr)
    );
    eprintln!(
        "measured: `dressflow ps` asked {:?} after the kill, answered in {:?}",
        asked - killed,
        asked.elapsed()
    );
    // Node lines; on two machines `ps` also prints each launcher's clock.
    let listed: Vec<String> = String::from_utf8_lossy(&ps.stdout)
        .lines()
        .filter_map(|l| {
            let v = serde_json::from_str::<serde_json::Value>(l).unwrap();
            v["node"].as_str().map(str::to_string)
        })
        .collect();
    assert!(
        listed.contains(&"safety-gate".to_string())
            && !listed.contains(&"whill-bridge".to_string()),
        "ps: {listed:?}; its stderr:\n{}",
        String::from_utf8_lossy(&ps.stderr)
    );
    // Hold a second after the chair's state went stale, then stop the session.
    std::thread::sleep(Duration::from_secs(1));
    let end = Instant::now();
    assert!(pc.proc.terminate().success(), "the PC's launch failed");

    // The recording reads, shows the chair's state missing while the cable was out, and the
    // gate holding then and after the Pi died.
    let messages = robot.recording();
    let state = g.graph.key("whill-bridge", "state");
    let stamps: Vec<u64> = messages
        .iter()
        .filter(|m| m.channel.key == state)
        .map(|m| m.log_time_ns)
        .collect();
    let gap = stamps
        .windows(2)
        .filter(|w| w[1] >= wall_ns(down) && w[0] <= wall_ns(up))
        .map(|w| w[1] - w[0])
        .max()
        .unwrap_or(0);
    assert!(
        gap >= 2_000_000_000,
        "largest gap in the chair's recorded state around the cable's removal: {gap} ns"
    );
    let stale_after = Duration::from_millis(500);
    assert_held_for_stale_chair(
        &gate_statuses(&g, &messages, down + stale_after, up),
        "cable out",
    );
    assert_held_for_stale_chair(
        &gate_statuses(&g, &messages, killed + stale_after, end),
        "Pi killed",
    );
}

#[test]
fn a_killed_gate_has_the_chair_stopped_within_the_watchdog() {
    let Some(net) = Netns::create() else { return };
    let (chair, _robot, _pc, _pi) = start_both(&net, 12);
    chair.wait_moving(Duration::from_secs(60));
    let gate = net
        .pids(&net.pc)
        .into_iter()
        .find(|pid| {
            let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
            let args: Vec<&[u8]> = cmdline.split(|&b| b == 0).collect();
            args.windows(2)
                .any(|w| w == [&b"--node"[..], b"safety-gate"])
        })
        .expect("the gate's process");
    let killed = Instant::now();
    // SAFETY: kill(2) on the test's own process.
    unsafe {
        libc::kill(gate, libc::SIGKILL);
    }
    let (before, stop) = chair.watchdog_stop(killed, Duration::from_secs(5));
    eprintln!(
        "measured: the chair stopped {:?} after the gate's kill, {:?} after its last command",
        stop.0 - killed,
        stop.0 - before.0
    );
    assert!(
        before.1 > 0,
        "the chair was not moving when the gate died: {before:?}"
    );
    assert!(
        stop.0 - killed < WATCHDOG + WATCHDOG_SLACK,
        "the chair stopped {:?} after the gate died",
        stop.0 - killed
    );
}
