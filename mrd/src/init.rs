//! GPy's default MRD initialisation (`MRD.__init__` with `initx="PCA_single"`,
//! `initz="permute"`), seedable.
//!
//! In GPy's RNG order: for each view, `initialize_latent("PCA", q_v, Y_v)` (which draws an
//! N x q_v standard normal first, then overwrites it with the PCA projections of the
//! column-standardised view); the global standardisation of X; Z = the first M rows of a
//! random permutation of X's rows; S ~ U(0, 0.1) (GPy's further per-view U(0, 0.1) draws,
//! which it discards, are skipped: they only advance numpy's stream). Every view's kernel starts at variance 1
//! and lengthscale `1 / fracs`, fracs being the concatenation of all blocks' PCA eigenvalue
//! fractions, each block divided by its own largest. numpy's Mersenne-Twister streams cannot
//! be reproduced, so the same seed gives the same model here but not GPy's; for a GPy-equal
//! start, load GPy's exported `init` with [`Initialisation::from_gpy_json`].
use faer::Side;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::Deserialize;

use crate::error::{Error, Result};
use crate::matrix::Matrix;

/// The starting point of a training run: q(X), Z, and each view's RBF lengthscales
/// (the variances start at 1 and the noise is set by the recipe).
#[derive(Debug, Clone, PartialEq)]
pub struct Initialisation {
    /// N x Q latent means.
    pub mu: Matrix,
    /// N x Q latent variances.
    pub s: Matrix,
    /// M x Q inducing inputs.
    pub z: Matrix,
    /// Q lengthscales, the same for every view (as GPy does).
    pub lengthscale: Vec<f64>,
}

/// GPy's PCA initialisation of the latent space: view v (in order) fills the next
/// `blocks[v]` latent dimensions. `num_inducing` rows of the result become Z.
pub fn initialise(
    views: &[&Matrix],
    blocks: &[usize],
    num_inducing: usize,
    seed: u64,
) -> Result<Initialisation> {
    if views.is_empty() || views.len() != blocks.len() {
        return Err(Error::Empty(
            "initialisation needs one latent block per view",
        ));
    }
    let n = views[0].rows();
    let q: usize = blocks.iter().sum();
    if q == 0 {
        return Err(Error::Empty(
            "initialisation needs at least one latent dimension",
        ));
    }
    if n < num_inducing {
        return Err(Error::TooFewRows {
            rows: n,
            inducing: num_inducing,
        });
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut x = Matrix::zeros(n, q);
    let mut fracs = Vec::with_capacity(q);
    let mut first = 0;
    for (v, (y, &width)) in views.iter().zip(blocks).enumerate() {
        if y.rows() != n {
            return Err(Error::RowMismatch {
                view: v,
                rows: y.rows(),
                expected: n,
            });
        }
        let (xr, f) = pca_latent(y, width, &mut rng)?;
        for i in 0..n {
            x.row_mut(i)[first..first + width].copy_from_slice(xr.row(i));
        }
        fracs.extend(f);
        first += width;
    }
    standardise_globally(&mut x);

    let mut order: Vec<usize> = (0..n).collect();
    order.shuffle(&mut rng);
    let z_rows: Vec<Vec<f64>> = order[..num_inducing]
        .iter()
        .map(|&i| x.row(i).to_vec())
        .collect();
    let z = Matrix::from_rows(&z_rows)?;
    let s_data: Vec<f64> = (0..n * q).map(|_| rng.random_range(0.0..0.1)).collect();
    let s = Matrix::new(n, q, s_data)?;
    let lengthscale = fracs.iter().map(|f| 1.0 / f).collect();
    Ok(Initialisation {
        mu: x,
        s,
        z,
        lengthscale,
    })
}

/// `GPy.util.initialization.initialize_latent("PCA", q, Y)`: column-standardised PCA
/// projections onto the top `q` eigenvectors of Yc'Yc, each column then standardised, and the
/// eigenvalue fractions divided by the largest.
fn pca_latent(y: &Matrix, q: usize, rng: &mut ChaCha8Rng) -> Result<(Matrix, Vec<f64>)> {
    let (n, d) = (y.rows(), y.cols());
    // GPy draws the random fill first even when PCA overwrites all of it.
    let mut xr = Matrix::new(
        n,
        q,
        (0..n * q).map(|_| rng.sample(StandardNormal)).collect(),
    )?;
    if q > d.min(n) {
        // GPy fails here too (its RBF asserts "Bad number of lengthscales").
        return Err(Error::Shape {
            what: "PCA block (latent dims from a view of this width)".into(),
            expected_rows: n,
            expected_cols: d.min(n),
            rows: n,
            cols: q,
        });
    }
    let mut yc = y.to_faer();
    for j in 0..d {
        let mean = (0..n).map(|i| yc[(i, j)]).sum::<f64>() / n as f64;
        let var = (0..n).map(|i| (yc[(i, j)] - mean).powi(2)).sum::<f64>() / n as f64;
        let std = if var > 0.0 { var.sqrt() } else { 1e-30 };
        for i in 0..n {
            yc[(i, j)] = (yc[(i, j)] - mean) / std;
        }
    }
    // Yc'Yc is D x D; GPy switches to the N x N Gram matrix when N < D, which gives the same
    // eigenvalues and projections, so one branch suffices here.
    let cov = yc.transpose() * &yc;
    let eig = cov
        .self_adjoint_eigen(Side::Lower)
        .map_err(|_| Error::NotPositiveDefinite {
            what: "the PCA covariance (eigendecomposition failed)",
        })?;
    // faer sorts eigenvalues ascending; GPy uses descending order.
    let values: Vec<f64> = (0..d).rev().map(|k| eig.S()[k]).collect();
    let total: f64 = values.iter().sum();
    let proj = &yc * eig.U();
    for i in 0..n {
        for k in 0..q {
            xr.row_mut(i)[k] = proj[(i, d - 1 - k)];
        }
    }
    standardise_columns(&mut xr);
    // Eigenvalues at rounding level can come out zero or negative; GPy's then are ~1e-16 of the
    // largest (lengthscale ~4e15 in the HSI2020 recipe). Flooring at eps keeps the lengthscale
    // finite and positive, which is all that dim needs: it starts switched off.
    let top = values[0] / total;
    let fracs = values[..q]
        .iter()
        .map(|v| (v / total / top).max(f64::EPSILON))
        .collect();
    Ok((xr, fracs))
}

fn standardise_columns(x: &mut Matrix) {
    let (n, q) = (x.rows(), x.cols());
    for j in 0..q {
        let mean = (0..n).map(|i| x.get(i, j)).sum::<f64>() / n as f64;
        let std = ((0..n).map(|i| (x.get(i, j) - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
        for i in 0..n {
            x.row_mut(i)[j] = (x.get(i, j) - mean) / std;
        }
    }
}

/// `X -= X.mean(); X /= X.std()` over all entries (MRD does this after the per-view PCA).
fn standardise_globally(x: &mut Matrix) {
    let len = x.data().len() as f64;
    let mean = x.data().iter().sum::<f64>() / len;
    let std = (x.data().iter().map(|v| (v - mean).powi(2)).sum::<f64>() / len).sqrt();
    x.data_mut().iter_mut().for_each(|v| *v = (*v - mean) / std);
}

/// The `init` object of the GPy golden files (`mu`, `S`, `Z` as arrays of rows, `lengthscale`).
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct GpyInit {
    mu: Vec<Vec<f64>>,
    #[serde(rename = "S")]
    s: Vec<Vec<f64>>,
    #[serde(rename = "Z")]
    z: Vec<Vec<f64>>,
    lengthscale: Vec<f64>,
}

impl Initialisation {
    /// Reads GPy's exported start from JSON: either the `init` object itself or a whole golden
    /// file that has one under the key `init`.
    pub fn from_gpy_json(json: &str) -> Result<Self> {
        let value: serde_json::Value =
            serde_json::from_str(json).map_err(|e| Error::InitJson(e.to_string()))?;
        let init = value.get("init").cloned().unwrap_or(value);
        let g: GpyInit =
            serde_json::from_value(init).map_err(|e| Error::InitJson(e.to_string()))?;
        let out = Self {
            mu: Matrix::from_rows(&g.mu)?,
            s: Matrix::from_rows(&g.s)?,
            z: Matrix::from_rows(&g.z)?,
            lengthscale: g.lengthscale,
        };
        let q = out.lengthscale.len();
        out.mu.check_shape("init mu", out.mu.rows(), q)?;
        out.s.check_shape("init S", out.mu.rows(), q)?;
        out.z.check_shape("init Z", out.z.rows(), q)?;
        Ok(out)
    }
}
