//! Training data from recordings: the preprocessor's offline path.
//!
//! A recording holds the bridges' raw outputs. Training applies exactly what the live
//! preprocessor applies (the causal median filter of the `signal` crate), then resamples the
//! joints and the joystick tilt onto N evenly spaced instants of the demonstration, which is how
//! the HSI2020 demonstrations were prepared (median filter, cubic interpolation to 200 samples).
use graph::Graph;
use mrd::data::Demonstration;
use mrd::matrix::Matrix;
use msg::{
    Body, Header, JointState, JointVector, Sample, WheelchairCommand, WheelchairState, JOINT_NAMES,
};
use operator::{OperatorKind, Port};
use record::{
    GraphMeta, MessageEncoding, RecordError, RecordingReader, RecordingWriter, WriterOptions,
};
use serde::{Deserialize, Serialize};
use signal::{cubic_resample, median_filter};
use std::path::{Path, PathBuf};
use whill::chair::Motion;
use whill_bridge::WhillBridgeParams;

/// How recordings become training rows.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OfflinePreprocess {
    /// Causal median window over the raw joint stream (the live preprocessor's default).
    pub median_window: usize,
    /// Rows per demonstration after resampling.
    pub samples: usize,
}

impl Default for OfflinePreprocess {
    fn default() -> Self {
        Self {
            median_window: preprocessor::PreprocessorParams::default().median_window,
            samples: 200,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error(transparent)]
    Record(#[from] RecordError),
    #[error(
        "{}: no `{what}` samples (channels: {channels}); record a demonstration with the {what} running",
        path.display()
    )]
    Missing {
        path: PathBuf,
        what: &'static str,
        channels: String,
    },
    #[error("{}: the demonstration has only {have} joint samples, fewer than the {want} rows asked for", path.display())]
    TooShort {
        path: PathBuf,
        have: usize,
        want: usize,
    },
    #[error("{}: the chair was never driven: every tilt the WHILL bridge applied is 0; record the demonstration again, driving the chair with the teleop device (dead-man held) while the arms pull the shirt down the torso", path.display())]
    NoJoystickMotion { path: PathBuf },
    #[error("{}: the arms did not move: no joint moved more than {moved_rad:.3} rad, less than the {MIN_ARM_MOTION_RAD} rad a dressing takes; record again, moving the arms through the dressing (squeeze the cuffs for zero-g)", path.display())]
    NoArmMotion { path: PathBuf, moved_rad: f64 },
    #[error("{}: the joint stream stalled for {gap_s:.2} s, {at_s:.1} s into the recording; check the Baxter bridge's link (`dressflow ps`) and record again", path.display())]
    StalledJoints {
        path: PathBuf,
        gap_s: f64,
        at_s: f64,
    },
    #[error("{}: {problem}", path.display())]
    Model { problem: String, path: PathBuf },
    #[error(transparent)]
    Csv(#[from] mrd::data::DataError),
}

/// The key of the recorded graph's node of `kind`'s `output`: found through the graph stored
/// in the recording, so node ids other than the defaults work too.
fn source_key(reader: &RecordingReader, kind: &OperatorKind, output: Port) -> Option<String> {
    let meta = reader.graph().ok()?;
    let graph: Graph = serde_yaml::from_str(&meta.yaml).ok()?;
    let node = graph.nodes.iter().find(|n| n.operator == kind.name)?;
    Some(graph.key(&node.id, output.name))
}

/// (stamp, values) of every sample on `key`, in stamp order.
fn series(
    reader: &RecordingReader,
    key: &str,
    values: impl Fn(&Body) -> Option<Vec<f64>>,
) -> Result<Vec<(u64, Vec<f64>)>, DatasetError> {
    let mut out = Vec::new();
    for m in reader.messages_by_time()? {
        if m.channel.key == key {
            if let Some(v) = values(&m.sample()?.body) {
                out.push((m.log_time_ns, v));
            }
        }
    }
    Ok(out)
}

/// One recording → one demonstration of `pre.samples` rows (joints in dressflow order).
pub fn demonstration(path: &Path, pre: &OfflinePreprocess) -> Result<Demonstration, DatasetError> {
    let reader = RecordingReader::open(path)?;
    let find =
        |kind: &'static OperatorKind, output: Port, values: &dyn Fn(&Body) -> Option<Vec<f64>>| {
            let missing = || DatasetError::Missing {
                path: path.into(),
                what: kind.name,
                channels: reader
                    .info()
                    .channels
                    .iter()
                    .map(|c| c.channel.key.clone())
                    .collect::<Vec<_>>()
                    .join(", "),
            };
            let key = source_key(&reader, kind, output).ok_or_else(missing)?;
            let s = series(&reader, &key, values)?;
            if s.is_empty() {
                return Err(missing());
            }
            Ok(s)
        };
    // Raw joint states (the bridge's, not the preprocessor's: the filter is applied here).
    let joints = find(
        &baxter_bridge::KIND,
        baxter_bridge::JOINT_STATE,
        &|b| match b {
            Body::JointState(js) => Some(js.positions.to_vec()),
            _ => None,
        },
    )?;
    // The joystick tilt the demonstrator gave, as the WHILL bridge applied it.
    let tilt = find(&whill_bridge::KIND, whill_bridge::STATE, &|b| match b {
        Body::WheelchairState(ws) => Some(vec![f64::from(ws.applied.forward)]),
        _ => None,
    })?;
    if joints.len() < pre.samples {
        return Err(DatasetError::TooShort {
            path: path.into(),
            have: joints.len(),
            want: pre.samples,
        });
    }
    check_demonstrated(path, &joints, &tilt)?;
    let (t0, t1) = (joints[0].0, joints[joints.len() - 1].0);
    let at: Vec<f64> = (0..pre.samples)
        .map(|i| i as f64 / (pre.samples - 1).max(1) as f64)
        .collect();
    let norm = |t: u64| (t.saturating_sub(t0)) as f64 / (t1 - t0).max(1) as f64;
    let resample = |s: &[(u64, Vec<f64>)], width: usize| -> Vec<Vec<f64>> {
        let rows: Vec<Vec<f64>> = s.iter().map(|(_, v)| v.clone()).collect();
        let filtered = median_filter(&rows, pre.median_window);
        let t: Vec<f64> = dedup_times(s.iter().map(|(t, _)| norm(*t)).collect());
        let cols: Vec<Vec<f64>> = (0..width)
            .map(|c| cubic_resample(&t, &filtered.iter().map(|r| r[c]).collect::<Vec<_>>(), &at))
            .collect();
        (0..at.len())
            .map(|i| cols.iter().map(|c| c[i]).collect())
            .collect()
    };
    let joint_rows = resample(&joints, JOINT_NAMES.len());
    let whill: Vec<f64> = resample(&tilt, 1).into_iter().map(|r| r[0]).collect();
    let joints = Matrix::from_rows(&joint_rows).map_err(|e| DatasetError::Model {
        problem: e.to_string(),
        path: path.into(),
    })?;
    Ok(Demonstration {
        joints,
        joint_names: JOINT_NAMES.iter().map(|s| s.to_string()).collect(),
        whill,
    })
}

/// The smallest range of some joint over a demonstration: a dressing moves the arms far more.
const MIN_ARM_MOTION_RAD: f64 = 0.1;
/// A gap between joint states longer than this many typical intervals is a stall...
const STALL_INTERVALS: f64 = 20.0;
/// ...if it is also longer than this (s).
const STALL_MIN_S: f64 = 0.5;

/// Refuses recordings that are not a demonstration a model can learn from: the chair never
/// driven, the arms never moved, or the joint stream stalled (the spline would bridge the gap
/// with motion nobody made).
fn check_demonstrated(
    path: &Path,
    joints: &[(u64, Vec<f64>)],
    tilt: &[(u64, Vec<f64>)],
) -> Result<(), DatasetError> {
    if tilt.iter().all(|(_, v)| v[0] == 0.0) {
        return Err(DatasetError::NoJoystickMotion { path: path.into() });
    }
    let moved_rad = (0..JOINT_NAMES.len())
        .map(|j| {
            let (lo, hi) = joints
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), (_, q)| {
                    (lo.min(q[j]), hi.max(q[j]))
                });
            hi - lo
        })
        .fold(0.0, f64::max);
    if moved_rad.is_nan() || moved_rad < MIN_ARM_MOTION_RAD {
        return Err(DatasetError::NoArmMotion {
            path: path.into(),
            moved_rad,
        });
    }
    let intervals: Vec<(u64, u64)> = joints
        .windows(2)
        .map(|w| (w[0].0, w[1].0.saturating_sub(w[0].0)))
        .collect();
    let Some(&(longest_at, longest)) = intervals.iter().max_by_key(|(_, gap)| *gap) else {
        return Ok(());
    };
    let mut sorted: Vec<u64> = intervals.iter().map(|(_, gap)| *gap).collect();
    sorted.sort_unstable();
    let typical_s = sorted[sorted.len() / 2] as f64 * 1e-9;
    let gap_s = longest as f64 * 1e-9;
    if gap_s > STALL_MIN_S && gap_s > STALL_INTERVALS * typical_s {
        return Err(DatasetError::StalledJoints {
            path: path.into(),
            gap_s,
            at_s: (longest_at - joints[0].0) as f64 * 1e-9,
        });
    }
    Ok(())
}

/// Strictly increasing times for the spline: equal stamps are nudged apart by a hair.
fn dedup_times(mut t: Vec<f64>) -> Vec<f64> {
    for i in 1..t.len() {
        if t[i] <= t[i - 1] {
            t[i] = t[i - 1] + 1e-12;
        }
    }
    t
}

/// Several recordings → one demonstration whose rows are theirs in turn.
pub fn demonstrations(
    paths: &[PathBuf],
    pre: &OfflinePreprocess,
) -> Result<Demonstration, DatasetError> {
    let mut parts = paths.iter().map(|p| demonstration(p, pre));
    let mut all = parts.next().ok_or_else(|| DatasetError::Missing {
        path: PathBuf::from("<no recordings>"),
        what: "recording",
        channels: String::new(),
    })??;
    for part in parts {
        let part = part?;
        let mut rows: Vec<Vec<f64>> = (0..all.joints.rows())
            .map(|r| all.joints.row(r).to_vec())
            .collect();
        rows.extend((0..part.joints.rows()).map(|r| part.joints.row(r).to_vec()));
        all.joints = Matrix::from_rows(&rows).map_err(|e| DatasetError::Model {
            problem: e.to_string(),
            path: PathBuf::new(),
        })?;
        all.whill.extend(part.whill);
    }
    Ok(all)
}

/// Stamps of written demonstrations start at a fixed epoch, so the same input writes the same
/// bytes.
const DEMONSTRATION_EPOCH_NS: u64 = 1_700_000_000_000_000_000;

/// Writes a demonstration as the two bridges would have published it: joint states, and the
/// WHILL's state as the simulator's chair model rolls under the demonstrated tilt.
pub struct DemonstrationWriter {
    writer: RecordingWriter,
    /// The two bridges' channels: joint states, then WHILL states.
    channels: [Channel; 2],
    chair: Motion,
    start_distance_m: f64,
    last_ns: Option<u64>,
}

/// One producer's output: its key, its node id, and the next sequence number.
struct Channel {
    key: String,
    source: &'static str,
    seq: u64,
}

const JOINTS: usize = 0;
const WHILL: usize = 1;

impl DemonstrationWriter {
    /// A new recording of `graph` with `note` (say where the demonstration comes from).
    pub fn create(
        path: &Path,
        graph: &GraphMeta,
        start_distance_m: f64,
        note: &str,
    ) -> Result<DemonstrationWriter, RecordError> {
        let mut writer = RecordingWriter::create(
            path,
            graph,
            WriterOptions {
                encoding: MessageEncoding::Wire,
                chunk_bytes: 256 * 1024,
                flush_after_ns: u64::MAX,
            },
        )?;
        writer.add_note(0, note)?;
        let chair = WhillBridgeParams::default();
        Ok(DemonstrationWriter {
            writer,
            channels: [
                (&baxter_bridge::KIND, baxter_bridge::JOINT_STATE),
                (&whill_bridge::KIND, whill_bridge::STATE),
            ]
            .map(|(kind, output)| Channel {
                key: graph::keys::data(&graph.name, kind.name, output.name),
                source: kind.name,
                seq: 0,
            }),
            chair: Motion::new(chair.max_speed_mps, chair.max_accel_mps2),
            start_distance_m,
            last_ns: None,
        })
    }

    /// The demonstration `offset_ns` after its start: the arms at `joints` (dressflow order)
    /// and the joystick at `tilt`; the WHILL's state too if `with_whill`.
    pub fn write(
        &mut self,
        offset_ns: u64,
        joints: &JointVector,
        tilt: f64,
        with_whill: bool,
    ) -> Result<(), RecordError> {
        let forward = tilt.round().clamp(-100.0, 100.0) as i8;
        let dt = self
            .last_ns
            .map_or(0.0, |t| offset_ns.saturating_sub(t) as f64 * 1e-9);
        self.last_ns = Some(offset_ns);
        self.chair.advance(forward, dt);
        let stamp = DEMONSTRATION_EPOCH_NS + offset_ns;
        let joint_state = Body::JointState(JointState {
            positions: *joints,
            velocities: None,
        });
        self.put(JOINTS, stamp, joint_state)?;
        if with_whill {
            let state = Body::WheelchairState(WheelchairState {
                speed_mps: self.chair.speed_mps,
                travelled_m: self.chair.travelled_m,
                distance_to_robot_m: Some(self.start_distance_m - self.chair.travelled_m),
                distance_uncertainty_m: None,
                applied: WheelchairCommand {
                    forward,
                    sideways: 0,
                },
                powered: true,
                host_control: false,
            });
            self.put(WHILL, stamp, state)?;
        }
        Ok(())
    }

    fn put(&mut self, channel: usize, stamp_ns: u64, body: Body) -> Result<(), RecordError> {
        let ch = &mut self.channels[channel];
        let sample = Sample {
            header: Header {
                seq: ch.seq,
                stamp_ns,
                source: ch.source.into(),
                instance: 0,
                generation: 0,
            },
            body,
        };
        ch.seq += 1;
        self.writer
            .write(&ch.key, &sample, &sample.encode(), stamp_ns)
    }

    pub fn finish(self) -> Result<(), RecordError> {
        self.writer.finish().map(|_| ())
    }
}

/// An HSI2020 CSV pair (`joint_angles_N.csv`, `whill_movement_N.csv`) as a recording of the
/// bridges, its rows spread evenly over `duration_s` (the files' timestamps are normalised).
pub fn import_csv_demonstration(
    joints_csv: &Path,
    whill_csv: &Path,
    duration_s: f64,
    out: &Path,
    graph: &GraphMeta,
) -> Result<usize, DatasetError> {
    let demo = mrd::data::load_demonstration(joints_csv, whill_csv, 1)?;
    let columns = demo
        .joint_names
        .iter()
        .map(|n| {
            JOINT_NAMES
                .iter()
                .position(|j| j == n)
                .ok_or_else(|| DatasetError::Model {
                    problem: format!("column `{n}` is not a Baxter arm joint"),
                    path: joints_csv.into(),
                })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let mut w = DemonstrationWriter::create(
        out,
        graph,
        whill_bridge::SIM_START_DISTANCE_M,
        &format!(
            "demonstration imported from {} and {}",
            joints_csv.display(),
            whill_csv.display()
        ),
    )?;
    let n = demo.whill.len();
    for (i, &tilt) in demo.whill.iter().enumerate() {
        let mut q = [0.0; 14];
        for (&v, &j) in demo.joints.row(i).iter().zip(&columns) {
            q[j] = v;
        }
        let offset = (duration_s * 1e9 * i as f64 / (n - 1).max(1) as f64) as u64;
        w.write(offset, &q, tilt, true)?;
    }
    w.finish()?;
    Ok(n)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 10 s demonstration at 100 Hz: the arms sweep `sweep_rad`, the joystick gives `tilt`,
    /// and no joint state is written during `gap` (s).
    fn write(name: &str, sweep_rad: f64, tilt: f64, gap: (f64, f64)) -> PathBuf {
        let path = std::env::temp_dir().join(format!("{name}-{}.mcap", std::process::id()));
        let _ = std::fs::remove_file(&path);
        let graph = GraphMeta {
            name: "dressing".into(),
            yaml: graph::DEFAULT_GRAPH.into(),
        };
        let mut w = DemonstrationWriter::create(&path, &graph, 1.0, "test").unwrap();
        for i in 0..1000u64 {
            let t = i as f64 * 0.01;
            if (gap.0..gap.1).contains(&t) {
                continue;
            }
            let q = [sweep_rad * t / 10.0; 14];
            w.write(i * 10_000_000, &q, if t > 5.0 { tilt } else { 0.0 }, true)
                .unwrap();
        }
        w.finish().unwrap();
        path
    }

    #[test]
    fn a_demonstration_with_arm_and_joystick_motion_trains() {
        let path = write("demonstrated", 1.0, 6.0, (0.0, 0.0));
        let demo = demonstration(&path, &OfflinePreprocess::default()).unwrap();
        assert_eq!(demo.whill.len(), 200);
        assert!(demo.whill.iter().any(|&t| t > 5.0));
    }

    #[test]
    fn recordings_without_joystick_or_arm_motion_or_with_a_stalled_joint_stream_are_refused() {
        let pre = OfflinePreprocess::default();
        let path = write("no-joystick", 1.0, 0.0, (0.0, 0.0));
        let e = demonstration(&path, &pre).unwrap_err();
        assert!(matches!(e, DatasetError::NoJoystickMotion { .. }), "{e}");
        assert!(e.to_string().contains("the chair was never driven"), "{e}");

        let path = write("no-arms", 0.05, 6.0, (0.0, 0.0));
        let e = demonstration(&path, &pre).unwrap_err();
        assert!(
            matches!(e, DatasetError::NoArmMotion { moved_rad, .. } if (moved_rad - 0.05).abs() < 1e-3),
            "{e}"
        );

        let path = write("stalled", 1.0, 6.0, (3.0, 4.2));
        let e = demonstration(&path, &pre).unwrap_err();
        let DatasetError::StalledJoints { gap_s, at_s, .. } = e else {
            panic!("{e}");
        };
        assert!(
            (gap_s - 1.21).abs() < 0.02 && (at_s - 2.99).abs() < 0.02,
            "{gap_s} s at {at_s} s"
        );
        // A shorter gap, well within what the spline bridges, is not a stall.
        let path = write("hiccup", 1.0, 6.0, (3.0, 3.3));
        demonstration(&path, &pre).unwrap();
    }
}
