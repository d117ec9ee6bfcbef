//! The graph file (`dataflow.yaml`): parsing, validation with file:line:column errors, keys.
//!
//! A graph is checked against a [`Catalog`] of operator kinds handed in by whoever loads it, so
//! this crate knows no operator: the `dressflow` command hands in every kind it ships, a node
//! process only its own.
pub mod keys;
mod spans;

use msg::MsgType;
use operator::{OperatorKind, ParamError, Params, Port};
use serde::{Deserialize, Serialize};
use spans::{Pos, Spans};
use std::collections::{BTreeMap, HashSet};
use std::fmt;
use std::path::{Path, PathBuf};

/// Inputs may name `external/<name>`: a key anyone may put to (e-stop, pause, ...).
pub const EXTERNAL: &str = "external";

/// The node an input's source (`node/output`, as loading checked) reads from.
pub fn source_node(source: &str) -> &str {
    source.split_once('/').map_or(source, |(node, _)| node)
}

/// Where the graph's time comes from.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum ClockSource {
    /// Live: every node reads the wall clock through its runtime.
    #[default]
    Wall,
    /// The launcher publishes simulated time (`--speed K` scales it).
    Sim,
}

#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum ZenohMode {
    #[default]
    Peer,
    Client,
}

/// How the graph's processes find each other. Defaults keep everything on loopback.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct ZenohSettings {
    pub mode: ZenohMode,
    /// Endpoints the launcher listens on; nodes, `ps` and `echo` connect to them.
    pub listen: Vec<String>,
    /// Further endpoints to connect to (another machine's launcher).
    pub connect: Vec<String>,
    pub multicast_scouting: bool,
}

impl Default for ZenohSettings {
    fn default() -> Self {
        Self {
            mode: ZenohMode::Peer,
            listen: vec![format!("{SECURE_LINK}/127.0.0.1:7447")],
            connect: vec![],
            multicast_scouting: false,
        }
    }
}

impl ZenohSettings {
    /// Every listen and connect endpoint.
    pub fn endpoints(&self) -> impl Iterator<Item = &String> {
        self.listen.iter().chain(&self.connect)
    }
}

/// Whether the graph's links are authenticated and its keys guarded.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum SecurityMode {
    /// TLS with a certificate per process from the graph's CA, and the access policy derived
    /// from the graph: only a key's declared producer may put it. Endpoints are
    /// [`SECURE_LINK`] (`quic/`: TLS 1.3 over UDP).
    #[default]
    On,
    /// Plain TCP, anyone reaching an endpoint may put anything: loopback endpoints only.
    Off,
}

/// What one machine's launcher allows.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
#[serde(deny_unknown_fields, default)]
pub struct MachineSettings {
    /// Programs (absolute paths) a hot-swap request may run with `--exec`; none by default, so
    /// a swap request can only start the built-in operator binaries.
    pub allow_exec: Vec<PathBuf>,
}

/// The link protocol of a graph whose security is on (the security crate's `PROTOCOL`).
pub const SECURE_LINK: &str = "quic";

/// The machine name of nodes without `machine:` (the whole graph on one computer).
pub const LOCAL_MACHINE: &str = "local";

/// The keys folder when the graph names none, relative to the graph file's folder.
pub const DEFAULT_KEYS_DIR: &str = ".dressflow/keys";

/// One node of the graph.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct NodeSpec {
    pub id: String,
    /// Operator kind (the shipped ones: `dressing::catalog`).
    pub operator: String,
    /// Run this command instead of the kind's built-in binary (same ports and params).
    #[serde(default)]
    pub exec: Option<String>,
    /// Which machine's launcher starts this node; none = every launcher without `--machine`.
    #[serde(default)]
    pub machine: Option<String>,
    /// Port name → `node/output`.
    #[serde(default)]
    pub inputs: BTreeMap<String, String>,
    #[serde(default)]
    pub outputs: Vec<String>,
    #[serde(default)]
    pub params: serde_yaml::Value,
}

/// The whole file.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Graph {
    /// Graph name: the second chunk of every key.
    pub graph: String,
    #[serde(default)]
    pub clock: ClockSource,
    #[serde(default)]
    pub zenoh: ZenohSettings,
    #[serde(default)]
    pub security: SecurityMode,
    /// Where the graph's certificates are (one folder per machine, `dressflow keys init`);
    /// relative to the graph file's folder. Default `.dressflow/keys/<graph>`.
    #[serde(default)]
    pub keys_dir: Option<PathBuf>,
    /// Per machine (`local` for nodes without `machine:`).
    #[serde(default)]
    pub machines: BTreeMap<String, MachineSettings>,
    pub nodes: Vec<NodeSpec>,
    /// The kinds the graph was checked against (not part of the file).
    #[serde(skip)]
    pub catalog: Catalog,
}

/// The operator kinds a graph may use. The default knows none: the graph is checked for
/// structure alone, as a node process checks it (and itself with [`Graph::check_node`]).
#[derive(Clone, Copy, Default)]
pub struct Catalog {
    kinds: &'static [&'static OperatorKind],
    /// Every kind is known: a node of another kind is an error.
    complete: bool,
}

impl Catalog {
    /// Every kind a graph may use.
    pub const fn complete(kinds: &'static [&'static OperatorKind]) -> Catalog {
        Catalog {
            kinds,
            complete: true,
        }
    }

    pub fn kind(&self, name: &str) -> Option<&'static OperatorKind> {
        self.kinds.iter().copied().find(|k| k.name == name)
    }

    pub fn kinds(&self) -> &'static [&'static OperatorKind] {
        self.kinds
    }
}

impl fmt::Debug for Catalog {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_list()
            .entries(self.kinds.iter().map(|k| k.name))
            .finish()
    }
}

/// Two graphs are equal by their files; the catalog they were checked against is not compared.
impl PartialEq for Catalog {
    fn eq(&self, _: &Catalog) -> bool {
        true
    }
}

/// One problem in a graph file, located where possible.
#[derive(Debug, Clone, PartialEq)]
pub struct Problem {
    pub file: PathBuf,
    pub pos: Option<(usize, usize)>,
    pub message: String,
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.pos {
            Some((l, c)) => write!(f, "{}:{l}:{c}: {}", self.file.display(), self.message),
            None => write!(f, "{}: {}", self.file.display(), self.message),
        }
    }
}

/// Everything wrong with a graph file (never empty).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub struct GraphError {
    pub problems: Vec<Problem>,
}

impl fmt::Display for GraphError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, p) in self.problems.iter().enumerate() {
            if i > 0 {
                writeln!(f)?;
            }
            write!(f, "{p}")?;
        }
        Ok(())
    }
}

/// A validated graph and the text it came from.
#[derive(Debug, Clone)]
pub struct LoadedGraph {
    pub path: PathBuf,
    pub text: String,
    pub graph: Graph,
}

/// The graph compiled into this binary, used when no file is given and ./dataflow.yaml is absent.
pub const DEFAULT_GRAPH: &str = include_str!("../../../dataflow.yaml");
/// The demonstration graph compiled into this binary (`dressflow demo record` without a file
/// and without ./dataflow.demo.yaml).
pub const DEMONSTRATION_GRAPH: &str = include_str!("../../../dataflow.demo.yaml");

impl LoadedGraph {
    /// Reads and validates a graph file.
    pub fn load(path: &Path, catalog: Catalog) -> Result<LoadedGraph, GraphError> {
        let text = std::fs::read_to_string(path).map_err(|e| GraphError {
            problems: vec![Problem {
                file: path.to_path_buf(),
                pos: None,
                message: format!("cannot read the graph file: {e}"),
            }],
        })?;
        Self::from_text(path, text, catalog)
    }

    /// `FILE` if given, else ./dataflow.yaml if present, else the embedded default graph.
    pub fn load_default(file: Option<&Path>, catalog: Catalog) -> Result<LoadedGraph, GraphError> {
        Self::load_or_embedded(file, "dataflow.yaml", DEFAULT_GRAPH, catalog)
    }

    /// `FILE` if given, else ./`name` if present, else `embedded` (that file's compiled text).
    pub fn load_or_embedded(
        file: Option<&Path>,
        name: &str,
        embedded: &str,
        catalog: Catalog,
    ) -> Result<LoadedGraph, GraphError> {
        match file {
            Some(p) => Self::load(p, catalog),
            None if Path::new(name).exists() => Self::load(Path::new(name), catalog),
            None => Self::from_text(
                Path::new(&format!("<embedded {name}>")),
                embedded.into(),
                catalog,
            ),
        }
    }

    pub fn from_text(
        path: &Path,
        text: String,
        catalog: Catalog,
    ) -> Result<LoadedGraph, GraphError> {
        let problem = |pos: Option<Pos>, message: String| Problem {
            file: path.to_path_buf(),
            pos: pos.map(|p| (p.line, p.column)),
            message,
        };
        let mut graph: Graph = serde_yaml::from_str(&text).map_err(|e| GraphError {
            problems: vec![problem(
                e.location().map(|l| Pos {
                    line: l.line(),
                    column: l.column(),
                }),
                describe_serde_error(&e.to_string()),
            )],
        })?;
        graph.catalog = catalog;
        let spans = Spans::parse(&text);
        let problems: Vec<Problem> = validate(&graph)
            .into_iter()
            .map(|(p, m)| problem(spans.find(&p), m))
            .collect();
        if problems.is_empty() {
            Ok(LoadedGraph {
                path: path.to_path_buf(),
                text,
                graph,
            })
        } else {
            Err(GraphError { problems })
        }
    }
}

impl LoadedGraph {
    /// The folder relative paths of the graph file are resolved against: the file's own, or
    /// the working directory for the embedded default.
    pub fn dir(&self) -> PathBuf {
        self.path
            .parent()
            .filter(|p| !p.as_os_str().is_empty() && self.path.is_file())
            .map_or_else(|| PathBuf::from("."), Path::to_path_buf)
    }

    /// The graph's keys folder (`keys_dir:`, default `.dressflow/keys/<graph>`).
    pub fn keys_dir(&self) -> PathBuf {
        match &self.graph.keys_dir {
            Some(d) if d.is_absolute() => d.clone(),
            Some(d) => self.dir().join(d),
            None => self.dir().join(DEFAULT_KEYS_DIR).join(&self.graph.graph),
        }
    }
}

/// serde_yaml appends " at line L column C"; the location is printed in front instead.
fn describe_serde_error(msg: &str) -> String {
    let msg = match msg.find(" at line ") {
        Some(i) => &msg[..i],
        None => msg,
    };
    if msg.contains("unknown field") {
        format!("{msg}: remove it or fix its spelling")
    } else {
        msg.to_string()
    }
}

fn valid_name(s: &str) -> bool {
    !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '-' || c == '_')
}

/// Semantic checks; returns (YAML path, message) pairs.
fn validate(g: &Graph) -> Vec<(String, String)> {
    let mut out = Vec::new();
    if !valid_name(&g.graph) {
        out.push((
            "graph".into(),
            format!(
                "graph name `{}` must be lowercase letters, digits, '-' or '_' (it becomes a zenoh key chunk)",
                g.graph
            ),
        ));
    }
    out.extend(check_security(g));
    let mut seen = HashSet::new();
    for (i, n) in g.nodes.iter().enumerate() {
        let at = format!("nodes[{i}]");
        if !valid_name(&n.id) || n.id == EXTERNAL {
            out.push((
                format!("{at}.id"),
                format!(
                    "node id `{}` must be lowercase letters, digits, '-' or '_' and not `{EXTERNAL}`",
                    n.id
                ),
            ));
        }
        if !seen.insert(n.id.as_str()) {
            out.push((
                format!("{at}.id"),
                format!("duplicate node id `{}`: every node needs its own id", n.id),
            ));
        }
        let Some(kind) = g.catalog.kind(&n.operator) else {
            if !g.catalog.complete {
                continue;
            }
            let known: Vec<_> = g.catalog.kinds().iter().map(|k| k.name).collect();
            out.push((
                format!("{at}.operator"),
                format!(
                    "unknown operator `{}`; known operators: {}",
                    n.operator,
                    known.join(", ")
                ),
            ));
            continue;
        };
        out.extend(check_node(g, &at, n, kind));
    }
    out
}

/// Whether an endpoint (`proto/host:port`) can only be reached from this computer.
pub fn is_loopback_endpoint(endpoint: &str) -> bool {
    endpoint_host_port(endpoint).is_some_and(|(host, _)| {
        host == "localhost"
            || host
                .parse::<std::net::IpAddr>()
                .is_ok_and(|ip| ip.is_loopback())
    })
}

/// `(host, port)` of an endpoint `proto/host:port[?config][#metadata]` (IPv6 hosts unbracketed).
pub fn endpoint_host_port(endpoint: &str) -> Option<(&str, u16)> {
    let addr = endpoint.split_once('/')?.1;
    let addr = addr.split(['?', '#']).next()?;
    let (host, port) = addr.rsplit_once(':')?;
    Some((
        host.trim_start_matches('[').trim_end_matches(']'),
        port.parse().ok()?,
    ))
}

/// Security on needs TLS endpoints; off is only allowed where nobody else can connect.
fn check_security(g: &Graph) -> Vec<(String, String)> {
    let mut out = Vec::new();
    let lists = [("listen", &g.zenoh.listen), ("connect", &g.zenoh.connect)];
    for (field, list) in lists {
        for (i, e) in list.iter().enumerate() {
            let at = format!("zenoh.{field}[{i}]");
            let proto = e.split_once('/').map_or("", |(p, _)| p);
            match g.security {
                SecurityMode::On if proto != SECURE_LINK => out.push((
                    at,
                    format!(
                        "endpoint `{e}` is not {SECURE_LINK}, but the graph's security is on: write it as `{SECURE_LINK}/<host>:<port>` (TLS 1.3 with the graph's certificates; zenoh's `tls/` link is unsound, zenoh issue #2557), or set `security: off` (loopback only)"
                    ),
                )),
                SecurityMode::Off if proto != "tcp" => out.push((
                    at,
                    format!("endpoint `{e}`: with `security: off` endpoints are `tcp/<host>:<port>`"),
                )),
                SecurityMode::Off if !is_loopback_endpoint(e) => out.push((
                    "security".into(),
                    format!(
                        "`security: off` lets anyone who reaches `{e}` command the wheelchair; it is allowed only when every endpoint is loopback. Remove it and create the graph's keys with `dressflow keys init <graph file>`"
                    ),
                )),
                _ => {}
            }
        }
    }
    let machines: HashSet<&str> = g
        .nodes
        .iter()
        .map(|n| n.machine.as_deref().unwrap_or(LOCAL_MACHINE))
        .collect();
    for (m, settings) in &g.machines {
        if !machines.contains(m.as_str()) {
            out.push((
                format!("machines.{m}"),
                format!("no node runs on machine `{m}`: fix the name or remove the entry"),
            ));
        }
        for (i, p) in settings.allow_exec.iter().enumerate() {
            if !p.is_absolute() {
                out.push((
                    format!("machines.{m}.allow_exec[{i}]"),
                    format!("`{}` is not an absolute path: swap requests name programs by absolute path", p.display()),
                ));
            }
        }
    }
    out
}

/// The checks of one node against its kind: outputs, params, inputs and their sources.
fn check_node(g: &Graph, at: &str, n: &NodeSpec, kind: &OperatorKind) -> Vec<(String, String)> {
    let mut out = Vec::new();
    for o in &n.outputs {
        if kind.output(o).is_none() {
            out.push((
                format!("{at}.outputs"),
                format!(
                    "operator `{}` has no output `{o}`; its outputs: {}",
                    kind.name,
                    port_list(kind.outputs)
                ),
            ));
        }
    }
    // A node run by `exec:` takes the params of the program it runs, which checks them at
    // start; the kind's only speak for its own binary.
    let params = if n.exec.is_none() {
        kind.check_params(&n.params)
    } else {
        Ok(())
    };
    if let Err(e) = params {
        let path = if e.path.is_empty() {
            format!("{at}.params")
        } else {
            format!("{at}.params.{}", e.path)
        };
        let what = if e.path.is_empty() {
            String::new()
        } else {
            format!(" `{}`", e.path)
        };
        out.push((
            path,
            format!("bad param{what} of node `{}`: {}", n.id, e.message),
        ));
    }
    for (port, source) in &n.inputs {
        let path = format!("{at}.inputs.{port}");
        let Some(want) = kind.input(port) else {
            out.push((
                path,
                format!(
                    "operator `{}` has no input `{port}`; its inputs: {}",
                    kind.name,
                    port_list(kind.inputs)
                ),
            ));
            continue;
        };
        if let Err(m) = check_source(g, &n.id, port, source, want) {
            out.push((path, m));
        }
    }
    out
}

fn port_list(ports: &[Port]) -> String {
    if ports.is_empty() {
        return "none".into();
    }
    ports
        .iter()
        .map(|p| format!("{} ({})", p.name, p.ty))
        .collect::<Vec<_>>()
        .join(", ")
}

fn check_source(
    g: &Graph,
    id: &str,
    port: &str,
    source: &str,
    want: MsgType,
) -> Result<(), String> {
    let Some((node, output)) = source.split_once('/') else {
        return Err(format!(
            "input `{port}` of `{id}` is `{source}`; write it as `node/output`"
        ));
    };
    if node == EXTERNAL {
        return if valid_name(output) {
            Ok(())
        } else {
            Err(format!(
                "external input name `{output}` must be lowercase letters, digits, '-' or '_'"
            ))
        };
    }
    let Some(up) = g.nodes.iter().find(|n| n.id == node) else {
        let ids: Vec<_> = g.nodes.iter().map(|n| n.id.as_str()).collect();
        return Err(format!(
            "input `{port}` of `{id}` names node `{node}`, which is not in the graph; nodes: {}",
            ids.join(", ")
        ));
    };
    if !up.outputs.iter().any(|o| o == output) {
        return Err(format!(
            "input `{port}` of `{id}` names `{source}`, but `{node}` declares no output `{output}`; its outputs: {}",
            if up.outputs.is_empty() { "none".to_string() } else { up.outputs.join(", ") }
        ));
    }
    if let Some(have) = g.catalog.kind(&up.operator).and_then(|k| k.output(output)) {
        if have != want {
            return Err(format!(
                "type mismatch: input `{port}` of `{id}` takes {want}, but `{source}` carries {have}"
            ));
        }
    }
    Ok(())
}

impl Graph {
    /// Checks node `id` against `kind`, which implements it: how a node process checks
    /// itself, whatever kind the catalog of its launcher calls it.
    pub fn check_node(&self, id: &str, kind: &OperatorKind) -> Result<(), String> {
        let n = self
            .node(id)
            .ok_or_else(|| format!("node `{id}` is not in the graph"))?;
        let problems: Vec<String> = check_node(self, id, n, kind)
            .into_iter()
            .map(|(_, m)| m)
            .collect();
        if problems.is_empty() {
            Ok(())
        } else {
            Err(problems.join("; "))
        }
    }

    pub fn node(&self, id: &str) -> Option<&NodeSpec> {
        self.nodes.iter().find(|n| n.id == id)
    }

    /// `dressflow/<graph>`: the prefix of every key of this graph.
    pub fn prefix(&self) -> String {
        keys::prefix(&self.graph)
    }

    /// `dressflow/<graph>/<node>/<output>`.
    pub fn key(&self, node: &str, output: &str) -> String {
        keys::data(&self.graph, node, output)
    }

    /// The kind of a node, when the catalog knows it (always, for a complete catalog).
    pub fn kind_of(&self, node: &NodeSpec) -> Option<&'static OperatorKind> {
        self.catalog.kind(&node.operator)
    }

    /// The message type carried by `node/output` (external keys take the consumer's type).
    pub fn output_type(&self, node: &str, output: &str) -> Option<MsgType> {
        self.kind_of(self.node(node)?)?.output(output)
    }

    /// The machine a node runs on ([`LOCAL_MACHINE`] when it names none).
    pub fn machine_of<'a>(&self, node: &'a NodeSpec) -> &'a str {
        node.machine.as_deref().unwrap_or(LOCAL_MACHINE)
    }

    /// Every machine a node runs on, sorted.
    pub fn machines(&self) -> Vec<&str> {
        let set: std::collections::BTreeSet<&str> =
            self.nodes.iter().map(|n| self.machine_of(n)).collect();
        set.into_iter().collect()
    }

    /// Whether a swap on `machine` may run `program` with `--exec`.
    pub fn allows_exec(&self, machine: &str, program: &Path) -> bool {
        self.machines
            .get(machine)
            .is_some_and(|m| m.allow_exec.iter().any(|p| p == program))
    }

    /// The nodes a launcher with `--machine NAME` starts (all, when no machine is named).
    pub fn nodes_for(&self, machine: Option<&str>) -> Vec<&NodeSpec> {
        self.nodes
            .iter()
            .filter(|n| match machine {
                None => true,
                Some(m) => n.machine.as_deref() == Some(m),
            })
            .collect()
    }
}

impl NodeSpec {
    /// This node's typed params.
    pub fn params<P: Params>(&self) -> Result<P, ParamError> {
        operator::parse_params(&self.params)
    }
}
