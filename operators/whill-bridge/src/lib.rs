//! WHILL bridge. Backend `sim`: joystick forward tilt → target speed, reached under an
//! acceleration limit, integrated to position; a 300 ms command watchdog zeroes the joystick,
//! as the real bridge does. Backend `serial`: a real WHILL Model CK (see [`serial`]).
mod estimate;
mod params;
pub use params::*;
pub mod serial;

use estimate::{Estimate, RangeCounts};
use std::path::Path;
use whill::calibration::Calibration;

use msg::{Body, WheelchairCommand, WheelchairState};
use operator::{Context, Event, Operator, StepError};
use whill::chair::Motion;

/// Without a fresh command the joystick is set to (0, 0).
pub const COMMAND_WATCHDOG_NS: u64 = 300_000_000;

/// Seconds of graph time from `*last` to `now` (0 the first time); `*last` becomes `now`.
fn seconds_since(last: &mut Option<u64>, now: u64) -> f64 {
    let dt = last.map_or(0.0, |t| now.saturating_sub(t) as f64 * 1e-9);
    *last = Some(now);
    dt
}

/// The simulated world's start distance when the graph gives none.
pub const SIM_START_DISTANCE_M: f64 = 1.0;

/// The bridge for the backend its params name; a relative `calibration` is taken from
/// `base_dir` (the graph file's folder).
pub fn with_backend(
    p: &WhillBridgeParams,
    base_dir: &Path,
) -> Result<Box<dyn Operator>, StepError> {
    let calibration = match &p.calibration {
        Some(file) => Some(Calibration::load(&base_dir.join(file))?),
        None => None,
    };
    match p.backend {
        Backend::Sim => Ok(Box::new(SimWhill::new(p, calibration.as_ref()))),
        Backend::Serial => Ok(Box::new(serial::SerialWhill::new(p, calibration)?)),
    }
}

pub struct SimWhill {
    params: WhillBridgeParams,
    start_distance_m: f64,
    /// With a calibration: what the bridge would know of a real chair, published instead of
    /// the simulated truth.
    estimate: Option<Estimate>,
    period_ns: u64,
    motion: Motion,
    command: WheelchairCommand,
    last_command_ns: Option<u64>,
    last_step_ns: Option<u64>,
    /// Times the chair ran into the robot base.
    collisions: u64,
    ranges: RangeCounts,
}

impl SimWhill {
    /// With a `calibration`, the simulated chair's true speed is the calibrated one off by
    /// `sim_speed_error`; without, `max_speed_mps`.
    pub fn new(p: &WhillBridgeParams, calibration: Option<&Calibration>) -> SimWhill {
        let start_distance_m = p.start_distance_m.unwrap_or(SIM_START_DISTANCE_M);
        let max_speed_mps = calibration.map_or(p.max_speed_mps, |c| {
            c.model.mps_per_unit * 100.0 * (1.0 + p.sim_speed_error)
        });
        SimWhill {
            params: p.clone(),
            start_distance_m,
            estimate: calibration.map(|c| Estimate::new(c, Some(start_distance_m))),
            period_ns: (1e9 / p.rate_hz) as u64,
            motion: Motion::new(max_speed_mps, p.max_accel_mps2),
            command: WheelchairCommand::default(),
            last_command_ns: None,
            last_step_ns: None,
            collisions: 0,
            ranges: RangeCounts::default(),
        }
    }

    /// The tilt now applied, for the estimate.
    fn sent(&mut self, now: u64) {
        if let Some(e) = &mut self.estimate {
            e.sent(now as f64 * 1e-9, self.command.forward);
        }
    }

    fn integrate(&mut self, now: u64) {
        if self
            .last_command_ns
            .is_none_or(|t| now.saturating_sub(t) > COMMAND_WATCHDOG_NS)
        {
            self.command = WheelchairCommand::default();
        }
        let dt = seconds_since(&mut self.last_step_ns, now);
        let reach = self.start_distance_m - self.params.collision_distance_m;
        let touching = self.motion.travelled_m >= reach;
        self.motion.advance(self.command.forward, dt);
        if self.motion.travelled_m > reach {
            if !touching {
                self.collisions += 1;
                tracing::error!(
                    speed_mps = self.motion.speed_mps,
                    "collision: the simulated chair hit the robot base"
                );
            }
            self.motion.travelled_m = reach;
            self.motion.speed_mps = 0.0;
        }
    }

    /// The state published at `now`: the estimate's with a calibration, else the truth.
    fn published(&mut self, now: u64) -> WheelchairState {
        match &mut self.estimate {
            Some(e) => {
                let (b, d) = e.interval(now as f64 * 1e-9);
                Estimate::state(&b, d, self.command)
            }
            None => self.state(),
        }
    }

    /// The simulated chair's true distance to the robot base.
    fn true_distance_m(&self) -> f64 {
        self.start_distance_m - self.motion.travelled_m
    }

    /// The simulated chair's true state.
    pub fn state(&self) -> WheelchairState {
        WheelchairState {
            speed_mps: self.motion.speed_mps,
            travelled_m: self.motion.travelled_m,
            distance_to_robot_m: Some(self.true_distance_m()),
            distance_uncertainty_m: None,
            applied: self.command,
            powered: true,
            host_control: true,
        }
    }
}

impl Operator for SimWhill {
    fn tick_period_ns(&self) -> Option<u64> {
        Some(self.period_ns)
    }

    fn step(&mut self, ctx: &mut Context, event: Event<'_>) -> Result<(), StepError> {
        match event {
            Event::Input { sample, .. } => match &sample.body {
                Body::Range(r) => {
                    let now = ctx.now_ns();
                    let age = now.saturating_sub(sample.header.stamp_ns);
                    let stale = self.params.range_stale_ms;
                    self.ranges
                        .take(self.estimate.as_mut(), r, age, stale, now as f64 * 1e-9);
                }
                Body::WheelchairCommand(c) => {
                    self.integrate(ctx.now_ns());
                    self.command = WheelchairCommand {
                        forward: c.forward.clamp(-100, 100),
                        sideways: c.sideways.clamp(-100, 100),
                    };
                    self.last_command_ns = Some(ctx.now_ns());
                    self.sent(ctx.now_ns());
                }
                _ => {}
            },
            Event::Tick => {
                let before = self.command;
                self.integrate(ctx.now_ns());
                if self.command != before {
                    self.sent(ctx.now_ns());
                }
                if self.params.sim_range_sensor {
                    let reading = msg::Range {
                        distance_m: self.true_distance_m(),
                        min_m: 0.0,
                        max_m: f64::INFINITY,
                    };
                    let now = ctx.now_ns();
                    self.ranges
                        .take(self.estimate.as_mut(), &reading, 0, 0, now as f64 * 1e-9);
                }
                let state = self.published(ctx.now_ns());
                ctx.emit(STATE, Body::WheelchairState(state))?;
            }
            _ => {}
        }
        Ok(())
    }

    fn stop(&mut self, ctx: &mut Context) {
        self.command = WheelchairCommand::default();
        self.last_command_ns = None;
        self.sent(ctx.now_ns());
        let state = self.published(ctx.now_ns());
        let _ = ctx.emit(STATE, Body::WheelchairState(state));
    }

    fn status(&self) -> serde_json::Value {
        serde_json::json!({
            "collisions": self.collisions,
            "true_distance_to_robot_m": self.true_distance_m(),
            "range_readings": self.ranges,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use msg::{Header, Sample};

    /// Full tilt from 0.3 m: the chair stops dead at the collision distance, once.
    #[test]
    fn the_simulated_chair_stops_dead_at_the_robot_base() {
        let p = WhillBridgeParams {
            start_distance_m: Some(0.3),
            ..Default::default()
        };
        let mut chair = SimWhill::new(&p, None);
        let mut ctx = Context::new(KIND.outputs);
        let full = Sample {
            header: Header {
                source: "safety-gate".into(),
                ..Default::default()
            },
            body: Body::WheelchairCommand(WheelchairCommand {
                forward: 100,
                sideways: 0,
            }),
        };
        for i in 0..300u64 {
            ctx.set_now_ns(i * 20_000_000);
            chair
                .step(
                    &mut ctx,
                    Event::Input {
                        port: COMMAND,
                        sample: &full,
                    },
                )
                .unwrap();
            chair.step(&mut ctx, Event::Tick).unwrap();
        }
        let state = chair.state();
        assert!((state.distance_to_robot_m.unwrap() - p.collision_distance_m).abs() < 1e-12);
        assert_eq!(state.speed_mps, 0.0);
        assert_eq!(chair.collisions, 1, "one collision, however long it pushes");
        assert_eq!(chair.status()["collisions"], chair.collisions);
    }

    fn calibrated() -> Calibration {
        Calibration::stated(0.005, whill::calibration::Stated::DEFAULT)
    }

    /// Drives the calibrated sim chair at tilt 10 for `s` seconds of 20 ms ticks, feeding it
    /// `range(t)` each tick; returns the last state published and the status.
    fn drive(
        p: &WhillBridgeParams,
        seconds: u64,
        range: impl Fn(u64, f64) -> Option<Sample>,
    ) -> (WheelchairState, serde_json::Value) {
        let mut chair = SimWhill::new(p, Some(&calibrated()));
        let mut ctx = Context::new(KIND.outputs);
        let go = Sample {
            header: Header::default(),
            body: Body::WheelchairCommand(WheelchairCommand {
                forward: 10,
                sideways: 0,
            }),
        };
        let mut last = None;
        for i in 1..=seconds * 50 {
            let now = i * 20_000_000;
            ctx.set_now_ns(now);
            let truth = chair.state().distance_to_robot_m.unwrap();
            chair
                .step(
                    &mut ctx,
                    Event::Input {
                        port: COMMAND,
                        sample: &go,
                    },
                )
                .unwrap();
            if let Some(r) = range(now, truth) {
                chair
                    .step(
                        &mut ctx,
                        Event::Input {
                            port: RANGE,
                            sample: &r,
                        },
                    )
                    .unwrap();
            }
            chair.step(&mut ctx, Event::Tick).unwrap();
            for (_, body) in ctx.take_emitted() {
                if let Body::WheelchairState(s) = body {
                    last = Some(s);
                }
            }
        }
        (last.unwrap(), chair.status())
    }

    fn reading(stamp_ns: u64, distance_m: f64) -> Sample {
        Sample {
            header: Header {
                stamp_ns,
                ..Default::default()
            },
            body: Body::Range(msg::Range {
                distance_m,
                min_m: 0.05,
                max_m: 2.0,
            }),
        }
    }

    /// With a calibration the sim publishes the dead-reckoned distance, below the truth; a
    /// fresh reading closer than that lowers it, and stale, out-of-range or more optimistic
    /// readings change nothing.
    #[test]
    fn range_readings_only_ever_lower_the_published_distance() {
        let p = WhillBridgeParams::default();
        let (dead, status) = drive(&p, 4, |_, _| None);
        let truth = status["true_distance_to_robot_m"].as_f64().unwrap();
        let d = dead.distance_to_robot_m.unwrap();
        assert!(
            d < truth && dead.distance_uncertainty_m.unwrap() > 0.0,
            "{dead:?} {status}"
        );

        let (closer, status) = drive(&p, 4, |now, truth| Some(reading(now, truth - 0.2)));
        assert!(closer.distance_to_robot_m.unwrap() < d - 0.05, "{closer:?}");
        assert_eq!(status["range_readings"]["used"], 200, "{status}");

        let (ignored, status) = drive(&p, 4, |now, truth| {
            Some(match now / 20_000_000 % 3 {
                0 => reading(now.saturating_sub(500_000_000), truth - 0.2),
                1 => reading(now, 5.0),
                _ => reading(now, truth + 0.3),
            })
        });
        assert_eq!(
            ignored.distance_to_robot_m, dead.distance_to_robot_m,
            "{status}"
        );
        assert!(
            status["range_readings"]["stale"].as_u64() > Some(50),
            "{status}"
        );
        assert!(
            status["range_readings"]["out_of_range"].as_u64() > Some(50),
            "{status}"
        );
    }

    /// The simulated range sensor narrows the interval from above; the published distance
    /// stays the dead reckoning's, below the truth.
    #[test]
    fn the_simulated_range_sensor_narrows_the_estimate() {
        let (dead, _) = drive(&WhillBridgeParams::default(), 4, |_, _| None);
        let p = WhillBridgeParams {
            sim_range_sensor: true,
            ..Default::default()
        };
        let (s, status) = drive(&p, 4, |_, _| None);
        let truth = status["true_distance_to_robot_m"].as_f64().unwrap();
        let (d, gap) = (
            s.distance_to_robot_m.unwrap(),
            s.distance_uncertainty_m.unwrap(),
        );
        assert!(
            d <= truth && d + gap >= truth - 1e-9,
            "{s:?} against {truth}"
        );
        assert!(
            gap < 0.5 * dead.distance_uncertainty_m.unwrap(),
            "{s:?} {dead:?}"
        );
    }
}
