//! Bad inputs are refused with errors that name the file and the line; model files are
//! versioned, and damaged ones are refused.
mod common;

use std::path::{Path, PathBuf};

use mrd::data::{load_demonstration, DataError};
use mrd::file::{self, Header, ModelFileError};
use mrd::kern::Rbf;
use mrd::matrix::Matrix;
use mrd::model::FixedViews;
use mrd::params::{MrdParams, ViewParams};
use mrd::recipe::TrainConfig;

/// A fresh directory for one test.
fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("mrd-test-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

const JOINT_HEADER: &str = "timestamp,left_e0,left_e1,left_s0,left_s1,left_w0,left_w1,left_w2,\
right_e0,right_e1,right_s0,right_s1,right_w0,right_w1,right_w2";

/// A joint file of `rows` rows and a WHILL file of `whill_rows` rows; `edit` may change line i.
fn write_pair(
    dir: &Path,
    rows: usize,
    whill_rows: usize,
    edit: impl Fn(usize, String) -> String,
) -> (PathBuf, PathBuf) {
    let mut j = vec![JOINT_HEADER.to_string()];
    for i in 0..rows {
        let vals: Vec<String> = (0..15)
            .map(|c| format!("{:.4}", (i * 15 + c) as f64 * 0.01))
            .collect();
        j.push(edit(i + 2, vals.join(",")));
    }
    let mut w = vec!["timestamp,movement".to_string()];
    w.extend((0..whill_rows).map(|i| format!("{},{}", i as f64 / 10.0, i as f64 * 0.5)));
    let (jp, wp) = (
        dir.join("joint_angles_9.csv"),
        dir.join("whill_movement_9.csv"),
    );
    std::fs::write(&jp, j.join("\n") + "\n").unwrap();
    std::fs::write(&wp, w.join("\n") + "\n").unwrap();
    (jp, wp)
}

#[test]
fn the_real_demonstration_loads() {
    let d = load_demonstration(
        &common::shared("hsi2020/joint_angles_3.csv"),
        &common::shared("hsi2020/whill_movement_3.csv"),
        100,
    )
    .unwrap();
    assert_eq!(
        (d.joints.rows(), d.joints.cols(), d.whill.len()),
        (200, 14, 200)
    );
    assert_eq!(d.joint_names[0], "left_e0");
    // The loaded joints are GPy's training Y0 exactly.
    assert_eq!(d.joints, common::golden_views(&common::golden())[0]);
}

#[test]
fn nan_is_refused_naming_file_line_and_column() {
    let dir = scratch("nan");
    let (j, w) = write_pair(&dir, 10, 10, |line, l| {
        if line == 5 {
            let mut fields: Vec<&str> = l.split(',').collect();
            fields[3] = "NaN";
            fields.join(",")
        } else {
            l
        }
    });
    let err = load_demonstration(&j, &w, 5).unwrap_err();
    assert!(matches!(err, DataError::NonFinite { line: 5, .. }), "{err}");
    let msg = err.to_string();
    assert!(
        msg.contains("joint_angles_9.csv line 5, column `left_s0`") && msg.contains("NaN"),
        "{msg}"
    );
}

#[test]
fn non_numeric_is_refused() {
    let dir = scratch("text");
    let (j, w) = write_pair(&dir, 10, 10, |line, l| {
        if line == 3 {
            l.replacen("0.", "abc", 1)
        } else {
            l
        }
    });
    let msg = load_demonstration(&j, &w, 5).unwrap_err().to_string();
    assert!(
        msg.contains("line 3") && msg.contains("is not a number"),
        "{msg}"
    );
}

#[test]
fn differing_row_counts_are_refused() {
    let dir = scratch("rows");
    let (j, w) = write_pair(&dir, 10, 9, |_, l| l);
    let err = load_demonstration(&j, &w, 5).unwrap_err();
    assert!(
        matches!(
            err,
            DataError::RowCountMismatch {
                joint_rows: 10,
                whill_rows: 9,
                ..
            }
        ),
        "{err}"
    );
    assert!(
        err.to_string().contains("whill_movement_9.csv has 9"),
        "{err}"
    );
}

#[test]
fn fewer_rows_than_inducing_points_are_refused() {
    let dir = scratch("few");
    let (j, w) = write_pair(&dir, 10, 10, |_, l| l);
    let msg = load_demonstration(&j, &w, 100).unwrap_err().to_string();
    assert!(
        msg.contains("10 data rows, fewer than the 100 inducing points"),
        "{msg}"
    );
}

#[test]
fn a_missing_column_is_refused() {
    let dir = scratch("cols");
    let (j, w) = write_pair(&dir, 10, 10, |line, l| {
        if line == 7 {
            l.rsplit_once(',').unwrap().0.into()
        } else {
            l
        }
    });
    let msg = load_demonstration(&j, &w, 5).unwrap_err().to_string();
    assert!(
        msg.contains("line 7: expected 15 comma-separated values, found 14"),
        "{msg}"
    );
}

fn sample_model(dir: &Path) -> (PathBuf, Header, MrdParams) {
    let y = Matrix::new(3, 2, vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]).unwrap();
    let body = MrdParams {
        mu: Matrix::zeros(3, 2),
        s: Matrix::new(3, 2, vec![0.1; 6]).unwrap(),
        z: Matrix::zeros(2, 2),
        views: vec![ViewParams {
            y: y.clone(),
            kernel: Rbf::new(1.0, vec![1.0, 2.0]).unwrap(),
            noise_variance: 0.1,
        }],
    };
    let header = Header {
        format: String::new(),
        format_version: 0,
        written_by: "test".into(),
        config: TrainConfig::default(),
        init: "pca seed 1".into(),
        seed: 1,
        data_hash: file::data_hash(&[&y]),
        rows: 3,
        joint_names: vec!["a".into(), "b".into()],
        bound: -1.5,
        ard: vec![vec![1.0, 0.25]],
        phases: vec![],
        body_bytes: 0,
        body_hash: String::new(),
    };
    let path = dir.join("m.mrd");
    file::write(&path, header.clone(), &body).unwrap();
    (path, header, body)
}

#[test]
fn model_file_round_trips_and_its_header_is_text_at_the_top() {
    let dir = scratch("roundtrip");
    let (path, header, body) = sample_model(&dir);
    let (h, b) = file::read(&path).unwrap();
    assert_eq!(b, body);
    assert_eq!(
        (h.bound, h.format_version, &h.data_hash),
        (header.bound, file::FORMAT_VERSION, &header.data_hash)
    );
    let text = std::fs::read(&path).unwrap();
    let head = String::from_utf8_lossy(&text[..200]);
    assert!(
        head.starts_with("DRESSFLOW-MRD format=2 header_bytes="),
        "{head}"
    );
    assert!(head.contains("\"format\": \"dressflow-mrd\""), "{head}");
}

/// A format-1 file (before the recipe had `fixed_views`) still reads, as trained: refreshed.
#[test]
fn format_1_model_files_read_as_refreshed() {
    let dir = scratch("format1");
    let (path, _, body) = sample_model(&dir);
    let text = std::fs::read(&path).unwrap();
    let first = text.iter().position(|&b| b == b'\n').unwrap();
    let header_end = first
        + 1
        + String::from_utf8_lossy(&text[..first])
            .split("header_bytes=")
            .nth(1)
            .unwrap()
            .parse::<usize>()
            .unwrap();
    let mut json: serde_json::Value = serde_json::from_slice(&text[first + 1..header_end]).unwrap();
    json["format_version"] = 1.into();
    json["config"]
        .as_object_mut()
        .unwrap()
        .remove("fixed_views")
        .unwrap();
    let json = serde_json::to_string_pretty(&json).unwrap();
    let mut old =
        format!("DRESSFLOW-MRD format=1 header_bytes={}\n{json}", json.len()).into_bytes();
    old.extend_from_slice(&text[header_end..]);
    let old_path = dir.join("format1.mrd");
    std::fs::write(&old_path, old).unwrap();
    let (h, b) = file::read(&old_path).unwrap();
    assert_eq!(
        (h.format_version, h.config.fixed_views),
        (1, FixedViews::Refreshed)
    );
    assert_eq!(b, body);
}

#[test]
fn damaged_model_files_are_refused_clearly() {
    let dir = scratch("damaged");
    let (path, _, _) = sample_model(&dir);
    let good = std::fs::read(&path).unwrap();
    let bad = dir.join("bad.mrd");
    let check = |bytes: &[u8], expect: &str| {
        std::fs::write(&bad, bytes).unwrap();
        let err = file::read(&bad).unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("bad.mrd") && msg.contains(expect),
            "expected `{expect}` in: {msg}"
        );
        err
    };
    assert!(matches!(
        check(b"PK\x03\x04 a zip file", "is not a dressflow MRD model"),
        ModelFileError::NotAModel { .. }
    ));
    assert!(matches!(
        check(&good[..good.len() - 5], "truncated"),
        ModelFileError::Truncated { .. }
    ));
    assert!(matches!(
        check(&good[..100], "truncated"),
        ModelFileError::Truncated { .. }
    ));
    let mut flipped = good.clone();
    let last = flipped.len() - 3;
    flipped[last] ^= 0x40;
    assert!(matches!(
        check(&flipped, "corrupt"),
        ModelFileError::Corrupt { .. }
    ));
    let newer = String::from_utf8_lossy(&good).replacen("format=2", "format=7", 1);
    let err = check(
        newer.as_bytes(),
        "format 7, newer than the 2 this dressflow reads; upgrade dressflow",
    );
    assert!(matches!(err, ModelFileError::NewerVersion { found: 7, .. }));
}

#[test]
fn data_hash_depends_on_values_and_shape() {
    let a = Matrix::new(2, 2, vec![1.0, 2.0, 3.0, 4.0]).unwrap();
    let b = Matrix::new(1, 4, vec![1.0, 2.0, 3.0, 4.0]).unwrap();
    let c = Matrix::new(2, 2, vec![1.0, 2.0, 3.0, 4.5]).unwrap();
    assert_ne!(file::data_hash(&[&a]), file::data_hash(&[&b]));
    assert_ne!(file::data_hash(&[&a]), file::data_hash(&[&c]));
    assert_eq!(file::data_hash(&[&a]), file::data_hash(&[&a.clone()]));
}

#[test]
fn config_with_an_unknown_key_is_refused() {
    let dir = scratch("config");
    let path = dir.join("recipe.yaml");
    std::fs::write(&path, "inducing: 50\ninducng_points: 3\n").unwrap();
    let msg = TrainConfig::from_yaml_file(&path).unwrap_err().to_string();
    assert!(
        msg.contains("recipe.yaml") && msg.contains("unknown field `inducng_points`"),
        "{msg}"
    );
    std::fs::write(&path, "inducing: 50\nphases:\n  - name: a\n    max_evaluations: 3\n    fixed: [{view: 0, params: [noise], extra: 1}]\n").unwrap();
    let msg = TrainConfig::from_yaml_file(&path).unwrap_err().to_string();
    assert!(msg.contains("unknown field `extra`"), "{msg}");
    std::fs::write(&path, "fixed_views: stale\n").unwrap();
    let msg = TrainConfig::from_yaml_file(&path).unwrap_err().to_string();
    assert!(
        msg.contains("unknown variant `stale`")
            && msg.contains("refreshed")
            && msg.contains("frozen"),
        "{msg}"
    );
    std::fs::write(&path, "inducing: 50\n").unwrap();
    let c = TrainConfig::from_yaml_file(&path).unwrap();
    assert_eq!(c.inducing, 50);
    assert_eq!(c.phases, TrainConfig::default().phases);
    assert_eq!(c.fixed_views, FixedViews::Refreshed);
    std::fs::write(&path, "fixed_views: frozen\n").unwrap();
    let c = TrainConfig::from_yaml_file(&path).unwrap();
    assert_eq!(c.fixed_views, FixedViews::Frozen);
}
