//! The published recipe on demonstration 3, against GPy's run of it.
mod common;

use mrd::cross_view::{factorize_space, ARD_THRESHOLD};
use mrd::file;
use mrd::init::{initialise, Initialisation};
use mrd::matrix::Matrix;
use mrd::model::FixedViews;
use mrd::recipe::TrainConfig;
use mrd::train::{initial_model, train, Trained};

/// GPy's final bound for this recipe (`trained.bound` of the golden file).
const GPY_BOUND: f64 = 9725.441526419065;

fn run(config: &TrainConfig, views: &[Matrix; 2], init: &Initialisation) -> Trained {
    let model = initial_model(config, views, init).unwrap();
    train(config, model, &mut |_| {}).unwrap()
}

/// Shared and WHILL-private dims at the paper's threshold.
fn split(t: &mut Trained) -> (Vec<usize>, Vec<usize>) {
    let a = t.model.input_sensitivity(0).unwrap();
    let b = t.model.input_sensitivity(1).unwrap();
    let norm = |s: &[f64]| {
        let m = s.iter().cloned().fold(0.0, f64::max);
        s.iter()
            .map(|v| format!("{:.3}", v / m))
            .collect::<Vec<_>>()
            .join(" ")
    };
    eprintln!(
        "ARD (max-normalised): joints [{}], WHILL [{}]",
        norm(&a),
        norm(&b)
    );
    let (shared, _, private_b) = factorize_space(&a, &b, ARD_THRESHOLD);
    (shared, private_b)
}

/// The paper's Fig. 5 pattern: dim 0 shared, dim 6 private to the WHILL view. GPy's run also
/// shares dim 1, but only just (its WHILL weight is 0.058 against the 0.05 threshold); the
/// higher bounds reached here explain the WHILL view without it, so dim 1 is not asserted.
fn assert_paper_split((shared, private): (Vec<usize>, Vec<usize>), what: &str) {
    assert!(shared.contains(&0), "{what}: dim 0 not shared ({shared:?})");
    assert!(
        shared.iter().all(|&d| d <= 1),
        "{what}: unexpected shared dims {shared:?}"
    );
    assert_eq!(private, vec![6], "{what}: WHILL-private dims");
}

#[test]
fn recipe_from_gpys_start_reaches_gpys_bound() {
    let g = common::golden();
    let views = common::golden_views(&g);
    let init = Initialisation::from_gpy_json(&g.to_string()).unwrap();
    let config = TrainConfig::default();
    let started = std::time::Instant::now();
    let mut t = run(&config, &views, &init);
    let seconds = started.elapsed().as_secs_f64();
    let evaluations: usize = t.phases.iter().map(|p| p.evaluations).sum();
    for p in &t.phases {
        eprintln!(
            "phase {}: {} evaluations, bound {:.3}, {:?}",
            p.name, p.evaluations, p.bound_after, p.stop
        );
    }
    eprintln!(
        "GPy start: bound {:.3} (GPy {GPY_BOUND:.3}), {evaluations} evaluations, {seconds:.1} s",
        t.bound
    );
    assert!(
        t.bound >= GPY_BOUND - 0.01 * GPY_BOUND.abs(),
        "bound {} < GPy's {GPY_BOUND} - 1%",
        t.bound
    );
    assert_paper_split(split(&mut t), "GPy start");
}

/// With `fixed_views: frozen` the trainer evaluates the recipe as GPy does (paramz holds a
/// view whose kernel and noise are all fixed), so its phases end where GPy's did: the first
/// (both views free) at GPy's bound, the second, where GPy holds the WHILL view, near it
/// (within 25 %). Refreshed, the second phase ends at a bound some 16 times GPy's. The
/// second phase's path is chaotic in the last bits of its linear algebra: it ended 0.1 %
/// from GPy's (160.07) while faer ran AVX2 kernels on AVX-512 CPUs, and 20 % from it
/// (191.54) since faer runs AVX-512 ones there (pulp's `x86-v4`, which the MRD's AVX-512
/// tier needs). The later phases follow other paths (GPy's own runs differ there: 198 or
/// 113 evaluations in the third), so they are reported.
#[test]
fn frozen_views_retrace_gpys_phases() {
    let g = common::golden();
    let views = common::golden_views(&g);
    let init = Initialisation::from_gpy_json(&g.to_string()).unwrap();
    let config = TrainConfig {
        fixed_views: FixedViews::Frozen,
        ..TrainConfig::default()
    };
    let t = run(&config, &views, &init);
    let gpy = g["phases"].as_array().unwrap();
    for (p, q) in t.phases.iter().zip(gpy) {
        eprintln!(
            "phase {}: {} evaluations, bound {:.3} (GPy {} evaluations, {:.3}), {:?}",
            p.name,
            p.evaluations,
            p.bound_after,
            q["evaluations"],
            q["bound_after"].as_f64().unwrap(),
            p.stop
        );
    }
    eprintln!(
        "frozen views from GPy's start: bound {:.3} (GPy {GPY_BOUND:.3})",
        t.bound
    );
    for (k, tol) in [(0, 1e-6), (1, 0.25)] {
        let want = gpy[k]["bound_after"].as_f64().unwrap();
        let got = t.phases[k].bound_after;
        assert!(
            (got - want).abs() <= tol * want.abs(),
            "phase {k}: bound {got} against GPy's {want}"
        );
    }
}

#[test]
fn recipe_from_our_start_several_seeds_and_same_seed_same_model() {
    let g = common::golden();
    let views = common::golden_views(&g);
    let config = TrainConfig::default();
    let train_seed = |seed| {
        let init = initialise(
            &[&views[0], &views[1]],
            &config.latent_blocks,
            config.inducing,
            seed,
        )
        .unwrap();
        run(&config, &views, &init)
    };
    let mut bounds = Vec::new();
    for seed in 0..3 {
        let mut t = train_seed(seed);
        let (shared, private) = split(&mut t);
        eprintln!(
            "seed {seed}: bound {:.3}, shared {shared:?}, WHILL-private {private:?}",
            t.bound
        );
        bounds.push(t.bound);
        assert!(
            t.bound >= GPY_BOUND - 0.01 * GPY_BOUND.abs(),
            "seed {seed}: bound {}",
            t.bound
        );
        assert_paper_split((shared, private), &format!("seed {seed}"));
        if seed == 0 {
            let again = train_seed(0);
            assert_eq!(
                again.model.params(),
                t.model.params(),
                "same seed, different model"
            );
            assert_eq!(
                file::data_hash(&[&views[0], &views[1]]),
                file::data_hash(&[
                    &again.model.params().views[0].y,
                    &again.model.params().views[1].y
                ])
            );
        }
    }
    eprintln!("bounds per seed: {bounds:?}");
}
