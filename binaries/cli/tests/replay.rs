//! A recorded simulated session replayed through the graph gives identical outputs at any rate
//! and loses nothing.
mod common;

use common::*;
use record::RecordingReader;
use std::path::Path;
use std::process::Command;

const GRAPH: &str = "\
clock: sim
nodes:
  - id: baxter-bridge
    operator: baxter-bridge
    outputs: [joint_state]
  - id: whill-bridge
    operator: whill-bridge
    inputs: {command: safety-gate/wheelchair_command}
    outputs: [state]
  - id: preprocessor
    operator: preprocessor
    inputs: {joints: baxter-bridge/joint_state}
    outputs: [joint_state]
  - id: safety-gate
    operator: safety-gate
    inputs: {joints: preprocessor/joint_state, wheelchair_state: whill-bridge/state}
    outputs: [wheelchair_command, status, arm_command]
  - id: recorder
    operator: recorder
    params: {dir: rec}
";

/// `dressflow replay` from the repository root (where recorded graphs' relative paths point).
fn replay(rec: &Path, out: &Path, pace: &[&str]) -> serde_json::Value {
    let o = Command::new(dressflow())
        .current_dir(workspace_root())
        .arg("replay")
        .arg(rec)
        .args(pace)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "replay failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).expect("replay prints a JSON report")
}

/// Launches `graph` with `args` until it stops by itself; returns the recording it left in `dir`.
fn session_recording(graph: &Path, dir: &Path, args: &[&str]) -> std::path::PathBuf {
    let status = Command::new(dressflow())
        .arg("launch")
        .arg(graph)
        .args(args)
        .status()
        .unwrap();
    assert!(status.success());
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|x| x == "mcap"))
        .expect("the recorder wrote a file")
}

fn count(path: &Path, key_suffix: &str) -> u64 {
    let r = RecordingReader::open(path).unwrap();
    r.info()
        .channels
        .iter()
        .filter(|c| c.channel.key.ends_with(key_suffix))
        .map(|c| c.messages)
        .sum()
}

#[test]
fn replay_max_twice_and_rate_1_are_identical_and_lossless() {
    for b in [
        "dressflow-baxter-bridge",
        "dressflow-whill-bridge",
        "dressflow-preprocessor",
        "dressflow-safety-gate",
        "dressflow-recorder",
    ] {
        operator_binary(b);
    }
    let dir = TempDir::new("replay");
    std::fs::create_dir_all(dir.path().join("rec")).unwrap();
    let (graph, _) = write_graph(dir.path(), "replayed", GRAPH, free_port());
    let rec = session_recording(
        &graph,
        &dir.path().join("rec"),
        &["--speed", "10", "--duration", "4"],
    );
    let recorded = count(&rec, "baxter-bridge/joint_state");
    assert!(
        recorded >= 300,
        "4 s at 100 Hz should record ~400 joint states, got {recorded}"
    );

    let outs: Vec<_> = ["max-1", "max-2", "rate-1"]
        .iter()
        .map(|n| dir.path().join(format!("{n}.mcap")))
        .collect();
    let reports = [
        replay(&rec, &outs[0], &["--max"]),
        replay(&rec, &outs[1], &["--max"]),
        replay(&rec, &outs[2], &["--rate", "1"]),
    ];
    for r in &reports {
        assert_eq!(r["lost"], 0, "{r}");
        assert_eq!(
            r["replayed"].as_u64().unwrap(),
            recorded + count(&rec, "whill-bridge/state")
        );
    }
    // Every replayed joint state went through the preprocessor: nothing dropped at --max.
    assert_eq!(count(&outs[0], "preprocessor/joint_state"), recorded);
    assert!(count(&outs[0], "safety-gate/wheelchair_command") > 0);
    let bytes: Vec<Vec<u8>> = outs.iter().map(|p| std::fs::read(p).unwrap()).collect();
    assert!(bytes[0] == bytes[1], "two --max replays differ");
    assert!(bytes[0] == bytes[2], "--max and --rate 1 replays differ");
}

#[test]
fn the_default_graph_launches_records_and_replays_with_the_shipped_model() {
    for b in ["dressflow-latent-sampler", "dressflow-mrd-inferencer"] {
        operator_binary(b);
    }
    let dir = TempDir::new("default-graph");
    let graph = default_graph_copy(dir.path(), &[]);
    let rec = session_recording(
        &graph,
        &dir.path().join("rec"),
        &["--speed", "10", "--duration", "6"],
    );
    for key in [
        "latent-sampler/joint_command",
        "mrd-inferencer/prediction",
        "safety-gate/wheelchair_command",
        "safety-gate/arm_command",
        "whill-bridge/state",
    ] {
        assert!(count(&rec, key) > 0, "nothing recorded on {key}");
    }
    let out = dir.path().join("replayed.mcap");
    let report = replay(&rec, &out, &["--max"]);
    assert_eq!(report["lost"], 0, "{report}");
    // The inferencer saw every preprocessed joint state once.
    assert_eq!(
        count(&out, "mrd-inferencer/prediction"),
        count(&out, "preprocessor/joint_state")
    );
}

/// (key, log time, bytes) of every message on the channels of `nodes`, in file order.
fn messages_of(path: &Path, nodes: &[&str]) -> Vec<(String, u64, Vec<u8>)> {
    RecordingReader::open(path)
        .unwrap()
        .messages_by_time()
        .unwrap()
        .into_iter()
        .filter(|m| {
            nodes
                .iter()
                .any(|n| m.channel.key.contains(&format!("/{n}/")))
        })
        .map(|m| (m.channel.key.clone(), m.log_time_ns, m.data.clone()))
        .collect()
}

#[test]
fn the_shipped_recording_replayed_through_the_graph_reproduces_its_outputs_exactly() {
    let root = workspace_root();
    let shipped = root.join("recordings/demo.mcap");
    let dir = TempDir::new("shipped-replay");
    let out = dir.path().join("replayed.mcap");
    // The graph stored in the recording; its model path is relative to the repository root.
    replay(&shipped, &out, &["--max"]);
    let computed = [
        "preprocessor",
        "mrd-inferencer",
        "latent-sampler",
        "safety-gate",
    ];
    let want = messages_of(&shipped, &computed);
    let got = messages_of(&out, &computed);
    assert!(
        want.iter()
            .any(|m| m.0.ends_with("safety-gate/wheelchair_command")),
        "the shipped recording holds the graph's outputs"
    );
    assert_eq!(got.len(), want.len(), "message count differs");
    for (g, w) in got.iter().zip(&want) {
        assert!(g == w, "first difference on {} at {}", w.0, w.1);
    }
    // The chair moved in the recorded session: the outputs are not a trivial stream of stops.
    let reader = RecordingReader::open(&shipped).unwrap();
    let moved = reader
        .messages()
        .unwrap()
        .filter(|m| m.channel.key.ends_with("safety-gate/wheelchair_command"))
        .any(|m| matches!(m.sample().unwrap().body, msg::Body::WheelchairCommand(c) if c.forward > 0));
    assert!(
        moved,
        "the gate never let the chair move in the shipped session"
    );
}
