//! One node process's wiring: its command line, the operator's construction, and the zenoh
//! publishers, subscribers, liveliness and status queryable that connect it to the graph.
use crate::clocks;
use crate::core::{Core, InputPort, Msg};
use crate::generations::Generations;
use crate::net::{self, Role};
use crate::secure;
use crate::status::{NodeStatus, StepTimes};
use crate::wall_ns;
use graph::{keys, Catalog, ClockSource, Graph, LoadedGraph, NodeSpec, EXTERNAL};
use msg::{first_seq, Header};
use operator::{lock, Context, Operator, OperatorKind, ParamError, Params, Port, StepError};
use std::collections::{BTreeMap, HashSet, VecDeque};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::mpsc::{self, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tracing::{info, info_span};
use zenoh::qos::CongestionControl;
use zenoh::Wait;

/// How often the status's peer count is refreshed.
const PEER_COUNT_PERIOD: Duration = Duration::from_millis(500);
/// How often it is refreshed while the node's links come up: the launcher waits for every
/// node to count all its peers before it plays anything (a replay's start-up), so a count
/// refreshed only every `PEER_COUNT_PERIOD` kept it waiting up to half a second.
const LINKING_PEER_COUNT_PERIOD: Duration = Duration::from_millis(10);
/// How long after start the faster refresh lasts.
const LINKING: Duration = Duration::from_secs(2);

/// Command line of every operator binary (the launcher fills it in).
#[derive(clap::Parser, Debug, Clone)]
#[command(about = "A dressflow operator node (normally started by `dressflow launch`)")]
pub struct NodeArgs {
    /// Graph file; default ./dataflow.yaml, else the embedded default graph.
    #[arg(long)]
    pub graph: Option<PathBuf>,
    /// This node's id in the graph.
    #[arg(long)]
    pub node: String,
    /// Hot-swap generation of this instance.
    #[arg(long, default_value_t = 0)]
    pub generation: u32,
    /// Directory that relative paths in params are resolved against (default: the graph's).
    #[arg(long)]
    pub base_dir: Option<PathBuf>,
    /// Follow the graph clock key even when the graph says `clock: wall` (replay).
    #[arg(long)]
    pub follow_clock: bool,
    /// Lockstep replay: process inputs epoch by epoch, in stamp order, and acknowledge.
    #[arg(long)]
    pub lockstep: bool,
    /// Extra zenoh endpoints to connect to.
    #[arg(long)]
    pub connect: Vec<String>,
    /// Machine name reported in status.
    #[arg(long)]
    pub machine: Option<String>,
    /// Folder holding this node's certificate and key (`<id>.crt`, `<id>.key`) and the
    /// graph's CA (`ca.crt`): the machine's folder of `dressflow keys init`.
    #[arg(long)]
    pub keys: Option<PathBuf>,
    /// The access policy (zenoh `access_control` JSON) this node's session enforces.
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// Id of the launch this instance belongs to, the same for every generation of a node
    /// (a recorder names it in each file of a session it records across swaps).
    #[arg(long)]
    pub session: Option<String>,
}

/// What an operator constructor gets.
pub struct NodeInit<'a> {
    pub graph: &'a Graph,
    pub node: &'a NodeSpec,
    pub base_dir: PathBuf,
    /// Hot-swap generation of this instance (0 unless it replaced another).
    pub generation: u32,
    /// The launch's id (`--session`), if the launcher gave one.
    pub session: Option<String>,
}

impl NodeInit<'_> {
    /// This node's typed params.
    pub fn params<P: Params>(&self) -> Result<P, StepError> {
        self.node
            .params::<P>()
            .map_err(|ParamError { path, message }| {
                format!("bad param `{path}` of node `{}`: {message}", self.node.id).into()
            })
    }
    /// A param path made absolute against the graph file's directory.
    pub fn resolve(&self, p: &Path) -> PathBuf {
        if p.is_absolute() {
            p.to_path_buf()
        } else {
            self.base_dir.join(p)
        }
    }
}

/// Runs an operator binary's whole life: `kind` declares what it implements (its ports and
/// params), `make` builds the operator from its params.
pub fn run_node<O, F>(kind: &'static OperatorKind, make: F) -> ExitCode
where
    O: Operator,
    F: FnOnce(&NodeInit) -> Result<O, StepError>,
{
    use clap::Parser;
    let args = NodeArgs::parse();
    crate::init_tracing();
    match run(args, kind, make) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}

fn run<O, F>(args: NodeArgs, kind: &'static OperatorKind, make: F) -> Result<(), StepError>
where
    O: Operator,
    F: FnOnce(&NodeInit) -> Result<O, StepError>,
{
    // The rest of the graph is checked for structure; this node against its own kind.
    let loaded = LoadedGraph::load_default(args.graph.as_deref(), Catalog::default())?;
    let graph = &loaded.graph;
    let spec = graph.node(&args.node).ok_or_else(|| {
        format!(
            "node `{}` is not in {}; nodes: {}",
            args.node,
            loaded.path.display(),
            graph
                .nodes
                .iter()
                .map(|n| n.id.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        )
    })?;
    graph
        .check_node(&spec.id, kind)
        .map_err(|e| format!("{}: {e}", loaded.path.display()))?;
    let span = info_span!("node", id = %spec.id);
    let _enter = span.enter();
    let base_dir = args.base_dir.clone().unwrap_or_else(|| {
        loaded
            .path
            .parent()
            .filter(|p| !p.as_os_str().is_empty() && loaded.path.exists())
            .map(Path::to_path_buf)
            .unwrap_or_else(|| PathBuf::from("."))
    });
    let init = NodeInit {
        graph,
        node: spec,
        base_dir,
        generation: args.generation,
        session: args.session.clone(),
    };
    let transport = secure::node_transport(
        graph,
        &spec.id,
        args.keys.as_deref(),
        args.policy.as_deref(),
    )?;
    // The session's links (QUIC handshakes with the launcher and every peer) come up while
    // the operator is built (a model loaded): a launch waits for both in every node.
    let (op, session) = std::thread::scope(|s| {
        let opening = s.spawn(|| net::open(graph, Role::Peer, &args.connect, &transport));
        let op = make(&init);
        let session = opening
            .join()
            .unwrap_or_else(|panic| std::panic::resume_unwind(panic));
        (op, session)
    });
    let op = op.map_err(|e| format!("node `{}` failed to start: {e}", spec.id))?;
    let session = session?;
    // Lockstep replays must produce identical bytes run after run, headers included.
    let instance: u64 = if args.lockstep {
        fnv1a(spec.id.as_bytes()) ^ u64::from(args.generation)
    } else {
        rand_instance()
    };

    // Outputs.
    let outputs: Vec<Port> = kind.outputs.to_vec();
    let mut publishers = Vec::new();
    for port in &outputs {
        publishers.push(
            session
                .declare_publisher(graph.key(&spec.id, port.name))
                .congestion_control(net::congestion(args.lockstep))
                .express(net::express(args.lockstep))
                .wait()?,
        );
    }
    let ack_pub = if args.lockstep {
        Some(
            session
                .declare_publisher(keys::ack(graph, &spec.id))
                .congestion_control(CongestionControl::Block)
                .express(net::express(true))
                .wait()?,
        )
    } else {
        None
    };

    // Status.
    let started = Instant::now();
    let status = Arc::new(Mutex::new(NodeStatus {
        graph: graph.graph.clone(),
        node: spec.id.clone(),
        operator: spec.operator.clone(),
        instance,
        generation: args.generation,
        machine: args.machine.clone().or_else(|| spec.machine.clone()),
        pid: std::process::id(),
        inputs: spec
            .inputs
            .keys()
            .map(|p| (p.clone(), Default::default()))
            .collect(),
        outputs: outputs
            .iter()
            .map(|p| (p.name.to_string(), Default::default()))
            .collect(),
        ..Default::default()
    }));
    let follows_clock = args.lockstep || args.follow_clock || graph.clock == ClockSource::Sim;
    let ports: Vec<InputPort> = spec
        .inputs
        .iter()
        .filter_map(|(name, source)| {
            // check_node made sure the kind declares every input the spec wires.
            let port = *kind.inputs.iter().find(|p| p.name == *name)?;
            Some((port, source))
        })
        .map(|(port, source)| InputPort {
            port,
            reached: None,
            external: graph::source_node(source) == EXTERNAL,
            upstream: graph::source_node(source).to_string(),
        })
        .collect();
    let mut core = Core {
        op,
        ctx: Context::new(&outputs),
        header: Header {
            seq: 0,
            stamp_ns: 0,
            source: spec.id.clone(),
            instance,
            generation: args.generation,
        },
        seqs: vec![first_seq(args.generation); outputs.len()],
        publishers,
        ack: ack_pub,
        ack_heard: false,
        status: status.clone(),
        output_names: outputs.iter().map(|p| p.name.to_string()).collect(),
        ports,
        node: spec.id.clone(),
        lockstep: args.lockstep,
        generations: Generations::default(),
        live: BTreeMap::new(),
        follows_clock,
        clock_ns: 0,
        next_tick: None,
        last_snapshot: Instant::now(),
        clock_barriers: VecDeque::new(),
        clocks: None,
        rejects: Default::default(),
        pending: Vec::new(),
        stopped: false,
        step_times: StepTimes::default(),
    };
    if !follows_clock {
        core.next_tick = core.op.tick_period_ns().map(|p| wall_ns() + p);
    }
    let core = Arc::new(Mutex::new(core));
    if args.lockstep {
        crate::lockstep::release_once_heard(&core)?;
    }
    let deliver = {
        let core = core.clone();
        move |msg: Msg| lock(&core).handle(msg)
    };

    // Inputs.
    let mut subscribers = Vec::new();
    for (index, source) in spec.inputs.values().enumerate() {
        let deliver = deliver.clone();
        subscribers.push(
            session
                .declare_subscriber(keys::absolute(graph, source))
                .callback(move |s| {
                    deliver(Msg::Data {
                        port: index,
                        bytes: &s.payload().to_bytes(),
                    })
                })
                .wait()?,
        );
    }
    if kind.traits.records_all {
        let deliver = deliver.clone();
        subscribers.push(
            session
                .declare_subscriber(keys::all(graph))
                .callback(move |s| {
                    let key = s.key_expr().as_str();
                    if keys::is_data_key(key) {
                        deliver(Msg::Observed {
                            key,
                            bytes: &s.payload().to_bytes(),
                        });
                    }
                })
                .wait()?,
        );
    }
    // Stamps from other machines' clocks are read in this one's (live graphs only: replays
    // and simulated time have one clock).
    let machine = args
        .machine
        .clone()
        .or_else(|| spec.machine.clone())
        .unwrap_or_else(|| graph::LOCAL_MACHINE.to_string());
    if !follows_clock && clocks::spans_clocks(graph) {
        if let Some(remote) = clocks::RemoteClocks::new(graph, &spec.id, &machine) {
            lock(&core).clocks = Some(remote);
            let deliver = deliver.clone();
            subscribers.push(
                session
                    .declare_subscriber(keys::launcher_clock(graph, &machine))
                    .callback(move |s| deliver(Msg::ClockReport(&s.payload().to_bytes())))
                    .wait()?,
            );
        }
    }
    if follows_clock {
        let deliver = deliver.clone();
        subscribers.push(
            session
                .declare_subscriber(keys::clock(graph))
                .callback(move |s| deliver(Msg::Clock(&s.payload().to_bytes())))
                .wait()?,
        );
    }
    // Upstream liveliness, so operators (the safety gate) can react to a node vanishing.
    let upstream: HashSet<String> = spec
        .inputs
        .values()
        .map(|s| graph::source_node(s))
        .filter(|n| *n != EXTERNAL)
        .map(str::to_string)
        .collect();
    let mut live_subs = Vec::new();
    if !args.lockstep {
        for up in &upstream {
            let deliver = deliver.clone();
            live_subs.push(
                session
                    .liveliness()
                    .declare_subscriber(keys::live_of(graph, up))
                    .history(true)
                    .callback(move |s| {
                        if let Some((node, instance)) = keys::parse_live(s.key_expr().as_str()) {
                            let alive = s.kind() == zenoh::sample::SampleKind::Put;
                            deliver(Msg::Live {
                                node: &node,
                                instance,
                                alive,
                            });
                        }
                    })
                    .wait()?,
            );
        }
    }

    let status_q = {
        let status = status.clone();
        let status_key = keys::status(graph, &spec.id, instance);
        session
            .declare_queryable(status_key.clone())
            .callback(move |q| {
                let doc = {
                    let mut s = lock(&status);
                    s.uptime_s = started.elapsed().as_secs_f64();
                    let up = s.uptime_s.max(1e-9);
                    for c in s.inputs.values_mut() {
                        c.rate_hz = c.received as f64 / up;
                    }
                    for c in s.outputs.values_mut() {
                        c.rate_hz = c.sent as f64 / up;
                    }
                    serde_json::to_vec(&*s).unwrap_or_default()
                };
                // Reply on our own key: replies on the query's wildcard would be consolidated into one.
                let _ = q.reply(status_key.clone(), doc).wait();
            })
            .wait()?
    };

    // Signals: SIGTERM/SIGINT end the run after the operator's stop().
    let (stop_tx, stop_rx) = mpsc::sync_channel::<()>(1);
    {
        let mut signals = signal_hook::iterator::Signals::new([
            signal_hook::consts::SIGTERM,
            signal_hook::consts::SIGINT,
        ])?;
        std::thread::spawn(move || {
            if signals.forever().next().is_some() {
                let _ = stop_tx.try_send(());
            }
        });
    }

    let token = session
        .liveliness()
        .declare_token(keys::live(graph, &spec.id, instance))
        .wait()?;
    info!(
        instance = format!("{instance:016x}"),
        generation = args.generation,
        "live"
    );

    // This thread only keeps wall-clock ticks and waits for the stop signal; events are
    // handled in the callbacks.
    // The peer count of the status, refreshed here rather than in the status callback: asking
    // zenoh for its peers from inside one of its callbacks left the gate's status unanswered
    // for seconds while intruders' handshakes failed (the attack tests, now and then).
    let mut peers_counted: Option<Instant> = None;
    loop {
        let period = if started.elapsed() < LINKING {
            LINKING_PEER_COUNT_PERIOD
        } else {
            PEER_COUNT_PERIOD
        };
        if peers_counted.is_none_or(|t| t.elapsed() >= period) {
            let peers = session.info().peers_zid().wait().count();
            lock(&status).peers = peers;
            peers_counted = Some(Instant::now());
        }
        let wait = lock(&core)
            .next_tick
            .filter(|_| !follows_clock)
            .map_or(period, |t| {
                Duration::from_nanos(t.saturating_sub(wall_ns())).min(period)
            });
        match stop_rx.recv_timeout(wait) {
            Ok(()) | Err(RecvTimeoutError::Disconnected) => break,
            Err(RecvTimeoutError::Timeout) if !follows_clock => {
                lock(&core).fire_ticks_until(wall_ns())
            }
            Err(RecvTimeoutError::Timeout) => {}
        }
    }

    info!("stopping");
    {
        let mut guard = lock(&core);
        let c = &mut *guard;
        c.stopped = true;
        if !follows_clock {
            c.ctx.set_now_ns(wall_ns());
        }
        c.op.stop(&mut c.ctx);
        c.publish_emitted();
    }
    drop(token);
    drop(status_q);
    drop(subscribers);
    drop(live_subs);
    session.close().wait()?;
    Ok(())
}

/// A stable 64-bit hash (FNV-1a), for ids that must not change between runs.
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf29ce484222325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x100000001b3)
    })
}

/// Instance ids only need to differ between processes: time and pid mixed.
fn rand_instance() -> u64 {
    let mut x = wall_ns() ^ ((std::process::id() as u64) << 32);
    // splitmix64 finaliser
    x = (x ^ (x >> 30)).wrapping_mul(0xbf58476d1ce4e5b9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94d049bb133111eb);
    x ^ (x >> 31)
}
