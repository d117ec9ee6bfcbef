//! `dressflow-bench replay`: the whole `dressflow replay --max` command on a recorded
//! simulated session, as a multiple of real time.
use crate::latency::free_port;
use anyhow::bail;
use clap::Args;
use std::path::PathBuf;
use std::process::Stdio;

#[derive(Args)]
pub struct ReplayBenchArgs {
    /// Seconds of simulated session to record and replay.
    #[arg(long, default_value_t = 40.0)]
    pub seconds: f64,
    /// Replays to time.
    #[arg(long, default_value_t = 3)]
    pub runs: usize,
}

/// Records a simulated session (bridges, preprocessor, gate) and replays it `--max`.
pub fn replay(a: ReplayBenchArgs) -> anyhow::Result<()> {
    let dir = std::env::temp_dir().join(format!("dressflow-bench-replay-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let port = free_port()?;
    let rec = dir.join("session.mcap");
    let graph = dir.join("graph.yaml");
    std::fs::write(
        &graph,
        format!(
            "graph: bench-replay\nclock: sim\nsecurity: off\nzenoh:\n  listen: [tcp/127.0.0.1:{port}]\nnodes:\n  - id: baxter-bridge\n    operator: baxter-bridge\n    outputs: [joint_state]\n  - id: whill-bridge\n    operator: whill-bridge\n    inputs: {{command: safety-gate/wheelchair_command}}\n    outputs: [state]\n  - id: preprocessor\n    operator: preprocessor\n    inputs: {{joints: baxter-bridge/joint_state}}\n    outputs: [joint_state]\n  - id: safety-gate\n    operator: safety-gate\n    inputs: {{joints: preprocessor/joint_state, wheelchair_state: whill-bridge/state}}\n    outputs: [wheelchair_command, status, arm_command]\n  - id: recorder\n    operator: recorder\n    params: {{file: {}}}\n",
            rec.display()
        ),
    )?;
    // The whole commands users run: `dressflow launch` and `dressflow replay`, built beside us.
    let exe = std::env::current_exe()?.with_file_name("dressflow");
    let status = std::process::Command::new(&exe)
        .arg("launch")
        .arg(&graph)
        .args(["--speed", "20", "--duration", &a.seconds.to_string()])
        .stderr(Stdio::null())
        .status()?;
    if !status.success() {
        bail!("recording the simulated session failed");
    }
    println!(
        "replay --max of a {:.0} s simulated session ({})",
        a.seconds,
        rec.display()
    );
    println!(
        "{:<6} {:>12} {:>12} {:>10} {:>8}",
        "run", "graph s", "wall s", "x real", "lost"
    );
    for run in 0..a.runs {
        let out: PathBuf = dir.join(format!("out-{run}.mcap"));
        let o = std::process::Command::new(&exe)
            .arg("replay")
            .arg(&rec)
            .args(["--max", "--out"])
            .arg(&out)
            .stderr(Stdio::null())
            .output()?;
        if !o.status.success() {
            bail!("replay failed");
        }
        let r: serde_json::Value = serde_json::from_slice(&o.stdout)?;
        let (gs, ws) = (
            r["graph_seconds"].as_f64().unwrap_or(0.0),
            r["wall_seconds"].as_f64().unwrap_or(1.0),
        );
        println!(
            "{run:<6} {gs:>12.2} {ws:>12.3} {:>10.0} {:>8}",
            gs / ws,
            r["lost"]
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}
