//! The two passes over all points of a view: psi statistics (forward) and their chain rule,
//! in fixed chunks of points run in parallel and summed in chunk order, and the workspace
//! that keeps every point's psi2n block from one to the other.
use rayon::prelude::*;

use super::chain::{chain_rule, Psi2GradScratch, Psi2Weights, SharedGrad, SharedSums};
use super::fpu::FlushSubnormals;
use super::prep::{packed_len, pairs, Psi2Scratch, PsiPrep};
use super::psi1::psi1_row;
use super::psi2::psi2_packed;
use crate::matrix::{add_into, Matrix};

/// Points per chunk of the psi passes: two of the forward kernel's eight-point groups, and
/// small enough that N = 200 makes 13 tasks per view to balance over the cores. Fixed, so
/// the chunking (and every sum's order) depends on N only.
const CHUNK_POINTS: usize = 16;

/// One chunk of points: its scratch and partial sums.
#[derive(Clone, Debug, Default)]
struct Chunk {
    scratch: Psi2Scratch,
    grad_scratch: Psi2GradScratch,
    /// Partial packed psi2 over the chunk's points (P).
    psi2: Vec<f64>,
    shared: SharedSums,
}

/// Reusable buffers for the psi passes of one view, and the forward pass's blocks that the
/// chain rule reads back.
#[derive(Clone, Debug, Default)]
pub struct PsiWorkspace {
    chunks: Vec<Chunk>,
    /// Every point's packed psi2n block (N x P).
    blocks: Vec<f64>,
}

impl PsiWorkspace {
    /// Sizes the buffers for `n` points, `m` inducing points and `q` latent dims.
    fn ensure(&mut self, n: usize, m: usize, q: usize) {
        let p_len = packed_len(m);
        let count = n.div_ceil(CHUNK_POINTS);
        let fits = self.chunks.len() == count
            && self.blocks.len() == n * p_len
            && self
                .chunks
                .first()
                .is_none_or(|c| c.shared.zt.len() == q * m && c.psi2.len() == p_len);
        if !fits {
            self.chunks = (0..count)
                .map(|_| Chunk {
                    scratch: Psi2Scratch::new(CHUNK_POINTS, m, q),
                    grad_scratch: Psi2GradScratch::new(m, q),
                    psi2: vec![0.0; p_len],
                    shared: SharedSums::zeros(m, q),
                })
                .collect();
            self.blocks = vec![0.0; n * p_len];
        }
    }
}

/// psi1 (N x M row-major, written to `psi1`) and psi2 = sum_n psi2n (returned, M x M full).
/// The blocks stay in `ws` for [`psi_gradients`].
pub fn psi_statistics(
    prep: &PsiPrep,
    mu: &Matrix,
    s: &Matrix,
    ws: &mut PsiWorkspace,
    psi1: &mut [f64],
) -> Vec<f64> {
    let (n, m, q) = (mu.rows(), prep.m, prep.q);
    let p_len = prep.num_pairs();
    ws.ensure(n, m, q);
    ws.chunks
        .par_iter_mut()
        .zip(ws.blocks.par_chunks_mut(CHUNK_POINTS * p_len))
        .zip(psi1.par_chunks_mut(CHUNK_POINTS * m))
        .enumerate()
        .for_each(|(c, ((chunk, blocks), psi1_rows))| {
            let _flush = FlushSubnormals::new();
            let rows = c * CHUNK_POINTS..c * CHUNK_POINTS + psi1_rows.len() / m;
            let (mu_c, s_c) = (
                &mu.data()[rows.start * q..rows.end * q],
                &s.data()[rows.start * q..rows.end * q],
            );
            for ((out, mu_i), s_i) in psi1_rows
                .chunks_exact_mut(m)
                .zip(mu_c.chunks_exact(q))
                .zip(s_c.chunks_exact(q))
            {
                psi1_row(prep, mu_i, s_i, out);
            }
            chunk.psi2.fill(0.0);
            psi2_packed(
                prep,
                mu_c,
                s_c,
                &mut chunk.scratch,
                blocks,
                Some(&mut chunk.psi2),
            );
        });
    let mut psi2 = vec![0.0; p_len];
    for chunk in &ws.chunks {
        add_into(&mut psi2, &chunk.psi2);
    }
    unpack_symmetric(&psi2, m)
}

/// The full symmetric M x M matrix (row-major) of a packed upper triangle.
pub fn unpack_symmetric(packed: &[f64], m: usize) -> Vec<f64> {
    let mut full = vec![0.0; m * m];
    for ((a, b), &v) in pairs(m).zip(packed) {
        full[a * m + b] = v;
        full[b * m + a] = v;
    }
    full
}

/// psi1 and the bound's partial derivatives that the psi chain rule consumes.
#[derive(Clone, Copy, Debug)]
pub struct PsiPartials<'a> {
    /// psi1 (N x M row-major), as [`psi_statistics`] wrote it.
    pub psi1: &'a [f64],
    /// dL/dpsi1 (N x M row-major).
    pub dl_dpsi1: &'a [f64],
    /// dL/dpsi2 (M x M row-major, symmetric), the same for every point.
    pub dl_dpsi2: &'a [f64],
}

/// Chain rule of `dL_dpsi1` (N x M row-major) and the symmetric `dL_dpsi2` (M x M row-major,
/// the same for every point) into mu and S (written to `dmu`, `ds`, N x Q, overwritten) and
/// the kernel and Z (returned). `ws` must hold [`psi_statistics`] of the same `prep`, `mu`
/// and `s`. The psi0 part (`d sf2 += sum_n dL_dpsi0[n]`) is the caller's.
pub fn psi_gradients(
    prep: &PsiPrep,
    (mu, s): (&Matrix, &Matrix),
    partials: &PsiPartials<'_>,
    ws: &mut PsiWorkspace,
    dmu: &mut [f64],
    ds: &mut [f64],
) -> SharedGrad {
    let PsiPartials {
        psi1,
        dl_dpsi1,
        dl_dpsi2,
    } = *partials;
    let (n, m, q) = (mu.rows(), prep.m, prep.q);
    let p_len = prep.num_pairs();
    ws.ensure(n, m, q);
    let weights = Psi2Weights::new(prep, dl_dpsi2);
    ws.chunks
        .par_iter_mut()
        .zip(ws.blocks.par_chunks(CHUNK_POINTS * p_len))
        .zip(dmu.par_chunks_mut(CHUNK_POINTS * q))
        .zip(ds.par_chunks_mut(CHUNK_POINTS * q))
        .enumerate()
        .for_each(|(c, (((chunk, blocks), dmu_rows), ds_rows))| {
            let _flush = FlushSubnormals::new();
            let Chunk {
                grad_scratch,
                shared,
                ..
            } = chunk;
            shared.reset();
            dmu_rows.fill(0.0);
            ds_rows.fill(0.0);
            let rows = c * CHUNK_POINTS..c * CHUNK_POINTS + dmu_rows.len() / q;
            let (span, span_m) = (rows.start * q..rows.end * q, rows.start * m..rows.end * m);
            chain_rule(
                prep,
                (&mu.data()[span.clone()], &s.data()[span]),
                (&psi1[span_m.clone()], &dl_dpsi1[span_m]),
                blocks,
                &weights,
                grad_scratch,
                (dmu_rows, ds_rows),
                Some(shared),
            );
        });
    let mut total = SharedGrad::zeros(m, q);
    for chunk in &ws.chunks {
        chunk.shared.add_to(&mut total);
    }
    total
}
