//! The FTZ/DAZ guard the psi passes (and their callers) run under: subnormal terms of
//! products of exponentials otherwise cost a microcode assist each.

/// While alive, this thread's SSE/AVX arithmetic flushes subnormal results to zero and reads
/// subnormal inputs as zero (MXCSR's FTZ and DAZ bits), as the psi passes run (and so does
/// any rayon job the thread takes up while it waits). Their terms are products of
/// exponentials; at a line-search trial far from the data many fall below 2^-1022, where
/// each operation takes a microcode assist: single evaluations took 20-60 ms instead of 3.
/// Against sums of order one such values are far under the rounding: the recipe trains to
/// the same bits with and without the flush.
pub(crate) struct FlushSubnormals {
    #[cfg(target_arch = "x86_64")]
    saved: u32,
}

#[cfg(target_arch = "x86_64")]
mod mxcsr {
    /// Flush-to-zero and denormals-are-zero.
    pub const FTZ_DAZ: u32 = 0x8040;

    pub fn get() -> u32 {
        let mut v = 0u32;
        // SAFETY: STMXCSR stores the 32-bit register to the given address, which is `v`.
        unsafe {
            std::arch::asm!("stmxcsr [{}]", in(reg) &mut v, options(nostack, preserves_flags))
        };
        v
    }

    pub fn set(v: u32) {
        // SAFETY: LDMXCSR loads the register from `v`; the bits set are defined control bits.
        unsafe {
            std::arch::asm!("ldmxcsr [{}]", in(reg) &v, options(nostack, preserves_flags, readonly))
        };
    }
}

impl FlushSubnormals {
    pub(crate) fn new() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            let saved = mxcsr::get();
            mxcsr::set(saved | mxcsr::FTZ_DAZ);
            Self { saved }
        }
        #[cfg(not(target_arch = "x86_64"))]
        Self {}
    }
}

impl Drop for FlushSubnormals {
    fn drop(&mut self) {
        #[cfg(target_arch = "x86_64")]
        mxcsr::set(self.saved);
    }
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    use super::*;

    #[test]
    fn subnormals_are_flushed_inside_the_guard_only() {
        let tiny = || std::hint::black_box(1e-300) * std::hint::black_box(1e-10);
        assert!(tiny() > 0.0, "gradual underflow outside");
        {
            let _flush = FlushSubnormals::new();
            assert_eq!(tiny(), 0.0);
            // A subnormal input reads as zero.
            assert_eq!(std::hint::black_box(f64::MIN_POSITIVE / 4.0) * 4.0, 0.0);
        }
        assert!(tiny() > 0.0, "the guard restores the thread's mode");
    }
}
