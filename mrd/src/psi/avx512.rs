//! The psi2 kernels in AVX-512 intrinsics. Forward, eight points at a time: the flat tile of eight
//! pairs ([`pair_tiles`]) and the row form's blocks of eight entries of a row ([`row_points`]),
//! i.e. eight independent registers through the exponent sum and `exp`, where the portable
//! lane-array kernels ([`super::flat::psi2_points`], [`super::rows::psi2_row_points`]) hold four
//! (with eight their arrays spill to the stack). Chain rule, for Q = 8, over one point's block: its
//! 8 x 8 tiles in registers, each turned once to sum along its rows ([`tile_sums`]), the next block
//! prefetched meanwhile. The index arithmetic is unchecked (bounds asserted once per call), and
//! `exp` ends in one `vscalefpd` instead of building 2^k from its bits. Every lane performs the
//! portable kernels' operations in the same order, and `scalef` is exact where the portable product
//! with 2^k is, so every tier gives the same bits (`every_tier_gives_the_same_blocks`,
//! `every_tier_gives_the_same_tile_sums`).
use std::arch::x86_64::*;

use super::point_sums::ZUpdate;
use super::prep::{packed_row_start, FlatTables, Psi2Scratch, PsiPrep};
use super::rows::{RowExp, CROSS_COEFFS, HALF_COEFFS};
use super::tiles::{TileSums, TILE};
use crate::exp::{EXP_COEFFS, EXP_LAST, EXP_LN2_HI, EXP_LN2_LO, EXP_SHIFT};

/// How far ahead of its stores the row kernel prefetches a block, in entries.
const STORE_AHEAD: usize = 128;
/// Points per full tile.
const POINTS: usize = 8;
/// Pairs per tile: one register.
const PAIRS: usize = 8;

/// `exp` of `NP` registers, stage by stage across them.
#[inline]
#[target_feature(enable = "avx512f")]
unsafe fn exp_regs<const NP: usize>(x: &mut [__m512d; NP]) {
    let (lo, hi) = (_mm512_set1_pd(-708.0), _mm512_set1_pd(709.0));
    let (log2e, shift) = (
        _mm512_set1_pd(std::f64::consts::LOG2_E),
        _mm512_set1_pd(EXP_SHIFT),
    );
    let (ln2_hi, ln2_lo) = (_mm512_set1_pd(EXP_LN2_HI), _mm512_set1_pd(EXP_LN2_LO));
    let mut k = [_mm512_setzero_pd(); NP];
    let mut r = [_mm512_setzero_pd(); NP];
    for j in 0..NP {
        // max(lo, x) returns x when x is NaN, as f64::clamp keeps NaN.
        let xc = _mm512_min_pd(hi, _mm512_max_pd(lo, x[j]));
        k[j] = _mm512_sub_pd(_mm512_fmadd_pd(xc, log2e, shift), shift);
        r[j] = _mm512_fnmadd_pd(k[j], ln2_lo, _mm512_fnmadd_pd(k[j], ln2_hi, xc));
    }
    let mut p = [_mm512_set1_pd(EXP_LAST); NP];
    for c in EXP_COEFFS {
        let c = _mm512_set1_pd(c);
        for j in 0..NP {
            p[j] = _mm512_fmadd_pd(p[j], r[j], c);
        }
    }
    for j in 0..NP {
        // p 2^k in one instruction: exact, as the portable form's product with 2^k built
        // from the exponent bits.
        x[j] = _mm512_scalef_pd(p[j], k[j]);
    }
}

/// [`super::rows::row_exp`] of `NP` registers: the same operations lane by lane.
#[inline]
#[target_feature(enable = "avx512f")]
unsafe fn row_exp<const EXP: u8, const NP: usize>(x: &[__m512d; NP]) -> [__m512d; NP] {
    let horner = |coeffs: &[f64]| {
        let mut h = [_mm512_set1_pd(coeffs[0]); NP];
        for &c in &coeffs[1..] {
            let c = _mm512_set1_pd(c);
            for (hj, xj) in h.iter_mut().zip(x) {
                *hj = _mm512_fmadd_pd(*hj, *xj, c);
            }
        }
        h
    };
    if EXP == RowExp::Reduced as u8 {
        let mut e = *x;
        exp_regs(&mut e);
        e
    } else if EXP == RowExp::HalfSquared as u8 {
        horner(&HALF_COEFFS).map(|h| _mm512_mul_pd(h, h))
    } else {
        horner(CROSS_COEFFS)
    }
}

/// The blocks of the points `start..start + NP` for the pairs `p0..p0 + 8` into `out`, each
/// added to `acc` in point order.
///
/// # Safety
/// The CPU must support AVX-512F; `p0 + 8 <= P`, `start + NP <=` the points in `out`, and
/// the scratch must hold them (as [`pair_tiles`] asserts).
#[inline]
#[target_feature(enable = "avx512f")]
unsafe fn tile<const NP: usize>(
    prep: &PsiPrep,
    flat: &FlatTables,
    scratch: &Psi2Scratch,
    p0: usize,
    start: usize,
    out: &mut [f64],
    acc: &mut __m512d,
) {
    let (q, p_len) = (prep.q, prep.num_pairs());
    debug_assert!(p0 + PAIRS <= p_len && (start + NP) * p_len <= out.len());
    debug_assert!((start + NP) * q <= scratch.alpha.len().min(scratch.beta.len()));
    debug_assert!(flat.zs.len() == q * p_len && start + NP <= scratch.shift.len());
    // Unchecked from here on (the bounds above).
    let kz = _mm512_loadu_pd(flat.kz.as_ptr().add(p0));
    let mut e = [_mm512_setzero_pd(); NP];
    for (j, ej) in e.iter_mut().enumerate() {
        *ej = _mm512_add_pd(kz, _mm512_set1_pd(*scratch.shift.get_unchecked(start + j)));
    }
    let alpha = scratch.alpha.as_ptr().add(start * q);
    let beta = scratch.beta.as_ptr().add(start * q);
    let mut zs_row = flat.zs.as_ptr().add(p0);
    for d in 0..q {
        let zs = _mm512_loadu_pd(zs_row);
        zs_row = zs_row.add(p_len);
        for (j, ej) in e.iter_mut().enumerate() {
            let u = _mm512_fmadd_pd(
                zs,
                _mm512_set1_pd(*alpha.add(j * q + d)),
                _mm512_set1_pd(*beta.add(j * q + d)),
            );
            *ej = _mm512_fmadd_pd(u, zs, *ej);
        }
    }
    exp_regs(&mut e);
    let mut row = out.as_mut_ptr().add(start * p_len + p0);
    for ej in &e {
        _mm512_storeu_pd(row, *ej);
        row = row.add(p_len);
        *acc = _mm512_add_pd(*acc, *ej);
    }
}

/// [`super::psi2::psi2_tiles`] for the pairs `0..P / 8 * 8` (tiles of eight points, then single
/// points); returns where the remaining pairs start.
///
/// # Safety
/// The CPU must support AVX-512F.
#[target_feature(enable = "avx512f")]
pub(super) unsafe fn pair_tiles(
    prep: &PsiPrep,
    scratch: &Psi2Scratch,
    out: &mut [f64],
    mut sum: Option<&mut [f64]>,
) -> usize {
    let (q, p_len) = (prep.q, prep.num_pairs());
    let k = out.len() / p_len;
    // What the unchecked tiles rely on.
    let flat = prep.flat();
    assert!(out.len() == k * p_len && flat.kz.len() == p_len && flat.zs.len() == q * p_len);
    assert!(scratch.alpha.len().min(scratch.beta.len()) >= k * q && scratch.shift.len() >= k);
    let full = p_len / PAIRS * PAIRS;
    for p0 in (0..full).step_by(PAIRS) {
        let mut acc = _mm512_setzero_pd();
        let mut start = 0;
        while start + POINTS <= k {
            tile::<POINTS>(prep, flat, scratch, p0, start, out, &mut acc);
            start += POINTS;
        }
        while start < k {
            tile::<1>(prep, flat, scratch, p0, start, out, &mut acc);
            start += 1;
        }
        if let Some(sum) = sum.as_deref_mut() {
            let s = &mut sum[p0..p0 + PAIRS];
            _mm512_storeu_pd(
                s.as_mut_ptr(),
                _mm512_add_pd(_mm512_loadu_pd(s.as_ptr()), acc),
            );
        }
    }
    full
}

/// The row form for the points `start..start + POINTS` (see [`super::rows::psi2_row_points`]):
/// the same operations lane by lane, with masked stores for a row's last block. `Q` is the
/// number of latent dims if known when compiled (0: `prep.q`): with it, the coefficients'
/// offsets are constants, which the products' memory operands take as displacements
/// (about 12 % of the kernel).
///
/// # Safety
/// The CPU must support AVX-512F; `start + POINTS <=` the points in `out`, and the scratch
/// must hold them (as [`row_points`] asserts).
#[inline]
#[target_feature(enable = "avx512f")]
unsafe fn row_group<const EXP: u8, const Q: usize>(
    prep: &PsiPrep,
    scratch: &mut Psi2Scratch,
    start: usize,
    out: &mut [f64],
    sum: Option<&mut [f64]>,
) {
    let (m, mp, p_len) = (prep.m, prep.mp, prep.num_pairs());
    debug_assert!(Q == 0 || Q == prep.q);
    let q = if Q == 0 { prep.q } else { Q };
    let factor = scratch.factor.as_ptr().add(start * mp);
    let cross = scratch.cross.as_ptr().add(start * q);
    let coeffs = scratch.row_coeffs.as_mut_ptr();
    let out = out.as_mut_ptr().add(start * p_len);
    let sum = sum.map(|s| s.as_mut_ptr());
    let mut row_start = 0;
    let z = prep.z.as_ptr();
    for a in 0..m {
        // The row's coefficients, eight dims per register (each product as the scalar one).
        for d0 in (0..q).step_by(8) {
            let lanes: __mmask8 = (u16::MAX >> (16 - (q - d0).min(8))) as u8;
            let za = _mm512_maskz_loadu_pd(lanes, z.add(a * q + d0));
            for j in 0..POINTS {
                let c = _mm512_maskz_loadu_pd(lanes, cross.add(j * q + d0));
                _mm512_mask_storeu_pd(coeffs.add(j * q + d0), lanes, _mm512_mul_pd(c, za));
            }
        }
        let mut b0 = a;
        while b0 < m {
            // An opaque pointer, so the coefficients are broadcast from memory at their use
            // rather than hoisted into (spilled) registers once per row.
            let c = std::hint::black_box(coeffs.cast_const());
            let zt = prep.zt_pad().as_ptr().add(b0);
            let z0 = _mm512_loadu_pd(zt);
            let mut x: [__m512d; POINTS] =
                std::array::from_fn(|j| _mm512_mul_pd(_mm512_set1_pd(*c.add(j * q)), z0));
            for d in 1..q {
                let zd = _mm512_loadu_pd(zt.add(d * mp));
                for (j, xj) in x.iter_mut().enumerate() {
                    *xj = _mm512_fmadd_pd(_mm512_set1_pd(*c.add(j * q + d)), zd, *xj);
                }
            }
            let mut p = row_exp::<EXP, POINTS>(&x);
            let (off, len) = (row_start + b0 - a, (m - b0).min(PAIRS));
            let mask: __mmask8 = (u16::MAX >> (16 - len)) as u8;
            for (j, pj) in p.iter_mut().enumerate() {
                let fa = _mm512_set1_pd(*factor.add(j * mp + a));
                let fb = _mm512_loadu_pd(factor.add(j * mp + b0));
                *pj = _mm512_mul_pd(*pj, _mm512_mul_pd(fa, fb));
                _mm512_mask_storeu_pd(out.add(j * p_len + off), mask, *pj);
                // The block's lines ahead are written soon: fetched for ownership now, the
                // stores do not wait on them (about 4 % of an evaluation). Past the last
                // block the address is outside the buffer: see `ahead` in `tile_sums`.
                _mm_prefetch::<_MM_HINT_ET0>(
                    out.wrapping_add(j * p_len + off + STORE_AHEAD).cast(),
                );
            }
            if let Some(sum) = sum {
                let mut acc = _mm512_maskz_loadu_pd(mask, sum.add(off));
                for pj in &p {
                    acc = _mm512_add_pd(acc, *pj);
                }
                _mm512_mask_storeu_pd(sum.add(off), mask, acc);
            }
            b0 += PAIRS;
        }
        row_start += m - a;
    }
}

/// [`super::psi2::psi2_rows`] for the points `0..k / 8 * 8`, eight at a time, `exp(x)` as `exp`
/// says; returns where the remaining points start.
///
/// # Safety
/// The CPU must support AVX-512F.
#[target_feature(enable = "avx512f")]
pub(super) unsafe fn row_points(
    prep: &PsiPrep,
    scratch: &mut Psi2Scratch,
    exp: RowExp,
    out: &mut [f64],
    mut sum: Option<&mut [f64]>,
) -> usize {
    let (m, q, mp, p_len) = (prep.m, prep.q, prep.mp, prep.num_pairs());
    let k = out.len() / p_len;
    // What the unchecked row kernel relies on.
    assert!(out.len() == k * p_len && q >= 1 && mp >= m + PAIRS - 1);
    assert!(prep.z.len() == mp * q && prep.zt_pad().len() == q * mp);
    assert!(scratch.factor.len() >= k * mp && scratch.cross.len() >= k * q);
    assert!(scratch.row_coeffs.len() >= POINTS.min(k) * q);
    assert!(sum.as_deref().is_none_or(|s| s.len() == p_len));
    let full = k / POINTS * POINTS;
    const SHORT: u8 = RowExp::Short as u8;
    const HALF_SQUARED: u8 = RowExp::HalfSquared as u8;
    const REDUCED: u8 = RowExp::Reduced as u8;
    for start in (0..full).step_by(POINTS) {
        let sum = sum.as_deref_mut();
        let (s, o) = (&mut *scratch, &mut *out);
        match (exp, q == 8) {
            (RowExp::Short, true) => row_group::<SHORT, 8>(prep, s, start, o, sum),
            (RowExp::Short, false) => row_group::<SHORT, 0>(prep, s, start, o, sum),
            (RowExp::HalfSquared, true) => row_group::<HALF_SQUARED, 8>(prep, s, start, o, sum),
            (RowExp::HalfSquared, false) => row_group::<HALF_SQUARED, 0>(prep, s, start, o, sum),
            (RowExp::Reduced, true) => row_group::<REDUCED, 8>(prep, s, start, o, sum),
            (RowExp::Reduced, false) => row_group::<REDUCED, 0>(prep, s, start, o, sum),
        }
    }
    full
}

/// Cache lines of the next block prefetched per tile.
const PREFETCH: usize = 8;

/// [`super::psi2_tile_sums`] for Q = 8: each tile's rows in registers, summed down the
/// columns into `y`, then turned (an 8 x 8 transpose in 24 shuffles) and summed along the
/// rows into the row group's nine registers.
///
/// # Safety
/// The CPU must support AVX-512F.
#[target_feature(enable = "avx512f")]
pub(super) unsafe fn tile_sums(prep: &PsiPrep, g: &[f64], block: &[f64], out: TileSums<'_>) {
    let (m, mp) = (prep.m, prep.mp);
    let TileSums { diag, y, .. } = out;
    // What the unchecked loops rely on.
    assert!(prep.q == 8 && mp >= m + TILE - 1 && prep.z.len() == mp * 8);
    assert!(g.len() == m * (m + 1) / 2 && block.len() == g.len());
    assert!(diag.len() == m && y.len() == 9 * mp);
    let (gp, bp, zp, yp) = (g.as_ptr(), block.as_ptr(), prep.z.as_ptr(), y.as_mut_ptr());
    // The next point's block follows this one: fetched a few lines per tile, it is in the
    // cache when its tile pass starts (past the last block the addresses are outside the
    // buffer: prefetches do not fault, and `wrapping_add` keeps the arithmetic defined).
    let mut ahead = bp.wrapping_add(g.len());
    for a0 in (0..m).step_by(TILE) {
        let mut along = [_mm512_setzero_pd(); 9];
        for b0 in (a0..m).step_by(TILE) {
            for _ in 0..PREFETCH {
                _mm_prefetch::<_MM_HINT_T1>(ahead.cast());
                ahead = ahead.wrapping_add(8);
            }
            let tail = (u16::MAX >> (16 - (m - b0).min(TILE))) as u8;
            let mut rows = [_mm512_setzero_pd(); TILE];
            for (i, row) in rows.iter_mut().enumerate() {
                let a = a0 + i;
                if a >= m {
                    break;
                }
                // Lanes b with a < b < M; the packed entry of (a, b) is row_start(a) + b - a.
                let mask = if b0 == a0 {
                    tail & (0xfe << i) as u8
                } else {
                    tail
                };
                let off = packed_row_start(m, a) + b0 - a;
                *row = _mm512_mul_pd(
                    _mm512_maskz_loadu_pd(mask, gp.add(off)),
                    _mm512_maskz_loadu_pd(mask, bp.add(off)),
                );
            }
            // The first row group starts the down-column sums.
            let start = |yd: *const f64| {
                if a0 == 0 {
                    _mm512_setzero_pd()
                } else {
                    _mm512_loadu_pd(yd)
                }
            };
            // The nine sums interleaved row by row, each in row order.
            let mut down: [__m512d; 9] = std::array::from_fn(|d| start(yp.add(d * mp + b0)));
            for (i, row) in rows.iter().enumerate() {
                for (d, acc) in down[..8].iter_mut().enumerate() {
                    *acc = _mm512_fmadd_pd(*row, _mm512_set1_pd(*zp.add((a0 + i) * 8 + d)), *acc);
                }
                down[8] = _mm512_add_pd(down[8], *row);
            }
            for (d, acc) in down.iter().enumerate() {
                _mm512_storeu_pd(yp.add(d * mp + b0), *acc);
            }
            let cols = transpose(&rows);
            // Column by column, so that the eight sums advance side by side (each still adds
            // its columns in order).
            for (l, col) in cols.iter().enumerate() {
                for (d, al) in along[..8].iter_mut().enumerate() {
                    let zb = _mm512_set1_pd(*zp.add((b0 + l) * 8 + d));
                    *al = _mm512_fmadd_pd(*col, zb, *al);
                }
            }
            for col in &cols {
                along[8] = _mm512_add_pd(along[8], *col);
            }
        }
        for (d, al) in along.iter().enumerate() {
            let yd = yp.add(d * mp + a0);
            _mm512_storeu_pd(yd, _mm512_add_pd(_mm512_loadu_pd(yd), *al));
        }
    }
    for (a, dv) in diag.iter_mut().enumerate() {
        let p = packed_row_start(m, a);
        *dv = *gp.add(p) * *bp.add(p);
    }
}

/// The transpose of an 8 x 8 tile held as eight row registers.
#[inline]
#[target_feature(enable = "avx512f")]
unsafe fn transpose(r: &[__m512d; TILE]) -> [__m512d; TILE] {
    // Pairs of rows interleaved: t[2k] = (r[2k][j], r[2k+1][j]) for even j, t[2k+1] for odd j.
    let t: [__m512d; TILE] = std::array::from_fn(|k| {
        let (x, y) = (r[k & !1], r[k | 1]);
        if k % 2 == 0 {
            _mm512_unpacklo_pd(x, y)
        } else {
            _mm512_unpackhi_pd(x, y)
        }
    });
    // Quads: u[4h + c] holds column c (c < 4) of rows 4h..4h + 4, then column c + 4.
    let (lo, hi) = (
        _mm512_set_epi64(13, 12, 5, 4, 9, 8, 1, 0),
        _mm512_set_epi64(15, 14, 7, 6, 11, 10, 3, 2),
    );
    let u: [__m512d; TILE] = std::array::from_fn(|k| {
        let (h, c) = (k / 4, k % 4);
        let (x, y) = (t[4 * h + c % 2], t[4 * h + 2 + c % 2]);
        _mm512_permutex2var_pd(x, if c < 2 { lo } else { hi }, y)
    });
    std::array::from_fn(|j| {
        let (x, y) = (u[j % 4], u[4 + j % 4]);
        if j < 4 {
            _mm512_shuffle_f64x2::<0b01_00_01_00>(x, y)
        } else {
            _mm512_shuffle_f64x2::<0b11_10_11_10>(x, y)
        }
    })
}

/// [`super::chain::point_sums`] in five registers, Z's terms (if any) stored with a mask past M.
///
/// # Safety
/// The CPU must support AVX-512F.
#[target_feature(enable = "avx512f")]
pub(super) unsafe fn point_sums(
    inputs: [&[f64]; 5],
    m: usize,
    mu: f64,
    update: Option<ZUpdate<'_>>,
) -> [[f64; 8]; 5] {
    assert!(inputs.iter().all(|v| v.len() >= m.next_multiple_of(8)));
    assert!(update.as_ref().is_none_or(|u| u.zt.len() == m));
    let mut acc = [_mm512_setzero_pd(); 5];
    let mu = _mm512_set1_pd(mu);
    // Z's coefficients (-cz, cr, cw, 1 / den) broadcast, and where its terms go.
    let update = update.map(|u| {
        let coeffs = [-u.cz, u.cr, u.cw, u.inv_den].map(|c| _mm512_set1_pd(c));
        (coeffs, u.zt.as_mut_ptr())
    });
    for a0 in (0..m).step_by(8) {
        let [z, t, r, dg, y] = inputs.map(|v| _mm512_loadu_pd(v.as_ptr().add(a0)));
        let w = _mm512_sub_pd(z, mu);
        acc[0] = _mm512_fmadd_pd(t, w, acc[0]);
        acc[1] = _mm512_fmadd_pd(_mm512_mul_pd(t, w), w, acc[1]);
        acc[2] = _mm512_fmadd_pd(r, z, acc[2]);
        acc[3] = _mm512_fmadd_pd(_mm512_mul_pd(r, z), z, acc[3]);
        let tz = _mm512_fmadd_pd(dg, z, y);
        acc[4] = _mm512_fmadd_pd(tz, z, acc[4]);
        if let Some(([neg_cz, cr, cw, inv_den], zt)) = update {
            let lanes: __mmask8 = (u16::MAX >> (16 - (m - a0).min(8))) as u8;
            let psi2 = _mm512_fmadd_pd(r, _mm512_fmadd_pd(z, neg_cz, cr), _mm512_mul_pd(cw, tz));
            let psi1 = _mm512_mul_pd(_mm512_mul_pd(t, w), inv_den);
            let g = _mm512_maskz_loadu_pd(lanes, zt.add(a0));
            _mm512_mask_storeu_pd(
                zt.add(a0),
                lanes,
                _mm512_add_pd(g, _mm512_sub_pd(psi2, psi1)),
            );
        }
    }
    acc.map(|v| {
        let mut lanes = [0.0; 8];
        _mm512_storeu_pd(lanes.as_mut_ptr(), v);
        lanes
    })
}
