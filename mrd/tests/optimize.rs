//! The L-BFGS-B port on standard problems, and scipy's stopping rules.
use mrd::optimize::{
    minimize, minimize_observed, minimize_with, Curvature, LbfgsbOptions, Objective, StopReason,
};

/// Counts evaluations independently of the optimiser's own count.
struct Counted<F> {
    n: usize,
    calls: usize,
    f: F,
}

impl<F: FnMut(&[f64], &mut [f64]) -> f64> Objective for Counted<F> {
    fn dim(&self) -> usize {
        self.n
    }
    fn evaluate(&mut self, x: &[f64], g: &mut [f64]) -> Result<f64, mrd::Error> {
        self.calls += 1;
        Ok((self.f)(x, g))
    }
}

fn counted<F: FnMut(&[f64], &mut [f64]) -> f64>(n: usize, f: F) -> Counted<F> {
    Counted { n, calls: 0, f }
}

/// The extended Rosenbrock function sum_i 100 (x_{i+1} - x_i^2)^2 + (1 - x_i)^2.
fn rosenbrock(x: &[f64], g: &mut [f64]) -> f64 {
    g.iter_mut().for_each(|v| *v = 0.0);
    let mut f = 0.0;
    for i in 0..x.len() - 1 {
        let a = x[i + 1] - x[i] * x[i];
        let b = 1.0 - x[i];
        f += 100.0 * a * a + b * b;
        g[i] += -400.0 * a * x[i] - 2.0 * b;
        g[i + 1] += 200.0 * a;
    }
    f
}

fn tight() -> LbfgsbOptions {
    LbfgsbOptions {
        factr: 10.0,
        pgtol: 1e-10,
        ..LbfgsbOptions::default()
    }
}

#[test]
fn rosenbrock_2d_from_the_classic_start() {
    let mut obj = counted(2, rosenbrock);
    let m = minimize(&mut obj, &[-1.2, 1.0], &tight()).unwrap();
    assert!(m.converged, "{:?}", m.stop);
    assert!(
        (m.x[0] - 1.0).abs() < 1e-6 && (m.x[1] - 1.0).abs() < 1e-6,
        "{:?}",
        m.x
    );
    assert_eq!(m.evaluations, obj.calls);
    // scipy needs about 40-50 evaluations here; a broken line search needs hundreds.
    assert!(m.evaluations < 80, "{} evaluations", m.evaluations);
}

#[test]
fn rosenbrock_nd() {
    for n in [5, 10, 30] {
        let mut obj = counted(n, rosenbrock);
        let x0: Vec<f64> = (0..n)
            .map(|i| if i % 2 == 0 { -1.2 } else { 1.0 })
            .collect();
        let m = minimize(&mut obj, &x0, &tight()).unwrap();
        assert!(m.converged, "n = {n}: {:?}", m.stop);
        assert!(m.f < 1e-10, "n = {n}: f = {}", m.f);
        assert!(
            m.x.iter().all(|v| (v - 1.0).abs() < 1e-4),
            "n = {n}: {:?}",
            m.x
        );
    }
}

#[test]
fn ill_conditioned_quadratic_reaches_its_known_minimum() {
    // f = 0.5 sum_i a_i (x_i - c_i)^2 with a_i from 1 to 1e4.
    let n = 20;
    let a: Vec<f64> = (0..n)
        .map(|i| 10f64.powf(4.0 * i as f64 / (n - 1) as f64))
        .collect();
    let c: Vec<f64> = (0..n).map(|i| (i as f64).sin()).collect();
    let mut obj = counted(n, |x: &[f64], g: &mut [f64]| {
        let mut f = 0.0;
        for i in 0..n {
            let r = x[i] - c[i];
            f += 0.5 * a[i] * r * r;
            g[i] = a[i] * r;
        }
        f
    });
    let m = minimize(&mut obj, &vec![0.0; n], &tight()).unwrap();
    assert!(m.converged);
    for (i, (x, c)) in m.x.iter().zip(&c).enumerate() {
        assert!((x - c).abs() < 1e-6, "x[{i}] = {x} vs {c}");
    }
}

#[test]
fn evaluation_budget_is_checked_between_iterations_like_scipy() {
    for budget in [1, 6, 25] {
        let mut obj = counted(10, rosenbrock);
        let opts = LbfgsbOptions {
            max_evaluations: budget,
            ..LbfgsbOptions::default()
        };
        let m = minimize(&mut obj, &[-1.0; 10], &opts).unwrap();
        assert_eq!(m.stop, StopReason::MaxEvaluations, "budget {budget}");
        assert!(!m.converged);
        assert_eq!(m.evaluations, obj.calls);
        // scipy stops at the first iterate after the count exceeds the budget: at least one
        // over, and never more than one line search (20 evaluations) over.
        assert!(
            m.evaluations > budget && m.evaluations <= budget + 20,
            "{}",
            m.evaluations
        );
    }
}

#[test]
fn iteration_budget_counts_accepted_iterates() {
    let mut obj = counted(2, rosenbrock);
    let opts = LbfgsbOptions {
        max_iterations: 3,
        ..LbfgsbOptions::default()
    };
    let mut seen = Vec::new();
    let m = minimize_observed(&mut obj, &[-1.2, 1.0], &opts, &mut |it| {
        seen.push(it.iteration)
    })
    .unwrap();
    assert_eq!(m.stop, StopReason::MaxIterations);
    assert_eq!(m.iterations, 3);
    assert_eq!(seen, vec![1, 2, 3]);
}

#[test]
fn pgtol_stops_at_a_stationary_start_without_iterating() {
    let mut obj = counted(3, |x: &[f64], g: &mut [f64]| {
        g.copy_from_slice(x);
        0.5 * x.iter().map(|v| v * v).sum::<f64>()
    });
    let m = minimize(&mut obj, &[0.0, 0.0, 1e-7], &LbfgsbOptions::default()).unwrap();
    assert_eq!(m.stop, StopReason::ProjectedGradient);
    assert_eq!((m.evaluations, m.iterations), (1, 0));
}

#[test]
fn factr_stops_on_small_relative_reduction() {
    // A loose factr stops Rosenbrock early on the relative-reduction rule, a tight one does not.
    let loose = LbfgsbOptions {
        factr: 1e12,
        pgtol: 0.0,
        ..LbfgsbOptions::default()
    };
    let mut obj = counted(2, rosenbrock);
    let m = minimize(&mut obj, &[-1.2, 1.0], &loose).unwrap();
    assert_eq!(m.stop, StopReason::RelativeReduction);
    let mut obj = counted(2, rosenbrock);
    let full = minimize(&mut obj, &[-1.2, 1.0], &tight()).unwrap();
    assert!(full.evaluations > m.evaluations);
}

#[test]
fn first_step_has_length_one_over_gradient_norm() {
    // On f = 0.5 ||x||^2 from x0 the first trial is x0 - g/||g||, at distance 1 from x0.
    let mut trials: Vec<Vec<f64>> = Vec::new();
    let mut obj = counted(2, |x: &[f64], g: &mut [f64]| {
        trials.push(x.to_vec());
        g.copy_from_slice(x);
        0.5 * (x[0] * x[0] + x[1] * x[1])
    });
    minimize(&mut obj, &[30.0, 40.0], &LbfgsbOptions::default()).unwrap();
    let step = ((trials[1][0] - 30.0).powi(2) + (trials[1][1] - 40.0).powi(2)).sqrt();
    assert!((step - 1.0).abs() < 1e-12, "first step {step}");
}

#[test]
fn non_finite_trials_are_stepped_back_from() {
    // f = -log(1 - x^2)-like barrier: NaN outside (-1, 1); the minimum is at 0.
    let mut obj = counted(1, |x: &[f64], g: &mut [f64]| {
        let t = 1.0 - x[0] * x[0];
        g[0] = 2.0 * x[0] / t;
        if t > 0.0 {
            -t.ln()
        } else {
            f64::NAN
        }
    });
    let m = minimize(&mut obj, &[0.9], &tight()).unwrap();
    assert!(m.x[0].abs() < 1e-6, "{:?} {:?}", m.x, m.stop);
}

#[test]
fn wrong_dimension_is_refused() {
    let mut obj = counted(2, rosenbrock);
    let err = minimize(&mut obj, &[1.0], &LbfgsbOptions::default()).unwrap_err();
    assert!(err.to_string().contains("2 variables"), "{err}");
}

/// scipy 1.12 `fmin_l_bfgs_b` on Rosenbrock (run once in the bench venv): final f, iterations,
/// evaluations and stop reason. The same algorithm must take the same path on a problem this
/// small, so the counts are compared exactly.
#[test]
fn rosenbrock_follows_scipys_path() {
    let cases: [(usize, LbfgsbOptions, f64, usize, usize, StopReason); 6] = [
        (
            2,
            LbfgsbOptions::default(),
            2.807649984620223e-12,
            36,
            44,
            StopReason::RelativeReduction,
        ),
        (
            2,
            tight(),
            3.040318831811668e-22,
            38,
            46,
            StopReason::RelativeReduction,
        ),
        (
            2,
            LbfgsbOptions::gpy(25),
            0.33241265291410904,
            21,
            27,
            StopReason::MaxEvaluations,
        ),
        (
            10,
            LbfgsbOptions::default(),
            3.219309193338883e-10,
            68,
            80,
            StopReason::RelativeReduction,
        ),
        (
            10,
            tight(),
            1.488109514172119e-16,
            74,
            87,
            StopReason::RelativeReduction,
        ),
        (
            10,
            LbfgsbOptions::gpy(25),
            6.715850897734923,
            23,
            27,
            StopReason::MaxEvaluations,
        ),
    ];
    for (n, opts, f, iterations, evaluations, stop) in cases {
        let x0 = if n == 2 {
            vec![-1.2, 1.0]
        } else {
            vec![-1.0; n]
        };
        let m = minimize(&mut counted(n, rosenbrock), &x0, &opts).unwrap();
        let got = (m.iterations, m.evaluations, m.stop);
        assert_eq!(got, (iterations, evaluations, stop), "n = {n}, {opts:?}");
        // Rounding differs (two-loop recursion vs the compact form), which shows only in the
        // last digits of f values near zero.
        let close = (m.f - f).abs() <= 1e-3 * f.abs() + 1e-15;
        assert!(close, "n = {n}: f = {} vs scipy {f}", m.f);
    }
}

/// An ill-conditioned quadratic `0.5 sum_i a_i (x_i - c_i)^2` (a from 1 to 1e6) whose centre
/// moves a little from one problem to the next, as a streamed latent point's optimum does.
fn drifting_quadratic(n: usize, shift: f64) -> impl FnMut(&[f64], &mut [f64]) -> f64 {
    let a: Vec<f64> = (0..n)
        .map(|i| 10f64.powf(6.0 * i as f64 / (n - 1) as f64))
        .collect();
    let c: Vec<f64> = (0..n).map(|i| (i as f64).sin() + shift).collect();
    move |x: &[f64], g: &mut [f64]| {
        let mut f = 0.0;
        for i in 0..n {
            let r = x[i] - c[i];
            f += 0.5 * a[i] * r * r;
            g[i] = a[i] * r;
        }
        f
    }
}

#[test]
fn a_carried_dense_estimate_solves_a_stream_of_nearby_problems_in_fewer_evaluations() {
    let (n, opts) = (16, LbfgsbOptions::default());
    let (mut fresh, mut carried) = (0, 0);
    let mut curvature = Curvature::dense();
    let (mut x_fresh, mut x_carried) = (vec![0.0; n], vec![0.0; n]);
    for k in 0..30 {
        let shift = 1e-3 * k as f64;
        let mut obj = counted(n, drifting_quadratic(n, shift));
        let m = minimize(&mut obj, &x_fresh, &opts).unwrap();
        assert!(m.converged, "problem {k}, fresh: {:?}", m.stop);
        (fresh, x_fresh) = (fresh + m.evaluations, m.x);
        let mut obj = counted(n, drifting_quadratic(n, shift));
        let m = minimize_with(&mut obj, &x_carried, &opts, &mut curvature, &mut |_| {}).unwrap();
        assert!(m.converged, "problem {k}, carried: {:?}", m.stop);
        assert_eq!(m.evaluations, obj.calls);
        // Both stop on the same relative-reduction rule, so both are at the optimum to
        // within what that rule allows.
        let mut g = vec![0.0; n];
        let f_opt = drifting_quadratic(n, shift)(&x_fresh, &mut g).max(m.f);
        assert!(
            m.f <= f_opt + 1e-6,
            "problem {k}: f {} vs fresh {f_opt}",
            m.f
        );
        (carried, x_carried) = (carried + m.evaluations, m.x);
    }
    assert!(
        2 * carried < fresh,
        "carried estimate: {carried} evaluations, fresh starts: {fresh}"
    );
}

#[test]
fn a_limited_estimate_carried_over_is_used_and_an_empty_one_is_scipys_run() {
    let opts = tight();
    let x0 = [-1.2, 1.0];
    let mut obj = counted(2, rosenbrock);
    let plain = minimize(&mut obj, &x0, &opts).unwrap();
    let mut curvature = Curvature::new(opts.memory);
    let mut obj = counted(2, rosenbrock);
    let first = minimize_with(&mut obj, &x0, &opts, &mut curvature, &mut |_| {}).unwrap();
    assert_eq!(
        (first.x.clone(), first.evaluations),
        (plain.x, plain.evaluations)
    );
    assert!(!curvature.is_empty());
    // Restarting at the optimum with its curvature: nothing left to do.
    let mut obj = counted(2, rosenbrock);
    let again = minimize_with(&mut obj, &first.x, &opts, &mut curvature, &mut |_| {}).unwrap();
    assert!(again.converged && again.evaluations <= 3, "{again:?}");
    // An estimate from a run with other settings is not used: the run is scipy's again.
    let mut obj = counted(2, rosenbrock);
    let other = LbfgsbOptions { memory: 3, ..opts };
    let mut plain_obj = counted(2, rosenbrock);
    let plain = minimize(&mut plain_obj, &x0, &other).unwrap();
    let fresh = minimize_with(&mut obj, &x0, &other, &mut curvature, &mut |_| {}).unwrap();
    assert_eq!((fresh.x, fresh.evaluations), (plain.x, plain.evaluations));
}
