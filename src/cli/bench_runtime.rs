//! `dressflow bench hop` and `dressflow bench replay`: the runtime's overhead against bare
//! zenoh, and replay speed, each against a baseline measured in the same run.
use crate::graph::LoadedGraph;
use crate::launch::{LaunchOptions, Launched};
use crate::msg::{Body, Header, JointState, Sample};
use anyhow::{bail, Context as _};
use clap::Args;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::qos::CongestionControl;
use zenoh::Wait;

#[derive(Args)]
pub struct HopArgs {
    /// Samples sent at 100 Hz per round.
    #[arg(long, default_value_t = 500)]
    pub paced: usize,
    /// Samples sent back to back per round.
    #[arg(long, default_value_t = 5000)]
    pub burst: usize,
    /// Alternating rounds of bare zenoh and dressflow.
    #[arg(long, default_value_t = 3)]
    pub rounds: usize,
}

#[derive(Args)]
pub struct EchoArgs {
    /// Endpoint to connect to.
    #[arg(long)]
    pub connect: String,
    #[arg(long = "in")]
    pub input: String,
    #[arg(long)]
    pub out: String,
}

/// The baseline: a bare zenoh subscriber that republishes every payload from its callback.
pub fn bare_echo(a: EchoArgs) -> anyhow::Result<()> {
    let mut config = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, k: &str, v: &str| {
        c.insert_json5(k, v)
            .map_err(|e| anyhow::anyhow!("{k}: {e}"))
    };
    set(&mut config, "mode", "\"peer\"")?;
    set(
        &mut config,
        "connect/endpoints",
        &format!("[\"{}\"]", a.connect),
    )?;
    set(&mut config, "listen/endpoints", "[\"tcp/127.0.0.1:0\"]")?;
    set(&mut config, "scouting/multicast/enabled", "false")?;
    let session = zenoh::open(config)
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let publisher = session
        .declare_publisher(a.out)
        .congestion_control(CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let _sub = session
        .declare_subscriber(a.input)
        .callback(move |s| {
            let _ = publisher.put(s.payload().clone()).wait();
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    // Runs until the benchmark kills it.
    loop {
        std::thread::park();
    }
}

/// Round-trip times (µs) of samples tagged by index in positions[0].
struct Probe {
    sent: Mutex<Vec<Option<Instant>>>,
    rtt_us: Mutex<Vec<f64>>,
}

impl Probe {
    fn new(n: usize) -> Arc<Probe> {
        Arc::new(Probe {
            sent: Mutex::new(vec![None; n]),
            rtt_us: Mutex::new(Vec::with_capacity(n)),
        })
    }
    fn on_reply(&self, bytes: &[u8]) {
        let now = Instant::now();
        if let Ok(Sample {
            body: Body::JointState(js),
            ..
        }) = Sample::decode(bytes)
        {
            let i = js.positions[0] as usize;
            if let Some(Some(t)) = self.sent.lock().unwrap_or_else(|e| e.into_inner()).get(i) {
                self.rtt_us
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .push((now - *t).as_secs_f64() * 1e6);
            }
        }
    }
}

fn joint_sample(i: usize) -> Vec<u8> {
    Sample {
        header: Header {
            seq: i as u64,
            source: "bench".into(),
            ..Default::default()
        },
        body: Body::JointState(JointState {
            positions: [i as f64; 14],
            velocities: Some([0.1; 14]),
        }),
    }
    .encode()
}

/// Sends `n` samples (every `period`, or back to back) and returns per-hop latencies (µs).
async fn round(
    session: &zenoh::Session,
    out_key: &str,
    in_key: &str,
    n: usize,
    period: Option<Duration>,
) -> anyhow::Result<Vec<f64>> {
    let probe = Probe::new(n);
    let p = probe.clone();
    let sub = session
        .declare_subscriber(in_key)
        .callback(move |s| p.on_reply(&s.payload().to_bytes()))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let publisher = session
        .declare_publisher(out_key.to_string())
        .congestion_control(CongestionControl::Block)
        .express(true)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    tokio::time::sleep(Duration::from_millis(500)).await;
    let mut ticker = period.map(tokio::time::interval);
    for i in 0..n {
        if let Some(t) = ticker.as_mut() {
            t.tick().await;
        }
        let bytes = joint_sample(i);
        probe.sent.lock().unwrap_or_else(|e| e.into_inner())[i] = Some(Instant::now());
        publisher
            .put(bytes)
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    let deadline = Instant::now() + Duration::from_secs(10);
    while probe.rtt_us.lock().unwrap_or_else(|e| e.into_inner()).len() < n
        && Instant::now() < deadline
    {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    drop(sub);
    let rtt = probe
        .rtt_us
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .clone();
    if rtt.len() < n {
        bail!("{} of {n} samples came back", rtt.len());
    }
    Ok(rtt.into_iter().map(|r| r / 2.0).collect())
}

fn percentile(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[((v.len() as f64 - 1.0) * p).round() as usize]
}

pub fn hop(a: HopArgs) -> anyhow::Result<()> {
    let rt = tokio::runtime::Runtime::new()?;
    rt.block_on(async move {
        let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
        let text = format!(
            "graph: bench\nzenoh:\n  listen: [tcp/127.0.0.1:{port}]\nnodes:\n  - id: relay\n    operator: preprocessor\n    inputs: {{joints: external/joints}}\n    outputs: [joint_state]\n    params: {{median_window: 1}}\n"
        );
        let g = LoadedGraph::from_text(Path::new("<bench graph>"), text)?;
        let launched = Launched::start(g.clone(), &LaunchOptions { echo_logs: false, ..Default::default() }).await?;
        let session = launched.session.clone();
        let exe = std::env::current_exe()?;
        let mut echo = tokio::process::Command::new(exe)
            .args(["bench-echo", "--connect", &format!("tcp/127.0.0.1:{port}"), "--in", "bench/bare/in", "--out", "bench/bare/out"])
            .stdout(Stdio::null())
            .kill_on_drop(true)
            .spawn()
            .context("starting the bare zenoh echo")?;
        tokio::time::sleep(Duration::from_millis(500)).await;
        let ours = (g.graph.key("external", "joints"), g.graph.key("relay", "joint_state"));
        let bare = ("bench/bare/in".to_string(), "bench/bare/out".to_string());
        println!("per-hop latency of a {}-byte joint-state sample, loopback (µs)", joint_sample(0).len());
        println!("{:<22} {:>10} {:>10} {:>10} {:>10} {:>8} {:>8}", "load", "bare p50", "bare p99", "ours p50", "ours p99", "p50 x", "p99 x");
        for (label, n, period) in [
            ("100 Hz", a.paced, Some(Duration::from_millis(10))),
            ("max rate", a.burst, None),
        ] {
            // Alternate the two so that load from elsewhere on the machine hits both alike.
            let (mut b, mut o) = (Vec::new(), Vec::new());
            for _ in 0..a.rounds {
                b.extend(round(&session, &bare.0, &bare.1, n, period).await?);
                o.extend(round(&session, &ours.0, &ours.1, n, period).await?);
            }
            let (b50, b99, o50, o99) = (percentile(&mut b, 0.5), percentile(&mut b, 0.99), percentile(&mut o, 0.5), percentile(&mut o, 0.99));
            println!("{label:<22} {b50:>10.1} {b99:>10.1} {o50:>10.1} {o99:>10.1} {:>8.2} {:>8.2}", o50 / b50, o99 / b99);
        }
        let _ = echo.kill().await;
        launched.shutdown().await;
        anyhow::Ok(())
    })
}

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
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let rec = dir.join("session.mcap");
    let graph = dir.join("graph.yaml");
    std::fs::write(
        &graph,
        format!(
            "graph: bench-replay\nclock: sim\nzenoh:\n  listen: [tcp/127.0.0.1:{port}]\nnodes:\n  - id: baxter-bridge\n    operator: baxter-bridge\n    outputs: [joint_state]\n  - id: whill-bridge\n    operator: whill-bridge\n    inputs: {{command: safety-gate/wheelchair_command}}\n    outputs: [state]\n  - id: preprocessor\n    operator: preprocessor\n    inputs: {{joints: baxter-bridge/joint_state}}\n    outputs: [joint_state]\n  - id: safety-gate\n    operator: safety-gate\n    inputs: {{joints: preprocessor/joint_state, wheelchair_state: whill-bridge/state}}\n    outputs: [wheelchair_command, status, arm_command]\n  - id: recorder\n    operator: recorder\n    params: {{file: {}}}\n",
            rec.display()
        ),
    )?;
    let exe = std::env::current_exe()?;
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
