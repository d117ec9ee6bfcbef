//! Sub-commands of the `dressflow` binary. Each file owns one family of commands.
use clap::{Parser, Subcommand};
use std::process::ExitCode;

pub mod bench_runtime;
pub mod demo;
pub mod graph;
pub mod mrd;
pub mod record;
pub mod replay;
pub mod swap;
pub mod whill;

#[derive(Parser)]
#[command(
    name = "dressflow",
    version,
    about = "Robot + wheelchair dressing assistance over zenoh"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Check a graph file: ids, inputs, message types, params.
    Validate(graph::ValidateArgs),
    /// Start this machine's nodes of a graph and run until Ctrl-C.
    Launch(graph::LaunchArgs),
    /// List the live nodes of a graph.
    Ps(graph::PsArgs),
    /// Print decoded samples on a key as JSON lines.
    Echo(graph::EchoArgs),
    /// Publish one sample (e.g. an e-stop on `external/control`).
    Pub(graph::PubArgs),
    /// Replace one running node (new params, operator or command), make-before-break.
    Swap(swap::SwapArgs),
    /// Rewrite a recording with JSON messages and schemas, for Foxglove.
    Export(record::ExportArgs),
    /// Summarise a recording: channels, counts, schemas, duration, metadata, truncation.
    Info(record::InfoArgs),
    /// The bare zenoh echo that `bench hop` and `bench e2e` measure against.
    #[command(hide = true)]
    BenchEcho(bench_runtime::EchoArgs),
    /// Write a synthetic kinesthetic demonstration as a recording.
    SynthDemo(demo::SynthDemoArgs),
    /// Turn a demonstration's CSV pair (HSI2020 layout) into a recording of the bridges.
    Import(demo::ImportArgs),
    /// Play a recording through the graph and record what it produces.
    Replay(replay::ReplayArgs),
    /// Train an MRD model from a demonstration (CSV pair) or recordings.
    Train(mrd::TrainArgs),
    /// Predict the wheelchair tilt for every row of a joint-angle CSV.
    Infer(mrd::InferArgs),
    /// Inspect a model file.
    Model(mrd::ModelArgs),
    /// WHILL Model CK helpers for wiring a chair (`whill frame joystick 10 0`).
    Whill {
        #[command(subcommand)]
        command: whill::WhillCommand,
    },
    /// A simulated WHILL on a pseudo-terminal: prints its path, logs every frame it parses.
    WhillSim(whill::SimArgs),
    /// Benchmarks that print ratios against a baseline measured in the same run.
    Bench {
        #[command(subcommand)]
        target: BenchTarget,
    },
}

#[derive(Subcommand)]
enum BenchTarget {
    /// The HSI2020 recipe on demonstration 3, against GPy 1.13.2 in the same run.
    Mrd(mrd::BenchMrdArgs),
    /// Per-hop latency through the runtime, against a bare zenoh pub/sub pair.
    Hop(bench_runtime::HopArgs),
    /// Joint state to wheelchair command through preprocessor, inferencer and gate at 100 Hz,
    /// against a bare zenoh chain of as many hops.
    E2e(bench_runtime::E2eArgs),
    /// Replay `--max` speed of a recorded simulated session, as a multiple of real time.
    Replay(bench_runtime::ReplayBenchArgs),
    /// Hot-swaps of the inferencer: swap duration and the gate's longest output gap.
    Swap(swap::BenchSwapArgs),
}

pub fn main() -> ExitCode {
    let cli = Cli::parse();
    init_tracing();
    let result = match cli.command {
        Command::Validate(a) => graph::validate(a),
        Command::Launch(a) => graph::launch(a),
        Command::Ps(a) => graph::ps(a),
        Command::Echo(a) => graph::echo(a),
        Command::Pub(a) => graph::publish(a),
        Command::Swap(a) => swap::swap(a),
        Command::Export(a) => record::export(a),
        Command::Info(a) => record::info(a),
        Command::Replay(a) => replay::replay(a),
        Command::SynthDemo(a) => demo::synth_demo(a),
        Command::Import(a) => demo::import(a),
        Command::BenchEcho(a) => bench_runtime::bare_echo(a),
        Command::Train(a) => mrd::train(a),
        Command::Infer(a) => mrd::infer(a),
        Command::Model(a) => mrd::model(a),
        Command::Whill { command } => whill::whill(command),
        Command::WhillSim(a) => whill::sim(a),
        Command::Bench { target } => match target {
            BenchTarget::Mrd(a) => mrd::bench(a),
            BenchTarget::Hop(a) => bench_runtime::hop(a),
            BenchTarget::E2e(a) => bench_runtime::e2e(a),
            BenchTarget::Replay(a) => bench_runtime::replay(a),
            BenchTarget::Swap(a) => swap::bench(a),
        },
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
pub(crate) fn percentile(v: &mut [f64], fraction: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * fraction).round() as usize]
}

/// Logs go to stderr so that stdout stays machine-readable (CSV, JSON lines).
pub fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| {
        tracing_subscriber::EnvFilter::new("info,zenoh=warn,zenoh_transport=warn")
    });
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .try_init();
}
