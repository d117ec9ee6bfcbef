//! `dressflow view`: a live view in Foxglove. Every data key of a running graph is served over
//! the Foxglove WebSocket protocol as one channel, its messages as `Sample::to_json` under the
//! jsonschema that `dressflow export` writes, so Foxglove plots a live graph as it plots an
//! exported recording. `dressflow replay --view PORT` serves a replay's keys with the same
//! [`Server`], from inside the replay (whose graph listens on a private port).
use crate::graph_commands::console_session;
use anyhow::Context as _;
use clap::Args;
use dressing::catalog::CATALOG;
use foxglove::{Context, PartialMetadata, RawChannel, Schema, WebSocketServerHandle};
use graph::{keys, Graph, LoadedGraph, EXTERNAL};
use msg::{Body, MsgType, Sample};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use zenoh::Wait;

/// Foxglove's own default port, which its "Open connection" dialog proposes.
pub const DEFAULT_PORT: u16 = 8765;

#[derive(Args)]
pub struct ViewArgs {
    /// Graph file (default ./dataflow.yaml, else the embedded default).
    #[arg(long)]
    pub graph: Option<PathBuf>,
    /// Port of the Foxglove WebSocket server.
    #[arg(long, default_value_t = DEFAULT_PORT)]
    pub port: u16,
    /// Address to listen on. Loopback by default: the view has no access control of its own,
    /// and anyone who reaches it reads every key the console may read.
    #[arg(long, default_value = "127.0.0.1")]
    pub host: String,
}

pub fn view(a: ViewArgs) -> anyhow::Result<()> {
    let g = LoadedGraph::load_default(a.graph.as_deref(), CATALOG)?;
    let rt = tokio::runtime::Runtime::new()?;
    // Listening first: a port in use fails at once, not after the session has scouted.
    let server = rt.block_on(Server::start(&a.host, a.port))?;
    let session = console_session(&g)?;
    let served = server.serve(&session, &g.graph)?;
    println!(
        "serving graph `{}` to Foxglove on {}",
        g.graph.graph,
        server.url()
    );
    rt.block_on(async {
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {}
            _ = term.recv() => {}
        }
        anyhow::Ok(())
    })?;
    drop(served);
    rt.block_on(server.stop());
    Ok(())
}

/// A Foxglove WebSocket server with a context of its own, so that its channels are the keys it
/// is given to serve and nothing else of the process.
pub struct Server {
    context: Arc<Context>,
    handle: WebSocketServerHandle,
    url: String,
}

impl Server {
    /// Listens on `host:port`, with no channel yet: a port in use fails here, before a replay
    /// starts its nodes.
    pub async fn start(host: &str, port: u16) -> anyhow::Result<Server> {
        let context = Context::new();
        let handle = context
            .websocket_server()
            .name("dressflow")
            .bind(host, port)
            .start()
            .await
            .with_context(|| format!("cannot serve the Foxglove view on {host}:{port}"))?;
        let host = if host.contains(':') {
            format!("[{host}]")
        } else {
            host.to_string()
        };
        let url = format!("ws://{host}:{}", handle.port());
        Ok(Server {
            context,
            handle,
            url,
        })
    }

    /// Where a Foxglove client connects.
    pub fn url(&self) -> &str {
        &self.url
    }

    /// Serves every data key of `g` as one channel, the key relative to the graph as its topic,
    /// each sample at its header stamp, until the returned subscribers are dropped. Channels are
    /// advertised at once, so quiet keys (an e-stop) are listed too. One subscriber per key, not
    /// one on `dressflow/<graph>/**`: the access policy lets the console subscribe to the data
    /// keys alone, and the control keys (`_status`, `_live`, `_ack`, `_clock`) are not data.
    pub fn serve(
        &self,
        session: &zenoh::Session,
        g: &Graph,
    ) -> anyhow::Result<Vec<zenoh::pubsub::Subscriber<()>>> {
        let prefix = format!("{}/", g.prefix());
        typed_keys(g)
            .into_iter()
            .map(|(key, ty)| {
                let schema = serde_json::to_vec(&record::sample_json_schema(ty))?;
                let topic = key.strip_prefix(&prefix).unwrap_or(&key).to_string();
                let channel = self
                    .context
                    .channel_builder(topic)
                    .message_encoding(record::JSON_ENCODING)
                    .schema(Schema::new(
                        ty.schema_name(),
                        record::SCHEMA_ENCODING,
                        schema,
                    ))
                    .build_raw()
                    .with_context(|| format!("cannot add a Foxglove channel for `{key}`"))?;
                session
                    .declare_subscriber(&key)
                    .callback(move |z| forward(&z, ty, &channel))
                    .wait()
                    .map_err(|e| anyhow::anyhow!("cannot subscribe to `{key}`: {e}"))
            })
            .collect()
    }

    /// Closes every client's connection and waits until the server's tasks are done.
    pub async fn stop(self) {
        self.handle.stop().wait().await;
    }
}

/// Every data key of `g` with its message type: each node's outputs, typed by its kind, and
/// the external inputs (e-stop, reset), typed by the port that reads them.
fn typed_keys(g: &Graph) -> BTreeMap<String, MsgType> {
    let mut typed = BTreeMap::new();
    for n in &g.nodes {
        let Some(kind) = g.kind_of(n) else {
            continue;
        };
        for port in kind.outputs {
            typed.insert(g.key(&n.id, port.name), port.ty);
        }
        for (port, source) in &n.inputs {
            if graph::source_node(source) == EXTERNAL {
                if let Some(ty) = kind.input(port) {
                    typed.entry(keys::absolute(g, source)).or_insert(ty);
                }
            }
        }
    }
    typed
}

/// Logs one zenoh sample of a key whose graph type is `ty` on its Foxglove channel as JSON.
fn forward(z: &zenoh::sample::Sample, ty: MsgType, channel: &RawChannel) {
    // Nothing to decode for a channel no client has subscribed to.
    if !channel.has_sinks() {
        return;
    }
    let key = z.key_expr().as_str();
    match Sample::decode(&z.payload().to_bytes()) {
        // Lockstep replay's epoch ends: flow control, not data.
        Ok(s) if matches!(s.body, Body::Barrier(_)) => {}
        Ok(s) if s.body.msg_type() == ty => match serde_json::to_vec(&s.to_json()) {
            Ok(json) => {
                channel.log_with_meta(&json, PartialMetadata::with_log_time(s.header.stamp_ns))
            }
            Err(e) => tracing::debug!(key, error = %e, "sample not served"),
        },
        Ok(s) => tracing::debug!(
            key,
            got = %s.body.msg_type(),
            declared = %ty,
            "a sample of another type than the graph declares: not served"
        ),
        Err(e) => tracing::debug!(key, error = %e, "undecodable sample: not served"),
    }
}
