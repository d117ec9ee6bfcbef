//! The tile pass of psi2's chain rule over one point's packed block: `T = dL_dpsi2 .* psi2n`
//! reduced to `T Z`, its row sums and diagonal in one read, lane by lane (the AVX-512 form
//! is [`super::avx512::tile_sums`]).
use super::prep::{packed_row_start, PsiPrep};

/// Where the tile pass of the psi2 chain rule writes one point's sums of `T = g .* block`.
pub struct TileSums<'a> {
    /// The diagonal of `T` (M).
    pub(super) diag: &'a mut [f64],
    /// `y[q, a] = sum_{b != a} T[a, b] z_bq` for `q < Q`, and `y[Q, a] = sum_{b != a}
    /// T[a, b]` ((Q + 1) x mp; written up to the last tile's columns, zero past M).
    pub(super) y: &'a mut [f64],
    /// A row group's sums along its rows ((Q + 1) x 8).
    pub(super) along: &'a mut [f64],
}

/// Rows per tile of the tile pass, and its columns: one register of lanes.
pub(super) const TILE: usize = 8;

simd_dispatch! {
    /// [`psi2_tile_sums`](super::chain::psi2_tile_sums) lane by lane.
    pub fn psi2_tile_sums_portable => psi2_tile_sums_impl(
        prep: &PsiPrep, g: &[f64], block: &[f64], out: TileSums<'_>,
    )
}

#[inline(always)]
pub(super) fn psi2_tile_sums_impl(prep: &PsiPrep, g: &[f64], block: &[f64], out: TileSums<'_>) {
    let (m, q, mp) = (prep.m, prep.q, prep.mp);
    let TileSums { diag, y, along } = out;
    let z = &prep.z;
    for a0 in (0..m).step_by(TILE) {
        along.fill(0.0);
        for b0 in (a0..m).step_by(TILE) {
            let mut tile = [[0.0; TILE]; TILE];
            for (i, row) in tile.iter_mut().enumerate() {
                let a = a0 + i;
                for (l, t) in row.iter_mut().enumerate() {
                    let b = b0 + l;
                    if a < b && b < m {
                        let p = packed_row_start(m, a) + b - a;
                        *t = g[p] * block[p];
                    }
                }
            }
            for d in 0..=q {
                let yd = &mut y[d * mp + b0..][..TILE];
                if a0 == 0 {
                    yd.fill(0.0);
                }
                for (i, row) in tile.iter().enumerate() {
                    for l in 0..TILE {
                        yd[l] = if d < q {
                            row[l].mul_add(z[(a0 + i) * q + d], yd[l])
                        } else {
                            yd[l] + row[l]
                        };
                    }
                }
                let ad = &mut along[d * TILE..][..TILE];
                for l in 0..TILE {
                    for (i, row) in tile.iter().enumerate() {
                        ad[i] = if d < q {
                            row[l].mul_add(z[(b0 + l) * q + d], ad[i])
                        } else {
                            ad[i] + row[l]
                        };
                    }
                }
            }
        }
        for d in 0..=q {
            for (yv, &av) in y[d * mp + a0..][..TILE].iter_mut().zip(&along[d * TILE..]) {
                *yv += av;
            }
        }
    }
    for (a, dv) in diag.iter_mut().enumerate() {
        let p = packed_row_start(m, a);
        *dv = g[p] * block[p];
    }
}
