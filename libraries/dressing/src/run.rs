//! A dressing run as the launcher watches it: when it is over, and how it went.
//!
//! The monitor listens to the graph like any other peer (the chair's state, the gate's status,
//! the predictions, the sampler's trajectory), so it judges a session the same way whether
//! the nodes run on this machine or elsewhere.
use dressing_model::LoadedModel;
use graph::Graph;
use latent_sampler::LatentSamplerParams;
use msg::{Body, SafetyReason, Sample, TrajectoryPhase};
use operator::{lock, OperatorKind, Port};
use safety_gate::SafetyGateParams;
use serde::Serialize;
use signal::linear;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use zenoh::Wait;

/// After the trajectory is done the session ends once the chair has stopped, or after this
/// long in any case (graph time).
const SETTLE_NS: u64 = 500_000_000;
const SETTLE_MAX_NS: u64 = 3_000_000_000;
/// Below this the chair counts as stopped (m/s).
const STOPPED_MPS: f64 = 1e-3;

/// How a session went: what `dressflow launch` prints and writes with `--summary-json`.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct RunSummary {
    /// Graph time from launch to the end of the session.
    pub duration_s: f64,
    /// How far the chair rolled.
    pub distance_m: f64,
    /// The chair's smallest distance to the robot base (None: the bridge reports none).
    pub min_clearance_m: Option<f64>,
    /// The gate's clearance param: `min_clearance_m` must never be below it.
    pub clearance_limit_m: f64,
    /// Largest forward command the gate sent.
    pub max_forward: i8,
    /// Mean absolute error of the predicted tilt against the demonstration's tilt at the same
    /// point of the trajectory, while it played (None: nothing to compare).
    pub tilt_mae: Option<f64>,
    /// How often each reason began to hold the chair (or to limit it).
    pub interventions: BTreeMap<String, u64>,
    /// The recorder's file.
    pub recording: Option<PathBuf>,
    /// The trajectory played to its end (false: stopped early, e.g. by Ctrl-C).
    pub completed: bool,
    /// Declared nodes of other machines that never became live during the session, by
    /// machine: without them the session ran without, say, the chair (its launcher was not
    /// started or could not reach this one).
    pub never_live: BTreeMap<String, Vec<String>>,
}

impl std::fmt::Display for RunSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let opt = |v: Option<f64>, unit: &str| v.map_or("n/a".into(), |v| format!("{v:.3}{unit}"));
        writeln!(
            f,
            "session    {}",
            if self.completed {
                "completed"
            } else {
                "stopped before the trajectory's end"
            }
        )?;
        for (machine, nodes) in &self.never_live {
            writeln!(
                f,
                "absent     {} on {machine} never became live",
                nodes.join(", ")
            )?;
        }
        writeln!(f, "duration   {:.1} s", self.duration_s)?;
        writeln!(f, "distance   {:.3} m", self.distance_m)?;
        writeln!(
            f,
            "clearance  min {} (limit {:.3} m)",
            opt(self.min_clearance_m, " m"),
            self.clearance_limit_m
        )?;
        writeln!(f, "forward    max {}", self.max_forward)?;
        writeln!(f, "tilt MAE   {}", opt(self.tilt_mae, ""))?;
        let list: Vec<String> = self
            .interventions
            .iter()
            .map(|(r, n)| format!("{r} {n}"))
            .collect();
        writeln!(
            f,
            "gate       {}",
            if list.is_empty() {
                "no interventions".into()
            } else {
                list.join(", ")
            }
        )?;
        write!(
            f,
            "recording  {}",
            self.recording
                .as_ref()
                .map_or("none".into(), |p| p.display().to_string())
        )
    }
}

/// What the monitor has seen so far.
#[derive(Default)]
struct Tally {
    travelled: Option<(f64, f64)>,
    speed: f64,
    min_distance: Option<f64>,
    max_forward: i8,
    holding: BTreeSet<SafetyReason>,
    interventions: BTreeMap<SafetyReason, u64>,
    /// The sampler's newest (phase, progress).
    trajectory: Option<(TrajectoryPhase, f64)>,
    done_at_ns: Option<u64>,
    tilt_error: (f64, u64),
}

impl Tally {
    fn take(&mut self, s: &Sample, reference: &DemonstratedTilt) {
        match &s.body {
            Body::WheelchairState(ws) => {
                let first = self.travelled.map_or(ws.travelled_m, |t| t.0);
                self.travelled = Some((first, ws.travelled_m));
                self.speed = ws.speed_mps;
                if let Some(d) = ws.distance_to_robot_m.filter(|d| d.is_finite()) {
                    self.min_distance = Some(self.min_distance.map_or(d, |m: f64| m.min(d)));
                }
            }
            Body::SafetyStatus(st) => {
                self.max_forward = self.max_forward.max(st.forward);
                let now: BTreeSet<SafetyReason> = st.reasons.iter().copied().collect();
                for r in now.difference(&self.holding) {
                    *self.interventions.entry(*r).or_default() += 1;
                }
                self.holding = now;
            }
            Body::LatentPoint(lp) => {
                self.trajectory = Some((lp.phase, lp.progress));
                if lp.phase == TrajectoryPhase::Done && self.done_at_ns.is_none() {
                    self.done_at_ns = Some(s.header.stamp_ns);
                }
            }
            Body::WheelchairPrediction(p) => {
                if let (Some((TrajectoryPhase::Playing, progress)), false) =
                    (self.trajectory, reference.tilt.is_empty())
                {
                    let want = reference.at(progress);
                    if p.tilt_mean.is_finite() {
                        self.tilt_error.0 += (p.tilt_mean - want).abs();
                        self.tilt_error.1 += 1;
                    }
                }
            }
            _ => {}
        }
    }
}

/// The demonstration's tilt per training row, as a function of trajectory progress (0..1).
struct DemonstratedTilt {
    progress: Vec<f64>,
    tilt: Vec<f64>,
}

impl DemonstratedTilt {
    fn new(tilt: Vec<f64>) -> DemonstratedTilt {
        let last = (tilt.len().max(2) - 1) as f64;
        DemonstratedTilt {
            progress: (0..tilt.len()).map(|i| i as f64 / last).collect(),
            tilt,
        }
    }

    fn at(&self, progress: f64) -> f64 {
        linear(&self.progress, &self.tilt, progress.clamp(0.0, 1.0))
    }
}

#[derive(Debug, thiserror::Error)]
#[error("cannot watch the session: {0}")]
pub struct MonitorError(String);

/// Watches one session from a zenoh session of the graph.
pub struct RunMonitor {
    tally: Arc<Mutex<Tally>>,
    clearance_limit_m: f64,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
}

impl RunMonitor {
    /// Subscribes to the graph's chair state, gate status, predictions and trajectory. The
    /// demonstrated tilt comes from the latent sampler's model (`base_dir` resolves its path);
    /// without one there is no `tilt_mae`.
    pub fn start(
        session: &zenoh::Session,
        graph: &Graph,
        base_dir: &Path,
    ) -> Result<RunMonitor, MonitorError> {
        let of = |kind: &'static OperatorKind| {
            graph.nodes.iter().filter(move |n| n.operator == kind.name)
        };
        let clearance_limit_m = of(&safety_gate::KIND)
            .find_map(|n| n.params::<SafetyGateParams>().ok())
            .unwrap_or_default()
            .clearance_m;
        let reference = Arc::new(DemonstratedTilt::new(
            of(&latent_sampler::KIND)
                .find_map(|n| n.params::<LatentSamplerParams>().ok())
                .and_then(|p| {
                    let path = base_dir.join(&p.model);
                    LoadedModel::load(&path)
                        .map_err(
                            |e| tracing::warn!(error = %e, "no demonstrated tilt to compare with"),
                        )
                        .ok()
                })
                .map(|m| m.demonstrated_tilt())
                .unwrap_or_default(),
        ));
        let tally = Arc::new(Mutex::new(Tally::default()));
        let watched: [(&'static OperatorKind, Port); 4] = [
            (&whill_bridge::KIND, whill_bridge::STATE),
            (&safety_gate::KIND, safety_gate::STATUS),
            (&mrd_inferencer::KIND, mrd_inferencer::PREDICTION),
            (&latent_sampler::KIND, latent_sampler::LATENT),
        ];
        let keys: Vec<String> = watched
            .iter()
            .flat_map(|(kind, out)| of(kind).map(|n| graph.key(&n.id, out.name)))
            .collect();
        let subscribers = keys
            .into_iter()
            .map(|key| {
                let (tally, reference) = (tally.clone(), reference.clone());
                session
                    .declare_subscriber(key)
                    .callback(move |z| {
                        if let Ok(s) = Sample::decode(&z.payload().to_bytes()) {
                            lock(&tally).take(&s, &reference);
                        }
                    })
                    .wait()
                    .map_err(|e| MonitorError(e.to_string()))
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(RunMonitor {
            tally,
            clearance_limit_m,
            _subscribers: subscribers,
        })
    }

    /// The latent sampler's newest (phase, progress in 0..=1), if it has reported yet.
    pub fn trajectory(&self) -> Option<(TrajectoryPhase, f64)> {
        lock(&self.tally).trajectory
    }

    /// The trajectory is done and the chair has come to rest (or had time enough to).
    pub fn is_over(&self, now_ns: u64) -> bool {
        let t = lock(&self.tally);
        t.done_at_ns.is_some_and(|done| {
            let since = now_ns.saturating_sub(done);
            (since >= SETTLE_NS && t.speed.abs() < STOPPED_MPS) || since >= SETTLE_MAX_NS
        })
    }

    /// The session's summary; `never_live` comes from the launcher, which watches liveliness.
    pub fn summary(
        &self,
        duration_ns: u64,
        recording: Option<PathBuf>,
        never_live: BTreeMap<String, Vec<String>>,
    ) -> RunSummary {
        let t = lock(&self.tally);
        RunSummary {
            duration_s: duration_ns as f64 * 1e-9,
            distance_m: t.travelled.map_or(0.0, |(a, b)| b - a),
            min_clearance_m: t.min_distance,
            clearance_limit_m: self.clearance_limit_m,
            max_forward: t.max_forward,
            tilt_mae: (t.tilt_error.1 > 0).then(|| t.tilt_error.0 / t.tilt_error.1 as f64),
            interventions: t
                .interventions
                .iter()
                .map(|(r, n)| (reason_name(*r), *n))
                .collect(),
            recording,
            completed: t.done_at_ns.is_some(),
            never_live,
        }
    }
}

/// The reason as it is spelt on the wire's JSON (`clearance`, `stale_prediction`, ...).
fn reason_name(r: SafetyReason) -> String {
    match serde_json::to_value(r) {
        Ok(serde_json::Value::String(s)) => s,
        _ => format!("{r:?}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use msg::{Header, LatentPoint, SafetyState, SafetyStatus};

    fn sample(stamp_ns: u64, body: Body) -> Sample {
        Sample {
            header: Header {
                stamp_ns,
                ..Default::default()
            },
            body,
        }
    }

    #[test]
    fn interventions_count_onsets_not_decisions() {
        let mut t = Tally::default();
        let status = |reasons: Vec<SafetyReason>| {
            sample(
                0,
                Body::SafetyStatus(SafetyStatus {
                    state: SafetyState::Stopped,
                    reasons,
                    forward: 0,
                    input_stamp_ns: None,
                }),
            )
        };
        use SafetyReason::*;
        for r in [
            vec![Clearance],
            vec![Clearance],
            vec![],
            vec![Clearance, StalePrediction],
            vec![StalePrediction],
        ] {
            t.take(&status(r), &DemonstratedTilt::new(vec![]));
        }
        assert_eq!(t.interventions[&Clearance], 2);
        assert_eq!(t.interventions[&StalePrediction], 1);
    }

    #[test]
    fn predictions_are_compared_with_the_demonstration_only_while_playing() {
        let mut t = Tally::default();
        let reference = DemonstratedTilt::new(vec![0.0, 10.0]);
        let phase = |phase, progress| {
            sample(
                0,
                Body::LatentPoint(LatentPoint {
                    mean: vec![],
                    variance: vec![],
                    progress,
                    phase,
                }),
            )
        };
        let predict = |tilt_mean| {
            sample(
                0,
                Body::WheelchairPrediction(msg::WheelchairPrediction {
                    tilt_mean,
                    tilt_variance: 0.1,
                    method: msg::PredictionMethod::Paper,
                    input_stamp_ns: 0,
                }),
            )
        };
        t.take(&phase(TrajectoryPhase::Homing, 0.0), &reference);
        t.take(&predict(100.0), &reference);
        t.take(&phase(TrajectoryPhase::Playing, 0.25), &reference);
        t.take(&predict(3.5), &reference);
        assert_eq!(t.tilt_error, (1.0, 1));
        assert!((DemonstratedTilt::new(vec![0.0, 2.0, 4.0]).at(0.75) - 3.0).abs() < 1e-12);
    }

    #[test]
    fn the_summary_names_the_nodes_of_other_machines_that_never_came() {
        let summary = RunSummary {
            duration_s: 1.0,
            distance_m: 0.0,
            min_clearance_m: None,
            clearance_limit_m: 0.35,
            max_forward: 0,
            tilt_mae: None,
            interventions: BTreeMap::new(),
            recording: None,
            completed: true,
            never_live: BTreeMap::from([("whill-pi".into(), vec!["whill-bridge".into()])]),
        };
        let text = summary.to_string();
        assert!(
            text.contains("\nabsent     whill-bridge on whill-pi never became live\n"),
            "{text}"
        );
        let json = serde_json::to_value(&summary).unwrap();
        assert_eq!(json["never_live"]["whill-pi"][0], "whill-bridge");
    }
}
