//! Teleop: a person's input device as the wheelchair's wanted forward tilt, for kinesthetic
//! demonstrations (the person drives the chair while the robot's arms are guided by hand).
//!
//! The tilt goes out as a [`WheelchairPrediction`] with [`PredictionMethod::Teleop`], so it
//! takes the MRD's place at the safety gate and every one of the gate's rules still holds.
//! Each tick emits the tilt the device's state asks for now:
//!
//! * `joystick` (Linux joystick API): the stick's forward deflection beyond the dead zone,
//!   scaled to `max_forward`, only while the dead-man button is held;
//! * `keyboard` (evdev): `max_forward` while a forward key is held, the key being the dead-man;
//! * `script`: points interpolated in graph time, a demonstration without a person.
//!
//! Forward only: a stick pulled back gives 0, as the task only ever rolls the chair forward.
//! While the device is open its state is current, and the tilt is stamped with the tick's
//! graph time; when it is missing or lost the tilt is 0, stamped with the last tick at which
//! it was current, so the gate sees both a stop and a stale input.
mod device;
mod params;
pub use device::{DeviceState, Format, InputEvent};
pub use params::*;

use device::Device;
use msg::{Body, PredictionMethod, WheelchairPrediction};
use operator::{Context, Event, Operator, StepError};

/// Full scale of a Linux joystick axis.
const AXIS_FULL_SCALE: f64 = 32767.0;

#[derive(Debug, thiserror::Error)]
pub enum TeleopError {
    #[error("input `{0}` needs `device`, e.g. `device: /dev/input/js0`")]
    NoDevice(&'static str),
    #[error("cannot start the thread that reads {device}: {source}")]
    Thread {
        device: String,
        source: std::io::Error,
    },
}

pub struct Teleop {
    p: TeleopParams,
    period_ns: u64,
    /// `None` for `script`.
    device: Option<Device>,
    /// The graph time of the last tick at which the input was current (0: never).
    current_ns: u64,
    /// The graph time of the first tick: the script's zero.
    first_tick_ns: Option<u64>,
    last_tilt: f64,
    ticks: u64,
}

impl Teleop {
    /// Starts reading the device (joystick, keyboard). A device that cannot be opened is not
    /// an error: the tilt is 0 until it can be, and the log says so.
    pub fn new(p: &TeleopParams) -> Result<Teleop, TeleopError> {
        let format = match p.input {
            Input::Joystick => Some(Format::Joystick),
            Input::Keyboard => Some(Format::Evdev),
            Input::Script => None,
        };
        let device = match format {
            Some(format) => {
                let path = p
                    .device
                    .as_deref()
                    .ok_or(TeleopError::NoDevice(p.input_name()))?;
                Some(
                    Device::spawn(path, format).map_err(|source| TeleopError::Thread {
                        device: path.to_string(),
                        source,
                    })?,
                )
            }
            None => None,
        };
        Ok(Teleop {
            p: p.clone(),
            period_ns: p.period_ns(),
            device,
            current_ns: 0,
            first_tick_ns: None,
            last_tilt: 0.0,
            ticks: 0,
        })
    }

    /// The tilt the input asks for at `now`, and whether the input is current.
    fn read(&mut self, now: u64) -> (f64, bool) {
        let start = *self.first_tick_ns.get_or_insert(now);
        let Some(device) = &self.device else {
            let t = now.saturating_sub(start) as f64 * 1e-9;
            return (script_tilt(&self.p.script, t), true);
        };
        let s = device.state();
        if !s.connected {
            return (0.0, false);
        }
        let tilt = match self.p.input {
            Input::Keyboard => keyboard_tilt(&self.p, &s),
            _ => joystick_tilt(&self.p, &s),
        };
        (tilt, true)
    }

    fn emit(&mut self, ctx: &mut Context, tilt: f64, stamp: u64) -> Result<(), StepError> {
        self.last_tilt = tilt;
        ctx.emit(
            TILT,
            Body::WheelchairPrediction(WheelchairPrediction {
                tilt_mean: tilt,
                tilt_variance: 0.0,
                method: PredictionMethod::Teleop,
                input_stamp_ns: stamp,
            }),
        )?;
        Ok(())
    }
}

/// Forward deflection beyond the dead zone × `max_forward`, while the dead-man is held.
pub fn joystick_tilt(p: &TeleopParams, s: &DeviceState) -> f64 {
    if !s.buttons.contains(&p.deadman_button) {
        return 0.0;
    }
    let value = s.axes.get(&p.axis).copied().unwrap_or(0);
    // Pushed forward reads negative; -32768 is a hair beyond full scale.
    let forward = (-f64::from(value) / AXIS_FULL_SCALE).min(1.0);
    if forward <= 0.0 || forward < p.dead_zone {
        0.0
    } else {
        forward * p.max_forward
    }
}

/// `max_forward` while any forward key is held.
pub fn keyboard_tilt(p: &TeleopParams, s: &DeviceState) -> f64 {
    if p.forward_keys.iter().any(|k| s.keys.contains(k)) {
        p.max_forward
    } else {
        0.0
    }
}

/// The script's tilt `t` seconds after the first tick: piecewise linear between its points,
/// 0 before the first and after the last.
pub fn script_tilt(points: &[[f64; 2]], t: f64) -> f64 {
    let (Some(first), Some(last)) = (points.first(), points.last()) else {
        return 0.0;
    };
    if t < first[0] || t > last[0] {
        return 0.0;
    }
    for w in points.windows(2) {
        let ([t0, v0], [t1, v1]) = (w[0], w[1]);
        if t <= t1 {
            return v0 + (v1 - v0) * (t - t0) / (t1 - t0);
        }
    }
    last[1]
}

impl Operator for Teleop {
    fn tick_period_ns(&self) -> Option<u64> {
        Some(self.period_ns)
    }

    fn step(&mut self, ctx: &mut Context, event: Event<'_>) -> Result<(), StepError> {
        if let Event::Tick = event {
            let now = ctx.now_ns();
            self.ticks += 1;
            let (tilt, current) = self.read(now);
            if current {
                self.current_ns = now;
            }
            self.emit(ctx, tilt, self.current_ns)?;
        }
        Ok(())
    }

    /// A last tilt 0, stamped now: the person's input ends with the chair at rest.
    fn stop(&mut self, ctx: &mut Context) {
        let now = ctx.now_ns();
        if let Err(e) = self.emit(ctx, 0.0, now) {
            tracing::error!("cannot emit the final tilt 0: {e}");
        }
    }

    fn status(&self) -> serde_json::Value {
        // A script is always there.
        let s = self.device.as_ref().map_or_else(
            || DeviceState {
                connected: true,
                ..DeviceState::default()
            },
            |d| d.state().clone(),
        );
        serde_json::json!({
            "input": self.p.input_name(),
            "device": self.p.device,
            "connected": s.connected,
            "events": s.events,
            "garbage_bytes": s.garbage_bytes,
            "losses": s.losses,
            "opens": s.opens,
            "syn_dropped": s.syn_dropped,
            "last_error": s.last_error,
            "tilt": self.last_tilt,
            "ticks": self.ticks,
        })
    }
}

#[cfg(test)]
mod tests;
