//! `dressflow-bench replay`: the whole `dressflow replay REC --max` command, process start to
//! exit, on the default graph (the recording's own, with the `paper` inferencer), as users run
//! it from the workspace root. Three recordings in alternating runs: the shipped
//! `recordings/demo.mcap` (40 s), a 10-minute synthetic demonstration and a 1-second one, all
//! but the first made with `dressflow synth-demo` into a temporary folder. The baseline is real
//! time (graph seconds over whole-command wall seconds); the 1-second replay is the command's
//! fixed cost (processes, sessions, links, shutdown), so the long one gives the cost per graph
//! second. Every run's output must be lossless and byte-identical to the first run's.
use crate::percentile;
use anyhow::{bail, Context};
use clap::Args;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

#[derive(Args)]
pub struct ReplayBenchArgs {
    /// The recording users replay (relative to the working directory: the workspace root).
    #[arg(long, default_value = "recordings/demo.mcap")]
    pub recording: PathBuf,
    /// Length of the long synthetic demonstration (s).
    #[arg(long, default_value_t = 600)]
    pub long_seconds: u32,
    /// Length of the short one that measures the fixed cost (s).
    #[arg(long, default_value_t = 1)]
    pub short_seconds: u32,
    /// Timed runs of each recording (after one untimed warm-up of each).
    #[arg(long, default_value_t = 5)]
    pub runs: usize,
}

/// One recording under test and what its runs measured.
struct Case {
    name: String,
    recording: PathBuf,
    graph_s: f64,
    /// Whole command, wall seconds, per timed run.
    whole_s: Vec<f64>,
    /// The replay loop alone (the command's own `wall_seconds`), per timed run.
    loop_s: Vec<f64>,
    /// The first run's output, which every later one must equal.
    first_output: Option<Vec<u8>>,
}

pub fn replay(a: ReplayBenchArgs) -> anyhow::Result<()> {
    if !a.recording.is_file() {
        bail!(
            "{} not found: run from the workspace root, or pass --recording",
            a.recording.display()
        );
    }
    let dir = std::env::temp_dir().join(format!("dressflow-bench-replay-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let result = run(&a, &dir);
    let _ = std::fs::remove_dir_all(&dir);
    result
}

fn run(a: &ReplayBenchArgs, dir: &Path) -> anyhow::Result<()> {
    let exe = std::env::current_exe()?.with_file_name("dressflow");
    let mut cases = vec![case("demo.mcap", a.recording.clone())];
    for (name, seconds) in [("long", a.long_seconds), ("short", a.short_seconds)] {
        let rec = dir.join(format!("{name}.mcap"));
        let status = Command::new(&exe)
            .args(["synth-demo", "--duration", &seconds.to_string(), "--out"])
            .arg(&rec)
            .stdout(Stdio::null())
            .status()?;
        if !status.success() {
            bail!("dressflow synth-demo --duration {seconds} failed");
        }
        cases.push(case(&format!("{seconds} s synthetic"), rec));
    }
    println!(
        "dressflow replay REC --max, whole command, on the recording's graph (paper inferencer)"
    );
    for round in 0..=a.runs {
        for (i, c) in cases.iter_mut().enumerate() {
            let out = dir.join(format!("out-{i}-{round}.mcap"));
            let started = Instant::now();
            let o = Command::new(&exe)
                .arg("replay")
                .arg(&c.recording)
                .args(["--max", "--out"])
                .arg(&out)
                .stderr(Stdio::null())
                .output()?;
            let whole = started.elapsed().as_secs_f64();
            if !o.status.success() {
                bail!("dressflow replay {} failed", c.recording.display());
            }
            let r: serde_json::Value =
                serde_json::from_slice(&o.stdout).context("the replay's JSON report")?;
            if r["lost"].as_u64() != Some(0) {
                bail!("the replay of {} lost samples: {r}", c.name);
            }
            let bytes = std::fs::read(&out)?;
            std::fs::remove_file(&out)?;
            match &c.first_output {
                Some(first) if *first != bytes => {
                    bail!("two replays of {} wrote different files", c.name)
                }
                Some(_) => {}
                None => c.first_output = Some(bytes),
            }
            c.graph_s = r["graph_seconds"].as_f64().unwrap_or(0.0);
            // Round 0 warms the page cache and the binaries up.
            if round > 0 {
                c.whole_s.push(whole);
                c.loop_s
                    .push(r["wall_seconds"].as_f64().unwrap_or(f64::NAN));
            }
        }
    }
    println!(
        "{:<16} {:>8} {:>24} {:>24} {:>20}",
        "recording", "graph s", "whole s min/med/max", "x real min/med/max", "loop s min/med/max"
    );
    for c in &mut cases {
        let graph_s = c.graph_s;
        let mut x: Vec<f64> = c.whole_s.iter().map(|w| graph_s / w).collect();
        println!(
            "{:<16} {:>8.1} {:>24} {:>24} {:>20}",
            c.name,
            graph_s,
            spread(&mut c.whole_s, 3),
            spread(&mut x, 0),
            spread(&mut c.loop_s, 3),
        );
    }
    let fixed = percentile(&mut cases[2].whole_s, 0.5);
    let short_graph_s = cases[2].graph_s;
    let long = &mut cases[1];
    let per_graph_s = (percentile(&mut long.whole_s, 0.5) - fixed) / (long.graph_s - short_graph_s);
    println!(
        "fixed cost (the short replay, median) {fixed:.3} s; then {:.2} ms per graph second ({:.0}x real time beyond start-up); {} runs each, outputs identical run to run, 0 lost",
        per_graph_s * 1e3,
        1.0 / per_graph_s,
        a.runs
    );
    Ok(())
}

fn case(name: &str, recording: PathBuf) -> Case {
    Case {
        name: name.to_string(),
        recording,
        graph_s: 0.0,
        whole_s: vec![],
        loop_s: vec![],
        first_output: None,
    }
}

/// "min / median / max" of `v`.
fn spread(v: &mut [f64], decimals: usize) -> String {
    let (lo, mid, hi) = (percentile(v, 0.0), percentile(v, 0.5), percentile(v, 1.0));
    format!("{lo:.decimals$} / {mid:.decimals$} / {hi:.decimals$}")
}
