//! WHILL bridge. Backend `sim`: joystick forward tilt → target speed, reached under an
//! acceleration limit, integrated to position; a 300 ms command watchdog zeroes the joystick,
//! as the real bridge does.
use dressflow::catalog::{Backend, WhillBridgeParams};
use dressflow::msg::{Body, WheelchairCommand, WheelchairState};
use dressflow::runtime::{Context, Event, Operator, StepError};

/// Without a fresh command the joystick is set to (0, 0).
pub const COMMAND_WATCHDOG_NS: u64 = 300_000_000;

pub struct SimWhill {
    params: WhillBridgeParams,
    period_ns: u64,
    speed: f64,
    travelled: f64,
    command: WheelchairCommand,
    last_command_ns: Option<u64>,
    last_step_ns: Option<u64>,
}

impl SimWhill {
    pub fn new(p: &WhillBridgeParams) -> Result<SimWhill, StepError> {
        if p.backend != Backend::Sim {
            return Err(format!(
                "backend `{:?}` is not available in this build of the WHILL bridge; use `backend: sim`",
                p.backend
            )
            .into());
        }
        Ok(SimWhill {
            params: p.clone(),
            period_ns: (1e9 / p.rate_hz) as u64,
            speed: 0.0,
            travelled: 0.0,
            command: WheelchairCommand::default(),
            last_command_ns: None,
            last_step_ns: None,
        })
    }

    fn integrate(&mut self, now: u64) {
        if self
            .last_command_ns
            .is_none_or(|t| now.saturating_sub(t) > COMMAND_WATCHDOG_NS)
        {
            self.command = WheelchairCommand::default();
        }
        let dt = self
            .last_step_ns
            .map_or(0.0, |t| now.saturating_sub(t) as f64 * 1e-9);
        self.last_step_ns = Some(now);
        let target = f64::from(self.command.forward) / 100.0 * self.params.max_speed_mps;
        let dv = (target - self.speed).clamp(
            -self.params.max_accel_mps2 * dt,
            self.params.max_accel_mps2 * dt,
        );
        let v0 = self.speed;
        self.speed += dv;
        self.travelled += 0.5 * (v0 + self.speed) * dt;
    }

    pub fn state(&self) -> WheelchairState {
        WheelchairState {
            speed_mps: self.speed,
            travelled_m: self.travelled,
            distance_to_robot_m: Some(self.params.start_distance_m - self.travelled),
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
                ctx.emit("state", Body::WheelchairState(self.state()))?;
            }
            _ => {}
        }
        Ok(())
    }

    fn stop(&mut self, ctx: &mut Context) {
        self.command = WheelchairCommand::default();
        self.last_command_ns = None;
        let _ = ctx.emit("state", Body::WheelchairState(self.state()));
    }
}
