//! Blocks of eight f64 lanes, the unit in which every kernel orders its sums, and their
//! operations on any [`Simd`] tier: one register on AVX-512, two on AVX2, four on NEON,
//! eight scalars. An operation is the same IEEE operation in every lane on every tier, so a
//! kernel written in blocks gives the same bits on each.
use pulp::Simd as _;

/// pulp's [`pulp::Simd`] and the one operation it has no generic form of: the integer
/// shift that builds `2^k` from exponent bits (each tier's is one instruction).
pub(crate) trait Simd: pulp::Simd {
    /// `2^k` in each lane where `t`'s low mantissa bits hold the integer `k` (`t = k + 1.5 *
    /// 2^52`), `k + 1023` shifted into the exponent field.
    fn pow2_of_shifted(self, t: Self::f64s) -> Self::f64s;
}

impl Simd for pulp::Scalar {
    #[inline(always)]
    fn pow2_of_shifted(self, t: f64) -> f64 {
        f64::from_bits(t.to_bits().wrapping_add(1023) << 52)
    }
}

/// `pow2_of_shifted` of a vector tier: add the bias, shift into the exponent with `$shl`.
macro_rules! pow2_by_shift {
    ($(#[$cfg:meta])* $tier:ty => $shl:ident) => {
        $(#[$cfg])*
        impl Simd for $tier {
            #[inline(always)]
            fn pow2_of_shifted(self, t: Self::f64s) -> Self::f64s {
                let biased = self.add_u64s(self.transmute_u64s_f64s(t), self.splat_u64s(1023));
                self.transmute_f64s_u64s(self.$shl::<52>(biased))
            }
        }
    };
}

pow2_by_shift!(#[cfg(target_arch = "x86_64")] pulp::x86::V3 => shl_const_u64x4);
pow2_by_shift!(#[cfg(target_arch = "x86_64")] pulp::x86::V4 => shl_const_u64x8);
pow2_by_shift!(#[cfg(target_arch = "aarch64")] pulp::aarch64::Neon => shl_const_u64x2);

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
