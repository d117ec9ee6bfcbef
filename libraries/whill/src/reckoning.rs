//! Dead reckoning for a chair whose link is write-only (the Model CK): from the joystick values
//! the host sent, and when, the *largest* and *smallest* distance the chair can have rolled,
//! given a calibrated speed model whose every figure comes with a bound.
//!
//! Two envelopes are integrated. The fast one follows, at each instant, the fastest target
//! speed any command in force during the reaction window can have set (the speed per tilt unit
//! at its upper bound), rising at the largest acceleration and falling at the smallest; the
//! slow one the opposite. A chair whose true figures lie within the bounds, and which tracks
//! its target speed under an acceleration limit, never outruns the fast envelope: where they
//! meet, the fast one's target is at least the chair's and it rises at least as quickly and
//! falls no more quickly. Distances are integrated with the larger (smaller) speed of each
//! step, so the bounds also hold between steps.
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Longest integration step, s: targets are taken over each whole step, so a long step
/// only widens the bounds.
const STEP_S: f64 = 0.005;

/// How the chair moves under a forward tilt, with the bound of each figure.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SpeedModel {
    /// Steady speed per unit of forward tilt (m/s): at tilt `u` the chair settles at `u` times
    /// this.
    pub mps_per_unit: f64,
    /// The true speed per unit is within ± this fraction of `mps_per_unit`.
    pub speed_error: f64,
    /// Smallest and largest acceleration (and braking) of the chair, m/s².
    pub accel_min_mps2: f64,
    pub accel_max_mps2: f64,
    /// Smallest and largest time from a frame leaving the host to the chair reacting, s.
    pub delay_min_s: f64,
    pub delay_max_s: f64,
}

/// A speed model that cannot describe a chair.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("speed model: {0}")]
pub struct ModelError(pub String);

impl SpeedModel {
    pub fn check(&self) -> Result<(), ModelError> {
        let bad = |what: &str| Err(ModelError(what.to_string()));
        let finite = [
            self.mps_per_unit,
            self.speed_error,
            self.accel_min_mps2,
            self.accel_max_mps2,
            self.delay_min_s,
            self.delay_max_s,
        ]
        .iter()
        .all(|x| x.is_finite());
        if !finite {
            return bad("every figure must be a finite number");
        }
        if self.mps_per_unit <= 0.0 {
            return bad("mps_per_unit must be > 0");
        }
        if !(0.0..1.0).contains(&self.speed_error) {
            return bad("speed_error must be within 0..1 (a fraction)");
        }
        if !(0.0 < self.accel_min_mps2 && self.accel_min_mps2 <= self.accel_max_mps2) {
            return bad("need 0 < accel_min_mps2 ≤ accel_max_mps2");
        }
        if !(0.0 <= self.delay_min_s && self.delay_min_s <= self.delay_max_s) {
            return bad("need 0 ≤ delay_min_s ≤ delay_max_s");
        }
        Ok(())
    }

    /// The fastest (towards the robot) and slowest steady speed tilt `u` can set, m/s.
    fn target_range(&self, u: i8) -> (f64, f64) {
        let nominal = f64::from(u) * self.mps_per_unit;
        let (hi, lo) = (
            nominal * (1.0 + self.speed_error),
            nominal * (1.0 - self.speed_error),
        );
        (hi.max(lo), hi.min(lo))
    }
}

/// One bound of the chair's motion.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Envelope {
    speed_mps: f64,
    travelled_m: f64,
}

impl Envelope {
    /// Moves towards `target` over `dt` rising at `rise` and falling at `fall` (m/s²),
    /// integrating the larger (`fast`) or smaller speed of the step.
    fn advance(&mut self, target: f64, rise: f64, fall: f64, dt: f64, fast: bool) {
        let v0 = self.speed_mps;
        let v1 = if target > v0 {
            (v0 + rise * dt).min(target)
        } else {
            (v0 - fall * dt).max(target)
        };
        self.speed_mps = v1;
        self.travelled_m += if fast { v0.max(v1) } else { v0.min(v1) } * dt;
    }
}

/// What the reckoning says at one instant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bounds {
    /// The largest and smallest distance rolled forward since the start, m.
    pub travelled_max_m: f64,
    pub travelled_min_m: f64,
    /// The largest forward speed the chair can have now, m/s.
    pub speed_max_mps: f64,
}

impl Bounds {
    /// The best single guess of the distance rolled (m).
    pub fn travelled_m(&self) -> f64 {
        0.5 * (self.travelled_max_m + self.travelled_min_m)
    }
}

/// The dead reckoning of one chair, from rest at time 0 (s, any monotonic clock).
#[derive(Clone, Debug)]
pub struct Reckoner {
    model: SpeedModel,
    /// Forward tilts sent (time, tilt), oldest first: the one in force at the start of the
    /// reaction window and every later one.
    sent: VecDeque<(f64, i8)>,
    now_s: f64,
    fast: Envelope,
    slow: Envelope,
}

impl Reckoner {
    pub fn new(model: SpeedModel) -> Reckoner {
        Reckoner {
            model,
            sent: VecDeque::from([(f64::NEG_INFINITY, 0)]),
            now_s: 0.0,
            fast: Envelope::default(),
            slow: Envelope::default(),
        }
    }

    /// A frame with forward tilt `u` left the host at `t_s` (not before the last one).
    pub fn sent(&mut self, t_s: f64, u: i8) {
        self.advance_to(t_s);
        self.sent.push_back((t_s.max(self.now_s), u));
    }

    /// Integrates up to `t_s` (earlier times are ignored).
    pub fn advance_to(&mut self, t_s: f64) {
        while self.now_s < t_s {
            let dt = (t_s - self.now_s).min(STEP_S);
            let (hi, lo) = self.targets(self.now_s, self.now_s + dt);
            let m = &self.model;
            self.fast
                .advance(hi, m.accel_max_mps2, m.accel_min_mps2, dt, true);
            self.slow
                .advance(lo, m.accel_min_mps2, m.accel_max_mps2, dt, false);
            self.now_s += dt;
        }
        self.forget_before(self.now_s - self.model.delay_max_s);
    }

    /// The fastest and slowest target speed the chair can follow at some instant of
    /// `[from, to]`: set by a tilt in force during `[from - delay_max, to - delay_min]`.
    fn targets(&self, from: f64, to: f64) -> (f64, f64) {
        let (start, end) = (from - self.model.delay_max_s, to - self.model.delay_min_s);
        let mut range = (f64::NEG_INFINITY, f64::INFINITY);
        for (i, &(t, u)) in self.sent.iter().enumerate() {
            let until = self.sent.get(i + 1).map_or(f64::INFINITY, |n| n.0);
            if t <= end && until > start {
                let (hi, lo) = self.model.target_range(u);
                range = (range.0.max(hi), range.1.min(lo));
            }
        }
        range
    }

    /// Drops tilts that ended before `t`, keeping the one in force then.
    fn forget_before(&mut self, t: f64) {
        while self.sent.len() > 1 && self.sent[1].0 <= t {
            self.sent.pop_front();
        }
    }

    pub fn bounds(&self) -> Bounds {
        Bounds {
            travelled_max_m: self.fast.travelled_m,
            travelled_min_m: self.slow.travelled_m,
            speed_max_mps: self.fast.speed_mps.max(0.0),
        }
    }
}

/// The distance to the robot: the measured start distance and the latest range reading, each
/// carried forward by what the chair can have rolled since. Its lower bound is the smaller of
/// the two carried forward by the *largest* distance, so it is never more optimistic than
/// either; its upper bound the smaller of the two carried forward by the *smallest*, so a
/// reading tightens the interval from above.
#[derive(Clone, Debug)]
pub struct DistanceEstimate {
    /// Each: a distance to the robot, and the bounds of the distance rolled when it was
    /// measured.
    start: Option<(f64, Bounds)>,
    range: Option<(f64, Bounds)>,
}

const AT_REST: Bounds = Bounds {
    travelled_max_m: 0.0,
    travelled_min_m: 0.0,
    speed_max_mps: 0.0,
};

impl DistanceEstimate {
    /// `start_m`: the distance measured at the start, if any.
    pub fn new(start_m: Option<f64>) -> DistanceEstimate {
        DistanceEstimate {
            start: start_m.map(|d| (d, AT_REST)),
            range: None,
        }
    }

    /// A fresh range reading of `distance_m`, taken when the reckoning stood at `then`: it
    /// supersedes the sensor's earlier ones.
    pub fn reading(&mut self, distance_m: f64, then: Bounds) {
        self.range = Some((distance_m, then));
    }

    fn anchors(&self) -> impl Iterator<Item = &(f64, Bounds)> {
        self.start.iter().chain(self.range.iter())
    }

    /// The smallest distance to the robot consistent with both, m (`None`: neither yet).
    pub fn distance_m(&self, now: &Bounds) -> Option<f64> {
        self.anchors()
            .map(|(d, at)| d - (now.travelled_max_m - at.travelled_max_m))
            .reduce(f64::min)
    }

    /// The largest distance to the robot consistent with both, m.
    pub fn farthest_m(&self, now: &Bounds) -> Option<f64> {
        self.anchors()
            .map(|(d, at)| d - (now.travelled_min_m - at.travelled_min_m))
            .reduce(f64::min)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::chair::Motion;
    use proptest::prelude::*;

    fn model() -> SpeedModel {
        SpeedModel {
            mps_per_unit: 0.005,
            speed_error: 0.15,
            accel_min_mps2: 0.4,
            accel_max_mps2: 0.6,
            delay_min_s: 0.0,
            delay_max_s: 0.2,
        }
    }

    #[test]
    fn at_rest_nothing_is_rolled_and_a_steady_tilt_is_bounded_on_both_sides() {
        let mut r = Reckoner::new(model());
        r.advance_to(2.0);
        assert_eq!(r.bounds().travelled_max_m, 0.0);
        r.sent(2.0, 10);
        r.advance_to(12.0);
        let b = r.bounds();
        // 10 units: 0.05 m/s nominal, ±15 %, for about 10 s.
        assert!((b.speed_max_mps - 0.0575).abs() < 1e-9, "{b:?}");
        assert!(
            b.travelled_max_m > 0.57 && b.travelled_max_m < 0.58,
            "{b:?}"
        );
        assert!(
            b.travelled_min_m > 0.41 && b.travelled_min_m < 0.425,
            "{b:?}"
        );
        assert!(b.travelled_min_m < b.travelled_m() && b.travelled_m() < b.travelled_max_m);
    }

    #[test]
    fn the_estimate_is_never_more_optimistic_than_the_start_or_the_latest_reading() {
        let mut r = Reckoner::new(model());
        let mut d = DistanceEstimate::new(Some(1.0));
        r.sent(0.0, 10);
        r.advance_to(4.0);
        let b = r.bounds();
        let dead = d.distance_m(&b).unwrap();
        assert!((dead - (1.0 - b.travelled_max_m)).abs() < 1e-12);
        d.reading(dead + 0.2, b);
        assert_eq!(
            d.distance_m(&b),
            Some(dead),
            "a more optimistic reading is not taken"
        );
        d.reading(dead - 0.1, b);
        assert!((d.distance_m(&b).unwrap() - (dead - 0.1)).abs() < 1e-12);
        // The reading also bounds the far side: the chair is no farther than it says.
        let far_before = 1.0 - b.travelled_min_m;
        assert!(
            (d.farthest_m(&b).unwrap() - (dead - 0.1)).abs() < 1e-12 && dead - 0.1 < far_before
        );
        r.advance_to(6.0);
        let later = r.bounds();
        let rolled = later.travelled_max_m - b.travelled_max_m;
        assert!((d.distance_m(&later).unwrap() - (dead - 0.1 - rolled)).abs() < 1e-12);
        // Without a start distance, a reading alone gives one.
        let mut alone = DistanceEstimate::new(None);
        assert_eq!(alone.distance_m(&later), None);
        alone.reading(0.8, b);
        assert!((alone.distance_m(&later).unwrap() - (0.8 - rolled)).abs() < 1e-12);
    }

    /// A chair of this model with every true figure somewhere within the bounds.
    fn true_chair(m: &SpeedModel, speed: f64, accel: f64) -> Motion {
        let per_unit = m.mps_per_unit * (1.0 + m.speed_error * speed);
        let accel = m.accel_min_mps2 + (m.accel_max_mps2 - m.accel_min_mps2) * accel;
        Motion::new(per_unit * 100.0, accel)
    }

    proptest! {
        /// Whatever tilts are sent, and whatever the chair's true figures within the bounds,
        /// its true distance rolled stays within the two envelopes.
        #[test]
        fn the_true_chair_stays_between_the_envelopes(
            speed in -1.0..=1.0f64,
            accel in 0.0..=1.0f64,
            delay in 0.0..=1.0f64,
            tilts in prop::collection::vec((-20i8..=40, 1u32..200), 1..40),
        ) {
            let m = model();
            let delay_s = m.delay_min_s + (m.delay_max_s - m.delay_min_s) * delay;
            let mut chair = true_chair(&m, speed, accel);
            let mut r = Reckoner::new(m.clone());
            // 1 ms steps of the true chair; each tilt is sent, then held for its ms.
            let mut t = 0.0;
            let mut applied: VecDeque<(f64, i8)> = VecDeque::new();
            let mut in_force = 0i8;
            for (u, ms) in tilts {
                r.sent(t, u);
                applied.push_back((t + delay_s, u));
                for _ in 0..ms {
                    while applied.front().is_some_and(|a| a.0 <= t) {
                        in_force = applied.pop_front().unwrap().1;
                    }
                    chair.advance(in_force, 0.001);
                    t += 0.001;
                    r.advance_to(t);
                    let b = r.bounds();
                    prop_assert!(chair.travelled_m <= b.travelled_max_m + 1e-9, "{} > {b:?}", chair.travelled_m);
                    prop_assert!(chair.travelled_m >= b.travelled_min_m - 1e-9, "{} < {b:?}", chair.travelled_m);
                    prop_assert!(chair.speed_mps <= b.speed_max_mps + 1e-9);
                }
            }
        }
    }

    #[test]
    fn models_that_cannot_be_a_chair_are_refused() {
        assert_eq!(model().check(), Ok(()));
        for broken in [
            SpeedModel {
                mps_per_unit: 0.0,
                ..model()
            },
            SpeedModel {
                speed_error: 1.0,
                ..model()
            },
            SpeedModel {
                accel_min_mps2: 0.7,
                ..model()
            },
            SpeedModel {
                delay_max_s: -1.0,
                ..model()
            },
            SpeedModel {
                mps_per_unit: f64::NAN,
                ..model()
            },
        ] {
            assert!(broken.check().is_err(), "{broken:?}");
        }
    }
}
