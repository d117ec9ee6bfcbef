//! GPy golden values for the MRD trained on HSI2020 demonstration 3 (`hsi2020-demo3.json`):
//! the bound, full gradient and posteriors at GPy's trained parameters (N = 200, M = 100,
//! Q = 8), and the `nn` / `paper` cross-view predictions on demonstration 1.
mod support;

use mrd::cross_view::{CrossView, PaperStream};
use mrd::kern::Rbf;
use mrd::posterior::Posterior;
use mrd::Mrd;
use support::*;

fn golden() -> serde_json::Value {
    json("gpy-golden/hsi2020-demo3.json")
}

fn trained() -> (serde_json::Value, Mrd) {
    let g = golden();
    let model = Mrd::new(hsi_trained_params(&g)).unwrap();
    (g, model)
}

fn flat_golden_gradient(g: &serde_json::Value) -> Vec<f64> {
    let t = &g["trained"]["grad"];
    let mut out = Vec::new();
    for key in ["mu", "S", "Z"] {
        out.extend_from_slice(matrix(&t[key]).data());
    }
    for v in 0..2 {
        let w = &t["views"][v];
        out.push(num(&w["variance"]));
        out.extend(vector(&w["lengthscale"]));
        out.push(num(&w["noise_variance"]));
    }
    out
}

/// Relative spread of the bound and (norm-wise) of the gradient when Z and mu move by about
/// one ulp: the floating-point noise floor of evaluating this model. At GPy's trained point
/// Kmm is nearly singular (lengthscales up to 4e15, noise 2.5e-6), so that floor is far above
/// 1e-8, for GPy as for this port (GPy itself reports 9725.4042 after its last phase and
/// 9725.4415 on re-evaluating the same model).
fn noise_floor(model: &mut Mrd) -> (f64, f64) {
    let base = model.params().clone();
    let b0 = model.evaluation().unwrap().bound;
    let g0 = model.gradient_flat().unwrap();
    let (mut fb, mut fg) = (0.0f64, 0.0f64);
    for seed in 1..4u64 {
        let mut p = base.clone();
        let mut state = seed;
        for v in p.z.data_mut().iter_mut().chain(p.mu.data_mut().iter_mut()) {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let u = (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
            *v *= 1.0 + 2.0 * f64::EPSILON * u;
        }
        let mut m = Mrd::new(p).unwrap();
        let b = m.evaluation().unwrap().bound;
        let g = m.gradient_flat().unwrap();
        fb = fb.max(((b - b0) / b0).abs());
        let d: f64 = g
            .iter()
            .zip(&g0)
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>()
            .sqrt();
        fg = fg.max(d / g0.iter().map(|a| a * a).sum::<f64>().sqrt());
    }
    (fb, fg)
}

#[test]
fn trained_bound_and_full_gradient() {
    on_every_tier(trained_bound_and_full_gradient_on_this_tier);
}

fn trained_bound_and_full_gradient_on_this_tier() {
    let (g, mut model) = trained();
    let (floor_bound, floor_grad) = noise_floor(&mut model);
    println!("noise floor under 1-ulp input perturbations: bound {floor_bound:.2e}, gradient {floor_grad:.2e} (norm-wise)");
    let bound = model.evaluation().unwrap().bound;
    // Tolerances: a few times the noise floor measured above (1e-8 is not attainable here).
    let eb = scalar_close("bound", bound, num(&g["trained"]["bound"]), 2e-5);
    let got = model.gradient_flat().unwrap();
    let want = flat_golden_gradient(&g);
    let eg = assert_close_norm("full gradient", &got, &want, 2e-3);
    println!(
        "errors vs GPy in units of the noise floor: bound {:.1}, gradient {:.1}",
        eb / floor_bound,
        eg / floor_grad
    );
    // Blocks: printed for the record; small blocks (kernel variances, ~0.5) sit below the
    // noise of the large ones, so only the norm-wise check over the full vector is asserted.
    let ev = model.evaluation().unwrap().clone();
    let t = &g["trained"]["grad"];
    let rel = |got: &[f64], want: &[f64]| {
        let d: f64 = got
            .iter()
            .zip(want)
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>()
            .sqrt();
        d / want.iter().map(|b| b * b).sum::<f64>().sqrt()
    };
    for (what, got, want) in [
        (
            "dmu",
            ev.gradient.mu.data().to_vec(),
            matrix(&t["mu"]).data().to_vec(),
        ),
        (
            "dS",
            ev.gradient.s.data().to_vec(),
            matrix(&t["S"]).data().to_vec(),
        ),
        (
            "dZ",
            ev.gradient.z.data().to_vec(),
            matrix(&t["Z"]).data().to_vec(),
        ),
    ] {
        println!(
            "{what}: norm-wise relative difference {:.2e}",
            rel(&got, &want)
        );
    }
    for v in 0..2 {
        let w = &t["views"][v];
        let gv = &ev.gradient.views[v];
        println!(
            "view {v}: dvariance {:.4} (GPy {:.4}), dlengthscale rel {:.2e}, dnoise {:.1} (GPy {:.1})",
            gv.kernel.variance,
            num(&w["variance"]),
            rel(&gv.kernel.lengthscale, &vector(&w["lengthscale"])),
            gv.noise_variance,
            num(&w["noise_variance"])
        );
    }
}

#[test]
fn trained_posteriors_and_input_sensitivity() {
    let (g, mut model) = trained();
    let sens = matrix(&g["trained"]["input_sensitivity"]);
    for v in 0..2 {
        let w = &g["trained"]["views"][v];
        let post = model.posterior(v).unwrap();
        // The Woodbury terms inherit Kmm's conditioning (entries ~1e4-1e5 that cancel in
        // predictions), so they agree only loosely; the predictions made from them are tested
        // below (to 4e-6 in tilt units).
        assert_close_norm(
            &format!("view {v} woodbury_vector"),
            post.woodbury_vector.data(),
            matrix(&w["woodbury_vector"]).data(),
            0.2,
        );
        assert_close_norm(
            &format!("view {v} woodbury_inv"),
            post.woodbury_inv.data(),
            matrix(&w["woodbury_inv"]).data(),
            0.2,
        );
        assert_close(
            &format!("view {v} input sensitivity"),
            &model.input_sensitivity(v).unwrap(),
            sens.row(v),
            1e-12,
        );
    }
}

/// GPy's own posteriors of the trained model (kernel, noise, Z, Woodbury terms).
fn gpy_posterior(g: &serde_json::Value, v: usize) -> Posterior {
    let t = &g["trained"];
    let w = &t["views"][v];
    Posterior {
        kernel: Rbf::new(
            num(&w["kernel"]["variance"]),
            vector(&w["kernel"]["lengthscale"]),
        )
        .unwrap(),
        noise_variance: num(&w["noise_variance"]),
        z: matrix(&t["Z"]),
        woodbury_vector: matrix(&w["woodbury_vector"]),
        woodbury_inv: matrix(&w["woodbury_inv"]),
    }
}

/// Compares `nn` and `paper` on the golden demo-1 rows; tolerances are absolute in tilt units.
fn check_demo1_rows(g: &serde_json::Value, cv: &CrossView, tol_nn: f64, tol_paper: f64) {
    let pred = &g["demo1_predictions"];
    let (joints, _) = demo1();
    let (mut worst_nn, mut worst_paper) = (0.0f64, 0.0f64);
    for r in pred["rows"].as_array().unwrap() {
        let i = r["row"].as_u64().unwrap() as usize;
        assert_eq!(
            joints.row(i),
            vector(&r["y"]).as_slice(),
            "row {i}: demo 1 joint angles"
        );
        let nn = cv.nn(joints.row(i)).unwrap();
        assert_eq!(
            nn.train_row as u64,
            r["nn"]["train_row"].as_u64().unwrap(),
            "row {i}: nn train row"
        );
        let e = (mean(&nn.mean) - num(&r["nn"]["whill_mean"])).abs();
        assert!(e <= tol_nn, "row {i}: nn off by {e:e}");
        worst_nn = worst_nn.max(e);

        let p = cv.paper(joints.row(i)).unwrap();
        let want = &r["paper"];
        assert_eq!(
            p.nn_train_row_shared as u64,
            want["nn_train_row_shared"].as_u64().unwrap(),
            "row {i}: shared-dims nn"
        );
        let e = (mean(&p.mean) - num(&want["whill_mean"])).abs();
        assert!(e <= tol_paper, "row {i}: paper off by {e:e}");
        worst_paper = worst_paper.max(e);
        let ev = ((p.variance - num(&want["whill_variance_incl_noise"]))
            / num(&want["whill_variance_incl_noise"]))
        .abs();
        assert!(ev <= 0.05, "row {i}: paper variance off by {ev:e} relative");
    }
    println!("demo 1 golden rows: worst |nn - GPy| {worst_nn:.2e}, worst |paper - GPy| {worst_paper:.2e} (tilt units)");
}

#[test]
fn demo1_predictions_with_gpy_posteriors() {
    let g = golden();
    let params = hsi_trained_params(&g);
    let pred = &g["demo1_predictions"];
    let as_usize =
        |v: &serde_json::Value| -> Vec<usize> { serde_json::from_value(v.clone()).unwrap() };
    let cv = CrossView::from_parts(
        &gpy_posterior(&g, 0),
        gpy_posterior(&g, 1),
        params.views[0].y.clone(),
        params.clone_latent(),
        as_usize(&pred["shared_dims"]),
        as_usize(&pred["private_whill_dims"]),
    );
    check_demo1_rows(&g, &cv, 1e-6, 1e-3);
}

#[test]
fn demo1_predictions_with_our_posteriors_and_mae() {
    on_every_tier(demo1_predictions_with_our_posteriors_and_mae_on_this_tier);
}

fn demo1_predictions_with_our_posteriors_and_mae_on_this_tier() {
    let (g, mut model) = trained();
    let pred = &g["demo1_predictions"];
    let cv = CrossView::new(&mut model, 0, 1, num(&pred["threshold"])).unwrap();
    let as_usize =
        |v: &serde_json::Value| -> Vec<usize> { serde_json::from_value(v.clone()).unwrap() };
    assert_eq!(cv.shared_dims(), as_usize(&pred["shared_dims"]).as_slice());
    assert_eq!(
        cv.private_target_dims(),
        as_usize(&pred["private_whill_dims"]).as_slice()
    );
    // Our posterior differs from GPy's at the noise floor, which moves predictions slightly.
    check_demo1_rows(&g, &cv, 1e-5, 5e-3);

    let (joints, tilt) = demo1();
    let n = joints.rows();
    let (mut mae_nn, mut mae_paper) = (0.0, 0.0);
    for (i, &truth) in tilt.iter().enumerate() {
        mae_nn += (mean(&cv.nn(joints.row(i)).unwrap().mean) - truth).abs();
        mae_paper += (mean(&cv.paper(joints.row(i)).unwrap().mean) - truth).abs();
    }
    let (mae_nn, mae_paper) = (mae_nn / n as f64, mae_paper / n as f64);
    println!("demo 1, all {n} rows: MAE of predicted vs recorded tilt: paper {mae_paper:.4} (GPy 1.095), nn {mae_nn:.4} (GPy 1.376)");
    assert!((mae_nn - 1.376).abs() < 0.01 && (mae_paper - 1.095).abs() < 0.05);
}

/// The streamed `paper` predictor on demo 1's rows in order, against cold starts on each row:
/// the carried start and curvature must cut the optimiser's work (evaluations are counted,
/// not timed) without losing accuracy against the recorded tilt.
#[test]
fn demo1_paper_stream_needs_fewer_evaluations_and_keeps_the_accuracy() {
    on_every_tier(demo1_paper_stream_needs_fewer_evaluations_and_keeps_the_accuracy_on_this_tier);
}

fn demo1_paper_stream_needs_fewer_evaluations_and_keeps_the_accuracy_on_this_tier() {
    let (g, mut model) = trained();
    let cv = CrossView::new(&mut model, 0, 1, num(&g["demo1_predictions"]["threshold"])).unwrap();
    let (joints, tilt) = demo1();
    let n = joints.rows();
    let mut stream = PaperStream::default();
    let (mut cold_evals, mut stream_evals) = (Vec::new(), Vec::new());
    let (mut mae_cold, mut mae_stream) = (0.0, 0.0);
    for (i, &truth) in tilt.iter().enumerate() {
        let cold = cv.paper(joints.row(i)).unwrap();
        let streamed = cv.paper_streaming(joints.row(i), &mut stream).unwrap();
        cold_evals.push(cold.inferred.evaluations);
        stream_evals.push(streamed.inferred.evaluations);
        mae_cold += (mean(&cold.mean) - truth).abs() / n as f64;
        mae_stream += (mean(&streamed.mean) - truth).abs() / n as f64;
    }
    cold_evals.sort_unstable();
    stream_evals.sort_unstable();
    let (cold_median, stream_median) = (cold_evals[n / 2], stream_evals[n / 2]);
    let (cold_total, stream_total): (usize, usize) =
        (cold_evals.iter().sum(), stream_evals.iter().sum());
    println!(
        "demo 1 streamed: {stream_total} evaluations (median {stream_median}), cold: {cold_total} (median {cold_median}); MAE streamed {mae_stream:.4}, cold {mae_cold:.4}"
    );
    assert!(2 * stream_total < cold_total && stream_median < cold_median);
    assert!(mae_stream < 1.095 + 0.05, "streamed MAE {mae_stream}");
}
