//! Teaching dressflow a demonstration, end to end in simulation: `dressflow demo record` runs
//! the demonstration graph (the simulated demonstrator's hands on the arms, a scripted teleop
//! on the chair, the safety gate between), `dressflow train` learns a model from that
//! recording, and `dressflow launch` runs a dressing session with the new model.
mod common;

use common::*;
use msg::{Body, Sample};
use record::RecordingReader;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

/// The repository's dataflow.demo.yaml on its own port, recording into `dir/rec`.
fn demonstration_graph(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(workspace_root().join("dataflow.demo.yaml"))
        .unwrap()
        .replace(
            "quic/127.0.0.1:7448",
            &format!("quic/127.0.0.1:{}", free_port()),
        )
        .replace("dir: recordings", "dir: rec");
    std::fs::create_dir_all(dir.join("rec")).unwrap();
    let path = dir.join("dataflow.demo.yaml");
    std::fs::write(&path, text).unwrap();
    keys_init(&path);
    path
}

/// Runs `dressflow ARGS` to its end in `dir`; returns stdout.
fn dressflow_in(dir: &Path, args: &[&str]) -> String {
    let out = run(Command::new(dressflow())
        .args(args)
        .current_dir(dir)
        .stdin(Stdio::null()));
    String::from_utf8(out.stdout).unwrap()
}

/// Every decoded sample on the channel of `key_suffix`.
fn samples(path: &Path, key_suffix: &str) -> Vec<Sample> {
    RecordingReader::open(path)
        .unwrap()
        .messages_by_time()
        .unwrap()
        .into_iter()
        .filter(|m| m.channel.key.ends_with(key_suffix))
        .map(|m| m.sample().unwrap())
        .collect()
}

#[test]
fn a_demonstration_recorded_in_simulation_trains_a_model_that_dresses() {
    for b in [
        "dressflow-teleop",
        "dressflow-baxter-bridge",
        "dressflow-latent-sampler",
        "dressflow-mrd-inferencer",
    ] {
        operator_binary(b);
    }
    let dir = TempDir::new("demonstration");
    let graph = demonstration_graph(dir.path());

    // Record the 40 s demonstration at 2x, with time to spare for the start: faster, a loaded
    // machine's latencies exceed the gate's 200 ms of graph time, it holds the chair now and
    // then, and the tilt recorded has gaps the demonstrator never made.
    let out = dressflow_in(
        dir.path(),
        &[
            "demo",
            "record",
            graph.to_str().unwrap(),
            "--speed",
            "2",
            "--duration",
            "42",
        ],
    );
    eprintln!("{out}");
    let rec = out
        .lines()
        .find_map(|l| l.strip_prefix("  dressflow train "))
        .and_then(|l| l.split(" --starts ").next())
        .map(PathBuf::from)
        .unwrap_or_else(|| panic!("no train command printed: {out}"));
    assert!(rec.is_file(), "{}", rec.display());

    // The chair was driven, only through the gate and within its rules; no arm command.
    let commands: Vec<i8> = samples(&rec, "safety-gate/wheelchair_command")
        .iter()
        .map(|s| match &s.body {
            Body::WheelchairCommand(c) => c.forward,
            _ => panic!("{s:?}"),
        })
        .collect();
    let max = commands.iter().copied().max().unwrap_or(0);
    assert!(max > 0, "the gate never let the teleop drive the chair");
    assert!(max <= 15, "forward {max} beyond the gate's max_forward");
    let applied: Vec<i8> = samples(&rec, "whill-bridge/state")
        .iter()
        .filter_map(|s| match &s.body {
            Body::WheelchairState(ws) => Some(ws.applied.forward),
            _ => None,
        })
        .collect();
    assert!(
        applied.iter().all(|f| commands.contains(f)),
        "the bridge applied a tilt the gate never sent"
    );
    assert!(
        samples(&rec, "arm_command").is_empty(),
        "an arm command was recorded during the demonstration"
    );

    // Train from it from six starts, as the README says: some stop in a local optimum without
    // a shared dim, the highest bound is kept.
    let model = dir.path().join("mine.mrd");
    dressflow_in(
        dir.path(),
        &[
            "train",
            rec.to_str().unwrap(),
            "--starts",
            "6",
            "-o",
            model.to_str().unwrap(),
        ],
    );
    let shown: Value = serde_json::from_str(&dressflow_in(
        dir.path(),
        &["model", "show", "--json", model.to_str().unwrap()],
    ))
    .unwrap();
    assert!(
        !shown["shared_dims"].as_array().unwrap().is_empty(),
        "no shared latent dim: {shown}"
    );

    // Launch a dressing session with the new model (at 4x, as the recording).
    let session = default_graph_copy(&dir.path().join("session"), &[]);
    let text = std::fs::read_to_string(&session).unwrap();
    let shipped = workspace_root().join("models/demo.mrd");
    std::fs::write(
        &session,
        text.replace(&shipped.display().to_string(), &model.display().to_string()),
    )
    .unwrap();
    let json = dir.path().join("summary.json");
    let printed = launch_to_end(
        &session,
        &["--speed", "4", "--summary-json", json.to_str().unwrap()],
        Duration::from_secs(120),
    );
    eprintln!("{printed}");
    let summary: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(summary["completed"], true, "{summary}");
    assert!(
        summary["distance_m"].as_f64().unwrap() > 0.05,
        "the chair did not move: {summary}"
    );
    assert!(
        summary["min_clearance_m"].as_f64().unwrap()
            >= summary["clearance_limit_m"].as_f64().unwrap(),
        "{summary}"
    );
    let mae = summary["tilt_mae"]
        .as_f64()
        .expect("a tilt MAE against the demonstration");
    eprintln!("tilt MAE of the new model against its demonstration: {mae:.3}");
    assert!(mae.is_finite() && mae < 2.0, "{summary}");
}
