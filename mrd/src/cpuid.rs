//! Hiding AVX-512 from the whole process, so that a tier below it (`DRESSFLOW_SIMD=avx2`)
//! runs as on a CPU without it: faer's matrix products and its other kernels pick their
//! instructions by `is_x86_feature_detected!` themselves, which [`crate::simd`]'s switch does
//! not reach. Linux can make CPUID fault in a process (`arch_prctl(ARCH_SET_CPUID, 0)`, where
//! the CPU or hypervisor can trap it: `cpuid_fault` in `/proc/cpuinfo`); the fault handler
//! here runs the real CPUID and clears the AVX-512 feature bits of its answer.
//!
//! std reads the features once and keeps them, so [`hide_avx512`] must run before anything
//! asks (first thing in `main`), and before any thread is started: the setting is per thread
//! and only threads started after it inherit it. glibc picks its string functions before
//! `main`, so its `memset` keeps its AVX-512 version.
use std::sync::atomic::{AtomicBool, Ordering};

use thiserror::Error;

/// Why AVX-512 could not be hidden from the process.
#[derive(Debug, Error)]
pub enum HideError {
    #[error(
        "this CPU or its hypervisor cannot make CPUID fault ({0}), so faer and the other \
         libraries may still use AVX-512 while the MRD's kernels keep to the tier asked for; \
         time the AVX2 tier on a CPU without AVX-512 instead"
    )]
    NoFaulting(std::io::Error),
    #[error("installing the CPUID fault handler failed ({0}); AVX-512 stays visible")]
    Handler(std::io::Error),
    #[error("AVX-512 is hidden only on x86-64 Linux")]
    Unsupported,
}

/// Set once [`hide_avx512`] has succeeded.
static HIDDEN: AtomicBool = AtomicBool::new(false);

/// Makes every later CPUID of this process and of the threads it starts answer without
/// AVX-512. Call it first thing in `main` (see the module's doc). On a CPU without AVX-512
/// there is nothing to hide: it succeeds and changes nothing, whether or not CPUID can fault.
pub fn hide_avx512() -> Result<(), HideError> {
    if imp::hide()? {
        HIDDEN.store(true, Ordering::Relaxed);
    }
    Ok(())
}

/// Whether this process hides AVX-512 ([`hide_avx512`]), so that a report of the CPU's tiers
/// can say why AVX-512 is not among them.
pub fn avx512_hidden() -> bool {
    HIDDEN.load(Ordering::Relaxed)
}

#[cfg(all(target_os = "linux", target_arch = "x86_64"))]
mod imp {
    use super::HideError;
    use std::arch::x86_64::{__cpuid_count, CpuidResult};
    use std::io;
    use std::mem::MaybeUninit;
    use std::sync::OnceLock;

    /// `arch_prctl` codes (asm/prctl.h).
    const ARCH_SET_CPUID: libc::c_ulong = 0x1012;

    /// CPUID leaf 7 sub-leaf 0's AVX-512 bits: EBX F, DQ, IFMA, PF, ER, CD, BW, VL.
    const LEAF7_EBX: u32 =
        1 << 16 | 1 << 17 | 1 << 21 | 1 << 26 | 1 << 27 | 1 << 28 | 1 << 30 | 1 << 31;
    /// ECX: VBMI, VBMI2, VNNI, BITALG, VPOPCNTDQ.
    const LEAF7_ECX: u32 = 1 << 1 | 1 << 6 | 1 << 11 | 1 << 12 | 1 << 14;
    /// EDX: 4VNNIW, 4FMAPS, VP2INTERSECT, FP16.
    const LEAF7_EDX: u32 = 1 << 2 | 1 << 3 | 1 << 8 | 1 << 23;
    /// Leaf 7 sub-leaf 1: EAX BF16, EDX AVX10.
    const LEAF7_1_EAX: u32 = 1 << 5;
    const LEAF7_1_EDX: u32 = 1 << 19;

    /// The SIGSEGV action before ours (std's stack-overflow report), which gets every fault
    /// that is not a CPUID.
    static PREVIOUS: OnceLock<libc::sigaction> = OnceLock::new();

    fn set_faulting(fault: bool) -> io::Result<()> {
        // SAFETY: arch_prctl with ARCH_SET_CPUID takes an integer and touches no memory.
        let rc = unsafe { libc::syscall(libc::SYS_arch_prctl, ARCH_SET_CPUID, u64::from(!fault)) };
        if rc == 0 {
            Ok(())
        } else {
            Err(io::Error::last_os_error())
        }
    }

    /// CPUID's answer with the AVX-512 bits cleared.
    fn masked(leaf: u32, sub: u32, mut r: CpuidResult) -> CpuidResult {
        match (leaf, sub) {
            (7, 0) => {
                r.ebx &= !LEAF7_EBX;
                r.ecx &= !LEAF7_ECX;
                r.edx &= !LEAF7_EDX;
            }
            (7, 1) => {
                r.eax &= !LEAF7_1_EAX;
                r.edx &= !LEAF7_1_EDX;
            }
            _ => {}
        }
        r
    }

    extern "C" fn on_fault(_: libc::c_int, info: *mut libc::siginfo_t, ctx: *mut libc::c_void) {
        // SAFETY: the kernel passes a valid siginfo and ucontext to an SA_SIGINFO handler. A
        // CPUID that faults is a general protection fault (SI_KERNEL) at the instruction, so
        // its two bytes at RIP were just fetched and can be read.
        unsafe {
            let uc = &mut *(ctx as *mut libc::ucontext_t);
            let regs = &mut uc.uc_mcontext.gregs;
            let rip = regs[libc::REG_RIP as usize] as *const [u8; 2];
            if (*info).si_code == libc::SI_KERNEL && rip.read_unaligned() == [0x0f, 0xa2] {
                let (leaf, sub) = (
                    regs[libc::REG_RAX as usize] as u32,
                    regs[libc::REG_RCX as usize] as u32,
                );
                // The setting is this thread's: let the real instruction through once.
                let _ = set_faulting(false);
                let r = masked(leaf, sub, __cpuid_count(leaf, sub));
                let _ = set_faulting(true);
                // CPUID writes the 32-bit registers, which clears their upper halves.
                regs[libc::REG_RAX as usize] = i64::from(r.eax);
                regs[libc::REG_RBX as usize] = i64::from(r.ebx);
                regs[libc::REG_RCX as usize] = i64::from(r.ecx);
                regs[libc::REG_RDX as usize] = i64::from(r.edx);
                regs[libc::REG_RIP as usize] += 2;
                return;
            }
            // Not ours: put the previous action back; the instruction faults again into it.
            if let Some(previous) = PREVIOUS.get() {
                libc::sigaction(libc::SIGSEGV, previous, std::ptr::null_mut());
            } else {
                libc::signal(libc::SIGSEGV, libc::SIG_DFL);
            }
        }
    }

    /// Whether CPUID reports any of the bits [`masked`] clears, read directly (std's answer
    /// would be kept).
    fn has_avx512() -> bool {
        // Leaf 7 only where leaf 0 says it exists.
        __cpuid_count(0, 0).eax >= 7
            && [(7, 0), (7, 1)].into_iter().any(|(leaf, sub)| {
                let r = __cpuid_count(leaf, sub);
                masked(leaf, sub, r) != r
            })
    }

    /// Hides AVX-512, or answers `false` where the CPU has none to hide.
    pub(super) fn hide() -> Result<bool, HideError> {
        if !has_avx512() {
            return Ok(false);
        }
        // SAFETY: sigaction with a zeroed, then filled struct; the handler is async-signal
        // safe (register arithmetic, two syscalls, CPUID).
        unsafe {
            let mut old = MaybeUninit::<libc::sigaction>::zeroed();
            let mut new: libc::sigaction = std::mem::zeroed();
            new.sa_sigaction = on_fault as *const () as usize;
            new.sa_flags = libc::SA_SIGINFO | libc::SA_ONSTACK;
            libc::sigemptyset(&mut new.sa_mask);
            if libc::sigaction(libc::SIGSEGV, &new, old.as_mut_ptr()) != 0 {
                return Err(HideError::Handler(io::Error::last_os_error()));
            }
            let _ = PREVIOUS.set(old.assume_init());
            if let Err(e) = set_faulting(true) {
                libc::sigaction(
                    libc::SIGSEGV,
                    PREVIOUS.get().expect("set above"),
                    std::ptr::null_mut(),
                );
                return Err(HideError::NoFaulting(e));
            }
        }
        Ok(true)
    }
}

#[cfg(not(all(target_os = "linux", target_arch = "x86_64")))]
mod imp {
    pub(super) fn hide() -> Result<bool, super::HideError> {
        Err(super::HideError::Unsupported)
    }
}
