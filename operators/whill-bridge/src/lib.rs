//! WHILL bridge. Backend `sim`: joystick forward tilt → target speed, reached under an
//! acceleration limit, integrated to position; a 300 ms command watchdog zeroes the joystick,
//! as the real bridge does. Backend `serial`: a real WHILL Model CK (see [`serial`]).
mod params;
pub use params::*;
pub mod serial;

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

/// The bridge for the backend its params name.
pub fn with_backend(p: &WhillBridgeParams) -> Result<Box<dyn Operator>, StepError> {
    match p.backend {
        Backend::Sim => Ok(Box::new(SimWhill::new(p))),
        Backend::Serial => Ok(Box::new(serial::SerialWhill::new(p)?)),
    }
}

pub struct SimWhill {
    params: WhillBridgeParams,
    period_ns: u64,
    motion: Motion,
    command: WheelchairCommand,
    last_command_ns: Option<u64>,
    last_step_ns: Option<u64>,
    /// Times the chair ran into the robot base.
    collisions: u64,
}

impl SimWhill {
    pub fn new(p: &WhillBridgeParams) -> SimWhill {
        SimWhill {
            params: p.clone(),
            period_ns: (1e9 / p.rate_hz) as u64,
            motion: Motion::new(p.max_speed_mps, p.max_accel_mps2),
            command: WheelchairCommand::default(),
            last_command_ns: None,
            last_step_ns: None,
            collisions: 0,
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
        let reach = self.params.start_distance_m - self.params.collision_distance_m;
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

    pub fn state(&self) -> WheelchairState {
        WheelchairState {
            speed_mps: self.motion.speed_mps,
            travelled_m: self.motion.travelled_m,
            distance_to_robot_m: Some(self.params.start_distance_m - self.motion.travelled_m),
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
            Event::Input { sample, .. } => {
                if let Body::WheelchairCommand(c) = &sample.body {
                    self.integrate(ctx.now_ns());
                    self.command = WheelchairCommand {
                        forward: c.forward.clamp(-100, 100),
                        sideways: c.sideways.clamp(-100, 100),
                    };
                    self.last_command_ns = Some(ctx.now_ns());
                }
            }
            Event::Tick => {
                self.integrate(ctx.now_ns());
                ctx.emit(STATE, Body::WheelchairState(self.state()))?;
            }
            _ => {}
        }
        Ok(())
    }

    fn stop(&mut self, ctx: &mut Context) {
        self.command = WheelchairCommand::default();
        self.last_command_ns = None;
        let _ = ctx.emit(STATE, Body::WheelchairState(self.state()));
    }

    fn status(&self) -> serde_json::Value {
        serde_json::json!({ "collisions": self.collisions })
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
            start_distance_m: 0.3,
            ..Default::default()
        };
        let mut chair = SimWhill::new(&p);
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
}
