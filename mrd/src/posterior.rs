//! A view's posterior (the Woodbury terms of VarDTC) and prediction from it: GPy's
//! `_raw_predict` plus the Gaussian likelihood's noise, `full_cov=False` (spec 4). Certain
//! inputs give one variance column shared by all outputs ([`Posterior::predict`]),
//! uncertain inputs one per output ([`Posterior::predict_uncertain`]).
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::kern::Rbf;
use crate::matrix::{check_finite, check_len, Matrix};
use crate::psi::{pairs, psi1_row, psi2_packed, FlushSubnormals, Psi2Scratch, PsiPrep};

/// Predictive variances are clipped below at this (GPy `_raw_predict`).
const VAR_FLOOR: f64 = 1e-15;

/// What prediction from one view needs: kernel, noise, Z and the Woodbury terms.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Posterior {
    pub kernel: Rbf,
    pub noise_variance: f64,
    /// Inducing inputs (M x Q).
    pub z: Matrix,
    /// `inv(Kmm + beta psi2) psi1' beta Y` (M x D).
    pub woodbury_vector: Matrix,
    /// `inv(Kmm) - inv(Kmm + beta psi2)` (M x M).
    pub woodbury_inv: Matrix,
}

/// Predictive mean (N* x D) and variance (N* x 1 for certain inputs, N* x D for uncertain).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Prediction {
    pub mean: Matrix,
    pub variance: Matrix,
}

impl Posterior {
    pub fn output_dim(&self) -> usize {
        self.woodbury_vector.cols()
    }

    pub fn input_dim(&self) -> usize {
        self.z.cols()
    }

    fn check_point(&self, x: &[f64]) -> Result<()> {
        check_len("latent point", x.len(), self.input_dim())?;
        check_finite("latent point", x)
    }

    /// `kx[m] = k(z_m, x)`.
    fn kx(&self, inv_l2: &[f64], x: &[f64], kx: &mut [f64]) {
        for (m, k) in kx.iter_mut().enumerate() {
            *k = self.kernel.k_point(inv_l2, self.z.row(m), x);
        }
    }

    /// Predictive mean at one certain latent point into `out` (length D): `k(x, Z) wv`.
    pub fn predict_mean_into(&self, x: &[f64], out: &mut [f64]) -> Result<()> {
        self.check_point(x)?;
        check_len("prediction output", out.len(), self.output_dim())?;
        let mut kx = vec![0.0; self.z.rows()];
        self.kx(&self.kernel.inv_l2(), x, &mut kx);
        self.mean_from(&kx, out);
        Ok(())
    }

    fn mean_from(&self, weights: &[f64], out: &mut [f64]) {
        out.fill(0.0);
        for (m, &w) in weights.iter().enumerate() {
            for (o, &v) in out.iter_mut().zip(self.woodbury_vector.row(m)) {
                *o += w * v;
            }
        }
    }

    /// Means at a sequence of certain latent points (decoding a latent trajectory).
    pub fn decode(&self, latents: &Matrix) -> Result<Matrix> {
        let mut out = Matrix::zeros(latents.rows(), self.output_dim());
        for i in 0..latents.rows() {
            self.predict_mean_into(latents.row(i), out.row_mut(i))?;
        }
        Ok(out)
    }

    /// Prediction at certain inputs (GPy `predict(Xnew)`), variance one column shared by all
    /// outputs; `include_noise` adds the Gaussian noise as `GP.predict` does.
    pub fn predict(&self, x: &Matrix, include_noise: bool) -> Result<Prediction> {
        let m = self.z.rows();
        let inv_l2 = self.kernel.inv_l2();
        let mut mean = Matrix::zeros(x.rows(), self.output_dim());
        let mut variance = Matrix::zeros(x.rows(), 1);
        let mut kx = vec![0.0; m];
        for i in 0..x.rows() {
            self.check_point(x.row(i))?;
            self.kx(&inv_l2, x.row(i), &mut kx);
            self.mean_from(&kx, mean.row_mut(i));
            let quad: f64 = (0..m)
                .map(|a| {
                    kx[a]
                        * self
                            .woodbury_inv
                            .row(a)
                            .iter()
                            .zip(&kx)
                            .map(|(w, k)| w * k)
                            .sum::<f64>()
                })
                .sum();
            let var = (self.kernel.variance - quad).max(VAR_FLOOR);
            variance.row_mut(i)[0] = var
                + if include_noise {
                    self.noise_variance
                } else {
                    0.0
                };
        }
        Ok(Prediction { mean, variance })
    }

    /// Prediction at uncertain inputs q(x*) = N(mu, diag S) (GPy `predict(NormalPosterior)`),
    /// variance per output.
    pub fn predict_uncertain(
        &self,
        mu: &Matrix,
        s: &Matrix,
        include_noise: bool,
    ) -> Result<Prediction> {
        s.check_shape("uncertain input variance", mu.rows(), mu.cols())?;
        let (m, d) = (self.z.rows(), self.output_dim());
        let prep = PsiPrep::new(&self.kernel, &self.z);
        let mut scratch = Psi2Scratch::new(1, m, self.input_dim());
        let mut block = vec![0.0; prep.num_pairs()];
        let mut psi1 = vec![0.0; m];
        let mut psi2_wv = vec![0.0; d];
        let mut mean = Matrix::zeros(mu.rows(), d);
        let mut variance = Matrix::zeros(mu.rows(), d);
        let _flush = FlushSubnormals::new();
        for i in 0..mu.rows() {
            let (mu_i, s_i) = (mu.row(i), s.row(i));
            self.check_point(mu_i)?;
            if s_i.iter().any(|&v| !(v > 0.0 && v.is_finite())) {
                return Err(Error::NotPositive {
                    what: "uncertain input variance".into(),
                    value: f64::NAN,
                });
            }
            psi1_row(&prep, mu_i, s_i, &mut psi1);
            psi2_packed(&prep, mu_i, s_i, &mut scratch, &mut block, None);
            self.mean_from(&psi1, mean.row_mut(i));
            // sum_{m,m'} psi2n[m,m'] wv[m,d] wv[m',d] and sum psi2n .* Winv, each off-diagonal
            // pair standing for both of its entries.
            psi2_wv.fill(0.0);
            let mut tr = 0.0;
            for ((a, b), &p) in pairs(m).zip(&block) {
                let winv = &self.woodbury_inv;
                let (w, wi) = if a == b {
                    (p, winv.get(a, a))
                } else {
                    (2.0 * p, winv.get(a, b) + winv.get(b, a))
                };
                tr += p * wi;
                for ((acc, &x), &y) in psi2_wv
                    .iter_mut()
                    .zip(self.woodbury_vector.row(a))
                    .zip(self.woodbury_vector.row(b))
                {
                    *acc += w * x * y;
                }
            }
            let noise = if include_noise {
                self.noise_variance
            } else {
                0.0
            };
            let mean_i = mean.row(i).to_vec();
            for ((v, &q2), &mn) in variance.row_mut(i).iter_mut().zip(&psi2_wv).zip(&mean_i) {
                *v = (q2 - mn * mn + self.kernel.variance - tr).max(VAR_FLOOR) + noise;
            }
        }
        Ok(Prediction { mean, variance })
    }
}

impl Posterior {
    /// Prediction along a latent trajectory, from no other view: the HSI2020 paper's
    /// "prediction from the latent space", which it compares with prediction from the joints.
    /// `trajectory` (T x Q) holds latent points at evenly spaced normalised times 0..1 (a
    /// played trajectory's steps); each of `times` (normalised, clamped into 0..1) is predicted
    /// at the trajectory's point there, interpolated linearly between steps, as
    /// [`Posterior::predict`] does.
    pub fn predict_along(
        &self,
        trajectory: &Matrix,
        times: &[f64],
        include_noise: bool,
    ) -> Result<Prediction> {
        let last = trajectory
            .rows()
            .checked_sub(1)
            .ok_or(Error::Empty("a latent trajectory needs at least one point"))?;
        check_finite("trajectory times", times)?;
        let mut x = Matrix::zeros(times.len(), trajectory.cols());
        for (i, &t) in times.iter().enumerate() {
            let pos = t.clamp(0.0, 1.0) * last as f64;
            let k = (pos.floor() as usize).min(last.saturating_sub(1));
            let w = pos - k as f64;
            let (a, b) = (trajectory.row(k), trajectory.row((k + 1).min(last)));
            for ((o, &va), &vb) in x.row_mut(i).iter_mut().zip(a).zip(b) {
                *o = va + w * (vb - va);
            }
        }
        self.predict(&x, include_noise)
    }
}

#[cfg(test)]
mod predict_along_tests {
    use super::*;

    /// A 1-D posterior with two inducing points, enough to tell points apart.
    fn posterior() -> Posterior {
        Posterior {
            kernel: Rbf {
                variance: 2.0,
                lengthscale: vec![0.7],
            },
            noise_variance: 0.1,
            z: Matrix::new(2, 1, vec![-1.0, 1.0]).unwrap(),
            woodbury_vector: Matrix::new(2, 1, vec![0.5, -1.5]).unwrap(),
            woodbury_inv: Matrix::new(2, 2, vec![0.3, 0.1, 0.1, 0.4]).unwrap(),
        }
    }

    #[test]
    fn steps_predict_as_their_points_and_times_between_them_interpolate_the_latent() {
        let p = posterior();
        let trajectory = Matrix::new(3, 1, vec![-1.0, 0.0, 2.0]).unwrap();
        let along = p
            .predict_along(&trajectory, &[0.0, 0.5, 1.0, 0.75, 7.0], true)
            .unwrap();
        let at = Matrix::new(5, 1, vec![-1.0, 0.0, 2.0, 1.0, 2.0]).unwrap();
        assert_eq!(along, p.predict(&at, true).unwrap());
        assert!(matches!(
            p.predict_along(&Matrix::zeros(0, 1), &[0.5], true),
            Err(Error::Empty(_))
        ));
    }
}
