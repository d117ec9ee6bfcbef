//! Recordings: MCAP files of everything that flowed through a graph.
//!
//! A recording has one channel per (key, message type) whose topic is the zenoh key, messages
//! whose bytes are exactly what was on the wire ([`WIRE_ENCODING`]), log and publish times equal
//! to the sample's graph-time stamp (so the same run gives the same file), and a metadata record
//! named [`METADATA_NAME`] holding the graph file. Chunks are zstd-compressed and written out
//! whole, so a recorder killed at any moment leaves a file that reads up to its last complete
//! chunk; [`export`] rewrites a recording as JSON for Foxglove.
mod export;
mod reader;
mod schema;
mod writer;

pub use export::export;
pub use reader::{
    Channel, ChannelSummary, Metadata, RecordedMessage, RecordingInfo, RecordingReader,
};
pub use schema::sample_json_schema;
pub use writer::{
    available_path, with_suffix, GraphMeta, MessageEncoding, RecordingWriter, WriterOptions,
    WriterStats,
};

use std::path::PathBuf;

/// Message encoding of recorded channels: `Sample::encode` bytes (magic, u16 wire version,
/// postcard). Postcard is not self-describing, so readers must also check the wire version.
pub const WIRE_ENCODING: &str = "dressflow-postcard";
/// Message encoding of exported channels (`Sample::to_json`), which Foxglove decodes.
pub const JSON_ENCODING: &str = "json";
/// Schema encoding of every channel: the JSON form of the sample, see [`sample_json_schema`].
pub const SCHEMA_ENCODING: &str = "jsonschema";
/// Name of the metadata record holding the graph (keys `graph`, `graph_yaml`, `wire_version`).
pub const METADATA_NAME: &str = "dressflow";
/// Name of metadata records added while recording (hot-swaps, operator notes).
pub const NOTE_METADATA_NAME: &str = "dressflow.note";
/// Name of the metadata record linking the files of one recording session across recorder
/// hot-swaps: keys `session` (the launch's id), `part` (1, 2, ... in recording order) and, from
/// part 2 on, `swapped_from_generation` (the recorder generation whose file came before).
pub const SESSION_METADATA_NAME: &str = "dressflow.session";

/// Why a recording could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: {what}: {source}", path.display())]
    Mcap {
        path: PathBuf,
        what: &'static str,
        source: mcap::McapError,
    },
    #[error("{}: refusing to overwrite an existing file; choose another name or move it away", path.display())]
    Exists { path: PathBuf },
    #[error("{}: not a dressflow recording (no `{METADATA_NAME}` metadata record)", path.display())]
    NotDressflow { path: PathBuf },
    #[error("{}: not a readable MCAP file: {problem}", path.display())]
    NotMcap { path: PathBuf, problem: String },
    #[error("sample on `{key}` at {log_time_ns} ns: {problem}")]
    Sample {
        key: String,
        log_time_ns: u64,
        problem: String,
    },
    #[error("{}: the writer failed earlier ({first}); nothing more can be written", path.display())]
    Failed { path: PathBuf, first: String },
}

#[cfg(test)]
mod tests;
