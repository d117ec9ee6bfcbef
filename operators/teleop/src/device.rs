//! Reading a person's input device: the Linux joystick API (`/dev/input/jsN`) or evdev
//! (`/dev/input/eventN`), on a background thread whose blocking reads keep a shared
//! [`DeviceState`] current, so a tick only looks at the latest state and never waits for the
//! device.
//!
//! Anything that is not a well-formed event is skipped a byte at a time until the stream lines
//! up again, and counted; it changes nothing, so it cannot move the chair. The end of the file
//! or a read error (the device unplugged) releases everything, which stops the chair, and the
//! thread keeps trying to open the device again.
use operator::lock;
use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::io::{ErrorKind, Read};
use std::path::PathBuf;
use std::sync::{Arc, Mutex, MutexGuard, Weak};
use std::time::Duration;
use tracing::{debug, info, warn};

/// Pause between attempts to open a device that is missing or was lost.
pub const RETRY: Duration = Duration::from_secs(1);

/// linux/joystick.h: `JS_EVENT_BUTTON`, `JS_EVENT_AXIS`, `JS_EVENT_INIT`.
const JS_BUTTON: u8 = 0x01;
const JS_AXIS: u8 = 0x02;
const JS_INIT: u8 = 0x80;
/// linux/input-event-codes.h: `EV_SYN`, `EV_KEY`, `EV_MAX`, `SYN_DROPPED`.
const EV_SYN: u16 = 0x00;
const EV_KEY: u16 = 0x01;
const EV_MAX: u16 = 0x1f;
const SYN_DROPPED: u16 = 3;

/// The wire format of the device file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// `struct js_event { u32 time_ms; i16 value; u8 type; u8 number; }`, little-endian.
    Joystick,
    /// `struct input_event { i64 tv_sec; i64 tv_usec; u16 type; u16 code; i32 value; }`, as
    /// 64-bit Linux lays it out.
    Evdev,
}

impl Format {
    /// Bytes per event.
    pub const fn event_size(self) -> usize {
        match self {
            Format::Joystick => 8,
            Format::Evdev => 24,
        }
    }

    pub const fn name(self) -> &'static str {
        match self {
            Format::Joystick => "joystick",
            Format::Evdev => "evdev",
        }
    }

    /// The event in `chunk` (exactly [`Format::event_size`] bytes), or `None` when it is not a
    /// well-formed one.
    pub fn decode(self, chunk: &[u8]) -> Option<InputEvent> {
        match self {
            Format::Joystick => {
                let c: &[u8; 8] = chunk.try_into().ok()?;
                let value = i16::from_le_bytes([c[4], c[5]]);
                let number = c[7];
                // The initial state comes as INIT events; it is state like any other.
                match c[6] & !JS_INIT {
                    JS_BUTTON => match value {
                        0 | 1 => Some(InputEvent::Button {
                            number,
                            pressed: value == 1,
                        }),
                        _ => None,
                    },
                    JS_AXIS => Some(InputEvent::Axis { number, value }),
                    _ => None,
                }
            }
            Format::Evdev => {
                let c: &[u8; 24] = chunk.try_into().ok()?;
                let sec = i64::from_le_bytes(c[0..8].try_into().ok()?);
                let usec = i64::from_le_bytes(c[8..16].try_into().ok()?);
                let ty = u16::from_le_bytes([c[16], c[17]]);
                let code = u16::from_le_bytes([c[18], c[19]]);
                let value = i32::from_le_bytes(c[20..24].try_into().ok()?);
                // A real timestamp is not negative and its microseconds are below a second:
                // two more ways to tell a misaligned read from an event.
                if sec < 0 || !(0..1_000_000).contains(&usec) || ty > EV_MAX {
                    return None;
                }
                match (ty, code, value) {
                    // 0 release, 1 press, 2 autorepeat (still held).
                    (EV_KEY, _, 0..=2) => Some(InputEvent::Key {
                        code,
                        held: value != 0,
                    }),
                    (EV_KEY, ..) => None,
                    (EV_SYN, SYN_DROPPED, _) => Some(InputEvent::Dropped),
                    _ => Some(InputEvent::Other),
                }
            }
        }
    }
}

/// One well-formed event.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InputEvent {
    Button {
        number: u8,
        pressed: bool,
    },
    Axis {
        number: u8,
        value: i16,
    },
    Key {
        code: u16,
        held: bool,
    },
    /// `SYN_DROPPED`: the kernel's queue overflowed and events were lost, perhaps a release.
    Dropped,
    /// Valid, but nothing the operator needs (sync reports, scan codes, LEDs, …).
    Other,
}

/// The device as the reader thread last saw it.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct DeviceState {
    /// Open, and read without error since.
    pub connected: bool,
    pub axes: BTreeMap<u8, i16>,
    /// Joystick buttons held.
    pub buttons: BTreeSet<u8>,
    /// Keys held.
    pub keys: BTreeSet<u16>,
    /// Well-formed events read.
    pub events: u64,
    /// Bytes skipped because they were not part of a well-formed event.
    pub garbage_bytes: u64,
    /// Times the device was lost while open (end of file or read error).
    pub losses: u64,
    /// Times the device was opened.
    pub opens: u64,
    /// `SYN_DROPPED` reports (everything was released for each).
    pub syn_dropped: u64,
    /// Why the device is not connected, when it is not.
    pub last_error: Option<String>,
}

impl DeviceState {
    fn apply(&mut self, e: InputEvent) {
        match e {
            InputEvent::Button { number, pressed } => set(&mut self.buttons, number, pressed),
            InputEvent::Axis { number, value } => {
                self.axes.insert(number, value);
            }
            InputEvent::Key { code, held } => set(&mut self.keys, code, held),
            InputEvent::Dropped => {
                // A release may be among what was lost: stop until the keys speak again
                // (a held key's autorepeat brings it back within a fraction of a second).
                self.syn_dropped += 1;
                self.release_all();
            }
            InputEvent::Other => {}
        }
    }

    fn release_all(&mut self) {
        self.axes.clear();
        self.buttons.clear();
        self.keys.clear();
    }

    /// Applies every whole event at the start of `buf`, skipping and counting one byte at a
    /// time where no well-formed event starts. Returns the bytes consumed; the rest is the
    /// start of an event still to come.
    pub fn feed(&mut self, format: Format, buf: &[u8]) -> usize {
        let size = format.event_size();
        let mut at = 0;
        while buf.len() - at >= size {
            match format.decode(&buf[at..at + size]) {
                Some(e) => {
                    self.apply(e);
                    self.events += 1;
                    at += size;
                }
                None => {
                    self.garbage_bytes += 1;
                    at += 1;
                }
            }
        }
        at
    }

    fn opened(&mut self) {
        self.connected = true;
        self.opens += 1;
        self.last_error = None;
        self.release_all();
    }

    /// Lost while open: everything released, which stops the chair.
    fn lost(&mut self, why: String) {
        self.connected = false;
        self.losses += 1;
        self.last_error = Some(why);
        self.release_all();
    }
}

fn set<T: Ord>(set: &mut BTreeSet<T>, item: T, on: bool) {
    if on {
        set.insert(item);
    } else {
        set.remove(&item);
    }
}

/// A device read by a background thread.
pub struct Device {
    state: Arc<Mutex<DeviceState>>,
}

impl Device {
    /// Starts the reader thread. A device that cannot be opened is not an error: the thread
    /// keeps trying, and the state says it is not connected.
    pub fn spawn(path: &str, format: Format) -> std::io::Result<Device> {
        let state = Arc::new(Mutex::new(DeviceState::default()));
        let reader = Reader {
            path: PathBuf::from(path),
            format,
            state: Arc::downgrade(&state),
        };
        std::thread::Builder::new()
            .name("teleop-device".into())
            .spawn(move || reader.run())?;
        Ok(Device { state })
    }

    pub fn state(&self) -> MutexGuard<'_, DeviceState> {
        lock(&self.state)
    }
}

/// The thread's side. It holds the state weakly: once the operator is gone it ends at its
/// next wake (a blocking read of a silent device can keep it until the process exits, which
/// costs nothing).
struct Reader {
    path: PathBuf,
    format: Format,
    state: Weak<Mutex<DeviceState>>,
}

impl Reader {
    fn run(self) {
        let device = self.path.display().to_string();
        // Whether the current outage (or the failure to open at start) has been logged.
        let mut outage_logged = false;
        loop {
            match File::open(&self.path) {
                Ok(file) => {
                    let Some(opens) = self.update(|s| {
                        s.opened();
                        s.opens
                    }) else {
                        return;
                    };
                    if opens > 1 {
                        info!(%device, "input device reopened: the chair follows it again");
                    } else {
                        info!(%device, format = self.format.name(), "input device open");
                    }
                    let Some(why) = self.read(file) else {
                        return;
                    };
                    warn!(%device, "input device lost ({why}): the chair was stopped (tilt 0); retrying to open it every {RETRY:?}");
                    outage_logged = true;
                }
                Err(e) => {
                    let why = if e.kind() == ErrorKind::PermissionDenied {
                        format!("{e}; the user needs read access, e.g. the `input` group")
                    } else {
                        e.to_string()
                    };
                    if !outage_logged {
                        warn!(%device, "cannot open the input device ({why}): the chair stays stopped (tilt 0); retrying to open it every {RETRY:?}");
                        outage_logged = true;
                    } else {
                        debug!(%device, "still cannot open the input device: {why}");
                    }
                    if self.update(|s| s.last_error = Some(why)).is_none() {
                        return;
                    }
                }
            }
            std::thread::sleep(RETRY);
            if self.state.strong_count() == 0 {
                return;
            }
        }
    }

    /// Runs `f` on the state; `None` once the operator is gone.
    fn update<R>(&self, f: impl FnOnce(&mut DeviceState) -> R) -> Option<R> {
        let state = self.state.upgrade()?;
        let mut s = lock(&state);
        Some(f(&mut s))
    }

    /// Reads until the device is lost (`Some(why)`, the state already says so) or the
    /// operator is gone (`None`).
    fn read(&self, mut file: File) -> Option<String> {
        let size = self.format.event_size();
        let mut chunk = vec![0u8; size * 64];
        let mut pending: Vec<u8> = Vec::with_capacity(chunk.len() + size);
        loop {
            let why = match file.read(&mut chunk) {
                Ok(0) => "end of file".to_string(),
                Ok(n) => {
                    pending.extend_from_slice(&chunk[..n]);
                    let used = self.update(|s| s.feed(self.format, &pending))?;
                    pending.drain(..used);
                    continue;
                }
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(e) => format!("read error: {e}"),
            };
            let torn = pending.len() as u64;
            self.update(|s| {
                // An event cut off by the loss is garbage too.
                s.garbage_bytes += torn;
                s.lost(why.clone());
            })?;
            return Some(why);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn js(time_ms: u32, value: i16, ty: u8, number: u8) -> Vec<u8> {
        let mut b = time_ms.to_le_bytes().to_vec();
        b.extend_from_slice(&value.to_le_bytes());
        b.extend_from_slice(&[ty, number]);
        b
    }

    fn ev(usec: i64, ty: u16, code: u16, value: i32) -> Vec<u8> {
        let mut b = 1_700_000_000i64.to_le_bytes().to_vec();
        b.extend_from_slice(&usec.to_le_bytes());
        b.extend_from_slice(&ty.to_le_bytes());
        b.extend_from_slice(&code.to_le_bytes());
        b.extend_from_slice(&value.to_le_bytes());
        b
    }

    #[test]
    fn joystick_events_decode_and_bad_types_or_button_values_do_not() {
        let f = Format::Joystick;
        assert_eq!(
            f.decode(&js(5, 1, 0x81, 4)),
            Some(InputEvent::Button {
                number: 4,
                pressed: true
            })
        );
        assert_eq!(
            f.decode(&js(5, -300, 0x02, 1)),
            Some(InputEvent::Axis {
                number: 1,
                value: -300
            })
        );
        assert_eq!(f.decode(&js(5, 2, 0x01, 4)), None, "button value 2");
        assert_eq!(f.decode(&js(5, -1, 0x01, 4)), None, "button value -1");
        assert_eq!(f.decode(&js(5, 0, 0x03, 4)), None, "type 3");
        assert_eq!(f.decode(&js(5, 0, 0x80, 4)), None, "INIT alone");
        assert_eq!(f.decode(&[0u8; 7]), None, "short chunk");
    }

    #[test]
    fn evdev_events_decode_and_bad_types_or_key_values_do_not() {
        let f = Format::Evdev;
        for (v, held) in [(0, false), (1, true), (2, true)] {
            assert_eq!(
                f.decode(&ev(0, 1, 103, v)),
                Some(InputEvent::Key { code: 103, held })
            );
        }
        assert_eq!(f.decode(&ev(0, 1, 103, 3)), None, "EV_KEY value 3");
        assert_eq!(f.decode(&ev(0, 1, 103, -1)), None, "EV_KEY value -1");
        assert_eq!(f.decode(&ev(0, 0x20, 0, 0)), None, "type above EV_MAX");
        assert_eq!(f.decode(&ev(1_000_000, 1, 103, 1)), None, "usec ≥ 1 s");
        assert_eq!(f.decode(&ev(-1, 1, 103, 1)), None, "usec < 0");
        let mut negative_sec = ev(0, 1, 103, 1);
        negative_sec[7] = 0x80;
        assert_eq!(f.decode(&negative_sec), None, "tv_sec < 0");
        assert_eq!(f.decode(&ev(0, 4, 4, 0x70052)), Some(InputEvent::Other));
        assert_eq!(f.decode(&ev(0, 0, 0, 0)), Some(InputEvent::Other));
        assert_eq!(f.decode(&ev(0, 0, 3, 0)), Some(InputEvent::Dropped));
    }

    /// Garbage is skipped a byte at a time and counted; the events around it still apply, and
    /// a partial event waits for its rest.
    #[test]
    fn feed_resynchronises_past_garbage_and_keeps_a_partial_event() {
        let mut s = DeviceState::default();
        let mut buf = vec![0xFF; 13];
        buf.extend(ev(250_000, 1, 103, 1));
        let next = ev(250_000, 1, 103, 0);
        buf.extend(&next[..10]);
        let used = s.feed(Format::Evdev, &buf);
        assert_eq!(used, 13 + 24);
        assert_eq!((s.garbage_bytes, s.events), (13, 1));
        assert!(s.keys.contains(&103));
        let mut rest = buf[used..].to_vec();
        rest.extend(&next[10..]);
        assert_eq!(s.feed(Format::Evdev, &rest), 24);
        assert_eq!((s.garbage_bytes, s.events), (13, 2));
        assert!(s.keys.is_empty());
    }

    #[test]
    fn syn_dropped_releases_everything() {
        let mut s = DeviceState::default();
        let mut buf = ev(0, 1, 103, 1);
        buf.extend(ev(0, 0, 3, 0));
        s.feed(Format::Evdev, &buf);
        assert!(s.keys.is_empty());
        assert_eq!(s.syn_dropped, 1);
    }
}
