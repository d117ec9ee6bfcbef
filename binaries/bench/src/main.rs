//! `dressflow-bench`: benchmarks that print ratios against a baseline measured in the same
//! run (BENCHMARKS.md). Apart from `dressflow` so the product carries none of them.
use clap::{Parser, Subcommand};
use std::process::ExitCode;

mod latency;
mod replay_speed;
mod swapping;
mod training;

#[derive(Parser)]
#[command(
    name = "dressflow-bench",
    version,
    about = "dressflow's benchmarks, each with its baseline measured in the same run"
)]
struct Cli {
    #[command(subcommand)]
    target: Target,
}

#[derive(Subcommand)]
enum Target {
    /// The HSI2020 recipe on demonstration 3, against GPy 1.13.2 in the same run.
    Mrd(training::BenchMrdArgs),
    /// Per-hop latency through the runtime over TCP and over QUIC with the policy, against a
    /// bare zenoh pub/sub pair.
    Hop(latency::HopArgs),
    /// Joint state to wheelchair command through preprocessor, inferencer and gate at 100 Hz,
    /// over TCP and over QUIC with the policy, against a bare zenoh chain of as many hops.
    E2e(latency::E2eArgs),
    /// Replay `--max` speed of a recorded simulated session, as a multiple of real time.
    Replay(replay_speed::ReplayBenchArgs),
    /// Hot-swaps of the inferencer: swap duration and the gate's longest output gap.
    Swap(swapping::BenchSwapArgs),
    /// The bare zenoh echo that `hop` and `e2e` measure against.
    #[command(hide = true)]
    Echo(latency::EchoArgs),
}

fn main() -> ExitCode {
    // First: std reads the CPU's features once, at the first question.
    let confined = mrd::simd::confine_process();
    let cli = Cli::parse();
    runtime::init_tracing();
    mrd::simd::warn_unconfined(confined);
    let result = match cli.target {
        Target::Mrd(a) => training::bench(a),
        Target::Hop(a) => latency::hop(a),
        Target::E2e(a) => latency::e2e(a),
        Target::Replay(a) => replay_speed::replay(a),
        Target::Swap(a) => swapping::bench(a),
        Target::Echo(a) => latency::bare_echo(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// The `fraction` (0..=1) quantile of `v` (sorted in place): the sample at the rounded rank,
/// so 1.0 is the maximum. Every bench reports its percentiles with this one definition.
fn percentile(v: &mut [f64], fraction: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * fraction).round() as usize]
}
