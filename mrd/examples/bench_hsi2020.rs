//! Timing of the hot paths on the HSI2020 model GPy trained (N = 200, M = 100, Q = 8, 2 views):
//! one bound+gradient evaluation, the `nn` predictor, and the `paper` predictor streaming
//! over demonstration 1 (warm-started from the previous sample, as a robot loop would run).
//!
//! Run: `cargo run --release -p dressflow-mrd --example bench_hsi2020`
//! (reads ../shared/data, relative to the workspace root; nothing is copied into the repo).
use std::path::PathBuf;
use std::time::Instant;

use mrd::cross_view::{CrossView, PaperStream, ARD_THRESHOLD};
use mrd::kern::Rbf;
use mrd::optimize::Objective;
use mrd::{Matrix, Mrd, MrdParams, ViewParams};
use serde_json::Value;

fn shared(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data")
        .join(rel)
}

fn matrix(v: &Value) -> Matrix {
    Matrix::from_rows(&serde_json::from_value::<Vec<Vec<f64>>>(v.clone()).unwrap()).unwrap()
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn main() {
    let g: Value = serde_json::from_str(
        &std::fs::read_to_string(shared("gpy-golden/hsi2020-demo3.json")).unwrap(),
    )
    .unwrap();
    let t = &g["trained"];
    let views = (0..2)
        .map(|v| {
            let k = &t["views"][v]["kernel"];
            ViewParams {
                y: matrix(&g["train"][format!("Y{v}")]),
                kernel: Rbf::new(
                    k["variance"].as_f64().unwrap(),
                    serde_json::from_value(k["lengthscale"].clone()).unwrap(),
                )
                .unwrap(),
                noise_variance: t["views"][v]["noise_variance"].as_f64().unwrap(),
            }
        })
        .collect();
    let params = MrdParams {
        mu: matrix(&t["mu"]),
        s: matrix(&t["S"]),
        z: matrix(&t["Z"]),
        views,
    };
    let mut model = Mrd::new(params).unwrap();

    let x = model.optimizer_array();
    let mut grad = vec![0.0; x.len()];
    for _ in 0..5 {
        model.evaluate(&x, &mut grad).unwrap();
    }
    // Min and median over repetitions: the minimum is what the code costs on an idle machine.
    let mut times: Vec<f64> = (0..200)
        .map(|_| {
            let s = Instant::now();
            model.evaluate(&x, &mut grad).unwrap();
            s.elapsed().as_secs_f64()
        })
        .collect();
    times.sort_by(f64::total_cmp);
    let (best, median) = (times[0], percentile(&times, 0.5));
    println!(
        "bound+gradient ({} threads): min {:.3} ms, median {:.3} ms per evaluation; 600 evaluations at the median {:.2} s (GPy: 37 s)",
        rayon::current_num_threads(),
        best * 1e3,
        median * 1e3,
        median * 600.0
    );

    let cv = CrossView::new(&mut model, 0, 1, ARD_THRESHOLD).unwrap();
    let text = std::fs::read_to_string(shared("hsi2020/joint_angles_1.csv")).unwrap();
    let rows: Vec<Vec<f64>> = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').skip(1).map(|v| v.parse().unwrap()).collect())
        .collect();

    let mut nn_times = Vec::new();
    for _ in 0..5 {
        for r in &rows {
            let s = Instant::now();
            std::hint::black_box(cv.nn(r).unwrap());
            nn_times.push(s.elapsed().as_secs_f64() * 1e6);
        }
    }
    nn_times.sort_by(f64::total_cmp);
    println!(
        "nn: median {:.1} us, p99 {:.1} us",
        percentile(&nn_times, 0.5),
        percentile(&nn_times, 0.99)
    );

    let mut warm_times = Vec::new();
    let mut evals = Vec::new();
    let mut stream = PaperStream::default();
    for r in &rows {
        let s = Instant::now();
        let p = cv.paper_streaming(r, &mut stream).unwrap();
        warm_times.push(s.elapsed().as_secs_f64() * 1e6);
        evals.push(p.inferred.evaluations as f64);
    }
    warm_times.sort_by(f64::total_cmp);
    evals.sort_by(f64::total_cmp);
    println!(
        "paper, warm-started stream: median {:.0} us, p99 {:.0} us, max {:.0} us; evaluations median {}, max {}",
        percentile(&warm_times, 0.5),
        percentile(&warm_times, 0.99),
        warm_times[warm_times.len() - 1],
        percentile(&evals, 0.5),
        evals[evals.len() - 1]
    );
}
