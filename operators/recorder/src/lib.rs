//! The recorder operator: every data sample of the graph goes into one MCAP file.
//!
//! The runtime hands it every sample on `dressflow/<graph>/**` with its wire bytes (the kind
//! has `records_all`); they are stored unchanged, stamped with their graph time. Chunks are
//! written out by size and by age (graph time), so a SIGKILL loses at most the last
//! `flush_ms`; a SIGTERM or SIGINT finishes the file with its index.
//!
//! A hot-swapped recorder (generation g > 0) writes part g + 1 of the session into a new file
//! (`...-part<N>.mcap`) beside the old one, which finishes its file when it is stopped. Both
//! record during the swap's overlap, so the parts together hold every sample; samples in
//! both are the same (source, seq) pair, with the same bytes.
mod params;
use msg::Sample;
use operator::{Context, Event, Operator, StepError};
pub use params::*;
use record::{
    available_path, with_suffix, GraphMeta, MessageEncoding, RecordError, RecordingWriter,
    WriterOptions, SESSION_METADATA_NAME,
};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use tracing::{error, info, warn};

/// Where the recording goes.
enum Target {
    /// The `file` param: opened at start.
    File,
    /// A name from the first sample's stamp in this folder, opened on the first sample.
    Dir(PathBuf),
}

/// Which file of a recording session this recorder writes.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SessionPart {
    /// The launch's id, shared by every part.
    pub session: String,
    /// The recorder's hot-swap generation: it writes part `generation + 1`.
    pub generation: u32,
}

impl SessionPart {
    fn part(&self) -> u32 {
        self.generation + 1
    }

    /// `base` for the first part, `<stem>-part<N>.<ext>` for later ones.
    fn file_name(&self, base: &Path) -> PathBuf {
        if self.generation == 0 {
            return base.to_path_buf();
        }
        with_suffix(base, &format!("-part{}", self.part()))
    }

    fn metadata(&self) -> BTreeMap<String, String> {
        let mut m = BTreeMap::from([
            ("session".to_string(), self.session.clone()),
            ("part".to_string(), self.part().to_string()),
        ]);
        if let Some(before) = self.generation.checked_sub(1) {
            m.insert("swapped_from_generation".into(), before.to_string());
        }
        m
    }
}

pub struct Recorder {
    target: Target,
    graph: GraphMeta,
    part: SessionPart,
    options: WriterOptions,
    writer: Option<RecordingWriter>,
    /// Samples that could not be stored (after a write failure).
    dropped: u64,
    /// The first failure; afterwards samples are only counted, so the log is not flooded.
    failure: Option<String>,
    /// Highest generation seen per source node, to note hot-swaps in the file.
    generations: HashMap<String, u32>,
}

/// What a recorder reports in its node status (`operator_status`): `launch` reads the file
/// it writes from here.
#[derive(serde::Serialize, serde::Deserialize, Clone, Debug, Default, PartialEq)]
pub struct RecorderStatus {
    pub file: Option<PathBuf>,
    pub messages: u64,
    pub channels: u64,
    pub chunks: u64,
    pub flushed_messages: u64,
    pub dropped: u64,
    pub error: Option<String>,
}

impl Recorder {
    /// Checks that the recording can be written (creating the folder), and opens it now when
    /// `params.file` names it. Paths must already be absolute or relative to the cwd.
    pub fn with_params(
        params: &RecorderParams,
        graph: GraphMeta,
        part: SessionPart,
    ) -> Result<Recorder, String> {
        let options = WriterOptions {
            encoding: MessageEncoding::Wire,
            chunk_bytes: params.chunk_bytes,
            flush_after_ns: params.flush_ms.saturating_mul(1_000_000),
        };
        let mut recorder = Recorder {
            target: Target::File,
            graph,
            part,
            options,
            writer: None,
            dropped: 0,
            failure: None,
            generations: HashMap::new(),
        };
        match &params.file {
            Some(file) => {
                let dir = file.parent().filter(|d| !d.as_os_str().is_empty());
                if let Some(dir) = dir {
                    create_dir(dir)?;
                }
                let path = available_path(&recorder.part.file_name(file));
                recorder.writer = Some(recorder.open(&path).map_err(start_error)?);
            }
            None => {
                create_dir(&params.dir)?;
                probe_writable(&params.dir)?;
                recorder.target = Target::Dir(params.dir.clone());
            }
        }
        Ok(recorder)
    }

    fn open(&self, path: &Path) -> Result<RecordingWriter, RecordError> {
        let mut w = RecordingWriter::create(path, &self.graph, self.options)?;
        w.add_metadata(SESSION_METADATA_NAME, self.part.metadata())?;
        info!(file = %path.display(), part = self.part.part(), "recording");
        Ok(w)
    }

    /// The writer, opening the file named after `stamp_ns` on first use.
    fn writer(&mut self, stamp_ns: u64) -> Result<&mut RecordingWriter, RecordError> {
        if self.writer.is_none() {
            if let Target::Dir(dir) = &self.target {
                let name = format!("{}-{}.mcap", self.graph.name, utc_stamp(stamp_ns));
                let path = available_path(&self.part.file_name(&dir.join(name)));
                self.writer = Some(self.open(&path)?);
            }
        }
        Ok(self.writer.as_mut().expect("opened above or at start"))
    }

    fn record(
        &mut self,
        key: &str,
        sample: &Sample,
        bytes: &[u8],
        now_ns: u64,
    ) -> Result<(), RecordError> {
        let h = &sample.header;
        let swapped = match self.generations.insert(h.source.clone(), h.generation) {
            Some(before) if h.generation > before => Some(before),
            Some(before) => {
                self.generations.insert(h.source.clone(), before);
                None
            }
            None => None,
        };
        let writer = self.writer(h.stamp_ns)?;
        if let Some(before) = swapped {
            writer.add_note(
                h.stamp_ns,
                &format!(
                    "{} hot-swapped: generation {before} -> {} (instance {:016x})",
                    h.source, h.generation, h.instance
                ),
            )?;
        }
        writer.write(key, sample, bytes, now_ns)
    }

    /// Keeps the first failure for status and the log; later samples are only counted.
    fn fail(&mut self, e: RecordError) -> Result<(), StepError> {
        self.dropped += 1;
        if self.failure.is_some() {
            return Ok(());
        }
        self.failure = Some(e.to_string());
        Err(format!("recording stopped, later samples are dropped and counted: {e}").into())
    }
}

impl Operator for Recorder {
    fn step(&mut self, ctx: &mut Context, event: Event<'_>) -> Result<(), StepError> {
        if self.failure.is_some() {
            if let Event::Observed { .. } = event {
                self.dropped += 1;
            }
            return Ok(());
        }
        let result = match event {
            Event::Observed { key, sample, bytes } => self.record(key, sample, bytes, ctx.now_ns()),
            Event::Tick => match &mut self.writer {
                Some(w) => w.poll(ctx.now_ns()),
                None => Ok(()),
            },
            Event::Input { .. } | Event::Liveliness { .. } => Ok(()),
        };
        result.or_else(|e| self.fail(e))
    }

    /// Ticks drive the age-based flush when samples stop coming.
    fn tick_period_ns(&self) -> Option<u64> {
        Some(self.options.flush_after_ns.max(1_000_000))
    }

    fn stop(&mut self, _ctx: &mut Context) {
        let Some(writer) = self.writer.take() else {
            info!("nothing was recorded");
            return;
        };
        let path = writer.path().to_path_buf();
        match writer.finish() {
            Ok(stats) => info!(
                file = %path.display(),
                messages = stats.messages,
                channels = stats.channels,
                chunks = stats.chunks,
                "recording finished"
            ),
            Err(e) => error!(
                "cannot finish {}: {e}; it still reads up to its last complete chunk",
                path.display()
            ),
        }
        if self.dropped > 0 {
            warn!(dropped = self.dropped, "samples were not recorded");
        }
    }

    fn status(&self) -> serde_json::Value {
        let stats = self.writer.as_ref().map(|w| w.stats()).unwrap_or_default();
        serde_json::to_value(RecorderStatus {
            file: self.writer.as_ref().map(|w| w.path().to_path_buf()),
            messages: stats.messages,
            channels: stats.channels,
            chunks: stats.chunks,
            flushed_messages: stats.flushed_messages,
            dropped: self.dropped,
            error: self.failure.clone(),
        })
        .unwrap_or_default()
    }
}

fn start_error(e: RecordError) -> String {
    format!("{e} (set the recorder's `file` or `dir` param to a writable place)")
}

fn create_dir(dir: &Path) -> Result<(), String> {
    std::fs::create_dir_all(dir).map_err(|e| {
        format!(
            "cannot create the recordings folder {}: {e}; set the recorder's `dir` param to a \
             writable folder",
            dir.display()
        )
    })
}

/// Fails at start, not at the first sample, when the folder cannot take files.
fn probe_writable(dir: &Path) -> Result<(), String> {
    let probe = dir.join(format!(".dressflow-recorder-probe-{}", std::process::id()));
    std::fs::File::create(&probe)
        .and_then(|_| std::fs::remove_file(&probe))
        .map_err(|e| {
            format!(
                "cannot write into the recordings folder {}: {e}; fix its permissions or set \
                 the recorder's `dir` param to a writable folder",
                dir.display()
            )
        })
}

/// `YYYYmmdd-HHMMSS` (UTC) of a nanosecond Unix time, for file names.
fn utc_stamp(ns: u64) -> String {
    let secs = ns / 1_000_000_000;
    let (days, rem) = (secs / 86_400, secs % 86_400);
    // Civil date from days since 1970-01-01 (H. Hinnant's algorithm).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}{month:02}{day:02}-{:02}{:02}{:02}",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn later_parts_get_their_own_file_and_name_the_part_before() {
        let first = SessionPart {
            session: "abc".into(),
            generation: 0,
        };
        let third = SessionPart {
            generation: 2,
            ..first.clone()
        };
        let base = Path::new("/r/g-20240229-134507.mcap");
        assert_eq!(first.file_name(base), base);
        assert_eq!(
            third.file_name(base),
            Path::new("/r/g-20240229-134507-part3.mcap")
        );
        assert_eq!(first.metadata().get("part").map(String::as_str), Some("1"));
        assert!(!first.metadata().contains_key("swapped_from_generation"));
        let m = third.metadata();
        assert_eq!(m["session"], "abc");
        assert_eq!(m["part"], "3");
        assert_eq!(m["swapped_from_generation"], "1");
    }

    #[test]
    fn stamps_name_files_in_utc() {
        assert_eq!(utc_stamp(0), "19700101-000000");
        // 2024-02-29 13:45:07 UTC
        assert_eq!(utc_stamp(1_709_214_307_000_000_123), "20240229-134507");
    }

    #[test]
    fn unwritable_dir_is_a_start_error_naming_it() {
        let graph = GraphMeta {
            name: "g".into(),
            yaml: String::new(),
        };
        let params = RecorderParams {
            dir: PathBuf::from("/proc/no-such-dir/recordings"),
            ..Default::default()
        };
        let part = SessionPart {
            session: "s".into(),
            generation: 0,
        };
        let err = Recorder::with_params(&params, graph, part)
            .err()
            .expect("refused");
        assert!(err.contains("/proc/no-such-dir/recordings"), "{err}");
        assert!(err.contains("`dir` param"), "{err}");
    }
}
