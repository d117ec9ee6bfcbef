//! The dressing session end to end: the default graph with the shipped model, run by
//! `dressflow launch` as a user runs it; and the real HSI2020 demonstrations through the graph.
mod common;

use common::*;
use dressing::catalog::CATALOG;
use msg::{Body, SafetyReason};
use record::RecordingReader;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

/// The gate's control period in the default graph (20 Hz).
const CONTROL_PERIOD: Duration = Duration::from_millis(50);
/// The safety gate's default `stale_ms`.
const STALE_LIMIT: Duration = Duration::from_millis(200);

#[test]
fn the_session_at_speed_10_completes_and_never_comes_closer_than_the_clearance() {
    let dir = TempDir::new("session");
    // Starting closer than the default 1 m, the chair would roll past the clearance: the
    // gate must stop it there.
    let graph = default_graph_copy(
        dir.path(),
        &[("start_distance_m: 1.0", "start_distance_m: 0.7")],
    );
    let json = dir.path().join("summary.json");
    let stdout = launch_to_end(
        &graph,
        &["--speed", "10", "--summary-json", json.to_str().unwrap()],
        Duration::from_secs(90),
    );
    assert!(stdout.contains("session    completed"), "{stdout}");
    let s: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(s["completed"], true, "{s}");
    // 4 s homing + 40 s trajectory + the chair coming to rest.
    let duration = s["duration_s"].as_f64().unwrap();
    assert!((44.0..48.0).contains(&duration), "duration {duration}: {s}");
    let (min, limit) = (
        s["min_clearance_m"].as_f64().unwrap(),
        s["clearance_limit_m"].as_f64().unwrap(),
    );
    assert_eq!(limit, 0.35);
    assert!(min >= limit, "came within {min} m of the robot base: {s}");
    assert_eq!(
        s["interventions"]["clearance"].as_u64(),
        Some(1),
        "the clearance rule must stop the chair once and hold it (0: this run does not test \
         it; more: the chair crept up on the limit): {s}"
    );
    let distance = s["distance_m"].as_f64().unwrap();
    assert!(distance > 0.2, "the chair barely moved ({distance} m): {s}");
    let max_forward = s["max_forward"].as_i64().unwrap();
    assert!((1..=15).contains(&max_forward), "{s}");
    let mae = s["tilt_mae"].as_f64().unwrap();
    assert!(
        mae.is_finite() && mae < 2.0,
        "predicted tilt far from the demonstration's: {s}"
    );
    let recording = PathBuf::from(s["recording"].as_str().unwrap());
    let reader = RecordingReader::open(&recording).unwrap();
    assert!(reader.info().complete, "{}", recording.display());
    assert!(reader.info().channels.iter().any(|c| c
        .channel
        .key
        .ends_with("safety-gate/wheelchair_command")
        && c.messages > 0));
}

#[test]
fn killing_the_inferencer_stops_the_chair_within_the_staleness_limit() {
    let dir = TempDir::new("kill");
    // A 10 s trajectory: the chair moves from about 4 + 5.5 s on (speed 1: wall time is
    // graph time, so the bound is the one a user sees).
    let graph = default_graph_copy(dir.path(), &[("duration_s: 40", "duration_s: 10")]);
    let g = graph::LoadedGraph::load(&graph, CATALOG).unwrap();
    let mut session = launch(&graph, &[]);
    let peer = peer(&g);
    let (seen, _sub) = gate_decisions(&peer, &g);
    eventually(Duration::from_secs(60), "the chair moving", || {
        seen.lock().unwrap().iter().any(|s| s.1 > 0).then_some(())
    });
    let pid = statuses(&peer, &g)
        .into_iter()
        .find(|s| s.node == "mrd-inferencer")
        .expect("the inferencer's status")
        .pid;
    let killed = Instant::now();
    // SAFETY: kill(2) on a process this test's launcher started.
    assert_eq!(unsafe { libc::kill(pid as i32, libc::SIGKILL) }, 0);
    let (stopped_at, reasons) = first_stop_after(&seen, killed);
    // Over QUIC a killed process's link ends only with its lease, so what stops the chair is
    // the stale-prediction rule. The last prediction is stamped before the kill, so it is
    // stale within `stale_ms`; the gate's next decision follows within a control period, and
    // one more covers the gate's process being scheduled late on a loaded machine (seen:
    // 258 ms while the whole suite ran).
    let reaction = stopped_at - killed;
    assert!(
        reaction <= STALE_LIMIT + 2 * CONTROL_PERIOD,
        "the gate stopped the chair {reaction:?} after the inferencer died"
    );
    assert!(
        reasons.contains(&SafetyReason::UpstreamLost)
            || reasons.contains(&SafetyReason::StalePrediction),
        "{reasons:?}"
    );
    // And it stays stopped.
    std::thread::sleep(Duration::from_millis(500));
    let moved_after = seen
        .lock()
        .unwrap()
        .iter()
        .filter(|s| s.0 > stopped_at && s.1 > 0)
        .count();
    assert_eq!(
        moved_after, 0,
        "the chair moved again without an inferencer"
    );
    session.terminate();
}

/// `../shared/data/hsi2020/<name>`, which the tests use in place (never copied in).
fn hsi2020(name: &str) -> PathBuf {
    let p = workspace_root().join("../shared/data/hsi2020").join(name);
    assert!(
        p.is_file(),
        "{} is missing: the real demonstrations are expected in ../shared beside the repository",
        p.display()
    );
    p
}

fn run(args: &[&std::ffi::OsStr]) {
    let o = Command::new(dressflow()).args(args).output().unwrap();
    assert!(
        o.status.success(),
        "dressflow {args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// The graph of the HSI2020 evaluation: demonstration 1's joints through the preprocessor
/// (no extra filtering: the files are already filtered) into three inferencers and the gate.
fn evaluation_graph(model: &Path) -> String {
    let inferencer = |id: &str, method: &str, warm: bool| {
        format!(
            "  - id: {id}\n    operator: mrd-inferencer\n    inputs: {{joints: preprocessor/joint_state}}\n    outputs: [prediction]\n    params: {{model: {}, method: {method}, warm_start: {warm}}}\n",
            model.display()
        )
    };
    format!(
        "clock: sim
nodes:
  - id: baxter-bridge
    operator: baxter-bridge
    outputs: [joint_state]
  - id: whill-bridge
    operator: whill-bridge
    inputs: {{command: safety-gate/wheelchair_command}}
    outputs: [state]
  - id: preprocessor
    operator: preprocessor
    inputs: {{joints: baxter-bridge/joint_state}}
    outputs: [joint_state]
    params: {{median_window: 1}}
{}{}{}  - id: safety-gate
    operator: safety-gate
    inputs: {{joints: preprocessor/joint_state, prediction: paper-warm/prediction, wheelchair_state: whill-bridge/state}}
    outputs: [wheelchair_command, status, arm_command]
    params: {{stale_ms: 500, require_trajectory: false}}
",
        inferencer("paper-cold", "paper", false),
        inferencer("paper-warm", "paper", true),
        inferencer("nn", "nn", false),
    )
}

/// Mean absolute error of `node`'s predictions against `truth`, pairing each prediction with
/// the row its joint state came from (rows are in stamp order).
fn mae(out: &Path, node: &str, truth: &[f64]) -> f64 {
    let reader = RecordingReader::open(out).unwrap();
    let key = format!("/{node}/prediction");
    let mut stamps = Vec::new();
    let mut preds = Vec::new();
    for m in reader.messages_by_time().unwrap() {
        if let Body::WheelchairPrediction(p) = m.sample().unwrap().body {
            if m.channel.key.ends_with(&key) {
                stamps.push(p.input_stamp_ns);
                preds.push(p.tilt_mean);
            }
        }
    }
    assert_eq!(preds.len(), truth.len(), "{node} predicted every row once");
    assert!(
        stamps.windows(2).all(|w| w[0] < w[1]),
        "{node}: rows in order"
    );
    preds
        .iter()
        .zip(truth)
        .map(|(p, t)| (p - t).abs())
        .sum::<f64>()
        / truth.len() as f64
}

#[test]
fn real_demonstration_1_through_the_graph_with_a_model_of_demonstration_3() {
    let dir = TempDir::new("hsi2020");
    let model = dir.path().join("demo3.mrd");
    let rec = dir.path().join("demo1.mcap");
    let os = |p: &Path| p.as_os_str().to_owned();
    run(&[
        "train".as_ref(),
        "--joints".as_ref(),
        &os(&hsi2020("joint_angles_3.csv")),
        "--whill".as_ref(),
        &os(&hsi2020("whill_movement_3.csv")),
        "-o".as_ref(),
        &os(&model),
    ]);
    run(&[
        "import".as_ref(),
        "--joints".as_ref(),
        &os(&hsi2020("joint_angles_1.csv")),
        "--whill".as_ref(),
        &os(&hsi2020("whill_movement_1.csv")),
        "-o".as_ref(),
        &os(&rec),
    ]);
    let (graph, _) = write_graph(
        dir.path(),
        "hsi2020",
        &evaluation_graph(&model),
        free_port(),
    );
    let out = dir.path().join("out.mcap");
    run(&[
        "replay".as_ref(),
        &os(&rec),
        "--graph".as_ref(),
        &os(&graph),
        "--max".as_ref(),
        "--out".as_ref(),
        &os(&out),
    ]);
    let truth: Vec<f64> = std::fs::read_to_string(hsi2020("whill_movement_1.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .filter(|l| !l.trim().is_empty())
        .map(|l| l.split(',').nth(1).unwrap().trim().parse().unwrap())
        .collect();
    let (cold, warm, nn) = (
        mae(&out, "paper-cold", &truth),
        mae(&out, "paper-warm", &truth),
        mae(&out, "nn", &truth),
    );
    // The same model offline (`dressflow infer`, cold starts as GPy's evaluation): the graph
    // must compute exactly what the library does.
    let o = Command::new(dressflow())
        .args([
            "infer".as_ref(),
            os(&model).as_os_str(),
            "--joints".as_ref(),
        ])
        .arg(hsi2020("joint_angles_1.csv"))
        .args(["--method", "paper"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let offline: Vec<f64> = String::from_utf8(o.stdout)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(1).unwrap().parse().unwrap())
        .collect();
    let offline_mae = offline
        .iter()
        .zip(&truth)
        .map(|(p, t)| (p - t).abs())
        .sum::<f64>()
        / truth.len() as f64;
    eprintln!("tilt MAE on demonstration 1 with a model of demonstration 3: paper {cold:.3} (cold starts; offline {offline_mae:.3}), paper {warm:.3} (warm starts, the inferencer's default), nn {nn:.3}; GPy's model: paper 1.095, nn 1.376");
    assert!(
        (cold - offline_mae).abs() < 1e-9,
        "graph {cold} vs offline {offline_mae}"
    );
    assert!((nn - 1.376).abs() < 0.01, "nn MAE {nn}");
    // Training is our own optimisation run (GPy's optimum only to its noise floor), so the
    // paper predictor's error is not GPy's to the digit; it must be no worse.
    assert!(cold < 1.095 + 0.05, "paper (cold) MAE {cold}");
    assert!(warm < 1.095 + 0.05, "paper (warm) MAE {warm}");
}
