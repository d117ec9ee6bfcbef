//! `dressflow view` and `dressflow replay --view`: the keys of a live session and of a replay
//! served over the Foxglove WebSocket protocol, checked by an independent client of that
//! protocol (tests/py/foxglove_client.py: Python `websockets`, no Foxglove SDK) that subscribes,
//! decodes the binary message frames and validates each JSON payload against the advertised
//! jsonschema, and checks every advertised schema against the rules of Foxglove's JSON-schema
//! reader (tests/py/foxglove_schema.py), which refuses a whole channel it cannot read.
mod common;

use common::*;
use record::RecordingReader;
use serde_json::Value;
use std::collections::HashMap;
use std::ffi::OsStr;
use std::io::Read;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Runs the independent client until it has `count` messages on each of `topics`; returns
/// what it printed, one JSON value a line. Fails, not skips, without the Python packages.
fn foxglove_client(url: &str, topics: &[&str], count: usize) -> Vec<Value> {
    let probe = Command::new("python3")
        .args(["-c", "import websockets, jsonschema"])
        .status();
    assert!(
        probe.is_ok_and(|s| s.success()),
        "the Python packages `websockets` and `jsonschema` are needed by this test: run the \
         README's test command (`pip install -r binaries/cli/tests/py/requirements.txt`) first"
    );
    let mut cmd = Command::new("python3");
    cmd.arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/py/foxglove_client.py"))
        .arg(url)
        .args(["--count", &count.to_string(), "--timeout", "90"]);
    for t in topics {
        cmd.args(["--topic", t]);
    }
    let out = cmd.output().expect("run python3");
    assert!(
        out.status.success(),
        "foxglove_client.py failed ({}): {}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("the client prints JSON lines"))
        .collect()
}

/// The messages the client received on `topic`, after checking what holds for every channel
/// of a view: advertised as JSON with a jsonschema named after the message type, at least
/// `count` messages, each valid against that schema, logged at its header stamp and sent by
/// the node the topic names.
fn served<'a>(lines: &'a [Value], topic: &str, schema: &str, count: usize) -> Vec<&'a Value> {
    let ad = lines
        .iter()
        .find(|l| l["advertised"] == topic)
        .unwrap_or_else(|| panic!("`{topic}` was not advertised"));
    assert_eq!(ad["encoding"], "json", "{ad}");
    assert_eq!(ad["schema_encoding"], "jsonschema", "{ad}");
    assert_eq!(ad["schema_name"], schema, "{ad}");
    let got: Vec<&Value> = lines.iter().filter(|l| l["topic"] == topic).collect();
    assert!(got.len() >= count, "{} messages on `{topic}`", got.len());
    let node = topic.split('/').next().expect("node/output");
    for m in &got {
        assert_eq!(m["valid"], true, "invalid against its schema: {m}");
        let header = &m["message"]["header"];
        assert_eq!(
            m["log_time"], header["stamp_ns"],
            "log time is the stamp: {m}"
        );
        assert_eq!(header["source"], node, "{m}");
    }
    got
}

/// Every channel the view advertised (at least `types` message types of them) has a schema that
/// Foxglove's reader takes: one it refuses leaves that channel's panels empty, payloads or not.
fn foxglove_reads_every_schema(lines: &[Value], types: usize) {
    let ads: Vec<&Value> = lines
        .iter()
        .filter(|l| l["advertised"].is_string())
        .collect();
    let names: std::collections::BTreeSet<&str> = ads
        .iter()
        .filter_map(|a| a["schema_name"].as_str())
        .collect();
    assert!(names.len() >= types, "advertised only {names:?}");
    let refused: Vec<String> = ads
        .iter()
        .filter(|a| a["unreadable"] != Value::Array(vec![]))
        .map(|a| {
            format!(
                "{} ({}): {}",
                a["advertised"], a["schema_name"], a["unreadable"]
            )
        })
        .collect();
    assert!(
        refused.is_empty(),
        "Foxglove's schema reader refuses {} of {} channels:\n{}",
        refused.len(),
        ads.len(),
        refused.join("\n")
    );
}

#[test]
fn a_live_session_is_served_to_an_independent_foxglove_client() {
    let dir = TempDir::new("view-live");
    let graph = default_graph_copy(dir.path(), &[]);
    let _session = launch(&graph, &["--speed", "1"]);
    let port = free_port();
    let mut child = Command::new(dressflow())
        .arg("view")
        .arg("--graph")
        .arg(&graph)
        .args(["--port", &port.to_string()])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("spawn dressflow view");
    let said = Lines::default();
    collect(child.stdout.take().expect("stdout"), &said, "view".into());
    let _view = Proc(child);
    let url = format!("ws://127.0.0.1:{port}");
    wait_line(
        &said,
        Instant::now() - Duration::from_secs(1),
        Duration::from_secs(60),
        "the view to say where it serves",
        |l| l.contains(&url),
    );

    let lines = foxglove_client(&url, &["safety-gate/status", "whill-bridge/state"], 20);
    foxglove_reads_every_schema(&lines, 6);
    for m in served(&lines, "safety-gate/status", "dressflow.SafetyStatus", 20) {
        let body = &m["message"]["body"];
        assert!(body["state"].is_string(), "{m}");
        assert!(body["reasons"].is_array(), "{m}");
    }
    for m in served(
        &lines,
        "whill-bridge/state",
        "dressflow.WheelchairState",
        20,
    ) {
        let d = &m["message"]["body"]["distance_to_robot_m"];
        assert!(d.as_f64().is_some_and(|d| d > 0.0 && d < 5.0), "{m}");
    }
}

#[test]
fn a_replay_is_served_with_view_and_what_it_serves_is_what_it_records() {
    let dir = TempDir::new("view-replay");
    let out = dir.path().join("replayed.mcap");
    let port = free_port();
    // The graph stored in the recording; its model path is relative to the repository root.
    let mut child = Command::new(dressflow())
        .current_dir(workspace_root())
        .args(["replay", "recordings/demo.mcap", "--rate", "1"])
        .args(["--view", &port.to_string()])
        .arg("--out")
        .arg(&out)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("spawn dressflow replay");
    let mut report = child.stdout.take().expect("stdout");
    let mut replay = Proc(child);

    // A computed key and a replayed one: the view serves every key of the replay's graph.
    let computed = "mrd-inferencer/prediction";
    let lines = foxglove_client(
        &format!("ws://127.0.0.1:{port}"),
        &[computed, "baxter-bridge/joint_state"],
        20,
    );
    foxglove_reads_every_schema(&lines, 6);
    let predictions = served(&lines, computed, "dressflow.WheelchairPrediction", 20);
    served(
        &lines,
        "baxter-bridge/joint_state",
        "dressflow.JointState",
        20,
    );

    let status = eventually(Duration::from_secs(120), "the replay to end", || {
        replay.0.try_wait().expect("wait for the replay")
    });
    assert!(status.success(), "replay failed: {status}");
    let mut text = String::new();
    report
        .read_to_string(&mut text)
        .expect("the replay's report");
    let report: Value = serde_json::from_str(&text).expect("the replay prints a JSON report");
    assert_eq!(report["lost"], 0, "{report}");

    // Each prediction served is the one the replay recorded with that seq.
    let reader = RecordingReader::open(&out).expect("the replay's recording");
    let recorded: HashMap<u64, Value> = reader
        .messages()
        .expect("read the recording")
        .filter(|m| m.channel.key.ends_with(computed))
        .map(|m| {
            let s = m.sample().expect("a sample");
            (s.header.seq, s.to_json())
        })
        .collect();
    for m in predictions {
        let message = &m["message"];
        let seq = message["header"]["seq"].as_u64().expect("a seq");
        let want = recorded
            .get(&seq)
            .unwrap_or_else(|| panic!("prediction {seq} was served but not recorded"));
        assert!(same(message, want), "served {message}, recorded {want}");
    }
}

/// Equal JSON, numbers within a rounding of each other (the client parses and prints them
/// again in Python).
fn same(a: &Value, b: &Value) -> bool {
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => match (x.as_f64(), y.as_f64()) {
            (Some(x), Some(y)) => (x - y).abs() <= 1e-12 * x.abs().max(1.0),
            _ => x == y,
        },
        (Value::Array(x), Value::Array(y)) => {
            x.len() == y.len() && x.iter().zip(y).all(|(x, y)| same(x, y))
        }
        (Value::Object(x), Value::Object(y)) => {
            x.len() == y.len() && x.iter().all(|(k, v)| y.get(k).is_some_and(|w| same(v, w)))
        }
        _ => a == b,
    }
}

#[test]
fn a_port_in_use_is_named_in_the_error() {
    let taken = std::net::TcpListener::bind("127.0.0.1:0").expect("a loopback port");
    let port = taken.local_addr().expect("its address").port().to_string();
    let dir = TempDir::new("view-port");
    let graph = default_graph_copy(dir.path(), &[]);
    let out = dir.path().join("replayed.mcap");
    let view: Vec<&OsStr> = vec!["view".as_ref(), "--graph".as_ref(), graph.as_ref()];
    let replay: Vec<&OsStr> = vec![
        "replay".as_ref(),
        "recordings/demo.mcap".as_ref(),
        "--out".as_ref(),
        out.as_ref(),
    ];
    for (args, flag) in [(view, "--port"), (replay, "--view")] {
        let started = Instant::now();
        let o = Command::new(dressflow())
            .current_dir(workspace_root())
            .args(&args)
            .args([flag, &port])
            .output()
            .expect("run dressflow");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{args:?} {flag} {port} succeeded");
        assert!(
            err.contains(&format!("127.0.0.1:{port}")) && err.contains("in use"),
            "{args:?}: {err}"
        );
        assert!(
            started.elapsed() < Duration::from_secs(5),
            "it failed only after {:?}",
            started.elapsed()
        );
        assert!(!out.exists(), "the replay ran");
    }
}
