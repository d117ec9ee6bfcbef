//! RBF-ARD kernel (GPy `kern.RBF(Q, ARD=True)`): values and the gradients VarDTC chains into.
//!
//! `k(x, x') = sf2 * exp(-0.5 * sum_q (x_q - x'_q)^2 / l_q^2)`. Distances are formed from the
//! coordinate differences (GPy expands `|x|^2 + |x'|^2 - 2 x.x'` and clips at 0); the direct
//! form is at least as accurate and agrees to rounding.
use faer::{Mat, MatRef};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::exp::exp_slice;
use crate::matrix::{add_into, Matrix};

/// `sum_q (x_q - x2_q)^2 / l_q^2`.
fn scaled_sq_dist(inv_l2: &[f64], x: &[f64], x2: &[f64]) -> f64 {
    x.iter()
        .zip(x2)
        .zip(inv_l2)
        .map(|((a, b), w)| (a - b) * (a - b) * w)
        .sum()
}

/// Signal variance and one lengthscale per latent dimension.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Rbf {
    pub variance: f64,
    pub lengthscale: Vec<f64>,
}

/// Gradient of a scalar with respect to the kernel's parameters (natural space).
#[derive(Clone, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct RbfGradient {
    pub variance: f64,
    pub lengthscale: Vec<f64>,
}

impl RbfGradient {
    pub fn zeros(q: usize) -> Self {
        Self {
            variance: 0.0,
            lengthscale: vec![0.0; q],
        }
    }

    /// Adds another gradient (fixed order keeps sums reproducible).
    pub fn add(&mut self, other: &RbfGradient) {
        self.variance += other.variance;
        for (a, b) in self.lengthscale.iter_mut().zip(&other.lengthscale) {
            *a += b;
        }
    }
}

impl Rbf {
    /// Checks that the variance and every lengthscale are positive and finite.
    pub fn new(variance: f64, lengthscale: Vec<f64>) -> Result<Self> {
        let k = Self {
            variance,
            lengthscale,
        };
        k.validate()?;
        Ok(k)
    }

    pub fn validate(&self) -> Result<()> {
        if self.lengthscale.is_empty() {
            return Err(Error::Empty("a kernel needs at least one lengthscale"));
        }
        let bad = |what: String, value: f64| Err(Error::NotPositive { what, value });
        if !(self.variance > 0.0 && self.variance.is_finite()) {
            return bad("kernel variance".into(), self.variance);
        }
        for (q, &l) in self.lengthscale.iter().enumerate() {
            if !(l > 0.0 && l.is_finite()) {
                return bad(format!("lengthscale {q}"), l);
            }
        }
        Ok(())
    }

    /// Number of input dimensions Q.
    pub fn input_dim(&self) -> usize {
        self.lengthscale.len()
    }

    /// `1 / l_q^2`, the factor every formula uses.
    pub fn inv_l2(&self) -> Vec<f64> {
        self.lengthscale.iter().map(|l| 1.0 / (l * l)).collect()
    }

    /// GPy's `input_sensitivity()`: `sf2 / l_q^2` (the ARD weight including the variance).
    pub fn input_sensitivity(&self) -> Vec<f64> {
        self.inv_l2().iter().map(|w| self.variance * w).collect()
    }

    /// `k(x, x2)` for two points given as slices of length Q.
    pub fn k_point(&self, inv_l2: &[f64], x: &[f64], x2: &[f64]) -> f64 {
        self.variance * (-0.5 * scaled_sq_dist(inv_l2, x, x2)).exp()
    }

    /// Cross covariance `K(X, X2)` (`X.rows() x X2.rows()`).
    pub fn k(&self, x: &Matrix, x2: &Matrix) -> Mat<f64> {
        let w = self.inv_l2();
        Mat::from_fn(x.rows(), x2.rows(), |i, j| {
            self.k_point(&w, x.row(i), x2.row(j))
        })
    }

    /// `K(Z, Z)` without jitter, exactly symmetric with `sf2` on the diagonal.
    ///
    /// The exponents of the strict lower triangle go through one vectorised `exp`
    /// ([`exp_slice`]): it is recomputed for every view on every evaluation, and libm's `exp`
    /// takes its slow underflow path for every pair of far-apart inducing points. Below
    /// `exp(-708)` an entry is ~3e-308 instead of 0, which no sum with the jitter can see.
    pub fn k_sym(&self, z: &Matrix) -> Mat<f64> {
        let w = self.inv_l2();
        let m = z.rows();
        let mut e = Vec::with_capacity(m * m.saturating_sub(1) / 2);
        for i in 0..m {
            for j in 0..i {
                e.push(-0.5 * scaled_sq_dist(&w, z.row(i), z.row(j)));
            }
        }
        exp_slice(&mut e);
        let mut k = Mat::zeros(m, m);
        let mut e = e.into_iter();
        for i in 0..m {
            k[(i, i)] = self.variance;
            for j in 0..i {
                let v = self.variance * e.next().expect("one exponent per pair");
                k[(i, j)] = v;
                k[(j, i)] = v;
            }
        }
        k
    }

    /// Chain rule of `dL_dK` (symmetric, M x M) through `K = K(Z, Z)` (passed in, no jitter):
    /// GPy's `update_gradients_full` + `gradients_X`. Adds into `grad` and `dz` (M x Q).
    pub fn accumulate_kzz_gradients(
        &self,
        dl_dk: MatRef<'_, f64>,
        k: MatRef<'_, f64>,
        z: &Matrix,
        grad: &mut RbfGradient,
        dz: &mut [f64],
    ) {
        let w = self.inv_l2();
        let (m, q) = (z.rows(), z.cols());
        // With G = dL_dK .* K and S = G + G', both gradients need per row i only
        // `u_i = sum_j S_ij (z_i - z_j) = z_i sum_j S_ij - (S Z)_i`, and
        // `sum_ij G_ij (z_i - z_j)^2 = sum_i z_i' u_i`: one M x M x Q product instead of a
        // difference per pair and dim. Only differences of Z enter K, so Z is centred first
        // and those sums do not cancel large terms.
        let mut centre = vec![0.0; q];
        for row in z.data().chunks_exact(q) {
            add_into(&mut centre, row);
        }
        centre.iter_mut().for_each(|c| *c /= m as f64);
        let zc: Vec<f64> = z
            .data()
            .chunks_exact(q)
            .flat_map(|row| row.iter().zip(&centre).map(|(v, c)| v - c))
            .collect();
        let g = |i: usize, j: usize| dl_dk[(i, j)] * k[(i, j)];
        let mut sum_g = 0.0;
        let mut sz = vec![0.0; q];
        for (i, (zi, dzi)) in zc.chunks_exact(q).zip(dz.chunks_exact_mut(q)).enumerate() {
            let mut rs = 0.0;
            sz.fill(0.0);
            for (j, zj) in zc.chunks_exact(q).enumerate() {
                let gij = g(i, j);
                sum_g += gij;
                let s = gij + g(j, i);
                rs += s;
                for (v, &zv) in sz.iter_mut().zip(zj) {
                    *v += s * zv;
                }
            }
            for d in 0..q {
                let u = zi[d] * rs - sz[d];
                dzi[d] -= u * w[d];
                grad.lengthscale[d] += zi[d] * u * w[d] / self.lengthscale[d];
            }
        }
        grad.variance += sum_g / self.variance;
    }
}
