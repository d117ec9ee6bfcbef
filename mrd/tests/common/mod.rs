//! Paths to the shared reference data (read in place, never copied into the repo) and the
//! GPy golden file of the HSI2020 recipe.
#![allow(dead_code)] // each test binary uses a different part of this module

use std::path::PathBuf;

use mrd::matrix::Matrix;

/// `<workspace>/../shared/data/<rel>`.
pub fn shared(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data")
        .join(rel)
}

pub fn golden() -> serde_json::Value {
    let text =
        std::fs::read_to_string(shared("gpy-golden/hsi2020-demo3.json")).expect("golden file");
    serde_json::from_str(&text).unwrap()
}

pub fn matrix(v: &serde_json::Value) -> Matrix {
    let rows: Vec<Vec<f64>> = serde_json::from_value(v.clone()).unwrap();
    Matrix::from_rows(&rows).unwrap()
}

/// GPy's exact training arrays `[Y0, Y1]`.
pub fn golden_views(g: &serde_json::Value) -> [Matrix; 2] {
    [matrix(&g["train"]["Y0"]), matrix(&g["train"]["Y1"])]
}
