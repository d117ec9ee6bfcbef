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
        Self { kern: RbfGradient::zeros(q), z: vec![0.0; m * q] }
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

/// Runs `f` compiled with AVX2 when the CPU has it, so the elementwise loops (and `exp`)
/// vectorise 4-wide; plain multiply-adds (no FMA) keep results identical on every path.
#[inline(always)]
fn simd<R>(f: impl FnOnce() -> R) -> R {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx2")]
        unsafe fn avx2<R>(f: impl FnOnce() -> R) -> R {
            f()
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2, checked on the line above.
            return unsafe { avx2(f) };
        }
    }
    f()
}

/// `exp(x)` by Cody–Waite reduction and a degree-12 Taylor polynomial, branch-free so loops
/// over slices vectorise (the libm call does not). Relative error about 2 ulp.
#[inline(always)]
fn exp(x: f64) -> f64 {
    const SHIFT: f64 = 6_755_399_441_055_744.0; // 1.5 * 2^52: adding it rounds to an integer
    const LN2_HI: f64 = 6.931_471_803_691_238_164_9e-1; // low bits zero: k * LN2_HI is exact
    const LN2_LO: f64 = 1.908_214_929_270_587_700_02e-10;
    let xc = x.clamp(-708.0, 709.0);
    let t = xc * std::f64::consts::LOG2_E + SHIFT;
    let k = t - SHIFT;
    let r = (xc - k * LN2_HI) - k * LN2_LO;
    let mut p = 1.0 / 479_001_600.0;
    for c in [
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
    ] {
        p = p * r + c;
    }
    // The low mantissa bits of t hold k; shifting k + 1023 into the exponent field gives 2^k.
    let scale = f64::from_bits(t.to_bits().wrapping_add(1023) << 52);
    let y = p * scale;
    if x.is_nan() {
        x
    } else if x < -708.0 {
        0.0
    } else if x > 709.0 {
        f64::INFINITY
    } else {
        y
    }
}

#[inline(always)]
fn exp_in_place(v: &mut [f64]) {
    for x in v {
        *x = exp(*x);
    }
}

/// Sum with four interleaved accumulators: vectorises, and the order is fixed.
#[inline(always)]
fn sum4(a: &[f64]) -> f64 {
    let mut acc = [0.0; 4];
    let chunks = a.chunks_exact(4);
    let rest = chunks.remainder();
    for c in chunks {
        for k in 0..4 {
            acc[k] += c[k];
        }
    }
    let tail: f64 = rest.iter().sum();
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// Dot product with four interleaved accumulators.
#[inline(always)]
fn dot4(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0; 4];
    let ca = a.chunks_exact(4);
    let cb = b.chunks_exact(4);
    let tail: f64 = ca.remainder().iter().zip(cb.remainder()).map(|(x, y)| x * y).sum();
    for (x, y) in ca.zip(cb) {
        for k in 0..4 {
            acc[k] += x[k] * y[k];
        }
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// One point's psi1 row: `out[m] = psi1[n, m]`.
pub fn psi1_row(prep: &PsiPrep, mu: &[f64], s: &[f64], out: &mut [f64]) {
    simd(|| psi1_row_impl(prep, mu, s, out))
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

/// Chain rule of `dL_dpsi1[n, :]` through one point's psi1 row (`_psi1compDer`): adds into
/// `dmu`, `ds` (length Q) and, when given, the shared kernel/Z gradient.
pub fn psi1_row_grads(
    prep: &PsiPrep,
    mu: &[f64],
    s: &[f64],
    psi1: &[f64],
    dl_dpsi1: &[f64],
    t1: &mut [f64],
    dmu: &mut [f64],
    ds: &mut [f64],
    shared: Option<&mut SharedGrad>,
) {
    let m = prep.m;
    for ((t, p), g) in t1.iter_mut().zip(psi1).zip(dl_dpsi1) {
        *t = p * g;
    }
    let s1 = sum4(t1);
    let mut shared = shared;
    for d in 0..prep.q {
        let den = s[d] + prep.l2[d];
        let zt = &prep.zt[d * m..(d + 1) * m];
        let (mut a1, mut a2) = (0.0, 0.0);
        for (&t, &zv) in t1.iter().zip(zt) {
            let diff = zv - mu[d];
            a1 += t * diff;
            a2 += t * diff * diff;
        }
        dmu[d] += a1 / den;
        ds[d] += 0.5 * (a2 / den - s1) / den;
        if let Some(sh) = shared.as_deref_mut() {
            sh.kern.lengthscale[d] +=
                (a2 / den + s[d] * prep.inv_l2[d] * s1) * prep.lengthscale[d] / den;
            for (i, (&t, &zv)) in t1.iter().zip(zt).enumerate() {
                sh.z[i * prep.q + d] -= t * (zv - mu[d]) / den;
            }
        }
    }
    if let Some(sh) = shared {
        sh.kern.variance += s1 / prep.variance;
    }
}

/// One point's psi2 block `psi2n[m, m']` into `scratch.block` (upper triangle, m' >= m).
pub fn psi2_block(prep: &PsiPrep, mu: &[f64], s: &[f64], scratch: &mut PointScratch) {
    simd(|| psi2_block_impl(prep, mu, s, scratch))
}

#[inline(always)]
fn psi2_block_impl(prep: &PsiPrep, mu: &[f64], s: &[f64], scratch: &mut PointScratch) {
    let (m, q) = (prep.m, prep.q);
    let mut cst = 2.0 * prep.variance.ln();
    for d in 0..q {
        let dd = 1.0 / (2.0 * s[d] + prep.l2[d]);
        scratch.d[d] = dd;
        cst -= 0.5 * (2.0 * s[d] * prep.inv_l2[d]).ln_1p() + dd * mu[d] * mu[d];
    }
    scratch.h.fill(0.0);
    for d in 0..q {
        let dd = scratch.d[d];
        let zt = &prep.zt[d * m..(d + 1) * m];
        for (h, &zv) in scratch.h.iter_mut().zip(zt) {
            *h += dd * zv * (mu[d] - 0.25 * zv);
        }
    }
    for i in 0..m {
        let row = &mut scratch.block[i * m + i..(i + 1) * m];
        let base = cst + scratch.h[i];
        for ((o, &k), &h) in row.iter_mut().zip(&prep.kz[i * m + i..(i + 1) * m]).zip(&scratch.h[i..]) {
            *o = base + k + h;
        }
        for d in 0..q {
            let c = -0.5 * scratch.d[d] * prep.z[i * q + d];
            for (o, &zv) in row.iter_mut().zip(&prep.zt[d * m + i..(d + 1) * m]) {
                *o += c * zv;
            }
        }
        exp_in_place(row);
    }
}

/// Chain rule of a symmetric `g2 = dL_dpsi2` (M x M row-major) through the block in
/// `scratch.block` (`_psi2compDer` for one point). Adds into `dmu`, `ds` and, when given, the
/// shared kernel/Z gradient.
pub fn psi2_block_grads(
    prep: &PsiPrep,
    mu: &[f64],
    s: &[f64],
    g2: &[f64],
    scratch: &mut PointScratch,
    dmu: &mut [f64],
    ds: &mut [f64],
    shared: Option<&mut SharedGrad>,
) {
    simd(|| psi2_block_grads_impl(prep, mu, s, g2, scratch, dmu, ds, shared))
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn psi2_block_grads_impl(
    prep: &PsiPrep,
    mu: &[f64],
    s: &[f64],
    g2: &[f64],
    scratch: &mut PointScratch,
    dmu: &mut [f64],
    ds: &mut [f64],
    shared: Option<&mut SharedGrad>,
) {
    let (m, q) = (prep.m, prep.q);
    let PointScratch { block, d: dvec, t, r, wt, .. } = scratch;
    r.fill(0.0);
    wt.fill(0.0);
    let mut total = 0.0;
    for i in 0..m {
        let len = m - i;
        let t = &mut t[..len];
        for ((tv, &g), &p) in t.iter_mut().zip(&g2[i * m + i..(i + 1) * m]).zip(&block[i * m + i..(i + 1) * m]) {
            *tv = g * p;
        }
        let row_sum = sum4(t);
        total += 2.0 * row_sum - t[0];
        r[i] += row_sum;
        for (rv, &tv) in r[i + 1..].iter_mut().zip(&t[1..]) {
            *rv += tv;
        }
        for d in 0..q {
            let zrow = &prep.zt[d * m + i..(d + 1) * m];
            let wrow = &mut wt[d * m..(d + 1) * m];
            wrow[i] += dot4(t, zrow);
            let zi = prep.z[i * q + d];
            for (wv, &tv) in wrow[i + 1..].iter_mut().zip(&t[1..]) {
                *wv += tv * zi;
            }
        }
    }
    let mut shared = shared;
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
        dmu[d] += -2.0 * dd * st;
        ds[d] += 2.0 * dd * dd * st2 - dd * total;
        if let Some(sh) = shared.as_deref_mut() {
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
    if let Some(sh) = shared {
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
    ws.chunks.par_iter_mut().zip(psi1.par_chunks_mut(rows * m)).enumerate().for_each(
        |(c, (chunk, psi1_rows))| {
            chunk.psi2.fill(0.0);
            for (k, out) in psi1_rows.chunks_mut(m).enumerate() {
                let i = c * rows + k;
                let (mu_i, s_i) = (mu.row(i), s.row(i));
                psi1_row(prep, mu_i, s_i, out);
                psi2_block(prep, mu_i, s_i, &mut chunk.scratch);
                for a in 0..m {
                    let span = a * m + a..(a + 1) * m;
                    for (acc, &v) in chunk.psi2[span.clone()].iter_mut().zip(&chunk.scratch.block[span]) {
                        *acc += v;
                    }
                }
            }
        },
    );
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

/// Chain rule of `dL_dpsi1` (N x M row-major) and the symmetric `dL_dpsi2` (M x M row-major,
/// the same for every point) into mu and S (written to `dmu`, `ds`, N x Q, overwritten) and
/// the kernel and Z (returned). The psi0 part (`d sf2 += sum_n dL_dpsi0[n]`) is the caller's.
pub fn psi_gradients(
    prep: &PsiPrep,
    mu: &Matrix,
    s: &Matrix,
    psi1: &[f64],
    dl_dpsi1: &[f64],
    dl_dpsi2: &[f64],
    ws: &mut PsiWorkspace,
    dmu: &mut [f64],
    ds: &mut [f64],
) -> SharedGrad {
    let (n, m, q) = (mu.rows(), prep.m, prep.q);
    ws.ensure(n, m, q);
    let rows = ws.rows_per_chunk;
    ws.chunks
        .par_iter_mut()
        .zip(dmu.par_chunks_mut(rows * q))
        .zip(ds.par_chunks_mut(rows * q))
        .enumerate()
        .for_each(|(c, ((chunk, dmu_rows), ds_rows))| {
            let Chunk { scratch, shared, t1, .. } = chunk;
            shared.reset();
            dmu_rows.fill(0.0);
            ds_rows.fill(0.0);
            for (k, (dmu_i, ds_i)) in dmu_rows.chunks_mut(q).zip(ds_rows.chunks_mut(q)).enumerate() {
                let i = c * rows + k;
                let (mu_i, s_i) = (mu.row(i), s.row(i));
                let span = i * m..(i + 1) * m;
                psi1_row_grads(
                    prep,
                    mu_i,
                    s_i,
                    &psi1[span.clone()],
                    &dl_dpsi1[span],
                    t1,
                    dmu_i,
                    ds_i,
                    Some(shared),
                );
                psi2_block(prep, mu_i, s_i, scratch);
                psi2_block_grads(prep, mu_i, s_i, dl_dpsi2, scratch, dmu_i, ds_i, Some(shared));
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
    use super::exp;

    #[test]
    fn fast_exp_matches_libm() {
        let mut worst: f64 = 0.0;
        for k in 0..200_001 {
            let x = -700.0 + k as f64 * 0.0035;
            let rel = ((exp(x) - x.exp()) / x.exp()).abs();
            worst = worst.max(rel);
        }
        assert!(worst < 1e-15, "worst relative error {worst}");
        assert_eq!(exp(-1000.0), 0.0);
        assert!(exp(f64::NAN).is_nan());
        assert_eq!(exp(0.0), 1.0);
    }
}
