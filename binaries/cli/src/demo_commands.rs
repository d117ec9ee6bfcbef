//! `dressflow synth-demo`: write a synthetic kinesthetic demonstration as a recording.
use anyhow::Context as _;
use clap::Args;
use dressing::catalog::CATALOG;
use dressing::synth::{self, DemoOptions};
use graph::DEFAULT_GRAPH;
use std::path::PathBuf;

#[derive(Args)]
pub struct SynthDemoArgs {
    /// Output recording (refused if it exists).
    #[arg(short, long, default_value = "recordings/demo.mcap")]
    pub out: PathBuf,
    /// Seed of the subject and the sensor noise.
    #[arg(long, default_value_t = 3)]
    pub seed: u64,
    /// Length of the demonstration (s).
    #[arg(long, default_value_t = 40.0)]
    pub duration: f64,
}

pub fn synth_demo(a: SynthDemoArgs) -> anyhow::Result<()> {
    if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let opts = DemoOptions {
        seed: a.seed,
        duration_s: a.duration,
        ..Default::default()
    };
    let subject = synth::write_demo(&a.out, &opts, DEFAULT_GRAPH)?;
    println!(
        "{}: synthetic demonstration, seed {}, {:.0} s, subject {subject:?}",
        a.out.display(),
        a.seed,
        a.duration
    );
    Ok(())
}

#[derive(Args)]
pub struct ImportArgs {
    /// Joint-angle CSV (timestamp + 14 joints, HSI2020 layout).
    #[arg(long)]
    pub joints: PathBuf,
    /// WHILL movement CSV (timestamp,movement), rows paired with --joints by index.
    #[arg(long)]
    pub whill: PathBuf,
    /// Output recording (refused if it exists).
    #[arg(short, long)]
    pub out: PathBuf,
    /// Length the rows are spread over (s): the HSI2020 files' timestamps are normalised.
    #[arg(long, default_value_t = 40.0)]
    pub duration: f64,
}

/// A demonstration from CSV files as a recording of the bridges, to replay through a graph.
pub fn import(a: ImportArgs) -> anyhow::Result<()> {
    if !(a.duration.is_finite() && a.duration > 0.0) {
        anyhow::bail!(
            "--duration must be a positive number of seconds, got {}",
            a.duration
        );
    }
    let graph = graph::LoadedGraph::load_default(None, CATALOG)?;
    let rows = dressing::dataset::import_csv_demonstration(
        &a.joints,
        &a.whill,
        a.duration,
        &a.out,
        &record::GraphMeta {
            name: graph.graph.graph.clone(),
            yaml: graph.text.clone(),
        },
    )?;
    println!(
        "{}: {rows} rows from {} and {} over {:.0} s",
        a.out.display(),
        a.joints.display(),
        a.whill.display(),
        a.duration
    );
    Ok(())
}
