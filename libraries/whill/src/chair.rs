//! A model of the chair: how it moves under a joystick tilt, and how it reacts to commands.
//! The bridge's `sim` backend and the simulated serial device (`dressflow whill-sim`) share it.
use super::Command;

/// Joystick tilts as the chair takes them: forward and sideways, -100..=100.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Joystick {
    pub forward: i8,
    pub sideways: i8,
}

/// Forward motion: the joystick's forward tilt sets a target speed, reached under an
/// acceleration limit, integrated to distance.
#[derive(Clone, Debug, PartialEq)]
pub struct Motion {
    /// Speed at full forward tilt (100), m/s.
    pub max_speed_mps: f64,
    /// Acceleration limit, m/s².
    pub max_accel_mps2: f64,
    pub speed_mps: f64,
    pub travelled_m: f64,
}

impl Motion {
    pub fn new(max_speed_mps: f64, max_accel_mps2: f64) -> Motion {
        Motion {
            max_speed_mps,
            max_accel_mps2,
            speed_mps: 0.0,
            travelled_m: 0.0,
        }
    }

    /// Moves on by `dt_s` seconds with the joystick tilted `forward` (-100..100).
    pub fn advance(&mut self, forward: i8, dt_s: f64) {
        let target = f64::from(forward) / 100.0 * self.max_speed_mps;
        let dv = (target - self.speed_mps)
            .clamp(-self.max_accel_mps2 * dt_s, self.max_accel_mps2 * dt_s);
        let v0 = self.speed_mps;
        self.speed_mps += dv;
        self.travelled_m += 0.5 * (v0 + self.speed_mps) * dt_s;
    }
}

/// The chair at the far end of the serial line: power, who holds the joystick, and motion.
#[derive(Clone, Debug, PartialEq)]
pub struct SimChair {
    pub powered: bool,
    /// True while the host (not the user's joystick) controls the chair.
    pub host_control: bool,
    /// The host's joystick values, as last commanded.
    pub joystick: Joystick,
    pub motion: Motion,
}

impl SimChair {
    pub fn new(motion: Motion) -> SimChair {
        SimChair {
            powered: false,
            host_control: false,
            joystick: Joystick::default(),
            motion,
        }
    }

    /// Takes one command off the line.
    pub fn apply(&mut self, command: Command) {
        match command {
            Command::Power { on } => {
                self.powered = on;
                if !on {
                    self.host_control = false;
                    self.joystick = Joystick::default();
                }
            }
            Command::Joystick {
                host_control,
                forward,
                sideways,
            } => {
                self.host_control = host_control;
                self.joystick = Joystick { forward, sideways };
            }
        }
    }

    /// The joystick the motors follow: the host's while it has control of a powered chair;
    /// otherwise the user's, which the simulation holds at rest.
    pub fn effective(&self) -> Joystick {
        if self.powered && self.host_control {
            self.joystick
        } else {
            Joystick::default()
        }
    }

    pub fn advance(&mut self, dt_s: f64) {
        let forward = self.effective().forward;
        self.motion.advance(forward, dt_s);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_chair_moves_only_powered_and_under_host_control() {
        let mut chair = SimChair::new(Motion::new(1.0, 0.5));
        let forward = Command::Joystick {
            host_control: true,
            forward: 50,
            sideways: 0,
        };
        chair.apply(forward);
        chair.advance(1.0);
        assert_eq!(chair.motion.speed_mps, 0.0, "unpowered");
        chair.apply(Command::Power { on: true });
        chair.apply(forward);
        chair.advance(0.5);
        assert!((chair.motion.speed_mps - 0.25).abs() < 1e-12, "{chair:?}");
        chair.advance(1.0);
        assert!(
            (chair.motion.speed_mps - 0.5).abs() < 1e-12,
            "target reached"
        );
        chair.apply(Command::RELEASE);
        assert!(!chair.host_control);
        assert_eq!(chair.effective(), Joystick::default());
        chair.apply(Command::Power { on: false });
        assert!(!chair.powered);
    }
}
