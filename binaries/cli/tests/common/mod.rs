//! Helpers shared by the integration tests: real binaries, real zenoh on loopback.
#![allow(dead_code)] // each test binary uses a different subset

use dressing::catalog::CATALOG;
use graph::LoadedGraph;
use runtime::net::{self, Role};
use runtime::status::NodeStatus;
use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;

/// The workspace root: where dataflow.yaml, models/ and recordings/ are, and beside which
/// ../shared lies.
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The `dressflow` binary under test.
pub fn dressflow() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_dressflow"))
}

/// An operator binary built beside `dressflow` (CI builds the whole workspace first).
pub fn operator_binary(name: &str) -> PathBuf {
    let p = dressflow().with_file_name(name);
    assert!(
        p.is_file(),
        "{} is not built: run `cargo build --release --workspace` first",
        p.display()
    );
    p
}

/// A port on 127.0.0.1 that was free a moment ago for TCP and for UDP (QUIC listens on UDP;
/// a port only TCP-free collided with another test's QUIC socket in CI).
pub fn free_port() -> u16 {
    (0..100)
        .find_map(|_| {
            let tcp = std::net::TcpListener::bind("127.0.0.1:0").ok()?;
            let port = tcp.local_addr().ok()?.port();
            std::net::UdpSocket::bind(("127.0.0.1", port)).ok()?;
            Some(port)
        })
        .expect("a free loopback port")
}

/// A fresh temporary directory, removed on drop.
pub struct TempDir(pub PathBuf);
impl TempDir {
    pub fn new(tag: &str) -> TempDir {
        let p = std::env::temp_dir().join(format!(
            "dressflow-test-{tag}-{}-{}",
            std::process::id(),
            Instant::now().elapsed().as_nanos() ^ (free_port() as u128)
        ));
        std::fs::create_dir_all(&p).expect("temp dir");
        TempDir(p)
    }
    pub fn path(&self) -> &Path {
        &self.0
    }
}
impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Writes a graph file whose launcher listens on `port`, and loads it.
pub fn write_graph(dir: &Path, name: &str, body: &str, port: u16) -> (PathBuf, LoadedGraph) {
    let text =
        format!("graph: {name}\nsecurity: off\nzenoh:\n  listen: [tcp/127.0.0.1:{port}]\n{body}");
    let path = dir.join(format!("{name}.yaml"));
    std::fs::write(&path, text).expect("write graph");
    let g = LoadedGraph::load(&path, CATALOG).unwrap_or_else(|e| panic!("test graph invalid: {e}"));
    (path, g)
}

/// A child process killed (SIGTERM, then SIGKILL) when dropped.
pub struct Proc(pub Child);
impl Proc {
    pub fn terminate(&mut self) -> std::process::ExitStatus {
        // SAFETY: kill(2) on our own child.
        unsafe {
            libc::kill(self.0.id() as i32, libc::SIGTERM);
        }
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            if let Ok(Some(s)) = self.0.try_wait() {
                return s;
            }
            if Instant::now() > deadline {
                let _ = self.0.kill();
                return self.0.wait().expect("wait");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}
impl Drop for Proc {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            self.terminate();
        }
    }
}

/// `dressflow launch FILE` in the background.
pub fn launch(graph: &Path, extra: &[&str]) -> Proc {
    Proc(
        Command::new(dressflow())
            .arg("launch")
            .arg(graph)
            .args(extra)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn dressflow launch"),
    )
}

/// A test-side zenoh peer of the graph.
pub fn peer(g: &LoadedGraph) -> zenoh::Session {
    let transport = runtime::secure::console_transport(g).expect("the console's keys");
    net::open(&g.graph, Role::Peer, &[], &transport).expect("open test session")
}

/// Polls the status queryables until `nodes` all answer and `session` is linked to each.
pub fn wait_ready(session: &zenoh::Session, g: &LoadedGraph, nodes: &[&str], timeout: Duration) {
    let deadline = Instant::now() + timeout;
    loop {
        let st = statuses(session, g);
        let linked = session.info().peers_zid().wait().count();
        if nodes.iter().all(|n| st.iter().any(|s| s.node == *n)) && linked > nodes.len() {
            return;
        }
        assert!(
            Instant::now() < deadline,
            "nodes {nodes:?} not ready within {timeout:?}; answered: {:?}",
            st.iter().map(|s| &s.node).collect::<Vec<_>>()
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// The status of every live node of the graph.
pub fn statuses(session: &zenoh::Session, g: &LoadedGraph) -> Vec<NodeStatus> {
    let replies = session
        .get(graph::keys::status_of(&g.graph.graph, "*"))
        .timeout(Duration::from_secs(1))
        .wait()
        .expect("status query");
    let mut out = Vec::new();
    while let Ok(r) = replies.recv() {
        if let Ok(s) = r.result() {
            if let Ok(st) = serde_json::from_slice::<NodeStatus>(&s.payload().to_bytes()) {
                out.push(st);
            }
        }
    }
    out
}

/// Runs a command to its end, failing with its stderr unless it succeeded.
pub fn run(cmd: &mut Command) -> std::process::Output {
    let out = cmd.output().expect("run dressflow");
    assert!(
        out.status.success(),
        "{cmd:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Polls `f` until it returns Some or the timeout passes.
pub fn eventually<T>(timeout: Duration, what: &str, mut f: impl FnMut() -> Option<T>) -> T {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The repository's `dataflow.yaml`, made runnable from `dir`: its own loopback port, the
/// shipped model by absolute path, recordings into `dir/rec`; then each `(from, to)` edit.
pub fn default_graph_copy(dir: &Path, edits: &[(&str, &str)]) -> PathBuf {
    let root = workspace_root();
    let model = root.join("models/demo.mrd");
    let mut text = std::fs::read_to_string(root.join("dataflow.yaml"))
        .expect("dataflow.yaml")
        .replace(
            "quic/127.0.0.1:7447",
            &format!("quic/127.0.0.1:{}", free_port()),
        )
        .replace(
            "model: models/demo.mrd",
            &format!("model: {}", model.display()),
        )
        .replace("dir: recordings", "dir: rec");
    for (from, to) in edits {
        assert!(text.contains(from), "dataflow.yaml has no `{from}`");
        text = text.replace(from, to);
    }
    std::fs::create_dir_all(dir.join("rec")).expect("recording dir");
    let graph = dir.join("dataflow.yaml");
    std::fs::write(&graph, text).expect("write graph");
    keys_init(&graph);
    graph
}

/// `dressflow keys init GRAPH`: the graph's keys where `launch` and the console look, so a
/// test's console session does not race the launcher creating them.
pub fn keys_init(graph: &Path) {
    let out = Command::new(dressflow())
        .args(["keys", "init"])
        .arg(graph)
        .output()
        .expect("run dressflow keys init");
    assert!(
        out.status.success(),
        "keys init failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A gate status as the test received it: (arrival, forward, reasons).
pub type GateDecision = (Instant, i8, Vec<msg::SafetyReason>);

/// Every status the safety gate publishes from now on, stamped with its arrival.
pub fn gate_decisions(
    session: &zenoh::Session,
    g: &LoadedGraph,
) -> (
    std::sync::Arc<std::sync::Mutex<Vec<GateDecision>>>,
    zenoh::pubsub::Subscriber<()>,
) {
    let seen: std::sync::Arc<std::sync::Mutex<Vec<GateDecision>>> = Default::default();
    let sink = seen.clone();
    let sub = session
        .declare_subscriber(g.graph.key("safety-gate", "status"))
        .callback(move |z| {
            if let Ok(msg::Sample {
                body: msg::Body::SafetyStatus(st),
                ..
            }) = msg::Sample::decode(&z.payload().to_bytes())
            {
                sink.lock()
                    .unwrap()
                    .push((Instant::now(), st.forward, st.reasons));
            }
        })
        .wait()
        .expect("subscribe to the gate's status");
    (seen, sub)
}

/// The first decision after `after` that stops the chair (forward 0), waiting up to 5 s.
pub fn first_stop_after(
    seen: &std::sync::Mutex<Vec<GateDecision>>,
    after: Instant,
) -> (Instant, Vec<msg::SafetyReason>) {
    eventually(Duration::from_secs(5), "the gate to stop the chair", || {
        seen.lock()
            .unwrap()
            .iter()
            .find(|s| s.0 > after && s.1 == 0)
            .map(|s| (s.0, s.2.clone()))
    })
}

/// Runs `dressflow launch` to its own end (failing after `limit`); returns stdout.
pub fn launch_to_end(graph: &Path, args: &[&str], limit: Duration) -> String {
    let mut child = Command::new(dressflow())
        .arg("launch")
        .arg(graph)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + limit;
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("the session did not end by itself within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let out = child.wait_with_output().unwrap();
    assert!(status.success(), "launch failed: {status}");
    String::from_utf8(out.stdout).unwrap()
}

/// Lines of a child's output, each with the time it was read.
pub type Lines = Arc<Mutex<Vec<(Instant, String)>>>;

pub fn collect(pipe: impl Read + Send + 'static, into: &Lines, tag: String) {
    let into = into.clone();
    std::thread::spawn(move || {
        for line in BufReader::new(pipe).lines().map_while(Result::ok) {
            eprintln!("{tag}: {line}");
            into.lock().unwrap().push((Instant::now(), line));
        }
    });
}

/// Waits until a line after `since` satisfies `want`; returns when it was read.
pub fn wait_line(
    lines: &Lines,
    since: Instant,
    timeout: Duration,
    what: &str,
    want: impl Fn(&str) -> bool,
) -> Instant {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some((at, _)) = lines
            .lock()
            .unwrap()
            .iter()
            .find(|(at, l)| *at >= since && want(l))
        {
            return *at;
        }
        assert!(
            Instant::now() < deadline,
            "timed out after {timeout:?} waiting for {what}"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// A running `dressflow whill-sim --pty`: its pseudo-terminal and its log.
pub struct WhillSim {
    pub proc: Proc,
    pub pty: String,
    pub log: Lines,
}

/// Starts `sim` (a `whill-sim --pty` command, perhaps in a namespace) and reads its pty.
pub fn start_whill_sim(mut sim: Command) -> WhillSim {
    let mut child = sim
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn whill-sim");
    let mut pty = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut pty)
        .expect("whill-sim prints its pty");
    let log = Lines::default();
    collect(child.stderr.take().unwrap(), &log, "whill-sim".into());
    let pty = pty.trim_end().to_string();
    assert!(pty.starts_with("/dev/pts/"), "whill-sim printed {pty:?}");
    WhillSim {
        proc: Proc(child),
        pty,
        log,
    }
}

/// The speed per tilt unit of `dressflow whill-sim` at its default `--max-speed-mps` (1 m/s at
/// tilt 100), and its acceleration (0.5 m/s²).
pub const WHILL_SIM_MPS_PER_UNIT: f64 = 0.01;

/// Writes `whill-calibration.json` into `dir` for a chair of `mps_per_unit` with `whill
/// calibrate`'s stated bounds (speed within 15 %; `whill-sim`'s acceleration and no delay lie
/// within the others); returns its file name, for the bridge's `calibration` param.
pub fn write_calibration(dir: &Path, mps_per_unit: f64) -> &'static str {
    const NAME: &str = "whill-calibration.json";
    let c =
        whill::calibration::Calibration::stated(mps_per_unit, whill::calibration::Stated::DEFAULT);
    c.save(&dir.join(NAME)).expect("write the calibration");
    NAME
}
