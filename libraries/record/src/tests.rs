//! Writer → reader round trips, kills simulated by truncation, and export.
use super::*;
use msg::{Body, Clock, Header, JointState, MsgType, Sample, WheelchairCommand};
use std::path::PathBuf;

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("dressflow-record-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn graph() -> GraphMeta {
    GraphMeta {
        name: "g".into(),
        yaml: "graph: g\nnodes: []\n".into(),
    }
}

fn sample(i: u64) -> (String, Sample) {
    let (key, body) = match i % 3 {
        0 => (
            "dressflow/g/a/joints",
            Body::JointState(JointState {
                positions: [i as f64; 14],
                velocities: None,
            }),
        ),
        1 => (
            "dressflow/g/b/command",
            Body::WheelchairCommand(WheelchairCommand {
                forward: (i % 100) as i8,
                sideways: 0,
            }),
        ),
        _ => (
            "dressflow/g/c/clock",
            Body::Clock(Clock {
                now_ns: i,
                speed: f64::NAN,
            }),
        ),
    };
    let header = Header {
        seq: i / 3,
        // Not monotonic across keys, as from several producers.
        stamp_ns: 1_000 * i + 500 * (i % 3),
        source: key.split('/').nth(2).unwrap().into(),
        instance: 1,
        generation: 0,
    };
    (key.into(), Sample { header, body })
}

fn options(chunk_bytes: usize) -> WriterOptions {
    WriterOptions {
        encoding: MessageEncoding::Wire,
        chunk_bytes,
        flush_after_ns: u64::MAX,
    }
}

fn write(path: &std::path::Path, n: u64, chunk_bytes: usize) -> RecordingWriter {
    let mut w = RecordingWriter::create(path, &graph(), options(chunk_bytes)).unwrap();
    for i in 0..n {
        let (key, s) = sample(i);
        w.write(&key, &s, &s.encode(), 0).unwrap();
    }
    w
}

#[test]
fn round_trip_keeps_bytes_channels_metadata() {
    let dir = temp_dir("round-trip");
    let path = dir.join("r.mcap");
    let mut w = write(&path, 30, 1024);
    w.add_note(7, "swapped").unwrap();
    let stats = w.finish().unwrap();
    assert_eq!((stats.messages, stats.channels), (30, 3));

    let r = RecordingReader::open(&path).unwrap();
    let info = r.info();
    assert!(info.complete && info.stopped.is_none(), "{info:?}");
    assert_eq!(info.messages, 30);
    assert!(info.chunks >= 2);
    let types: Vec<_> = info
        .channels
        .iter()
        .map(|c| (c.channel.msg_type, c.messages))
        .collect();
    assert_eq!(
        types,
        [
            (Some(MsgType::JointState), 10),
            (Some(MsgType::WheelchairCommand), 10),
            (Some(MsgType::Clock), 10)
        ]
    );
    assert_eq!(r.graph().unwrap(), graph());
    assert!(info
        .metadata
        .iter()
        .any(|m| m.name == NOTE_METADATA_NAME && m.entries["text"] == "swapped"));

    let in_order: Vec<_> = r.messages().unwrap().collect();
    for (i, m) in in_order.iter().enumerate() {
        let (key, s) = sample(i as u64);
        assert_eq!(m.channel.key, key);
        assert_eq!(m.data, s.encode());
        assert_eq!(m.log_time_ns, s.header.stamp_ns);
    }
    let by_time = r.messages_by_time().unwrap();
    assert!(by_time
        .windows(2)
        .all(|p| p[0].log_time_ns <= p[1].log_time_ns));
    assert_eq!(by_time.len(), 30);
}

#[test]
fn killed_writer_reads_up_to_last_flushed_chunk() {
    let dir = temp_dir("killed");
    let path = dir.join("k.mcap");
    let mut w = write(&path, 40, 1024);
    w.flush().unwrap();
    let flushed = w.stats().flushed_messages;
    assert_eq!(flushed, 40);
    for i in 40..45 {
        let (key, s) = sample(i);
        w.write(&key, &s, &s.encode(), 0).unwrap();
    }
    // What SIGKILL does: no finish, no flush of the open chunk or the BufWriter.
    std::mem::forget(w);
    let info = RecordingReader::open(&path).unwrap().info().clone();
    assert_eq!(info.messages, flushed);
    assert!(!info.complete);

    // Cut a finished file anywhere: it always reads, and never more than it holds.
    let full_path = dir.join("full.mcap");
    write(&full_path, 40, 1024).finish().unwrap();
    let full = std::fs::read(&full_path).unwrap();
    let mut last = 0;
    for cut in (8..full.len()).step_by(97) {
        let p = dir.join("cut.mcap");
        std::fs::write(&p, &full[..cut]).unwrap();
        let info = RecordingReader::open(&p).unwrap().info().clone();
        assert!(info.readable_bytes <= cut as u64);
        assert!(info.messages >= last, "cut at {cut}: {info:?}");
        last = info.messages;
    }
    assert_eq!(last, 40);
}

#[test]
fn export_writes_json_matching_the_schema_shape() {
    let dir = temp_dir("export");
    let (rec, out) = (dir.join("r.mcap"), dir.join("r.json.mcap"));
    write(&rec, 9, 4096).finish().unwrap();
    let stats = export(&rec, &out).unwrap();
    assert_eq!(stats.messages, 9);
    let r = RecordingReader::open(&out).unwrap();
    assert!(r.info().complete);
    for m in r.messages().unwrap() {
        assert_eq!(m.channel.message_encoding, JSON_ENCODING);
        assert_eq!(m.channel.schema_encoding, SCHEMA_ENCODING);
        let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        let t = m.channel.msg_type.unwrap();
        assert_eq!(v["type"], t.name());
        let schema = sample_json_schema(t);
        for field in schema["required"].as_array().unwrap() {
            assert!(v.get(field.as_str().unwrap()).is_some(), "{v}");
        }
        assert!(m.sample().is_err(), "JSON is not wire bytes");
    }
    assert!(matches!(
        export(&rec, &out),
        Err(RecordError::Exists { .. })
    ));
}

#[test]
fn not_mcap_is_an_error_naming_the_file() {
    let dir = temp_dir("garbage");
    let p = dir.join("x.mcap");
    std::fs::write(&p, b"hello world, not mcap").unwrap();
    let e = RecordingReader::open(&p).err().unwrap().to_string();
    assert!(e.contains("x.mcap"), "{e}");
}
