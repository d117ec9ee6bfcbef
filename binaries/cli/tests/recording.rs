//! The recorder node end to end: a real `dressflow-recorder` process records samples published
//! over zenoh; the file is read back by the Python `mcap` package (an independent reader),
//! after a clean SIGTERM, after a SIGKILL, and after `dressflow export`.
mod common;

use common::{eventually, free_port, operator_binary, statuses, write_graph, Proc, TempDir};
use dressing::catalog::CATALOG;
use graph::LoadedGraph;
use msg::{Body, Header, JointState, LatentPoint, Sample, WheelchairCommand};
use record::RecordingReader;
use runtime::net::{self, Role};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;
use zenoh::Wait;

/// 2023-11-14 22:13:20 UTC: the recorder names its file after the first stamp.
const BASE_NS: u64 = 1_700_000_000_000_000_000;
const FILE_STAMP: &str = "20231114-221320";

/// Keys and their message types, as three producers of the graph would publish them.
const KEYS: [(&str, &str); 3] = [
    ("sim-baxter/joint_state", "dressflow.JointState"),
    ("sim-chair/command", "dressflow.WheelchairCommand"),
    ("sampler/latent", "dressflow.LatentPoint"),
];

fn sample(key_index: usize, i: u64) -> Sample {
    let body = match key_index {
        0 => Body::JointState(JointState {
            positions: [i as f64 * 1e-3; 14],
            velocities: Some([0.1; 14]),
        }),
        1 => Body::WheelchairCommand(WheelchairCommand {
            forward: (i % 20) as i8,
            sideways: 0,
        }),
        _ => Body::LatentPoint(LatentPoint {
            mean: vec![i as f64, -(i as f64)],
            variance: vec![0.5, f64::NAN],
            progress: i as f64 / 1000.0,
            phase: msg::TrajectoryPhase::Playing,
        }),
    };
    Sample {
        header: Header {
            seq: i,
            stamp_ns: BASE_NS + i * 1_000_000 + key_index as u64,
            source: KEYS[key_index].0.split('/').next().unwrap().into(),
            instance: 7,
            generation: 0,
        },
        body,
    }
}

/// A recorder node of a one-node graph, and the test's zenoh session listening for it.
struct Rig {
    _dir: TempDir,
    graph: LoadedGraph,
    session: zenoh::Session,
    recorder: Proc,
    recordings: PathBuf,
    published: u64,
}

impl Rig {
    fn start(tag: &str, chunk_bytes: usize, flush_ms: u64) -> Rig {
        let dir = TempDir::new(tag);
        let recordings = dir.path().join("recordings");
        let body = format!(
            "clock: wall\nnodes:\n  - id: recorder\n    operator: recorder\n    params:\n      \
             dir: recordings\n      chunk_bytes: {chunk_bytes}\n      flush_ms: {flush_ms}\n"
        );
        let name = format!("rec-{tag}");
        let (path, graph) = write_graph(dir.path(), &name, &body, free_port());
        let session = net::open(
            &graph.graph,
            Role::Launcher,
            &[],
            &runtime::secure::Transport::Plain,
        )
        .expect("test session");
        let recorder = Proc(
            Command::new(operator_binary("dressflow-recorder"))
                .arg("--graph")
                .arg(&path)
                .args(["--node", "recorder"])
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(Stdio::inherit())
                .spawn()
                .expect("spawn dressflow-recorder"),
        );
        let rig = Rig {
            _dir: dir,
            graph,
            session,
            recorder,
            recordings,
            published: 0,
        };
        // The status queryable is declared after the recording subscriber, so once it
        // answers the subscriber is known here too.
        rig.status(Duration::from_secs(30), "the recorder to start", |_| true);
        rig
    }

    /// The recorder's own figures (`operator_status`) once `ok` accepts them.
    fn status(&self, timeout: Duration, what: &str, ok: impl Fn(&Value) -> bool) -> Value {
        eventually(timeout, what, || {
            statuses(&self.session, &self.graph)
                .into_iter()
                .find(|s| s.node == "recorder")
                .map(|s| s.operator_status)
                .filter(|v| ok(v))
        })
    }

    /// Publishes samples `from..to` on every key, in turn.
    fn publish(&mut self, from: u64, to: u64) {
        let publishers: Vec<_> = KEYS
            .iter()
            .map(|(k, _)| {
                self.session
                    .declare_publisher(format!("{}/{k}", self.graph.graph.prefix()))
                    .congestion_control(zenoh::qos::CongestionControl::Block)
                    .wait()
                    .expect("publisher")
            })
            .collect();
        for i in from..to {
            for (k, p) in publishers.iter().enumerate() {
                p.put(sample(k, i).encode()).wait().expect("put");
                self.published += 1;
            }
        }
    }

    /// Waits until the recorder has stored everything published so far.
    fn wait_recorded(&self) -> Value {
        let n = self.published;
        self.status(
            Duration::from_secs(30),
            &format!("{n} recorded samples"),
            |v| v["messages"].as_u64() == Some(n),
        )
    }

    fn file(&self) -> PathBuf {
        self.recordings
            .join(format!("{}-{FILE_STAMP}.mcap", self.graph.graph.graph))
    }
}

/// Runs tests/py/mcap_summary.py; fails, not skips, without the Python packages.
fn python_read(file: &Path, flags: &[&str]) -> Value {
    let here = Path::new(env!("CARGO_MANIFEST_DIR"));
    let probe = Command::new("python3")
        .args(["-c", "import mcap, jsonschema"])
        .status();
    assert!(
        probe.is_ok_and(|s| s.success()),
        "the Python packages `mcap` and `jsonschema` are needed by this test: run the README's \
         test command (`pip install -r binaries/cli/tests/py/requirements.txt`) first"
    );
    let out = Command::new("python3")
        .arg(here.join("tests/py/mcap_summary.py"))
        .arg(file)
        .args(flags)
        .output()
        .expect("run python3");
    assert!(
        out.status.success(),
        "mcap_summary.py failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("mcap_summary.py prints JSON")
}

fn dressflow(args: &[&std::ffi::OsStr]) -> std::process::Output {
    let out = Command::new(env!("CARGO_BIN_EXE_dressflow"))
        .args(args)
        .output()
        .expect("run dressflow");
    assert!(
        out.status.success(),
        "dressflow {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Every key is one channel with its schema, and holds `per_key` messages.
fn assert_channels(py: &Value, graph: &LoadedGraph, per_key: u64, message_encoding: &str) {
    let channels = py["channels"].as_object().expect("channels");
    assert_eq!(channels.len(), KEYS.len(), "{py}");
    for (key, schema) in KEYS {
        let topic = format!("{}/{key}", graph.graph.prefix());
        let c = channels
            .get(&topic)
            .unwrap_or_else(|| panic!("no channel {topic}: {py}"));
        assert_eq!(c["schema_name"], schema, "{topic}");
        assert_eq!(c["schema_encoding"], "jsonschema", "{topic}");
        assert_eq!(c["message_encoding"], message_encoding, "{topic}");
        assert_eq!(py["counts"][&topic], per_key, "{topic}: {py}");
    }
}

#[test]
fn sigterm_finishes_a_file_python_mcap_reads_whole() {
    let mut rig = Rig::start("term", 4096, 200);
    rig.publish(0, 200);
    rig.wait_recorded();
    assert!(rig.recorder.terminate().success(), "recorder exit status");

    let file = rig.file();
    let py = python_read(&file, &[]);
    assert_eq!(py["error"], Value::Null, "{py}");
    assert_channels(&py, &rig.graph, 200, "dressflow-postcard");
    for (key, _) in KEYS {
        let topic = format!("{}/{key}", rig.graph.graph.prefix());
        assert_eq!(py["statistics"][&topic], 200, "summary statistics: {py}");
    }
    assert!(py["chunks"].as_u64().unwrap() > 1, "{py}");
    let meta = &py["metadata"]["dressflow"];
    assert_eq!(meta["graph"], rig.graph.graph.graph.as_str());
    assert_eq!(meta["wire_version"], msg::WIRE_VERSION.to_string());
    let yaml = meta["graph_yaml"].as_str().expect("graph yaml");
    LoadedGraph::from_text(Path::new("<recorded>"), yaml.into(), CATALOG)
        .expect("recorded graph loads");

    // Our reader agrees, and hands back the exact wire bytes in stamp order.
    let reader = RecordingReader::open(&file).unwrap();
    assert!(reader.info().complete);
    let msgs = reader.messages_by_time().unwrap();
    assert_eq!(msgs.len(), 600);
    assert!(msgs
        .windows(2)
        .all(|w| w[0].log_time_ns <= w[1].log_time_ns));
    let s = msgs[4].sample().unwrap();
    assert_eq!(s.header.stamp_ns, msgs[4].log_time_ns);
    let info = dressflow(&["info".as_ref(), file.as_os_str()]);
    let text = String::from_utf8_lossy(&info.stdout);
    assert!(
        text.contains("complete") && text.contains("sim-chair/command"),
        "{text}"
    );
}

#[test]
fn sigkilled_recorder_leaves_a_file_that_reads_to_its_last_chunk() {
    // Small chunks, flushed often: several chunks are on disk when the kill comes.
    let mut rig = Rig::start("kill", 1024, 20);
    rig.publish(0, 300);
    let before = rig.wait_recorded();
    let before = rig.status(Duration::from_secs(10), "chunks on disk", |v| {
        v["flushed_messages"].as_u64() == before["messages"].as_u64()
    });
    rig.publish(300, 310);
    rig.recorder.0.kill().expect("SIGKILL");
    rig.recorder.0.wait().expect("reap");

    let file = rig.file();
    let flushed = before["flushed_messages"].as_u64().unwrap();
    assert!(before["chunks"].as_u64().unwrap() >= 3, "{before}");
    let ours = RecordingReader::open(&file).unwrap().info().clone();
    assert!(!ours.complete, "{ours:?}");
    assert!(ours.messages >= flushed, "{ours:?} < {flushed}");
    assert!(ours.messages <= rig.published);

    let py = python_read(&file, &["--stream"]);
    let py_total: u64 = py["counts"]
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_u64().unwrap())
        .sum();
    assert_eq!(
        py_total, ours.messages,
        "python and dressflow read the same prefix: {py}"
    );
    for c in &ours.channels {
        assert_eq!(
            py["counts"][&c.channel.key], c.messages,
            "{}",
            c.channel.key
        );
    }
}

#[test]
fn export_writes_json_that_validates_against_its_schemas() {
    let mut rig = Rig::start("export", 2048, 100);
    rig.publish(0, 50);
    rig.wait_recorded();
    assert!(rig.recorder.terminate().success());

    let input = rig.file();
    let output = input.with_extension("json.mcap");
    dressflow(&["export".as_ref(), input.as_os_str(), output.as_os_str()]);
    let py = python_read(&output, &["--validate"]);
    assert_eq!(py["error"], Value::Null, "{py}");
    assert_eq!(py["validated"], 150);
    // And Foxglove's reader (tests/py/foxglove_schema.py) takes every schema, or it shows
    // nothing of the file's channels.
    for (name, why) in py["unreadable"].as_object().expect("per schema") {
        assert_eq!(why, &Value::Array(vec![]), "Foxglove refuses {name}");
    }
    assert_eq!(
        py["unreadable"].as_object().map(|u| u.len()),
        Some(3),
        "{py}"
    );
    // The latent point's NaN variance has no JSON form: it goes out as null, which the one
    // type Foxglove's reader takes ("number") refuses. Every other message is valid.
    let latent = format!("{}/{}", rig.graph.graph.prefix(), KEYS[2].0);
    let mut invalid = serde_json::Map::new();
    invalid.insert(
        latent,
        serde_json::json!([50, "$.body.variance[1]: None is not of type 'number'"]),
    );
    assert_eq!(py["invalid"], Value::Object(invalid), "{py}");
    assert_channels(&py, &rig.graph, 50, "json");
    assert_eq!(
        py["metadata"]["dressflow"]["graph"],
        rig.graph.graph.graph.as_str()
    );
    // Exports never overwrite.
    let again = Command::new(env!("CARGO_BIN_EXE_dressflow"))
        .args(["export".as_ref(), input.as_os_str(), output.as_os_str()])
        .output()
        .unwrap();
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("refusing to overwrite"));
}
