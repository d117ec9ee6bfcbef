//! `dressflow-bench hop` and `e2e`: the runtime's overhead per hop and end to end against
//! bare zenoh, each against a baseline measured in the same run.
use crate::percentile;
use anyhow::{bail, Context as _};
use clap::Args;
use dressing::catalog::CATALOG;
use dressing::synth::{self, Subject};
use graph::LoadedGraph;
use launch::{self, LaunchOptions, Launched};
use msg::{
    Body, Header, JointState, JointVector, SafetyReason, SafetyState, Sample, WheelchairCommand,
    WheelchairState,
};
use runtime::status::NodeStatus;
use runtime::{lock, wall_ns};
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::pubsub::{Publisher, Subscriber};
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
pub struct E2eArgs {
    /// Joint-state samples sent at 100 Hz per round.
    #[arg(long, default_value_t = 1000)]
    pub samples: usize,
    /// Alternating rounds of the bare zenoh chain and the graph.
    #[arg(long, default_value_t = 3)]
    pub rounds: usize,
    /// The MRD model the inferencer loads (a relative path is taken from the current directory).
    #[arg(long, default_value = "models/demo.mrd")]
    pub model: PathBuf,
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

/// Starts a bare zenoh echo from `input` to `out`, linked to the graph's endpoint on `port`.
fn spawn_echo(port: u16, input: &str, out: &str) -> anyhow::Result<tokio::process::Child> {
    let connect = format!("tcp/127.0.0.1:{port}");
    tokio::process::Command::new(std::env::current_exe()?)
        .args(["echo", "--connect", &connect, "--in", input, "--out", out])
        .stdout(Stdio::null())
        .kill_on_drop(true)
        .spawn()
        .context("starting the bare zenoh echo")
}

pub(crate) fn free_port() -> std::io::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

/// The index of the sample behind a reply, given each sent sample's (send time, stamp).
type Cause = fn(&Sample, &[(Instant, u64)]) -> Option<usize>;

/// What a round sends, and how a reply is traced back to the sample that caused it.
struct Load {
    /// Encodes sample `i` of a round, stamped `stamp_ns` (the wall clock at send).
    sample: fn(usize, u64) -> Vec<u8>,
    cause: Cause,
}

/// `bench hop`: joint states tagged by index in every position (a median of 1 passes it on).
const TAGGED: Load = Load {
    sample: tagged_sample,
    cause: tag_of,
};

/// `bench e2e`: the demonstrated motion, traced back by stamps.
const TRAJECTORY: Load = Load {
    sample: trajectory_sample,
    cause: traced_cause,
};

fn joint_sample(
    seq: usize,
    stamp_ns: u64,
    positions: JointVector,
    velocities: JointVector,
) -> Vec<u8> {
    Sample {
        header: Header {
            seq: seq as u64,
            stamp_ns,
            source: "bench".into(),
            ..Default::default()
        },
        body: Body::JointState(JointState {
            positions,
            velocities: Some(velocities),
        }),
    }
    .encode()
}

fn tagged_sample(i: usize, _: u64) -> Vec<u8> {
    joint_sample(i, 0, [i as f64; 14], [0.1; 14])
}

fn tag_of(reply: &Sample, _: &[(Instant, u64)]) -> Option<usize> {
    match &reply.body {
        Body::JointState(js) => Some(js.positions[0] as usize),
        _ => None,
    }
}

/// The synthetic demonstration the shipped model was trained on, played back and forth at its
/// own speed by wall time: the pose at `stamp_ns`, with velocities as Baxter reports them.
fn trajectory_sample(i: usize, stamp_ns: u64) -> Vec<u8> {
    let demo = synth::DemoOptions::default();
    let subject = Subject::sample(demo.seed);
    let pose_at = |t_ns: u64| {
        let cycles = t_ns as f64 * 1e-9 / demo.duration_s;
        synth::pose(&subject, 1.0 - (cycles % 2.0 - 1.0).abs()).0
    };
    let period_ns = (1e9 / demo.rate_hz) as u64;
    let (now, next) = (pose_at(stamp_ns), pose_at(stamp_ns + period_ns));
    let velocities = std::array::from_fn(|j| (next[j] - now[j]) * demo.rate_hz);
    joint_sample(i, stamp_ns, now, velocities)
}

/// A forwarded sample keeps our stamp; a gate status carries the stamp of the preprocessor
/// output behind its prediction, which the preprocessor stamps with the graph's clock when it
/// receives our sample: the cause is the latest sample sent at or before that stamp. (A first
/// hop slower than the 10 ms send period would credit the next sample and leave this one
/// without a command.)
fn traced_cause(reply: &Sample, sent: &[(Instant, u64)]) -> Option<usize> {
    let stamp = match &reply.body {
        Body::SafetyStatus(s) => s.input_stamp_ns?,
        Body::JointState(_) => reply.header.stamp_ns,
        _ => return None,
    };
    sent.partition_point(|&(_, t)| t <= stamp).checked_sub(1)
}

/// For each sample sent, the first reply it caused and the latency (µs) from its send to it.
struct Probe {
    sent: Mutex<Vec<(Instant, u64)>>,
    first_reply: Mutex<Vec<Option<(f64, Sample)>>>,
    cause: Cause,
}

impl Probe {
    fn on_reply(&self, bytes: &[u8]) {
        let now = Instant::now();
        let Ok(reply) = Sample::decode(bytes) else {
            return;
        };
        let sent = lock(&self.sent);
        // A late reply to an earlier round's sample may name one this round has not sent.
        let Some(i) = (self.cause)(&reply, &sent).filter(|&i| i < sent.len()) else {
            return;
        };
        let latency = (now - sent[i].0).as_secs_f64() * 1e6;
        lock(&self.first_reply)[i].get_or_insert((latency, reply));
    }
}

/// A publisher into a chain and a subscriber at its end, measuring up to `n` samples.
struct Trial {
    probe: Arc<Probe>,
    publisher: Publisher<'static>,
    _replies: Subscriber<()>,
}

impl Trial {
    async fn open(
        session: &zenoh::Session,
        (out_key, in_key): (&str, &str),
        n: usize,
        load: &Load,
    ) -> anyhow::Result<Trial> {
        let probe = Arc::new(Probe {
            sent: Mutex::new(Vec::with_capacity(n)),
            first_reply: Mutex::new(vec![None; n]),
            cause: load.cause,
        });
        let p = probe.clone();
        let replies = session
            .declare_subscriber(in_key.to_string())
            .callback(move |s| p.on_reply(&s.payload().to_bytes()))
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        let publisher = session
            .declare_publisher(out_key.to_string())
            .congestion_control(CongestionControl::Block)
            .express(true)
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        Ok(Trial {
            probe,
            publisher,
            _replies: replies,
        })
    }

    /// Sends the next sample, recording its send time just before the put.
    async fn send(&self, load: &Load) -> anyhow::Result<()> {
        let stamp = wall_ns();
        let i = lock(&self.probe.sent).len();
        let bytes = (load.sample)(i, stamp);
        lock(&self.probe.sent).push((Instant::now(), stamp));
        self.publisher
            .put(bytes)
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))
    }

    fn answered(&self) -> usize {
        lock(&self.probe.first_reply).iter().flatten().count()
    }
}

/// Sends a sample every 50 ms until one is answered, so that rounds start only once every
/// link of the chain is up (`what` names the chain in the error).
async fn wait_flowing(
    session: &zenoh::Session,
    keys: (&str, &str),
    load: &Load,
    what: &str,
) -> anyhow::Result<()> {
    const TRIES: usize = 400;
    let trial = Trial::open(session, keys, TRIES, load).await?;
    for _ in 0..TRIES {
        trial.send(load).await?;
        tokio::time::sleep(Duration::from_millis(50)).await;
        if trial.answered() > 0 {
            return Ok(());
        }
    }
    bail!("{what}: nothing came back on {} within 20 s", keys.1)
}

/// Sends `n` samples (every `period`, or back to back) and returns, per sample, the latency
/// (µs) to the first reply it caused and that reply (None: none within 5 s of the last send).
async fn round(
    session: &zenoh::Session,
    keys: (&str, &str),
    n: usize,
    period: Option<Duration>,
    load: &Load,
) -> anyhow::Result<Vec<Option<(f64, Sample)>>> {
    let trial = Trial::open(session, keys, n, load).await?;
    // Lets the new subscriber's declaration reach the chain's last publisher.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let mut ticker = period.map(|p| {
        let mut t = tokio::time::interval(p);
        // A late tick must not send a burst: samples stay a period apart.
        t.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        t
    });
    for _ in 0..n {
        if let Some(t) = ticker.as_mut() {
            t.tick().await;
        }
        trial.send(load).await?;
    }
    let deadline = Instant::now() + Duration::from_secs(5);
    while trial.answered() < n && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let replies = std::mem::take(&mut *lock(&trial.probe.first_reply));
    Ok(replies)
}

/// The latencies of a round in which every sample must have come back.
fn every_one(replies: Vec<Option<(f64, Sample)>>) -> anyhow::Result<Vec<f64>> {
    let n = replies.len();
    let back: Vec<f64> = replies.into_iter().flatten().map(|(l, _)| l).collect();
    if back.len() < n {
        bail!("{} of {n} samples came back", back.len());
    }
    Ok(back)
}

pub fn hop(a: HopArgs) -> anyhow::Result<()> {
    let rt = tokio::runtime::Runtime::new()?;
    rt.block_on(async move {
        let port = free_port()?;
        let text = format!(
            "graph: bench\nsecurity: off\nzenoh:\n  listen: [tcp/127.0.0.1:{port}]\nnodes:\n  - id: relay\n    operator: preprocessor\n    inputs: {{joints: external/joints}}\n    outputs: [joint_state]\n    params: {{median_window: 1}}\n"
        );
        let g = LoadedGraph::from_text(Path::new("<bench graph>"), text, CATALOG)?;
        let launched = Launched::start(g.clone(), &LaunchOptions { echo_logs: false, ..Default::default() }).await?;
        let session = launched.session.clone();
        let mut echo = spawn_echo(port, "bench/bare/in", "bench/bare/out")?;
        tokio::time::sleep(Duration::from_millis(500)).await;
        let ours = (g.graph.key("external", "joints"), g.graph.key("relay", "joint_state"));
        let bare = ("bench/bare/in", "bench/bare/out");
        println!("per-hop latency of a {}-byte joint-state sample, loopback (µs)", tagged_sample(0, 0).len());
        println!("{:<22} {:>10} {:>10} {:>10} {:>10} {:>8} {:>8}", "load", "bare p50", "bare p99", "ours p50", "ours p99", "p50 x", "p99 x");
        for (label, n, period) in [
            ("100 Hz", a.paced, Some(Duration::from_millis(10))),
            ("max rate", a.burst, None),
        ] {
            // Alternate the two so that load from elsewhere on the machine hits both alike.
            let (mut b, mut o) = (Vec::new(), Vec::new());
            for _ in 0..a.rounds {
                b.extend(every_one(round(&session, bare, n, period, &TAGGED).await?)?);
                o.extend(every_one(round(&session, (ours.0.as_str(), ours.1.as_str()), n, period, &TAGGED).await?)?);
            }
            // A hop is half the round trip.
            let half = |v: Vec<f64>| -> Vec<f64> { v.into_iter().map(|r| r / 2.0).collect() };
            let (mut b, mut o) = (half(b), half(o));
            let (b50, b99, o50, o99) = (percentile(&mut b, 0.5), percentile(&mut b, 0.99), percentile(&mut o, 0.5), percentile(&mut o, 0.99));
            println!("{label:<22} {b50:>10.1} {b99:>10.1} {o50:>10.1} {o99:>10.1} {:>8.2} {:>8.2}", o50 / b50, o99 / b99);
        }
        let _ = echo.kill().await;
        launched.shutdown().await;
        anyhow::Ok(())
    })
}

/// The chain `bench e2e` measures against: three bare echoes, as many hops as the graph has.
const BARE_CHAIN: [&str; 4] = [
    "bench/bare/in",
    "bench/bare/a",
    "bench/bare/b",
    "bench/bare/out",
];

/// Publishes a parked chair 1 m from the robot at 50 Hz on `key` (what the WHILL bridge
/// reports), so that the gate's clearance and staleness rules let it be active.
async fn park_chair(
    session: &zenoh::Session,
    key: String,
) -> anyhow::Result<tokio::task::JoinHandle<()>> {
    let publisher = session
        .declare_publisher(key)
        .congestion_control(CongestionControl::Block)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(tokio::spawn(async move {
        let mut ticker = tokio::time::interval(Duration::from_millis(20));
        for seq in 0u64.. {
            ticker.tick().await;
            let state = Sample {
                header: Header {
                    seq,
                    stamp_ns: wall_ns(),
                    source: "bench".into(),
                    ..Default::default()
                },
                body: Body::WheelchairState(WheelchairState {
                    speed_mps: 0.0,
                    travelled_m: 0.0,
                    distance_to_robot_m: Some(1.0),
                    applied: WheelchairCommand::default(),
                    powered: true,
                    host_control: true,
                }),
            };
            if publisher.put(state.encode()).await.is_err() {
                return;
            }
        }
    }))
}

async fn node_status(session: &zenoh::Session, graph: &str, node: &str) -> Option<NodeStatus> {
    launch::query_status(session, graph, Duration::from_millis(500))
        .await
        .into_iter()
        .find(|s| s.node == node)
}

/// One round's figures: bare and graph latencies (µs), samples without a command, the
/// decisions that held the chair (and why), and the inferencer's own step time (p50, p99 µs).
#[derive(Default)]
struct E2eRound {
    bare: Vec<f64>,
    ours: Vec<f64>,
    missing: usize,
    stopped: usize,
    reasons: BTreeSet<SafetyReason>,
    step_us: Option<(f64, f64)>,
}

impl E2eRound {
    fn new(
        bare: Vec<f64>,
        decisions: Vec<Option<(f64, Sample)>>,
        step_us: Option<(f64, f64)>,
    ) -> E2eRound {
        let mut r = E2eRound {
            bare,
            step_us,
            ..Default::default()
        };
        for decision in decisions {
            let Some((latency, status)) = decision else {
                r.missing += 1;
                continue;
            };
            r.ours.push(latency);
            if let Body::SafetyStatus(s) = status.body {
                if s.state != SafetyState::Active {
                    r.stopped += 1;
                    r.reasons.extend(s.reasons);
                }
            }
        }
        r
    }

    /// Pools another round's samples into this one (step times are per round only).
    fn pool(&mut self, other: &E2eRound) {
        self.bare.extend(&other.bare);
        self.ours.extend(&other.ours);
        self.missing += other.missing;
        self.stopped += other.stopped;
        self.reasons.extend(&other.reasons);
    }

    /// Prints a table row; returns the graph's p99.
    fn print(&mut self, label: &str) -> f64 {
        let (b50, b99) = (
            percentile(&mut self.bare, 0.5),
            percentile(&mut self.bare, 0.99),
        );
        let [o50, o99, omax] = [0.5, 0.99, 1.0].map(|p| percentile(&mut self.ours, p));
        let (s50, s99) = self.step_us.map_or(("-".into(), "-".into()), |(a, b)| {
            (format!("{a:.0}"), format!("{b:.0}"))
        });
        println!(
            "{label:<6} {b50:>9.0} {b99:>9.0} {o50:>9.0} {o99:>9.0} {omax:>9.0} {:>7} {:>8} {:>6.2} {:>6.2} {s50:>10} {s99:>10}",
            self.missing,
            self.stopped,
            o50 / b50,
            o99 / b99
        );
        o99
    }
}

/// Latency from a joint-state sample to the gate decision it causes, through the real
/// preprocessor, inferencer and gate processes at 100 Hz, against a bare zenoh chain of as
/// many hops in alternating rounds.
pub fn e2e(a: E2eArgs) -> anyhow::Result<()> {
    if a.samples == 0 || a.rounds == 0 {
        bail!("--samples and --rounds must be at least 1");
    }
    let model = std::fs::canonicalize(&a.model).with_context(|| {
        format!(
            "model {}: not found (run from the workspace root, or pass --model PATH)",
            a.model.display()
        )
    })?;
    let model = serde_json::to_string(&model.display().to_string())?;
    let rt = tokio::runtime::Runtime::new()?;
    rt.block_on(async move {
        let port = free_port()?;
        let text = format!(
            "graph: bench-e2e
security: off
zenoh:
  listen: [tcp/127.0.0.1:{port}]
nodes:
  - id: preprocessor
    operator: preprocessor
    inputs: {{joints: external/joints}}
    outputs: [joint_state]
    params: {{median_window: 5}}
  - id: mrd-inferencer
    operator: mrd-inferencer
    inputs: {{joints: preprocessor/joint_state}}
    outputs: [prediction]
    params: {{model: {model}, method: paper}}
  - id: safety-gate
    operator: safety-gate
    inputs:
      joints: preprocessor/joint_state
      prediction: mrd-inferencer/prediction
      wheelchair_state: external/whill
    outputs: [wheelchair_command, status]
    params: {{require_trajectory: false}}
"
        );
        let g = LoadedGraph::from_text(Path::new("<bench e2e graph>"), text, CATALOG)?;
        let name = g.graph.graph.clone();
        let opts = LaunchOptions {
            echo_logs: false,
            ..Default::default()
        };
        let launched = Launched::start(g.clone(), &opts).await?;
        let session = launched.session.clone();
        let mut echoes = BARE_CHAIN
            .windows(2)
            .map(|hop| spawn_echo(port, hop[0], hop[1]))
            .collect::<anyhow::Result<Vec<_>>>()?;
        let chair = park_chair(&session, g.graph.key("external", "whill")).await?;
        let keys = (
            g.graph.key("external", "joints"),
            g.graph.key("safety-gate", "status"),
        );
        let ours = (keys.0.as_str(), keys.1.as_str());
        let bare = (BARE_CHAIN[0], BARE_CHAIN[3]);
        wait_flowing(&session, bare, &TRAJECTORY, "the bare zenoh chain").await?;
        wait_flowing(&session, ours, &TRAJECTORY, "the graph").await?;

        let period = Some(Duration::from_millis(10));
        let mut rounds = Vec::new();
        // Alternate the two so that load from elsewhere on the machine hits both alike.
        for _ in 0..a.rounds {
            let bare = every_one(round(&session, bare, a.samples, period, &TRAJECTORY).await?)?;
            let ours = round(&session, ours, a.samples, period, &TRAJECTORY).await?;
            let step_us = node_status(&session, &name, "mrd-inferencer")
                .await
                .map(|s| (s.step_us_p50, s.step_us_p99));
            rounds.push(E2eRound::new(bare, ours, step_us));
        }

        println!(
            "end-to-end latency at 100 Hz, {} joint-state samples ({} bytes) per round: sent on \
             external/joints to the gate status it causes, loopback (µs)",
            a.samples,
            trajectory_sample(0, wall_ns()).len()
        );
        println!(
            "ours: preprocessor -> mrd-inferencer (paper, warm start) -> safety-gate; bare: {} \
             zenoh echoes; infer: the inferencer's own step time",
            BARE_CHAIN.len() - 1
        );
        println!(
            "{:<6} {:>9} {:>9} {:>9} {:>9} {:>9} {:>7} {:>8} {:>6} {:>6} {:>10} {:>10}",
            "round",
            "bare p50",
            "bare p99",
            "ours p50",
            "ours p99",
            "ours max",
            "no cmd",
            "stopped",
            "p50 x",
            "p99 x",
            "infer p50",
            "infer p99"
        );
        let mut all = E2eRound::default();
        for (i, r) in rounds.iter_mut().enumerate() {
            r.print(&(i + 1).to_string());
            all.pool(r);
        }
        let p99 = all.print("all");
        println!(
            "goal p99 ≤ 2000 µs: {} (p99 {p99:.0} µs); no cmd: no status traced back to the \
             sample within 5 s; stopped: decisions that held the chair, for {:?}",
            if p99 <= 2000.0 { "met" } else { "not met" },
            all.reasons
        );

        for echo in &mut echoes {
            let _ = echo.kill().await;
        }
        chair.abort();
        launched.shutdown().await;
        anyhow::Ok(())
    })
}
