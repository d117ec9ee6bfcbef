//! `dressflow-bench mrd`: the HSI2020 recipe on demonstration 3, against GPy 1.13.2 run in
//! the same process tree on the same data.
use crate::percentile;
use anyhow::{ensure, Context, Result};
use clap::Args;
use dressing::progress::ProgressLine;
use mrd::cross_view::{CrossView, PaperStream, ARD_THRESHOLD};
use mrd::data::load_joints;
use mrd::init::Initialisation;
use mrd::matrix::Matrix;
use mrd::model::FixedViews;
use mrd::optimize::Objective;
use mrd::recipe::TrainConfig;
use mrd::simd::Tier;
use mrd::train::{initial_model, train as run_recipe, Progress, Trained};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

/// `dressflow-bench mrd`: the HSI2020 recipe on demonstration 3, against GPy 1.13.2.
#[derive(Args)]
pub struct BenchMrdArgs {
    /// The shared data folder (gpy-golden/ and hsi2020/).
    #[arg(long, default_value = "../shared/data")]
    data: PathBuf,
    /// Python venv for GPy (created and filled with GPy 1.13.2 if missing).
    #[arg(long, default_value = "target/bench-venv")]
    venv: PathBuf,
    /// The GPy side's script.
    #[arg(long, default_value = "binaries/bench/gpy_mrd.py")]
    script: PathBuf,
    /// Measure only this implementation.
    #[arg(long)]
    skip_gpy: bool,
    /// Also train the recipe from K starts that differ from GPy's in one latent mean, moved
    /// by 1e-12 of itself, in both modes and with GPy, and print the spread of the final
    /// bounds and training times (GPy's two runs take about 90 s per start).
    #[arg(long, value_name = "K", default_value_t = 0)]
    spread: usize,
}

pub fn bench(args: BenchMrdArgs) -> Result<()> {
    mrd::simd::from_env()?;
    let golden_path = args.data.join("gpy-golden/hsi2020-demo3.json");
    let demo1 = args.data.join("hsi2020/joint_angles_1.csv");
    let golden: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(&golden_path)
            .with_context(|| format!("reading {}", golden_path.display()))?,
    )?;
    let mut ours = bench_ours(&golden, &demo1)?;
    let mut ours_seconds = None;
    let gpy = if args.skip_gpy {
        None
    } else {
        // The machine's speed drifts over GPy's minutes: our trainings are timed again
        // after each GPy run, and the median of the three counts.
        let frozen_seconds = ours.frozen.as_ref().map_or(0.0, |f| f.train_seconds);
        let mut seconds = [vec![ours.training.train_seconds], vec![frozen_seconds]];
        let mut retime = || -> Result<()> {
            for (all, (_, t)) in seconds.iter_mut().zip(train_both(&golden)?) {
                all.push(t);
            }
            Ok(())
        };
        tracing::info!("running GPy on the same data (about two minutes)");
        let GpyStock {
            figures: stock,
            numpy_simd,
        } = run_gpy(&args, &golden_path, &demo1, &[])?;
        retime()?;
        tracing::info!("GPy again, every view refreshed at every evaluation (about a minute)");
        let exact = run_gpy(&args, &golden_path, &demo1, &[REFRESH_FIXED.to_string()])?;
        retime()?;
        ours.training.train_seconds = percentile(&mut seconds[0].clone(), 0.5);
        if let Some(frozen) = &mut ours.frozen {
            frozen.train_seconds = percentile(&mut seconds[1].clone(), 0.5);
        }
        ours_seconds = Some(seconds);
        Some(GpyFigures {
            stock,
            exact,
            numpy_simd,
        })
    };
    print_bench(&ours, gpy.as_ref());
    if let Some([exact, frozen]) = ours_seconds {
        println!(
            "our trainings, timed before GPy and after each of its runs (the median counts): \
             exact bound {exact:.3?} s, frozen views {frozen:.3?} s"
        );
    }
    if args.spread > 0 {
        let golden_bound = golden["trained"]["bound"]
            .as_f64()
            .context("hsi2020-demo3.json has no trained.bound")?;
        let ours = spread_runs(&golden, args.spread)?;
        let gpy = if args.skip_gpy {
            None
        } else {
            // GPy's refreshed runs pair with our default, its own with our frozen mode.
            let mut runs = [Vec::new(), Vec::new()];
            for k in 1..=args.spread {
                for (refresh, out) in [true, false].into_iter().zip(&mut runs) {
                    tracing::info!(start = k, refresh, "GPy from a perturbed start");
                    let mut extra = vec!["--perturb".to_string(), k.to_string()];
                    extra.extend(refresh.then(|| REFRESH_FIXED.to_string()));
                    out.push(run_gpy(&args, &golden_path, &demo1, &extra)?);
                }
            }
            Some(runs)
        };
        print_spread(ours, gpy, golden_bound);
    }
    Ok(())
}

/// The GPy script's flag for training with every view refreshed at every evaluation.
const REFRESH_FIXED: &str = "--refresh-fixed";

/// One training of the recipe: the GPy script's training-only output (`--perturb`,
/// `--refresh-fixed`), or ours.
#[derive(serde::Deserialize)]
struct TrainingRun {
    bound: f64,
    train_seconds: f64,
    #[serde(default)]
    phases: Vec<PhaseFigures>,
}

impl TrainingRun {
    fn of(trained: &Trained, train_seconds: f64) -> Self {
        Self {
            bound: trained.bound,
            train_seconds,
            phases: PhaseFigures::of(trained),
        }
    }
}

/// The recipe trained from `init` on `views`, and the seconds it took (the model's set-up
/// included).
fn timed_recipe(
    config: &TrainConfig,
    views: &[Matrix; 2],
    init: &Initialisation,
    progress: &mut dyn FnMut(&Progress),
) -> Result<(Trained, f64)> {
    let started = Instant::now();
    let trained = run_recipe(config, initial_model(config, views, init)?, progress)?;
    Ok((trained, started.elapsed().as_secs_f64()))
}

/// GPy's training arrays of the two views (`train.Y0`, `train.Y1`).
fn training_views(golden: &serde_json::Value) -> Result<[Matrix; 2]> {
    let rows = |key: &str| -> Result<Matrix> {
        let v: Vec<Vec<f64>> = serde_json::from_value(golden["train"][key].clone())?;
        Ok(Matrix::from_rows(&v)?)
    };
    Ok([rows("Y0")?, rows("Y1")?])
}

/// The recipe, default mode then frozen, from `starts` copies of GPy's start, the k-th
/// with latent mean entry 7k moved by 1e-12 of itself (as the GPy script's `--perturb k`):
/// how far the outcome of 606 evaluations, and GPy's time, depend on where they begin.
fn spread_runs(golden: &serde_json::Value, starts: usize) -> Result<[Vec<TrainingRun>; 2]> {
    let views = training_views(golden)?;
    let init = Initialisation::from_gpy_json(&golden.to_string())?;
    let mut runs = [Vec::new(), Vec::new()];
    for k in 1..=starts {
        let mut start = init.clone();
        let mu = start.mu.data_mut();
        let i = 7 * k % mu.len();
        mu[i] *= 1.0 + 1e-12;
        for (mode, out) in [FixedViews::Refreshed, FixedViews::Frozen]
            .into_iter()
            .zip(&mut runs)
        {
            let config = TrainConfig {
                fixed_views: mode,
                ..TrainConfig::default()
            };
            tracing::info!(start = k, ?mode, "training from a perturbed start");
            let (trained, train_seconds) = timed_recipe(&config, &views, &start, &mut |_| {})?;
            out.push(TrainingRun::of(&trained, train_seconds));
        }
    }
    Ok(runs)
}

/// Per run set (each of our modes, followed by GPy computing the same objective if run):
/// the final bound's min / median / max and how many runs reach the golden run's bound
/// minus 1 % (the test), the training time's, and GPy's median time over ours.
fn print_spread(
    [refreshed, frozen]: [Vec<TrainingRun>; 2],
    gpy: Option<[Vec<TrainingRun>; 2]>,
    golden_bound: f64,
) {
    let floor = golden_bound - 0.01 * golden_bound.abs();
    let starts = refreshed.len();
    println!(
        "from {starts} starts 1e-12 from GPy's (golden run's bound {golden_bound:.1}, minus 1 %: {floor:.1})"
    );
    println!(
        "{:<32} {:>26} {:>9} {:>22} {:>9}",
        "", "final bound min/med/max", ">= -1 %", "training s min/med/max", "GPy/ours"
    );
    let spread = |mut v: Vec<f64>| {
        let median = percentile(&mut v, 0.5);
        (v[0], median, v[v.len() - 1])
    };
    let seconds = |runs: &[TrainingRun]| spread(runs.iter().map(|r| r.train_seconds).collect());
    let row = |name: &str, runs: &[TrainingRun], ratio: String| {
        let (b_min, b_med, b_max) = spread(runs.iter().map(|r| r.bound).collect());
        let (t_min, t_med, t_max) = seconds(runs);
        let passing = runs.iter().filter(|r| r.bound >= floor).count();
        println!(
            "{name:<32} {:>26} {:>9} {:>22} {ratio:>9}",
            format!("{b_min:.1} / {b_med:.1} / {b_max:.1}"),
            format!("{passing} of {}", runs.len()),
            format!("{t_min:.2} / {t_med:.2} / {t_max:.2}"),
        );
    };
    let [gpy_exact, gpy_stock] = gpy.map_or([None, None], |runs| runs.map(Some));
    let ratio = |gpy: Option<&[TrainingRun]>, ours: &[TrainingRun]| {
        gpy.map_or(String::new(), |g| {
            format!("{:.1}x", seconds(g).1 / seconds(ours).1)
        })
    };
    let pairs = [
        (
            "default (exact bound)",
            &refreshed,
            "GPy, every view refreshed",
            &gpy_exact,
        ),
        ("frozen views", &frozen, "GPy 1.13.2 as shipped", &gpy_stock),
    ];
    for (name, ours, gpy_name, gpy) in pairs {
        row(name, ours, ratio(gpy.as_deref(), ours));
        if let Some(g) = gpy {
            row(gpy_name, g, String::new());
        }
    }
    if gpy_stock.is_some() {
        println!(
            "default against GPy as shipped, median over median: {}",
            ratio(gpy_stock.as_deref(), &refreshed)
        );
    }
}

/// The figures both sides report (seconds).
#[derive(serde::Deserialize)]
struct BenchFigures {
    /// The recipe trained in the default mode (GPy: as shipped).
    #[serde(flatten)]
    training: TrainingRun,
    eval_seconds: f64,
    nn_p50: f64,
    nn_p99: f64,
    /// `paper` from the nearest training row, as GPy's infer_newX starts.
    paper_p50: f64,
    paper_p99: f64,
    /// `paper` streamed: from the previous sample's q(x*) and curvature, as the inferencer runs it
    /// (measured here only).
    #[serde(default)]
    paper_warm: Option<(f64, f64)>,
    /// The recipe trained with `fixed_views: frozen`, GPy's update semantics (ours only).
    #[serde(default)]
    frozen: Option<TrainingRun>,
}

/// GPy's two runs: as shipped (training, evaluation and predictions), and trained with every
/// view refreshed at every evaluation (the exact bound, as our default).
struct GpyFigures {
    stock: BenchFigures,
    exact: TrainingRun,
    /// The CPU features numpy's loops dispatched to in GPy's runs.
    numpy_simd: Vec<String>,
}

/// GPy as shipped, as its script reports it.
#[derive(serde::Deserialize)]
struct GpyStock {
    #[serde(flatten)]
    figures: BenchFigures,
    #[serde(default)]
    numpy_simd: Vec<String>,
}

/// numpy's AVX-512 dispatch targets (names numpy does not know are ignored).
const NUMPY_AVX512: &str =
    "AVX512F AVX512CD AVX512_KNL AVX512_KNM AVX512_SKX AVX512_CLX AVX512_CNL AVX512_ICL AVX512_SPR";

/// The environment GPy runs in when ours runs on `tier`. Below the AVX-512 tier the
/// baseline goes without AVX-512 too, as on the machines that tier stands for: numpy's loops
/// by numpy's own switch, OpenBLAS by its core type (its AVX2 + FMA kernels, which an AVX2
/// tier's CPU has; any other tier's CPU may lack them).
fn baseline_env(tier: Tier) -> Vec<(&'static str, &'static str)> {
    let mut env = Vec::new();
    if tier != Tier::Avx512 {
        env.push(("NPY_DISABLE_CPU_FEATURES", NUMPY_AVX512));
    }
    if tier == Tier::Avx2 {
        env.push(("OPENBLAS_CORETYPE", "Haswell"));
    }
    env
}

/// One phase's evaluations and seconds (the GPy script names it `phase`).
#[derive(serde::Deserialize)]
struct PhaseFigures {
    #[serde(alias = "phase")]
    name: String,
    evaluations: usize,
    seconds: f64,
    bound_after: f64,
}

impl PhaseFigures {
    fn of(t: &Trained) -> Vec<Self> {
        t.phases
            .iter()
            .map(|p| Self {
                name: p.name.clone(),
                evaluations: p.evaluations,
                seconds: p.seconds,
                bound_after: p.bound_after,
            })
            .collect()
    }

    fn evaluations(phases: &[Self]) -> usize {
        phases.iter().map(|p| p.evaluations).sum()
    }
}

/// The recipe of the two modes from GPy's start: the default (exact bound), then frozen views.
fn train_both(golden: &serde_json::Value) -> Result<[(Trained, f64); 2]> {
    let views = training_views(golden)?;
    let init = Initialisation::from_gpy_json(&golden.to_string())?;
    let timed = |config: &TrainConfig| -> Result<(Trained, f64)> {
        let mut progress = ProgressLine::new();
        let run = timed_recipe(config, &views, &init, &mut |p| progress.update(p));
        progress.finish();
        run
    };
    Ok([
        timed(&TrainConfig::default())?,
        timed(&TrainConfig {
            fixed_views: FixedViews::Frozen,
            ..TrainConfig::default()
        })?,
    ])
}

fn bench_ours(golden: &serde_json::Value, demo1: &Path) -> Result<BenchFigures> {
    let [(mut trained, train_seconds), (held, seconds)] = train_both(golden)?;
    let frozen = TrainingRun::of(&held, seconds);
    let training = TrainingRun::of(&trained, train_seconds);

    let model = &mut trained.model;
    let mut x = model.optimizer_array();
    let mut grad = vec![0.0; x.len()];
    let mut times = Vec::new();
    for k in 0..20 {
        x[0] += if k % 2 == 0 { 1e-9 } else { -1e-9 };
        let t = Instant::now();
        model.evaluate(&x, &mut grad)?;
        times.push(t.elapsed().as_secs_f64());
    }
    let eval_seconds = percentile(&mut times, 0.5);

    let predictor = CrossView::new(model, 0, 1, ARD_THRESHOLD)?;
    let (joints, _) = load_joints(demo1)?;
    let (mut nn, mut paper, mut paper_warm) = (Vec::new(), Vec::new(), Vec::new());
    let mut stream = PaperStream::default();
    for i in 0..joints.rows() {
        let y = joints.row(i);
        let t = Instant::now();
        predictor.nn(y)?;
        nn.push(t.elapsed().as_secs_f64());
        let t = Instant::now();
        predictor.paper(y)?;
        paper.push(t.elapsed().as_secs_f64());
        let t = Instant::now();
        predictor.paper_streaming(y, &mut stream)?;
        paper_warm.push(t.elapsed().as_secs_f64());
    }
    Ok(BenchFigures {
        training,
        eval_seconds,
        nn_p50: percentile(&mut nn, 0.5),
        nn_p99: percentile(&mut nn, 0.99),
        paper_p50: percentile(&mut paper, 0.5),
        paper_p99: percentile(&mut paper, 0.99),
        paper_warm: Some((
            percentile(&mut paper_warm, 0.5),
            percentile(&mut paper_warm, 0.99),
        )),
        frozen: Some(frozen),
    })
}

/// Runs the GPy script (with `extra` arguments) in a venv with GPy 1.13.2, creating the
/// venv when it is missing, and reads its JSON output.
fn run_gpy<T: serde::de::DeserializeOwned>(
    args: &BenchMrdArgs,
    golden: &Path,
    demo1: &Path,
    extra: &[String],
) -> Result<T> {
    let python = args.venv.join("bin/python");
    if !python.exists() {
        tracing::info!(venv = %args.venv.display(), "creating the GPy venv (one-off, a few minutes)");
        run(Command::new("python3")
            .arg("-m")
            .arg("venv")
            .arg(&args.venv))?;
        // numpy < 2 and this scipy are what GPy 1.13.2 was checked with (spec section 0);
        // GPy imports matplotlib at start-up.
        run(Command::new(&python).args([
            "-m",
            "pip",
            "install",
            "--quiet",
            "GPy==1.13.2",
            "numpy==1.26.4",
            "scipy==1.12.0",
            "matplotlib",
        ]))?;
    }
    let out = Command::new(&python)
        .envs(baseline_env(mrd::simd::active()))
        .arg(&args.script)
        .arg(golden)
        .arg(demo1)
        .args(extra)
        .env(
            "OMP_NUM_THREADS",
            std::thread::available_parallelism()
                .map_or(1, |n| n.get())
                .to_string(),
        )
        .output()
        .with_context(|| format!("running {}", python.display()))?;
    ensure!(
        out.status.success(),
        "the GPy script failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).context("reading the GPy script's JSON output")
}

/// The CPU's model name as /proc/cpuinfo gives it ("unknown" where it does not).
fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|info| {
            info.lines()
                .find_map(|l| l.strip_prefix("model name"))
                .map(|v| v.trim_start_matches([' ', '\t', ':']).to_string())
        })
        .unwrap_or_else(|| "unknown".to_string())
}

fn run(cmd: &mut Command) -> Result<()> {
    let status = cmd.status().with_context(|| format!("running {cmd:?}"))?;
    ensure!(status.success(), "{cmd:?} failed with {status}");
    Ok(())
}

fn print_bench(ours: &BenchFigures, gpy: Option<&GpyFigures>) {
    println!("MRD, HSI2020 demo 3, published recipe from GPy's initialisation");
    // Which instructions ran: the tier (DRESSFLOW_SIMD forces one) and the CPU.
    println!(
        "SIMD tier {} (this CPU has: {}{}); CPU {}",
        mrd::simd::active(),
        mrd::simd::available()
            .iter()
            .map(|t| t.name())
            .collect::<Vec<_>>()
            .join(", "),
        if mrd::cpuid::avx512_hidden() {
            "; AVX-512 hidden from the whole process, faer included"
        } else {
            ""
        },
        cpu_model()
    );
    if let Some(g) = gpy {
        println!("GPy's numpy dispatches to: {}", g.numpy_simd.join(", "));
    }
    // Like for like: our default and GPy both optimise the exact bound (GPy with every view
    // refreshed); our frozen mode and GPy as shipped both hold a view whose kernel and noise
    // a phase fixes (paramz), so their phases 2 and 3 evaluate one view.
    println!("exact bound: our default; GPy with every view refreshed ({REFRESH_FIXED})");
    println!("frozen views: fixed_views: frozen; GPy as shipped, holding fully fixed views");
    println!(
        "{:<34} {:>14} {:>14} {:>10}",
        "", "dressflow", "GPy 1.13.2", "GPy/ours"
    );
    print_training("exact bound", &ours.training, gpy.map(|g| &g.exact));
    if let Some(frozen) = &ours.frozen {
        print_training("frozen views", frozen, gpy.map(|g| &g.stock.training));
    }
    if let Some(g) = gpy {
        print_row(
            "training, default / GPy as shipped",
            ours.training.train_seconds,
            Some(g.stock.training.train_seconds),
            "s",
            1.0,
        );
    }
    // GPy has no warm start; its cold `paper` figure is what a streaming user has today.
    let warm = ours.paper_warm.unwrap_or((f64::NAN, f64::NAN));
    let stock = gpy.map(|g| &g.stock);
    let times = [
        (
            "one bound + gradient",
            ours.eval_seconds,
            stock.map(|g| g.eval_seconds),
        ),
        ("nn prediction p50", ours.nn_p50, stock.map(|g| g.nn_p50)),
        ("nn prediction p99", ours.nn_p99, stock.map(|g| g.nn_p99)),
        (
            "paper prediction p50",
            ours.paper_p50,
            stock.map(|g| g.paper_p50),
        ),
        (
            "paper prediction p99",
            ours.paper_p99,
            stock.map(|g| g.paper_p99),
        ),
        (
            "paper, warm-started, p50",
            warm.0,
            stock.map(|g| g.paper_p50),
        ),
        (
            "paper, warm-started, p99",
            warm.1,
            stock.map(|g| g.paper_p99),
        ),
    ];
    for (name, a, b) in times {
        print_row(name, a, b, "ms", 1e3);
    }
    let runs = [
        Some(&ours.training.phases),
        gpy.map(|g| &g.exact.phases),
        ours.frozen.as_ref().map(|f| &f.phases),
        stock.map(|g| &g.training.phases),
    ];
    // Where a view is held its evaluations cost about half: the per-phase view of that.
    print_phases("evaluations, ms per evaluation", &runs, |q| {
        format!(
            "{} {:.2}",
            q.evaluations,
            1e3 * q.seconds / q.evaluations as f64
        )
    });
    // Like-for-like runs should end their phases close together (until phase 4's path
    // parts, which it does from any start: `--spread`).
    print_phases("bound after", &runs, |q| format!("{:.2}", q.bound_after));
}

/// One line per phase (named as our default run's), a cell per run.
fn print_phases(
    what: &str,
    runs: &[Option<&Vec<PhaseFigures>>; 4],
    cell: impl Fn(&PhaseFigures) -> String,
) {
    println!("per phase: {what}");
    println!(
        "{:<14} {:>16} {:>16} {:>16} {:>16}",
        "", "exact bound", "GPy refreshed", "frozen views", "GPy as shipped"
    );
    let Some(names) = runs[0] else { return };
    for (k, p) in names.iter().enumerate() {
        let [a, b, c, d] = runs.map(|run| run.and_then(|r| r.get(k)).map_or(String::new(), &cell));
        println!("{:<14} {a:>16} {b:>16} {c:>16} {d:>16}", p.name);
    }
}

/// One training mode's evaluations, final bound and seconds, ours against GPy's.
fn print_training(mode: &str, ours: &TrainingRun, gpy: Option<&TrainingRun>) {
    let evaluations = |r: &TrainingRun| PhaseFigures::evaluations(&r.phases);
    println!(
        "{:<34} {:>14} {:>14}",
        format!("{mode}: evaluations"),
        evaluations(ours),
        gpy.map_or(String::new(), |g| evaluations(g).to_string())
    );
    println!(
        "{:<34} {:>14.3} {:>14}",
        format!("{mode}: final bound"),
        ours.bound,
        gpy.map_or(String::new(), |g| format!("{:.3}", g.bound))
    );
    print_row(
        &format!("{mode}: training"),
        ours.train_seconds,
        gpy.map(|g| g.train_seconds),
        "s",
        1.0,
    );
}

/// A time of ours and GPy's (if measured) in `unit` (`scale` per second), and their ratio.
fn print_row(name: &str, ours: f64, gpy: Option<f64>, unit: &str, scale: f64) {
    let cell = |v: f64| format!("{:.3} {unit}", v * scale);
    match gpy {
        Some(g) => println!(
            "{name:<34} {:>14} {:>14} {:>9.1}x",
            cell(ours),
            cell(g),
            g / ours
        ),
        None => println!("{name:<34} {:>14}", cell(ours)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn disabled_in_numpy(env: &[(&str, &str)]) -> Vec<String> {
        env.iter()
            .filter(|(k, _)| *k == "NPY_DISABLE_CPU_FEATURES")
            .flat_map(|(_, v)| v.split_whitespace().map(String::from))
            .collect()
    }

    #[test]
    fn gpy_goes_without_avx512_below_the_avx512_tier() {
        let avx2 = baseline_env(Tier::Avx2);
        assert!(avx2.contains(&("OPENBLAS_CORETYPE", "Haswell")), "{avx2:?}");
        for tier in [Tier::Avx2, Tier::Scalar, Tier::Neon] {
            let off = disabled_in_numpy(&baseline_env(tier));
            for feature in ["AVX512F", "AVX512_SKX", "AVX512_ICL", "AVX512_SPR"] {
                assert!(off.iter().any(|f| f == feature), "{tier}: {feature} on");
            }
        }
        // A CPU without AVX2 may be below OpenBLAS's Haswell kernels: its own pick stays.
        for tier in [Tier::Scalar, Tier::Neon] {
            assert!(baseline_env(tier)
                .iter()
                .all(|(k, _)| *k != "OPENBLAS_CORETYPE"));
        }
        assert!(baseline_env(Tier::Avx512).is_empty());
    }
}
