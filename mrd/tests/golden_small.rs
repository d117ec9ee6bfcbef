//! GPy golden values on the deterministic small problem (`small.json`, spec section 8):
//! BayesianGPLVM on Y1 (an MRD with one view) and the MRD on [Y1, Y2].
//! Comparisons are elementwise relative (`support::assert_close`) unless stated.
mod support;

use mrd::inference::NewPointInference;
use mrd::optimize::{LbfgsbOptions, Objective};
use mrd::params::Param;
use mrd::{Matrix, Mrd};
use support::*;

const TOL: f64 = 1e-9;

fn small() -> serde_json::Value {
    json("gpy-golden/small.json")
}

fn check_gradients(model: &mut Mrd, want: &serde_json::Value, views: usize) {
    let ev = model.evaluation().unwrap().clone();
    assert_close(
        "dELBO/dmu",
        ev.gradient.mu.data(),
        matrix(&want["mu"]).data(),
        TOL,
    );
    assert_close(
        "dELBO/dS",
        ev.gradient.s.data(),
        matrix(&want["S"]).data(),
        TOL,
    );
    assert_close(
        "dELBO/dZ",
        ev.gradient.z.data(),
        matrix(&want["Z"]).data(),
        TOL,
    );
    for v in 0..views {
        let w = if want.get("views").is_some() {
            &want["views"][v]
        } else {
            want
        };
        let g = &ev.gradient.views[v];
        scalar_close(
            &format!("view {v} dELBO/dvariance"),
            g.kernel.variance,
            num(&w["variance"]),
            TOL,
        );
        assert_close(
            &format!("view {v} dELBO/dlengthscale"),
            &g.kernel.lengthscale,
            &vector(&w["lengthscale"]),
            TOL,
        );
        scalar_close(
            &format!("view {v} dELBO/dnoise"),
            g.noise_variance,
            num(&w["noise_variance"]),
            TOL,
        );
    }
}

#[test]
fn bgplvm_bound_kl_and_gradients() {
    on_every_tier(bgplvm_bound_kl_and_gradients_on_this_tier);
}

fn bgplvm_bound_kl_and_gradients_on_this_tier() {
    let g = small();
    let mut model = Mrd::new(small_params(&g, 1)).unwrap();
    let want = &g["bgplvm_view0"];
    let ev = model.evaluation().unwrap().clone();
    scalar_close("BGPLVM ELBO", ev.bound, num(&want["elbo"]), TOL);
    scalar_close("BGPLVM KL", ev.kl, num(&want["kl"]), TOL);
    check_gradients(&mut model, &want["grad"], 1);
}

#[test]
fn bgplvm_optimizer_space_values_and_gradient() {
    on_every_tier(bgplvm_optimizer_space_values_and_gradient_on_this_tier);
}

fn bgplvm_optimizer_space_values_and_gradient_on_this_tier() {
    // Spec section 8: optimiser x and gradient of -ELBO for [S00, sf2, l1, l2, sigma2].
    let g = small();
    let mut model = Mrd::new(small_params(&g, 1)).unwrap();
    model.set_fixed(Param::LatentMean, true).unwrap();
    model.set_fixed(Param::Inducing, true).unwrap();
    let x = model.optimizer_array();
    let nq = 16;
    assert_eq!(x.len(), nq + 4);
    let mut grad = vec![0.0; x.len()];
    let f = model.evaluate(&x, &mut grad).unwrap();
    scalar_close("-ELBO", f, 93.6233135083391, TOL);
    let pick = |v: &[f64]| vec![v[0], v[nq], v[nq + 1], v[nq + 2], v[nq + 3]];
    let want_x = [
        -2.252168461044091,
        0.981815017343595,
        0.378164557091278,
        1.374482986758802,
        -2.252168461044091,
    ];
    let want_g = [
        1.064167500133585,
        29.384764585121754,
        -26.935179523044138,
        -25.845403318813183,
        -62.047291897521085,
    ];
    assert_close("optimizer x", &pick(&x), &want_x, TOL);
    assert_close("optimizer gradient", &pick(&grad), &want_g, TOL);
}

#[test]
fn bgplvm_woodbury_and_predictions() {
    on_every_tier(bgplvm_woodbury_and_predictions_on_this_tier);
}

fn bgplvm_woodbury_and_predictions_on_this_tier() {
    let g = small();
    let mut model = Mrd::new(small_params(&g, 1)).unwrap();
    let want = &g["bgplvm_view0"];
    let post = model.posterior(0).unwrap();
    assert_close(
        "woodbury_vector",
        post.woodbury_vector.data(),
        matrix(&want["woodbury_vector"]).data(),
        TOL,
    );
    assert_close(
        "woodbury_inv",
        post.woodbury_inv.data(),
        matrix(&want["woodbury_inv"]).data(),
        TOL,
    );
    let xs = matrix(&g["inputs"]["Xstar_mean"]);
    let ss = matrix(&g["inputs"]["Xstar_variance"]);
    let p = post.predict(&xs, true).unwrap();
    assert_close(
        "certain mean",
        p.mean.data(),
        matrix(&want["predict_certain"]["mean"]).data(),
        TOL,
    );
    let wv = matrix(&want["predict_certain"]["variance_incl_noise"]);
    assert_close("certain variance", p.variance.data(), wv.data(), TOL);
    let p = post.predict_uncertain(&xs, &ss, true).unwrap();
    assert_close(
        "uncertain mean",
        p.mean.data(),
        matrix(&want["predict_uncertain"]["mean"]).data(),
        TOL,
    );
    let wv = matrix(&want["predict_uncertain"]["variance_incl_noise"]);
    assert_close("uncertain variance", p.variance.data(), wv.data(), TOL);
}

#[test]
fn mrd_bound_and_gradients() {
    on_every_tier(mrd_bound_and_gradients_on_this_tier);
}

fn mrd_bound_and_gradients_on_this_tier() {
    let g = small();
    let mut model = Mrd::new(small_params(&g, 2)).unwrap();
    let want = &g["mrd"];
    let ev = model.evaluation().unwrap().clone();
    scalar_close("MRD ELBO", ev.bound, num(&want["elbo"]), TOL);
    // Spec section 8: F of view 2 alone.
    scalar_close("MRD F_view2", ev.view_bounds[1], -35.8182344746417, TOL);
    check_gradients(&mut model, &want["grad"], 2);
}

#[test]
fn mrd_prediction_and_input_sensitivity() {
    on_every_tier(mrd_prediction_and_input_sensitivity_on_this_tier);
}

fn mrd_prediction_and_input_sensitivity_on_this_tier() {
    let g = small();
    let mut model = Mrd::new(small_params(&g, 2)).unwrap();
    let want = &g["mrd"];
    let xs = matrix(&g["inputs"]["Xstar_mean"]);
    let p = model.posterior(1).unwrap().predict(&xs, true).unwrap();
    assert_close(
        "view 1 certain mean",
        p.mean.data(),
        matrix(&want["predict_view1_certain"]["mean"]).data(),
        TOL,
    );
    let wv = matrix(&want["predict_view1_certain"]["variance_incl_noise"]);
    assert_close("view 1 certain variance", p.variance.data(), wv.data(), TOL);
    let sens = matrix(&want["input_sensitivity"]);
    for v in 0..2 {
        assert_close(
            &format!("input sensitivity {v}"),
            &model.input_sensitivity(v).unwrap(),
            sens.row(v),
            TOL,
        );
    }
}

#[test]
fn mrd_infer_new_x_objective_and_optimum() {
    on_every_tier(mrd_infer_new_x_objective_and_optimum_on_this_tier);
}

fn mrd_infer_new_x_objective_and_optimum_on_this_tier() {
    let g = small();
    let mut model = Mrd::new(small_params(&g, 2)).unwrap();
    let want = &g["mrd"]["infer_view0"];
    let y_new = matrix(&want["y_new"]);
    let params = model.params().clone();
    // init = nearest training row of view 0 (L2), as InferenceX's 'L2' init.
    let nearest = (0..params.views[0].y.rows())
        .min_by(|&a, &b| {
            let d = |i: usize| {
                params.views[0]
                    .y
                    .row(i)
                    .iter()
                    .zip(y_new.row(0))
                    .map(|(p, q)| (p - q).powi(2))
                    .sum::<f64>()
            };
            d(a).total_cmp(&d(b))
        })
        .unwrap();
    assert_eq!(nearest, want["init_row"].as_u64().unwrap() as usize);
    let inf = NewPointInference::new(&model.posterior(0).unwrap());
    let (mu0, s0) = (params.mu.row(nearest), params.s.row(nearest));
    let at_init = inf.objective(y_new.row(0), mu0, s0).unwrap();
    scalar_close(
        "infer_newX objective at init",
        at_init,
        num(&want["objective_at_init"]),
        TOL,
    );
    let at_gpy_opt = inf
        .objective(
            y_new.row(0),
            matrix(&want["optimized_mean"]).row(0),
            matrix(&want["optimized_variance"]).row(0),
        )
        .unwrap();
    scalar_close(
        "infer_newX objective at GPy's optimum",
        at_gpy_opt,
        num(&want["optimized_objective"]),
        TOL,
    );

    let out = inf
        .infer(y_new.row(0), mu0, s0, &LbfgsbOptions::gpy(1000))
        .unwrap();
    println!(
        "infer_newX: {} evaluations (GPy 17), converged {}",
        out.evaluations, out.converged
    );
    assert!(out.converged);
    scalar_close(
        "infer_newX optimised objective",
        out.objective,
        num(&want["optimized_objective"]),
        1e-5,
    );
    assert_close(
        "infer_newX optimised mean",
        &out.mean,
        matrix(&want["optimized_mean"]).row(0),
        1e-5,
    );
    assert_close(
        "infer_newX optimised variance",
        &out.variance,
        matrix(&want["optimized_variance"]).row(0),
        1e-5,
    );

    // Predict view 1 at GPy's q(x*) exactly, and at ours approximately.
    let post1 = model.posterior(1).unwrap();
    let wp = &want["predict_view1_uncertain"];
    let gpy_q = post1
        .predict_uncertain(
            &matrix(&want["optimized_mean"]),
            &matrix(&want["optimized_variance"]),
            true,
        )
        .unwrap();
    assert_close(
        "view 1 uncertain mean at GPy q(x*)",
        gpy_q.mean.data(),
        matrix(&wp["mean"]).data(),
        TOL,
    );
    assert_close(
        "view 1 uncertain variance at GPy q(x*)",
        gpy_q.variance.data(),
        matrix(&wp["variance_incl_noise"]).data(),
        TOL,
    );
    let ours = post1
        .predict_uncertain(
            &Matrix::new(1, 2, out.mean.clone()).unwrap(),
            &Matrix::new(1, 2, out.variance.clone()).unwrap(),
            true,
        )
        .unwrap();
    assert_close(
        "view 1 uncertain mean at our q(x*)",
        ours.mean.data(),
        matrix(&wp["mean"]).data(),
        1e-5,
    );
}
