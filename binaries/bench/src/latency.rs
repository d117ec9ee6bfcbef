//! `dressflow-bench hop` and `e2e`: the runtime's overhead per hop and end to end against
//! bare zenoh, and QUIC with the access policy against plain TCP, each against a baseline
//! measured in the same run.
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
use runtime::net::{self, Role};
use runtime::secure::{self, Transport};
use runtime::status::NodeStatus;
use runtime::{lock, wall_ns};
use security::{Identity, Principal};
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
    /// Alternating rounds of bare zenoh, the graph over TCP and the graph over QUIC.
    #[arg(long, default_value_t = 3)]
    pub rounds: usize,
}

#[derive(Args)]
pub struct E2eArgs {
    /// Joint-state samples sent at 100 Hz per round.
    #[arg(long, default_value_t = 1000)]
    pub samples: usize,
    /// Alternating rounds of the bare zenoh chain, the graph over TCP and over QUIC.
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
    /// QUIC, presenting the certificate of node `--node` from this keys folder (without it:
    /// plain TCP).
    #[arg(long, requires = "node")]
    pub keys: Option<PathBuf>,
    #[arg(long, requires = "keys")]
    pub node: Option<String>,
    /// With `--keys`: the access policy to enforce (without it: none).
    #[arg(long, requires = "keys")]
    pub policy: Option<PathBuf>,
}

/// How a bare baseline session links: plain TCP, or QUIC presenting an identity of the graph,
/// enforcing the graph's access policy or none.
enum BareLink<'a> {
    Tcp,
    Quic {
        identity: &'a Identity,
        policy: Option<&'a serde_json::Value>,
    },
}

impl BareLink<'_> {
    fn protocol(&self) -> &'static str {
        match self {
            BareLink::Tcp => "tcp",
            BareLink::Quic { .. } => security::PROTOCOL,
        }
    }
}

/// A bare zenoh peer session listening on `port` of loopback (0: any), connected to `connect`.
fn bare_session(
    port: u16,
    connect: Option<&str>,
    link: &BareLink,
) -> anyhow::Result<zenoh::Session> {
    let mut config = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, k: &str, v: &str| {
        c.insert_json5(k, v)
            .map_err(|e| anyhow::anyhow!("{k}: {e}"))
    };
    set(&mut config, "mode", "\"peer\"")?;
    let connect: Vec<&str> = connect.into_iter().collect();
    set(
        &mut config,
        "connect/endpoints",
        &serde_json::to_string(&connect)?,
    )?;
    let listen = format!("{}/127.0.0.1:{port}", link.protocol());
    set(
        &mut config,
        "listen/endpoints",
        &serde_json::to_string(&[listen])?,
    )?;
    set(&mut config, "scouting/multicast/enabled", "false")?;
    if let BareLink::Quic { identity, policy } = link {
        let off = serde_json::json!({ "enabled": false });
        security::secure(&mut config, identity, policy.unwrap_or(&off))?;
    }
    zenoh::open(config)
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))
}

/// The baseline: a bare zenoh subscriber that republishes every payload from its callback.
pub fn bare_echo(a: EchoArgs) -> anyhow::Result<()> {
    let identity = match (&a.keys, &a.node) {
        (Some(dir), Some(node)) => Some(Identity::in_folder(dir, &Principal::Node(node.clone()))),
        _ => None,
    };
    let policy = match &a.policy {
        Some(file) => Some(serde_json::from_str(&std::fs::read_to_string(file)?)?),
        None => None,
    };
    let link = match &identity {
        Some(identity) => BareLink::Quic {
            identity,
            policy: policy.as_ref(),
        },
        None => BareLink::Tcp,
    };
    let session = bare_session(0, Some(&a.connect), &link)?;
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

/// Starts a bare zenoh echo from `input` to `out`, linked to `connect`, with `extra` arguments
/// (its identity and policy).
fn spawn_echo(
    connect: &str,
    input: &str,
    out: &str,
    extra: &[&std::ffi::OsStr],
) -> anyhow::Result<tokio::process::Child> {
    tokio::process::Command::new(std::env::current_exe()?)
        .args(["echo", "--connect", connect, "--in", input, "--out", out])
        .args(extra)
        .stdout(Stdio::null())
        .kill_on_drop(true)
        .spawn()
        .context("starting the bare zenoh echo")
}

/// A bare echo over TCP, linked to the graph's endpoint on `port`.
fn spawn_tcp_echo(port: u16, input: &str, out: &str) -> anyhow::Result<tokio::process::Child> {
    spawn_echo(&format!("tcp/127.0.0.1:{port}"), input, out, &[])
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
        // After its round has taken the replies (the subscriber lives on until the trial is
        // dropped), a late one finds no slot and is not counted: a panic here would kill
        // zenoh's receiving task, and with it the link.
        if let Some(slot) = lock(&self.first_reply).get_mut(i) {
            slot.get_or_insert((latency, reply));
        }
    }
}

/// What a round measures: the session sending into the chain on `keys.0`, and the one watching
/// its end on `keys.1` (under the policy, the principals allowed to put and to read them).
struct Chain<'a> {
    send: &'a zenoh::Session,
    watch: &'a zenoh::Session,
    keys: (&'a str, &'a str),
}

/// A publisher into a chain and a subscriber at its end, measuring up to `n` samples.
struct Trial {
    probe: Arc<Probe>,
    publisher: Publisher<'static>,
    _replies: Subscriber<()>,
}

impl Trial {
    async fn open(chain: &Chain<'_>, n: usize, load: &Load) -> anyhow::Result<Trial> {
        let (out_key, in_key) = chain.keys;
        let probe = Arc::new(Probe {
            sent: Mutex::new(Vec::with_capacity(n)),
            first_reply: Mutex::new(vec![None; n]),
            cause: load.cause,
        });
        let p = probe.clone();
        let replies = chain
            .watch
            .declare_subscriber(in_key.to_string())
            .callback(move |s| p.on_reply(&s.payload().to_bytes()))
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        let publisher = chain
            .send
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
async fn wait_flowing(chain: &Chain<'_>, load: &Load, what: &str) -> anyhow::Result<()> {
    const TRIES: usize = 400;
    let trial = Trial::open(chain, TRIES, load).await?;
    for _ in 0..TRIES {
        trial.send(load).await?;
        tokio::time::sleep(Duration::from_millis(50)).await;
        if trial.answered() > 0 {
            return Ok(());
        }
    }
    bail!("{what}: nothing came back on {} within 20 s", chain.keys.1)
}

/// Sends `n` samples (every `period`, or back to back) and returns, per sample, the latency
/// (µs) to the first reply it caused and that reply (None: none within 5 s of the last send).
async fn round(
    chain: &Chain<'_>,
    n: usize,
    period: Option<Duration>,
    load: &Load,
) -> anyhow::Result<Vec<Option<(f64, Sample)>>> {
    let trial = Trial::open(chain, n, load).await?;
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

/// The two networks a run compares, each its own launched graph on loopback: plain TCP
/// (`security: off`) and QUIC with the graph's access policy enforced by every session.
#[derive(Clone, Copy)]
pub(crate) enum Link {
    Tcp,
    Quic,
}

impl Link {
    const BOTH: [Link; 2] = [Link::Tcp, Link::Quic];

    pub(crate) fn name(self) -> &'static str {
        match self {
            Link::Tcp => "tcp",
            Link::Quic => graph::SECURE_LINK,
        }
    }

    /// A port nobody listens on, of the transport the link runs over (QUIC is UDP).
    pub(crate) fn free_port(self) -> std::io::Result<u16> {
        match self {
            Link::Tcp => free_port(),
            Link::Quic => Ok(std::net::UdpSocket::bind("127.0.0.1:0")?
                .local_addr()?
                .port()),
        }
    }
}

/// A folder for the secured graphs' keys and policies, removed when the bench ends, so that
/// a run leaves no `.dressflow/keys` behind.
struct TempKeys(PathBuf);

impl TempKeys {
    fn new() -> std::io::Result<TempKeys> {
        let dir = std::env::temp_dir().join(format!("dressflow-bench-keys-{}", std::process::id()));
        std::fs::create_dir_all(&dir)?;
        Ok(TempKeys(dir))
    }
}

impl Drop for TempKeys {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A launched graph, and what the bench's own sessions need to join it.
struct Network {
    link: Link,
    loaded: LoadedGraph,
    launched: Launched,
    port: u16,
    /// With security on: the keys folder the launcher hands its nodes, and the policy file,
    /// for sessions standing in for a node.
    node_keys: Option<(PathBuf, PathBuf)>,
}

impl Network {
    /// Launches graph `name` of `nodes` (YAML list items) over `link`, but for the
    /// `stand_ins`, which the bench plays itself.
    async fn launch(
        link: Link,
        name: &str,
        nodes: &str,
        stand_ins: &[&str],
        keys: &TempKeys,
    ) -> anyhow::Result<Network> {
        let port = link.free_port()?;
        let head = match link {
            Link::Tcp => format!("graph: {name}\nsecurity: off\n"),
            Link::Quic => format!(
                "graph: {name}-quic\nkeys_dir: {}\n",
                serde_json::to_string(&keys.0.join(name).display().to_string())?
            ),
        };
        let text = format!(
            "{head}zenoh:\n  listen: [{}/127.0.0.1:{port}]\nnodes:\n{nodes}",
            link.name()
        );
        let loaded = LoadedGraph::from_text(Path::new("<bench graph>"), text, CATALOG)?;
        let skip: Vec<String> = stand_ins.iter().map(|s| s.to_string()).collect();
        let opts = LaunchOptions {
            echo_logs: false,
            skip: skip.clone(),
            ..Default::default()
        };
        let launched = Launched::start(loaded.clone(), &opts).await?;
        // The launch created the keys; the same policy as the launcher's.
        let node_keys = match secure::prepare(&loaded, None, false, &skip)? {
            Some(s) => {
                let policy = keys.0.join(format!("{name}-policy.json"));
                std::fs::write(&policy, s.policy().to_string())?;
                Some((s.machine_dir(graph::LOCAL_MACHINE), policy))
            }
            None => None,
        };
        Ok(Network {
            link,
            loaded,
            launched,
            port,
            node_keys,
        })
    }

    /// A peer session of the bench, presenting node `node`'s certificate (`None`: the
    /// operator's) where security is on. With security off it is plain TCP either way, so
    /// both networks link the bench to their nodes alike.
    fn session(&self, node: Option<&str>) -> anyhow::Result<zenoh::Session> {
        let g = &self.loaded.graph;
        let transport = match (node, &self.node_keys) {
            (Some(node), Some((dir, policy))) => {
                secure::node_transport(g, node, Some(dir), Some(policy))?
            }
            _ => secure::console_transport(&self.loaded)?,
        };
        Ok(net::open(g, Role::Peer, &[], &transport)?)
    }

    fn key(&self, node: &str, output: &str) -> String {
        self.loaded.graph.key(node, output)
    }
}

/// Launches `nodes` as graph `name` over each link, with `stand_ins` left to the bench.
async fn both_networks(
    name: &str,
    nodes: &str,
    stand_ins: &[&str],
    keys: &TempKeys,
) -> anyhow::Result<Vec<Network>> {
    let mut networks = Vec::new();
    for link in Link::BOTH {
        networks.push(Network::launch(link, name, nodes, stand_ins, keys).await?);
    }
    Ok(networks)
}

/// `(p50, p99)` of `v`.
fn p50_p99(v: &mut [f64]) -> (f64, f64) {
    (percentile(v, 0.5), percentile(v, 0.99))
}

/// The bare QUIC baselines of `hop`: a session of the bench presenting the `operator`'s
/// certificate, and an echo linked to it alone presenting `relay`'s, both with the QUIC graph's
/// policy or both without (so that QUIC's cost and the policy's are told apart).
struct BareQuic {
    session: zenoh::Session,
    _echo: tokio::process::Child,
}

impl BareQuic {
    fn start(quic: &Network, with_policy: bool, keys: (&str, &str)) -> anyhow::Result<BareQuic> {
        let (Some((dir, policy_file)), Transport::Authenticated { identity, policy }) =
            (&quic.node_keys, secure::console_transport(&quic.loaded)?)
        else {
            bail!("the quic network is not secured");
        };
        let port = Link::Quic.free_port()?;
        let link = BareLink::Quic {
            identity: &identity,
            policy: with_policy.then_some(&*policy),
        };
        let session = bare_session(port, None, &link)?;
        let mut extra: Vec<&std::ffi::OsStr> = vec![
            "--keys".as_ref(),
            dir.as_os_str(),
            "--node".as_ref(),
            "relay".as_ref(),
        ];
        if with_policy {
            extra.extend(["--policy".as_ref(), policy_file.as_os_str()]);
        }
        let connect = format!("{}/127.0.0.1:{port}", security::PROTOCOL);
        let echo = spawn_echo(&connect, keys.0, keys.1, &extra)?;
        Ok(BareQuic {
            session,
            _echo: echo,
        })
    }
}

pub fn hop(a: HopArgs) -> anyhow::Result<()> {
    let keys = TempKeys::new()?;
    let rt = tokio::runtime::Runtime::new()?;
    rt.block_on(async move {
        let relay = "  - id: relay\n    operator: preprocessor\n    inputs: {joints: external/joints}\n    outputs: [joint_state]\n    params: {median_window: 1}\n";
        let networks = both_networks("bench", relay, &[], &keys).await?;
        // The operator may put on `external/*` and read every node's data.
        let sessions = networks
            .iter()
            .map(|n| n.session(None))
            .collect::<anyhow::Result<Vec<_>>>()?;
        let _echo = spawn_tcp_echo(networks[0].port, "bench/bare/in", "bench/bare/out")?;
        let ours: Vec<(String, String)> = networks
            .iter()
            .map(|n| (n.key("external", "joints"), n.key("relay", "joint_state")))
            .collect();
        let quic_keys = (ours[1].0.as_str(), ours[1].1.as_str());
        let bare_quic = [
            BareQuic::start(&networks[1], false, quic_keys)?,
            BareQuic::start(&networks[1], true, quic_keys)?,
        ];
        // The bare baselines, then each network's relay.
        let mut chains = vec![
            Chain { send: &sessions[0], watch: &sessions[0], keys: ("bench/bare/in", "bench/bare/out") },
            Chain { send: &bare_quic[0].session, watch: &bare_quic[0].session, keys: quic_keys },
            Chain { send: &bare_quic[1].session, watch: &bare_quic[1].session, keys: quic_keys },
        ];
        for (s, k) in sessions.iter().zip(&ours) {
            chains.push(Chain { send: s, watch: s, keys: (k.0.as_str(), k.1.as_str()) });
        }
        let names = ["bare tcp", "bare quic", "bare quic+policy", "graph tcp", "graph quic+policy"];
        for (chain, what) in chains.iter().zip(names) {
            wait_flowing(chain, &TAGGED, what).await?;
        }
        println!(
            "per-hop latency of a {}-byte joint-state sample, loopback (µs, p50/p99); bare: a zenoh echo; \
             graph: the runtime's relay node; tcp: security off; quic: TLS 1.3 with certificates; +policy: the access policy on",
            tagged_sample(0, 0).len()
        );
        print!("{:<9}", "load");
        for name in names {
            print!(" {name:>19}");
        }
        println!(" {:>13} {:>13} {:>13}", "quic/tcp bare", "policy/none", "quic/tcp graph");
        for (label, n, period) in [
            ("100 Hz", a.paced, Some(Duration::from_millis(10))),
            ("max rate", a.burst, None),
        ] {
            // Alternate the chains so that load from elsewhere on the machine hits all alike.
            let mut rtt = vec![Vec::new(); chains.len()];
            for _ in 0..a.rounds {
                for (chain, v) in chains.iter().zip(&mut rtt) {
                    v.extend(every_one(round(chain, n, period, &TAGGED).await?)?);
                }
            }
            // A hop is half the round trip.
            let f: Vec<(f64, f64)> = rtt
                .into_iter()
                .map(|v| p50_p99(&mut v.into_iter().map(|r| r / 2.0).collect::<Vec<_>>()))
                .collect();
            print!("{label:<9}");
            for (p50, p99) in &f {
                print!(" {:>19}", format!("{p50:.1}/{p99:.1}"));
            }
            let ratio = |x: (f64, f64), y: (f64, f64)| format!("{:.2}/{:.2}", x.0 / y.0, x.1 / y.1);
            println!(
                " {:>13} {:>13} {:>13}",
                ratio(f[1], f[0]),
                ratio(f[2], f[1]),
                ratio(f[4], f[3])
            );
        }
        drop(chains);
        for s in sessions.into_iter().chain(bare_quic.into_iter().map(|b| b.session)) {
            s.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
        }
        for n in networks {
            n.launched.shutdown().await;
        }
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
                    distance_uncertainty_m: None,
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

/// One round's figures on one network: bare and graph latencies (µs), samples without a command, the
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

    /// Prints a table row; returns the graph's p50 and p99.
    fn print(&mut self, label: &str) -> (f64, f64) {
        let (b50, b99) = (
            percentile(&mut self.bare, 0.5),
            percentile(&mut self.bare, 0.99),
        );
        let [o50, o99, omax] = [0.5, 0.99, 1.0].map(|p| percentile(&mut self.ours, p));
        let (s50, s99) = self.step_us.map_or(("-".into(), "-".into()), |(a, b)| {
            (format!("{a:.0}"), format!("{b:.0}"))
        });
        println!(
            "{label:<10} {b50:>9.0} {b99:>9.0} {o50:>9.0} {o99:>9.0} {omax:>9.0} {:>7} {:>8} {:>6.2} {:>6.2} {s50:>10} {s99:>10}",
            self.missing,
            self.stopped,
            o50 / b50,
            o99 / b99
        );
        (o50, o99)
    }
}

/// The bridges `bench e2e` stands in for: under the policy only they may put the joint
/// states and the chair state the chain reads.
const BRIDGES: [&str; 2] = ["baxter-bridge", "whill-bridge"];

/// The bench's sessions on one network: as Baxter's bridge (joint states), as the WHILL's
/// (chair state), and as the operator (the gate's status and the inferencer's).
struct E2eSessions {
    joints: zenoh::Session,
    chair: zenoh::Session,
    watch: zenoh::Session,
}

impl E2eSessions {
    async fn close(self) -> anyhow::Result<()> {
        for s in [self.joints, self.chair, self.watch] {
            s.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
        }
        Ok(())
    }

    fn open(n: &Network) -> anyhow::Result<E2eSessions> {
        Ok(E2eSessions {
            joints: n.session(Some(BRIDGES[0]))?,
            chair: n.session(Some(BRIDGES[1]))?,
            watch: n.session(None)?,
        })
    }

    /// Joint states sent on `keys.0`, the end watched on `keys.1`.
    fn chain<'a>(&'a self, keys: (&'a str, &'a str)) -> Chain<'a> {
        Chain {
            send: &self.joints,
            watch: &self.watch,
            keys,
        }
    }
}

/// Latency from a joint-state sample to the gate decision it causes, through the real
/// preprocessor, inferencer and gate processes at 100 Hz, over plain TCP and over QUIC with
/// the policy, against a bare zenoh chain of as many hops, in alternating rounds.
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
    let keys = TempKeys::new()?;
    let rt = tokio::runtime::Runtime::new()?;
    rt.block_on(async move {
        let nodes = format!(
            "  - id: baxter-bridge
    operator: baxter-bridge
    outputs: [joint_state]
    params: {{backend: sim}}
  - id: whill-bridge
    operator: whill-bridge
    inputs: {{command: safety-gate/wheelchair_command}}
    outputs: [state]
    params: {{backend: sim}}
  - id: preprocessor
    operator: preprocessor
    inputs: {{joints: baxter-bridge/joint_state}}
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
      wheelchair_state: whill-bridge/state
    outputs: [wheelchair_command, status]
    params: {{require_trajectory: false}}
"
        );
        let networks = both_networks("bench-e2e", &nodes, &BRIDGES, &keys).await?;
        let sessions = networks
            .iter()
            .map(E2eSessions::open)
            .collect::<anyhow::Result<Vec<_>>>()?;
        let mut echoes = BARE_CHAIN
            .windows(2)
            .map(|hop| spawn_tcp_echo(networks[0].port, hop[0], hop[1]))
            .collect::<anyhow::Result<Vec<_>>>()?;
        let mut chairs = Vec::new();
        for (n, s) in networks.iter().zip(&sessions) {
            chairs.push(park_chair(&s.chair, n.key(BRIDGES[1], "state")).await?);
        }
        let ours: Vec<(String, String)> = networks
            .iter()
            .map(|n| {
                (
                    n.key(BRIDGES[0], "joint_state"),
                    n.key("safety-gate", "status"),
                )
            })
            .collect();
        let bare = sessions[0].chain((BARE_CHAIN[0], BARE_CHAIN[3]));
        let graphs: Vec<Chain> = sessions
            .iter()
            .zip(&ours)
            .map(|(s, k)| s.chain((k.0.as_str(), k.1.as_str())))
            .collect();
        wait_flowing(&bare, &TRAJECTORY, "the bare zenoh chain").await?;
        for (n, c) in networks.iter().zip(&graphs) {
            wait_flowing(c, &TRAJECTORY, &format!("the {} graph", n.link.name())).await?;
        }

        let period = Some(Duration::from_millis(10));
        let mut rounds: Vec<Vec<E2eRound>> = networks.iter().map(|_| Vec::new()).collect();
        // Alternate the three so that load from elsewhere on the machine hits all alike.
        for _ in 0..a.rounds {
            let bare = every_one(round(&bare, a.samples, period, &TRAJECTORY).await?)?;
            for ((n, (c, s)), r) in networks
                .iter()
                .zip(graphs.iter().zip(&sessions))
                .zip(&mut rounds)
            {
                let ours = round(c, a.samples, period, &TRAJECTORY).await?;
                let step_us = node_status(&s.watch, &n.loaded.graph.graph, "mrd-inferencer")
                    .await
                    .map(|s| (s.step_us_p50, s.step_us_p99));
                r.push(E2eRound::new(bare.clone(), ours, step_us));
            }
        }

        println!(
            "end-to-end latency at 100 Hz, {} joint-state samples ({} bytes) per round: sent on \
             baxter-bridge/joint_state to the gate status it causes, loopback (µs)",
            a.samples,
            trajectory_sample(0, wall_ns()).len()
        );
        println!(
            "ours: preprocessor -> mrd-inferencer (paper, warm start) -> safety-gate, over tcp \
             (security off) and quic (TLS 1.3, access policy on); bare: {} zenoh echoes over \
             tcp; infer: the inferencer's own step time",
            BARE_CHAIN.len() - 1
        );
        println!(
            "{:<10} {:>9} {:>9} {:>9} {:>9} {:>9} {:>7} {:>8} {:>6} {:>6} {:>10} {:>10}",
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
        let mut all: Vec<E2eRound> = Vec::new();
        for (n, rs) in networks.iter().zip(&mut rounds) {
            let mut pooled = E2eRound::default();
            for (i, r) in rs.iter_mut().enumerate() {
                r.print(&format!("{} {}", i + 1, n.link.name()));
                pooled.pool(r);
            }
            all.push(pooled);
        }
        let mut p = Vec::new();
        for (n, pooled) in networks.iter().zip(&mut all) {
            p.push(pooled.print(&format!("all {}", n.link.name())));
        }
        let ((t50, t99), (q50, q99)) = (p[0], p[1]);
        println!("quic/tcp: p50 {:.2}x, p99 {:.2}x", q50 / t50, q99 / t99);
        for (n, (pooled, (_, p99))) in networks.iter().zip(all.iter().zip(&p)) {
            println!(
                "{}: goal p99 ≤ 2000 µs: {} (p99 {p99:.0} µs); stopped for {:?}",
                n.link.name(),
                if *p99 <= 2000.0 { "met" } else { "not met" },
                pooled.reasons
            );
        }
        println!(
            "no cmd: no status traced back to the sample within 5 s; stopped: decisions that held \
             the chair"
        );

        for echo in &mut echoes {
            let _ = echo.kill().await;
        }
        for chair in chairs {
            chair.abort();
        }
        for s in sessions {
            s.close().await?;
        }
        for n in networks {
            n.launched.shutdown().await;
        }
        anyhow::Ok(())
    })
}
