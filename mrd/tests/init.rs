//! GPy's PCA initialisation: deterministic parts equal GPy's, random parts seeded.
mod common;

use mrd::init::{initialise, Initialisation};

#[test]
fn pca_means_equal_gpys_up_to_column_sign() {
    let g = common::golden();
    let [y0, y1] = common::golden_views(&g);
    let ours = initialise(&[&y0, &y1], &[6, 2], 100, 0).unwrap();
    let gpy = Initialisation::from_gpy_json(&g.to_string()).unwrap();
    // Dims 0-6 are well-determined principal components; dim 7 of the WHILL view is noise
    // (its eigenvalue is at rounding level) so only its scale is compared.
    for q in 0..7 {
        let dot: f64 = (0..200).map(|i| ours.mu.get(i, q) * gpy.mu.get(i, q)).sum();
        let sign = dot.signum();
        let err = (0..200)
            .map(|i| (ours.mu.get(i, q) - sign * gpy.mu.get(i, q)).abs())
            .fold(0.0, f64::max);
        assert!(err < 1e-6, "dim {q}: max difference {err}");
    }
    for q in 0..6 {
        let rel = (ours.lengthscale[q] - gpy.lengthscale[q]).abs() / gpy.lengthscale[q];
        assert!(
            rel < 1e-6,
            "lengthscale {q}: {} vs {}",
            ours.lengthscale[q],
            gpy.lengthscale[q]
        );
    }
    assert_eq!(ours.lengthscale[6], 1.0);
    assert!(
        ours.lengthscale[7] > 1e6,
        "the noise dim starts switched off: {}",
        ours.lengthscale[7]
    );
}

#[test]
fn z_are_distinct_rows_of_mu_and_s_is_uniform() {
    let g = common::golden();
    let [y0, y1] = common::golden_views(&g);
    let init = initialise(&[&y0, &y1], &[6, 2], 100, 7).unwrap();
    let mut rows: Vec<usize> = (0..100)
        .map(|m| {
            (0..200)
                .find(|&i| init.mu.row(i) == init.z.row(m))
                .expect("Z row is a row of mu")
        })
        .collect();
    rows.sort_unstable();
    rows.dedup();
    assert_eq!(rows.len(), 100);
    assert!(init.s.data().iter().all(|&s| (0.0..0.1).contains(&s)));
    let mean = init.s.data().iter().sum::<f64>() / 1600.0;
    assert!((mean - 0.05).abs() < 0.005, "mean of S {mean}");
}

#[test]
fn same_seed_same_start_other_seed_other_start() {
    let g = common::golden();
    let [y0, y1] = common::golden_views(&g);
    let a = initialise(&[&y0, &y1], &[6, 2], 100, 3).unwrap();
    let b = initialise(&[&y0, &y1], &[6, 2], 100, 3).unwrap();
    let c = initialise(&[&y0, &y1], &[6, 2], 100, 4).unwrap();
    assert_eq!(a, b);
    assert_ne!(a.z, c.z);
}

#[test]
fn too_few_rows_and_too_wide_blocks_are_refused() {
    let g = common::golden();
    let [y0, y1] = common::golden_views(&g);
    let err = initialise(&[&y0, &y1], &[6, 2], 201, 0).unwrap_err();
    assert!(
        err.to_string()
            .contains("fewer than the 201 inducing points"),
        "{err}"
    );
    let err = initialise(&[&y0, &y1], &[6, 6], 100, 0).unwrap_err();
    assert!(err.to_string().contains("PCA block"), "{err}");
}
