//! `dressflow report` and `dressflow plot` through the real binary: every figure is a valid SVG
//! and PNG of sensible size, and the numbers beside them are those of `model show`, `infer`
//! and the recording.
mod common;

use common::*;
use msg::Body;
use record::RecordingReader;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

/// `<workspace>/../shared/data/hsi2020/<name>` (read in place, never copied).
fn hsi2020(name: &str) -> PathBuf {
    workspace_root().join("../shared/data/hsi2020").join(name)
}

/// The error text of a command that must fail cleanly (an error, not a panic).
fn fails(cmd: &mut Command) -> String {
    let out = cmd.output().expect("run dressflow");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!out.status.success(), "{cmd:?} succeeded");
    assert!(
        stderr.contains("error: ") && !stderr.contains("panicked"),
        "not a clean error: {stderr}"
    );
    stderr
}

fn json_file(path: &Path) -> Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap()
}

/// `dir/name.svg` parses as XML with an `<svg>` root; `dir/name.png` is a PNG of at least
/// 300 x 300 px that decodes. Both are more than 2 KB. Returns the PNG's size.
fn check_figure(dir: &Path, name: &str) -> (u32, u32) {
    let svg_path = dir.join(format!("{name}.svg"));
    let svg = std::fs::read_to_string(&svg_path)
        .unwrap_or_else(|e| panic!("{}: {e}", svg_path.display()));
    assert!(
        svg.len() > 2048,
        "{} is only {} bytes",
        svg_path.display(),
        svg.len()
    );
    let doc = roxmltree::Document::parse(&svg)
        .unwrap_or_else(|e| panic!("{} is not XML: {e}", svg_path.display()));
    assert_eq!(
        doc.root_element().tag_name().name(),
        "svg",
        "{}",
        svg_path.display()
    );

    let png_path = dir.join(format!("{name}.png"));
    let bytes = std::fs::read(&png_path).unwrap_or_else(|e| panic!("{}: {e}", png_path.display()));
    assert!(
        bytes.len() > 2048,
        "{} is only {} bytes",
        png_path.display(),
        bytes.len()
    );
    assert_eq!(
        &bytes[..8],
        b"\x89PNG\r\n\x1a\n",
        "{} signature",
        png_path.display()
    );
    assert_eq!(
        &bytes[12..16],
        b"IHDR",
        "{}: IHDR first",
        png_path.display()
    );
    let be = |at: usize| u32::from_be_bytes(bytes[at..at + 4].try_into().unwrap());
    let (w, h) = (be(16), be(20));
    assert!(w >= 300 && h >= 300, "{} is {w} x {h}", png_path.display());
    let mut reader = png::Decoder::new(std::io::Cursor::new(&bytes))
        .read_info()
        .unwrap_or_else(|e| panic!("{}: {e}", png_path.display()));
    let mut pixels = vec![0; reader.output_buffer_size().unwrap()];
    let frame = reader.next_frame(&mut pixels).unwrap();
    assert_eq!((frame.width, frame.height), (w, h));
    (w, h)
}

/// Every figure listed in the JSON is drawn, listed in index.html, and of the size it says.
fn check_figures(dir: &Path, numbers: &Value, expected: &[&str]) {
    let index = std::fs::read_to_string(dir.join("index.html")).unwrap();
    let listed: Vec<&str> = numbers["figures"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["name"].as_str().unwrap())
        .collect();
    assert_eq!(listed, expected);
    for f in numbers["figures"].as_array().unwrap() {
        let name = f["name"].as_str().unwrap();
        let (w, h) = check_figure(dir, name);
        assert_eq!(
            (f["width"].as_u64(), f["height"].as_u64()),
            (Some(w.into()), Some(h.into()))
        );
        assert!(
            index.contains(&format!("<img src=\"{name}.svg\"")),
            "index.html lacks {name}"
        );
        println!("{name}: {w} x {h}");
    }
}

fn close(a: f64, b: f64, what: &str) {
    assert!((a - b).abs() <= 1e-9, "{what}: report {a}, expected {b}");
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// The `movement` column of a WHILL CSV.
fn recorded_tilt(path: &Path) -> Vec<f64> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .skip(1)
        .filter(|l| !l.trim().is_empty())
        .map(|l| l.split(',').nth(1).unwrap().trim().parse().unwrap())
        .collect()
}

/// The MAE of `dressflow infer MODEL --joints J --method M` against the recorded tilt.
fn infer_mae(model: &Path, joints: &Path, whill: &Path, method: &str) -> f64 {
    let o = run(Command::new(dressflow())
        .arg("infer")
        .arg(model)
        .arg("--joints")
        .arg(joints)
        .args(["--method", method]));
    let means: Vec<f64> = String::from_utf8(o.stdout)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(1).unwrap().parse().unwrap())
        .collect();
    let recorded = recorded_tilt(whill);
    assert_eq!(means.len(), recorded.len());
    means
        .iter()
        .zip(&recorded)
        .map(|(p, r)| (p - r).abs())
        .sum::<f64>()
        / recorded.len() as f64
}

#[test]
fn report_draws_the_papers_figures_with_the_numbers_of_model_show_and_infer() {
    let dir = TempDir::new("report");
    let model = dir.path().join("M.mrd");
    run(Command::new(dressflow())
        .arg("train")
        .arg("--joints")
        .arg(hsi2020("joint_angles_3.csv"))
        .arg("--whill")
        .arg(hsi2020("whill_movement_3.csv"))
        .arg("-o")
        .arg(&model));
    let demos = [
        (
            hsi2020("joint_angles_1.csv"),
            hsi2020("whill_movement_1.csv"),
        ),
        (
            hsi2020("joint_angles_3.csv"),
            hsi2020("whill_movement_3.csv"),
        ),
    ];
    let out = dir.path().join("report");
    let mut cmd = Command::new(dressflow());
    cmd.arg("report").arg(&model).arg("-o").arg(&out);
    for (j, w) in &demos {
        cmd.arg("--joints").arg(j).arg("--whill").arg(w);
    }
    let stdout = String::from_utf8(run(&mut cmd).stdout).unwrap();
    assert!(stdout.contains("wrote 5 figures"), "{stdout}");
    let report = json_file(&out.join("report.json"));
    check_figures(&out, &report, &["fig4", "fig5", "fig6", "fig7a", "fig7b"]);

    // The numbers are `model show`'s ...
    let show: Value = serde_json::from_slice(
        &run(Command::new(dressflow())
            .args(["model", "show", "--json"])
            .arg(&model))
        .stdout,
    )
    .unwrap();
    close(
        report["bound"].as_f64().unwrap(),
        show["bound"].as_f64().unwrap(),
        "bound",
    );
    for view in 0..2 {
        let (got, want) = (floats(&report["ard"][view]), floats(&show["ard"][view]));
        assert_eq!(got.len(), want.len());
        for (d, (g, w)) in got.iter().zip(&want).enumerate() {
            close(*g, *w, &format!("ARD weight of view {view}, dim {d}"));
        }
    }
    assert_eq!(report["shared_dims"], show["shared_dims"]);
    assert_eq!(report["private_dims"], show["private_dims"]);
    // ... and `infer`'s, per demonstration and method.
    for (k, (joints, whill)) in demos.iter().enumerate() {
        let mae = &report["demonstrations"][k]["mae"];
        for method in ["paper", "nn"] {
            close(
                mae[method].as_f64().unwrap(),
                infer_mae(&model, joints, whill, method),
                &format!("MAE of {method} on {}", joints.display()),
            );
        }
        let latent = mae["latent"].as_f64().unwrap();
        assert!(latent.is_finite() && latent > 0.0, "latent MAE {latent}");
        println!("{}: {mae}", joints.display());
    }
    let index = std::fs::read_to_string(out.join("index.html")).unwrap();
    assert!(
        index.contains("MAE paper") && index.contains("shared dims"),
        "{index}"
    );

    // An output directory that cannot be made is named.
    let file = dir.path().join("a-file");
    std::fs::write(&file, "").unwrap();
    let e = fails(
        Command::new(dressflow())
            .arg("report")
            .arg(&model)
            .arg("-o")
            .arg(file.join("sub")),
    );
    assert!(
        e.contains("cannot create the output directory") && e.contains("a-file/sub"),
        "{e}"
    );
}

#[test]
fn report_of_a_missing_model_names_it() {
    let dir = TempDir::new("report-missing");
    let missing = dir.path().join("no-such-model.mrd");
    let e = fails(
        Command::new(dressflow())
            .arg("report")
            .arg(&missing)
            .arg("--joints")
            .arg(hsi2020("joint_angles_1.csv"))
            .arg("--whill")
            .arg(hsi2020("whill_movement_1.csv"))
            .arg("-o")
            .arg(dir.path().join("out")),
    );
    assert!(
        e.contains("no-such-model.mrd") && e.contains("dressflow train"),
        "{e}"
    );
    assert!(
        !dir.path().join("out").exists(),
        "nothing is written for a missing model"
    );
}

#[test]
fn plot_draws_a_session_recording_with_its_numbers() {
    for b in ["dressflow-latent-sampler", "dressflow-mrd-inferencer"] {
        operator_binary(b);
    }
    let dir = TempDir::new("plot");
    let graph = default_graph_copy(dir.path(), &[]);
    launch_to_end(&graph, &["--speed", "10"], Duration::from_secs(240));
    let rec = std::fs::read_dir(dir.path().join("rec"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|x| x == "mcap"))
        .expect("the recorder wrote a file");
    let out = dir.path().join("plot");
    run(Command::new(dressflow())
        .arg("plot")
        .arg(&rec)
        .arg("-o")
        .arg(&out));
    let plot = json_file(&out.join("plot.json"));
    check_figures(&out, &plot, &["distance", "command", "reasons", "tracking"]);

    // The numbers agree with the recording read directly.
    let (mut min_distance, mut max_command) = (f64::INFINITY, f64::NEG_INFINITY);
    for m in RecordingReader::open(&rec).unwrap().messages().unwrap() {
        match m.sample().unwrap().body {
            Body::WheelchairState(s) if m.channel.key.ends_with("whill-bridge/state") => {
                if let Some(d) = s.distance_to_robot_m {
                    min_distance = min_distance.min(d);
                }
            }
            Body::WheelchairCommand(c)
                if m.channel.key.ends_with("safety-gate/wheelchair_command") =>
            {
                max_command = max_command.max(f64::from(c.forward));
            }
            _ => {}
        }
    }
    close(
        plot["min_distance_m"].as_f64().unwrap(),
        min_distance,
        "min distance",
    );
    close(
        plot["max_command"].as_f64().unwrap(),
        max_command,
        "max command",
    );
    close(
        plot["clearance_m"].as_f64().unwrap(),
        safety_gate::SafetyGateParams::default().clearance_m,
        "clearance (the default graph sets none)",
    );
    assert!(max_command > 0.0, "the chair was commanded forward");
    assert!(
        plot["tracking"]["samples"].as_u64().unwrap() > 100,
        "{plot}"
    );
    println!("plot.json: {plot}");
}

#[test]
fn plot_of_a_recording_without_a_whill_channel_names_it() {
    let dir = TempDir::new("plot-no-whill");
    let rec = dir.path().join("arms-only.mcap");
    let meta = record::GraphMeta {
        name: "dressing".into(),
        yaml: graph::DEFAULT_GRAPH.into(),
    };
    let mut w =
        dressing::dataset::DemonstrationWriter::create(&rec, &meta, 1.0, "arms only").unwrap();
    for i in 0..50u64 {
        w.write(i * 10_000_000, &[0.01 * i as f64; 14], 0.0, false)
            .unwrap();
    }
    w.finish().unwrap();
    let e = fails(
        Command::new(dressflow())
            .arg("plot")
            .arg(&rec)
            .arg("-o")
            .arg(dir.path().join("out")),
    );
    assert!(
        e.contains("arms-only.mcap")
            && e.contains("WHILL state")
            && e.contains("whill-bridge")
            && e.contains("baxter-bridge/joint_state"),
        "{e}"
    );
}
