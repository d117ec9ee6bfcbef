//! `validate`, `launch`, `ps`, `echo`, `pub`: working with a graph on the network.
use anyhow::{bail, Context as _};
use clap::Args;
use dressing::catalog::CATALOG;
use dressing::progress::SessionProgress;
use dressing::run::{RunMonitor, RunSummary};
use graph::{keys, LoadedGraph};
use launch::swap::SwapService;
use launch::{self, LaunchOptions, Launched};
use msg::{Body, Header, Sample};
use recorder::RecorderStatus;
use runtime::net::{self, Role};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::PathBuf;
use std::time::{Duration, Instant};
use zenoh::Wait;

/// A session of the person at the console, with the `operator` identity when security is on.
pub fn console_session(g: &LoadedGraph) -> anyhow::Result<zenoh::Session> {
    let transport = runtime::secure::console_transport(g)?;
    Ok(net::open(&g.graph, Role::Peer, &[], &transport)?)
}

#[derive(Args)]
pub struct ValidateArgs {
    /// Graph file (default ./dataflow.yaml, else the embedded default).
    pub file: Option<PathBuf>,
}

pub fn validate(a: ValidateArgs) -> anyhow::Result<()> {
    let g = LoadedGraph::load_default(a.file.as_deref(), CATALOG)?;
    println!(
        "{}: graph `{}` is valid ({} nodes)",
        g.path.display(),
        g.graph.graph,
        g.graph.nodes.len()
    );
    Ok(())
}

/// How a session runs: where, how fast, how long.
#[derive(Args)]
pub struct SessionArgs {
    /// Start only the nodes placed on this machine.
    #[arg(long)]
    pub machine: Option<String>,
    /// Run simulated time K times faster (graphs with `clock: sim`).
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Stop after this many seconds of graph time (a session with a trajectory also ends
    /// when it is done).
    #[arg(long)]
    pub duration: Option<f64>,
}

#[derive(Args)]
pub struct LaunchArgs {
    /// Graph file (default ./dataflow.yaml, else the embedded default).
    pub file: Option<PathBuf>,
    #[command(flatten)]
    pub session: SessionArgs,
    /// Also write the session summary as JSON here.
    #[arg(long)]
    pub summary_json: Option<PathBuf>,
}

pub fn launch(a: LaunchArgs) -> anyhow::Result<()> {
    let g = LoadedGraph::load_default(a.file.as_deref(), CATALOG)?;
    let summary = run_session(g, &a.session, false, |_, _| {
        |elapsed_ns| format!("{:.1} s of graph time", elapsed_ns as f64 * 1e-9)
    })?;
    println!("{summary}");
    if let Some(path) = &a.summary_json {
        std::fs::write(path, serde_json::to_string_pretty(&summary)? + "\n")
            .with_context(|| format!("writing the summary to {}", path.display()))?;
    }
    Ok(())
}

/// Launches this machine's nodes of `g`, runs until the session ends, stops them, and says
/// how it went. `watch` is called with the launcher's session once the graph runs, and its
/// result with the graph time since the start every 20 ms: what it returns is shown on the
/// progress line (on a terminal) beside the trajectory's phase and progress.
///
/// A session ends on Ctrl-C, SIGTERM, every node exiting, the trajectory's end, after
/// `--duration`, and, if `on_enter`, on a line typed on stdin (not at the end of input).
pub fn run_session<W: FnMut(u64) -> String>(
    g: LoadedGraph,
    a: &SessionArgs,
    on_enter: bool,
    watch: impl FnOnce(&zenoh::Session, &graph::Graph) -> W,
) -> anyhow::Result<RunSummary> {
    let speed = a.speed;
    if !(speed.is_finite() && speed > 0.0) {
        bail!("--speed must be a positive number, got {speed}");
    }
    let sim = launch::uses_sim_clock(&g);
    if !sim && speed != 1.0 {
        bail!(
            "--speed needs a simulated clock: graph `{}` has `clock: wall`; set `clock: sim` in {}",
            g.graph.graph,
            g.path.display()
        );
    }
    let rt = tokio::runtime::Runtime::new()?;
    rt.block_on(async move {
        let opts = LaunchOptions {
            machine: a.machine.clone(),
            ..Default::default()
        };
        let name = g.graph.graph.clone();
        let graph = g.graph.clone();
        let mut launched = Launched::start(g, &opts).await?;
        let monitor = RunMonitor::start(&launched.session, &graph, launched.base_dir())?;
        let mut watch = watch(&launched.session, &graph);
        let progress = SessionProgress::new();
        if sim {
            launched.start_sim_clock(speed);
        }
        let mut swaps = SwapService::declare(&launched).await?;
        tracing::info!(graph = %name, nodes = ?launched.node_ids(), "graph running; Ctrl-C stops it");
        let mut enter = enter_pressed(on_enter);
        let start = launched.graph_now_ns();
        let running = Instant::now();
        let mut absent = BTreeMap::new();
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
        let mut reported = Vec::new();
        loop {
            tokio::select! {
                _ = tokio::signal::ctrl_c() => break,
                _ = term.recv() => break,
                Some(()) = enter.recv() => break,
                q = swaps.next() => swaps.serve(&mut launched, q).await,
                _ = tokio::time::sleep(Duration::from_millis(20)) => {}
            }
            for (node, status) in launched.exited() {
                if !reported.contains(&node) {
                    tracing::error!(%node, %status, "node exited");
                    reported.push(node);
                }
            }
            if reported.len() == launched.node_ids().len() {
                break;
            }
            if running.elapsed() >= ELSEWHERE_GRACE {
                report_absent(&mut absent, launched.absent_elsewhere());
            }
            let now = launched.graph_now_ns();
            let elapsed_ns = now.saturating_sub(start);
            let message = watch(elapsed_ns);
            if progress.shown() {
                progress.update(monitor.trajectory(), message);
            }
            if a
                .duration
                .is_some_and(|d| elapsed_ns as f64 >= d * 1e9)
                || monitor.is_over(now)
            {
                break;
            }
        }
        progress.finish();
        // Judged before the shutdown, whose stops are not part of the session.
        let duration_ns = launched.graph_now_ns().saturating_sub(start);
        let recording = recording_file(&launched.session, &name).await;
        let summary = monitor.summary(duration_ns, recording, launched.never_live_elsewhere());
        drop(monitor);
        launched.shutdown().await;
        anyhow::Ok(summary)
    })
}

/// A line typed on stdin, if `listen`: a thread reads it (stdin has no async reader that
/// leaves the terminal usable), and end of input (stdin not a terminal) never ends a session.
fn enter_pressed(listen: bool) -> tokio::sync::mpsc::Receiver<()> {
    let (tx, rx) = tokio::sync::mpsc::channel(1);
    if listen {
        std::thread::spawn(move || {
            let mut line = String::new();
            if matches!(std::io::stdin().read_line(&mut line), Ok(n) if n > 0) {
                let _ = tx.blocking_send(());
            }
        });
    }
    rx
}

/// How long after its own nodes are live a launch lets the nodes of other machines take to
/// become live before it says they are not (their launchers may start a little later).
const ELSEWHERE_GRACE: Duration = Duration::from_secs(5);

/// Warns when nodes of other machines are not live (never were, or went away), and says when
/// they are back; `reported` is what was said last.
fn report_absent(reported: &mut BTreeMap<String, Vec<String>>, now: BTreeMap<String, Vec<String>>) {
    if now == *reported {
        return;
    }
    for (machine, nodes) in &now {
        tracing::warn!(%machine, ?nodes, "nodes of another machine are not live: is its launcher running, and can it reach this one?");
    }
    if now.is_empty() {
        tracing::info!("the nodes of every other machine are live");
    }
    *reported = now;
}

/// The file the graph's recorder is writing, from its typed status.
async fn recording_file(session: &zenoh::Session, graph: &str) -> Option<PathBuf> {
    launch::query_status(session, graph, Duration::from_millis(500))
        .await
        .into_iter()
        .filter(|s| {
            CATALOG
                .kind(&s.operator)
                .is_some_and(|k| k.traits.records_all)
        })
        .filter_map(|s| serde_json::from_value::<RecorderStatus>(s.operator_status).ok())
        .find_map(|s| s.file)
}

#[derive(Args)]
pub struct PsArgs {
    /// Graph file (default ./dataflow.yaml, else the embedded default).
    #[arg(long)]
    pub graph: Option<PathBuf>,
    /// Print JSON lines instead of a table.
    #[arg(long)]
    pub json: bool,
}

pub fn ps(a: PsArgs) -> anyhow::Result<()> {
    let g = LoadedGraph::load_default(a.graph.as_deref(), CATALOG)?;
    let session = console_session(&g)?;
    let rt = tokio::runtime::Runtime::new()?;
    // Peers do not forward queries for each other, so `ps` must be linked to every node
    // itself: ask until every node of the graph answers, or, after a second for gossip to
    // link it to the others, every node whose liveliness token it sees (a machine that died
    // is gone from them within the lease), or for 3 s. Seeing no token at all means no link
    // yet, not that nothing runs: that waits for the 3 s.
    let started = Instant::now();
    let statuses = loop {
        let s = rt.block_on(launch::query_status(
            &session,
            &g.graph.graph,
            Duration::from_millis(500),
        ));
        let answered = |id: &str| s.iter().any(|st| st.node == id);
        let all = g.graph.nodes.iter().all(|n| answered(&n.id));
        let live_answered = started.elapsed() > Duration::from_secs(1) && {
            let live = live_nodes(&session, &g.graph);
            !live.is_empty() && live.iter().all(|n| answered(n))
        };
        if all || live_answered || started.elapsed() > Duration::from_secs(3) {
            break s;
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let clocks = if runtime::clocks::spans_clocks(&g.graph) {
        rt.block_on(launch::clocks::query_clocks(
            &session,
            &g.graph,
            Duration::from_millis(500),
        ))
    } else {
        vec![]
    };
    let mut out = std::io::stdout().lock();
    if a.json {
        for s in &statuses {
            writeln!(out, "{}", serde_json::to_string(s)?)?;
        }
        for (report, offset) in &clocks {
            let line = serde_json::json!({ "clock": report, "against_console": offset });
            writeln!(out, "{line}")?;
        }
        return Ok(());
    }
    writeln!(
        out,
        "{:<10} {:<16} {:<16} {:>4} {:<10} {:>7} {:>9}  rates (Hz)",
        "GRAPH", "NODE", "INSTANCE", "GEN", "MACHINE", "PID", "UPTIME"
    )?;
    for s in &statuses {
        let rates: Vec<String> = s
            .inputs
            .iter()
            .map(|(k, c)| format!("in:{k}={:.1}", c.rate_hz))
            .chain(
                s.outputs
                    .iter()
                    .map(|(k, c)| format!("out:{k}={:.1}", c.rate_hz)),
            )
            .collect();
        writeln!(
            out,
            "{:<10} {:<16} {:016x} {:>4} {:<10} {:>7} {:>8.1}s  {}",
            s.graph,
            s.node,
            s.instance,
            s.generation,
            s.machine.as_deref().unwrap_or("-"),
            s.pid,
            s.uptime_s,
            rates.join(" ")
        )?;
    }
    if !clocks.is_empty() {
        writeln!(
            out,
            "\n{:<10} {:>12} {:>8}  offsets it measured (other clock minus its own)",
            "CLOCK", "VS CONSOLE", "RTT"
        )?;
    }
    let ms = |ns: i64| ns as f64 * 1e-6;
    for (report, offset) in &clocks {
        let measured: Vec<String> = report
            .offsets
            .iter()
            .map(|(m, o)| {
                format!(
                    "{m} {:+.1} ms (rtt {:.1} ms)",
                    ms(o.offset_ns),
                    ms(o.rtt_ns as i64)
                )
            })
            .collect();
        writeln!(
            out,
            "{:<10} {:>+9.1} ms {:>5.1} ms  {}",
            report.machine,
            ms(offset.offset_ns),
            ms(offset.rtt_ns as i64),
            if measured.is_empty() {
                "none yet".to_string()
            } else {
                measured.join(", ")
            }
        )?;
    }
    if statuses.is_empty() {
        eprintln!(
            "no live nodes of graph `{}` answered (is it launched? endpoints {:?})",
            g.graph.graph, g.graph.zenoh.listen
        );
    }
    Ok(())
}

/// The nodes whose liveliness tokens `session` sees.
fn live_nodes(session: &zenoh::Session, g: &graph::Graph) -> std::collections::BTreeSet<String> {
    let Ok(replies) = session
        .liveliness()
        .get(keys::live_all(g))
        .timeout(Duration::from_millis(300))
        .wait()
    else {
        return Default::default();
    };
    let mut live = std::collections::BTreeSet::new();
    while let Ok(reply) = replies.recv() {
        if let Some((node, _)) = reply
            .result()
            .ok()
            .and_then(|s| keys::parse_live(s.key_expr().as_str()))
        {
            live.insert(node);
        }
    }
    live
}

#[derive(Args)]
pub struct EchoArgs {
    /// Key expression, absolute (`dressflow/<graph>/...`) or relative to the graph
    /// (`safety-gate/status`, `*/joint_state`, `**`).
    pub key: String,
    #[arg(long)]
    pub graph: Option<PathBuf>,
    /// Exit after this many samples.
    #[arg(long, short = 'n')]
    pub count: Option<usize>,
    /// Exit after this many seconds.
    #[arg(long)]
    pub timeout: Option<f64>,
}

pub fn echo(a: EchoArgs) -> anyhow::Result<()> {
    let g = LoadedGraph::load_default(a.graph.as_deref(), CATALOG)?;
    let key = keys::absolute(&g.graph, &a.key);
    let session = console_session(&g)?;
    let sub = session
        .declare_subscriber(&key)
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot subscribe to `{key}`: {e}"))?;
    let deadline = a
        .timeout
        .map(|t| Instant::now() + Duration::from_secs_f64(t));
    let mut n = 0;
    let mut out = std::io::stdout().lock();
    while a.count.is_none_or(|c| n < c) {
        let wait = match deadline {
            Some(d) => match d.checked_duration_since(Instant::now()) {
                Some(w) => w,
                None => break,
            },
            None => Duration::from_secs(3600),
        };
        let Ok(Some(s)) = sub.recv_timeout(wait) else {
            if deadline.is_some() {
                break;
            }
            continue;
        };
        let k = s.key_expr().as_str();
        if !keys::is_data_key(k) {
            continue;
        }
        let line = match Sample::decode(&s.payload().to_bytes()) {
            Ok(sample) if matches!(sample.body, Body::Barrier(_)) => continue,
            Ok(sample) => {
                let mut v = sample.to_json();
                v["key"] = k.into();
                v
            }
            Err(e) => serde_json::json!({ "key": k, "error": e.to_string() }),
        };
        writeln!(out, "{line}")?;
        out.flush()?;
        n += 1;
    }
    Ok(())
}

#[derive(Args)]
pub struct PubArgs {
    /// Key relative to the graph, e.g. `external/control`.
    pub key: String,
    /// The body as JSON, e.g. '"e_stop"' for a Control, '{"forward":0,"sideways":0}'.
    pub body: String,
    #[arg(long)]
    pub graph: Option<PathBuf>,
}

pub fn publish(a: PubArgs) -> anyhow::Result<()> {
    let g = LoadedGraph::load_default(a.graph.as_deref(), CATALOG)?;
    let rel = a
        .key
        .strip_prefix(&format!("{}/", g.graph.prefix()))
        .unwrap_or(&a.key);
    let (node, port) = rel
        .split_once('/')
        .with_context(|| format!("key `{rel}` must be `node/output` or `external/name`"))?;
    // The type is the producer's output type, or for external keys the consumers' input type.
    let ty = g.graph.output_type(node, port).or_else(|| {
        g.graph.nodes.iter().find_map(|n| {
            n.inputs
                .iter()
                .find(|(_, src)| src.as_str() == rel)
                .and_then(|(p, _)| g.graph.kind_of(n)?.input(p))
        })
    });
    let Some(ty) = ty else {
        bail!(
            "no node of graph `{}` produces or consumes `{rel}`",
            g.graph.graph
        );
    };
    let tagged = format!("{{\"{}\": {}}}", snake(ty.name()), a.body);
    let body: Body = serde_json::from_str(&tagged)
        .with_context(|| format!("`{}` is not a valid {ty} body", a.body))?;
    let session = console_session(&g)?;
    let key = keys::absolute(&g.graph, rel);
    let publisher = session
        .declare_publisher(key.clone())
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot publish on `{key}`: {e}"))?;
    // Publish once the consumers are reachable, or after a grace period if none ever are.
    let deadline = Instant::now() + Duration::from_secs(3);
    while !publisher
        .matching_status()
        .wait()
        .is_ok_and(|m| m.matching())
        && Instant::now() < deadline
    {
        std::thread::sleep(Duration::from_millis(20));
    }
    let sample = Sample {
        header: Header {
            source: "cli".into(),
            stamp_ns: runtime::wall_ns(),
            ..Default::default()
        },
        body,
    };
    publisher
        .put(sample.encode())
        .wait()
        .map_err(|e| anyhow::anyhow!("publish failed: {e}"))?;
    drop(publisher);
    session.close().wait().map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(())
}

fn snake(name: &str) -> String {
    let mut s = String::new();
    for (i, c) in name.chars().enumerate() {
        if c.is_ascii_uppercase() {
            if i > 0 {
                s.push('_');
            }
            s.push(c.to_ascii_lowercase());
        } else {
            s.push(c);
        }
    }
    s
}
