//! What every psi kernel reads: the packed layout of psi2n's upper triangle, one view's
//! kernel and Z tables ([`PsiPrep`]), and the per-point exponent coefficients
//! ([`Psi2Scratch`]) that the forward kernels of either form fill and read.
use std::sync::OnceLock;

use crate::kern::Rbf;
use crate::matrix::Matrix;

/// Length of a packed upper triangle of an M x M matrix.
pub fn packed_len(m: usize) -> usize {
    m * (m + 1) / 2
}

/// Row length of the row form's padded tables for M inducing points: M plus at least seven,
/// a multiple of eight, so the row kernels read whole lane blocks past a row's end.
pub(super) fn padded_len(m: usize) -> usize {
    (m + 7).next_multiple_of(8)
}

/// The tile pass's sums advance this many dims side by side (independent FMA chains).
pub(super) const TILE_DIMS: usize = 8;

/// Columns of [`PsiPrep`]'s tile weights for `q` latent dims: the Q dims and the ones column,
/// rounded up to whole chunks of [`TILE_DIMS`].
pub(super) fn tile_dims(q: usize) -> usize {
    (q + 1).next_multiple_of(TILE_DIMS)
}

/// A zeroed buffer whose first entry sits on a 64-byte boundary, so that blocks of eight
/// entries at multiples of eight are whole cache lines (a `Vec<f64>` is only 16-aligned).
/// The buffer is never resized, so the aligned start found at construction stays valid.
#[derive(Debug, Default)]
struct Aligned {
    buf: Vec<f64>,
    start: usize,
    len: usize,
}

impl Aligned {
    fn zeros(len: usize) -> Self {
        let buf = vec![0.0; len + 7];
        let start = buf.as_ptr().align_offset(64).min(7);
        Self { buf, start, len }
    }

    fn as_slice(&self) -> &[f64] {
        &self.buf[self.start..self.start + self.len]
    }

    fn as_mut_slice(&mut self) -> &mut [f64] {
        &mut self.buf[self.start..self.start + self.len]
    }
}

impl Clone for Aligned {
    fn clone(&self) -> Self {
        let mut c = Self::zeros(self.len);
        c.as_mut_slice().copy_from_slice(self.as_slice());
        c
    }
}

/// The pairs `(a, b)`, `a <= b`, in packed order.
pub fn pairs(m: usize) -> impl Iterator<Item = (usize, usize)> {
    (0..m).flat_map(move |a| (a..m).map(move |b| (a, b)))
}

/// Quantities of one view's kernel and Z shared by every point.
#[derive(Clone, Debug)]
pub struct PsiPrep {
    pub(super) m: usize,
    pub(super) q: usize,
    pub(super) variance: f64,
    pub(super) lengthscale: Vec<f64>,
    pub(super) l2: Vec<f64>,
    pub(super) inv_l2: Vec<f64>,
    /// Z (mp x Q row-major), zero past M: the row form's per-row coefficients and the flat
    /// form's tables read it.
    pub(super) z: Vec<f64>,
    /// The tile pass's weights, Z with a column of ones (its `T` sums plain, as `fma(t, 1,
    /// s)` is `t + s` exactly) and zero columns up to [`tile_dims`] (mp x `tile_dims(Q)`).
    pub(super) z_ones: Vec<f64>,
    /// Packed block length P.
    p_len: usize,
    /// The flat form's per-pair tables, built on its first use: the row form, which
    /// training takes nearly always, needs none of them.
    flat: OnceLock<FlatTables>,
    /// Row length of `zt_pad` and of the row factors ([`padded_len`]).
    pub(super) mp: usize,
    /// Z transposed, each row zero-padded to `mp` (Q x mp), rows 64-byte aligned.
    zt_pad: Aligned,
    /// `max_a z_aq^2` per latent dim: bounds the cross term of the row form.
    pub(super) z_sq_max: Vec<f64>,
}

impl PsiPrep {
    pub fn new(kern: &Rbf, z: &Matrix) -> Self {
        let (m, q) = (z.rows(), z.cols());
        let p_len = packed_len(m);
        let l2: Vec<f64> = kern.lengthscale.iter().map(|l| l * l).collect();
        let inv_l2 = kern.inv_l2();
        let mp = padded_len(m);
        let mut zt_pad = Aligned::zeros(q * mp);
        for (d, row) in zt_pad.as_mut_slice().chunks_exact_mut(mp).enumerate() {
            for (i, v) in row[..m].iter_mut().enumerate() {
                *v = z.get(i, d);
            }
        }
        let z_sq_max = zt_pad
            .as_slice()
            .chunks_exact(mp)
            .map(|col| col[..m].iter().map(|v| v * v).fold(0.0, f64::max))
            .collect();
        let mut z_pad = vec![0.0; mp * q];
        z_pad[..m * q].copy_from_slice(z.data());
        let mut z_ones = vec![0.0; mp * tile_dims(q)];
        for (row, zr) in z_ones
            .chunks_exact_mut(tile_dims(q))
            .zip(z_pad.chunks_exact(q))
        {
            row[..q].copy_from_slice(zr);
            row[q] = 1.0;
        }
        Self {
            m,
            q,
            variance: kern.variance,
            lengthscale: kern.lengthscale.clone(),
            l2,
            inv_l2,
            z: z_pad,
            z_ones,
            p_len,
            flat: OnceLock::new(),
            mp,
            zt_pad,
            z_sq_max,
        }
    }

    pub fn num_inducing(&self) -> usize {
        self.m
    }

    pub fn input_dim(&self) -> usize {
        self.q
    }

    /// Packed block length P.
    pub fn num_pairs(&self) -> usize {
        self.p_len
    }

    /// The flat form's tables, built on first use.
    pub(super) fn flat(&self) -> &FlatTables {
        self.flat.get_or_init(|| {
            let (m, q, p_len) = (self.m, self.q, self.p_len);
            let mut kz = vec![0.0; p_len];
            let mut zs = vec![0.0; q * p_len];
            for (p, (a, b)) in pairs(m).enumerate() {
                for d in 0..q {
                    let (za, zb) = (self.z[a * q + d], self.z[b * q + d]);
                    kz[p] -= 0.25 * (za - zb) * (za - zb) * self.inv_l2[d];
                    zs[d * p_len + p] = za + zb;
                }
            }
            FlatTables { kz, zs }
        })
    }

    /// Z transposed and padded (Q x mp, rows 64-byte aligned).
    pub(super) fn zt_pad(&self) -> &[f64] {
        self.zt_pad.as_slice()
    }

    /// Latent dim `d` of the M inducing points (Z's column, contiguous).
    pub(super) fn z_col(&self, d: usize) -> &[f64] {
        &self.zt_pad()[d * self.mp..][..self.m]
    }

    /// `d_q = 1 / (2 S_q + l_q^2)` of one point.
    pub(super) fn precision(&self, s: &[f64], d: usize) -> f64 {
        1.0 / (2.0 * s[d] + self.l2[d])
    }
}

/// Per-pair tables of the flat form (see [`super::psi2_packed`]).
#[derive(Clone, Debug)]
pub(super) struct FlatTables {
    /// `-sum_q (z_aq - z_bq)^2 / (4 l_q^2)` per pair (P).
    pub(super) kz: Vec<f64>,
    /// `zs_q[p] = z_aq + z_bq` (Q x P row-major).
    pub(super) zs: Vec<f64>,
}

/// Scratch of [`super::psi2_packed`] for up to `rows` points: each point's coefficients of
/// the exponent, in the flat form (`alpha`, `beta`, `shift`) or the row form (`cross`, `factor`).
#[derive(Clone, Debug, Default)]
pub struct Psi2Scratch {
    /// `-d_q / 4` (rows x Q).
    pub(super) alpha: Vec<f64>,
    /// `d_q mu_q` (rows x Q).
    pub(super) beta: Vec<f64>,
    pub(super) shift: Vec<f64>,
    /// `c_q = S_q d_q / l_q^2` (rows x Q).
    pub(super) cross: Vec<f64>,
    /// The row factors `F[a]` (rows x mp, zero past M).
    pub(super) factor: Vec<f64>,
    /// One row's `c_q z_aq` per point (rows x Q), rebuilt row by row by the row kernels.
    pub(super) row_coeffs: Vec<f64>,
}

impl Psi2Scratch {
    /// For up to `rows` points, `m` inducing points and `q` latent dims.
    pub fn new(rows: usize, m: usize, q: usize) -> Self {
        Self {
            alpha: vec![0.0; rows * q],
            beta: vec![0.0; rows * q],
            shift: vec![0.0; rows],
            cross: vec![0.0; rows * q],
            factor: vec![0.0; rows * padded_len(m)],
            row_coeffs: vec![0.0; rows * q],
        }
    }
}

/// Where row `a`'s entries start in a packed upper triangle of M rows.
pub(super) fn packed_row_start(m: usize, a: usize) -> usize {
    a * m - a * a.saturating_sub(1) / 2
}
