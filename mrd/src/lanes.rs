//! Blocks of eight f64 lanes, the unit in which every kernel orders its sums, and their
//! operations on any [`Simd`] tier: one register on AVX-512, two on AVX2, four on NEON,
//! eight scalars. An operation is the same IEEE operation in every lane on every tier, so a
//! kernel written in blocks gives the same bits on each.
use pulp::Simd as _;

/// pulp's [`pulp::Simd`] and the two operations it has no generic form of: the integer
/// shift that builds `2^k` from exponent bits (each tier's is one instruction), and the
/// transpose of an 8 x 8 tile of blocks (each tier's shuffles).
pub(crate) trait Simd: pulp::Simd {
    /// `2^k` in each lane where `t`'s low mantissa bits hold the integer `k` (`t = k + 1.5 *
    /// 2^52`), `k + 1023` shifted into the exponent field.
    fn pow2_of_shifted(self, t: Self::f64s) -> Self::f64s;

    /// Lane `l` of block `i` into lane `i` of block `l`: moves only, so the same bits on
    /// every tier, and in registers where a tier has the shuffles (through memory, a tile's
    /// turn cost as much as its sums).
    fn transpose(self, rows: &[Block; LANES]) -> [Block; LANES];
}

impl Simd for pulp::Scalar {
    #[inline(always)]
    fn pow2_of_shifted(self, t: f64) -> f64 {
        f64::from_bits(t.to_bits().wrapping_add(1023) << 52)
    }

    #[inline(always)]
    fn transpose(self, rows: &[Block; LANES]) -> [Block; LANES] {
        std::array::from_fn(|l| Block(std::array::from_fn(|i| rows[i].0[l])))
    }
}

/// A vector tier: `pow2_of_shifted` adds the bias and shifts it into the exponent with
/// `$shl`; `transpose` is `$transpose`.
macro_rules! vector_tier {
    ($(#[$cfg:meta])* $tier:ty => $shl:ident, $transpose:ident) => {
        $(#[$cfg])*
        impl Simd for $tier {
            #[inline(always)]
            fn pow2_of_shifted(self, t: Self::f64s) -> Self::f64s {
                let biased = self.add_u64s(self.transmute_u64s_f64s(t), self.splat_u64s(1023));
                self.transmute_f64s_u64s(self.$shl::<52>(biased))
            }

            #[inline(always)]
            fn transpose(self, rows: &[Block; LANES]) -> [Block; LANES] {
                $transpose(self, rows)
            }
        }
    };
}

vector_tier!(#[cfg(target_arch = "x86_64")] pulp::x86::V3 => shl_const_u64x4, transpose_v3);
vector_tier!(#[cfg(target_arch = "x86_64")] pulp::x86::V4 => shl_const_u64x8, transpose_v4);
vector_tier!(#[cfg(target_arch = "aarch64")] pulp::aarch64::Neon => shl_const_u64x2, transpose_neon);

/// Register `k` of a block on tier `S`, as the tier's intrinsic type `T`.
#[inline(always)]
fn reg<S: pulp::Simd, T: pulp::bytemuck::AnyBitPattern>(b: &Block, k: usize) -> T {
    pulp::cast(regs::<S>(b)[k])
}

/// Sets register `k` of a block on tier `S` from the tier's intrinsic type `T`.
#[inline(always)]
fn set_reg<S: pulp::Simd, T: pulp::bytemuck::NoUninit>(b: &mut Block, k: usize, v: T) {
    regs_mut::<S>(b)[k] = pulp::cast(v);
}

/// AVX2: a block is two registers, so the tile is four 4 x 4 tiles, each turned by two
/// unpacks and a lane permute per register.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn transpose_v3(simd: pulp::x86::V3, rows: &[Block; LANES]) -> [Block; LANES] {
    use std::arch::x86_64::__m256d;
    type V3 = pulp::x86::V3;
    let avx = simd.avx;
    let mut cols = [Block::ZERO; LANES];
    for rh in 0..2 {
        for ch in 0..2 {
            let [a, b, c, d]: [__m256d; 4] =
                std::array::from_fn(|k| reg::<V3, _>(&rows[4 * rh + k], ch));
            let (t0, t1) = (avx._mm256_unpacklo_pd(a, b), avx._mm256_unpackhi_pd(a, b));
            let (t2, t3) = (avx._mm256_unpacklo_pd(c, d), avx._mm256_unpackhi_pd(c, d));
            let turned = [
                avx._mm256_permute2f128_pd::<0x20>(t0, t2),
                avx._mm256_permute2f128_pd::<0x20>(t1, t3),
                avx._mm256_permute2f128_pd::<0x31>(t0, t2),
                avx._mm256_permute2f128_pd::<0x31>(t1, t3),
            ];
            for (k, col) in turned.into_iter().enumerate() {
                set_reg::<V3, _>(&mut cols[4 * ch + k], rh, col);
            }
        }
    }
    cols
}

/// AVX-512: a block is one register; pairs of rows interleaved, then quads by a two-source
/// permute, then halves by a 128-bit shuffle (24 shuffles).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn transpose_v4(simd: pulp::x86::V4, rows: &[Block; LANES]) -> [Block; LANES] {
    use std::arch::x86_64::__m512d;
    type V4 = pulp::x86::V4;
    let f = simd.avx512f;
    let r: [__m512d; LANES] = std::array::from_fn(|i| reg::<V4, _>(&rows[i], 0));
    // t[2k] holds (r[2k][j], r[2k+1][j]) for even j, t[2k+1] the same for odd j.
    let t: [__m512d; LANES] = std::array::from_fn(|k| {
        let (x, y) = (r[k & !1], r[k | 1]);
        if k % 2 == 0 {
            f._mm512_unpacklo_pd(x, y)
        } else {
            f._mm512_unpackhi_pd(x, y)
        }
    });
    // u[4h + c] holds column c of rows 4h..4h + 4, then column c + 4 (c < 4).
    let (lo, hi) = (
        f._mm512_set_epi64(13, 12, 5, 4, 9, 8, 1, 0),
        f._mm512_set_epi64(15, 14, 7, 6, 11, 10, 3, 2),
    );
    let u: [__m512d; LANES] = std::array::from_fn(|k| {
        let (h, c) = (k / 4, k % 4);
        let (x, y) = (t[4 * h + c % 2], t[4 * h + 2 + c % 2]);
        f._mm512_permutex2var_pd(x, if c < 2 { lo } else { hi }, y)
    });
    std::array::from_fn(|j| {
        let (x, y) = (u[j % 4], u[4 + j % 4]);
        let col = if j < 4 {
            f._mm512_shuffle_f64x2::<0b01_00_01_00>(x, y)
        } else {
            f._mm512_shuffle_f64x2::<0b11_10_11_10>(x, y)
        };
        let mut b = Block::ZERO;
        set_reg::<V4, _>(&mut b, 0, col);
        b
    })
}

/// NEON: a block is four registers of two lanes, so the tile is sixteen 2 x 2 tiles, each
/// turned by two zips.
#[cfg(target_arch = "aarch64")]
#[inline(always)]
fn transpose_neon(simd: pulp::aarch64::Neon, rows: &[Block; LANES]) -> [Block; LANES] {
    use std::arch::aarch64::float64x2_t;
    type Neon = pulp::aarch64::Neon;
    let n = simd.neon;
    let mut cols = [Block::ZERO; LANES];
    for i in 0..LANES / 2 {
        for c in 0..LANES / 2 {
            let a: float64x2_t = reg::<Neon, _>(&rows[2 * i], c);
            let b: float64x2_t = reg::<Neon, _>(&rows[2 * i + 1], c);
            set_reg::<Neon, _>(&mut cols[2 * c], i, n.vzip1q_f64(a, b));
            set_reg::<Neon, _>(&mut cols[2 * c + 1], i, n.vzip2q_f64(a, b));
        }
    }
    cols
}

/// Lanes per block.
pub(crate) const LANES: usize = 8;

/// Eight lanes, 64-byte aligned so that a block is one cache line and one AVX-512 register.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[repr(C, align(64))]
pub(crate) struct Block(pub [f64; LANES]);

impl Block {
    pub const ZERO: Block = Block([0.0; LANES]);

    #[inline(always)]
    pub fn splat(v: f64) -> Block {
        Block([v; LANES])
    }

    /// The first eight entries of `s`.
    #[inline(always)]
    pub fn load(s: &[f64]) -> Block {
        Block(s[..LANES].try_into().expect("eight lanes"))
    }

    /// The first `min(8, len)` entries of `s`, zero past them (a whole block in one move
    /// where `s` has eight).
    #[inline(always)]
    pub fn load_partial(s: &[f64]) -> Block {
        if s.len() >= LANES {
            return Block::load(s);
        }
        let mut b = Block::ZERO;
        for (d, v) in b.0.iter_mut().zip(s) {
            *d = *v;
        }
        b
    }

    #[inline(always)]
    pub fn store(self, s: &mut [f64]) {
        s[..LANES].copy_from_slice(&self.0);
    }

    /// Stores the first `min(8, len)` lanes into `s`.
    #[inline(always)]
    pub fn store_partial(self, s: &mut [f64]) {
        if s.len() >= LANES {
            return self.store(s);
        }
        for (d, v) in s.iter_mut().zip(self.0) {
            *d = v;
        }
    }

    /// The lanes summed from the first to the last.
    #[inline(always)]
    pub fn sum(self) -> f64 {
        self.0.iter().sum()
    }
}

/// The block as the tier's registers.
#[inline(always)]
fn regs<S: pulp::Simd>(b: &Block) -> &[S::f64s] {
    S::as_simd_f64s(&b.0).0
}

#[inline(always)]
fn regs_mut<S: pulp::Simd>(b: &mut Block) -> &mut [S::f64s] {
    S::as_mut_simd_f64s(&mut b.0).0
}

/// Block operations register by register, as plain loops: a closure would be compiled apart
/// from the tier's instructions (only what is inlined into the dispatch is), and the pulp
/// call inside it would stay a call.
macro_rules! block_op {
    ($(#[$meta:meta])* $name:ident($($arg:ident),+) => $op:ident) => {
        $(#[$meta])*
        #[inline(always)]
        pub fn $name(self, $($arg: Block),+) -> Block {
            let mut out = Block::ZERO;
            $(let $arg = regs::<S>(&$arg);)+
            for (i, o) in regs_mut::<S>(&mut out).iter_mut().enumerate() {
                *o = self.0.$op($($arg[i]),+);
            }
            out
        }
    };
}

/// The block operations of one tier.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Ops<S>(pub S);

impl<S: Simd> Ops<S> {
    block_op!(add(a, b) => add_f64s);
    block_op!(sub(a, b) => sub_f64s);
    block_op!(mul(a, b) => mul_f64s);
    block_op!(
        /// `a b + c`, fused (one rounding) on every tier.
        fma(a, b, c) => mul_add_f64s
    );
    block_op!(
        /// `-(a b) + c`, fused.
        fnma(a, b, c) => negate_mul_add_f64s
    );
    block_op!(
        /// [`Simd::pow2_of_shifted`] of each lane.
        pow2_of_shifted(t) => pow2_of_shifted
    );

    /// [`Simd::transpose`].
    #[inline(always)]
    pub fn transpose(self, rows: &[Block; LANES]) -> [Block; LANES] {
        self.0.transpose(rows)
    }

    /// The lanes `from..to` of `a`, zero elsewhere.
    #[inline(always)]
    pub fn keep(self, a: Block, from: usize, to: usize) -> Block {
        const IOTA: Block = Block([0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]);
        let s = self.0;
        let (lo, hi, zero) = (
            s.splat_f64s(from as f64),
            s.splat_f64s(to as f64),
            s.splat_f64s(0.0),
        );
        let mut out = Block::ZERO;
        let (a, lane) = (regs::<S>(&a), regs::<S>(&IOTA));
        for (i, o) in regs_mut::<S>(&mut out).iter_mut().enumerate() {
            let x = s.select_f64s(s.less_than_f64s(lane[i], lo), zero, a[i]);
            *o = s.select_f64s(s.less_than_f64s(lane[i], hi), x, zero);
        }
        out
    }

    /// Each lane clamped to `[lo, hi]`, NaN kept (as `f64::clamp`).
    #[inline(always)]
    pub fn clamp(self, a: Block, lo: f64, hi: f64) -> Block {
        let s = self.0;
        let (lo, hi) = (s.splat_f64s(lo), s.splat_f64s(hi));
        let mut out = Block::ZERO;
        let a = regs::<S>(&a);
        for (i, o) in regs_mut::<S>(&mut out).iter_mut().enumerate() {
            let x = s.select_f64s(s.less_than_f64s(a[i], lo), lo, a[i]);
            *o = s.select_f64s(s.greater_than_f64s(x, hi), hi, x);
        }
        out
    }
}

/// Asks for the cache line at `p` ahead of its reads (into L2), where the CPU has the hint;
/// a prefetch never faults, so `p` may point past a buffer. The psi blocks stream through
/// memory (8 MB a pass at N = 200, M = 100) from row starts too many for the hardware's
/// stream detection.
#[inline(always)]
pub(crate) fn prefetch_read(p: *const f64) {
    #[cfg(target_arch = "x86_64")]
    prefetch::<{ std::arch::x86_64::_MM_HINT_T1 }>(p);
    #[cfg(not(target_arch = "x86_64"))]
    let _ = p;
}

/// Asks for the cache line at `p` ahead of writes to it (as [`prefetch_read`], for writing).
#[inline(always)]
pub(crate) fn prefetch_write(p: *const f64) {
    #[cfg(target_arch = "x86_64")]
    prefetch::<{ std::arch::x86_64::_MM_HINT_ET0 }>(p);
    #[cfg(not(target_arch = "x86_64"))]
    let _ = p;
}

#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn prefetch<const HINT: i32>(p: *const f64) {
    // SAFETY: PREFETCH (SSE, in every x86-64) only hints the cache; it never faults.
    unsafe { std::arch::x86_64::_mm_prefetch::<HINT>(p.cast()) };
}
