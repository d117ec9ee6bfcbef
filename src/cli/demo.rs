//! `dressflow synth-demo`: write a synthetic kinesthetic demonstration as a recording.
use crate::graph::DEFAULT_GRAPH;
use crate::synth::{self, DemoOptions};
use anyhow::Context as _;
use clap::Args;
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
