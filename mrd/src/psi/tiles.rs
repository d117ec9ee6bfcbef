//! The tile pass of psi2's chain rule over one point's packed block: `T = dL_dpsi2 .* psi2n`
//! reduced to `T Z`, its row sums and diagonal in one read, in blocks of eight lanes.
use super::prep::{packed_row_start, tile_dims, PsiPrep, TILE_DIMS};
use crate::lanes::{prefetch_read, Block, Ops, Simd, LANES};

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

/// Cache lines of the next block prefetched per tile: M = 100 has 91 tiles, 728 lines for
/// the 632 of a block.
const PREFETCH_LINES: usize = 8;

/// Rows per tile of the tile pass, and its columns: one register of lanes.
pub(super) const TILE: usize = crate::lanes::LANES;

simd_dispatch! {
    /// The tile pass over one point's packed block. `T` is symmetric and only its strict
    /// upper triangle is stored, so each entry serves two sums: the 8 x 8 tiles `(a0, b0)`,
    /// `b0 >= a0`, of that triangle (entries outside `a < b < M` zero) are summed down their
    /// columns, weighted by `z_a` (into `y`, read and written per tile), and, turned once,
    /// along their rows, weighted by `z_b` (into a row group's `along`, added to `y` after its
    /// tiles). One read of the block gives the full `T Z` and the row sums. The first row
    /// group's tiles start `y`'s sums, so it needs no clearing.
    pub fn psi2_tile_sums => psi2_tile_sums_impl(
        prep: &'a PsiPrep, g: &'a [f64], block: &'a [f64], out: TileSums<'a>,
    )
}

#[inline(always)]
fn psi2_tile_sums_impl<S: Simd>(
    simd: S,
    prep: &PsiPrep,
    g: &[f64],
    block: &[f64],
    out: TileSums<'_>,
) {
    // The recipe's Q compiled as a constant: its loops unroll and their bounds checks fold.
    match prep.q {
        8 => tile_sums_q::<S, 8>(simd, prep, g, block, out),
        _ => tile_sums_q::<S, 0>(simd, prep, g, block, out),
    }
}

/// [`psi2_tile_sums`] with `Q` latent dims (0: `prep.q`, whatever it is).
#[inline(always)]
fn tile_sums_q<S: Simd, const Q: usize>(
    simd: S,
    prep: &PsiPrep,
    g: &[f64],
    block: &[f64],
    out: TileSums<'_>,
) {
    let ops = Ops(simd);
    let (m, mp) = (prep.m, prep.mp);
    let q = if Q > 0 { Q } else { prep.q };
    let TileSums { diag, y, along } = out;
    let (w, dims) = (&prep.z_ones, tile_dims(q));
    // The next point's block follows this one: fetched a few lines per tile, it is in the
    // cache when its pass starts (`wrapping_add`: past the last block the address is
    // outside the buffer, which a prefetch may be).
    let mut ahead = block.as_ptr().wrapping_add(block.len());
    // Each tile's dims go in whole chunks, then the rest: each call's `used` is a constant
    // where Q is, so its loops unroll. Where a block is two registers or more, half a chunk
    // at a time keeps its sums in registers (16 on AVX2); each dim's sum is the same.
    let chunk = if S::F64_LANES >= LANES {
        TILE_DIMS
    } else {
        TILE_DIMS / 2
    };
    let full = (q + 1) / chunk * chunk;
    for a0 in (0..m).step_by(TILE) {
        along.fill(0.0);
        for b0 in (a0..m).step_by(TILE) {
            for _ in 0..PREFETCH_LINES {
                prefetch_read(ahead);
                ahead = ahead.wrapping_add(LANES);
            }
            let rows = tile(simd, m, (a0, b0), g, block);
            let cols = ops.transpose(&rows);
            let sums = TileDims {
                w_rows: &w[a0 * dims..][..TILE * dims],
                w_cols: &w[b0 * dims..][..TILE * dims],
                dims,
                mp,
                at: (a0, b0),
            };
            for d0 in (0..full).step_by(chunk) {
                sums.add(simd, (&rows, &cols), (d0, chunk), y, along);
            }
            if full == q {
                sums.add_ones(simd, (&rows, &cols), q, y, along);
            } else if full < q {
                sums.add(simd, (&rows, &cols), (full, q + 1 - full), y, along);
            }
        }
        for d in 0..=q {
            let yd = &mut y[d * mp + a0..][..TILE];
            ops.add(Block::load(yd), Block::load(&along[d * TILE..]))
                .store(yd);
        }
    }
    for (a, dv) in diag.iter_mut().enumerate() {
        let p = packed_row_start(m, a);
        *dv = g[p] * block[p];
    }
}

/// One tile's share of [`psi2_tile_sums`] for a chunk of dims, given the weights (`z_ones`,
/// `dims` columns) of the tile's rows and of its columns, and where the tile is.
struct TileDims<'a> {
    /// `z_ones` rows `a0..a0 + 8` and `b0..b0 + 8` (8 x `dims` each): sliced once per tile,
    /// so where `dims` is a constant no weight is bounds-checked.
    w_rows: &'a [f64],
    w_cols: &'a [f64],
    dims: usize,
    mp: usize,
    at: (usize, usize),
}

impl TileDims<'_> {
    /// The dims `d0..d0 + used` (`used <= TILE_DIMS`): down the columns into `y`, each
    /// dim's sum adding the rows in order, and along the rows into `along`, adding the
    /// columns in order.
    #[inline(always)]
    fn add<S: Simd>(
        &self,
        simd: S,
        (rows, cols): (&[Block; TILE], &[Block; TILE]),
        (d0, used): (usize, usize),
        y: &mut [f64],
        along: &mut [f64],
    ) {
        let ops = Ops(simd);
        let (dims, mp, (a0, b0)) = (self.dims, self.mp, self.at);
        let mut down = [Block::ZERO; TILE_DIMS];
        if a0 > 0 {
            for (k, s) in down.iter_mut().enumerate().take(used) {
                *s = Block::load(&y[(d0 + k) * mp + b0..]);
            }
        }
        for (i, row) in rows.iter().enumerate() {
            let wr = &self.w_rows[i * dims + d0..];
            for (s, &wv) in down.iter_mut().zip(wr).take(used) {
                *s = ops.fma(*row, Block::splat(wv), *s);
            }
        }
        for (k, s) in down.iter().enumerate().take(used) {
            s.store(&mut y[(d0 + k) * mp + b0..]);
        }
        let mut sums = [Block::ZERO; TILE_DIMS];
        for (k, s) in sums.iter_mut().enumerate().take(used) {
            *s = Block::load(&along[(d0 + k) * TILE..]);
        }
        for (l, col) in cols.iter().enumerate() {
            let wc = &self.w_cols[l * dims + d0..];
            for (s, &wv) in sums.iter_mut().zip(wc).take(used) {
                *s = ops.fma(*col, Block::splat(wv), *s);
            }
        }
        for (k, s) in sums.iter().enumerate().take(used) {
            s.store(&mut along[(d0 + k) * TILE..]);
        }
    }

    /// [`TileDims::add`] for the ones column `d` alone: plain sums, the same bits as the FMAs
    /// by 1 (`x * 1 + s` rounds once, as `x + s`), on the add units and without the weights'
    /// loads.
    #[inline(always)]
    fn add_ones<S: Simd>(
        &self,
        simd: S,
        (rows, cols): (&[Block; TILE], &[Block; TILE]),
        d: usize,
        y: &mut [f64],
        along: &mut [f64],
    ) {
        let ops = Ops(simd);
        let (mp, (a0, b0)) = (self.mp, self.at);
        let yd = &mut y[d * mp + b0..][..TILE];
        let mut down = if a0 > 0 { Block::load(yd) } else { Block::ZERO };
        for row in rows {
            down = ops.add(*row, down);
        }
        down.store(yd);
        let ad = &mut along[d * TILE..][..TILE];
        let mut sum = Block::load(ad);
        for col in cols {
            sum = ops.add(*col, sum);
        }
        sum.store(ad);
    }
}

/// The rows of tile `(a0, b0)` of `T = g .* block`: lanes `b` with `a < b < M`, zero
/// elsewhere (the packed entry of `(a, b)` is `row_start(a) + b - a`).
#[inline(always)]
fn tile<S: Simd>(
    simd: S,
    m: usize,
    (a0, b0): (usize, usize),
    g: &[f64],
    block: &[f64],
) -> [Block; TILE] {
    let ops = Ops(simd);
    let mut rows = [Block::ZERO; TILE];
    if b0 > a0 && b0 + TILE <= m {
        // Off the diagonal and inside the triangle: every row whole (a fixed trip count, so
        // the rows stay in registers).
        for (i, row) in rows.iter_mut().enumerate() {
            let p = packed_row_start(m, a0 + i) + b0 - a0 - i;
            *row = ops.mul(Block::load(&g[p..]), Block::load(&block[p..]));
        }
        return rows;
    }
    // On the diagonal or at the right edge: whole blocks with the lanes outside the
    // triangle cleared (their entries, of the rows around, are finite), but where a block
    // would run past the end.
    for (i, row) in rows.iter_mut().enumerate() {
        // A fixed trip count (rows past M stay zero), so the rows stay in registers.
        let a = a0 + i;
        if a >= m {
            continue;
        }
        let (first, last) = (if b0 == a0 { i + 1 } else { 0 }, (m - b0).min(TILE));
        // Entry (a, b0), before the row's first where b0 < a (never before the block's
        // start: row_start(a) >= a).
        let p = packed_row_start(m, a) + b0 - a;
        if p + TILE <= block.len() {
            let t = ops.mul(Block::load(&g[p..]), Block::load(&block[p..]));
            *row = ops.keep(t, first, last);
        } else {
            for l in first..last {
                row.0[l] = g[p + l] * block[p + l];
            }
        }
    }
    rows
}
