//! Demonstrations: `demo record` records one on the robot (or in simulation), `synth-demo`
//! writes a synthetic one, `import` turns the HSI2020 CSV files into one.
use crate::graph_commands::{run_session, SessionArgs};
use anyhow::Context as _;
use clap::{Args, Subcommand};
use dressing::catalog::CATALOG;
use dressing::synth::{self, DemoOptions};
use graph::{LoadedGraph, DEFAULT_GRAPH, DEMONSTRATION_GRAPH};
use msg::{Body, JointVector, Sample};
use operator::lock;
use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;

#[derive(Args)]
pub struct SynthDemoArgs {
    /// Output recording (refused if it exists).
    #[arg(short, long, default_value = "recordings/demo.mcap")]
    pub out: PathBuf,
    /// Seed of the subject and the sensor noise.
    #[arg(long, default_value_t = 3)]
    pub seed: u64,
    /// Length of the demonstration (s).
    #[arg(long, default_value_t = 40.0)]
    pub duration: f64,
}

pub fn synth_demo(a: SynthDemoArgs) -> anyhow::Result<()> {
    if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let opts = DemoOptions {
        seed: a.seed,
        duration_s: a.duration,
        ..Default::default()
    };
    let subject = synth::write_demo(&a.out, &opts, DEFAULT_GRAPH)?;
    println!(
        "{}: synthetic demonstration, seed {}, {:.0} s, subject {subject:?}",
        a.out.display(),
        a.seed,
        a.duration
    );
    Ok(())
}

#[derive(Args)]
pub struct ImportArgs {
    /// Joint-angle CSV (timestamp + 14 joints, HSI2020 layout).
    #[arg(long)]
    pub joints: PathBuf,
    /// WHILL movement CSV (timestamp,movement), rows paired with --joints by index.
    #[arg(long)]
    pub whill: PathBuf,
    /// Output recording (refused if it exists).
    #[arg(short, long)]
    pub out: PathBuf,
    /// Length the rows are spread over (s): the HSI2020 files' timestamps are normalised.
    #[arg(long, default_value_t = 40.0)]
    pub duration: f64,
}

/// A demonstration from CSV files as a recording of the bridges, to replay through a graph.
pub fn import(a: ImportArgs) -> anyhow::Result<()> {
    if !(a.duration.is_finite() && a.duration > 0.0) {
        anyhow::bail!(
            "--duration must be a positive number of seconds, got {}",
            a.duration
        );
    }
    let graph = graph::LoadedGraph::load_default(None, CATALOG)?;
    let rows = dressing::dataset::import_csv_demonstration(
        &a.joints,
        &a.whill,
        a.duration,
        &a.out,
        &record::GraphMeta {
            name: graph.graph.graph.clone(),
            yaml: graph.text.clone(),
        },
    )?;
    println!(
        "{}: {rows} rows from {} and {} over {:.0} s",
        a.out.display(),
        a.joints.display(),
        a.whill.display(),
        a.duration
    );
    Ok(())
}

#[derive(Subcommand)]
pub enum DemoCommand {
    /// Record a demonstration to train from: the expert moves the arms while a person drives
    /// the chair with the teleop device; ends on Enter, Ctrl-C or after --duration.
    Record(RecordArgs),
}

#[derive(Args)]
pub struct RecordArgs {
    /// Demonstration graph (default ./dataflow.demo.yaml, else the embedded one: in simulation).
    pub file: Option<PathBuf>,
    #[command(flatten)]
    pub session: SessionArgs,
}

pub fn demo(command: DemoCommand) -> anyhow::Result<()> {
    match command {
        DemoCommand::Record(a) => record(a),
    }
}

fn record(a: RecordArgs) -> anyhow::Result<()> {
    let g = LoadedGraph::load_or_embedded(
        a.file.as_deref(),
        "dataflow.demo.yaml",
        DEMONSTRATION_GRAPH,
        CATALOG,
    )?;
    let seen = Arc::new(Mutex::new(Seen::default()));
    eprintln!("recording a demonstration: press Enter (or Ctrl-C) to end it");
    let summary = run_session(g, &a.session, true, |session, graph| {
        let subscribers = seen_by(session, graph, &seen);
        let mut shown = RecordingLine::new();
        let seen = seen.clone();
        move |elapsed_ns| {
            let _keep = &subscribers;
            shown.line(elapsed_ns, &lock(&seen))
        }
    })?;
    let seen = lock(&seen).clone();
    println!(
        "demonstration: {:.1} s, {} joint states (arms moved up to {:.2} rad), chair driven at up to {} over {:.3} m",
        summary.duration_s,
        seen.joint_states,
        seen.arm_range_rad(),
        seen.max_tilt,
        summary.distance_m
    );
    match &summary.recording {
        Some(rec) => println!(
            "recorded in {}; train from it with:\n  dressflow train {} --starts 6 -o models/mine.mrd",
            rec.display(),
            rec.display()
        ),
        None => anyhow::bail!(
            "the graph has no recorder that reported its file: add a `recorder` node to record the demonstration"
        ),
    }
    Ok(())
}

/// What the demonstration's bridges published so far.
#[derive(Clone, Debug, Default)]
struct Seen {
    joint_states: u64,
    lowest: Option<JointVector>,
    highest: Option<JointVector>,
    /// The newest joint state, and the one shown last (for the arms' speed).
    newest: Option<(u64, JointVector)>,
    tilt: i8,
    max_tilt: i8,
    distance_m: Option<f64>,
}

impl Seen {
    /// How far the joint that moved most moved.
    fn arm_range_rad(&self) -> f64 {
        match (self.lowest, self.highest) {
            (Some(lo), Some(hi)) => lo.iter().zip(&hi).map(|(l, h)| h - l).fold(0.0, f64::max),
            _ => 0.0,
        }
    }

    fn take(&mut self, sample: &Sample) {
        match &sample.body {
            Body::JointState(js) => {
                self.joint_states += 1;
                let q = js.positions;
                let lo = self.lowest.get_or_insert(q);
                let hi = self.highest.get_or_insert(q);
                for j in 0..q.len() {
                    lo[j] = lo[j].min(q[j]);
                    hi[j] = hi[j].max(q[j]);
                }
                self.newest = Some((sample.header.stamp_ns, q));
            }
            Body::WheelchairState(ws) => {
                self.tilt = ws.applied.forward;
                self.max_tilt = self.max_tilt.max(ws.applied.forward);
                self.distance_m = ws.distance_to_robot_m;
            }
            _ => {}
        }
    }
}

/// Subscribes to the joint states of every Baxter bridge and the states of every WHILL bridge
/// of the graph (found by kind, whatever their ids).
fn seen_by(
    session: &zenoh::Session,
    graph: &graph::Graph,
    seen: &Arc<Mutex<Seen>>,
) -> Vec<zenoh::pubsub::Subscriber<()>> {
    let keys = graph.nodes.iter().filter_map(|n| {
        let output = match n.operator.as_str() {
            k if k == baxter_bridge::KIND.name => baxter_bridge::JOINT_STATE,
            k if k == whill_bridge::KIND.name => whill_bridge::STATE,
            _ => return None,
        };
        Some(graph.key(&n.id, output.name))
    });
    keys.filter_map(|key| {
        let seen = seen.clone();
        session
            .declare_subscriber(key)
            .callback(move |s| {
                if let Ok(sample) = Sample::decode(&s.payload().to_bytes()) {
                    lock(&seen).take(&sample);
                }
            })
            .wait()
            .ok()
    })
    .collect()
}

/// What the progress line shows of the demonstration as it is recorded (the arms' speed,
/// the tilt, the chair's distance, the elapsed time), renewed twice a second; when stderr
/// is not a terminal, the same as a log line every 5 s of graph time.
struct RecordingLine {
    terminal: bool,
    shown_at: Option<Instant>,
    logged_ns: u64,
    last: Option<(u64, JointVector)>,
    text: String,
}

impl RecordingLine {
    fn new() -> RecordingLine {
        RecordingLine {
            terminal: std::io::stderr().is_terminal(),
            shown_at: None,
            logged_ns: 0,
            last: None,
            text: String::new(),
        }
    }

    fn line(&mut self, elapsed_ns: u64, seen: &Seen) -> String {
        let due = if self.terminal {
            self.shown_at
                .is_none_or(|t| t.elapsed() >= Duration::from_millis(500))
        } else {
            elapsed_ns >= self.logged_ns + 5_000_000_000
        };
        if !due {
            return self.text.clone();
        }
        self.shown_at = Some(Instant::now());
        self.logged_ns = elapsed_ns;
        // The arms' speed: the fastest joint between this line and the previous one.
        let speed = match (self.last, seen.newest) {
            (Some((t0, a)), Some((t1, b))) if t1 > t0 => {
                let dt = (t1 - t0) as f64 * 1e-9;
                a.iter()
                    .zip(&b)
                    .map(|(x, y)| (y - x).abs() / dt)
                    .fold(0.0, f64::max)
            }
            _ => 0.0,
        };
        self.last = seen.newest;
        let distance = seen
            .distance_m
            .map_or("unknown".to_string(), |d| format!("{d:.2} m"));
        let elapsed_s = elapsed_ns as f64 * 1e-9;
        self.text = format!(
            "{elapsed_s:6.1} s  arms {speed:5.2} rad/s  tilt {:>3}  chair to robot {distance}  {} joint states",
            seen.tilt, seen.joint_states
        );
        if !self.terminal {
            tracing::info!(
                elapsed_s,
                arm_speed_rad_s = speed,
                tilt = seen.tilt,
                %distance,
                joint_states = seen.joint_states,
                "recording the demonstration"
            );
        }
        self.text.clone()
    }
}
