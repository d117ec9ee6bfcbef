//! The WHILL Model CK serial protocol, as ShibataLab/whillpy and the official WHILL drivers
//! speak it (see `docs/devices.md` of the design brief): frames, a byte-by-byte parser, a
//! model of the chair (`chair`) and the serial line and pseudo-terminal (`serial`).
//!
//! It lives in the framework rather than in the bridge so that the `dressflow` command line
//! (`whill frame`, `whill-sim`) and the bridge share one definition of every byte.
pub mod calibration;
pub mod chair;
pub mod reckoning;
pub mod serial;

use std::fmt;

/// First byte of every frame ("protocol sign").
pub const SYNC: u8 = 0xAF;
/// Largest length byte a host command can have: SetSpeedProfile, 11 payload bytes + checksum.
pub const MAX_LENGTH: u8 = 12;
/// Smallest length byte: a command id and the checksum.
pub const MIN_LENGTH: u8 = 2;
/// Joystick values the chair accepts, each axis (whillpy refuses anything else).
pub const JOYSTICK_RANGE: std::ops::RangeInclusive<i8> = -100..=100;

const SET_POWER: u8 = 0x02;
const SET_JOYSTICK: u8 = 0x03;

/// A host-to-chair command the bridge sends.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Command {
    /// SetPower: `02 01` on, `02 00` off.
    Power { on: bool },
    /// SetJoystick: `03 UC FF SS`; UC 0 = the host controls the chair, 1 = the user's
    /// joystick does (the values are then ignored by the chair).
    Joystick {
        host_control: bool,
        forward: i8,
        sideways: i8,
    },
}

/// Why a command cannot be put into a frame.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    #[error("joystick {axis} {value} is outside -100..100 (the WHILL refuses it)")]
    OutOfRange { axis: &'static str, value: i8 },
}

/// Why a valid frame is not a command this crate knows.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CommandError {
    #[error("command 0x{0:02X} is not supported by dressflow")]
    Unsupported(u8),
    #[error("command 0x{id:02X} with a malformed payload {}", hex(.payload))]
    Malformed { id: u8, payload: Vec<u8> },
    #[error("a frame without a command id")]
    Empty,
}

impl Command {
    /// The joystick at rest under host control: what the bridge sends to stop the chair.
    pub const STOP: Command = Command::Joystick {
        host_control: true,
        forward: 0,
        sideways: 0,
    };
    /// The joystick handed back to the user.
    pub const RELEASE: Command = Command::Joystick {
        host_control: false,
        forward: 0,
        sideways: 0,
    };

    /// The command's payload (command id and parameters).
    pub fn payload(&self) -> Result<Vec<u8>, EncodeError> {
        match *self {
            Command::Power { on } => Ok(vec![SET_POWER, u8::from(on)]),
            Command::Joystick {
                host_control,
                forward,
                sideways,
            } => {
                for (axis, value) in [("forward", forward), ("sideways", sideways)] {
                    if !JOYSTICK_RANGE.contains(&value) {
                        return Err(EncodeError::OutOfRange { axis, value });
                    }
                }
                Ok(vec![
                    SET_JOYSTICK,
                    u8::from(!host_control),
                    forward as u8,
                    sideways as u8,
                ])
            }
        }
    }

    /// The whole frame: sync, length, payload, checksum.
    pub fn frame(&self) -> Result<Vec<u8>, EncodeError> {
        Ok(frame(&self.payload()?))
    }

    /// Reads a command from a frame's payload.
    pub fn decode(payload: &[u8]) -> Result<Command, CommandError> {
        let malformed = || CommandError::Malformed {
            id: payload[0],
            payload: payload.to_vec(),
        };
        match payload {
            [SET_POWER, on @ (0 | 1)] => Ok(Command::Power { on: *on == 1 }),
            [SET_JOYSTICK, control @ (0 | 1), forward, sideways] => {
                let (forward, sideways) = (*forward as i8, *sideways as i8);
                if !(JOYSTICK_RANGE.contains(&forward) && JOYSTICK_RANGE.contains(&sideways)) {
                    return Err(malformed());
                }
                Ok(Command::Joystick {
                    host_control: *control == 0,
                    forward,
                    sideways,
                })
            }
            [SET_POWER | SET_JOYSTICK, ..] => Err(malformed()),
            [id, ..] => Err(CommandError::Unsupported(*id)),
            [] => Err(CommandError::Empty),
        }
    }
}

impl fmt::Display for Command {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Command::Power { on } => write!(f, "SetPower {}", if *on { "on" } else { "off" }),
            Command::Joystick {
                host_control,
                forward,
                sideways,
            } => write!(
                f,
                "SetJoystick forward {forward} sideways {sideways} ({})",
                if *host_control {
                    "host control"
                } else {
                    "user control"
                }
            ),
        }
    }
}

/// Frames a payload: `AF L payload.. checksum`, L = payload length + 1, checksum = XOR of
/// every earlier byte.
pub fn frame(payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(payload.len() + 3);
    out.push(SYNC);
    out.push(payload.len() as u8 + 1);
    out.extend_from_slice(payload);
    out.push(checksum(&out));
    out
}

fn checksum(bytes: &[u8]) -> u8 {
    bytes.iter().fold(0, |x, b| x ^ b)
}

/// Bytes as the WHILL manuals print them: `AF 05 03 00 0A 00 A3`.
pub fn hex(bytes: &[u8]) -> String {
    bytes
        .iter()
        .map(|b| format!("{b:02X}"))
        .collect::<Vec<_>>()
        .join(" ")
}

/// Why bytes on the line were thrown away.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reject {
    /// Bytes before any sync byte.
    NoSync,
    /// A length byte outside `MIN_LENGTH..=MAX_LENGTH`.
    BadLength(u8),
    /// The last byte is not the XOR of the others.
    BadChecksum { expected: u8, got: u8 },
    /// The line went idle in the middle of a frame.
    Truncated,
}

impl fmt::Display for Reject {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Reject::NoSync => write!(f, "no 0xAF sync byte"),
            Reject::BadLength(l) => {
                write!(f, "length byte {l} outside {MIN_LENGTH}..={MAX_LENGTH}")
            }
            Reject::BadChecksum { expected, got } => {
                write!(f, "checksum 0x{got:02X}, expected 0x{expected:02X}")
            }
            Reject::Truncated => write!(f, "frame cut short"),
        }
    }
}

/// What the parser made of the bytes it was fed. Every byte fed ends up in exactly one item,
/// in order.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Parsed {
    /// A frame with a valid length and checksum (`bytes` is the whole frame).
    Frame { bytes: Vec<u8> },
    /// A run of bytes that could not be a frame.
    Rejected { bytes: Vec<u8>, reason: Reject },
}

impl Parsed {
    /// The payload of a frame (between the length byte and the checksum).
    pub fn payload(&self) -> Option<&[u8]> {
        match self {
            Parsed::Frame { bytes } => Some(&bytes[2..bytes.len() - 1]),
            Parsed::Rejected { .. } => None,
        }
    }

    pub fn bytes(&self) -> &[u8] {
        match self {
            Parsed::Frame { bytes } | Parsed::Rejected { bytes, .. } => bytes,
        }
    }
}

/// Byte-by-byte frame parser, as the chair reads its line. After a bad length or checksum it
/// resynchronises on the next sync byte inside the rejected bytes, so a corrupted or partial
/// frame costs no later frame.
#[derive(Default)]
pub struct Parser {
    /// Bytes before a sync byte, not yet reported.
    garbage: Vec<u8>,
    /// A frame being received: starts with `SYNC`.
    pending: Vec<u8>,
}

impl Parser {
    /// Garbage runs longer than this are reported without waiting for a sync byte.
    const MAX_GARBAGE: usize = 64;

    pub fn new() -> Parser {
        Parser::default()
    }

    /// Feeds bytes off the line; returns what they completed.
    pub fn feed(&mut self, bytes: &[u8]) -> Vec<Parsed> {
        let mut out = Vec::new();
        for &b in bytes {
            self.push(b, &mut out);
        }
        out
    }

    /// Reports what is held back: called when the line goes idle.
    pub fn flush(&mut self) -> Vec<Parsed> {
        let mut out = Vec::new();
        self.report_garbage(&mut out);
        if !self.pending.is_empty() {
            out.push(Parsed::Rejected {
                bytes: std::mem::take(&mut self.pending),
                reason: Reject::Truncated,
            });
        }
        out
    }

    fn push(&mut self, b: u8, out: &mut Vec<Parsed>) {
        if self.pending.is_empty() {
            if b == SYNC {
                self.report_garbage(out);
                self.pending.push(b);
            } else {
                self.garbage.push(b);
                if self.garbage.len() >= Self::MAX_GARBAGE {
                    self.report_garbage(out);
                }
            }
            return;
        }
        self.pending.push(b);
        let length = self.pending[1];
        if !(MIN_LENGTH..=MAX_LENGTH).contains(&length) {
            return self.resync(Reject::BadLength(length), out);
        }
        if self.pending.len() < usize::from(length) + 2 {
            return;
        }
        let (body, last) = self.pending.split_at(self.pending.len() - 1);
        let expected = checksum(body);
        if last[0] == expected {
            out.push(Parsed::Frame {
                bytes: std::mem::take(&mut self.pending),
            });
        } else {
            let got = last[0];
            self.resync(Reject::BadChecksum { expected, got }, out);
        }
    }

    /// Rejects the pending frame up to the next sync byte in it, and parses the rest again.
    fn resync(&mut self, reason: Reject, out: &mut Vec<Parsed>) {
        let pending = std::mem::take(&mut self.pending);
        let cut = pending[1..]
            .iter()
            .position(|&b| b == SYNC)
            .map_or(pending.len(), |i| i + 1);
        out.push(Parsed::Rejected {
            bytes: pending[..cut].to_vec(),
            reason,
        });
        for &b in &pending[cut..] {
            self.push(b, out);
        }
    }

    fn report_garbage(&mut self, out: &mut Vec<Parsed>) {
        if !self.garbage.is_empty() {
            out.push(Parsed::Rejected {
                bytes: std::mem::take(&mut self.garbage),
                reason: Reject::NoSync,
            });
        }
    }
}

#[cfg(test)]
mod tests;
