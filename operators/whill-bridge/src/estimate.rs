//! The distance to the robot a bridge publishes when nothing measures it: dead-reckoned from
//! the tilts it sent, with the chair's calibration, from the measured start distance.
use msg::{WheelchairCommand, WheelchairState};
use whill::calibration::Calibration;
use whill::reckoning::{Bounds, DistanceEstimate, Reckoner};

pub struct Estimate {
    reckoner: Reckoner,
    distance: DistanceEstimate,
}

impl Estimate {
    pub fn new(calibration: &Calibration, start_distance_m: Option<f64>) -> Estimate {
        Estimate {
            reckoner: Reckoner::new(calibration.model.clone()),
            distance: DistanceEstimate::new(start_distance_m),
        }
    }

    /// A frame with forward tilt `forward` in force from `t_s` on (s, the bridge's clock).
    pub fn sent(&mut self, t_s: f64, forward: i8) {
        self.reckoner.sent(t_s, forward);
    }

    /// The bounds at `t_s`, and the smallest distance to the robot consistent with them.
    pub fn at(&mut self, t_s: f64) -> (Bounds, Option<f64>) {
        self.reckoner.advance_to(t_s);
        let b = self.reckoner.bounds();
        (b, self.distance.distance_m(&b))
    }

    /// The chair's state as the estimate has it: the largest speed (the gate must assume it),
    /// the best guess of the distance rolled, the smallest distance to the robot.
    pub fn state(b: &Bounds, distance: Option<f64>, applied: WheelchairCommand) -> WheelchairState {
        WheelchairState {
            speed_mps: b.speed_max_mps,
            travelled_m: b.travelled_m(),
            distance_to_robot_m: distance,
            applied,
            powered: true,
            host_control: true,
        }
    }

    /// What the estimate adds to the bridge's status.
    pub fn status(b: &Bounds, distance: Option<f64>) -> serde_json::Value {
        serde_json::json!({
            "distance_to_robot_min_m": distance,
            "travelled_max_m": b.travelled_max_m,
            "travelled_min_m": b.travelled_min_m,
            "distance_uncertainty_m": b.uncertainty_m(),
        })
    }
}
