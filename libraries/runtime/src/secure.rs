//! How a process of the graph proves who it is and which policy its sessions enforce: the
//! graph's keys folder (created on first use where a launch runs the whole graph) and the
//! access policy derived from the graph's declared producers and consumers.
use graph::{Graph, LoadedGraph, SecurityMode, LOCAL_MACHINE};
use security::{
    GraphAccess, Identity, KeyError, KeyStore, LauncherPut, NodeAccess, Port, Principal,
};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// How a session's links are made.
#[derive(Clone, Debug)]
pub enum Transport {
    /// Plain TCP (`security: off`, loopback only).
    Plain,
    /// QUIC (TLS 1.3) presenting `identity`, enforcing `policy` on every link.
    Authenticated {
        identity: Identity,
        policy: Arc<Value>,
    },
}

impl Transport {
    /// The zenoh link protocol.
    pub fn protocol(&self) -> &'static str {
        match self {
            Transport::Plain => "tcp",
            Transport::Authenticated { .. } => security::PROTOCOL,
        }
    }
}

/// Why a process cannot get its identity or policy.
#[derive(Debug, thiserror::Error)]
pub enum SecureError {
    #[error("the graph cannot be secured: {0}")]
    Access(#[from] security::AccessError),
    #[error("keys of graph `{graph}` in {dir}: {source}")]
    Keys {
        graph: String,
        dir: PathBuf,
        source: Box<KeyError>,
    },
    #[error("no keys of graph `{graph}` for machine `{machine}` in {dir}: run `dressflow keys init {graph_file}` on one machine, then copy its `{machine}/` folder to {dir}/ on this one (a launch of the whole graph creates them itself)")]
    NoKeys {
        graph: String,
        machine: String,
        dir: PathBuf,
        graph_file: String,
    },
    #[error("cannot read the access policy {path}: {reason}; the launcher writes it for its nodes, start the node through `dressflow launch`")]
    Policy { path: PathBuf, reason: String },
    #[error("the graph's security is on, but this node was given no keys (`--keys`) and policy (`--policy`): start it through `dressflow launch`, which hands each node its own")]
    NodeWithoutKeys,
}

/// The keys and policy of a graph, as a launcher or the console uses them.
pub struct GraphSecurity {
    graph: String,
    store: KeyStore,
    policy: Arc<Value>,
}

impl GraphSecurity {
    /// The transport of a session presenting `who`'s certificate.
    pub fn transport(&self, who: &Principal) -> Result<Transport, SecureError> {
        let identity = self
            .store
            .identity(who)
            .map_err(|source| SecureError::Keys {
                graph: self.graph.clone(),
                dir: self.store.dir().to_path_buf(),
                source: Box::new(source),
            })?;
        Ok(Transport::Authenticated {
            identity,
            policy: self.policy.clone(),
        })
    }

    /// The folder a machine's launcher hands its nodes.
    pub fn machine_dir(&self, machine: &str) -> PathBuf {
        self.store.machine_dir(machine)
    }

    pub fn policy(&self) -> &Value {
        &self.policy
    }
}

/// The keys and policy of `loaded` (`None` when its security is off). `create` lets missing
/// keys be created: right for a launch that runs every machine of the graph, wrong for one
/// machine of several (its CA would not be the others'), and for the console. The launcher
/// may put on the outputs of the `stand_ins` (nodes a replay plays from a recording).
pub fn prepare(
    loaded: &LoadedGraph,
    machine: Option<&str>,
    create: bool,
    stand_ins: &[String],
) -> Result<Option<GraphSecurity>, SecureError> {
    let g = &loaded.graph;
    if g.security == SecurityMode::Off {
        return Ok(None);
    }
    let access = graph_access(g, stand_ins);
    let policy = security::policy(&access)?;
    let dir = loaded.keys_dir();
    let machine = machine.unwrap_or(LOCAL_MACHINE);
    if !create && !dir.exists() {
        return Err(SecureError::NoKeys {
            graph: g.graph.clone(),
            machine: machine.to_string(),
            dir,
            graph_file: loaded.path.display().to_string(),
        });
    }
    let store = security::ensure_keys(&access, &dir).map_err(|source| SecureError::Keys {
        graph: g.graph.clone(),
        dir: dir.clone(),
        source: Box::new(source),
    })?;
    Ok(Some(GraphSecurity {
        graph: g.graph.clone(),
        store,
        policy: Arc::new(policy),
    }))
}

/// The transport of the person at the console (`echo`, `pub`, `ps`, `swap`): the `operator`
/// certificate of the graph's keys folder, which a launch created or `keys init` wrote.
pub fn console_transport(loaded: &LoadedGraph) -> Result<Transport, SecureError> {
    match prepare(loaded, Some(security::access::OPERATOR), false, &[])? {
        Some(s) => s.transport(&Principal::Operator),
        None => Ok(Transport::Plain),
    }
}

/// A node's transport from what its launcher handed it.
pub fn node_transport(
    g: &Graph,
    node: &str,
    keys: Option<&Path>,
    policy: Option<&Path>,
) -> Result<Transport, SecureError> {
    if g.security == SecurityMode::Off {
        return Ok(Transport::Plain);
    }
    let (Some(folder), Some(policy)) = (keys, policy) else {
        return Err(SecureError::NodeWithoutKeys);
    };
    let identity = Identity::in_folder(folder, &Principal::Node(node.to_string()));
    identity
        .check_present()
        .map_err(|source| SecureError::Keys {
            graph: g.graph.clone(),
            dir: folder.to_path_buf(),
            source: Box::new(source),
        })?;
    let bad = |reason: String| SecureError::Policy {
        path: policy.to_path_buf(),
        reason,
    };
    let text = std::fs::read_to_string(policy).map_err(|e| bad(e.to_string()))?;
    let value: Value = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
    Ok(Transport::Authenticated {
        identity,
        policy: Arc::new(value),
    })
}

/// Who produces and consumes what, as the graph declares it (the graph must have been loaded
/// with every kind, so that recorders are known). The launcher of each `stand_ins` node's
/// machine may also put on that node's outputs: a replay plays them from a recording.
pub fn graph_access(g: &Graph, stand_ins: &[String]) -> GraphAccess {
    let kind = |n: &graph::NodeSpec| g.kind_of(n);
    let nodes = g
        .nodes
        .iter()
        .map(|n| NodeAccess {
            id: n.id.clone(),
            machine: n.machine.clone(),
            outputs: n.outputs.clone(),
            inputs: n
                .inputs
                .values()
                .filter_map(|s| s.split_once('/'))
                .map(|(node, output)| Port::new(node, output))
                .collect(),
            records_all: kind(n).is_some_and(|k| k.traits.records_all),
        })
        .collect();
    let launcher_puts = g
        .nodes
        .iter()
        .filter(|n| stand_ins.contains(&n.id))
        .map(|n| LauncherPut {
            machine: g.machine_of(n).to_string(),
            ports: n.outputs.iter().map(|o| Port::new(&n.id, o)).collect(),
        })
        .collect();
    GraphAccess {
        graph: g.graph.clone(),
        nodes,
        launcher_puts,
    }
}
