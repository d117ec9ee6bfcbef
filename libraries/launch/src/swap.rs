//! Hot-swapping one node of a running graph, make-before-break.
//!
//! The launcher that owns a node performs its swaps (the node's process is its child, on its
//! machine). Each launcher declares a queryable on
//! `dressflow/<graph>/_launcher/<machine or "local">/swap`; `dressflow swap` queries
//! `dressflow/<graph>/_launcher/*/swap` with a JSON [`SwapRequest`], launchers that do not run
//! the node stay silent, and the owner answers with a JSON [`SwapReply`] once the swap is over.
//!
//! A swap starts the new instance as generation (highest generation of the node seen + 1),
//! waits until it is ready ([`Readiness`]), then stops the old one. Consumers drop an older
//! generation's samples once the newer one has spoken, so nobody acts on both; each
//! generation numbers its samples from [`msg::first_seq`], so seqs never repeat.
//! If the new instance exits or is not ready within the timeout it is killed, the old one
//! keeps running, and the reply names the reason.
use crate::{query_node_status, LaunchError, Launched, NodeProcess, TempGraph};
use graph::{keys, Graph, LoadedGraph, NodeSpec, EXTERNAL};
use runtime::status::NodeStatus;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::time::{Duration, Instant};
use tracing::{info, warn};
use zenoh::query::{ConsolidationMode, Query, QueryTarget};

/// How long a new instance may take to become ready, unless the request says otherwise.
pub const DEFAULT_TIMEOUT: Duration = Duration::from_secs(10);

/// What `dressflow swap` asks of the launcher that runs `node`.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct SwapRequest {
    pub node: String,
    /// Run this operator kind instead (its ports must fit the node's wiring).
    #[serde(default)]
    pub operator: Option<String>,
    /// Run this command instead of the kind's binary (like `exec:` in the graph).
    #[serde(default)]
    pub exec: Option<String>,
    /// The new instance's params, replacing the node's whole `params`.
    #[serde(default)]
    pub params: Option<serde_json::Value>,
    /// How long the new instance may take to become ready.
    pub timeout_ms: u64,
}

/// A finished swap.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct SwapOutcome {
    pub node: String,
    /// The launcher that performed it (`local` for a launcher without `--machine`).
    pub launcher: String,
    pub old_generation: u32,
    pub new_generation: u32,
    pub new_instance: u64,
    /// From the request to the new instance being ready.
    pub ready_ms: f64,
    /// From the request to the old instance having exited.
    pub duration_ms: f64,
}

/// The launcher's answer.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(rename_all = "snake_case")]
pub enum SwapReply {
    Done(SwapOutcome),
    Failed(String),
}

#[derive(Debug, thiserror::Error)]
pub enum SwapError {
    #[error("node `{node}` is not in graph `{graph}`; its nodes: {nodes}")]
    UnknownNode {
        node: String,
        graph: String,
        nodes: String,
    },
    #[error("cannot swap `{node}`: {problems}")]
    BadSpec { node: String, problems: String },
    #[error(transparent)]
    Launch(#[from] LaunchError),
    #[error("the new instance of `{node}` (generation {generation}) exited at start ({status}); the old one keeps running. Its last output:\n{tail}")]
    Exited {
        node: String,
        generation: u32,
        status: String,
        tail: String,
    },
    #[error("the new instance of `{node}` (generation {generation}) was not ready within {secs} s ({waiting}); it was stopped and the old one keeps running. Its last output:\n{tail}")]
    NotReady {
        node: String,
        generation: u32,
        secs: f64,
        waiting: String,
        tail: String,
    },
    #[error("no launcher running node `{node}` answered on `{key}`{hint}")]
    NoLauncher {
        node: String,
        key: String,
        hint: String,
    },
    #[error("machine `{machine}` does not allow swap requests to run `{program}`: a swap may start the built-in operators; to allow this program, list its absolute path under `machines: {{{machine}: {{allow_exec: [...]}}}}` in the graph file on that machine")]
    ExecNotAllowed { machine: String, program: String },
    #[error("swap of `{node}` failed: {reason}")]
    Failed { node: String, reason: String },
    #[error("zenoh: {0}")]
    Zenoh(String),
}

/// The graph with `req` applied to its node, validated like a graph file (ports, types,
/// params), with its YAML text for the new instance to read.
pub fn apply(graph: &Graph, req: &SwapRequest) -> Result<LoadedGraph, SwapError> {
    let mut g = graph.clone();
    let Some(spec) = g.nodes.iter_mut().find(|n| n.id == req.node) else {
        return Err(SwapError::UnknownNode {
            node: req.node.clone(),
            graph: graph.graph.clone(),
            nodes: node_list(graph),
        });
    };
    let bad = |problems: String| SwapError::BadSpec {
        node: req.node.clone(),
        problems,
    };
    if let Some(op) = &req.operator {
        spec.operator = op.clone();
        spec.exec = None;
    }
    if let Some(exec) = &req.exec {
        if exec.split_whitespace().next().is_none() {
            return Err(bad("--exec is empty".into()));
        }
        spec.exec = Some(exec.clone());
    }
    if let Some(params) = &req.params {
        spec.params = serde_yaml::to_value(params).map_err(|e| bad(format!("params: {e}")))?;
    }
    let text = serde_yaml::to_string(&g).map_err(|e| bad(e.to_string()))?;
    LoadedGraph::from_text(Path::new("<swapped graph>"), text, graph.catalog).map_err(|e| {
        bad(e
            .problems
            .into_iter()
            .map(|p| p.message)
            .collect::<Vec<_>>()
            .join("; "))
    })
}

fn node_list(g: &Graph) -> String {
    g.nodes
        .iter()
        .map(|n| n.id.as_str())
        .collect::<Vec<_>>()
        .join(", ")
}

impl Launched {
    /// Replaces the running instance of `req.node`, make-before-break. Errors with
    /// [`SwapError::UnknownNode`] when this launcher does not run the node.
    pub async fn swap(
        &mut self,
        req: &SwapRequest,
        launcher: &str,
    ) -> Result<SwapOutcome, SwapError> {
        let started = Instant::now();
        let g = &self.graph.graph;
        let Some(running) = self.instance(&req.node) else {
            return Err(SwapError::UnknownNode {
                node: req.node.clone(),
                graph: g.graph.clone(),
                nodes: self.node_ids().join(", "),
            });
        };
        if let Some(program) = req
            .exec
            .as_deref()
            .and_then(|e| e.split_whitespace().next())
        {
            if !g.allows_exec(launcher, Path::new(program)) {
                return Err(SwapError::ExecNotAllowed {
                    machine: launcher.to_string(),
                    program: program.to_string(),
                });
            }
        }
        let (old_generation, old_pid) = (running.generation, running.child.id());
        // Swaps apply to what runs now, so a second swap keeps the first one's changes.
        let mut current = g.clone();
        if let Some(spec) = current.nodes.iter_mut().find(|n| n.id == req.node) {
            *spec = running.spec.clone();
        }
        let swapped = apply(&current, req)?;
        let spec = swapped
            .graph
            .node(&req.node)
            .cloned()
            .expect("apply keeps the node");
        let seen = query_node_status(&self.session, &g.graph, &req.node, STATUS_TIMEOUT).await;
        let generation = seen
            .iter()
            .map(|s| s.generation)
            .chain([old_generation])
            .max()
            .unwrap_or(0)
            + 1;
        let own_graph = if g.node(&req.node) == Some(&spec) {
            None
        } else {
            let name = format!("{}-{}-g{generation}", g.graph, req.node);
            Some(TempGraph::write(&name, &swapped.text)?)
        };
        info!(node = %req.node, generation, "starting the new instance");
        let mut new = self.spawn_instance(&spec, own_graph, generation)?;
        let timeout = Duration::from_millis(req.timeout_ms);
        let ready = Readiness {
            session: &self.session,
            graph: g,
            spec: &spec,
            generation,
            old_pid,
        };
        let new_instance = match ready.wait(&mut new, timeout).await {
            Ok(instance) => instance,
            Err(e) => {
                warn!(node = %req.node, generation, "swap failed: {e}");
                let _ = new.child.kill().await;
                return Err(e);
            }
        };
        let ready_ms = ms(started.elapsed());
        let mut old = self.replace_instance(new);
        old.terminate();
        old.reap(tokio::time::Instant::now() + crate::STOP_GRACE)
            .await;
        let duration_ms = ms(started.elapsed());
        info!(node = %req.node, old_generation, generation, ready_ms, duration_ms, "swapped");
        Ok(SwapOutcome {
            node: req.node.clone(),
            launcher: launcher.to_string(),
            old_generation,
            new_generation: generation,
            new_instance,
            ready_ms,
            duration_ms,
        })
    }
}

/// The new instance's last lines of output, for the reply.
fn output_of(new: &NodeProcess) -> String {
    match new.tail() {
        t if t.trim().is_empty() => "(it printed nothing)".into(),
        t => t,
    }
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

const STATUS_TIMEOUT: Duration = Duration::from_millis(500);

/// When a new instance counts as ready: live, linked to at least as many peers as the old
/// instance, holding at least one sample on every input port whose producer is live, and (a
/// node that sees every key, the recorder) having observed every source the old instance
/// still observes, so nothing reaches only the instance about to stop.
struct Readiness<'a> {
    session: &'a zenoh::Session,
    graph: &'a Graph,
    spec: &'a NodeSpec,
    generation: u32,
    old_pid: Option<u32>,
}

impl Readiness<'_> {
    /// Polls until ready; returns the new instance id.
    async fn wait(&self, new: &mut NodeProcess, timeout: Duration) -> Result<u64, SwapError> {
        let node = &self.spec.id;
        let deadline = Instant::now() + timeout;
        // What the old instance had observed when the new one started.
        let mut observed_before = None;
        loop {
            if let Ok(Some(status)) = new.child.try_wait() {
                // Give the output readers a moment to collect the reason.
                tokio::time::sleep(Duration::from_millis(100)).await;
                return Err(SwapError::Exited {
                    node: node.clone(),
                    generation: self.generation,
                    status: status.to_string(),
                    tail: output_of(new),
                });
            }
            let waiting = match self.check(new.child.id(), &mut observed_before).await {
                Ok(instance) => return Ok(instance),
                Err(waiting) => waiting,
            };
            if Instant::now() > deadline {
                return Err(SwapError::NotReady {
                    node: node.clone(),
                    generation: self.generation,
                    secs: timeout.as_secs_f64(),
                    waiting,
                    tail: output_of(new),
                });
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    /// The new instance's id if it is ready, else what it still waits for.
    async fn check(
        &self,
        pid: Option<u32>,
        observed_before: &mut Option<BTreeMap<String, u64>>,
    ) -> Result<u64, String> {
        let g = self.graph;
        let node = &self.spec.id;
        let statuses = query_node_status(self.session, &g.graph, node, STATUS_TIMEOUT).await;
        let mine = |pid: Option<u32>| move |s: &&NodeStatus| Some(s.pid) == pid;
        let old = statuses.iter().find(mine(self.old_pid));
        if observed_before.is_none() {
            *observed_before = old.map(|o| o.observed.clone());
        }
        let Some(new) = statuses.iter().find(mine(pid)) else {
            return Err("it does not answer status queries yet".into());
        };
        let live = self.live_nodes().await;
        if !live.contains(&(node.clone(), new.instance)) {
            return Err("its liveliness token is not visible yet".into());
        }
        if let Some(old) = old {
            if new.peers < old.peers {
                return Err(format!(
                    "linked to {} peers, the old instance to {}",
                    new.peers, old.peers
                ));
            }
            let before = observed_before.as_ref();
            let still_observed = old.observed.iter().filter(|(source, &n)| {
                before
                    .and_then(|b| b.get(*source))
                    .is_none_or(|&was| n > was)
            });
            for (source, _) in still_observed {
                if !new.observed.contains_key(source) {
                    return Err(format!("no sample observed yet from `{source}`"));
                }
            }
        }
        for (port, source) in &self.spec.inputs {
            let Some((up, _)) = source.split_once('/') else {
                continue;
            };
            let producer_live = up != EXTERNAL && live.iter().any(|(n, _)| n == up);
            let received = new.inputs.get(port).map_or(0, |c| c.received);
            if producer_live && received == 0 {
                return Err(format!(
                    "no sample yet on input `{port}` from `{source}`, whose producer is live"
                ));
            }
        }
        Ok(new.instance)
    }

    /// (node, instance) of every live token of the graph.
    async fn live_nodes(&self) -> BTreeSet<(String, u64)> {
        let mut out = BTreeSet::new();
        let Ok(replies) = self
            .session
            .liveliness()
            .get(keys::live_all(self.graph))
            .timeout(STATUS_TIMEOUT)
            .await
        else {
            return out;
        };
        while let Ok(reply) = replies.recv_async().await {
            if let Some(live) = reply
                .result()
                .ok()
                .and_then(|s| keys::parse_live(s.key_expr().as_str()))
            {
                out.insert(live);
            }
        }
        out
    }
}

/// The launcher's end of swaps: requests arrive on its queryable and are served one at a time
/// by [`SwapService::serve`] from the launcher's run loop.
pub struct SwapService {
    name: String,
    key: String,
    queries: tokio::sync::mpsc::UnboundedReceiver<Query>,
    _queryable: zenoh::query::Queryable<()>,
}

impl SwapService {
    /// Declares the swap queryable of the launcher.
    pub async fn declare(launched: &Launched) -> Result<SwapService, SwapError> {
        let name = launched.machine().to_string();
        let key = keys::launcher_swap(&launched.graph.graph, &name);
        let (tx, queries) = tokio::sync::mpsc::unbounded_channel();
        let queryable = launched
            .session
            .declare_queryable(key.clone())
            .callback(move |q| {
                let _ = tx.send(q);
            })
            .await
            .map_err(|e| SwapError::Zenoh(format!("cannot declare `{key}`: {e}")))?;
        Ok(SwapService {
            name,
            key,
            queries,
            _queryable: queryable,
        })
    }

    /// The next swap request (never returns while none comes).
    pub async fn next(&mut self) -> Query {
        match self.queries.recv().await {
            Some(q) => q,
            None => std::future::pending().await,
        }
    }

    /// Performs the requested swap if this launcher runs the node, and replies; stays silent
    /// (other launchers may run it) otherwise.
    pub async fn serve(&self, launched: &mut Launched, query: Query) {
        let request = query
            .payload()
            .map(|p| p.to_bytes().to_vec())
            .unwrap_or_default();
        let reply = match serde_json::from_slice::<SwapRequest>(&request) {
            Err(e) => SwapReply::Failed(format!("not a swap request: {e}")),
            Ok(req) if !launched.node_ids().contains(&req.node) => return,
            Ok(req) => match launched.swap(&req, &self.name).await {
                Ok(outcome) => SwapReply::Done(outcome),
                Err(e) => SwapReply::Failed(e.to_string()),
            },
        };
        let doc = serde_json::to_vec(&reply).unwrap_or_default();
        if let Err(e) = query.reply(self.key.clone(), doc).await {
            warn!("cannot answer the swap request: {e}");
        }
    }
}

/// Asks the launcher that runs `req.node` to swap it, and waits for the outcome. Retries for
/// a few seconds while no launcher running the node is reachable (links still being set up).
pub async fn request(
    session: &zenoh::Session,
    graph: &Graph,
    req: &SwapRequest,
) -> Result<SwapOutcome, SwapError> {
    let key = keys::launcher_swap_all(graph);
    let payload = serde_json::to_vec(req).map_err(|e| SwapError::Zenoh(e.to_string()))?;
    // Starting the new instance, its readiness, then up to 5 s for the old one to stop.
    let answer_within = Duration::from_millis(req.timeout_ms) + Duration::from_secs(20);
    let link_deadline = Instant::now() + Duration::from_secs(5);
    loop {
        let replies = session
            .get(key.clone())
            .payload(payload.clone())
            .target(QueryTarget::All)
            .consolidation(ConsolidationMode::None)
            .timeout(answer_within)
            .await
            .map_err(|e| SwapError::Zenoh(e.to_string()))?;
        if let Ok(reply) = replies.recv_async().await {
            let failed = |reason: String| SwapError::Failed {
                node: req.node.clone(),
                reason,
            };
            let sample = reply.result().map_err(|e| failed(format!("{e:?}")))?;
            return match serde_json::from_slice::<SwapReply>(&sample.payload().to_bytes()) {
                Ok(SwapReply::Done(outcome)) => Ok(outcome),
                Ok(SwapReply::Failed(reason)) => Err(failed(reason)),
                Err(e) => Err(failed(format!("unreadable answer from the launcher: {e}"))),
            };
        }
        if Instant::now() > link_deadline {
            let hint = match graph.node(&req.node).and_then(|n| n.machine.as_deref()) {
                Some(m) => format!(
                    "; node `{}` is placed on machine `{m}`: is `dressflow launch --machine {m}` (or a launch without --machine) running there, with endpoints {:?}?",
                    req.node, graph.zenoh.listen
                ),
                None => format!(
                    "; is `dressflow launch` running, with endpoints {:?}?",
                    graph.zenoh.listen
                ),
            };
            return Err(SwapError::NoLauncher {
                node: req.node.clone(),
                key,
                hint,
            });
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn graph() -> LoadedGraph {
        LoadedGraph::load_default(None, dressing::catalog::CATALOG).expect("default graph")
    }

    fn request(node: &str) -> SwapRequest {
        SwapRequest {
            node: node.into(),
            operator: None,
            exec: None,
            params: None,
            timeout_ms: 1000,
        }
    }

    #[test]
    fn params_replace_the_nodes_params_and_are_validated() {
        let g = graph();
        let mut req = request("mrd-inferencer");
        req.params = Some(serde_json::json!({"model": "models/demo.mrd", "method": "nn"}));
        let swapped = apply(&g.graph, &req).expect("valid swap");
        let spec = swapped.graph.node("mrd-inferencer").unwrap();
        assert_eq!(spec.params["method"], serde_yaml::Value::from("nn"));
        req.params = Some(serde_json::json!({"method": "fastest"}));
        let err = apply(&g.graph, &req).unwrap_err().to_string();
        assert!(
            err.contains("`method`") && err.contains("mrd-inferencer"),
            "{err}"
        );
    }

    #[test]
    fn an_operator_whose_ports_do_not_fit_is_refused() {
        let mut req = request("preprocessor");
        req.operator = Some("whill-bridge".into());
        let err = apply(&graph().graph, &req).unwrap_err().to_string();
        assert!(err.contains("has no input `joints`"), "{err}");
    }

    #[test]
    fn an_unknown_node_is_named_with_the_graphs_nodes() {
        let err = apply(&graph().graph, &request("gate"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("`gate`") && err.contains("safety-gate"),
            "{err}"
        );
    }
}
