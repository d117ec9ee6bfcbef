//! SIMD tiers: each kernel is written once, generic over pulp's [`pulp::Simd`], and runs on
//! the widest tier the CPU has (AVX-512, AVX2 + FMA, NEON, else scalar) unless
//! `DRESSFLOW_SIMD` or [`force`] picks another, so every tier can be tested and timed on one
//! machine. Every tier performs the same IEEE operations lane by lane in the same order
//! (the kernels fix the order of every sum in blocks of eight lanes, whatever the register
//! width), so the kernels agree bit for bit on every tier. faer's products, Cholesky and
//! reductions pick their own width from the CPU, so a whole evaluation differs between a CPU
//! with AVX-512 and one without in a few values, by about 1e-14 relative
//! (`tests/hide_avx512.rs`); training amplifies that into another path.
//! [`confine_process`] takes AVX-512 from faer too, so a tier below it runs as on such a CPU.
use std::fmt;
use std::str::FromStr;
use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::OnceLock;

use thiserror::Error;

/// The environment variable that forces a tier.
pub const ENV: &str = "DRESSFLOW_SIMD";

/// An instruction set the kernels are compiled for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Tier {
    /// One lane; fused multiply-adds in software where the CPU has no FMA unit.
    Scalar = 1,
    /// x86-64 AVX2 + FMA (pulp's `V3`): four lanes.
    Avx2 = 2,
    /// x86-64 AVX-512 F/BW/CD/DQ/VL (pulp's `V4`): eight lanes.
    Avx512 = 3,
    /// aarch64 NEON: two lanes.
    Neon = 4,
}

/// Every tier, narrowest first.
pub const TIERS: [Tier; 4] = [Tier::Scalar, Tier::Neon, Tier::Avx2, Tier::Avx512];

/// A tier that cannot be chosen.
#[derive(Debug, Error, PartialEq, Eq)]
pub enum SimdError {
    #[error("{ENV}={value:?} is not a SIMD tier: use one of {}", names(TIERS))]
    Unknown { value: String },
    #[error(
        "{ENV}={tier}: this CPU has no {tier}; unset {ENV} or use one of {}",
        names(available())
    )]
    Unavailable { tier: Tier },
}

fn names(tiers: impl IntoIterator<Item = Tier>) -> String {
    tiers
        .into_iter()
        .map(|t| t.name())
        .collect::<Vec<_>>()
        .join(", ")
}

impl Tier {
    /// The name `DRESSFLOW_SIMD` takes.
    pub fn name(self) -> &'static str {
        match self {
            Tier::Scalar => "scalar",
            Tier::Avx2 => "avx2",
            Tier::Avx512 => "avx512",
            Tier::Neon => "neon",
        }
    }

    /// Whether this CPU can run the tier.
    pub fn is_available(self) -> bool {
        let tokens = tokens();
        match self {
            Tier::Scalar => true,
            #[cfg(target_arch = "x86_64")]
            Tier::Avx2 => tokens.v3.is_some(),
            #[cfg(target_arch = "x86_64")]
            Tier::Avx512 => tokens.v4.is_some(),
            #[cfg(target_arch = "aarch64")]
            Tier::Neon => tokens.neon.is_some(),
            #[allow(unreachable_patterns)]
            _ => false,
        }
    }

    fn from_u8(v: u8) -> Option<Tier> {
        TIERS.into_iter().find(|t| *t as u8 == v)
    }
}

impl fmt::Display for Tier {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Tier {
    type Err = SimdError;

    fn from_str(s: &str) -> Result<Self, SimdError> {
        TIERS
            .into_iter()
            .find(|t| t.name().eq_ignore_ascii_case(s.trim()))
            .ok_or_else(|| SimdError::Unknown {
                value: s.to_string(),
            })
    }
}

/// pulp's tokens for the tiers this CPU has, detected once.
#[derive(Clone, Copy)]
struct Tokens {
    #[cfg(target_arch = "x86_64")]
    v3: Option<pulp::x86::V3>,
    #[cfg(target_arch = "x86_64")]
    v4: Option<pulp::x86::V4>,
    #[cfg(target_arch = "aarch64")]
    neon: Option<pulp::aarch64::Neon>,
}

fn tokens() -> &'static Tokens {
    static TOKENS: OnceLock<Tokens> = OnceLock::new();
    TOKENS.get_or_init(|| Tokens {
        #[cfg(target_arch = "x86_64")]
        v3: pulp::x86::V3::try_new(),
        #[cfg(target_arch = "x86_64")]
        v4: pulp::x86::V4::try_new(),
        #[cfg(target_arch = "aarch64")]
        neon: pulp::aarch64::Neon::try_new(),
    })
}

/// The tiers this CPU can run, narrowest first.
pub fn available() -> Vec<Tier> {
    TIERS.into_iter().filter(|t| t.is_available()).collect()
}

/// The widest tier this CPU has.
pub fn best() -> Tier {
    available().pop().unwrap_or(Tier::Scalar)
}

/// The tier `DRESSFLOW_SIMD` asks for (the best one when it is unset or empty), or why it
/// cannot be had. Binaries call this at start so that a wrong value fails loudly; the
/// kernels themselves read the variable once and fall back to [`best`] with a warning.
pub fn from_env() -> Result<Tier, SimdError> {
    match std::env::var(ENV) {
        Ok(v) if !v.trim().is_empty() => {
            let tier: Tier = v.parse()?;
            if tier.is_available() {
                Ok(tier)
            } else {
                Err(SimdError::Unavailable { tier })
            }
        }
        _ => Ok(best()),
    }
}

/// At a binary's start, before anything reads the CPU's features: where `DRESSFLOW_SIMD`
/// asks for a tier below AVX-512 on x86-64, hides AVX-512 from the whole process, faer's
/// kernels included ([`crate::cpuid`]), so that the tier runs as on a CPU without it.
/// `None` where there is nothing to hide.
pub fn confine_process() -> Option<Result<(), crate::cpuid::HideError>> {
    let tier: Tier = std::env::var(ENV).ok()?.parse().ok()?;
    (cfg!(target_arch = "x86_64") && matches!(tier, Tier::Scalar | Tier::Avx2))
        .then(crate::cpuid::hide_avx512)
}

/// Warns, once tracing is up, where [`confine_process`] was asked to hide AVX-512 and could not.
pub fn warn_unconfined(confined: Option<Result<(), crate::cpuid::HideError>>) {
    if let Some(Err(e)) = confined {
        tracing::warn!("{e}");
    }
}

/// The tier [`force`] set (0: none).
static FORCED: AtomicU8 = AtomicU8::new(0);

/// Runs every kernel of this process on `tier` from now on (benchmarks and tests compare
/// tiers this way), or says why the CPU cannot.
pub fn force(tier: Tier) -> Result<(), SimdError> {
    if !tier.is_available() {
        return Err(SimdError::Unavailable { tier });
    }
    FORCED.store(tier as u8, Ordering::Relaxed);
    Ok(())
}

/// The tier the kernels run on: the forced one, else `DRESSFLOW_SIMD`'s, else the best.
pub fn active() -> Tier {
    if let Some(t) = Tier::from_u8(FORCED.load(Ordering::Relaxed)) {
        return t;
    }
    static FROM_ENV: OnceLock<Tier> = OnceLock::new();
    *FROM_ENV.get_or_init(|| {
        from_env().unwrap_or_else(|e| {
            tracing::warn!("{e}; the MRD runs on {}", best());
            best()
        })
    })
}

/// A kernel generic over the tier it runs on ([`simd_dispatch!`] writes these).
pub(crate) trait Kernel {
    type Output;
    fn run<S: crate::lanes::Simd>(self, simd: S) -> Self::Output;
}

/// A kernel and the token of the tier it is to run on, for pulp's [`pulp::Simd::vectorize`],
/// which compiles `with_simd` (and everything inlined into it) for that tier's instructions.
struct OnTier<K, T>(K, T);

impl<K: Kernel, T: crate::lanes::Simd> pulp::WithSimd for OnTier<K, T> {
    type Output = K::Output;

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) -> K::Output {
        self.0.run(self.1)
    }
}

/// Runs `kernel` on the active tier, compiled for its instruction set.
#[inline(always)]
pub(crate) fn dispatch<K: Kernel>(kernel: K) -> K::Output {
    use pulp::Simd;
    #[allow(unused_variables)]
    let tokens = tokens();
    match active() {
        #[cfg(target_arch = "x86_64")]
        Tier::Avx512 => {
            if let Some(s) = tokens.v4 {
                return Simd::vectorize(s, OnTier(kernel, s));
            }
        }
        #[cfg(target_arch = "x86_64")]
        Tier::Avx2 => {
            if let Some(s) = tokens.v3 {
                return Simd::vectorize(s, OnTier(kernel, s));
            }
        }
        #[cfg(target_arch = "aarch64")]
        Tier::Neon => {
            if let Some(s) = tokens.neon {
                return Simd::vectorize(s, OnTier(kernel, s));
            }
        }
        _ => {}
    }
    let s = pulp::Scalar::new();
    Simd::vectorize(s, OnTier(kernel, s))
}

/// Defines `$name`, which runs `$imp(simd, args..)` through [`dispatch`] on the active tier:
/// `$imp` is generic over `S: lanes::Simd` and `#[inline(always)]`, so it (with the block
/// operations and `mul_add`s in it) is compiled once per tier with that tier's
/// instructions. Borrowed arguments share the lifetime `'a`.
macro_rules! simd_dispatch {
    ($(#[$meta:meta])* $vis:vis fn $name:ident => $imp:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)?) => {
        $(#[$meta])*
        $vis fn $name<'a>($($arg: $ty),*) $(-> $ret)? {
            struct Op<'a> {
                $($arg: $ty,)*
                _borrows: std::marker::PhantomData<&'a ()>,
            }
            impl $crate::simd::Kernel for Op<'_> {
                type Output = simd_dispatch!(@out $($ret)?);
                #[inline(always)]
                fn run<S: $crate::lanes::Simd>(self, simd: S) -> Self::Output {
                    let Op { $($arg,)* .. } = self;
                    $imp(simd, $($arg),*)
                }
            }
            $crate::simd::dispatch(Op { $($arg,)* _borrows: std::marker::PhantomData })
        }
    };
    (@out) => { () };
    (@out $ret:ty) => { $ret };
}

/// `f` on every tier this CPU has, narrowest first, each result beside its tier; the
/// tier forced before is restored after. Tests that force tiers in one process take turns.
#[cfg(test)]
pub(crate) fn on_every_tier<R>(mut f: impl FnMut(Tier) -> R) -> Vec<(Tier, R)> {
    static TURN: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _turn = TURN.lock().unwrap_or_else(|e| e.into_inner());
    let before = FORCED.load(Ordering::Relaxed);
    let out = available()
        .into_iter()
        .map(|t| {
            FORCED.store(t as u8, Ordering::Relaxed);
            (t, f(t))
        })
        .collect();
    FORCED.store(before, Ordering::Relaxed);
    out
}

/// Asserts that `f` gives the same bits on every tier this CPU has as on the scalar tier.
#[cfg(test)]
pub(crate) fn assert_same_bits_on_every_tier(what: &str, mut f: impl FnMut() -> Vec<f64>) {
    let bits = |v: Vec<f64>| v.into_iter().map(f64::to_bits).collect::<Vec<_>>();
    let runs = on_every_tier(|_| bits(f()));
    let (scalar, want) = &runs[0];
    assert_eq!(*scalar, Tier::Scalar);
    for (tier, got) in &runs[1..] {
        let first = got.iter().zip(want).position(|(g, w)| g != w);
        assert!(
            first.is_none() && got.len() == want.len(),
            "{what}: {tier} differs from scalar at entry {first:?} of {}",
            want.len()
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiers_parse_by_name_and_unknown_names_say_the_choices() {
        assert_eq!("AVX2".parse::<Tier>(), Ok(Tier::Avx2));
        assert_eq!(" scalar ".parse::<Tier>(), Ok(Tier::Scalar));
        let e = "sse9".parse::<Tier>().unwrap_err();
        assert_eq!(
            e.to_string(),
            "DRESSFLOW_SIMD=\"sse9\" is not a SIMD tier: use one of scalar, neon, avx2, avx512"
        );
    }

    #[test]
    fn scalar_is_always_available_and_an_absent_tier_cannot_be_forced() {
        assert!(Tier::Scalar.is_available());
        assert_eq!(available()[0], Tier::Scalar);
        let absent = TIERS.into_iter().find(|t| !t.is_available());
        let absent = absent.expect("no CPU has both NEON and AVX2");
        let e = force(absent).unwrap_err();
        assert!(e.to_string().contains("this CPU has no"), "{e}");
    }
}
