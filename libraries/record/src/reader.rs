//! Reading recordings, finished or cut short by a kill.
//!
//! The reader walks the data section from the start instead of trusting the summary, so a file
//! without one (recorder killed, disk full, still being written) reads exactly like a finished
//! file up to its last complete chunk. Each chunk is decompressed and checked whole before any
//! of its messages is handed out, so a half-written chunk contributes nothing.
use super::{GraphMeta, RecordError, METADATA_NAME, WIRE_ENCODING};
use mcap::records::{op, Record};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use msg::{MsgType, Sample};
use serde::Serialize;
use std::collections::{BTreeMap, HashMap, VecDeque};
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// One channel: a key and the message type it carries.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Channel {
    pub id: u16,
    /// The zenoh key (the MCAP topic).
    pub key: String,
    /// The message type named by the schema, when it is one this build knows.
    pub msg_type: Option<MsgType>,
    pub schema_name: String,
    pub schema_encoding: String,
    pub message_encoding: String,
    pub metadata: BTreeMap<String, String>,
}

/// One recorded message.
#[derive(Clone, Debug)]
pub struct RecordedMessage {
    pub channel: Arc<Channel>,
    /// The sample's stamp (graph time).
    pub log_time_ns: u64,
    pub sequence: u32,
    /// The wire bytes (recordings) or JSON text (exports).
    pub data: Vec<u8>,
}

impl RecordedMessage {
    /// Decodes the wire bytes; refuses exported (JSON) files and other wire versions.
    pub fn sample(&self) -> Result<Sample, RecordError> {
        let problem = |problem: String| RecordError::Sample {
            key: self.channel.key.clone(),
            log_time_ns: self.log_time_ns,
            problem,
        };
        if self.channel.message_encoding != WIRE_ENCODING {
            return Err(problem(format!(
                "encoded as `{}`, not `{WIRE_ENCODING}`: read the recording, not an export",
                self.channel.message_encoding
            )));
        }
        Sample::decode(&self.data).map_err(|e| problem(e.to_string()))
    }
}

/// A metadata record.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Metadata {
    pub name: String,
    pub entries: BTreeMap<String, String>,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ChannelSummary {
    #[serde(flatten)]
    pub channel: Channel,
    pub messages: u64,
}

/// What a file holds, from one pass over it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RecordingInfo {
    pub path: PathBuf,
    pub file_bytes: u64,
    /// Where the last complete record ends; everything before it was read.
    pub readable_bytes: u64,
    /// The data section ends properly: the writer finished the file.
    pub complete: bool,
    /// Why reading stopped before a proper end (a killed recorder leaves a cut chunk).
    pub stopped: Option<String>,
    pub chunks: u64,
    pub messages: u64,
    /// First and last log time.
    pub start_ns: Option<u64>,
    pub end_ns: Option<u64>,
    pub channels: Vec<ChannelSummary>,
    pub metadata: Vec<Metadata>,
}

impl RecordingInfo {
    /// The graph the recording was made from.
    pub fn graph(&self) -> Option<GraphMeta> {
        let m = self.metadata.iter().find(|m| m.name == METADATA_NAME)?;
        Some(GraphMeta {
            name: m.entries.get("graph")?.clone(),
            yaml: m.entries.get("graph_yaml")?.clone(),
        })
    }
}

/// A recording opened for reading. [`RecordingReader::info`] comes from a first pass; the
/// message iterators read the file again, so memory stays small unless sorting is asked for.
pub struct RecordingReader {
    info: RecordingInfo,
}

impl RecordingReader {
    pub fn open(path: &Path) -> Result<RecordingReader, RecordError> {
        let mut scan = Scanner::open(path)?;
        let mut counts: BTreeMap<u16, u64> = BTreeMap::new();
        let mut metadata = Vec::new();
        let (mut start, mut end) = (None::<u64>, None::<u64>);
        let mut messages = 0;
        while let Some(item) = scan.next_item() {
            match item {
                Item::Message(m) => {
                    messages += 1;
                    *counts.entry(m.channel.id).or_default() += 1;
                    start = Some(start.map_or(m.log_time_ns, |s| s.min(m.log_time_ns)));
                    end = Some(end.map_or(m.log_time_ns, |e| e.max(m.log_time_ns)));
                }
                Item::Metadata(m) => metadata.push(m),
            }
        }
        let mut channels: Vec<ChannelSummary> = scan
            .channels
            .values()
            .map(|c| ChannelSummary {
                channel: (**c).clone(),
                messages: counts.get(&c.id).copied().unwrap_or(0),
            })
            .collect();
        channels.sort_by_key(|c| c.channel.id);
        let file_bytes = std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
        Ok(RecordingReader {
            info: RecordingInfo {
                path: path.to_path_buf(),
                file_bytes,
                readable_bytes: scan.readable_bytes,
                complete: scan.complete,
                stopped: scan.stopped,
                chunks: scan.chunks,
                messages,
                start_ns: start,
                end_ns: end,
                channels,
                metadata,
            },
        })
    }

    pub fn info(&self) -> &RecordingInfo {
        &self.info
    }

    /// The graph the recording was made from, or an error naming the file if it has none.
    pub fn graph(&self) -> Result<GraphMeta, RecordError> {
        self.info.graph().ok_or_else(|| RecordError::NotDressflow {
            path: self.info.path.clone(),
        })
    }

    /// Messages in file order (arrival order at the recorder), streamed. Stops where the first
    /// pass stopped reading.
    pub fn messages(&self) -> Result<impl Iterator<Item = RecordedMessage>, RecordError> {
        let mut scan = Scanner::open(&self.info.path)?;
        Ok(std::iter::from_fn(move || loop {
            match scan.next_item()? {
                Item::Message(m) => return Some(m),
                Item::Metadata(_) => {}
            }
        }))
    }

    /// All messages in log-time (stamp) order, ties in file order: what replay and training
    /// consume. Holds the whole recording in memory.
    pub fn messages_by_time(&self) -> Result<Vec<RecordedMessage>, RecordError> {
        let mut all: Vec<RecordedMessage> = self.messages()?.collect();
        all.sort_by_key(|m| m.log_time_ns);
        Ok(all)
    }
}

enum Item {
    Message(RecordedMessage),
    Metadata(Metadata),
}

/// A record-by-record walk over the data section that stops, without failing, at the first
/// record it cannot read whole.
struct Scanner {
    path: PathBuf,
    file: BufReader<File>,
    reader: LinearReader,
    schemas: HashMap<u16, (String, String)>,
    channels: HashMap<u16, Arc<Channel>>,
    pending: VecDeque<Item>,
    readable_bytes: u64,
    chunks: u64,
    complete: bool,
    stopped: Option<String>,
    done: bool,
}

/// MCAP files start with 8 magic bytes; each record is opcode (1) + length (8) + body.
const MAGIC_LEN: usize = 8;
const RECORD_PREFIX: u64 = 9;

impl Scanner {
    fn open(path: &Path) -> Result<Scanner, RecordError> {
        let io = |source| RecordError::Io {
            path: path.to_path_buf(),
            source,
        };
        let mut file = BufReader::with_capacity(256 * 1024, File::open(path).map_err(io)?);
        let mut magic = [0u8; MAGIC_LEN];
        let got = read_up_to(&mut file, &mut magic).map_err(io)?;
        if magic[..got] != mcap::MAGIC[..got] || got == 0 {
            return Err(RecordError::NotMcap {
                path: path.to_path_buf(),
                problem: "it does not start with the MCAP magic".into(),
            });
        }
        Ok(Scanner {
            path: path.to_path_buf(),
            file,
            reader: LinearReader::new_with_options(
                LinearReaderOptions::default()
                    .with_skip_start_magic(true)
                    .with_emit_chunks(true)
                    .with_skip_end_magic(true),
            ),
            schemas: HashMap::new(),
            channels: HashMap::new(),
            pending: VecDeque::new(),
            readable_bytes: got as u64,
            chunks: 0,
            complete: false,
            stopped: None,
            done: false,
        })
    }

    fn next_item(&mut self) -> Option<Item> {
        loop {
            if let Some(item) = self.pending.pop_front() {
                return Some(item);
            }
            if self.done {
                return None;
            }
            self.advance();
        }
    }

    /// Reads until at least one record has been handled, or the walk ends.
    fn advance(&mut self) {
        let event = match self.reader.next_event() {
            None => {
                self.done = true;
                return;
            }
            Some(Err(e)) => return self.stop(e),
            Some(Ok(event)) => event,
        };
        match event {
            LinearReadEvent::ReadRequest(n) => match self.file.read(self.reader.insert(n)) {
                Ok(got) => self.reader.notify_read(got),
                Err(e) => {
                    self.stopped = Some(format!("read error: {e}"));
                    self.done = true;
                }
            },
            LinearReadEvent::Record { opcode, data } => {
                let len = data.len() as u64;
                let record = mcap::parse_record(opcode, data).map(Record::into_owned);
                match record {
                    Ok(record) => {
                        if self.handle(record) {
                            self.readable_bytes += RECORD_PREFIX + len;
                        }
                    }
                    Err(e) => self.stop(e),
                }
                if opcode == op::DATA_END && self.stopped.is_none() {
                    // The summary repeats what was already read.
                    self.complete = true;
                    self.done = true;
                }
            }
        }
    }

    /// Handles one top-level record; false if it could not be used (then the walk stops).
    fn handle(&mut self, record: Record<'static>) -> bool {
        match record {
            Record::Chunk { header, data } => {
                let inner: Result<Vec<Record>, _> =
                    match mcap::read::ChunkReader::new(header, &data) {
                        Ok(r) => r.map(|r| r.map(Record::into_owned)).collect(),
                        Err(e) => Err(e),
                    };
                match inner {
                    Ok(records) => {
                        self.chunks += 1;
                        records.into_iter().all(|r| self.handle(r))
                    }
                    Err(e) => {
                        self.stop(e);
                        false
                    }
                }
            }
            Record::Schema { header, .. } => {
                self.schemas
                    .insert(header.id, (header.name, header.encoding));
                true
            }
            Record::Channel(c) => {
                let (schema_name, schema_encoding) =
                    self.schemas.get(&c.schema_id).cloned().unwrap_or_default();
                let channel = Channel {
                    id: c.id,
                    msg_type: MsgType::from_name(&schema_name),
                    key: c.topic,
                    schema_name,
                    schema_encoding,
                    message_encoding: c.message_encoding,
                    metadata: c.metadata,
                };
                self.channels.insert(c.id, Arc::new(channel));
                true
            }
            Record::Message { header, data } => match self.channels.get(&header.channel_id) {
                Some(channel) => {
                    self.pending.push_back(Item::Message(RecordedMessage {
                        channel: channel.clone(),
                        log_time_ns: header.log_time,
                        sequence: header.sequence,
                        data: data.into_owned(),
                    }));
                    true
                }
                None => {
                    self.stopped = Some(format!(
                        "a message names channel {} before any channel record defines it",
                        header.channel_id
                    ));
                    self.done = true;
                    false
                }
            },
            Record::Metadata(m) => {
                self.pending.push_back(Item::Metadata(Metadata {
                    name: m.name,
                    entries: m.metadata,
                }));
                true
            }
            _ => true,
        }
    }

    fn stop(&mut self, e: mcap::McapError) {
        self.done = true;
        self.stopped = Some(match e {
            mcap::McapError::UnexpectedEof => format!(
                "{} ends inside a record after byte {} (the writer was killed or is still \
                 writing); everything before it was read",
                self.path.display(),
                self.readable_bytes
            ),
            e => format!("unreadable record after byte {}: {e}", self.readable_bytes),
        });
    }
}

/// Reads until `buf` is full or the file ends; returns how much was read.
fn read_up_to(r: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut got = 0;
    while got < buf.len() {
        match r.read(&mut buf[got..])? {
            0 => break,
            n => got += n,
        }
    }
    Ok(got)
}
