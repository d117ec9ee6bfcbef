//! The calibration file the bridge's `calibration` param names: the chair's speed model,
//! fitted from timed runs at a few tilts (`dressflow whill calibrate`), and the runs.
//!
//! What runs can and cannot tell: a run holds tilt `u` for `T` s from rest and then stops;
//! with the reaction delay and the acceleration the same at the start and at the end, the
//! distance rolled is exactly `u × k × T` (what the delay and the ramp cost at the start, the
//! delay and the ramp give back at the end), whatever they are. So runs measure `k`, the
//! speed per tilt unit, and its spread; the acceleration and the delay bounds are stated (the
//! chair's specification, or a measurement by other means) and written with it.
use crate::reckoning::SpeedModel;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// One timed run.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Run {
    /// Forward tilt held, 1..=100.
    pub tilt: i8,
    /// How long it was held, s.
    pub seconds: f64,
    /// The distance the chair rolled, as measured after it stopped, m.
    pub distance_m: f64,
}

/// What is stated rather than measured by the runs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stated {
    pub accel_min_mps2: f64,
    pub accel_max_mps2: f64,
    pub delay_min_s: f64,
    pub delay_max_s: f64,
    /// The error of each measured distance (a tape measure's), m.
    pub measure_error_m: f64,
    /// The least relative error of the speed per unit written, whatever the runs show: what a
    /// few runs cannot see (floor, slope, battery charge, the occupant's weight).
    pub error_floor: f64,
}

impl Stated {
    /// `dressflow whill calibrate`'s defaults: wide bounds around what a powered wheelchair in
    /// its slow mode does, a tape measure's centimetre, and 15 % that a few runs cannot see.
    pub const DEFAULT: Stated = Stated {
        accel_min_mps2: 0.3,
        accel_max_mps2: 1.0,
        delay_min_s: 0.0,
        delay_max_s: 0.3,
        measure_error_m: 0.01,
        error_floor: 0.15,
    };
}

#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Calibration {
    pub model: SpeedModel,
    pub runs: Vec<Run>,
}

#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    #[error("cannot read the WHILL calibration {path}: {source}; make one with `dressflow whill calibrate --port … -o {path}`")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("the WHILL calibration {path} is not valid: {reason}; make a new one with `dressflow whill calibrate`")]
    Invalid { path: PathBuf, reason: String },
    #[error("cannot write the WHILL calibration {path}: {source}")]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot fit a speed model: {0}")]
    Fit(String),
}

impl Calibration {
    /// A calibration without runs: a speed per unit known from elsewhere, within the floor.
    pub fn stated(mps_per_unit: f64, stated: Stated) -> Calibration {
        Calibration {
            model: SpeedModel {
                mps_per_unit,
                speed_error: stated.error_floor,
                accel_min_mps2: stated.accel_min_mps2,
                accel_max_mps2: stated.accel_max_mps2,
                delay_min_s: stated.delay_min_s,
                delay_max_s: stated.delay_max_s,
            },
            runs: vec![],
        }
    }

    /// Fits the speed per unit by least squares through the origin (`distance = k × tilt ×
    /// seconds`), its error bound the largest relative miss of any run plus what the tape's
    /// error is of that run, but at least the floor.
    pub fn fit(runs: Vec<Run>, stated: Stated) -> Result<Calibration, CalibrationError> {
        let fit = |why: &str| CalibrationError::Fit(why.to_string());
        if runs.len() < 2 {
            return Err(fit("need at least two runs"));
        }
        if runs.iter().any(|r| {
            r.tilt <= 0
                || r.seconds.is_nan()
                || r.seconds <= 0.0
                || r.distance_m.is_nan()
                || r.distance_m <= 0.0
        }) {
            return Err(fit(
                "every run needs a forward tilt, a duration and a distance > 0",
            ));
        }
        let x = |r: &Run| f64::from(r.tilt) * r.seconds;
        let k = runs.iter().map(|r| r.distance_m * x(r)).sum::<f64>()
            / runs.iter().map(|r| x(r) * x(r)).sum::<f64>();
        let worst = runs
            .iter()
            .map(|r| ((r.distance_m / x(r) - k).abs() + stated.measure_error_m / x(r)) / k)
            .fold(0.0, f64::max);
        let model = SpeedModel {
            mps_per_unit: k,
            speed_error: worst.max(stated.error_floor),
            accel_min_mps2: stated.accel_min_mps2,
            accel_max_mps2: stated.accel_max_mps2,
            delay_min_s: stated.delay_min_s,
            delay_max_s: stated.delay_max_s,
        };
        model.check().map_err(|e| fit(&e.to_string()))?;
        Ok(Calibration { model, runs })
    }

    pub fn load(path: &Path) -> Result<Calibration, CalibrationError> {
        let text = std::fs::read_to_string(path).map_err(|source| CalibrationError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let invalid = |reason: String| CalibrationError::Invalid {
            path: path.to_path_buf(),
            reason,
        };
        let c: Calibration = serde_json::from_str(&text).map_err(|e| invalid(e.to_string()))?;
        c.model.check().map_err(|e| invalid(e.to_string()))?;
        Ok(c)
    }

    pub fn save(&self, path: &Path) -> Result<(), CalibrationError> {
        let text = serde_json::to_string_pretty(self).expect("a calibration serialises");
        std::fs::write(path, text + "\n").map_err(|source| CalibrationError::Write {
            path: path.to_path_buf(),
            source,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const STATED: Stated = Stated {
        accel_min_mps2: 0.3,
        accel_max_mps2: 1.0,
        delay_min_s: 0.0,
        delay_max_s: 0.3,
        measure_error_m: 0.01,
        error_floor: 0.0,
    };

    #[test]
    fn the_fit_finds_the_speed_per_unit_and_bounds_every_run() {
        let runs = vec![
            Run {
                tilt: 10,
                seconds: 3.0,
                distance_m: 0.15 * 1.04,
            },
            Run {
                tilt: 20,
                seconds: 3.0,
                distance_m: 0.30 * 0.98,
            },
        ];
        let c = Calibration::fit(runs.clone(), STATED).unwrap();
        let k = c.model.mps_per_unit;
        assert!((k - 0.005).abs() < 0.0002, "{k}");
        for r in &runs {
            let miss = (r.distance_m / (f64::from(r.tilt) * r.seconds) - k).abs() / k;
            assert!(miss < c.model.speed_error, "{r:?} {:?}", c.model);
        }
        let floored = Calibration::fit(
            runs,
            Stated {
                error_floor: 0.15,
                ..STATED
            },
        )
        .unwrap();
        assert_eq!(floored.model.speed_error, 0.15);
    }

    #[test]
    fn too_few_or_empty_runs_are_refused() {
        let one = vec![Run {
            tilt: 10,
            seconds: 3.0,
            distance_m: 0.15,
        }];
        assert!(Calibration::fit(one, STATED).is_err());
        let still = vec![
            Run {
                tilt: 10,
                seconds: 3.0,
                distance_m: 0.0,
            },
            Run {
                tilt: 20,
                seconds: 3.0,
                distance_m: 0.3,
            },
        ];
        assert!(Calibration::fit(still, STATED).is_err());
    }

    #[test]
    fn a_file_round_trips_and_a_broken_one_names_the_command() {
        let dir = std::env::temp_dir().join(format!("whill-cal-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("cal.json");
        let runs = vec![
            Run {
                tilt: 10,
                seconds: 3.0,
                distance_m: 0.15,
            },
            Run {
                tilt: 20,
                seconds: 3.0,
                distance_m: 0.30,
            },
        ];
        let c = Calibration::fit(runs, STATED).unwrap();
        c.save(&path).unwrap();
        assert_eq!(Calibration::load(&path).unwrap(), c);
        std::fs::write(&path, "{}").unwrap();
        let e = Calibration::load(&path).unwrap_err().to_string();
        assert!(e.contains("dressflow whill calibrate"), "{e}");
        let missing = Calibration::load(&dir.join("none.json"))
            .unwrap_err()
            .to_string();
        assert!(missing.contains("dressflow whill calibrate"), "{missing}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
