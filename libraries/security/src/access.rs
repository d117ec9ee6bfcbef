//! What the security layer needs to know about a graph: who produces and consumes which key,
//! and on which machine each node runs. Kept free of dressflow's own graph type so the policy
//! can be reviewed (and tested) on its own.

use std::collections::{BTreeMap, BTreeSet};

/// The producer name that stands for inputs put by people at the console.
pub const EXTERNAL: &str = "external";
/// The machine name of nodes without a `machine`: the whole graph runs on one computer.
pub const LOCAL_MACHINE: &str = "local";
/// The certificate common name of the console person.
pub const OPERATOR: &str = "operator";
/// Prefix of launcher common names; `@` is not allowed in node ids, so they cannot collide.
pub const LAUNCHER_PREFIX: &str = "launcher@";

/// One output of a node, or one external input when `node` is [`EXTERNAL`].
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Port {
    pub node: String,
    pub output: String,
}

impl Port {
    pub fn new(node: impl Into<String>, output: impl Into<String>) -> Self {
        Self {
            node: node.into(),
            output: output.into(),
        }
    }
}

/// One node of the graph as far as access rights go.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeAccess {
    pub id: String,
    /// `None` runs the node on the [`LOCAL_MACHINE`].
    pub machine: Option<String>,
    pub outputs: Vec<String>,
    pub inputs: Vec<Port>,
    /// Subscribes to every data key (the recorder).
    pub records_all: bool,
}

impl NodeAccess {
    /// The machine the node runs on, [`LOCAL_MACHINE`] when none is named.
    pub fn machine(&self) -> &str {
        self.machine.as_deref().unwrap_or(LOCAL_MACHINE)
    }
}

/// Extra put rights of one machine's launcher: in replay it puts recorded samples on the
/// source nodes' output keys.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LauncherPut {
    /// Machine name as in [`GraphAccess::machines`] ([`LOCAL_MACHINE`] for none).
    pub machine: String,
    pub ports: Vec<Port>,
}

/// The graph's producers, consumers and machines: input of [`crate::policy()`] and
/// [`crate::init_keys`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GraphAccess {
    pub graph: String,
    pub nodes: Vec<NodeAccess>,
    pub launcher_puts: Vec<LauncherPut>,
}

/// Who a certificate stands for.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Principal {
    Node(String),
    /// The launcher of a machine (it also publishes the clock and replays).
    Launcher(String),
    /// The console person.
    Operator,
}

impl Principal {
    /// The certificate common name, which is also the ACL subject id.
    pub fn common_name(&self) -> String {
        match self {
            Principal::Node(id) => id.clone(),
            Principal::Launcher(machine) => format!("{LAUNCHER_PREFIX}{machine}"),
            Principal::Operator => OPERATOR.to_string(),
        }
    }
}

/// A graph description that cannot be turned into keys or a policy.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum AccessError {
    #[error("graph name `{0}` is not usable in keys: use letters, digits, `-` and `_`, not starting with `_`")]
    BadGraphName(String),
    #[error(
        "node id `{0}` is not usable in a certificate: use lower-case letters, digits and `-`"
    )]
    BadNodeId(String),
    #[error("node id `{0}` is reserved (`{OPERATOR}` is the console, `{EXTERNAL}` its inputs): rename the node")]
    ReservedNodeId(String),
    #[error("node `{0}` is declared twice: give each node its own id")]
    DuplicateNode(String),
    #[error("machine `{machine}` of node `{node}` is not a host name: use lower-case letters, digits and `-`")]
    BadMachine { node: String, machine: String },
    #[error("machine name `{0}` is reserved for the key folders `ca/` and `operator/`: rename the machine")]
    ReservedMachine(String),
    #[error("output `{output}` of node `{node}` is not usable in a key: use letters, digits, `-` and `_`, not starting with `_`")]
    BadOutput { node: String, output: String },
    #[error("node `{node}` reads `{port}`, but no node `{producer}` exists: fix the input or add the node")]
    UnknownProducer {
        node: String,
        port: String,
        producer: String,
    },
    #[error("node `{node}` reads `{port}`, but `{producer}` has no output `{output}`: fix the input or declare the output")]
    UnknownOutput {
        node: String,
        port: String,
        producer: String,
        output: String,
    },
    #[error("launcher puts are given for machine `{0}`, on which no node runs: use a machine of the graph")]
    UnknownLauncherMachine(String),
    #[error("the launcher of `{machine}` may put on `{port}`, which no node produces: name a node output")]
    UnknownLauncherPort { machine: String, port: String },
}

/// Node ids and machine names end up in certificate CNs, SAN DNS names and folder names.
fn is_dns_label(s: &str) -> bool {
    !s.is_empty()
        && s.len() <= 63
        && !s.starts_with('-')
        && s.bytes()
            .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-')
}

/// Key chunks must not hold wildcards or `/`, and a leading `_` marks control keys.
fn is_key_chunk(s: &str) -> bool {
    !s.is_empty()
        && !s.starts_with('_')
        && s.bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
}

impl GraphAccess {
    /// The zenoh key prefix of the graph.
    pub fn prefix(&self) -> String {
        format!("dressflow/{}", self.graph)
    }

    /// Every machine a node runs on, sorted, [`LOCAL_MACHINE`] for nodes without one.
    pub fn machines(&self) -> Vec<String> {
        let set: BTreeSet<&str> = self.nodes.iter().map(NodeAccess::machine).collect();
        set.into_iter().map(str::to_string).collect()
    }

    /// Every certificate holder: nodes (in order), launchers (by machine), the operator.
    pub fn principals(&self) -> Vec<Principal> {
        self.nodes
            .iter()
            .map(|n| Principal::Node(n.id.clone()))
            .chain(self.machines().into_iter().map(Principal::Launcher))
            .chain([Principal::Operator])
            .collect()
    }

    /// Checks the names and references that keys and the policy rely on.
    pub fn validate(&self) -> Result<(), AccessError> {
        if !is_key_chunk(&self.graph) {
            return Err(AccessError::BadGraphName(self.graph.clone()));
        }
        let mut outputs: BTreeMap<&str, BTreeSet<&str>> = BTreeMap::new();
        for n in &self.nodes {
            if !is_dns_label(&n.id) {
                return Err(AccessError::BadNodeId(n.id.clone()));
            }
            if n.id == OPERATOR || n.id == EXTERNAL {
                return Err(AccessError::ReservedNodeId(n.id.clone()));
            }
            let machine = n.machine();
            if !is_dns_label(machine) {
                return Err(AccessError::BadMachine {
                    node: n.id.clone(),
                    machine: machine.to_string(),
                });
            }
            if machine == "ca" || machine == OPERATOR {
                return Err(AccessError::ReservedMachine(machine.to_string()));
            }
            for o in &n.outputs {
                if !is_key_chunk(o) {
                    return Err(AccessError::BadOutput {
                        node: n.id.clone(),
                        output: o.clone(),
                    });
                }
            }
            if outputs
                .insert(&n.id, n.outputs.iter().map(String::as_str).collect())
                .is_some()
            {
                return Err(AccessError::DuplicateNode(n.id.clone()));
            }
        }
        let check = |node: &str, p: &Port, external_ok: bool| {
            let port = format!("{}/{}", p.node, p.output);
            if p.node == EXTERNAL && external_ok {
                return if is_key_chunk(&p.output) {
                    Ok(())
                } else {
                    Err(AccessError::BadOutput {
                        node: EXTERNAL.to_string(),
                        output: p.output.clone(),
                    })
                };
            }
            match outputs.get(p.node.as_str()) {
                None => Err(AccessError::UnknownProducer {
                    node: node.to_string(),
                    port,
                    producer: p.node.clone(),
                }),
                Some(outs) if !outs.contains(p.output.as_str()) => {
                    Err(AccessError::UnknownOutput {
                        node: node.to_string(),
                        port,
                        producer: p.node.clone(),
                        output: p.output.clone(),
                    })
                }
                Some(_) => Ok(()),
            }
        };
        for n in &self.nodes {
            for p in &n.inputs {
                check(&n.id, p, true)?;
            }
        }
        let machines = self.machines();
        for lp in &self.launcher_puts {
            if !machines.contains(&lp.machine) {
                return Err(AccessError::UnknownLauncherMachine(lp.machine.clone()));
            }
            for p in &lp.ports {
                check(&lp.machine, p, false).map_err(|_| AccessError::UnknownLauncherPort {
                    machine: lp.machine.clone(),
                    port: format!("{}/{}", p.node, p.output),
                })?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::node;

    #[test]
    fn names_that_would_break_keys_or_cns_are_refused() {
        let ok = GraphAccess {
            graph: "g".into(),
            nodes: vec![
                node("a", None, &["out"], &[("external", "control")]),
                node("b", None, &[], &[("a", "out")]),
            ],
            launcher_puts: vec![LauncherPut {
                machine: LOCAL_MACHINE.into(),
                ports: vec![Port::new("a", "out")],
            }],
        };
        assert_eq!(ok.validate(), Ok(()));
        let with = |f: &dyn Fn(&mut GraphAccess)| {
            let mut g = ok.clone();
            f(&mut g);
            g.validate().unwrap_err()
        };
        assert!(matches!(
            with(&|g| g.graph = "a/*".into()),
            AccessError::BadGraphName(_)
        ));
        assert!(matches!(
            with(&|g| g.nodes[0].id = "A.b".into()),
            AccessError::BadNodeId(_)
        ));
        assert!(matches!(
            with(&|g| g.nodes[0].id = "operator".into()),
            AccessError::ReservedNodeId(_)
        ));
        assert!(matches!(
            with(&|g| g.nodes[1].id = "a".into()),
            AccessError::DuplicateNode(_)
        ));
        assert!(matches!(
            with(&|g| g.nodes[0].machine = Some("ca".into())),
            AccessError::ReservedMachine(_)
        ));
        assert!(matches!(
            with(&|g| g.nodes[0].outputs = vec!["_ack".into()]),
            AccessError::BadOutput { .. }
        ));
        assert!(matches!(
            with(&|g| g.nodes[1].inputs = vec![Port::new("c", "out")]),
            AccessError::UnknownProducer { .. }
        ));
        assert!(matches!(
            with(&|g| g.nodes[1].inputs = vec![Port::new("a", "x")]),
            AccessError::UnknownOutput { .. }
        ));
        assert!(matches!(
            with(&|g| g.launcher_puts[0].machine = "pi".into()),
            AccessError::UnknownLauncherMachine(_)
        ));
        assert!(matches!(
            with(&|g| g.launcher_puts[0].ports = vec![Port::new("external", "control")]),
            AccessError::UnknownLauncherPort { .. }
        ));
    }
}
