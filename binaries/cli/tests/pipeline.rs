//! Real operator processes over real zenoh on loopback: order, robustness, launch failures.
mod common;

use common::*;
use msg::{Body, Header, JointState, Sample, WIRE_VERSION};
use std::collections::HashMap;
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use zenoh::qos::CongestionControl;
use zenoh::Wait;

const CHAIN: &str = "\
nodes:
  - id: pre-a
    operator: preprocessor
    inputs: {joints: external/joints}
    outputs: [joint_state]
    params: {median_window: 1}
  - id: pre-b
    operator: preprocessor
    inputs: {joints: pre-a/joint_state}
    outputs: [joint_state]
    params: {median_window: 1}
  - id: pre-c
    operator: preprocessor
    inputs: {joints: pre-b/joint_state}
    outputs: [joint_state]
    params: {median_window: 1}
";

/// The three-node chain launched and ready, with a test session linked to it.
struct Chain {
    _dir: TempDir,
    path: std::path::PathBuf,
    g: graph::LoadedGraph,
    launcher: Proc,
    session: zenoh::Session,
}

impl Chain {
    fn start(name: &str) -> Chain {
        operator_binary("dressflow-preprocessor");
        let dir = TempDir::new(name);
        let (path, g) = write_graph(dir.path(), name, CHAIN, free_port());
        let launcher = launch(&path, &[]);
        let session = peer(&g);
        wait_ready(
            &session,
            &g,
            &["pre-a", "pre-b", "pre-c"],
            Duration::from_secs(60),
        );
        Chain {
            _dir: dir,
            path,
            g,
            launcher,
            session,
        }
    }
}

fn joint_sample(i: u64) -> Vec<u8> {
    Sample {
        header: Header {
            seq: i,
            stamp_ns: 1_000 + i,
            source: "test".into(),
            ..Default::default()
        },
        body: Body::JointState(JointState {
            positions: [i as f64; 14],
            velocities: None,
        }),
    }
    .encode()
}

#[test]
fn three_nodes_deliver_every_message_in_order_and_drop_bad_samples() {
    let Chain {
        _dir,
        g,
        mut launcher,
        session,
        ..
    } = Chain::start("chain");

    let seen = Arc::new(Mutex::new(Vec::<(u64, f64)>::new()));
    let sink = seen.clone();
    let _sub = session
        .declare_subscriber(g.graph.key("pre-c", "joint_state"))
        .callback(move |s| {
            let sample = Sample::decode(&s.payload().to_bytes()).expect("pre-c output decodes");
            if let Body::JointState(js) = sample.body {
                sink.lock()
                    .unwrap()
                    .push((sample.header.seq, js.positions[0]));
            }
        })
        .wait()
        .unwrap();
    let publisher = session
        .declare_publisher(format!("{}/external/joints", g.graph.prefix()))
        .congestion_control(CongestionControl::Block)
        .wait()
        .unwrap();

    const N: u64 = 2000;
    let mut wrong_version = joint_sample(0);
    wrong_version[2..4].copy_from_slice(&(WIRE_VERSION + 1).to_le_bytes());
    for i in 0..N {
        if i == N / 2 {
            publisher.put(b"garbage bytes".to_vec()).wait().unwrap();
            publisher.put(wrong_version.clone()).wait().unwrap();
        }
        publisher.put(joint_sample(i)).wait().unwrap();
    }

    let got = eventually(Duration::from_secs(30), "all samples at pre-c", || {
        let s = seen.lock().unwrap();
        (s.len() as u64 >= N).then(|| s.clone())
    });
    let want: Vec<(u64, f64)> = (0..N).map(|i| (i, i as f64)).collect();
    assert_eq!(got, want, "pre-c must see every sample once, in order");

    let st = statuses(&session, &g);
    let a = st.iter().find(|s| s.node == "pre-a").expect("pre-a status");
    let joints = &a.inputs["joints"];
    assert_eq!(joints.malformed, 1, "garbage counted: {joints:?}");
    assert_eq!(joints.wrong_version, 1, "wrong version counted: {joints:?}");
    assert_eq!(joints.received, N, "{joints:?}");
    let counts: HashMap<_, _> = st
        .iter()
        .map(|s| (s.node.clone(), s.outputs["joint_state"].sent))
        .collect();
    assert_eq!(counts["pre-c"], N);
    assert!(launcher.terminate().success());
}

/// Runs `dressflow launch` on a graph that must not start; returns its stderr.
fn launch_failure(graph: &std::path::Path) -> String {
    let out = Command::new(dressflow())
        .arg("launch")
        .arg(graph)
        .output()
        .unwrap();
    assert!(!out.status.success(), "launch should have failed");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn launch_fails_clearly_when_a_node_binary_is_missing() {
    let dir = TempDir::new("missing");
    let body = "nodes:\n  - id: pre\n    operator: preprocessor\n    exec: /nonexistent/dressflow-preprocessor\n    outputs: [joint_state]\n";
    let (path, _) = write_graph(dir.path(), "missing", body, free_port());
    let err = launch_failure(&path);
    assert!(
        err.contains("node `pre`: cannot start `/nonexistent/dressflow-preprocessor`"),
        "{err}"
    );
}

#[test]
fn launch_reports_the_reason_of_a_node_that_fails_to_start() {
    let dir = TempDir::new("failstart");
    // A node program that refuses to start and says why, as an operator with a missing model does.
    let script = dir.path().join("refuse.sh");
    std::fs::write(
        &script,
        "#!/bin/sh\necho 'model.mrd: no such file' >&2\nexit 3\n",
    )
    .unwrap();
    std::fs::set_permissions(&script, std::os::unix::fs::PermissionsExt::from_mode(0o755)).unwrap();
    let body = format!(
        "nodes:\n  - id: pre\n    operator: preprocessor\n    exec: {}\n    outputs: [joint_state]\n",
        script.display()
    );
    let (path, _) = write_graph(dir.path(), "failstart", &body, free_port());
    let err = launch_failure(&path);
    assert!(err.contains("node `pre` failed to start"), "{err}");
    assert!(err.contains("model.mrd: no such file"), "{err}");
}

#[test]
fn ps_lists_live_nodes_and_echo_prints_decoded_samples() {
    let Chain {
        _dir,
        path,
        g,
        launcher: _launcher,
        session,
    } = Chain::start("psecho");

    let ps = Command::new(dressflow())
        .args(["ps", "--json", "--graph"])
        .arg(&path)
        .output()
        .unwrap();
    assert!(
        ps.status.success(),
        "{}",
        String::from_utf8_lossy(&ps.stderr)
    );
    let rows: Vec<serde_json::Value> = String::from_utf8_lossy(&ps.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let mut nodes: Vec<&str> = rows.iter().map(|r| r["node"].as_str().unwrap()).collect();
    nodes.sort();
    assert_eq!(nodes, ["pre-a", "pre-b", "pre-c"]);
    assert!(rows
        .iter()
        .all(|r| r["generation"] == 0 && r["pid"].as_u64().unwrap() > 0));

    // echo exits after 3 samples; keep feeding the chain until it has them.
    let mut echo = Proc(
        Command::new(dressflow())
            .args(["echo", "pre-c/joint_state", "-n", "3", "--graph"])
            .arg(&path)
            .stdout(std::process::Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let publisher = session
        .declare_publisher(format!("{}/external/joints", g.graph.prefix()))
        .wait()
        .unwrap();
    let mut i = 0;
    eventually(Duration::from_secs(30), "echo to print 3 samples", || {
        publisher.put(joint_sample(i)).wait().unwrap();
        i += 1;
        echo.0.try_wait().unwrap().map(|_| ())
    });
    let mut out = String::new();
    std::io::Read::read_to_string(echo.0.stdout.as_mut().unwrap(), &mut out).unwrap();
    let lines: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 3, "{out}");
    for l in &lines {
        assert_eq!(l["type"], "JointState");
        assert_eq!(l["header"]["source"], "pre-c");
        assert_eq!(l["key"], g.graph.key("pre-c", "joint_state"));
        assert_eq!(l["body"]["positions"].as_array().unwrap().len(), 14);
    }
}
