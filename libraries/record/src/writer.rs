//! Writing recordings: chunked, indexed, zstd, flushed so that a kill loses at most one chunk.
use super::{schema::sample_json_schema, RecordError};
use super::{JSON_ENCODING, METADATA_NAME, NOTE_METADATA_NAME, SCHEMA_ENCODING, WIRE_ENCODING};
use mcap::records::{MessageHeader, Metadata};
use msg::{MsgType, Sample, WIRE_VERSION};
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// How messages are stored on the channels of a file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MessageEncoding {
    /// The exact wire bytes ([`WIRE_ENCODING`]): what the recorder writes.
    Wire,
    /// `Sample::to_json` ([`JSON_ENCODING`]): what `dressflow export` writes for Foxglove.
    Json,
}

impl MessageEncoding {
    pub fn name(self) -> &'static str {
        match self {
            MessageEncoding::Wire => WIRE_ENCODING,
            MessageEncoding::Json => JSON_ENCODING,
        }
    }
}

/// When chunks are closed and handed to the OS.
#[derive(Clone, Copy, Debug)]
pub struct WriterOptions {
    pub encoding: MessageEncoding,
    /// A chunk is written out once it holds this many uncompressed bytes.
    pub chunk_bytes: usize,
    /// A chunk is also written out once its first message is this old (graph time), which
    /// bounds what a SIGKILL can lose when traffic is light.
    pub flush_after_ns: u64,
}

/// The graph a recording was made from, stored in its [`METADATA_NAME`] metadata record.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct GraphMeta {
    pub name: String,
    pub yaml: String,
}

/// Counters of a writer, for status and logs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct WriterStats {
    pub messages: u64,
    pub channels: u64,
    /// Chunks handed to the OS.
    pub chunks: u64,
    /// Messages in those chunks: what survives a SIGKILL now.
    pub flushed_messages: u64,
}

/// The chunk being filled: its size so far and when its first message came.
struct OpenChunk {
    bytes: usize,
    since_ns: u64,
    messages: u64,
}

/// Bytes a message record adds to its chunk besides its data (opcode, length, header).
const MESSAGE_RECORD_OVERHEAD: usize = 1 + 8 + 2 + 4 + 8 + 8;

/// Writes one recording file. Dropping it without [`RecordingWriter::finish`] leaves a file
/// without summary that still reads up to its last flushed chunk.
pub struct RecordingWriter {
    path: PathBuf,
    mcap: mcap::Writer<BufWriter<File>>,
    options: WriterOptions,
    channels: HashMap<(String, MsgType), u16>,
    schemas: HashMap<MsgType, u16>,
    chunk: Option<OpenChunk>,
    stats: WriterStats,
    /// The first error; after it the mcap writer refuses everything.
    failed: Option<String>,
}

impl RecordingWriter {
    /// Creates `path` (never overwriting) and writes the header and the graph metadata through
    /// to the OS, so even an empty recording names its graph.
    pub fn create(
        path: &Path,
        graph: &GraphMeta,
        options: WriterOptions,
    ) -> Result<RecordingWriter, RecordError> {
        let file = File::options()
            .write(true)
            .create_new(true)
            .open(path)
            .map_err(|source| match source.kind() {
                std::io::ErrorKind::AlreadyExists => RecordError::Exists {
                    path: path.to_path_buf(),
                },
                _ => RecordError::Io {
                    path: path.to_path_buf(),
                    source,
                },
            })?;
        let mcap = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .profile("dressflow")
            .library(format!("dressflow {}", env!("CARGO_PKG_VERSION")))
            // Chunks are closed by this writer's own policy, so each one can be flushed.
            .chunk_size(None)
            // Buffer each chunk and write it whole: a kill never leaves a chunk header whose
            // length is still a placeholder, which readers would take for corruption.
            .disable_seeking(true)
            // One thread: the recorder shares its machine with the controllers.
            .compression_threads(0)
            .create(BufWriter::new(file))
            .map_err(|source| RecordError::Mcap {
                path: path.to_path_buf(),
                what: "cannot start the MCAP file",
                source,
            })?;
        let mut w = RecordingWriter {
            path: path.to_path_buf(),
            mcap,
            options,
            channels: HashMap::new(),
            schemas: HashMap::new(),
            chunk: None,
            stats: WriterStats::default(),
            failed: None,
        };
        w.add_metadata(
            METADATA_NAME,
            BTreeMap::from([
                ("graph".to_string(), graph.name.clone()),
                ("graph_yaml".to_string(), graph.yaml.clone()),
                ("wire_version".to_string(), WIRE_VERSION.to_string()),
                (
                    "message_encoding".to_string(),
                    options.encoding.name().to_string(),
                ),
            ]),
        )?;
        Ok(w)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn stats(&self) -> WriterStats {
        self.stats
    }

    /// Records one sample on `key`. `wire` must be the bytes `sample` was decoded from; they
    /// are stored as they are with [`MessageEncoding::Wire`]. `now_ns` is graph time, used only
    /// for the flush policy.
    pub fn write(
        &mut self,
        key: &str,
        sample: &Sample,
        wire: &[u8],
        now_ns: u64,
    ) -> Result<(), RecordError> {
        self.check_failed()?;
        let t = sample.body.msg_type();
        let (channel, record_bytes) = self.channel(key, t)?;
        let json;
        let data = match self.options.encoding {
            MessageEncoding::Wire => wire,
            MessageEncoding::Json => {
                json = serde_json::to_vec(&sample.to_json()).unwrap_or_default();
                &json
            }
        };
        let header = MessageHeader {
            channel_id: channel,
            // MCAP sequences are u32; wrapping after 4e9 samples is what the spec expects.
            sequence: sample.header.seq as u32,
            log_time: sample.header.stamp_ns,
            publish_time: sample.header.stamp_ns,
        };
        let result = self.mcap.write_to_known_channel(&header, data);
        self.guard(result, "cannot write a message")?;
        self.stats.messages += 1;
        let chunk = self.open_chunk(now_ns);
        chunk.bytes += record_bytes + MESSAGE_RECORD_OVERHEAD + data.len();
        chunk.messages += 1;
        if chunk.bytes >= self.options.chunk_bytes {
            self.flush()?;
        }
        self.poll(now_ns)
    }

    /// Writes the open chunk out if it has grown older than the flush period; call it
    /// periodically so that a quiet graph's last messages do not sit in memory.
    pub fn poll(&mut self, now_ns: u64) -> Result<(), RecordError> {
        match &self.chunk {
            Some(c) if now_ns.saturating_sub(c.since_ns) >= self.options.flush_after_ns => {
                self.flush()
            }
            _ => Ok(()),
        }
    }

    /// Closes the open chunk (with its message indexes) and hands everything to the OS.
    pub fn flush(&mut self) -> Result<(), RecordError> {
        self.check_failed()?;
        let result = self.mcap.flush();
        self.guard(result, "cannot write a chunk")?;
        if let Some(c) = self.chunk.take() {
            self.stats.chunks += 1;
            self.stats.flushed_messages += c.messages;
        }
        Ok(())
    }

    /// Adds a metadata record (it closes the open chunk) and flushes it to the OS. Use
    /// [`NOTE_METADATA_NAME`] for notes taken while recording, such as hot-swaps.
    pub fn add_metadata(
        &mut self,
        name: &str,
        metadata: BTreeMap<String, String>,
    ) -> Result<(), RecordError> {
        self.check_failed()?;
        let result = self.mcap.write_metadata(&Metadata {
            name: name.to_string(),
            metadata,
        });
        self.guard(result, "cannot write metadata")?;
        self.flush()
    }

    /// A note at graph time `stamp_ns` (e.g. "safety-gate swapped to generation 2").
    pub fn add_note(&mut self, stamp_ns: u64, text: &str) -> Result<(), RecordError> {
        self.add_metadata(
            NOTE_METADATA_NAME,
            BTreeMap::from([
                ("stamp_ns".to_string(), stamp_ns.to_string()),
                ("text".to_string(), text.to_string()),
            ]),
        )
    }

    /// Writes the last chunk, the summary (channels, schemas, statistics, chunk and metadata
    /// indexes) and the footer, then syncs the file to disk.
    pub fn finish(mut self) -> Result<WriterStats, RecordError> {
        self.flush()?;
        let result = self.mcap.finish().map(drop);
        self.guard(result, "cannot write the summary")?;
        let io = |source| RecordError::Io {
            path: self.path.clone(),
            source,
        };
        let file = self
            .mcap
            .into_inner()
            .into_inner()
            .map_err(|e| io(e.into_error()))?;
        file.sync_all().map_err(io)?;
        Ok(self.stats)
    }

    /// The channel of `key` carrying `t`, registering it (and `t`'s schema) on first use; also
    /// returns roughly how many bytes that added to the open chunk.
    fn channel(&mut self, key: &str, t: MsgType) -> Result<(u16, usize), RecordError> {
        if let Some(&id) = self.channels.get(&(key.to_string(), t)) {
            return Ok((id, 0));
        }
        let mut added = key.len() + 64;
        let schema = match self.schemas.get(&t) {
            Some(&id) => id,
            None => {
                let data = serde_json::to_vec(&sample_json_schema(t)).unwrap_or_default();
                let result = self
                    .mcap
                    .add_schema(&t.schema_name(), SCHEMA_ENCODING, &data);
                let id = self.guard(result, "cannot add a schema")?;
                added += data.len();
                self.schemas.insert(t, id);
                id
            }
        };
        let metadata = BTreeMap::from([
            ("msg_type".to_string(), t.name().to_string()),
            ("wire_version".to_string(), WIRE_VERSION.to_string()),
        ]);
        let result = self
            .mcap
            .add_channel(schema, key, self.options.encoding.name(), &metadata);
        let id = self.guard(result, "cannot add a channel")?;
        self.channels.insert((key.to_string(), t), id);
        self.stats.channels += 1;
        Ok((id, added))
    }

    fn open_chunk(&mut self, now_ns: u64) -> &mut OpenChunk {
        self.chunk.get_or_insert(OpenChunk {
            bytes: 0,
            since_ns: now_ns,
            messages: 0,
        })
    }

    fn check_failed(&self) -> Result<(), RecordError> {
        match &self.failed {
            Some(first) => Err(RecordError::Failed {
                path: self.path.clone(),
                first: first.clone(),
            }),
            None => Ok(()),
        }
    }

    /// Remembers the first failure: the mcap writer is unusable after it, while everything
    /// flushed before stays readable in the file.
    fn guard<T>(&mut self, r: mcap::McapResult<T>, what: &'static str) -> Result<T, RecordError> {
        r.map_err(|source| {
            self.failed = Some(format!("{what}: {source}"));
            RecordError::Mcap {
                path: self.path.clone(),
                what,
                source,
            }
        })
    }
}

/// `base` if no such file exists, else `stem-1.ext`, `stem-2.ext`, ...: recordings are never
/// overwritten. ([`RecordingWriter::create`] still refuses a file that appears meanwhile.)
pub fn available_path(base: &Path) -> PathBuf {
    if !base.exists() {
        return base.to_path_buf();
    }
    (1u32..)
        .map(|i| with_suffix(base, &format!("-{i}")))
        .find(|p| !p.exists())
        .expect("some suffix is free")
}

/// `stem<suffix>.ext` beside `base`.
pub fn with_suffix(base: &Path, suffix: &str) -> PathBuf {
    let stem = base
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let ext = base
        .extension()
        .map(|e| format!(".{}", e.to_string_lossy()))
        .unwrap_or_default();
    base.with_file_name(format!("{stem}{suffix}{ext}"))
}
