//! Psi statistics of q(X) = prod_n N(mu_n, diag S_n) for the RBF-ARD kernel, and their
//! chain rule (GPy `rbf_psi_comp.py`: `psicomputations`, `_psi1compDer`, `_psi2compDer`).
//!
//! psi1 and psi2 are formed in log space and exponentiated, as GPy does. psi2 is never stored
//! as N x M x M: each point's M x M block is built, used and dropped (only its upper triangle,
//! the block is symmetric). Points are processed in fixed chunks in parallel and the chunk
//! partial sums are added in chunk order, so results are bit-identical run to run and do not
//! depend on the number of threads. The gradient pass rebuilds each block rather than keeping
//! N blocks, because dL_dpsi2 is known only after psi2 has been summed.
//!
//! For one point, with `d_q = 1/(2 S_q + l_q^2)`, the exponent of `psi2n[m, m']` splits into an
//! n-independent part `-sum_q (z_mq - z_m'q)^2 / (4 l_q^2)` (kept exact, precomputed), per-row
//! terms, and a cross term `-sum_q d_q z_mq z_m'q / 2`; the gradients need only the block's row
//! sums `r`, its product with Z (`W = T Z`) and its total, which is how GPy's vectorised
//! `Lpsi2sum / Lpsi2Z / Lpsi2Z2 / Lpsi2Z2p` contractions read when expanded.
use rayon::prelude::*;

use crate::kern::{Rbf, RbfGradient};
use crate::matrix::Matrix;

/// Quantities of one view's kernel and Z shared by every point.
#[derive(Clone, Debug)]
pub struct PsiPrep {
    m: usize,
    q: usize,
    variance: f64,
    lengthscale: Vec<f64>,
    l2: Vec<f64>,
    inv_l2: Vec<f64>,
    /// Z (M x Q) row-major.
    z: Vec<f64>,
    /// Z transposed (Q x M), so loops over m are contiguous.
    zt: Vec<f64>,
    /// `-sum_q (z_m - z_m')^2 / (4 l_q^2)`, M x M row-major.
    kz: Vec<f64>,
    /// M ones, to take row sums with the same lane-blocked `dot`.
    ones: Vec<f64>,
}

impl PsiPrep {
    pub fn new(kern: &Rbf, z: &Matrix) -> Self {
        let (m, q) = (z.rows(), z.cols());
        let l2: Vec<f64> = kern.lengthscale.iter().map(|l| l * l).collect();
        let inv_l2 = kern.inv_l2();
        let mut zt = vec![0.0; q * m];
        for i in 0..m {
            for d in 0..q {
                zt[d * m + i] = z.get(i, d);
            }
        }
        let mut kz = vec![0.0; m * m];
        for i in 0..m {
            for j in i..m {
                let v: f64 = (0..q)
                    .map(|d| {
                        let dz = z.get(i, d) - z.get(j, d);
                        -0.25 * dz * dz * inv_l2[d]
                    })
                    .sum();
                kz[i * m + j] = v;
                kz[j * m + i] = v;
            }
        }
        Self {
            m,
            q,
            variance: kern.variance,
            lengthscale: kern.lengthscale.clone(),
            l2,
            inv_l2,
            z: z.data().to_vec(),
            zt,
            kz,
            ones: vec![1.0; m],
        }
    }

    pub fn num_inducing(&self) -> usize {
        self.m
    }

    pub fn input_dim(&self) -> usize {
        self.q
    }
}

/// Gradient accumulators for the parameters shared by all points: kernel and Z.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SharedGrad {
    pub kern: RbfGradient,
    /// M x Q row-major.
    pub z: Vec<f64>,
}

impl SharedGrad {
    pub fn zeros(m: usize, q: usize) -> Self {
        Self {
            kern: RbfGradient::zeros(q),
            z: vec![0.0; m * q],
        }
    }

    fn reset(&mut self) {
        self.kern.variance = 0.0;
        self.kern.lengthscale.fill(0.0);
        self.z.fill(0.0);
    }

    /// Adds `other` (callers add chunks in a fixed order).
    pub fn add(&mut self, other: &SharedGrad) {
        self.kern.add(&other.kern);
        for (a, b) in self.z.iter_mut().zip(&other.z) {
            *a += b;
        }
    }
}

/// Per-thread buffers for one point's psi2 block and its contractions.
#[derive(Clone, Debug, Default)]
pub struct PointScratch {
    /// The psi2n block (upper triangle, M x M row-major).
    pub block: Vec<f64>,
    h: Vec<f64>,
    d: Vec<f64>,
    t: Vec<f64>,
    r: Vec<f64>,
    /// `W'` = (T Z)' (Q x M).
    wt: Vec<f64>,
}

impl PointScratch {
    pub fn new(m: usize, q: usize) -> Self {
        Self {
            block: vec![0.0; m * m],
            h: vec![0.0; m],
            d: vec![0.0; q],
            t: vec![0.0; m],
            r: vec![0.0; m],
            wt: vec![0.0; q * m],
        }
    }

    fn fits(&self, m: usize, q: usize) -> bool {
        self.block.len() == m * m && self.wt.len() == q * m
    }
}

/// Defines `$name`, which runs `$imp` compiled for AVX2 + FMA when the CPU has them (the
/// lane-blocked loops and `exp` then vectorise with fused multiply-adds), else portably.
macro_rules! simd_dispatch {
    ($(#[$meta:meta])* pub fn $name:ident => $imp:ident($($arg:ident: $ty:ty),* $(,)?)) => {
        $(#[$meta])*
        pub fn $name($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2,fma")]
                unsafe fn fast($($arg: $ty),*) {
                    $imp($($arg),*)
                }
                if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                    // SAFETY: the CPU supports AVX2 and FMA, checked on the line above.
                    return unsafe { fast($($arg),*) };
                }
            }
            $imp($($arg),*)
        }
    };
}

/// Accumulator lanes of the dot products (two AVX2 registers).
const LANES: usize = 8;

/// `exp` of W lanes by Cody–Waite reduction and a degree-12 Taylor polynomial, branch-free
/// and staged coefficient by coefficient so the lanes form independent FMA chains (the libm
/// call neither vectorises nor pipelines). Relative error about 2 ulp on [-708, 709];
/// outside, the argument is clamped (below: ~3e-308 instead of 0, harmless in a sum of
/// exponentials; NaN stays NaN).
#[inline(always)]
fn exp_lanes<const W: usize>(x: &mut [f64; W]) {
    const SHIFT: f64 = 6_755_399_441_055_744.0; // 1.5 * 2^52: adding it rounds to an integer
                                                // ln 2 split as fdlibm does; LN2_HI has zero low bits, so k * LN2_HI is exact.
    const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000);
    const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76);
    const COEFFS: [f64; 12] = [
        1.0 / 39_916_800.0,
        1.0 / 3_628_800.0,
        1.0 / 362_880.0,
        1.0 / 40_320.0,
        1.0 / 5_040.0,
        1.0 / 720.0,
        1.0 / 120.0,
        1.0 / 24.0,
        1.0 / 6.0,
        0.5,
        1.0,
        1.0,
    ];
    let mut t = [0.0; W];
    let mut r = [0.0; W];
    for l in 0..W {
        let xc = x[l].clamp(-708.0, 709.0);
        t[l] = xc.mul_add(std::f64::consts::LOG2_E, SHIFT);
        let k = t[l] - SHIFT;
        r[l] = (-k).mul_add(LN2_LO, (-k).mul_add(LN2_HI, xc));
    }
    let mut p = [1.0f64 / 479_001_600.0; W];
    for c in COEFFS {
        for l in 0..W {
            p[l] = p[l].mul_add(r[l], c);
        }
    }
    for l in 0..W {
        // The low mantissa bits of t hold k; shifting k + 1023 into the exponent gives 2^k.
        x[l] = p[l] * f64::from_bits(t[l].to_bits().wrapping_add(1023) << 52);
    }
}

/// `exp` of every entry: blocks of 16 and 4 lanes, then single lanes.
#[inline(always)]
fn exp_in_place(v: &mut [f64]) {
    let mut blocks = v.chunks_exact_mut(16);
    for b in &mut blocks {
        exp_lanes::<16>(b.try_into().expect("16 lanes"));
    }
    let mut quads = blocks.into_remainder().chunks_exact_mut(4);
    for b in &mut quads {
        exp_lanes::<4>(b.try_into().expect("4 lanes"));
    }
    for x in quads.into_remainder() {
        exp_lanes::<1>(std::slice::from_mut(x).try_into().expect("1 lane"));
    }
}

/// Where one point's gradient goes: its own mu and S rows, and (training only) the shared
/// kernel/Z accumulator.
pub struct PointGrad<'a> {
    pub dmu: &'a mut [f64],
    pub ds: &'a mut [f64],
    pub shared: Option<&'a mut SharedGrad>,
}

simd_dispatch! {
    /// One point's psi1 row: `out[m] = psi1[n, m]`.
    pub fn psi1_row => psi1_row_impl(prep: &PsiPrep, mu: &[f64], s: &[f64], out: &mut [f64])
}

#[inline(always)]
fn psi1_row_impl(prep: &PsiPrep, mu: &[f64], s: &[f64], out: &mut [f64]) {
    let m = prep.m;
    let log_det: f64 = (0..prep.q).map(|d| (s[d] * prep.inv_l2[d]).ln_1p()).sum();
    out.fill(prep.variance.ln() - 0.5 * log_det);
    for d in 0..prep.q {
        let half_inv_den = 0.5 / (s[d] + prep.l2[d]);
        let zt = &prep.zt[d * m..(d + 1) * m];
        for (o, &zv) in out.iter_mut().zip(zt) {
            let diff = mu[d] - zv;
            *o -= diff * diff * half_inv_den;
        }
    }
    exp_in_place(out);
}

simd_dispatch! {
    /// Chain rule of `dL_dpsi1[n, :]` through one point's psi1 row (`_psi1compDer`); `t1` is
    /// scratch of length M.
    pub fn psi1_row_grads => psi1_row_grads_impl(
        prep: &PsiPrep, mu: &[f64], s: &[f64], psi1: &[f64], dl_dpsi1: &[f64], t1: &mut [f64],
        out: &mut PointGrad<'_>,
    )
}

#[inline(always)]
fn psi1_row_grads_impl(
    prep: &PsiPrep,
    mu: &[f64],
    s: &[f64],
    psi1: &[f64],
    dl_dpsi1: &[f64],
    t1: &mut [f64],
    out: &mut PointGrad<'_>,
) {
    let m = prep.m;
    for ((t, p), g) in t1.iter_mut().zip(psi1).zip(dl_dpsi1) {
        *t = p * g;
    }
    let s1: f64 = t1.iter().sum();
    for d in 0..prep.q {
        let den = s[d] + prep.l2[d];
        let zt = &prep.zt[d * m..(d + 1) * m];
        let (mut a1, mut a2) = (0.0, 0.0);
        for (&t, &zv) in t1.iter().zip(zt) {
            let diff = zv - mu[d];
            a1 += t * diff;
            a2 += t * diff * diff;
        }
        out.dmu[d] += a1 / den;
        out.ds[d] += 0.5 * (a2 / den - s1) / den;
        if let Some(sh) = out.shared.as_deref_mut() {
            sh.kern.lengthscale[d] +=
                (a2 / den + s[d] * prep.inv_l2[d] * s1) * prep.lengthscale[d] / den;
            for (i, (&t, &zv)) in t1.iter().zip(zt).enumerate() {
                sh.z[i * prep.q + d] -= t * (zv - mu[d]) / den;
            }
        }
    }
    if let Some(sh) = out.shared.as_deref_mut() {
        sh.kern.variance += s1 / prep.variance;
    }
}

simd_dispatch! {
    /// One point's psi2 block `psi2n[m, m']` into `scratch.block` (upper triangle, m' >= m).
    pub fn psi2_block => psi2_block_impl(prep: &PsiPrep, mu: &[f64], s: &[f64], scratch: &mut PointScratch)
}

#[inline(always)]
fn psi2_block_impl(prep: &PsiPrep, mu: &[f64], s: &[f64], scratch: &mut PointScratch) {
    let (m, q) = (prep.m, prep.q);
    let PointScratch {
        block, h, d: dvec, ..
    } = scratch;
    let mut cst = 2.0 * prep.variance.ln();
    for k in 0..q {
        let dd = 1.0 / (2.0 * s[k] + prep.l2[k]);
        dvec[k] = dd;
        cst -= 0.5 * (2.0 * s[k] * prep.inv_l2[k]).ln_1p() + dd * mu[k] * mu[k];
    }
    h.fill(0.0);
    for k in 0..q {
        let dd = dvec[k];
        for (hv, &zv) in h.iter_mut().zip(&prep.zt[k * m..(k + 1) * m]) {
            *hv += dd * zv * (mu[k] - 0.25 * zv);
        }
    }
    for i in 0..m {
        let row = &mut block[i * m + i..(i + 1) * m];
        let base = cst + h[i];
        for ((o, &kz), &hv) in row
            .iter_mut()
            .zip(&prep.kz[i * m + i..(i + 1) * m])
            .zip(&h[i..])
        {
            *o = base + kz + hv;
        }
        for (k, (&dd, &zik)) in dvec.iter().zip(&prep.z[i * q..(i + 1) * q]).enumerate() {
            axpy(row, -0.5 * dd * zik, &prep.zt[k * m + i..(k + 1) * m]);
        }
        exp_in_place(row);
    }
}

/// `y += a x`.
#[inline(always)]
fn axpy(y: &mut [f64], a: f64, x: &[f64]) {
    for (yv, &xv) in y.iter_mut().zip(x) {
        *yv = xv.mul_add(a, *yv);
    }
}

/// `sum_j a_j b_j` with LANES interleaved accumulators (vectorises; fixed order).
#[inline(always)]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0; LANES];
    let (ca, cb) = (a.chunks_exact(LANES), b.chunks_exact(LANES));
    let tail: f64 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ca.zip(cb) {
        let (x, y): (&[f64; LANES], &[f64; LANES]) = (x.try_into().unwrap(), y.try_into().unwrap());
        for l in 0..LANES {
            acc[l] = x[l].mul_add(y[l], acc[l]);
        }
    }
    acc.iter().sum::<f64>() + tail
}

simd_dispatch! {
    /// Chain rule of a symmetric `g2 = dL_dpsi2` (M x M row-major) through the block in
    /// `scratch.block` (`_psi2compDer` for one point).
    pub fn psi2_block_grads => psi2_block_grads_impl(
        prep: &PsiPrep, mu: &[f64], s: &[f64], g2: &[f64], scratch: &mut PointScratch,
        out: &mut PointGrad<'_>,
    )
}

#[inline(always)]
fn psi2_block_grads_impl(
    prep: &PsiPrep,
    mu: &[f64],
    s: &[f64],
    g2: &[f64],
    scratch: &mut PointScratch,
    out: &mut PointGrad<'_>,
) {
    let (m, q) = (prep.m, prep.q);
    let PointScratch {
        block,
        d: dvec,
        r,
        wt,
        t,
        ..
    } = scratch;
    r.fill(0.0);
    wt.fill(0.0);
    let mut total = 0.0;
    // Row i of T = g2 .* psi2n: the diagonal, then the strict upper part (m' > i), whose
    // entries also stand for the mirrored lower ones.
    for i in 0..m {
        let t0 = g2[i * m + i] * block[i * m + i];
        let up = i * m + i + 1..(i + 1) * m;
        let t = &mut t[..m - i - 1];
        for ((tv, &g), &p) in t.iter_mut().zip(&g2[up.clone()]).zip(&block[up]) {
            *tv = g * p;
        }
        let upper = dot(t, &prep.ones[..t.len()]);
        axpy(&mut r[i + 1..], 1.0, t);
        total += t0 + 2.0 * upper;
        r[i] += t0 + upper;
        for k in 0..q {
            let zk = &prep.zt[k * m..(k + 1) * m];
            let wk = &mut wt[k * m..(k + 1) * m];
            wk[i] += t0 * zk[i] + dot(t, &zk[i + 1..]);
            axpy(&mut wk[i + 1..], zk[i], t);
        }
    }
    for d in 0..q {
        let dd = dvec[d];
        let zt = &prep.zt[d * m..(d + 1) * m];
        let wrow = &wt[d * m..(d + 1) * m];
        let (mut rz, mut rz2, mut zw) = (0.0, 0.0, 0.0);
        for ((&rv, &zv), &wv) in r.iter().zip(zt).zip(wrow) {
            rz += rv * zv;
            rz2 += rv * zv * zv;
            zw += zv * wv;
        }
        // sum T t and sum T t^2 with t = mu - zbar; sum T dz^2 with dz = z_m - z_m'.
        let st = mu[d] * total - rz;
        let st2 = mu[d] * mu[d] * total - 2.0 * mu[d] * rz + 0.5 * (rz2 + zw);
        out.dmu[d] += -2.0 * dd * st;
        out.ds[d] += 2.0 * dd * dd * st2 - dd * total;
        if let Some(sh) = out.shared.as_deref_mut() {
            let l = prep.lengthscale[d];
            let sdz2 = 2.0 * rz2 - 2.0 * zw;
            sh.kern.lengthscale[d] += total * 2.0 * s[d] * dd / l
                + sdz2 * 0.5 * prep.inv_l2[d] / l
                + 2.0 * l * dd * dd * st2;
            let (cw, cr) = (prep.inv_l2[d] - dd, 2.0 * dd * mu[d]);
            let cz = prep.inv_l2[d] + dd;
            for (i, ((&rv, &zv), &wv)) in r.iter().zip(zt).zip(wrow).enumerate() {
                sh.z[i * q + d] += wv * cw + rv * (cr - zv * cz);
            }
        }
    }
    if let Some(sh) = out.shared.as_deref_mut() {
        sh.kern.variance += 2.0 * total / prep.variance;
    }
}

/// One chunk of points: its scratch and partial sums.
#[derive(Clone, Debug, Default)]
struct Chunk {
    scratch: PointScratch,
    /// Partial psi2 over the chunk's points (upper triangle, M x M).
    psi2: Vec<f64>,
    shared: SharedGrad,
    t1: Vec<f64>,
}

/// Reusable buffers for the streamed psi passes of one view.
#[derive(Clone, Debug, Default)]
pub struct PsiWorkspace {
    chunks: Vec<Chunk>,
    rows_per_chunk: usize,
}

impl PsiWorkspace {
    /// Sizes the buffers for `n` points, `m` inducing points and `q` latent dims. The chunking
    /// depends on `n` only, which is what makes the reduction order fixed.
    fn ensure(&mut self, n: usize, m: usize, q: usize) {
        let rows = n.div_ceil(16).max(8);
        let count = n.div_ceil(rows);
        let fits = self.rows_per_chunk == rows
            && self.chunks.len() == count
            && self.chunks.first().is_some_and(|c| c.scratch.fits(m, q));
        if !fits {
            self.rows_per_chunk = rows;
            self.chunks = (0..count)
                .map(|_| Chunk {
                    scratch: PointScratch::new(m, q),
                    psi2: vec![0.0; m * m],
                    shared: SharedGrad::zeros(m, q),
                    t1: vec![0.0; m],
                })
                .collect();
        }
    }
}

/// psi1 (N x M row-major, written to `psi1`) and psi2 = sum_n psi2n (returned, M x M full).
pub fn psi_statistics(
    prep: &PsiPrep,
    mu: &Matrix,
    s: &Matrix,
    ws: &mut PsiWorkspace,
    psi1: &mut [f64],
) -> Vec<f64> {
    let (n, m, q) = (mu.rows(), prep.m, prep.q);
    ws.ensure(n, m, q);
    let rows = ws.rows_per_chunk;
    ws.chunks
        .par_iter_mut()
        .zip(psi1.par_chunks_mut(rows * m))
        .enumerate()
        .for_each(|(c, (chunk, psi1_rows))| {
            chunk.psi2.fill(0.0);
            for (k, out) in psi1_rows.chunks_mut(m).enumerate() {
                let i = c * rows + k;
                let (mu_i, s_i) = (mu.row(i), s.row(i));
                psi1_row(prep, mu_i, s_i, out);
                psi2_block(prep, mu_i, s_i, &mut chunk.scratch);
                for a in 0..m {
                    let span = a * m + a..(a + 1) * m;
                    for (acc, &v) in chunk.psi2[span.clone()]
                        .iter_mut()
                        .zip(&chunk.scratch.block[span])
                    {
                        *acc += v;
                    }
                }
            }
        });
    let mut psi2 = vec![0.0; m * m];
    for chunk in &ws.chunks {
        for (acc, &v) in psi2.iter_mut().zip(&chunk.psi2) {
            *acc += v;
        }
    }
    for a in 0..m {
        for b in 0..a {
            psi2[a * m + b] = psi2[b * m + a];
        }
    }
    psi2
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
/// the kernel and Z (returned). The psi0 part (`d sf2 += sum_n dL_dpsi0[n]`) is the caller's.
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
    ws.ensure(n, m, q);
    let rows = ws.rows_per_chunk;
    ws.chunks
        .par_iter_mut()
        .zip(dmu.par_chunks_mut(rows * q))
        .zip(ds.par_chunks_mut(rows * q))
        .enumerate()
        .for_each(|(c, ((chunk, dmu_rows), ds_rows))| {
            let Chunk {
                scratch,
                shared,
                t1,
                ..
            } = chunk;
            shared.reset();
            dmu_rows.fill(0.0);
            ds_rows.fill(0.0);
            for (k, (dmu_i, ds_i)) in dmu_rows
                .chunks_mut(q)
                .zip(ds_rows.chunks_mut(q))
                .enumerate()
            {
                let i = c * rows + k;
                let (mu_i, s_i) = (mu.row(i), s.row(i));
                let span = i * m..(i + 1) * m;
                let mut out = PointGrad {
                    dmu: dmu_i,
                    ds: ds_i,
                    shared: Some(&mut *shared),
                };
                psi1_row_grads(
                    prep,
                    mu_i,
                    s_i,
                    &psi1[span.clone()],
                    &dl_dpsi1[span],
                    t1,
                    &mut out,
                );
                psi2_block(prep, mu_i, s_i, scratch);
                psi2_block_grads(prep, mu_i, s_i, dl_dpsi2, scratch, &mut out);
            }
        });
    let mut total = SharedGrad::zeros(m, q);
    for chunk in &ws.chunks {
        total.add(&chunk.shared);
    }
    total
}

/// The full symmetric psi2n block of one point (for predictions at uncertain inputs).
pub fn psi2_point_full(prep: &PsiPrep, mu: &[f64], s: &[f64], scratch: &mut PointScratch) {
    psi2_block(prep, mu, s, scratch);
    let m = prep.m;
    for a in 0..m {
        for b in 0..a {
            scratch.block[a * m + b] = scratch.block[b * m + a];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::exp_in_place;

    #[test]
    fn fast_exp_matches_libm() {
        let xs: Vec<f64> = (0..200_001).map(|k| -700.0 + k as f64 * 0.0035).collect();
        let mut ys = xs.clone();
        exp_in_place(&mut ys);
        let worst = xs
            .iter()
            .zip(&ys)
            .map(|(x, y)| ((y - x.exp()) / x.exp()).abs())
            .fold(0.0, f64::max);
        assert!(worst < 1e-15, "worst relative error {worst}");
        let mut special = [-1000.0, f64::NAN, 0.0];
        exp_in_place(&mut special);
        assert!(special[0] < 1e-307 && special[1].is_nan() && special[2] == 1.0);
    }
}
