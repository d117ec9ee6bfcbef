//! `dressflow export`: a recording rewritten with JSON messages, which Foxglove can plot.
use super::{
    MessageEncoding, RecordError, RecordingReader, RecordingWriter, WriterOptions, WriterStats,
    METADATA_NAME,
};
use std::path::Path;
use tracing::warn;

/// Writes `output` (which must not exist) with the same channels, times, sequences and
/// metadata as the recording `input`, each message as `Sample::to_json` under the schema of
/// [`super::sample_json_schema`]. A truncated input is exported up to where it reads.
pub fn export(input: &Path, output: &Path) -> Result<WriterStats, RecordError> {
    let reader = RecordingReader::open(input)?;
    let graph = reader.graph()?;
    if let Some(why) = &reader.info().stopped {
        warn!(
            "{}: exporting the readable part only: {why}",
            input.display()
        );
    }
    let mut writer = RecordingWriter::create(
        output,
        &graph,
        WriterOptions {
            encoding: MessageEncoding::Json,
            chunk_bytes: 1024 * 1024,
            // Offline: chunks close by size only.
            flush_after_ns: u64::MAX,
        },
    )?;
    for m in reader
        .info()
        .metadata
        .iter()
        .filter(|m| m.name != METADATA_NAME)
    {
        writer.add_metadata(&m.name, m.entries.clone())?;
    }
    for m in reader.messages()? {
        let sample = m.sample()?;
        writer.write(&m.channel.key, &sample, &m.data, 0)?;
    }
    writer.finish()
}
