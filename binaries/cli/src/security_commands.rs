//! `keys init` and `policy`: the graph's identities and the access policy derived from it.
use anyhow::Context as _;
use clap::{Args, Subcommand};
use dressing::catalog::CATALOG;
use graph::LoadedGraph;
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
    /// Folder to write into: `ca/` (keep it offline), `<machine>/`, `operator/`. Default: the
    /// graph's `keys_dir` (`.dressflow/keys/<graph>` beside the graph file), where `launch`
    /// looks.
    #[arg(long)]
    pub out: Option<PathBuf>,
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
    let out = a.out.unwrap_or_else(|| g.keys_dir());
    let store = security::init_keys(&runtime::secure::graph_access(&g.graph, &[]), &out, a.force)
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
    println!(
        "{}",
        security::policy_json5_pretty(&runtime::secure::graph_access(&g.graph, &[]))?
    );
    Ok(())
}
