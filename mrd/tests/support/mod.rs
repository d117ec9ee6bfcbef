//! Helpers for the GPy golden-value tests: reading the JSON in ../shared (never copied into
//! the repo) and comparing with a stated relative tolerance.
#![allow(dead_code)] // each test binary uses a different part of this module

use std::path::PathBuf;

use mrd::kern::Rbf;
use mrd::{Matrix, MrdParams, ViewParams};
use serde_json::Value;

/// `<workspace root>/../shared/data/<rel>`.
pub fn shared(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data")
        .join(rel)
}

pub fn json(rel: &str) -> Value {
    let text = std::fs::read_to_string(shared(rel)).unwrap_or_else(|e| panic!("{rel}: {e}"));
    serde_json::from_str(&text).unwrap()
}

pub fn matrix(v: &Value) -> Matrix {
    let rows: Vec<Vec<f64>> = serde_json::from_value(v.clone()).unwrap();
    Matrix::from_rows(&rows).unwrap()
}

pub fn vector(v: &Value) -> Vec<f64> {
    serde_json::from_value(v.clone()).unwrap()
}

pub fn num(v: &Value) -> f64 {
    v.as_f64().unwrap()
}

/// Elementwise relative comparison: `|a - b| <= tol * max(|b|, floor)` for every entry, where
/// `floor = tiny * max_k |b_k|` guards entries that are zero up to rounding (`tiny` = 1e-6
/// unless a test says otherwise). Returns the worst `|a - b| / max(|b|, floor)`.
pub fn assert_close(what: &str, got: &[f64], want: &[f64], tol: f64) -> f64 {
    assert_close_floor(what, got, want, tol, 1e-6)
}

pub fn assert_close_floor(what: &str, got: &[f64], want: &[f64], tol: f64, tiny: f64) -> f64 {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let scale = want.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let floor = (tiny * scale).max(f64::MIN_POSITIVE);
    let mut worst = 0.0f64;
    for (k, (a, b)) in got.iter().zip(want).enumerate() {
        let rel = (a - b).abs() / b.abs().max(floor);
        assert!(
            rel <= tol,
            "{what}[{k}]: got {a}, want {b}, relative error {rel:.3e} > {tol:e}"
        );
        worst = worst.max(rel);
    }
    println!("{what}: worst relative error {worst:.3e} (tolerance {tol:e})");
    worst
}

/// Norm-wise relative comparison: `||a - b||_2 <= tol * ||b||_2`. Returns the ratio.
pub fn assert_close_norm(what: &str, got: &[f64], want: &[f64], tol: f64) -> f64 {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let diff: f64 = got
        .iter()
        .zip(want)
        .map(|(a, b)| (a - b) * (a - b))
        .sum::<f64>()
        .sqrt();
    let norm: f64 = want.iter().map(|b| b * b).sum::<f64>().sqrt();
    let rel = diff / norm.max(f64::MIN_POSITIVE);
    println!("{what}: norm-wise relative error {rel:.3e} (tolerance {tol:e})");
    assert!(
        rel <= tol,
        "{what}: norm-wise relative error {rel:.3e} > {tol:e}"
    );
    rel
}

pub fn scalar_close(what: &str, got: f64, want: f64, tol: f64) -> f64 {
    assert_close(what, &[got], &[want], tol)
}

/// Parameters from a golden file's `mu`, `S`, `Z`, per-view kernels/noise and data.
pub fn params(
    mu: &Value,
    s: &Value,
    z: &Value,
    ys: &[Matrix],
    kernels: &[(f64, Vec<f64>)],
    noise: &[f64],
) -> MrdParams {
    MrdParams {
        mu: matrix(mu),
        s: matrix(s),
        z: matrix(z),
        views: ys
            .iter()
            .zip(kernels)
            .zip(noise)
            .map(|((y, (var, ls)), &nv)| ViewParams {
                y: y.clone(),
                kernel: Rbf::new(*var, ls.clone()).unwrap(),
                noise_variance: nv,
            })
            .collect(),
    }
}

/// The inputs of `small.json` with the first `views` views (1: BayesianGPLVM on Y1; 2: MRD).
pub fn small_params(g: &Value, views: usize) -> MrdParams {
    let inp = &g["inputs"];
    let ys: Vec<Matrix> = (0..views).map(|v| matrix(&inp["Y"][v])).collect();
    let kernels: Vec<(f64, Vec<f64>)> = (0..views)
        .map(|v| {
            (
                num(&inp["kernels"][v]["variance"]),
                vector(&inp["kernels"][v]["lengthscale"]),
            )
        })
        .collect();
    let noise = vector(&inp["noise_variance"]);
    params(
        &inp["mu"],
        &inp["S"],
        &inp["Z"],
        &ys,
        &kernels,
        &noise[..views],
    )
}

/// GPy's trained parameters of the HSI2020 demo-3 model.
pub fn hsi_trained_params(g: &Value) -> MrdParams {
    let t = &g["trained"];
    let ys = [matrix(&g["train"]["Y0"]), matrix(&g["train"]["Y1"])];
    let kernels: Vec<(f64, Vec<f64>)> = (0..2)
        .map(|v| {
            let k = &t["views"][v]["kernel"];
            (num(&k["variance"]), vector(&k["lengthscale"]))
        })
        .collect();
    let noise: Vec<f64> = (0..2)
        .map(|v| num(&t["views"][v]["noise_variance"]))
        .collect();
    params(&t["mu"], &t["S"], &t["Z"], &ys, &kernels, &noise)
}

/// Demonstration-1 joint angles (200 x 14, file column order) and WHILL forward tilt.
pub fn demo1() -> (Matrix, Vec<f64>) {
    let read = |name: &str| -> Vec<Vec<f64>> {
        let text = std::fs::read_to_string(shared(&format!("hsi2020/{name}"))).unwrap();
        text.lines()
            .skip(1)
            .filter(|l| !l.trim().is_empty())
            .map(|l| {
                l.split(',')
                    .skip(1)
                    .map(|v| v.trim().parse().unwrap())
                    .collect()
            })
            .collect()
    };
    let joints = Matrix::from_rows(&read("joint_angles_1.csv")).unwrap();
    let tilt = read("whill_movement_1.csv")
        .into_iter()
        .map(|r| r[0])
        .collect();
    (joints, tilt)
}

pub fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// Runs `check` once on every SIMD tier this CPU has, so that each golden check holds on each
/// tier, then leaves the best tier active.
pub fn on_every_tier(mut check: impl FnMut()) {
    for tier in mrd::simd::available() {
        mrd::simd::force(tier).unwrap();
        println!("SIMD tier {tier}");
        check();
    }
    mrd::simd::force(mrd::simd::best()).unwrap();
}
