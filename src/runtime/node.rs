//! One node process: zenoh in, operator steps, zenoh out.
//!
//! Events are handled right in the zenoh callback that delivers them, under one mutex, so an
//! operator sees a single ordered stream, never needs locks of its own, and a sample costs no
//! thread hand-off on its way through. A slow operator holds the callback, which with
//! `CongestionControl::Block` publishers pushes back to the producer instead of dropping.
use super::generations::{first_seq, Generations};
use super::session::{self, keys, Role};
use super::status::NodeStatus;
use super::wall_ns;
use super::{lock, Context, Event, Operator, StepError};
use crate::catalog::{ParamError, Params};
use crate::graph::{ClockSource, Graph, LoadedGraph, NodeSpec, EXTERNAL};
use crate::msg::{Barrier, Body, DecodeError, Header, MsgType, Sample};
use std::collections::{BTreeMap, HashSet, VecDeque};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::mpsc::{self, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tracing::{error, info, info_span, warn};
use zenoh::qos::CongestionControl;
use zenoh::Wait;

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

/// Runs an operator binary's whole life. `make` builds the operator from its params.
pub fn run_node<O, F>(make: F) -> ExitCode
where
    O: Operator,
    F: FnOnce(&NodeInit) -> Result<O, StepError>,
{
    use clap::Parser;
    let args = NodeArgs::parse();
    crate::cli::init_tracing();
    match run(args, make) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}

/// What a zenoh callback hands to the node.
enum Msg<'a> {
    Data {
        port: usize,
        bytes: &'a [u8],
    },
    Observed {
        key: &'a str,
        bytes: &'a [u8],
    },
    Clock(&'a [u8]),
    Live {
        node: &'a str,
        instance: u64,
        alive: bool,
    },
}

struct InputPort {
    name: String,
    want: MsgType,
    /// Lockstep: the last barrier epoch seen on this port.
    reached: Option<u64>,
    /// External keys carry no barriers, so lockstep does not wait for them.
    external: bool,
}

fn run<O, F>(args: NodeArgs, make: F) -> Result<(), StepError>
where
    O: Operator,
    F: FnOnce(&NodeInit) -> Result<O, StepError>,
{
    let loaded = LoadedGraph::load_default(args.graph.as_deref())?;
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
    let op = make(&init).map_err(|e| format!("node `{}` failed to start: {e}", spec.id))?;
    // Lockstep replays must produce identical bytes run after run, headers included.
    let instance: u64 = if args.lockstep {
        fnv1a(spec.id.as_bytes()) ^ u64::from(args.generation)
    } else {
        rand_instance()
    };
    let kind = spec.kind();

    let session = session::open(graph, Role::Peer, &args.connect)?;

    // Outputs.
    let outputs: Vec<(&str, MsgType)> = kind.outputs.to_vec();
    let mut publishers = Vec::new();
    for (name, _) in &outputs {
        publishers.push(
            session
                .declare_publisher(graph.key(&spec.id, name))
                .congestion_control(CongestionControl::Block)
                .express(true)
                .wait()?,
        );
    }
    let ack_pub = if args.lockstep {
        Some(
            session
                .declare_publisher(keys::ack(graph, &spec.id))
                .congestion_control(CongestionControl::Block)
                .express(true)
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
            .map(|(n, _)| (n.to_string(), Default::default()))
            .collect(),
        ..Default::default()
    }));
    let follows_clock = args.lockstep || args.follow_clock || graph.clock == ClockSource::Sim;
    let ports: Vec<InputPort> = spec
        .inputs
        .iter()
        .map(|(port, source)| InputPort {
            name: port.clone(),
            want: kind.input(port).unwrap_or(MsgType::Control),
            reached: None,
            external: source.split_once('/').is_some_and(|(up, _)| up == EXTERNAL),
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
        status: status.clone(),
        output_names: outputs.iter().map(|(n, _)| n.to_string()).collect(),
        input_names: ports.iter().map(|p| p.name.clone()).collect(),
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
        pending: Vec::new(),
        stopped: false,
        step_times: StepTimes::default(),
    };
    if !follows_clock {
        core.next_tick = core.op.tick_period_ns().map(|p| wall_ns() + p);
    }
    let core = Arc::new(Mutex::new(core));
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
                .declare_subscriber(format!("{}/{source}", graph.prefix()))
                .callback(move |s| {
                    deliver(Msg::Data {
                        port: index,
                        bytes: &s.payload().to_bytes(),
                    })
                })
                .wait()?,
        );
    }
    if kind.records_all {
        let deliver = deliver.clone();
        subscribers.push(
            session
                .declare_subscriber(format!("{}/**", graph.prefix()))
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
        .filter_map(|s| s.split_once('/').map(|(n, _)| n.to_string()))
        .filter(|n| n != EXTERNAL)
        .collect();
    let mut live_subs = Vec::new();
    if !args.lockstep {
        for up in &upstream {
            let deliver = deliver.clone();
            live_subs.push(
                session
                    .liveliness()
                    .declare_subscriber(format!("{}/{up}/_live/*", graph.prefix()))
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
        let peers_of = session.clone();
        let status_key = keys::status(graph, &spec.id, instance);
        session
            .declare_queryable(status_key.clone())
            .callback(move |q| {
                let peers = peers_of.info().peers_zid().wait().count();
                let doc = {
                    let mut s = lock(&status);
                    s.peers = peers;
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
    loop {
        let wait = lock(&core)
            .next_tick
            .filter(|_| !follows_clock)
            .map_or(Duration::from_millis(100), |t| {
                Duration::from_nanos(t.saturating_sub(wall_ns()))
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

/// Everything the callbacks share: the operator and the runtime state around it.
struct Core<O: Operator> {
    op: O,
    ctx: Context,
    header: Header,
    seqs: Vec<u64>,
    publishers: Vec<zenoh::pubsub::Publisher<'static>>,
    /// Lockstep acknowledgements.
    ack: Option<zenoh::pubsub::Publisher<'static>>,
    status: Arc<Mutex<NodeStatus>>,
    output_names: Vec<String>,
    input_names: Vec<String>,
    ports: Vec<InputPort>,
    node: String,
    lockstep: bool,
    /// Lockstep inputs held until their epoch is released.
    pending: Vec<Pending>,
    /// Set at shutdown: later events are ignored.
    stopped: bool,
    /// How long the operator took per input sample (status only; never seen by operators).
    step_times: StepTimes,
    /// Which generation of each producer is listened to.
    generations: Generations,
    live: BTreeMap<String, HashSet<u64>>,
    follows_clock: bool,
    clock_ns: u64,
    next_tick: Option<u64>,
    last_snapshot: Instant,
    /// Lockstep: epochs announced on the clock key, waiting for all ports to align.
    clock_barriers: VecDeque<Barrier>,
}

impl<O: Operator> Core<O> {
    /// Handles one delivered event.
    fn handle(&mut self, msg: Msg<'_>) {
        if self.stopped {
            return;
        }
        match msg {
            Msg::Data { port, bytes } => {
                let Some(sample) = self.decode(port, bytes) else {
                    return;
                };
                if let Body::Barrier(b) = sample.body {
                    if self.lockstep {
                        self.ports[port].reached = Some(b.epoch);
                        self.try_release();
                    }
                    return;
                }
                if !self.fresh_generation(&sample) {
                    self.count(port, |c| c.stale_generation += 1);
                    return;
                }
                if self.lockstep && !self.ports[port].external {
                    // A sample belongs to the epoch whose barrier its port has not yet passed.
                    let epoch = self.ports[port].reached.map_or(0, |e| e + 1);
                    self.pending.push(Pending {
                        epoch,
                        port,
                        sample,
                    });
                    return;
                }
                if !self.follows_clock {
                    self.fire_ticks_until(wall_ns());
                } else if self.clock_ns == 0 && !self.lockstep {
                    // Before the first clock sample (a node started into a running graph, as
                    // a hot-swap does), graph time is at least the input's stamp: outputs
                    // are never stamped 0.
                    self.fire_ticks_until(sample.header.stamp_ns);
                }
                let name = self.input_names[port].clone();
                self.step(Event::Input {
                    port: &name,
                    sample: &sample,
                });
            }
            Msg::Observed { key, bytes } => match Sample::decode(bytes) {
                Ok(sample) if !matches!(sample.body, Body::Barrier(_)) => {
                    let source = &sample.header.source;
                    let mut status = self.status();
                    match status.observed.get_mut(source) {
                        Some(n) => *n += 1,
                        None => {
                            status.observed.insert(source.clone(), 1);
                        }
                    }
                    drop(status);
                    if !self.follows_clock {
                        self.ctx.set_now_ns(wall_ns());
                    }
                    self.step(Event::Observed {
                        key,
                        sample: &sample,
                        bytes,
                    });
                }
                Ok(_) => {}
                Err(e) => warn!(%key, "not recorded: {e}"),
            },
            Msg::Clock(bytes) => match Sample::decode(bytes) {
                Ok(Sample {
                    body: Body::Clock(c),
                    ..
                }) => self.fire_ticks_until(c.now_ns),
                Ok(Sample {
                    body: Body::Barrier(b),
                    ..
                }) if self.lockstep => {
                    self.clock_barriers.push_back(b);
                    self.try_release();
                }
                Ok(_) => {}
                Err(e) => warn!("bad clock sample: {e}"),
            },
            Msg::Live {
                node,
                instance,
                alive,
            } => {
                let set = self.live.entry(node.to_string()).or_default();
                let was = !set.is_empty();
                if alive {
                    set.insert(instance);
                } else {
                    set.remove(&instance);
                }
                let is = !set.is_empty();
                if !alive {
                    self.generations.gone(node, instance);
                }
                if was != is {
                    if !self.follows_clock {
                        self.ctx.set_now_ns(wall_ns());
                    }
                    self.step(Event::Liveliness { node, alive: is });
                }
            }
        }
    }

    fn status(&self) -> std::sync::MutexGuard<'_, NodeStatus> {
        lock(&self.status)
    }

    fn count(&self, port: usize, f: impl FnOnce(&mut super::status::InputCounts)) {
        if let Some(c) = self.status().inputs.get_mut(&self.input_names[port]) {
            f(c);
        }
    }

    /// Decodes and type-checks one input sample; malformed ones are logged, counted, dropped.
    fn decode(&self, index: usize, bytes: &[u8]) -> Option<Sample> {
        let port = &self.ports[index];
        match Sample::decode(bytes) {
            Ok(s) if s.body.msg_type() == port.want || s.body.msg_type() == MsgType::Barrier => {
                self.count(index, |c| c.received += 1);
                Some(s)
            }
            Ok(s) => {
                warn!(port = %port.name, "dropped a {} sample: the port takes {}", s.body.msg_type(), port.want);
                self.count(index, |c| c.wrong_type += 1);
                None
            }
            Err(e @ DecodeError::Version { .. }) => {
                warn!(port = %port.name, "dropped a sample: {e}");
                self.count(index, |c| c.wrong_version += 1);
                None
            }
            Err(e) => {
                warn!(port = %port.name, "dropped a sample: {e}");
                self.count(index, |c| c.malformed += 1);
                None
            }
        }
    }

    /// Drops samples from an older generation of a node once a newer one has spoken.
    fn fresh_generation(&mut self, s: &Sample) -> bool {
        let h = &s.header;
        self.generations.fresh(&h.source, h.generation, h.instance)
    }

    fn step(&mut self, event: Event<'_>) {
        let input = matches!(event, Event::Input { .. });
        let started = Instant::now();
        let result = self.op.step(&mut self.ctx, event);
        if input {
            self.step_times.record(started.elapsed());
        }
        if let Err(e) = result {
            error!("step failed: {e}");
            let mut s = self.status();
            s.step_errors += 1;
            s.last_error = Some(e.to_string());
        }
        self.publish_emitted();
        if self.last_snapshot.elapsed() > Duration::from_millis(100) {
            self.last_snapshot = Instant::now();
            let v = self.op.status();
            let (p50, p99) = self.step_times.percentiles();
            let mut s = self.status();
            s.operator_status = v;
            s.step_us_p50 = p50;
            s.step_us_p99 = p99;
        }
    }

    fn publish_emitted(&mut self) {
        let stamp = self.ctx.now_ns();
        let emitted: Vec<(usize, Body)> = self.ctx.drain().collect();
        for (i, body) in emitted {
            self.header.seq = self.seqs[i];
            self.header.stamp_ns = stamp;
            self.seqs[i] += 1;
            self.put(i, body);
        }
    }

    fn put(&self, i: usize, body: Body) {
        let header = self.header.clone();
        let bytes = Sample { header, body }.encode();
        match self.publishers[i].put(bytes).wait() {
            Ok(()) => {
                if let Some(c) = self.status().outputs.get_mut(&self.output_names[i]) {
                    c.sent += 1;
                }
            }
            Err(e) => error!(output = %self.output_names[i], "publish failed: {e}"),
        }
    }

    /// Advances the clock to `now`, firing every tick that falls due on the way (at its own
    /// deadline when following a clock, so ticks are the same in every run).
    fn fire_ticks_until(&mut self, now: u64) {
        let period = self.op.tick_period_ns().filter(|&p| p > 0);
        if let (Some(p), None) = (period, self.next_tick) {
            // First clock reading: ticks fall on multiples of the period, so every run of the
            // same recording ticks at the same graph times.
            self.next_tick = Some(now.div_ceil(p) * p);
        }
        if let (Some(period), Some(mut next)) = (period, self.next_tick) {
            while next <= now {
                self.ctx
                    .set_now_ns(if self.follows_clock { next } else { now });
                self.step(Event::Tick);
                next = if self.follows_clock {
                    next + period
                } else {
                    // Live: skip ticks that were missed rather than bursting.
                    (next + period).max(now + 1)
                };
            }
            self.next_tick = Some(next);
        }
        self.clock_ns = self.clock_ns.max(now);
        self.ctx.set_now_ns(self.clock_ns);
    }
}

/// Lockstep: releasing epochs.
impl<O: Operator> Core<O> {
    /// Processes every announced epoch whose barrier all ports have passed, in epoch order:
    /// its samples sorted by (stamp, port, arrival), ticks up to its end, then the barrier is
    /// forwarded on every output and acknowledged.
    fn try_release(&mut self) {
        while let Some(&clock) = self.clock_barriers.front() {
            let aligned = self
                .ports
                .iter()
                .filter(|p| !p.external)
                .all(|p| p.reached.is_some_and(|e| e >= clock.epoch));
            if !aligned {
                return;
            }
            self.clock_barriers.pop_front();
            let mut batch: Vec<Pending> = self
                .pending
                .extract_if(.., |p| p.epoch <= clock.epoch)
                .collect();
            // Stable sort: equal stamps keep port order, then arrival order on that port.
            batch.sort_by_key(|p| (p.sample.header.stamp_ns, p.port));
            for p in batch {
                self.fire_ticks_until(p.sample.header.stamp_ns);
                let name = self.input_names[p.port].clone();
                self.step(Event::Input {
                    port: &name,
                    sample: &p.sample,
                });
            }
            self.fire_ticks_until(clock.until_ns);
            self.header.stamp_ns = clock.until_ns;
            for i in 0..self.publishers.len() {
                self.put_barrier(i, clock);
            }
            if let Some(ack) = &self.ack {
                let sent: BTreeMap<String, u64> = self
                    .output_names
                    .iter()
                    .cloned()
                    .zip(self.seqs.iter().copied())
                    .collect();
                let doc =
                    serde_json::json!({ "node": self.node, "epoch": clock.epoch, "sent": sent });
                if let Err(e) = ack.put(doc.to_string()).wait() {
                    error!("ack failed: {e}");
                }
            }
        }
    }

    fn put_barrier(&self, i: usize, b: Barrier) {
        let bytes = Sample {
            header: self.header.clone(),
            body: Body::Barrier(b),
        }
        .encode();
        if let Err(e) = self.publishers[i].put(bytes).wait() {
            error!("barrier publish failed: {e}");
        }
    }
}

/// The last step durations, for the status percentiles.
#[derive(Default)]
struct StepTimes {
    us: VecDeque<f64>,
}

impl StepTimes {
    const KEEP: usize = 1000;

    fn record(&mut self, d: Duration) {
        if self.us.len() == Self::KEEP {
            self.us.pop_front();
        }
        self.us.push_back(d.as_secs_f64() * 1e6);
    }

    fn percentiles(&self) -> (f64, f64) {
        if self.us.is_empty() {
            return (0.0, 0.0);
        }
        let mut v: Vec<f64> = self.us.iter().copied().collect();
        v.sort_by(f64::total_cmp);
        let at = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
        (at(0.5), at(0.99))
    }
}

/// A lockstep input held until its epoch is released.
struct Pending {
    epoch: u64,
    port: usize,
    sample: Sample,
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
