//! `dressflow replay`: play a recording's source nodes through the graph and record the result.
use anyhow::bail;
use clap::Args;
use dressing::progress::ReplayProgress;
use launch::replay::{self, Pace, ReplayOptions};
use std::path::PathBuf;

use crate::view_command;

#[derive(Args)]
pub struct ReplayArgs {
    /// The recording to play.
    pub recording: PathBuf,
    /// Run this graph instead of the one stored in the recording.
    #[arg(long)]
    pub graph: Option<PathBuf>,
    /// Replay at R times real time.
    #[arg(long, conflicts_with = "max")]
    pub rate: Option<f64>,
    /// Replay as fast as the graph consumes, losing nothing.
    #[arg(long)]
    pub max: bool,
    /// Nodes the recording stands in for (default: the device bridges). Repeatable.
    #[arg(long = "replace")]
    pub replace: Vec<String>,
    /// Where to record what the graph produces (default: REC.replay.mcap beside the input).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Lockstep epoch in milliseconds of graph time.
    #[arg(long, default_value_t = 100)]
    pub epoch_ms: u64,
    /// Print the nodes' logs.
    #[arg(long, short)]
    pub verbose: bool,
    /// Also serve the replay's keys to Foxglove on this port while it runs, as `dressflow
    /// view` serves a running graph's (the replay's graph listens on a private port).
    #[arg(long, value_name = "PORT")]
    pub view: Option<u16>,
    /// Address the `--view` server listens on.
    #[arg(
        long,
        value_name = "HOST",
        default_value = "127.0.0.1",
        requires = "view"
    )]
    pub view_host: String,
}

pub fn replay(a: ReplayArgs) -> anyhow::Result<()> {
    let pace = match (a.max, a.rate) {
        (true, _) => Pace::Max,
        (false, Some(r)) if r.is_finite() && r > 0.0 => Pace::Rate(r),
        (false, Some(r)) => bail!("--rate must be a positive number, got {r}"),
        (false, None) => Pace::Rate(1.0),
    };
    let out = a
        .out
        .unwrap_or_else(|| a.recording.with_extension("replay.mcap"));
    let opts = ReplayOptions {
        recording: a.recording,
        graph: a.graph,
        replace: a.replace,
        pace,
        out: record::available_path(&out),
        epoch_ns: a.epoch_ms.max(1) * 1_000_000,
        echo_logs: a.verbose,
        catalog: dressing::catalog::CATALOG,
    };
    let rt = tokio::runtime::Runtime::new()?;
    // Listening before the replay starts its nodes, so that a port in use fails at once.
    let view = match a.view {
        Some(port) => Some(rt.block_on(view_command::Server::start(&a.view_host, port))?),
        None => None,
    };
    if let Some(v) = &view {
        tracing::info!(url = v.url(), "serving the replay to Foxglove");
    }
    let started = std::time::Instant::now();
    let mut bar: Option<ReplayProgress> = None;
    let report = rt.block_on(replay::replay(
        opts,
        &mut |done_s, total_s| {
            bar.get_or_insert_with(|| ReplayProgress::new(total_s))
                .update(done_s, started.elapsed().as_secs_f64());
        },
        |session, g| view.as_ref().map(|v| v.serve(session, g)).transpose(),
    ));
    if let Some(v) = view {
        rt.block_on(v.stop());
    }
    if let Some(bar) = bar {
        bar.finish();
    }
    let report = report?;
    println!("{}", serde_json::to_string(&report)?);
    if report.lost > 0 {
        bail!("{} produced samples were lost", report.lost);
    }
    Ok(())
}
