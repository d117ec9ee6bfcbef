//! The teleop operator's ports and params.
use msg::MsgType;
use operator::{positive, OperatorKind, Params, Port, Traits};
use serde::{Deserialize, Serialize};

/// Output `tilt`: the wanted forward tilt, as a prediction, so it goes where the MRD's would
/// (the safety gate's `prediction` input) and the gate's rules judge a person as a model.
pub const TILT: Port = Port::new("tilt", MsgType::WheelchairPrediction);

/// The `teleop` kind as dataflow.yaml names it. A device: a replay plays its tilts from the
/// recording instead of reading a joystick nobody holds.
pub static KIND: OperatorKind =
    OperatorKind::new::<TeleopParams>("teleop", &[], &[TILT], Traits::DEVICE);

/// Highest Linux key code (KEY_MAX in linux/input-event-codes.h).
pub const KEY_MAX: u16 = 0x2ff;
/// KEY_UP and KEY_W.
pub const DEFAULT_FORWARD_KEYS: [u16; 2] = [103, 17];
/// Highest `rate_hz`: a faster tick would only re-read the same device state.
pub const MAX_RATE_HZ: f64 = 1000.0;

/// Where the person's input comes from.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum Input {
    /// A joystick or gamepad through the Linux joystick API (`/dev/input/jsN`).
    #[default]
    Joystick,
    /// A keyboard through evdev (`/dev/input/eventN`).
    Keyboard,
    /// A fixed list of (time, tilt) points: a repeatable demonstration without a person.
    Script,
}

impl Input {
    /// Whether this input reads a device (`device` is then required).
    pub fn reads_device(self) -> bool {
        matches!(self, Input::Joystick | Input::Keyboard)
    }
}

#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct TeleopParams {
    pub input: Input,
    /// The device file: `/dev/input/js0` (joystick), `/dev/input/event3` (keyboard; the user
    /// needs the `input` group). Required for both; unused by `script`.
    pub device: Option<String>,
    /// Tick rate (Hz), the control period: one tilt per tick.
    pub rate_hz: f64,
    /// Tilt at full stick or with a forward key held, 0..=100.
    pub max_forward: f64,
    /// Joystick: the axis that drives (1: the left stick's vertical; pushed forward it reads
    /// negative, as the Linux joystick API has it).
    pub axis: u8,
    /// Joystick: the button that must be held for the chair to move (4: a shoulder button);
    /// letting go stops it at the next tick.
    pub deadman_button: u8,
    /// Joystick: stick deflections below this fraction of full scale give tilt 0, so a
    /// stick that does not centre exactly does not creep.
    pub dead_zone: f64,
    /// Keyboard: key codes (linux/input-event-codes.h) that move the chair at `max_forward`
    /// while held; the held key is the dead-man.
    pub forward_keys: Vec<u16>,
    /// Script: `[t_s, tilt]` points, piecewise linear in graph time since the node's first
    /// tick; tilt 0 before the first and after the last point.
    pub script: Vec<[f64; 2]>,
}

impl Default for TeleopParams {
    fn default() -> Self {
        Self {
            input: Input::Joystick,
            device: None,
            rate_hz: 20.0,
            max_forward: 10.0,
            axis: 1,
            deadman_button: 4,
            dead_zone: 0.1,
            forward_keys: DEFAULT_FORWARD_KEYS.to_vec(),
            script: Vec::new(),
        }
    }
}

fn err(name: &str, problem: impl Into<String>) -> Result<(), (String, String)> {
    Err((name.into(), problem.into()))
}

/// Whether `v` is a tilt the task can ask for: forward only, within the joystick's range.
fn is_tilt(v: f64) -> bool {
    (0.0..=100.0).contains(&v)
}

impl Params for TeleopParams {
    fn check(&self) -> Result<(), (String, String)> {
        positive("rate_hz", self.rate_hz)?;
        if self.rate_hz > MAX_RATE_HZ {
            return err(
                "rate_hz",
                format!("must be at most {MAX_RATE_HZ}, got {}", self.rate_hz),
            );
        }
        if !is_tilt(self.max_forward) {
            return err(
                "max_forward",
                format!("must be within 0..=100, got {}", self.max_forward),
            );
        }
        if !(0.0..1.0).contains(&self.dead_zone) {
            return err(
                "dead_zone",
                format!(
                    "must be a fraction of full scale in 0..1, got {}",
                    self.dead_zone
                ),
            );
        }
        match &self.device {
            None if self.input.reads_device() => {
                let example = match self.input {
                    Input::Keyboard => "/dev/input/event3",
                    _ => "/dev/input/js0",
                };
                return err(
                    "device",
                    format!(
                        "input `{}` needs the device file, e.g. `device: {example}`",
                        self.input_name()
                    ),
                );
            }
            Some(d) if d.is_empty() => return err("device", "must not be empty"),
            _ => {}
        }
        if self.input == Input::Keyboard && self.forward_keys.is_empty() {
            return err(
                "forward_keys",
                "input `keyboard` needs at least one key code",
            );
        }
        if let Some(k) = self.forward_keys.iter().find(|&&k| k > KEY_MAX) {
            return err(
                "forward_keys",
                format!("{k} is not a Linux key code (0..={KEY_MAX})"),
            );
        }
        if self.input == Input::Script && self.script.is_empty() {
            return err(
                "script",
                "input `script` needs at least one `[t_s, tilt]` point",
            );
        }
        let mut previous: Option<f64> = None;
        for (i, &[t, tilt]) in self.script.iter().enumerate() {
            let name = format!("script[{i}]");
            if !t.is_finite() || t < 0.0 {
                return err(
                    &name,
                    format!("time must be a finite number of seconds ≥ 0, got {t}"),
                );
            }
            if let Some(p) = previous.filter(|&p| t <= p) {
                return err(
                    &name,
                    format!("times must be strictly increasing, got {t} after {p}"),
                );
            }
            if !is_tilt(tilt) {
                return err(&name, format!("tilt must be within 0..=100, got {tilt}"));
            }
            previous = Some(t);
        }
        Ok(())
    }
}

impl TeleopParams {
    /// The `input` as params spell it.
    pub fn input_name(&self) -> &'static str {
        match self.input {
            Input::Joystick => "joystick",
            Input::Keyboard => "keyboard",
            Input::Script => "script",
        }
    }

    /// Graph-clock nanoseconds between ticks.
    pub fn period_ns(&self) -> u64 {
        (1e9 / self.rate_hz) as u64
    }
}
