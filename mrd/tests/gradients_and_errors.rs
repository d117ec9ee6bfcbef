//! Finite-difference checks of the gradient in optimiser space on random problems (as
//! paramz's `checkgrad`: central differences), with and without fixed parameters;
//! determinism; and typed refusals of bad inputs.
mod support;

use mrd::kern::Rbf;
use mrd::model::FixedViews;
use mrd::optimize::Objective;
use mrd::params::Param;
use mrd::{Error, Matrix, Mrd, MrdParams, ViewParams};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn random_matrix(rng: &mut ChaCha8Rng, rows: usize, cols: usize, lo: f64, hi: f64) -> Matrix {
    Matrix::new(
        rows,
        cols,
        (0..rows * cols).map(|_| rng.random_range(lo..hi)).collect(),
    )
    .unwrap()
}

/// A random MRD: N points, Q latent dims, M inducing points, views of the given widths.
fn random_params(seed: u64, n: usize, q: usize, m: usize, dims: &[usize]) -> MrdParams {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let views = dims
        .iter()
        .map(|&d| ViewParams {
            y: random_matrix(&mut rng, n, d, -1.5, 1.5),
            kernel: Rbf::new(
                rng.random_range(0.5..2.0),
                (0..q).map(|_| rng.random_range(0.6..2.5)).collect(),
            )
            .unwrap(),
            noise_variance: rng.random_range(0.05..0.3),
        })
        .collect();
    MrdParams {
        mu: random_matrix(&mut rng, n, q, -1.5, 1.5),
        s: random_matrix(&mut rng, n, q, 0.05, 0.6),
        z: random_matrix(&mut rng, m, q, -1.5, 1.5),
        views,
    }
}

/// Central differences with step 1e-6 in optimiser space; every entry must agree with the
/// analytic gradient to `|a - fd| <= 1e-5 * max(|fd|, 1)` (f is O(100) here).
fn check_gradient(model: &mut Mrd) {
    let x = model.optimizer_array();
    let mut g = vec![0.0; x.len()];
    model.evaluate(&x, &mut g).unwrap();
    let mut scratch = vec![0.0; x.len()];
    let h = 1e-6;
    let mut worst = 0.0f64;
    for k in 0..x.len() {
        let mut xp = x.clone();
        xp[k] += h;
        let fp = model.evaluate(&xp, &mut scratch).unwrap();
        xp[k] -= 2.0 * h;
        let fm = model.evaluate(&xp, &mut scratch).unwrap();
        let fd = (fp - fm) / (2.0 * h);
        let err = (g[k] - fd).abs() / fd.abs().max(1.0);
        assert!(
            err <= 1e-5,
            "entry {k}: analytic {} vs finite difference {fd} (error {err:e})",
            g[k]
        );
        worst = worst.max(err);
    }
    model.set_optimizer_array(&x).unwrap();
    println!(
        "{} free parameters, worst finite-difference error {worst:.2e}",
        x.len()
    );
}

#[test]
fn finite_differences_single_view() {
    let mut model = Mrd::new(random_params(1, 12, 3, 5, &[4])).unwrap();
    check_gradient(&mut model);
}

#[test]
fn finite_differences_three_views() {
    let mut model = Mrd::new(random_params(2, 15, 3, 6, &[4, 2, 3])).unwrap();
    check_gradient(&mut model);
}

/// Q = 8 takes the chain rule's AVX-512 kernels where the CPU has them and Q = 10 the
/// portable ones; N = 20 leaves a short last chunk and M = 11 a row padding past M.
#[test]
fn finite_differences_eight_and_ten_latent_dims() {
    for (seed, q) in [(6, 8), (7, 10)] {
        let mut model = Mrd::new(random_params(seed, 20, q, 11, &[4, 3])).unwrap();
        check_gradient(&mut model);
    }
}

#[test]
fn finite_differences_with_fixed_parameters() {
    let mut model = Mrd::new(random_params(3, 14, 2, 5, &[3, 2])).unwrap();
    model.set_fixed(Param::NoiseVariance(0), true).unwrap();
    model.set_fixed(Param::KernelVariance(1), true).unwrap();
    model.set_fixed(Param::Lengthscale(1), true).unwrap();
    model.set_fixed(Param::Inducing, true).unwrap();
    let free = model.num_free();
    assert_eq!(free, 2 * 14 * 2 + (1 + 2) + 1);
    check_gradient(&mut model);
    // Unfixing restores the full vector in GPy's order.
    model.set_fixed(Param::Inducing, false).unwrap();
    assert_eq!(model.num_free(), free + 5 * 2);
    check_gradient(&mut model);
}

/// `FixedViews::Frozen` as paramz updates GPy's MRD: with view 1's kernel and noise all
/// fixed, view 1 is evaluated once (at x0) and then held, KL share included, while q(X) and
/// Z move. Checked against single-view models, which are exact BayesianGPLVMs (each bound
/// carries the whole KL; a view of the MRD carries half of it).
#[test]
fn frozen_view_holds_its_share_as_paramz_does() {
    let mut model = Mrd::new(random_params(6, 40, 3, 6, &[4, 2])).unwrap();
    model.set_fixed_views(FixedViews::Frozen);
    model.set_view_fixed(1, true).unwrap();
    let x0 = model.optimizer_array();
    // q(X) and Z moved, as an optimiser step moves them.
    let x1: Vec<f64> = x0
        .iter()
        .enumerate()
        .map(|(k, v)| v + 0.1 * (k as f64).sin())
        .collect();
    // The parameters at x0 and x1 (through Logexp, as the model sees them).
    let at = |x: &[f64]| {
        let mut m = model.clone();
        m.set_optimizer_array(x).unwrap();
        m.params().clone()
    };
    let (p0, p1) = (at(&x0), at(&x1));
    // One view alone at one point: its bound (F_v - KL), KL, and gradient.
    let alone = |p: &MrdParams, v: usize| {
        let mut one = p.clone();
        one.views = vec![p.views[v].clone()];
        Mrd::new(one).unwrap().evaluation().unwrap().clone()
    };
    let (a1, b0) = (alone(&p1, 0), alone(&p0, 1));
    // d(-KL)/dmu = -mu and d(-KL)/dS = -(1 - 1/S) / 2: half of each goes back per view.
    let half_kl_mu = |p: &MrdParams| p.mu.data().iter().map(|m| 0.5 * m).collect::<Vec<_>>();
    let half_kl_s = |p: &MrdParams| {
        p.s.data()
            .iter()
            .map(|s| 0.25 * (1.0 - 1.0 / s))
            .collect::<Vec<_>>()
    };
    let sum = |parts: &[&[f64]]| -> Vec<f64> {
        (0..parts[0].len())
            .map(|i| parts.iter().map(|p| p[i]).sum())
            .collect()
    };
    let want_bound = a1.bound + 0.5 * a1.kl + b0.bound + 0.5 * b0.kl;
    let want_mu = sum(&[
        a1.gradient.mu.data(),
        b0.gradient.mu.data(),
        &half_kl_mu(&p1),
        &half_kl_mu(&p0),
    ]);
    let want_s = sum(&[
        a1.gradient.s.data(),
        b0.gradient.s.data(),
        &half_kl_s(&p1),
        &half_kl_s(&p0),
    ]);
    let want_z = sum(&[a1.gradient.z.data(), b0.gradient.z.data()]);

    let mut grad = vec![0.0; x0.len()];
    model.evaluate(&x0, &mut grad).unwrap();
    let f1 = model.evaluate(&x1, &mut grad).unwrap();
    let ev = model.evaluation().unwrap().clone();
    let close = |got: f64, want: f64, tol: f64| (got - want).abs() <= tol * want.abs().max(1.0);
    assert!(
        close(-f1, want_bound, 1e-12),
        "bound {} vs {want_bound}",
        -f1
    );
    assert!(close(ev.view_bounds[1], b0.bound + b0.kl, 1e-12));
    for (what, got, want) in [
        ("mu", ev.gradient.mu.data(), &want_mu),
        ("S", ev.gradient.s.data(), &want_s),
        ("Z", ev.gradient.z.data(), &want_z),
    ] {
        for (g, w) in got.iter().zip(want.iter()) {
            assert!(close(*g, *w, 1e-10), "{what}: {g} vs {w}");
        }
    }
    assert_eq!(ev.gradient.views[0], a1.gradient.views[0]);

    // Freeing one of its parameters, or setting one, evaluates the view afresh: then the
    // evaluation is the exact one, bit for bit.
    let exact = |p: &MrdParams| Mrd::new(p.clone()).unwrap().evaluation().unwrap().bound;
    let bits = |m: &mut Mrd| m.evaluation().unwrap().bound.to_bits();
    model.set_fixed(Param::Lengthscale(1), false).unwrap();
    assert_eq!(bits(&mut model), exact(&p1).to_bits());
    model.set_fixed(Param::Lengthscale(1), true).unwrap();
    model.evaluate(&x0, &mut grad).unwrap();
    model.evaluate(&x1, &mut grad).unwrap();
    model
        .set_noise_variance(1, p0.views[1].noise_variance)
        .unwrap();
    assert_eq!(bits(&mut model), exact(&p1).to_bits());
    // Refreshed (the default), the same fixed set changes nothing.
    model.set_fixed_views(FixedViews::Refreshed);
    model.evaluate(&x0, &mut grad).unwrap();
    let f = model.evaluate(&x1, &mut grad).unwrap();
    assert_eq!((-f).to_bits(), exact(&p1).to_bits());
}

#[test]
fn evaluation_is_bit_identical_across_runs() {
    // Large enough for several parallel chunks.
    let params = random_params(4, 300, 4, 20, &[5, 3]);
    let run = || {
        let mut m = Mrd::new(params.clone()).unwrap();
        let b = m.evaluation().unwrap().bound;
        (
            b.to_bits(),
            m.gradient_flat()
                .unwrap()
                .iter()
                .map(|v| v.to_bits())
                .collect::<Vec<_>>(),
        )
    };
    let first = run();
    for _ in 0..3 {
        assert_eq!(run(), first);
    }
}

#[test]
fn bad_inputs_are_refused_with_typed_errors() {
    let good = random_params(5, 10, 2, 4, &[3, 2]);
    assert!(Mrd::new(good.clone()).is_ok());

    let mut p = good.clone();
    p.views[1].y.data_mut()[7] = f64::NAN;
    assert!(matches!(
        Mrd::new(p),
        Err(Error::NonFinite { row: 3, col: 1, .. })
    ));

    let mut p = good.clone();
    p.views[0].y.data_mut()[0] = f64::INFINITY;
    assert!(matches!(Mrd::new(p), Err(Error::NonFinite { .. })));

    let mut p = good.clone();
    p.views[1].y = Matrix::zeros(9, 2);
    assert!(matches!(
        Mrd::new(p),
        Err(Error::RowMismatch {
            view: 1,
            rows: 9,
            expected: 10
        })
    ));

    let mut p = good.clone();
    p.z = Matrix::zeros(11, 2);
    assert!(matches!(
        Mrd::new(p),
        Err(Error::TooFewRows {
            rows: 10,
            inducing: 11
        })
    ));

    let mut p = good.clone();
    p.s = Matrix::zeros(10, 3);
    assert!(matches!(Mrd::new(p), Err(Error::Shape { .. })));

    let mut p = good.clone();
    p.views[0].kernel.lengthscale.push(1.0);
    assert!(matches!(Mrd::new(p), Err(Error::Shape { .. })));

    let mut p = good.clone();
    p.s.data_mut()[0] = 0.0;
    assert!(matches!(Mrd::new(p), Err(Error::NotPositive { .. })));

    let mut p = good.clone();
    p.views.clear();
    assert!(matches!(Mrd::new(p), Err(Error::Empty(_))));

    let mut model = Mrd::new(good).unwrap();
    let x = model.optimizer_array();
    assert!(matches!(
        model.set_optimizer_array(&x[1..]),
        Err(Error::Shape { .. })
    ));
    let mut bad = x.clone();
    bad[0] = f64::NAN;
    assert!(matches!(
        model.set_optimizer_array(&bad),
        Err(Error::NonFinite { .. })
    ));
    assert!(matches!(
        model.set_fixed(Param::NoiseVariance(2), true),
        Err(Error::NoSuchView { view: 2, views: 2 })
    ));
    let post = model.posterior(0).unwrap();
    assert!(matches!(
        post.predict(&Matrix::zeros(1, 3), true),
        Err(Error::Shape { .. })
    ));
    let cv =
        mrd::cross_view::CrossView::new(&mut model, 0, 1, mrd::cross_view::ARD_THRESHOLD).unwrap();
    assert!(matches!(cv.nn(&[0.0; 2]), Err(Error::Shape { .. })));
    assert!(matches!(
        cv.paper(&[f64::NAN, 0.0, 0.0]),
        Err(Error::NonFinite { .. })
    ));
}
