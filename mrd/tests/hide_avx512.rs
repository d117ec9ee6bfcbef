//! `mrd::cpuid::hide_avx512` against the real CPU: after it, std (and so faer, pulp and
//! every library that asks it) sees no AVX-512, raw CPUID answers without it in every
//! thread, a fault that is not a CPUID still reaches std's handler, and one bound + gradient
//! with faer's narrower kernels agrees to 1e-12 with the AVX-512 ones. Hiding is for the
//! whole process and std keeps the CPU's features from the first question, so each check
//! runs in a child process of this test binary ([`child`]); the tests themselves never hide.
#![cfg(all(target_os = "linux", target_arch = "x86_64"))]

mod support;

use std::arch::x86_64::__cpuid_count;
use std::path::Path;
use std::process::{Command, Output};

use mrd::kern::Rbf;
use mrd::simd::Tier;
use mrd::{Mrd, MrdParams, ViewParams};
use support::*;

/// The child's role, set by [`run_child`].
const ROLE: &str = "DRESSFLOW_TEST_CPUID_ROLE";

/// Bit `bit` of CPUID leaf 7's EBX, read directly (std's answer is cached).
fn cpuid_leaf7_ebx(bit: u32) -> bool {
    __cpuid_count(7, 0).ebx & (1 << bit) != 0
}

/// AVX-512 F in CPUID leaf 7.
fn cpuid_avx512f() -> bool {
    cpuid_leaf7_ebx(16)
}

/// Whether this machine can show anything: AVX-512 to hide, and CPUID faulting to hide it.
fn can_hide() -> bool {
    let faulting = std::fs::read_to_string("/proc/cpuinfo")
        .map(|s| s.split_whitespace().any(|w| w == "cpuid_fault"))
        .unwrap_or(false);
    if !(faulting && cpuid_avx512f()) {
        eprintln!("no AVX-512 or no cpuid_fault on this CPU: nothing to hide, nothing to check");
    }
    faulting && cpuid_avx512f()
}

/// This test binary again, running only [`child`] as `role`, under `runner` (a program and
/// its arguments) where it is given.
fn child_command(role: &str, runner: &[&str]) -> Command {
    let exe = std::env::current_exe().unwrap();
    let mut c = match runner.split_first() {
        Some((program, args)) => {
            let mut c = Command::new(program);
            c.args(args).arg(exe);
            c
        }
        None => Command::new(exe),
    };
    c.args(["child", "--exact", "--nocapture"]).env(ROLE, role);
    c
}

/// [`child_command`] run as `role`; `None` where [`can_hide`] says there is nothing to check.
fn run_child(role: &str, env: &[(&str, &str)]) -> Option<Output> {
    can_hide().then(|| {
        child_command(role, &[])
            .envs(env.iter().copied())
            .output()
            .expect("the test binary runs again")
    })
}

/// The children's entry: does nothing unless [`ROLE`] is set.
#[test]
fn child() {
    match std::env::var(ROLE).as_deref() {
        Ok("hide") => hide_and_look(),
        Ok("overflow") => overflow_after_hiding(),
        Ok("nothing") => nothing_to_hide(),
        Ok(path) if path.starts_with("evaluate:") => {
            // As a binary does it: DRESSFLOW_SIMD=avx2 hides AVX-512 first thing.
            mrd::simd::confine_process()
                .expect("DRESSFLOW_SIMD asks for a tier below AVX-512")
                .expect("hidden");
            write_evaluation(Path::new(&path["evaluate:".len()..]));
        }
        _ => {}
    }
}

fn hide_and_look() {
    mrd::cpuid::hide_avx512().expect("hidden");
    assert!(!std::arch::is_x86_feature_detected!("avx512f"));
    assert!(!std::arch::is_x86_feature_detected!("avx512vl"));
    assert!(!cpuid_avx512f(), "raw CPUID in this thread");
    let in_new_thread = std::thread::spawn(cpuid_avx512f).join().unwrap();
    assert!(!in_new_thread, "raw CPUID in a thread started after");
    assert!(!mrd::simd::available().contains(&Tier::Avx512));
    // What is not AVX-512 stays: SSE2 is in every x86-64 CPU.
    assert!(std::arch::is_x86_feature_detected!("sse2"));
    // faer now takes its narrower kernels; its products are still right.
    let (n, k) = (67, 41);
    let a = faer::Mat::<f64>::from_fn(n, k, |i, j| ((i * 7 + j * 3) % 11) as f64 - 5.0);
    let b = faer::Mat::<f64>::from_fn(k, n, |i, j| ((i * 5 + j * 2) % 13) as f64 - 6.0);
    let c = &a * &b;
    for i in 0..n {
        for j in 0..n {
            let want: f64 = (0..k).map(|l| a[(i, l)] * b[(l, j)]).sum();
            assert_eq!(c[(i, j)], want, "entry ({i}, {j})");
        }
    }
    println!("hidden");
}

/// A stack overflow after hiding: std's report, not a hang in the CPUID handler.
fn overflow_after_hiding() {
    mrd::cpuid::hide_avx512().expect("hidden");
    fn deeper(n: u64) -> u64 {
        if n == u64::MAX {
            return n;
        }
        let pad = std::hint::black_box([n; 64]);
        deeper(n + 1) + pad[3]
    }
    std::hint::black_box(deeper(0));
}

/// On a CPU without AVX-512 hiding succeeds whether or not CPUID can fault, and leaves the
/// features as they were (a binary asking for the AVX2 tier there must not warn).
fn nothing_to_hide() {
    assert!(
        !cpuid_avx512f(),
        "the child must run on a CPU without AVX-512"
    );
    mrd::cpuid::hide_avx512().expect("nothing to hide is no error");
    assert!(!mrd::cpuid::avx512_hidden(), "nothing was hidden");
    assert!(std::arch::is_x86_feature_detected!("avx2"));
    assert!(cpuid_leaf7_ebx(5), "raw CPUID still answers AVX2");
    println!("nothing to hide");
}

/// The emulated CPU without AVX-512 that [`nothing_to_hide`] runs on: user-mode QEMU, which
/// also cannot make CPUID fault, so hiding there would have failed.
const QEMU: &str = "qemu-x86_64";

#[test]
fn on_a_cpu_without_avx512_there_is_nothing_to_hide() {
    let out = child_command("nothing", &[QEMU, "-cpu", "Haswell"])
        .output()
        .unwrap_or_else(|e| {
            panic!("{QEMU} does not run ({e}): install qemu-user, as scripts/test.sh does")
        });
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && stdout.contains("nothing to hide"),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn after_hiding_no_library_sees_avx512() {
    let Some(out) = run_child("hide", &[]) else {
        return;
    };
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && stdout.contains("hidden"),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn a_fault_that_is_not_cpuid_still_reaches_std() {
    let Some(out) = run_child("overflow", &[]) else {
        return;
    };
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "the overflow must end the child");
    assert!(
        stderr.contains("has overflowed its stack"),
        "std's report expected, got: {stderr}"
    );
}

/// GPy's exported start of the HSI2020 recipe (demonstration 3), with unit kernel variances
/// and noise 0.01: a well-conditioned point, where the noise floor is far below 1e-12.
fn start() -> Mrd {
    let g = json("gpy-golden/hsi2020-demo3.json");
    let init = &g["init"];
    let views = ["Y0", "Y1"]
        .iter()
        .map(|y| ViewParams {
            y: matrix(&g["train"][y]),
            kernel: Rbf::new(1.0, vector(&init["lengthscale"])).unwrap(),
            noise_variance: 0.01,
        })
        .collect();
    Mrd::new(MrdParams {
        mu: matrix(&init["mu"]),
        s: matrix(&init["S"]),
        z: matrix(&init["Z"]),
        views,
    })
    .unwrap()
}

/// The bound, then the gradient, at [`start`] on the AVX2 tier of the MRD's kernels.
fn evaluation() -> Vec<f64> {
    mrd::simd::force(Tier::Avx2).expect("an AVX-512 CPU has AVX2");
    let mut m = start();
    let mut out = vec![m.evaluation().unwrap().bound];
    out.extend(m.gradient_flat().unwrap());
    out
}

fn write_evaluation(path: &Path) {
    let text: Vec<String> = evaluation()
        .iter()
        .map(|v| v.to_bits().to_string())
        .collect();
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    std::fs::write(path, text.join("\n")).unwrap();
}

#[test]
fn faer_without_avx512_agrees_to_1e12() {
    let dir = std::env::temp_dir().join(format!("dressflow-cpuid-{}", std::process::id()));
    let path = dir.join("evaluation");
    let role = format!("evaluate:{}", path.display());
    let Some(out) = run_child(&role, &[(mrd::simd::ENV, "avx2")]) else {
        return;
    };
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let hidden: Vec<f64> = std::fs::read_to_string(&path)
        .unwrap()
        .lines()
        .map(|l| f64::from_bits(l.parse().unwrap()))
        .collect();
    std::fs::remove_dir_all(&dir).unwrap();
    let seen = evaluation();
    assert_eq!(hidden.len(), seen.len());
    scalar_close("bound", hidden[0], seen[0], 1e-12);
    let err = assert_close_norm("gradient", &hidden[1..], &seen[1..], 1e-12);
    let same = hidden
        .iter()
        .zip(&seen)
        .filter(|(a, b)| a.to_bits() == b.to_bits())
        .count();
    eprintln!(
        "faer without / with AVX-512: bound {:e} relative, gradient {err:e} norm-wise; {same} of {} values bit for bit",
        ((hidden[0] - seen[0]) / seen[0]).abs(),
        seen.len()
    );
}
