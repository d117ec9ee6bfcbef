//! `keys init` and `policy`: the graph's identities and the access policy derived from it.
use anyhow::Context as _;
use clap::{Args, Subcommand};
use dressing::catalog::CATALOG;
use graph::{Graph, LoadedGraph};
use security::{GraphAccess, LauncherPut, NodeAccess, Port};
use std::path::PathBuf;

#[derive(Subcommand)]
pub enum KeysCommand {
    /// Create a CA for the graph and one certificate per node, launcher and the console
    /// (`operator`), in one folder per machine holding only what that machine needs.
    Init(KeysInitArgs),
}

#[derive(Args)]
pub struct KeysInitArgs {
    /// Graph file (default ./dataflow.yaml, else the embedded default).
    pub graph: Option<PathBuf>,
    /// Folder to write into: `ca/` (keep it offline), `<machine>/`, `operator/`.
    #[arg(long)]
    pub out: PathBuf,
    /// Replace existing keys (a new CA: every machine needs its folder again).
    #[arg(long)]
    pub force: bool,
}

#[derive(Args)]
pub struct PolicyArgs {
    /// Graph file (default ./dataflow.yaml, else the embedded default).
    pub graph: Option<PathBuf>,
}

pub fn keys(command: KeysCommand) -> anyhow::Result<()> {
    let KeysCommand::Init(a) = command;
    let g = LoadedGraph::load_default(a.graph.as_deref(), CATALOG)?;
    let store = security::init_keys(&access(&g.graph), &a.out, a.force)
        .with_context(|| format!("creating the keys of `{}`", g.graph.graph))?;
    println!(
        "keys of graph `{}` written to {}: copy each machine's folder to that machine only",
        g.graph.graph,
        store.dir().display()
    );
    Ok(())
}

pub fn policy(a: PolicyArgs) -> anyhow::Result<()> {
    let g = LoadedGraph::load_default(a.graph.as_deref(), CATALOG)?;
    println!("{}", security::policy_json5_pretty(&access(&g.graph))?);
    Ok(())
}

/// Who produces and consumes what, as the graph declares it. The launcher of a device
/// node's machine may also put on that node's outputs: a replay plays them from a recording.
fn access(g: &Graph) -> GraphAccess {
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
        .filter(|n| kind(n).is_some_and(|k| k.traits.device))
        .map(|n| LauncherPut {
            machine: n
                .machine
                .clone()
                .unwrap_or_else(|| security::access::LOCAL_MACHINE.into()),
            ports: n.outputs.iter().map(|o| Port::new(&n.id, o)).collect(),
        })
        .collect();
    GraphAccess {
        graph: g.graph.clone(),
        nodes,
        launcher_puts,
    }
}
