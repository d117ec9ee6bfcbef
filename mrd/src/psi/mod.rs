//! Psi statistics of q(X) = prod_n N(mu_n, diag S_n) for the RBF-ARD kernel, and their
//! chain rule (GPy `rbf_psi_comp.py`: `psicomputations`, `_psi1compDer`, `_psi2compDer`).
//!
//! psi1 is formed in log space per row and exponentiated, as GPy does. psi2n, one point's
//! M x M block, is symmetric, so only its upper triangle is kept, packed row by row into
//! `P = M (M + 1) / 2` entries (pair `p = (a, b)`, `a <= b`). With `d_q = 1 / (2 S_q + l_q^2)`
//! the exponent splits into an n-independent part `kz[p] = -sum_q (z_aq - z_bq)^2 / (4 l_q^2)`
//! (kept exact), a per-point scalar and `-sum_q d_q (mu_q - zbar_q)^2`, `zbar = (z_a + z_b) / 2`,
//! which expands into two FMAs per latent dim against the n-independent sums
//! `zs_q[p] = z_aq + z_bq`; pairs are tiled flat (no per-row terms), four points at a time
//! (eight where a block of eight lanes is one register), and each entry then costs one `exp`. Where the
//! points' variances are small against the lengthscales (in training, nearly always), the
//! same exponent is split instead into per-row factors and a small cross term
//! `x_ab = sum_q c_q z_aq z_bq`, and an entry costs Q FMAs and `exp(x)`, often a short
//! polynomial ([`psi2_packed`] says when).
//!
//! The chain rule needs, per point, the block `T = dL_dpsi2 .* psi2n` only through its row sums `r`
//! and `zw_q = z_q' T z_q`, which is how GPy's `Lpsi2sum / Lpsi2Z / Lpsi2Z2 / Lpsi2Z2p`
//! contractions read when expanded, and Z needs `sum_n (1 / l^2 - d_n) T_n Z`. All come from one
//! pass over each point's block ([`psi2_tile_sums`](chain::psi2_tile_sums)): `T` is symmetric, so
//! each stored entry of its strict upper triangle serves both `(T Z)_a` and `(T Z)_b`; 8 x 8 tiles
//! of the triangle are summed down their columns and along their rows, and only Z and (Q + 1) x M
//! sums are touched besides the block.
//!
//! Every point's packed block is kept between the forward pass and the chain rule (N x P,
//! 8 MB for N = 200, M = 100), because dL_dpsi2 is known only after psi2 has been summed and
//! rebuilding the blocks costs more than reading them back. Work is split into fixed chunks
//! of points that do not depend on the number of threads, and partial sums are added in
//! chunk order, so results are bit-identical run to run.
//!
//! Every kernel is written once in blocks of eight lanes ([`crate::lanes`]) and runs on the
//! active SIMD tier ([`crate::simd`]). Submodules, lowest first: `prep` (layout and tables),
//! `fpu`, `psi1`, `rows` and `flat` (the two forms of psi2n), `tiles` and `point_sums` (the
//! chain rule's reductions), `psi2` (choice of form), `chain` (one set of points' chain rule)
//! and `passes` (all points of a view, in parallel chunks).
mod chain;
mod flat;
mod fpu;
mod passes;
mod point_sums;
mod prep;
mod psi1;
mod psi2;
mod rows;
#[cfg(test)]
mod tests;
mod tiles;

pub use chain::{chain_rule, Psi2GradScratch, Psi2Weights, SharedGrad, SharedSums};
pub(crate) use fpu::FlushSubnormals;
pub use passes::{psi_gradients, psi_statistics, unpack_symmetric, PsiPartials, PsiWorkspace};
pub use prep::{packed_len, pairs, Psi2Scratch, PsiPrep};
pub use psi1::psi1_row;
pub use psi2::psi2_packed;
