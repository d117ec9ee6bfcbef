//! `dressflow-bench swap`: hot-swaps of the inferencer, and what they cost the safety gate.
use crate::latency::Link;
use crate::percentile;
use anyhow::bail;
use clap::Args;
use dressing::catalog::CATALOG;
use graph::LoadedGraph;
use launch::swap::{self, SwapOutcome, SwapRequest, SwapService};
use launch::{LaunchOptions, Launched};
use msg::Sample;
use runtime::lock;
use runtime::net::{self, Role};
use runtime::secure;
use safety_gate::SafetyGateParams;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

#[derive(Args)]
pub struct BenchSwapArgs {
    /// Swaps of the inferencer (alternating `nn` and `paper`).
    #[arg(long, default_value_t = 20)]
    pub swaps: usize,
    /// Seconds of gate output watched without swaps, as the baseline.
    #[arg(long, default_value_t = 10.0)]
    pub baseline: f64,
    /// Graph file (default ./dataflow.yaml, else the embedded default); its recorder is left
    /// out and it runs on a free port. Relative params resolve against the current folder.
    #[arg(long)]
    pub graph: Option<PathBuf>,
}

/// Arrival time, stamp and seq of each gate command the benchmark received.
type Arrivals = Arc<Mutex<Vec<(Instant, u64, u64)>>>;

/// Longest gap between arrivals (wall) and between stamps (graph time) in `from..to`, and how
/// many seqs arrived twice.
fn gaps(arrivals: &[(Instant, u64, u64)], from: Instant, to: Instant) -> (Duration, u64, usize) {
    let window: Vec<_> = arrivals
        .iter()
        .filter(|(t, ..)| *t >= from && *t <= to)
        .collect();
    let mut wall = Duration::ZERO;
    let mut stamp = 0;
    for w in window.windows(2) {
        wall = wall.max(w[1].0 - w[0].0);
        stamp = stamp.max(w[1].1.saturating_sub(w[0].1));
    }
    let mut seqs: Vec<u64> = window.iter().map(|a| a.2).collect();
    seqs.sort_unstable();
    let n = seqs.len();
    seqs.dedup();
    (wall, stamp, n - seqs.len())
}

pub fn bench(a: BenchSwapArgs) -> anyhow::Result<()> {
    if a.swaps == 0 {
        bail!("--swaps must be at least 1");
    }
    let source = LoadedGraph::load_default(a.graph.as_deref(), CATALOG)?;
    let mut g = source.graph.clone();
    g.nodes.retain(|n| n.operator != "recorder");
    let link = match g.security {
        graph::SecurityMode::On => Link::Quic,
        graph::SecurityMode::Off => Link::Tcp,
    };
    g.zenoh.listen = vec![format!("{}/127.0.0.1:{}", link.name(), link.free_port()?)];
    g.zenoh.connect.clear();
    let (Some(inferencer), Some(gate)) = (
        g.nodes.iter().find(|n| n.operator == "mrd-inferencer"),
        g.nodes.iter().find(|n| n.operator == "safety-gate"),
    ) else {
        bail!(
            "{} needs an mrd-inferencer and a safety-gate node",
            source.path.display()
        );
    };
    let (inferencer, gate_key) = (inferencer.clone(), g.key(&gate.id, "wheelchair_command"));
    let period_ms = 1e3
        / gate
            .params::<SafetyGateParams>()
            .map_err(|e| anyhow::anyhow!("bad param `{}` of `{}`: {}", e.path, gate.id, e.message))?
            .rate_hz;
    let text = serde_yaml::to_string(&g)?;
    let g = LoadedGraph::from_text(Path::new("<bench swap graph>"), text, CATALOG)?;
    let rt = tokio::runtime::Runtime::new()?;
    rt.block_on(async move {
        let opts = LaunchOptions {
            echo_logs: false,
            ..Default::default()
        };
        let mut launched = Launched::start(g.clone(), &opts).await?;
        if launch::uses_sim_clock(&g) {
            launched.start_sim_clock(1.0);
        }
        let mut service = SwapService::declare(&launched).await?;
        let (stop, mut stopped) = tokio::sync::oneshot::channel::<()>();
        let launcher = tokio::spawn(async move {
            loop {
                tokio::select! {
                    q = service.next() => service.serve(&mut launched, q).await,
                    _ = &mut stopped => return launched,
                }
            }
        });
        let client = net::open(&g.graph, Role::Peer, &[], &secure::console_transport(&g)?)?;
        let arrivals: Arrivals = Arc::default();
        let sink = arrivals.clone();
        let _sub = client
            .declare_subscriber(&gate_key)
            .callback(move |s| {
                if let Ok(sample) = Sample::decode(&s.payload().to_bytes()) {
                    let h = sample.header;
                    let mut v = lock(&sink);
                    v.push((Instant::now(), h.stamp_ns, h.seq));
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!("cannot subscribe to {gate_key}: {e}"))?;
        let got = || lock(&arrivals).len();
        let deadline = Instant::now() + Duration::from_secs(10);
        while got() < 10 {
            if Instant::now() > deadline {
                bail!("no commands from the safety gate on {gate_key}");
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        let base_from = Instant::now();
        tokio::time::sleep(Duration::from_secs_f64(a.baseline)).await;
        let base_to = Instant::now();
        let mut outcomes: Vec<(Duration, SwapOutcome)> = Vec::new();
        for i in 0..a.swaps {
            let mut params = serde_json::to_value(&inferencer.params)?;
            params["method"] = if i % 2 == 0 { "nn" } else { "paper" }.into();
            let req = SwapRequest {
                node: inferencer.id.clone(),
                operator: None,
                exec: None,
                params: Some(params),
                timeout_ms: swap::DEFAULT_TIMEOUT.as_millis() as u64,
            };
            let t = Instant::now();
            let outcome = swap::request(&client, &g.graph, &req).await?;
            outcomes.push((t.elapsed(), outcome));
        }
        let swaps_to = Instant::now();
        let _ = stop.send(());
        let launched = launcher.await?;
        launched.shutdown().await;

        let all = lock(&arrivals).clone();
        let (base_wall, base_stamp, base_repeats) = gaps(&all, base_from, base_to);
        let (wall, stamp, repeats) = gaps(&all, base_to, swaps_to);
        let mut total: Vec<f64> = outcomes.iter().map(|(d, _)| d.as_secs_f64() * 1e3).collect();
        let mut ready: Vec<f64> = outcomes.iter().map(|(_, o)| o.ready_ms).collect();
        println!(
            "{} swaps of `{}` (nn <-> paper) while the simulated session runs",
            outcomes.len(),
            inferencer.id
        );
        println!(
            "swap duration (command to old instance gone): p50 {:.0} ms, max {:.0} ms; new instance ready: p50 {:.0} ms",
            percentile(&mut total, 0.5),
            percentile(&mut total, 1.0),
            percentile(&mut ready, 0.5)
        );
        println!(
            "{:<34} {:>12} {:>12} {:>8}",
            "longest gap in the gate's output", "no swaps", "swapping", "ratio"
        );
        let wall_ms = |d: Duration| d.as_secs_f64() * 1e3;
        println!(
            "{:<34} {:>9.1} ms {:>9.1} ms {:>7.2}x",
            "arrival (wall)",
            wall_ms(base_wall),
            wall_ms(wall),
            wall_ms(wall) / wall_ms(base_wall).max(1e-9)
        );
        println!(
            "{:<34} {:>9.1} ms {:>9.1} ms {:>7.2}x",
            "stamps (graph time)",
            base_stamp as f64 * 1e-6,
            stamp as f64 * 1e-6,
            stamp as f64 / (base_stamp as f64).max(1.0)
        );
        println!(
            "control period {period_ms:.0} ms; repeated seqs: {base_repeats} without swaps, {repeats} while swapping"
        );
        anyhow::Ok(())
    })
}
