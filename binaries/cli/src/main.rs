//! The `dressflow` command line: graph tools, launcher, recording, and the MRD tools. Each
//! module owns one family of commands; benchmarks are `dressflow-bench`.
use clap::{Parser, Subcommand};
use std::process::ExitCode;

mod demo_commands;
mod graph_commands;
mod model_commands;
mod picture_commands;
mod record_commands;
mod replay_command;
mod security_commands;
mod swap_command;
mod view_command;
mod whill_commands;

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
    Validate(graph_commands::ValidateArgs),
    /// Start this machine's nodes of a graph and run until Ctrl-C.
    Launch(graph_commands::LaunchArgs),
    /// List the live nodes of a graph.
    Ps(graph_commands::PsArgs),
    /// Print decoded samples on a key as JSON lines.
    Echo(graph_commands::EchoArgs),
    /// Publish one sample (e.g. an e-stop on `external/control`).
    Pub(graph_commands::PubArgs),
    /// Serve every key of a running graph to Foxglove (WebSocket, JSON with jsonschema).
    View(view_command::ViewArgs),
    /// Replace one running node (new params, operator or command), make-before-break.
    Swap(swap_command::SwapArgs),
    /// Rewrite a recording with JSON messages and schemas, for Foxglove.
    Export(record_commands::ExportArgs),
    /// Summarise a recording: channels, counts, schemas, duration, metadata, truncation.
    Info(record_commands::InfoArgs),
    /// Record a demonstration on the robot, or in simulation (`demo record`).
    Demo {
        #[command(subcommand)]
        command: demo_commands::DemoCommand,
    },
    /// Write a synthetic kinesthetic demonstration as a recording.
    SynthDemo(demo_commands::SynthDemoArgs),
    /// Turn a demonstration's CSV pair (HSI2020 layout) into a recording of the bridges.
    Import(demo_commands::ImportArgs),
    /// Play a recording through the graph and record what it produces.
    Replay(replay_command::ReplayArgs),
    /// Train an MRD model from a demonstration (CSV pair) or recordings.
    Train(model_commands::TrainArgs),
    /// Predict the wheelchair tilt for every row of a joint-angle CSV.
    Infer(model_commands::InferArgs),
    /// Inspect a model file.
    Model(model_commands::ModelArgs),
    /// A trained model's figures (the paper's Figs. 4-7) as SVG + PNG with an index.html.
    Report(picture_commands::ReportArgs),
    /// A session recording's figures (distance, commands, gate reasons, arm tracking).
    Plot(picture_commands::PlotArgs),
    /// A graph's identities: CA and certificates (`keys init --out DIR`).
    Keys {
        #[command(subcommand)]
        command: security_commands::KeysCommand,
    },
    /// Print the zenoh access policy derived from a graph, for review.
    Policy(security_commands::PolicyArgs),
    /// WHILL Model CK helpers for wiring a chair (`whill frame joystick 10 0`).
    Whill {
        #[command(subcommand)]
        command: whill_commands::WhillCommand,
    },
    /// A simulated WHILL on a pseudo-terminal: prints its path, logs every frame it parses.
    WhillSim(whill_commands::SimArgs),
}

fn main() -> ExitCode {
    // First: std reads the CPU's features once, at the first question.
    let confined = mrd::simd::confine_process();
    let cli = Cli::parse();
    runtime::init_tracing();
    mrd::simd::warn_unconfined(confined);
    // A DRESSFLOW_SIMD this CPU cannot run is refused before any work, whatever the command.
    if let Err(e) = mrd::simd::from_env() {
        eprintln!("error: {e}");
        return ExitCode::FAILURE;
    }
    let result = match cli.command {
        Command::Validate(a) => graph_commands::validate(a),
        Command::Launch(a) => graph_commands::launch(a),
        Command::Ps(a) => graph_commands::ps(a),
        Command::Echo(a) => graph_commands::echo(a),
        Command::Pub(a) => graph_commands::publish(a),
        Command::View(a) => view_command::view(a),
        Command::Swap(a) => swap_command::swap(a),
        Command::Export(a) => record_commands::export(a),
        Command::Info(a) => record_commands::info(a),
        Command::Replay(a) => replay_command::replay(a),
        Command::Demo { command } => demo_commands::demo(command),
        Command::SynthDemo(a) => demo_commands::synth_demo(a),
        Command::Import(a) => demo_commands::import(a),
        Command::Train(a) => model_commands::train(a),
        Command::Infer(a) => model_commands::infer(a),
        Command::Model(a) => model_commands::model(a),
        Command::Report(a) => picture_commands::report(a),
        Command::Plot(a) => picture_commands::plot(a),
        Command::Keys { command } => security_commands::keys(command),
        Command::Policy(a) => security_commands::policy(a),
        Command::Whill { command } => whill_commands::whill(command),
        Command::WhillSim(a) => whill_commands::sim(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
