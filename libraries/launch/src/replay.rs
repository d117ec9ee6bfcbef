//! Replay: a recording's source nodes are played back into the rest of the graph, and what
//! the graph produces is recorded again.
//!
//! Determinism comes from lockstep, not from timing: the recorded samples are cut into epochs
//! of graph time; after each epoch the replay puts a [`Barrier`] on every replayed key and on
//! the clock key. Each node (run with `--lockstep`) holds an epoch's inputs until every input
//! has passed that barrier, processes them in stamp order, forwards the barrier on its outputs
//! and acknowledges with its output counts. So every run, at any rate, computes the same
//! outputs; `--max` only removes the pacing, and a window of epochs in flight keeps the
//! pipeline full without ever overrunning a node (no sample is dropped).
use crate::{LaunchError, LaunchOptions, Launched};
use graph::{keys, Catalog, Graph, LoadedGraph, SecurityMode};
use msg::{Ack, Barrier, Body, Header, Sample};
use record::{
    GraphMeta, MessageEncoding, RecordError, RecordedMessage, RecordingReader, RecordingWriter,
    WriterOptions, NOTE_METADATA_NAME,
};
use runtime::net;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::mpsc;
use tracing::{debug, info};

/// Epochs in flight before the replay waits for acknowledgements. Wide, so that each node gets
/// its inputs in bursts that zenoh batches and it handles in one wake-up (the window only bounds
/// memory: what is in flight is at most this many epochs of samples). Replay loop of
/// recordings/demo.mcap on a loaded machine, five runs each: 0.64-0.85 s at 16, 0.47-0.54 s at
/// 256.
const WINDOW: u64 = 256;
/// A graph that makes no progress for this long has failed.
const STALL: Duration = Duration::from_secs(20);

#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error(transparent)]
    Record(#[from] RecordError),
    #[error("the graph stored in {path} is invalid: {problem}")]
    Graph { path: PathBuf, problem: String },
    #[error(transparent)]
    Graphfile(#[from] graph::GraphError),
    #[error("--replace names `{0}`, which is not a node of the graph")]
    UnknownNode(String),
    #[error(transparent)]
    Launch(#[from] LaunchError),
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error("{0}")]
    Io(#[from] std::io::Error),
    #[error(
        "the graph stopped making progress: epoch {epoch} never completed ({missing}); a node may have crashed — run `dressflow replay` with RUST_LOG=info to see its log"
    )]
    Stalled { epoch: u64, missing: String },
    #[error("node `{node}` exited during the replay ({status})")]
    NodeExited { node: String, status: String },
    /// What the replay's `watch` (a live view) could not do.
    #[error("{0}")]
    Watch(String),
}

/// How fast to replay.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Pace {
    /// As fast as the graph consumes.
    Max,
    /// R times real time.
    Rate(f64),
}

#[derive(Clone, Debug)]
pub struct ReplayOptions {
    pub recording: PathBuf,
    /// Graph to run instead of the one stored in the recording.
    pub graph: Option<PathBuf>,
    /// Nodes the recording stands in for (default: the device bridges).
    pub replace: Vec<String>,
    pub pace: Pace,
    pub out: PathBuf,
    /// Epoch length in graph time.
    pub epoch_ns: u64,
    pub echo_logs: bool,
    /// The kinds the graph is checked against.
    pub catalog: Catalog,
}

/// What a replay did.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ReplayReport {
    pub replayed: u64,
    pub produced: u64,
    /// Samples the nodes said they sent that never reached the recording (must be 0).
    pub lost: u64,
    pub epochs: u64,
    pub graph_seconds: f64,
    pub wall_seconds: f64,
    pub out: PathBuf,
}

enum Incoming {
    Ack {
        node: String,
        epoch: u64,
        sent: BTreeMap<String, u64>,
    },
    Produced {
        key: String,
        sample: Box<Sample>,
        bytes: Vec<u8>,
    },
}

/// The graph to run: the given file or the recording's, on a private loopback port so a
/// replay never talks to a live graph.
/// Also returns the original text, which is what the output recording stores.
fn replay_graph(
    opts: &ReplayOptions,
    reader: &RecordingReader,
    dir: &Path,
) -> Result<(LoadedGraph, String), ReplayError> {
    let text = match &opts.graph {
        Some(p) => std::fs::read_to_string(p).map_err(|e| ReplayError::Graph {
            path: p.clone(),
            problem: e.to_string(),
        })?,
        None => reader.graph()?.yaml,
    };
    let origin = opts.graph.clone().unwrap_or(opts.recording.clone());
    let mut graph: Graph = serde_yaml::from_str(&text).map_err(|e| ReplayError::Graph {
        path: origin.clone(),
        problem: e.to_string(),
    })?;
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let protocol = match graph.security {
        SecurityMode::On => graph::SECURE_LINK,
        SecurityMode::Off => "tcp",
    };
    graph.zenoh.listen = vec![format!("{protocol}/127.0.0.1:{port}")];
    // The replay graph is written to a temporary folder: its keys stay the original graph's
    // (beside the given graph file, or in the working directory for the recorded graph).
    let keys_base = match &opts.graph {
        Some(p) => std::fs::canonicalize(p)?
            .parent()
            .map_or_else(|| PathBuf::from("."), Path::to_path_buf),
        None => std::env::current_dir()?,
    };
    graph.keys_dir = Some(match &graph.keys_dir {
        Some(d) => keys_base.join(d),
        None => keys_base.join(graph::DEFAULT_KEYS_DIR).join(&graph.graph),
    });
    graph.zenoh.connect.clear();
    graph.zenoh.multicast_scouting = false;
    let path = dir.join(format!(
        "replay-{}-{}.yaml",
        graph.graph,
        std::process::id()
    ));
    let yaml = serde_yaml::to_string(&graph).map_err(|e| ReplayError::Graph {
        path: origin,
        problem: e.to_string(),
    })?;
    std::fs::write(&path, yaml)?;
    Ok((LoadedGraph::load(&path, opts.catalog)?, text))
}

/// Runs a replay to completion; `progress` hears (graph seconds replayed, of how many) as it
/// goes. `watch` is called with the replay's session and graph once its nodes run, before
/// anything is played, and what it returns is kept until the replay ends: the replay graph
/// listens on a private port, so this is how the CLI serves a live view of a replay's keys.
pub async fn replay<W, E: std::fmt::Display>(
    opts: ReplayOptions,
    progress: &mut dyn FnMut(f64, f64),
    watch: impl FnOnce(&zenoh::Session, &Graph) -> Result<W, E>,
) -> Result<ReplayReport, ReplayError> {
    let reader = RecordingReader::open(&opts.recording)?;
    let tmp = std::env::temp_dir();
    let (loaded, original_yaml) = replay_graph(&opts, &reader, &tmp)?;
    let graph_file = TempFile(loaded.path.clone());
    let g = loaded.graph.clone();
    let replaced: Vec<String> = if opts.replace.is_empty() {
        g.nodes
            .iter()
            .filter(|n| g.kind_of(n).is_some_and(|k| k.traits.device))
            .map(|n| n.id.clone())
            .collect()
    } else {
        for r in &opts.replace {
            if g.node(r).is_none() {
                return Err(ReplayError::UnknownNode(r.clone()));
            }
        }
        opts.replace.clone()
    };
    // Nodes that do not run: the replaced ones and the recorders (the replay records).
    let idle: Vec<String> = g
        .nodes
        .iter()
        .filter(|n| replaced.contains(&n.id) || g.kind_of(n).is_some_and(|k| k.traits.records_all))
        .map(|n| n.id.clone())
        .collect();
    let running: Vec<String> = g
        .nodes
        .iter()
        .map(|n| n.id.clone())
        .filter(|n| !idle.contains(n))
        .collect();

    // What to play: read while the nodes start (below).
    let prefix = g.prefix();
    let recorded_prefix = reader
        .graph()
        .map(|m| keys::prefix(&m.name))
        .unwrap_or(prefix.clone());
    let reader = Arc::new(reader);
    let reading = {
        let (reader, replaced, prefix) = (reader.clone(), replaced.clone(), prefix.clone());
        tokio::task::spawn_blocking(move || plays_of(&reader, &recorded_prefix, &prefix, &replaced))
    };
    // Keys that carry barriers: every output of every idle node, so no running input waits
    // on a producer that is not there.
    let barrier_keys: Vec<String> = g
        .nodes
        .iter()
        .filter(|n| idle.contains(&n.id))
        .flat_map(|n| {
            g.kind_of(n)
                .into_iter()
                .flat_map(|k| k.outputs.iter().map(|p| g.key(&n.id, p.name)))
        })
        .collect();

    // Relative params (models) resolve as for the original graph: beside the given graph
    // file, or in the current directory for the graph stored in the recording.
    let base_dir = match &opts.graph {
        Some(p) => std::fs::canonicalize(p)?.parent().map(Path::to_path_buf),
        None => None,
    }
    .unwrap_or(std::env::current_dir()?);
    let launch_opts = LaunchOptions {
        skip: idle.clone(),
        node_flags: vec!["--lockstep".into()],
        echo_logs: opts.echo_logs,
        base_dir: Some(base_dir),
        ..Default::default()
    };
    let session_graph = loaded.clone();
    let mut launched = Launched::start(session_graph, &launch_opts).await?;
    let plays = match reading.await {
        Ok(Ok(plays)) => plays,
        Ok(Err(e)) => {
            launched.shutdown().await;
            return Err(e);
        }
        Err(e) => std::panic::resume_unwind(e.into_panic()),
    };
    debug!(samples = plays.len(), "recording read");
    let watcher = match watch(&launched.session, &g) {
        Ok(w) => w,
        Err(e) => {
            launched.shutdown().await;
            return Err(ReplayError::Watch(format!("{e:#}")));
        }
    };
    let result = drive(
        &opts,
        &g,
        &mut launched,
        &running,
        &plays,
        &barrier_keys,
        progress,
        &OutputMeta {
            graph_yaml: &original_yaml,
            notes: reader
                .info()
                .metadata
                .iter()
                .filter(|m| m.name == NOTE_METADATA_NAME)
                .collect(),
        },
    )
    .await;
    drop(watcher);
    launched.shutdown().await;
    drop(graph_file);
    result
}

/// Every recorded sample of a replaced node, on its key in the replay's graph, in stamp order.
fn plays_of(
    reader: &RecordingReader,
    recorded_prefix: &str,
    prefix: &str,
    replaced: &[String],
) -> Result<Vec<(String, RecordedMessage)>, ReplayError> {
    Ok(reader
        .messages_by_time()?
        .into_iter()
        .filter_map(|m| {
            let rel = m
                .channel
                .key
                .strip_prefix(recorded_prefix)?
                .strip_prefix('/')?;
            let node = rel.split('/').next()?;
            let key = format!("{prefix}/{rel}");
            replaced.iter().any(|r| r == node).then_some((key, m))
        })
        .collect())
}

#[allow(clippy::too_many_arguments)]
async fn drive(
    opts: &ReplayOptions,
    g: &Graph,
    launched: &mut Launched,
    running: &[String],
    plays: &[(String, RecordedMessage)],
    barrier_keys: &[String],
    progress: &mut dyn FnMut(f64, f64),
    meta: &OutputMeta<'_>,
) -> Result<ReplayReport, ReplayError> {
    let session = launched.session.clone();
    let z = |e: zenoh::Error| ReplayError::Zenoh(e.to_string());
    let (tx, mut rx) = mpsc::unbounded_channel::<Incoming>();
    // One subscription for the acknowledgements and the outputs: a node releases nothing
    // before it has heard of a subscriber to its acknowledgements, and that subscriber is then
    // known to it for its outputs too.
    let played_keys: Vec<String> = barrier_keys.to_vec();
    let _graph = session
        .declare_subscriber(format!("{}/**", g.prefix()))
        .callback(move |s| {
            let key = s.key_expr().as_str();
            let bytes = s.payload().to_bytes();
            if key.ends_with(keys::ACK_SUFFIX) {
                if let Ok(Ack { node, epoch, sent }) = Ack::decode(&bytes) {
                    let _ = tx.send(Incoming::Ack { node, epoch, sent });
                }
                return;
            }
            if !keys::is_data_key(key) || played_keys.iter().any(|k| k == key) {
                return;
            }
            if let Ok(sample) = Sample::decode(&bytes) {
                if !matches!(sample.body, Body::Barrier(_)) {
                    let _ = tx.send(Incoming::Produced {
                        key: key.to_string(),
                        sample: Box::new(sample),
                        bytes: bytes.into_owned(),
                    });
                }
            }
        })
        .await
        .map_err(z)?;
    let mut publishers = HashMap::new();
    for key in barrier_keys.iter().chain(std::iter::once(&keys::clock(g))) {
        let p = session
            .declare_publisher(key.clone())
            .congestion_control(net::congestion(true))
            .express(net::express(true))
            .await
            .map_err(z)?;
        publishers.insert(key.clone(), p);
    }

    let mut writer = RecordingWriter::create(
        &opts.out,
        &GraphMeta {
            name: g.graph.clone(),
            yaml: meta.graph_yaml.to_string(),
        },
        WriterOptions {
            encoding: MessageEncoding::Wire,
            chunk_bytes: 1 << 20,
            flush_after_ns: u64::MAX,
        },
    )?;
    for note in &meta.notes {
        writer.add_metadata(&note.name, note.entries.clone())?;
    }

    let epoch_ns = opts.epoch_ns.max(1);
    let (first, last) = match (plays.first(), plays.last()) {
        (Some(f), Some(l)) => (f.1.log_time_ns, l.1.log_time_ns),
        _ => (0, 0),
    };
    let base = first / epoch_ns * epoch_ns;
    let epochs = if plays.is_empty() {
        0
    } else {
        (last - base) / epoch_ns + 1
    };

    let plan = Plan {
        g,
        running,
        plays,
        base,
        epoch_ns,
    };
    let mut col = Collector {
        acks: HashMap::new(),
        received: HashMap::new(),
        pending: BTreeMap::new(),
        written: 0,
        produced: 0,
    };
    let mut cursor = 0usize;
    let started = Instant::now();
    let total_s = epochs as f64 * epoch_ns as f64 * 1e-9;
    let clock_key = keys::clock(g);

    for epoch in 0..epochs {
        let until = base + (epoch + 1) * epoch_ns;
        if let Pace::Rate(r) = opts.pace {
            let due = Duration::from_secs_f64((epoch * epoch_ns) as f64 * 1e-9 / r);
            if let Some(wait) = due.checked_sub(started.elapsed()) {
                tokio::time::sleep(wait).await;
            }
        }
        // Flow control: at most WINDOW epochs beyond what has been written out.
        while !running.is_empty() && col.written + WINDOW <= epoch {
            col.receive(&mut rx, &plan, launched).await?;
            col.write_ready(&mut writer, &plan)?;
        }
        while cursor < plays.len() && plays[cursor].1.log_time_ns < until {
            let (key, m) = &plays[cursor];
            publishers[key].put(m.data.clone()).await.map_err(z)?;
            cursor += 1;
        }
        // Barriers carry a header like any sample; the replay speaks as node "replay".
        let barrier = Sample {
            header: Header {
                seq: epoch,
                stamp_ns: until,
                source: "replay".into(),
                instance: 0,
                generation: 0,
            },
            body: Body::Barrier(Barrier {
                epoch,
                until_ns: until,
            }),
        }
        .encode();
        for key in barrier_keys.iter().chain(std::iter::once(&clock_key)) {
            publishers[key].put(barrier.clone()).await.map_err(z)?;
        }
        progress((until - base) as f64 * 1e-9, total_s);
    }
    if running.is_empty() {
        // Nothing runs: the output is the replayed input alone.
        col.written = epochs;
        col.write_epochs(&mut writer, 0, epochs, &plan)?;
    }
    while col.written < epochs {
        col.receive(&mut rx, &plan, launched).await?;
        col.write_ready(&mut writer, &plan)?;
    }
    let sent: u64 = running
        .iter()
        .filter_map(|n| {
            col.acks
                .get(n)
                .and_then(|a| a.get(&(epochs.saturating_sub(1))))
        })
        .map(|s| s.values().sum::<u64>())
        .sum();
    let stats = writer.finish()?;
    let report = ReplayReport {
        replayed: plays.len() as u64,
        produced: col.produced,
        lost: sent.saturating_sub(col.produced),
        epochs,
        graph_seconds: epochs as f64 * epoch_ns as f64 * 1e-9,
        wall_seconds: started.elapsed().as_secs_f64(),
        out: opts.out.clone(),
    };
    info!(messages = stats.messages, ?report, "replay done");
    Ok(report)
}

/// What a replay plays and who answers: fixed for the whole run.
struct Plan<'a> {
    g: &'a Graph,
    running: &'a [String],
    plays: &'a [(String, RecordedMessage)],
    /// Start of epoch 0 (graph time).
    base: u64,
    epoch_ns: u64,
}

/// Collects acknowledgements and produced samples, and writes out whole epochs.
struct Collector {
    /// node → epoch → output port → samples sent by the end of that epoch.
    acks: HashMap<String, BTreeMap<u64, BTreeMap<String, u64>>>,
    /// key → produced samples received so far.
    received: HashMap<String, u64>,
    /// key → produced samples not yet written, in seq order.
    pending: BTreeMap<String, Vec<(Sample, Vec<u8>)>>,
    /// Epochs written so far (epochs `0..written`).
    written: u64,
    produced: u64,
}

impl Collector {
    /// Waits for the next acknowledgement or produced sample, watching for crashed nodes.
    async fn receive(
        &mut self,
        rx: &mut mpsc::UnboundedReceiver<Incoming>,
        plan: &Plan<'_>,
        launched: &mut Launched,
    ) -> Result<(), ReplayError> {
        match tokio::time::timeout(STALL, rx.recv()).await {
            Ok(Some(Incoming::Ack { node, epoch, sent })) => {
                self.acks.entry(node).or_default().insert(epoch, sent);
                Ok(())
            }
            Ok(Some(Incoming::Produced { key, sample, bytes })) => {
                *self.received.entry(key.clone()).or_default() += 1;
                self.pending.entry(key).or_default().push((*sample, bytes));
                Ok(())
            }
            Ok(None) | Err(_) => {
                if let Some((node, status)) = launched.exited().into_iter().next() {
                    return Err(ReplayError::NodeExited { node, status });
                }
                Err(ReplayError::Stalled {
                    epoch: self.written,
                    missing: self.missing(self.written, plan).join(", "),
                })
            }
        }
    }

    /// Epoch `k` is complete when every node has acknowledged it and every sample those
    /// acknowledgements count has arrived.
    fn complete(&self, k: u64, plan: &Plan) -> bool {
        let g = plan.g;
        plan.running.iter().all(|n| {
            self.acks
                .get(n)
                .and_then(|a| a.get(&k))
                .is_some_and(|sent| {
                    sent.iter().all(|(port, &count)| {
                        self.received.get(&g.key(n, port)).copied().unwrap_or(0) >= count
                    })
                })
        })
    }

    /// What epoch `k` still lacks: acknowledgements, or samples an acknowledgement counts.
    fn missing(&self, k: u64, plan: &Plan) -> Vec<String> {
        plan.running
            .iter()
            .flat_map(|n| {
                let acks = self.acks.get(n);
                match acks.and_then(|a| a.get(&k)) {
                    None => {
                        let last = acks.and_then(|a| a.keys().next_back().copied());
                        vec![format!(
                            "no acknowledgement from `{n}`, whose latest is epoch {last:?}"
                        )]
                    }
                    Some(sent) => sent
                        .iter()
                        .filter_map(|(port, &count)| {
                            let got = self.received.get(&plan.g.key(n, port)).copied();
                            let got = got.unwrap_or(0);
                            (got < count).then(|| {
                                format!("`{n}/{port}`: {got} of the {count} samples its acknowledgement counts arrived")
                            })
                        })
                        .collect(),
                }
            })
            .collect()
    }

    fn write_ready(
        &mut self,
        writer: &mut RecordingWriter,
        plan: &Plan,
    ) -> Result<(), ReplayError> {
        let from = self.written;
        let mut to = from;
        while self.complete(to, plan) {
            to += 1;
        }
        if to > from {
            self.written = to;
            self.write_epochs(writer, from, to, plan)?;
        }
        Ok(())
    }

    /// Writes epochs `from..to`: the replayed inputs and the outputs the acknowledgement of
    /// epoch `to - 1` counts, in (stamp, key, seq) order, so every run writes the same file.
    fn write_epochs(
        &mut self,
        writer: &mut RecordingWriter,
        from: u64,
        to: u64,
        plan: &Plan,
    ) -> Result<(), ReplayError> {
        let Plan {
            g,
            plays,
            base,
            epoch_ns,
            ..
        } = *plan;
        let mut batch: Vec<(u64, String, u64, Vec<u8>, Sample)> = Vec::new();
        for n in plan.running {
            let Some(sent) = self.acks.get(n).and_then(|a| a.get(&(to - 1))) else {
                continue;
            };
            for (port, &count) in sent {
                let key = g.key(n, port);
                if let Some(items) = self.pending.get_mut(&key) {
                    let split = items.partition_point(|(s, _)| s.header.seq < count);
                    for (s, b) in items.drain(..split) {
                        batch.push((s.header.stamp_ns, key.clone(), s.header.seq, b, s));
                    }
                }
            }
        }
        self.produced += batch.len() as u64;
        let (lo, hi) = (
            base + from * epoch_ns,
            base.saturating_add(to.saturating_mul(epoch_ns)),
        );
        let start = plays.partition_point(|(_, m)| m.log_time_ns < lo);
        for (key, m) in plays[start..]
            .iter()
            .take_while(|(_, m)| m.log_time_ns < hi)
        {
            let s = m.sample()?;
            batch.push((
                s.header.stamp_ns,
                key.clone(),
                s.header.seq,
                m.data.clone(),
                s,
            ));
        }
        batch.sort_by(|a, b| (a.0, &a.1, a.2).cmp(&(b.0, &b.1, b.2)));
        for (stamp, key, _, bytes, sample) in &batch {
            writer.write(key, sample, bytes, *stamp)?;
        }
        Ok(())
    }
}

/// What the output recording keeps of its origin besides the messages.
struct OutputMeta<'a> {
    graph_yaml: &'a str,
    /// The input recording's notes (e.g. that it is synthetic), carried over.
    notes: Vec<&'a record::Metadata>,
}

struct TempFile(PathBuf);
impl Drop for TempFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}
