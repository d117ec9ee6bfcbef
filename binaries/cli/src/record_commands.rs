//! `export` and `info`: working with recordings made by the recorder node.
use anyhow::Context as _;
use clap::Args;
use record::{self, RecordingInfo, RecordingReader, METADATA_NAME};
use std::path::PathBuf;

#[derive(Args)]
pub struct ExportArgs {
    /// A recording (a truncated one is exported as far as it reads).
    pub input: PathBuf,
    /// The JSON-encoded copy to write; must not exist.
    pub output: PathBuf,
}

#[derive(Args)]
pub struct InfoArgs {
    pub recording: PathBuf,
    /// Print the whole summary as one JSON object.
    #[arg(long)]
    pub json: bool,
}

pub fn export(a: ExportArgs) -> anyhow::Result<()> {
    let stats = record::export(&a.input, &a.output).with_context(|| {
        format!(
            "cannot export {} to {}",
            a.input.display(),
            a.output.display()
        )
    })?;
    tracing::info!(
        messages = stats.messages,
        channels = stats.channels,
        "wrote {}",
        a.output.display()
    );
    Ok(())
}

pub fn info(a: InfoArgs) -> anyhow::Result<()> {
    let reader = RecordingReader::open(&a.recording)?;
    let info = reader.info();
    if a.json {
        println!("{}", serde_json::to_string_pretty(info)?);
    } else {
        print!("{}", describe(info));
    }
    Ok(())
}

/// The human-readable summary `dressflow info` prints.
fn describe(info: &RecordingInfo) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "file       {} ({} bytes)",
        info.path.display(),
        info.file_bytes
    );
    let status = match (&info.stopped, info.complete) {
        (None, true) => "complete".to_string(),
        (None, false) => "no summary (writer did not finish); every record read".to_string(),
        (Some(why), _) => format!(
            "TRUNCATED: read {} of {} bytes: {why}",
            info.readable_bytes, info.file_bytes
        ),
    };
    let _ = writeln!(s, "status     {status}");
    if let Some(g) = info.graph() {
        let _ = writeln!(s, "graph      {}", g.name);
    }
    if let (Some(a), Some(b)) = (info.start_ns, info.end_ns) {
        let _ = writeln!(
            s,
            "duration   {:.3} s (stamps {a} .. {b} ns)",
            (b - a) as f64 * 1e-9
        );
    }
    let _ = writeln!(s, "chunks     {}", info.chunks);
    let _ = writeln!(s, "messages   {}", info.messages);
    let _ = writeln!(s, "channels   {}", info.channels.len());
    let width = info
        .channels
        .iter()
        .map(|c| c.channel.key.len())
        .max()
        .unwrap_or(0);
    for c in &info.channels {
        let _ = writeln!(
            s,
            "  {:width$}  {:>8}  {}  ({})",
            c.channel.key, c.messages, c.channel.schema_name, c.channel.message_encoding
        );
    }
    let _ = writeln!(s, "metadata   {}", info.metadata.len());
    for m in &info.metadata {
        let entries: Vec<String> = m
            .entries
            .iter()
            .map(|(k, v)| match (m.name.as_str(), k.as_str()) {
                (METADATA_NAME, "graph_yaml") => format!("graph_yaml=<{} bytes>", v.len()),
                _ => format!("{k}={v}"),
            })
            .collect();
        let _ = writeln!(s, "  {}: {}", m.name, entries.join(", "));
    }
    s
}
