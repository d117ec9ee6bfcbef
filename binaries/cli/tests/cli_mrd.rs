//! `dressflow train / infer / model show` driven through the real binary.
mod common;

use common::run;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_dressflow"))
}

/// `<workspace>/../shared/data/<rel>` (read in place, never copied).
fn shared(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data")
        .join(rel)
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("dressflow-cli-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A training config `name` in `dir` with the YAML `text`.
fn config_file(dir: &Path, name: &str, text: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

/// What `dressflow model show` prints for the model file `path`.
fn model_show(path: &Path) -> String {
    let o = run(bin().args(["model", "show"]).arg(path));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// The error text of a command that must fail.
fn fails(cmd: &mut Command) -> String {
    let out = cmd.output().expect("run dressflow");
    assert!(!out.status.success(), "{cmd:?} succeeded");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// A short recipe (small M, few evaluations) so the debug binary trains in seconds.
const QUICK: &str = "inducing: 20
phases:
  - name: snr_fixed
    max_evaluations: 3
    fixed: [{view: 0, params: [variance, noise]}, {view: 1, params: [variance, noise]}]
  - name: free
    max_evaluations: 10
";

/// `dressflow train` on demonstration 3's CSV pair with the recipe in `config`, into `out`.
fn train_demo3(out: &Path, config: &Path) -> Command {
    let mut cmd = bin();
    cmd.args(["train", "--joints"])
        .arg(shared("hsi2020/joint_angles_3.csv"))
        .arg("--whill")
        .arg(shared("hsi2020/whill_movement_3.csv"))
        .arg("-o")
        .arg(out)
        .arg("--config")
        .arg(config);
    cmd
}

/// One model trained on demonstration 3, shared by the tests.
fn model() -> &'static Path {
    static MODEL: OnceLock<PathBuf> = OnceLock::new();
    MODEL.get_or_init(|| {
        let dir = scratch("model");
        let config = config_file(&dir, "quick.yaml", QUICK);
        let out = dir.join("demo3.mrd");
        let o = run(train_demo3(&out, &config).args(["--seed", "3"]));
        let stdout = String::from_utf8_lossy(&o.stdout);
        assert!(
            stdout.contains("wrote") && stdout.contains("bound"),
            "{stdout}"
        );
        // stderr is a pipe here: the phases are logged, and no progress bar is drawn.
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(
            stderr.contains("phase done phase=free") && !stderr.contains("phase 2/2"),
            "stderr: {stderr}"
        );
        out
    })
}

#[test]
fn infer_prints_one_csv_row_per_input_row() {
    for method in ["nn", "paper"] {
        let o = run(bin()
            .arg("infer")
            .arg(model())
            .arg("--joints")
            .arg(shared("hsi2020/joint_angles_1.csv"))
            .args(["--method", method]));
        let text = String::from_utf8(o.stdout).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "row,whill_mean,whill_variance");
        assert_eq!(lines.len(), 201, "{method}");
        for (i, line) in lines[1..].iter().enumerate() {
            let f: Vec<&str> = line.split(',').collect();
            assert_eq!(f.len(), 3);
            assert_eq!(f[0].parse::<usize>().unwrap(), i);
            assert!(f[1].parse::<f64>().unwrap().is_finite());
            assert!(
                f[2].parse::<f64>().unwrap() > 0.0,
                "{method} row {i}: variance {}",
                f[2]
            );
        }
    }
}

#[test]
fn model_show_json_has_the_documented_keys() {
    let o = run(bin().args(["model", "show"]).arg(model()).arg("--json"));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(v["bound"].as_f64().unwrap().is_finite());
    let ard = v["ard"].as_array().unwrap();
    assert_eq!(ard.len(), 2);
    for view in ard {
        let w: Vec<f64> = serde_json::from_value(view.clone()).unwrap();
        assert_eq!(w.len(), 8);
        assert!(
            (w.iter().cloned().fold(0.0, f64::max) - 1.0).abs() < 1e-12,
            "max-normalised"
        );
    }
    assert!(v["shared_dims"].is_array());
    assert_eq!(v["private_dims"].as_array().unwrap().len(), 2);
    let text = model_show(model());
    assert!(
        text.contains("bound")
            && text.contains("shared dims")
            && text.contains("fixed views  refreshed"),
        "{text}"
    );
}

#[test]
fn train_with_frozen_views_records_it_in_the_model() {
    let dir = scratch("frozen");
    let config = config_file(
        &dir,
        "frozen.yaml",
        "inducing: 20\nfixed_views: frozen\nphases:\n  - name: view0_only\n    max_evaluations: 4\n    fixed: [{view: 1, params: [variance, lengthscale, noise]}]\n",
    );
    let out = dir.join("m.mrd");
    run(&mut train_demo3(&out, &config));
    let text = model_show(&out);
    assert!(
        text.contains("fixed views  frozen as GPy holds them"),
        "{text}"
    );
}

#[test]
fn the_model_file_starts_with_a_readable_header() {
    let bytes = std::fs::read(model()).unwrap();
    let head = String::from_utf8_lossy(&bytes[..400]);
    assert!(head.starts_with("DRESSFLOW-MRD format=2"), "{head}");
    assert!(
        head.contains("\"bound\"") && head.contains("\"ard\""),
        "{head}"
    );
}

#[test]
fn damaged_model_files_are_refused() {
    let dir = scratch("damaged");
    let good = std::fs::read(model()).unwrap();
    let cases: [(&str, Vec<u8>, &str); 3] = [
        (
            "truncated.mrd",
            good[..good.len() / 2].to_vec(),
            "truncated",
        ),
        (
            "newer.mrd",
            String::from_utf8_lossy(&good)
                .replacen("format=2", "format=3", 1)
                .into_bytes(),
            "upgrade",
        ),
        ("junk.mrd", b"hello".to_vec(), "not a dressflow MRD model"),
    ];
    for (name, bytes, expect) in cases {
        let path = dir.join(name);
        std::fs::write(&path, bytes).unwrap();
        let err = fails(bin().args(["model", "show"]).arg(&path));
        assert!(err.contains(name) && err.contains(expect), "{name}: {err}");
    }
    let mut flipped = good.clone();
    let k = flipped.len() - 10;
    flipped[k] ^= 1;
    let path = dir.join("corrupt.mrd");
    std::fs::write(&path, flipped).unwrap();
    let err = fails(
        bin()
            .arg("infer")
            .arg(&path)
            .arg("--joints")
            .arg(shared("hsi2020/joint_angles_1.csv")),
    );
    assert!(err.contains("corrupt"), "{err}");
}

#[test]
fn bad_training_inputs_are_refused_clearly() {
    let dir = scratch("bad");
    let header = "timestamp,left_e0,left_e1,left_s0,left_s1,left_w0,left_w1,left_w2,right_e0,right_e1,right_s0,right_s1,right_w0,right_w1,right_w2";
    let row = |i: usize| {
        (0..15)
            .map(|c| format!("{}", (i + c) as f64 * 0.1))
            .collect::<Vec<_>>()
            .join(",")
    };
    let joints = |rows: usize, nan_at: Option<usize>| {
        let mut lines = vec![header.to_string()];
        lines.extend((0..rows).map(|i| {
            let line = row(i);
            if Some(i) == nan_at {
                let (ts, rest) = line.split_once(',').unwrap();
                let (_, tail) = rest.split_once(',').unwrap();
                format!("{ts},nan,{tail}")
            } else {
                line
            }
        }));
        lines.join("\n")
    };
    let whill = |rows: usize| {
        let mut lines = vec!["timestamp,movement".to_string()];
        lines.extend((0..rows).map(|i| format!("{i},0.5")));
        lines.join("\n")
    };
    let train = |j: &str, w: &str, extra: &[&str]| {
        let (jp, wp) = (dir.join("j.csv"), dir.join("w.csv"));
        std::fs::write(&jp, j).unwrap();
        std::fs::write(&wp, w).unwrap();
        fails(
            bin()
                .arg("train")
                .arg("--joints")
                .arg(&jp)
                .arg("--whill")
                .arg(&wp)
                .arg("-o")
                .arg(dir.join("m.mrd"))
                .args(extra),
        )
    };
    let err = train(&joints(150, Some(4)), &whill(150), &[]);
    assert!(err.contains("j.csv line 6") && err.contains("NaN"), "{err}");
    let err = train(&joints(150, None), &whill(149), &[]);
    assert!(
        err.contains("150 data rows") && err.contains("w.csv has 149"),
        "{err}"
    );
    let err = train(&joints(50, None), &whill(50), &[]);
    assert!(err.contains("fewer than the 100 inducing points"), "{err}");
    let config = config_file(&dir, "typo.yaml", "inducing: 20\nsnrr: [1, 2]\n");
    let err = train(
        &joints(50, None),
        &whill(50),
        &["--config", config.to_str().unwrap()],
    );
    assert!(
        err.contains("typo.yaml") && err.contains("unknown field `snrr`"),
        "{err}"
    );
}

#[test]
fn trains_from_a_recording_through_the_offline_preprocessor() {
    let dir = scratch("fromrec");
    let rec = dir.join("demo.mcap");
    let _ = std::fs::remove_file(&rec);
    run(bin()
        .args(["synth-demo", "--duration", "20", "-o"])
        .arg(&rec));
    let config = config_file(
        &dir,
        "quick.yaml",
        "inducing: 20\npreprocess:\n  samples: 60\nphases:\n  - name: free\n    max_evaluations: 30\n",
    );
    let out = dir.join("m.mrd");
    let _ = std::fs::remove_file(&out);
    run(bin()
        .arg("train")
        .arg(&rec)
        .arg("-o")
        .arg(&out)
        .arg("--config")
        .arg(&config));
    let o = run(bin().args(["model", "show", "--json"]).arg(&out));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["ard"][0].as_array().unwrap().len(), 8);
    let text = String::from_utf8_lossy(&std::fs::read(&out).unwrap()).into_owned();
    assert!(
        text.contains("\"rows\": 60"),
        "resampled to the configured rows"
    );
    assert!(
        text.contains("\"left_s0\""),
        "the header names the joint columns"
    );
    // Both kinds of training input at once is a mistake.
    let err = fails(
        bin()
            .arg("train")
            .arg(&rec)
            .args(["--joints", "a.csv", "--whill", "b.csv", "-o"])
            .arg(dir.join("x.mrd")),
    );
    assert!(err.contains("not both"), "{err}");
}

#[test]
fn train_can_start_from_gpys_exported_initialisation() {
    let dir = scratch("initfrom");
    let config = config_file(
        &dir,
        "quick.yaml",
        "phases:\n  - name: free\n    max_evaluations: 2\n",
    );
    let out = dir.join("m.mrd");
    run(train_demo3(&out, &config)
        .arg("--init-from")
        .arg(shared("gpy-golden/hsi2020-demo3.json")));
    assert!(model_show(&out).contains("gpy json"));
}

/// A `DRESSFLOW_SIMD` naming no tier, or a tier this CPU lacks, is refused by name before
/// any work; on every tier the CPU has, the same training gives the same model, whose
/// `paper` predictions agree to the last printed digit, wherever faer runs the same kernels.
/// Below AVX-512 the process hides AVX-512 from faer too (where CPUID can fault), as on a
/// CPU without it; faer's wider kernels round a few values differently (`mrd`'s
/// `hide_avx512` tests: 1e-14), which training carries onto another path, so across that
/// line the predictions agree to 1 % of their range.
#[test]
fn simd_tiers_are_chosen_by_name_and_agree() {
    let dir = scratch("tiers");
    let config = config_file(&dir, "quick.yaml", QUICK);
    let err = fails(train_demo3(&dir.join("x.mrd"), &config).env(mrd::simd::ENV, "sse9"));
    assert!(
        err.contains("\"sse9\" is not a SIMD tier: use one of scalar"),
        "{err}"
    );
    if let Some(absent) = mrd::simd::TIERS.into_iter().find(|t| !t.is_available()) {
        let err = fails(bin().args(["validate"]).env(mrd::simd::ENV, absent.name()));
        assert!(err.contains(&format!("this CPU has no {absent}")), "{err}");
    }
    let predictions: Vec<(mrd::simd::Tier, String)> = mrd::simd::available()
        .into_iter()
        .map(|tier| {
            let out = dir.join(format!("{tier}.mrd"));
            run(train_demo3(&out, &config).env(mrd::simd::ENV, tier.name()));
            let o = run(bin()
                .arg("infer")
                .arg(&out)
                .arg("--joints")
                .arg(shared("hsi2020/joint_angles_1.csv"))
                .args(["--method", "paper"])
                .env(mrd::simd::ENV, tier.name()));
            (tier, String::from_utf8(o.stdout).unwrap())
        })
        .collect();
    let (scalar, want) = &predictions[0];
    let faer_narrowed = hides_avx512();
    for (tier, got) in &predictions[1..] {
        if *tier == mrd::simd::Tier::Avx512 && faer_narrowed {
            let (diff, range) = prediction_gap(got, want);
            println!("{tier} against {scalar}: largest difference {diff:e}, range {range}");
            assert!(
                diff <= 0.01 * range,
                "{tier} against {scalar}: {diff} of {range}"
            );
        } else {
            assert_eq!(got, want, "{tier} against {scalar}");
        }
    }
}

/// Whether a process asking for a tier below AVX-512 hides it from faer: this CPU has
/// AVX-512 and can make CPUID fault.
fn hides_avx512() -> bool {
    let flags = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let has = |f: &str| flags.split_whitespace().any(|w| w == f);
    has("avx512f") && has("cpuid_fault")
}

/// The largest difference between two `infer` CSVs' predicted means, and the range of the
/// second's.
fn prediction_gap(got: &str, want: &str) -> (f64, f64) {
    let means = |csv: &str| -> Vec<f64> {
        csv.lines()
            .skip(1)
            .map(|l| l.split(',').nth(1).unwrap().parse().unwrap())
            .collect()
    };
    let (a, b) = (means(got), means(want));
    assert_eq!(a.len(), b.len(), "rows");
    let diff = a
        .iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    let (lo, hi) = b
        .iter()
        .fold((f64::MAX, f64::MIN), |(l, h), v| (l.min(*v), h.max(*v)));
    (diff, hi - lo)
}
