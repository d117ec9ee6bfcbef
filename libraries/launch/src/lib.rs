//! The launcher: starts a machine's nodes as OS processes, waits until they are live, owns the
//! simulated clock, and stops them wheelchair-first.
pub mod clocks;
pub mod replay;
pub mod swap;

use graph::{keys, Catalog, ClockSource, LoadedGraph, NodeSpec, SecurityMode};
use msg::{Body, Clock, Header, Sample};
use operator::{OperatorKind, StopStage};
use runtime::net::{self, Role, SessionError};
use runtime::secure::{self, GraphSecurity, SecureError, Transport};
use runtime::status::NodeStatus;
use runtime::{lock, wall_ns};
use security::Principal;
use std::collections::{BTreeMap, BTreeSet, HashMap, VecDeque};
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::io::{AsyncBufReadExt, BufReader};
use tokio::process::{Child, Command};
use tracing::{debug, info, warn};

/// Lines of each node's output kept for error reports.
const TAIL_LINES: usize = 20;

#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    #[error(
        "node `{node}`: operator binary `{binary}` not found (looked in {searched}); build it with `cargo build --release --workspace`, or set `exec:` for this node"
    )]
    MissingBinary {
        node: String,
        binary: String,
        searched: String,
    },
    #[error("node `{node}`: no operator kind `{operator}` is known to this launcher: fix `operator:` or run a dressflow that ships it")]
    UnknownKind { node: String, operator: String },
    #[error("node `{node}`: cannot start `{program}`: {source}")]
    Spawn {
        node: String,
        program: String,
        source: std::io::Error,
    },
    #[error("node `{node}` failed to start ({status}):\n{tail}")]
    Exited {
        node: String,
        status: String,
        tail: String,
    },
    #[error("node `{node}` did not become live within {secs} s; its last output:\n{tail}")]
    NotLive {
        node: String,
        secs: u64,
        tail: String,
    },
    #[error(transparent)]
    Session(#[from] SessionError),
    #[error(transparent)]
    Secure(#[from] SecureError),
    #[error("graph `{graph}` places its nodes on machines {machines}: pass `--machine NAME` to the launch on each (each launcher has its own certificate)")]
    MachineNeeded { graph: String, machines: String },
    #[error("no node of graph `{graph}` runs on machine `{machine}`; its machines: {machines}")]
    UnknownMachine {
        graph: String,
        machine: String,
        machines: String,
    },
    #[error("{0}")]
    Zenoh(String),
    #[error("cannot write the graph for the nodes to {path}: {source}")]
    GraphFile {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// How to launch.
#[derive(Clone, Debug)]
pub struct LaunchOptions {
    /// Start only the nodes placed on this machine.
    pub machine: Option<String>,
    /// Node ids not to start (replay stands in for them: the policy lets this launcher put
    /// their outputs).
    pub skip: Vec<String>,
    /// Extra flags for every node process (`--lockstep`, `--follow-clock`).
    pub node_flags: Vec<String>,
    pub ready_timeout: Duration,
    /// Print node output prefixed with the node id (false: keep it only for error reports).
    pub echo_logs: bool,
    /// Where relative paths in params (models, recording dirs) resolve; default: the graph
    /// file's directory.
    pub base_dir: Option<PathBuf>,
}

impl Default for LaunchOptions {
    fn default() -> Self {
        Self {
            machine: None,
            skip: vec![],
            node_flags: vec![],
            ready_timeout: Duration::from_secs(30),
            echo_logs: true,
            base_dir: None,
        }
    }
}

/// How often a starting launch looks again for nodes that are not live or not linked yet: a
/// replay waits for them before it plays anything, so each look's delay is paid in full.
const POLL: Duration = Duration::from_millis(5);

/// How long a node may take to stop after SIGTERM before it is killed.
const STOP_GRACE: Duration = Duration::from_secs(5);

pub(crate) struct NodeProcess {
    pub(crate) id: String,
    pub(crate) child: Child,
    tail: Arc<Mutex<VecDeque<String>>>,
    /// Hot-swap generation of this instance.
    pub(crate) generation: u32,
    /// What this instance runs (a swap may have changed it from the graph file's).
    pub(crate) spec: NodeSpec,
    /// The graph file written for a swapped-in instance whose spec differs.
    _graph_file: Option<TempGraph>,
}

impl NodeProcess {
    /// Asks the process to stop (SIGTERM: the operator's `stop` runs).
    pub(crate) fn terminate(&self) {
        if let Some(pid) = self.child.id() {
            // SAFETY: kill(2) on our own child's pid has no memory effects.
            unsafe {
                libc::kill(pid as i32, libc::SIGTERM);
            }
        }
    }

    /// Waits for a terminated process to exit, killing it at `deadline` (processes
    /// terminated together share one: a stage of stuck nodes costs 5 s, not 5 s each).
    pub(crate) async fn reap(&mut self, deadline: tokio::time::Instant) {
        if tokio::time::timeout_at(deadline, self.child.wait())
            .await
            .is_err()
        {
            warn!(node = %self.id, "did not stop within {} s; killing it", STOP_GRACE.as_secs());
            let _ = self.child.kill().await;
        }
    }

    pub(crate) fn tail(&self) -> String {
        let t = lock(&self.tail);
        t.iter().cloned().collect::<Vec<_>>().join("\n")
    }
}

/// The live instances of each node that has ever been live (an empty set: it went away).
type Liveliness = Arc<Mutex<HashMap<String, BTreeSet<u64>>>>;

/// A running set of nodes on this machine.
pub struct Launched {
    pub graph: Arc<LoadedGraph>,
    pub session: zenoh::Session,
    /// The machine this launcher stands for (`local` in a one-machine graph).
    machine: String,
    nodes: Vec<NodeProcess>,
    /// Every node's liveliness, watched for the whole launch: the nodes of other machines
    /// are only known to run while their tokens are seen.
    live: Liveliness,
    /// Declared nodes this launch does not start (other machines'), by machine.
    elsewhere: BTreeMap<String, Vec<String>>,
    _live_sub: zenoh::pubsub::Subscriber<()>,
    /// How node processes are started (kept for hot-swaps).
    spawner: Spawner,
    clock: Option<tokio::task::JoinHandle<()>>,
    /// Measures the other machines' clocks (live graphs on several machines).
    _clock_sync: Option<clocks::ClockSync>,
    sim_now: Arc<Mutex<u64>>,
    _graph_file: Option<TempGraph>,
}

/// A file written out for node processes (a graph, the access policy); removed when the
/// launch (or instance) ends.
pub(crate) struct TempGraph(PathBuf);
impl TempGraph {
    /// Writes `text` to `<temp dir>/dressflow-<name>-<pid>.yaml`.
    pub(crate) fn write(name: &str, text: &str) -> Result<TempGraph, LaunchError> {
        Self::write_as(&format!("{name}.yaml"), text)
    }

    /// Writes `text` to `<temp dir>/dressflow-<pid>-<file>`.
    pub(crate) fn write_as(file: &str, text: &str) -> Result<TempGraph, LaunchError> {
        let path = std::env::temp_dir().join(format!("dressflow-{}-{file}", std::process::id()));
        std::fs::write(&path, text).map_err(|source| LaunchError::GraphFile {
            path: path.clone(),
            source,
        })?;
        Ok(TempGraph(path))
    }
}
impl Drop for TempGraph {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// Finds an operator's program: `exec:` if set, else `dressflow-<kind>` beside this binary or
/// on PATH.
pub fn resolve_program(
    node: &NodeSpec,
    kind: &OperatorKind,
) -> Result<(PathBuf, Vec<String>), LaunchError> {
    if let Some(exec) = &node.exec {
        let mut parts = exec.split_whitespace().map(str::to_string);
        let program = parts.next().unwrap_or_default();
        return Ok((PathBuf::from(program), parts.collect()));
    }
    let binary = kind.binary_name();
    let mut searched = Vec::new();
    if let Ok(exe) = std::env::current_exe() {
        if let Some(dir) = exe.parent() {
            let p = dir.join(&binary);
            if p.is_file() {
                return Ok((p, vec![]));
            }
            searched.push(dir.display().to_string());
        }
    }
    if let Some(path) = std::env::var_os("PATH") {
        for dir in std::env::split_paths(&path) {
            let p = dir.join(&binary);
            if p.is_file() {
                return Ok((p, vec![]));
            }
        }
        searched.push("PATH".into());
    }
    Err(LaunchError::MissingBinary {
        node: node.id.clone(),
        binary,
        searched: searched.join(", "),
    })
}

/// The machine a launch stands for: `--machine`, or the graph's only one.
fn launcher_machine(graph: &LoadedGraph, machine: Option<&str>) -> Result<String, LaunchError> {
    let g = &graph.graph;
    let machines = g.machines();
    let list = || machines.join(", ");
    match machine {
        Some(m) if machines.contains(&m) => Ok(m.to_string()),
        Some(m) => Err(LaunchError::UnknownMachine {
            graph: g.graph.clone(),
            machine: m.to_string(),
            machines: list(),
        }),
        None if machines.len() <= 1 => Ok(machines
            .first()
            .map_or(graph::LOCAL_MACHINE, |m| m)
            .to_string()),
        // Without security one launcher may stand for all (a test bench on one computer).
        None if g.security == SecurityMode::Off => Ok(graph::LOCAL_MACHINE.to_string()),
        None => Err(LaunchError::MachineNeeded {
            graph: g.graph.clone(),
            machines: list(),
        }),
    }
}

/// The graph's keys and the launcher's transport. Keys are created on first use only where
/// this launch runs every machine of the graph.
fn launcher_security(
    graph: &LoadedGraph,
    machine: &str,
    stand_ins: &[String],
) -> Result<(Option<GraphSecurity>, Transport), LaunchError> {
    let create = graph.graph.machines().len() <= 1;
    let security = secure::prepare(graph, Some(machine), create, stand_ins)?;
    let transport = match &security {
        Some(s) => s.transport(&Principal::Launcher(machine.to_string()))?,
        None => Transport::Plain,
    };
    Ok((security, transport))
}

impl Launched {
    /// Starts the nodes and waits until every one is live and linked to every other.
    pub async fn start(graph: LoadedGraph, opts: &LaunchOptions) -> Result<Launched, LaunchError> {
        let machine = launcher_machine(&graph, opts.machine.as_deref())?;
        let (security, transport) = launcher_security(&graph, &machine, &opts.skip)?;
        let graph = Arc::new(graph);
        let g = &graph.graph;
        let session = net::open(g, Role::Launcher, &[], &transport)?;
        let clock_sync = clocks::ClockSync::start(&session, g, &machine).await?;
        let node_keys = match &security {
            Some(s) => {
                let policy = TempGraph::write_as(
                    &format!("{}-policy.json", g.graph),
                    &s.policy().to_string(),
                )?;
                Some(NodeKeys {
                    dir: s.machine_dir(&machine),
                    policy,
                })
            }
            None => None,
        };
        let (graph_path, temp) = if graph.path.is_file() {
            (
                std::fs::canonicalize(&graph.path).unwrap_or(graph.path.clone()),
                None,
            )
        } else {
            let temp = TempGraph::write(&g.graph, &graph.text)?;
            (temp.0.clone(), Some(temp))
        };
        let base_dir = match (&opts.base_dir, graph_path.parent()) {
            (Some(d), _) => d.clone(),
            (None, Some(d)) if temp.is_none() => d.to_path_buf(),
            _ => std::env::current_dir().unwrap_or_else(|_| PathBuf::from(".")),
        };

        let live: Liveliness = Arc::default();
        let live_sub = {
            let live = live.clone();
            session
                .liveliness()
                .declare_subscriber(keys::live_all(g))
                .history(true)
                .callback(move |s| {
                    if let Some((node, inst)) = keys::parse_live(s.key_expr().as_str()) {
                        let mut l = lock(&live);
                        let set = l.entry(node).or_default();
                        if s.kind() == zenoh::sample::SampleKind::Put {
                            set.insert(inst);
                        } else {
                            set.remove(&inst);
                        }
                    }
                })
                .await
                .map_err(|e| LaunchError::Zenoh(e.to_string()))?
        };

        let spawner = Spawner {
            graph_path,
            base_dir,
            machine: opts.machine.clone(),
            node_flags: opts.node_flags.clone(),
            echo_logs: opts.echo_logs,
            session_id: format!("{:016x}", wall_ns() ^ u64::from(std::process::id()) << 40),
            catalog: g.catalog,
            keys: node_keys,
        };
        let here = g.nodes_for(opts.machine.as_deref());
        let mut elsewhere = BTreeMap::<String, Vec<String>>::new();
        for n in g
            .nodes
            .iter()
            .filter(|n| !here.iter().any(|h| h.id == n.id))
        {
            elsewhere
                .entry(g.machine_of(n).to_string())
                .or_default()
                .push(n.id.clone());
        }
        let mut nodes = Vec::new();
        for spec in here {
            if opts.skip.contains(&spec.id) {
                continue;
            }
            nodes.push(spawner.spawn(spec, &spawner.graph_path, 0)?);
        }

        let mut launched = Launched {
            graph: graph.clone(),
            session,
            machine,
            nodes,
            live,
            elsewhere,
            _live_sub: live_sub,
            spawner,
            clock: None,
            _clock_sync: clock_sync,
            sim_now: Arc::new(Mutex::new(wall_ns())),
            _graph_file: temp,
        };
        debug!(nodes = launched.nodes.len(), "node processes started");
        if let Err(e) = launched.wait_live(opts.ready_timeout).await {
            launched.shutdown().await;
            return Err(e);
        }
        debug!("every node live");
        launched.wait_mesh(Duration::from_secs(5)).await;
        debug!("every node linked");
        Ok(launched)
    }

    async fn wait_live(&mut self, timeout: Duration) -> Result<(), LaunchError> {
        let start = Instant::now();
        loop {
            for n in &mut self.nodes {
                if let Ok(Some(status)) = n.child.try_wait() {
                    // Give the output readers a moment to collect the reason.
                    tokio::time::sleep(Duration::from_millis(100)).await;
                    return Err(LaunchError::Exited {
                        node: n.id.clone(),
                        status: status.to_string(),
                        tail: n.tail(),
                    });
                }
            }
            let waiting: Vec<&NodeProcess> = {
                let l = lock(&self.live);
                self.nodes
                    .iter()
                    .filter(|n| l.get(&n.id).is_none_or(|s| s.is_empty()))
                    .collect()
            };
            let Some(first) = waiting.first() else {
                return Ok(());
            };
            if start.elapsed() > timeout {
                return Err(LaunchError::NotLive {
                    node: first.id.clone(),
                    secs: timeout.as_secs(),
                    tail: first.tail(),
                });
            }
            tokio::time::sleep(POLL).await;
        }
    }

    /// Waits until each started node is linked to all the others and to us, so that no sample
    /// published after this is lost to a link still being set up.
    async fn wait_mesh(&self, timeout: Duration) {
        let want = self.nodes.len();
        let start = Instant::now();
        loop {
            let statuses = query_status(
                &self.session,
                &self.graph.graph.graph,
                Duration::from_millis(500),
            )
            .await;
            let short: Vec<&str> = self
                .nodes
                .iter()
                .filter(|n| !statuses.iter().any(|s| s.node == n.id && s.peers >= want))
                .map(|n| n.id.as_str())
                .collect();
            if short.is_empty() {
                return;
            }
            if start.elapsed() > timeout {
                warn!(nodes = ?short, "not every node is linked to every other yet; continuing");
                return;
            }
            tokio::time::sleep(POLL).await;
        }
    }

    /// The declared nodes of other machines that are not live now, by machine: their
    /// launcher is not running, or not reachable.
    pub fn absent_elsewhere(&self) -> BTreeMap<String, Vec<String>> {
        self.elsewhere_where(|instances| instances.is_none_or(|s| s.is_empty()))
    }

    /// The declared nodes of other machines that have not been live at any time so far.
    pub fn never_live_elsewhere(&self) -> BTreeMap<String, Vec<String>> {
        self.elsewhere_where(|instances| instances.is_none())
    }

    fn elsewhere_where(
        &self,
        pick: impl Fn(Option<&BTreeSet<u64>>) -> bool,
    ) -> BTreeMap<String, Vec<String>> {
        let live = lock(&self.live);
        self.elsewhere
            .iter()
            .map(|(m, ids)| {
                let ids: Vec<String> = ids.iter().filter(|n| pick(live.get(*n))).cloned().collect();
                (m.clone(), ids)
            })
            .filter(|(_, ids)| !ids.is_empty())
            .collect()
    }

    /// Starts publishing simulated time at `speed` times real time (graph `clock: sim`).
    pub fn start_sim_clock(&mut self, speed: f64) {
        let key = keys::clock(&self.graph.graph);
        let session = self.session.clone();
        let sim_now = self.sim_now.clone();
        let t0 = *lock(&sim_now);
        let period = Duration::from_secs_f64((0.005 / speed).max(0.001));
        self.clock = Some(tokio::spawn(async move {
            let Ok(publisher) = session
                .declare_publisher(key)
                .congestion_control(net::congestion(false))
                .express(true)
                .await
            else {
                warn!("cannot publish the simulated clock");
                return;
            };
            let started = Instant::now();
            let mut ticker = tokio::time::interval(period);
            ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
            for seq in 0u64.. {
                ticker.tick().await;
                let now = t0 + (started.elapsed().as_secs_f64() * speed * 1e9) as u64;
                *lock(&sim_now) = now;
                let sample = Sample {
                    header: Header {
                        seq,
                        stamp_ns: now,
                        source: "launcher".into(),
                        instance: 0,
                        generation: 0,
                    },
                    body: Body::Clock(Clock { now_ns: now, speed }),
                };
                if publisher.put(sample.encode()).await.is_err() {
                    return;
                }
            }
        }));
    }

    /// Graph time: the simulated clock when it runs, else the wall clock.
    pub fn graph_now_ns(&self) -> u64 {
        if self.clock.is_some() {
            *lock(&self.sim_now)
        } else {
            wall_ns()
        }
    }

    /// The machine this launcher stands for: its swap queryable's name and its certificate's.
    pub fn machine(&self) -> &str {
        &self.machine
    }

    /// Where the nodes resolve relative params.
    pub fn base_dir(&self) -> &Path {
        &self.spawner.base_dir
    }

    /// The running instance of `node`, if this launcher runs it.
    pub(crate) fn instance(&self, node: &str) -> Option<&NodeProcess> {
        self.nodes.iter().find(|n| n.id == node)
    }

    /// Starts another instance of a node as `generation`, reading `spec` from `own_graph`
    /// (kept for as long as the instance runs) or else from the launch's graph file.
    pub(crate) fn spawn_instance(
        &self,
        spec: &NodeSpec,
        own_graph: Option<TempGraph>,
        generation: u32,
    ) -> Result<NodeProcess, LaunchError> {
        let file = own_graph
            .as_ref()
            .map_or(&self.spawner.graph_path, |t| &t.0);
        let mut new = self.spawner.spawn(spec, file, generation)?;
        new._graph_file = own_graph;
        Ok(new)
    }

    /// Puts `new` in the place of the running instance of its node; returns the old one, to
    /// be stopped. The node must be one this launcher runs.
    pub(crate) fn replace_instance(&mut self, new: NodeProcess) -> NodeProcess {
        let i = self
            .nodes
            .iter()
            .position(|n| n.id == new.id)
            .expect("swap replaces a node this launcher runs");
        std::mem::replace(&mut self.nodes[i], new)
    }

    pub fn node_ids(&self) -> Vec<String> {
        self.nodes.iter().map(|n| n.id.clone()).collect()
    }

    /// Node ids whose process has exited, with the exit status.
    pub fn exited(&mut self) -> Vec<(String, String)> {
        self.nodes
            .iter_mut()
            .filter_map(|n| match n.child.try_wait() {
                Ok(Some(s)) => Some((n.id.clone(), s.to_string())),
                _ => None,
            })
            .collect()
    }

    /// Stops every node stage by stage, as their kinds declare: actuators first (the
    /// wheelchair bridge's stop commands the chair to zero), observers last (the recorder
    /// records the others' stop).
    pub async fn shutdown(mut self) {
        let g = &self.graph.graph;
        let stage_of = |n: &NodeProcess| {
            g.kind_of(&n.spec)
                .map_or(StopStage::Normal, |k| k.traits.stop)
        };
        for stage in [StopStage::First, StopStage::Normal, StopStage::Last] {
            let group: Vec<usize> = (0..self.nodes.len())
                .filter(|&i| stage_of(&self.nodes[i]) == stage)
                .collect();
            for &i in &group {
                self.nodes[i].terminate();
            }
            let deadline = tokio::time::Instant::now() + STOP_GRACE;
            for &i in &group {
                self.nodes[i].reap(deadline).await;
            }
        }
        if let Some(c) = self.clock.take() {
            c.abort();
        }
        info!("all nodes stopped");
    }
}

/// Starts node processes the same way for a launch and for its hot-swaps.
pub(crate) struct Spawner {
    /// The graph file every node of the launch reads.
    graph_path: PathBuf,
    base_dir: PathBuf,
    machine: Option<String>,
    node_flags: Vec<String>,
    echo_logs: bool,
    /// Passed to every node as `--session`: one id per launch.
    session_id: String,
    /// The kinds the nodes' programs are found by.
    catalog: Catalog,
    /// What the nodes present and enforce (security on).
    keys: Option<NodeKeys>,
}

/// Handed to every node of a secured graph: its machine's keys folder and the policy.
pub(crate) struct NodeKeys {
    dir: PathBuf,
    policy: TempGraph,
}

impl Spawner {
    /// Starts `spec` as generation `generation`, reading its spec from `graph_file`.
    pub(crate) fn spawn(
        &self,
        spec: &NodeSpec,
        graph_file: &Path,
        generation: u32,
    ) -> Result<NodeProcess, LaunchError> {
        let kind = self
            .catalog
            .kind(&spec.operator)
            .ok_or_else(|| LaunchError::UnknownKind {
                node: spec.id.clone(),
                operator: spec.operator.clone(),
            })?;
        let (program, mut args) = resolve_program(spec, kind)?;
        args.extend([
            "--graph".into(),
            graph_file.display().to_string(),
            "--node".into(),
            spec.id.clone(),
            "--base-dir".into(),
            self.base_dir.display().to_string(),
            "--generation".into(),
            generation.to_string(),
            "--session".into(),
            self.session_id.clone(),
        ]);
        if let Some(m) = &self.machine {
            args.extend(["--machine".into(), m.clone()]);
        }
        if let Some(k) = &self.keys {
            args.extend([
                "--keys".into(),
                k.dir.display().to_string(),
                "--policy".into(),
                k.policy.0.display().to_string(),
            ]);
        }
        args.extend(self.node_flags.iter().cloned());
        spawn(spec, &program, &args, self.echo_logs, generation)
    }
}

fn spawn(
    spec: &NodeSpec,
    program: &Path,
    args: &[String],
    echo: bool,
    generation: u32,
) -> Result<NodeProcess, LaunchError> {
    let mut child = Command::new(program)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .kill_on_drop(true)
        .spawn()
        .map_err(|source| LaunchError::Spawn {
            node: spec.id.clone(),
            program: program.display().to_string(),
            source,
        })?;
    let tail = Arc::new(Mutex::new(VecDeque::new()));
    let pipes: [Option<Box<dyn tokio::io::AsyncRead + Unpin + Send>>; 2] = [
        child.stdout.take().map(|s| Box::new(s) as _),
        child.stderr.take().map(|s| Box::new(s) as _),
    ];
    for pipe in pipes.into_iter().flatten() {
        let id = spec.id.clone();
        let tail = tail.clone();
        tokio::spawn(async move {
            let mut lines = BufReader::new(pipe).lines();
            while let Ok(Some(line)) = lines.next_line().await {
                if echo {
                    eprintln!("[{id}] {line}");
                }
                let mut t = lock(&tail);
                if t.len() == TAIL_LINES {
                    t.pop_front();
                }
                t.push_back(line);
            }
        });
    }
    Ok(NodeProcess {
        id: spec.id.clone(),
        child,
        tail,
        generation,
        spec: spec.clone(),
        _graph_file: None,
    })
}

/// Asks every live node of `graph` for its status.
pub async fn query_status(
    session: &zenoh::Session,
    graph: &str,
    timeout: Duration,
) -> Vec<NodeStatus> {
    query_node_status(session, graph, "*", timeout).await
}

/// Asks every live instance of `node` (`*`: of every node) for its status.
pub async fn query_node_status(
    session: &zenoh::Session,
    graph: &str,
    node: &str,
    timeout: Duration,
) -> Vec<NodeStatus> {
    let selector = keys::status_of(graph, node);
    let Ok(replies) = session.get(selector).timeout(timeout).await else {
        return vec![];
    };
    let mut out = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result() {
            if let Ok(s) = serde_json::from_slice::<NodeStatus>(&sample.payload().to_bytes()) {
                out.push(s);
            }
        }
    }
    out.sort_by(|a, b| a.node.cmp(&b.node).then(a.generation.cmp(&b.generation)));
    out
}

/// Whether `clock: sim` graphs get a simulated clock from this launch.
pub fn uses_sim_clock(graph: &LoadedGraph) -> bool {
    graph.graph.clock == ClockSource::Sim
}
