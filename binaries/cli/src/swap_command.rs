//! `swap` and `bench swap`: replacing one running node, and what that costs the safety gate.
use anyhow::{bail, Context as _};
use clap::Args;
use dressing::catalog::CATALOG;
use graph::LoadedGraph;
use launch::swap::{self, SwapRequest};
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct SwapArgs {
    /// The node to replace.
    pub node: String,
    /// Run this operator kind instead (its ports must fit the node's inputs and outputs).
    #[arg(long, conflicts_with = "exec")]
    pub operator: Option<String>,
    /// Run this command instead of the kind's binary (like `exec:` in the graph).
    #[arg(long)]
    pub exec: Option<String>,
    /// YAML file with the new instance's params; they replace the node's `params` whole.
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Graph file (default ./dataflow.yaml, else the embedded default).
    #[arg(long)]
    pub graph: Option<PathBuf>,
    /// Seconds the new instance may take to become ready before the swap is abandoned.
    #[arg(long, default_value_t = swap::DEFAULT_TIMEOUT.as_secs_f64())]
    pub timeout: f64,
    /// Print the outcome as JSON.
    #[arg(long)]
    pub json: bool,
}

pub fn swap(a: SwapArgs) -> anyhow::Result<()> {
    let g = LoadedGraph::load_default(a.graph.as_deref(), CATALOG)?;
    if !(a.timeout.is_finite() && a.timeout > 0.0) {
        bail!(
            "--timeout must be a positive number of seconds, got {}",
            a.timeout
        );
    }
    let params = match &a.params {
        Some(file) => Some(read_params(file)?),
        None => None,
    };
    let req = SwapRequest {
        node: a.node.clone(),
        operator: a.operator.clone(),
        exec: a.exec.as_deref().map(absolute_program),
        params,
        timeout_ms: (a.timeout * 1e3) as u64,
    };
    // Refuse a bad request here, naming the files, before any launcher is bothered.
    swap::apply(&g.graph, &req).with_context(|| match &a.params {
        Some(f) => format!("with params from {}", f.display()),
        None => format!("in {}", g.path.display()),
    })?;
    let session = crate::graph_commands::console_session(&g)?;
    let rt = tokio::runtime::Runtime::new()?;
    let outcome = rt.block_on(swap::request(&session, &g.graph, &req))?;
    if a.json {
        println!("{}", serde_json::to_string(&outcome)?);
    } else {
        println!(
            "swapped `{}` on launcher `{}`: generation {} -> {} (instance {:016x}); ready after {:.0} ms, old instance gone after {:.0} ms",
            outcome.node,
            outcome.launcher,
            outcome.old_generation,
            outcome.new_generation,
            outcome.new_instance,
            outcome.ready_ms,
            outcome.duration_ms
        );
    }
    Ok(())
}

/// A params file: a YAML mapping, sent as JSON.
fn read_params(file: &Path) -> anyhow::Result<serde_json::Value> {
    let text = std::fs::read_to_string(file)
        .with_context(|| format!("cannot read the params file {}", file.display()))?;
    let yaml: serde_yaml::Value =
        serde_yaml::from_str(&text).with_context(|| format!("{} is not YAML", file.display()))?;
    if !(yaml.is_mapping() || yaml.is_null()) {
        bail!(
            "{} must hold a mapping of params (e.g. `method: nn`)",
            file.display()
        );
    }
    serde_json::to_value(&yaml)
        .with_context(|| format!("{}: params must have string keys", file.display()))
}

/// The launcher may run elsewhere in the file system: a relative program path that exists
/// here is made absolute.
fn absolute_program(exec: &str) -> String {
    let mut parts = exec.splitn(2, char::is_whitespace);
    let program = parts.next().unwrap_or_default();
    let rest = parts.next().map(|r| format!(" {r}")).unwrap_or_default();
    match std::fs::canonicalize(program) {
        Ok(p) if program.contains('/') => format!("{}{rest}", p.display()),
        _ => exec.to_string(),
    }
}
