//! The distance to the robot a bridge publishes when nothing measures it all the time:
//! dead-reckoned from the tilts it sent, with the chair's calibration, from the measured start
//! distance and the latest usable range reading.
use msg::{Range, WheelchairCommand, WheelchairState};
use std::collections::VecDeque;
use whill::calibration::Calibration;
use whill::reckoning::{Bounds, DistanceEstimate, Reckoner};

/// How far back the reckoning's past is kept, s: a range reading older than this is not used
/// (the bridge's `range_stale_ms` is far shorter).
const HISTORY_S: f64 = 2.0;

pub struct Estimate {
    reckoner: Reckoner,
    distance: DistanceEstimate,
    /// (time, the bounds then), oldest first.
    history: VecDeque<(f64, Bounds)>,
}

/// Why a range reading was not used.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Ignored {
    Stale,
    OutOfRange,
}

/// Whether a reading `age_ns` old can be taken as a distance.
pub fn usable(r: &Range, age_ns: u64, stale_ms: u64) -> Result<(), Ignored> {
    if age_ns > stale_ms * 1_000_000 {
        return Err(Ignored::Stale);
    }
    let valid = r.distance_m.is_finite() && r.min_m <= r.distance_m && r.distance_m <= r.max_m;
    if valid {
        Ok(())
    } else {
        Err(Ignored::OutOfRange)
    }
}

impl Estimate {
    pub fn new(calibration: &Calibration, start_distance_m: Option<f64>) -> Estimate {
        Estimate {
            reckoner: Reckoner::new(calibration.model.clone()),
            distance: DistanceEstimate::new(start_distance_m),
            history: VecDeque::new(),
        }
    }

    /// A range reading of `distance_m`, measured `age_s` before `now_s`: carried forward from
    /// the largest distance rolled by then (false: older than the past kept).
    pub fn reading(&mut self, distance_m: f64, now_s: f64, age_s: f64) -> bool {
        self.at(now_s);
        let then = now_s - age_s.max(0.0);
        match self.history.iter().rev().find(|(t, _)| *t <= then) {
            Some(&(_, bounds)) => {
                self.distance.reading(distance_m, bounds);
                true
            }
            None => false,
        }
    }

    /// A frame with forward tilt `forward` in force from `t_s` on (s, the bridge's clock).
    pub fn sent(&mut self, t_s: f64, forward: i8) {
        self.reckoner.sent(t_s, forward);
    }

    /// The bounds at `t_s`, and the smallest distance to the robot consistent with them.
    pub fn at(&mut self, t_s: f64) -> (Bounds, Option<f64>) {
        let (b, d) = self.interval(t_s);
        (b, d.map(|d| d.0))
    }

    /// The bounds at `t_s`, and the nearest and farthest the robot can be.
    pub fn interval(&mut self, t_s: f64) -> (Bounds, Option<(f64, f64)>) {
        self.reckoner.advance_to(t_s);
        let b = self.reckoner.bounds();
        self.history.push_back((t_s, b));
        while self
            .history
            .front()
            .is_some_and(|(t, _)| *t < t_s - HISTORY_S)
        {
            self.history.pop_front();
        }
        let near = self.distance.distance_m(&b);
        let far = self.distance.farthest_m(&b);
        (b, near.zip(far))
    }

    /// The chair's state as the estimate has it: the largest speed (the gate must assume it),
    /// the best guess of the distance rolled, the smallest distance to the robot.
    pub fn state(
        b: &Bounds,
        distance: Option<(f64, f64)>,
        applied: WheelchairCommand,
    ) -> WheelchairState {
        WheelchairState {
            speed_mps: b.speed_max_mps,
            travelled_m: b.travelled_m(),
            distance_to_robot_m: distance.map(|d| d.0),
            distance_uncertainty_m: distance.map(|(near, far)| far - near),
            applied,
            powered: true,
            host_control: true,
        }
    }

    /// What the estimate adds to the bridge's status.
    pub fn status(b: &Bounds, distance: Option<(f64, f64)>) -> serde_json::Value {
        serde_json::json!({
            "distance_to_robot_min_m": distance.map(|d| d.0),
            "distance_to_robot_max_m": distance.map(|d| d.1),
            "travelled_max_m": b.travelled_max_m,
            "travelled_min_m": b.travelled_min_m,
        })
    }
}

/// What became of the range readings.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct RangeCounts {
    pub used: u64,
    pub stale: u64,
    pub out_of_range: u64,
    /// Without a calibration there is no estimate to tighten.
    pub no_estimate: u64,
}

impl RangeCounts {
    /// Feeds a reading `age_ns` old to `estimate` at `now_s` if it is usable, and counts it.
    pub fn take(
        &mut self,
        estimate: Option<&mut Estimate>,
        r: &Range,
        age_ns: u64,
        stale_ms: u64,
        now_s: f64,
    ) {
        let Some(e) = estimate else {
            self.no_estimate += 1;
            return;
        };
        match usable(r, age_ns, stale_ms) {
            Ok(()) if e.reading(r.distance_m, now_s, age_ns as f64 * 1e-9) => self.used += 1,
            Ok(()) | Err(Ignored::Stale) => self.stale += 1,
            Err(Ignored::OutOfRange) => self.out_of_range += 1,
        }
    }
}
