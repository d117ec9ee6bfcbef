//! The operator against a real FIFO standing in for the device file: the test writes the
//! device's events into it and steps the operator on virtual time, waiting (bounded) for the
//! reader thread through the status counters.
use super::*;
use msg::Body;
use operator::Params;
use std::ffi::CString;
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::os::unix::ffi::OsStrExt;
use std::os::unix::fs::OpenOptionsExt;
use std::path::PathBuf;
use std::time::{Duration, Instant};

const MS: u64 = 1_000_000;

/// A named pipe in the temp dir, removed on drop.
struct Fifo {
    path: PathBuf,
}

impl Fifo {
    fn new(name: &str) -> Fifo {
        let path =
            std::env::temp_dir().join(format!("dressflow-teleop-{}-{name}", std::process::id()));
        let _ = std::fs::remove_file(&path);
        let c = CString::new(path.as_os_str().as_bytes()).expect("temp path without NUL");
        // SAFETY: `c` is a valid NUL-terminated path that outlives the call.
        let rc = unsafe { libc::mkfifo(c.as_ptr(), 0o600) };
        assert_eq!(
            rc,
            0,
            "mkfifo {}: {}",
            path.display(),
            std::io::Error::last_os_error()
        );
        Fifo { path }
    }

    fn device(&self) -> Option<String> {
        Some(self.path.display().to_string())
    }

    /// The writer end, once the operator's thread is opening the reader end. Non-blocking
    /// open fails with ENXIO until then, so this never hangs.
    fn writer(&self, within: Duration) -> File {
        let deadline = Instant::now() + within;
        loop {
            match OpenOptions::new()
                .write(true)
                .custom_flags(libc::O_NONBLOCK)
                .open(&self.path)
            {
                Ok(f) => return f,
                Err(e) if e.raw_os_error() == Some(libc::ENXIO) && Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(5));
                }
                Err(e) => panic!("no reader opened {} in time: {e}", self.path.display()),
            }
        }
    }
}

impl Drop for Fifo {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// Polls the operator's status until `ok` holds, for at most `within`.
fn wait_for(
    op: &Teleop,
    what: &str,
    within: Duration,
    ok: impl Fn(&serde_json::Value) -> bool,
) -> serde_json::Value {
    let deadline = Instant::now() + within;
    loop {
        let s = op.status();
        if ok(&s) {
            return s;
        }
        assert!(
            Instant::now() < deadline,
            "timed out waiting for {what}: {s}"
        );
        std::thread::sleep(Duration::from_millis(2));
    }
}

fn wait_events(op: &Teleop, n: u64) -> serde_json::Value {
    wait_for(op, &format!("{n} events"), Duration::from_secs(2), |s| {
        s["events"].as_u64() == Some(n)
    })
}

fn connected(op: &Teleop) -> serde_json::Value {
    wait_for(op, "connected", Duration::from_secs(2), |s| {
        s["connected"] == true
    })
}

/// One tick at `now`: (tilt, input stamp).
fn tick(op: &mut Teleop, ctx: &mut Context, now: u64) -> (f64, u64) {
    ctx.set_now_ns(now);
    op.step(ctx, Event::Tick).expect("tick");
    let out = ctx.take_emitted();
    assert_eq!(out.len(), 1, "one tilt per tick");
    let (port, Body::WheelchairPrediction(p)) = &out[0] else {
        panic!("not a prediction: {out:?}");
    };
    assert_eq!(port, TILT.name);
    assert_eq!(p.method, PredictionMethod::Teleop);
    assert_eq!(p.tilt_variance, 0.0);
    (p.tilt_mean, p.input_stamp_ns)
}

/// `struct js_event`.
fn js(time_ms: u32, value: i16, ty: u8, number: u8) -> Vec<u8> {
    let mut b = time_ms.to_le_bytes().to_vec();
    b.extend_from_slice(&value.to_le_bytes());
    b.extend_from_slice(&[ty, number]);
    b
}

/// `struct input_event` on 64-bit Linux.
fn ev(ty: u16, code: u16, value: i32) -> Vec<u8> {
    let mut b = 1_700_000_000i64.to_le_bytes().to_vec();
    b.extend_from_slice(&250_000i64.to_le_bytes());
    b.extend_from_slice(&ty.to_le_bytes());
    b.extend_from_slice(&code.to_le_bytes());
    b.extend_from_slice(&value.to_le_bytes());
    b
}

fn send(w: &mut File, bytes: &[u8]) {
    w.write_all(bytes).expect("write to the FIFO");
}

fn joystick(fifo: &Fifo) -> (Teleop, Context) {
    let p = TeleopParams {
        device: fifo.device(),
        ..TeleopParams::default()
    };
    p.check().expect("valid params");
    let op = Teleop::new(&p).expect("teleop");
    (op, Context::new(KIND.outputs))
}

const PRESS_DEADMAN: u8 = 0x01;
const AXIS: u8 = 0x02;
const INIT: u8 = 0x80;

#[test]
fn joystick_moves_with_the_deadman_held_and_stops_at_the_next_tick_when_released() {
    let fifo = Fifo::new("js-deadman");
    let (mut op, mut ctx) = joystick(&fifo);
    let mut w = fifo.writer(Duration::from_secs(2));
    connected(&op);
    assert_eq!(op.tick_period_ns(), Some(50 * MS), "20 Hz by default");
    // The initial state as the driver reports it on open: all released, stick centred.
    send(&mut w, &js(0, 0, PRESS_DEADMAN | INIT, 4));
    send(&mut w, &js(0, 0, AXIS | INIT, 1));
    wait_events(&op, 2);
    assert_eq!(tick(&mut op, &mut ctx, 1_000 * MS), (0.0, 1_000 * MS));

    // Stick half forward without the dead-man: nothing.
    send(&mut w, &js(10, -16384, AXIS, 1));
    wait_events(&op, 3);
    assert_eq!(tick(&mut op, &mut ctx, 1_050 * MS).0, 0.0);

    // Dead-man held: half of max_forward (10), stamped with the tick.
    send(&mut w, &js(20, 1, PRESS_DEADMAN, 4));
    wait_events(&op, 4);
    let (tilt, stamp) = tick(&mut op, &mut ctx, 1_100 * MS);
    let want = 16384.0 / 32767.0 * 10.0;
    assert!((tilt - want).abs() < 1e-9, "{tilt} vs {want}");
    assert_eq!(stamp, 1_100 * MS);

    // Full forward, and a hair beyond (-32768): max_forward, no more.
    send(&mut w, &js(30, -32768, AXIS, 1));
    wait_events(&op, 5);
    assert_eq!(tick(&mut op, &mut ctx, 1_150 * MS).0, 10.0);

    // Inside the dead zone (6 % of full scale): 0.
    send(&mut w, &js(40, -2000, AXIS, 1));
    wait_events(&op, 6);
    assert_eq!(tick(&mut op, &mut ctx, 1_200 * MS).0, 0.0);

    // Forward again, then the dead-man let go: the very next tick is 0.
    send(&mut w, &js(50, -32767, AXIS, 1));
    wait_events(&op, 7);
    assert_eq!(tick(&mut op, &mut ctx, 1_250 * MS).0, 10.0);
    send(&mut w, &js(60, 0, PRESS_DEADMAN, 4));
    wait_events(&op, 8);
    assert_eq!(tick(&mut op, &mut ctx, 1_300 * MS), (0.0, 1_300 * MS));

    // The stop's last word is 0.
    send(&mut w, &js(70, 1, PRESS_DEADMAN, 4));
    wait_events(&op, 9);
    assert_eq!(tick(&mut op, &mut ctx, 1_350 * MS).0, 10.0);
    ctx.set_now_ns(1_360 * MS);
    op.stop(&mut ctx);
    let out = ctx.take_emitted();
    let [(_, Body::WheelchairPrediction(p))] = out.as_slice() else {
        panic!("one final tilt: {out:?}");
    };
    assert_eq!((p.tilt_mean, p.input_stamp_ns), (0.0, 1_360 * MS));
}

#[test]
fn backward_stick_gives_zero() {
    let fifo = Fifo::new("js-backward");
    let (mut op, mut ctx) = joystick(&fifo);
    let mut w = fifo.writer(Duration::from_secs(2));
    connected(&op);
    send(&mut w, &js(0, 1, PRESS_DEADMAN, 4));
    send(&mut w, &js(1, 20000, AXIS, 1));
    wait_events(&op, 2);
    assert_eq!(tick(&mut op, &mut ctx, 100 * MS).0, 0.0);
    send(&mut w, &js(2, 32767, AXIS, 1));
    wait_events(&op, 3);
    assert_eq!(tick(&mut op, &mut ctx, 150 * MS).0, 0.0);
    // Another axis (the stick's sideways) moves nothing either.
    send(&mut w, &js(3, -32767, AXIS, 0));
    wait_events(&op, 4);
    assert_eq!(tick(&mut op, &mut ctx, 200 * MS).0, 0.0);
}

#[test]
fn unplugged_device_stops_the_chair_at_the_next_tick_and_is_reopened() {
    let fifo = Fifo::new("js-unplug");
    let (mut op, mut ctx) = joystick(&fifo);
    let mut w = fifo.writer(Duration::from_secs(2));
    connected(&op);
    send(&mut w, &js(0, 1, PRESS_DEADMAN, 4));
    send(&mut w, &js(1, -32767, AXIS, 1));
    wait_events(&op, 2);
    assert_eq!(tick(&mut op, &mut ctx, 500 * MS), (10.0, 500 * MS));

    drop(w);
    let s = wait_for(&op, "the loss", Duration::from_secs(2), |s| {
        s["losses"].as_u64() == Some(1)
    });
    assert_eq!(s["connected"], false);
    assert_eq!(s["last_error"], "end of file");
    // Stopped, and stamped with the last tick the device was current at: stale for the gate.
    assert_eq!(tick(&mut op, &mut ctx, 550 * MS), (0.0, 500 * MS));
    assert_eq!(tick(&mut op, &mut ctx, 600 * MS), (0.0, 500 * MS));

    // Plugged back in: reopened within the retry period, and nothing is held any more.
    let _w = fifo.writer(Duration::from_secs(5));
    let s = wait_for(&op, "the reopen", Duration::from_secs(5), |s| {
        s["opens"].as_u64() == Some(2) && s["connected"] == true
    });
    assert_eq!(s["losses"], 1);
    assert_eq!(tick(&mut op, &mut ctx, 2_000 * MS), (0.0, 2_000 * MS));
}

#[test]
fn garbage_bytes_are_counted_and_never_move_the_chair() {
    let fifo = Fifo::new("js-garbage");
    let (mut op, mut ctx) = joystick(&fifo);
    let mut w = fifo.writer(Duration::from_secs(2));
    connected(&op);
    // Dead-man held, stick centred.
    send(&mut w, &js(0x0A0B_0C0D, 1, PRESS_DEADMAN, 4));
    send(&mut w, &js(0x0A0B_0C0D, 0, AXIS, 1));
    wait_events(&op, 2);
    assert_eq!(tick(&mut op, &mut ctx, 100 * MS).0, 0.0);

    send(&mut w, &[0xFF; 13]);
    // Only the windows that fit are judged until more bytes come.
    wait_for(&op, "garbage", Duration::from_secs(2), |s| {
        s["garbage_bytes"].as_u64() >= Some(6)
    });
    assert_eq!(tick(&mut op, &mut ctx, 150 * MS).0, 0.0);

    // The valid event after the garbage still counts, and only it.
    send(&mut w, &js(0x0A0B_0C0D, -32767, AXIS, 1));
    let s = wait_events(&op, 3);
    assert!(s["garbage_bytes"].as_u64() >= Some(13), "{s}");
    assert_eq!(s["connected"], true);
    assert_eq!(tick(&mut op, &mut ctx, 200 * MS).0, 10.0);

    // A button event with an impossible value is garbage, not a release or a press.
    let mut bad = js(0x0A0B_0C0D, 7, PRESS_DEADMAN, 4);
    bad.extend(js(0x0A0B_0C0D, 0, PRESS_DEADMAN, 4));
    send(&mut w, &bad);
    let s = wait_events(&op, 4);
    assert!(s["garbage_bytes"].as_u64() >= Some(21), "{s}");
    assert_eq!(tick(&mut op, &mut ctx, 250 * MS).0, 0.0, "the real release");
}

#[test]
fn keyboard_moves_while_a_forward_key_is_held() {
    const EV_SYN: u16 = 0;
    const EV_KEY: u16 = 1;
    const EV_MSC: u16 = 4;
    const KEY_UP: u16 = 103;
    const KEY_W: u16 = 17;
    const KEY_DOWN: u16 = 108;
    let fifo = Fifo::new("kbd");
    let p = TeleopParams {
        input: Input::Keyboard,
        device: fifo.device(),
        max_forward: 12.0,
        ..TeleopParams::default()
    };
    p.check().expect("valid params");
    let mut op = Teleop::new(&p).expect("teleop");
    let mut ctx = Context::new(KIND.outputs);
    let mut w = fifo.writer(Duration::from_secs(2));
    connected(&op);
    let key = |code, value| {
        let mut b = ev(EV_MSC, 4, 0x70052);
        b.extend(ev(EV_KEY, code, value));
        b.extend(ev(EV_SYN, 0, 0));
        b
    };
    assert_eq!(tick(&mut op, &mut ctx, 0).0, 0.0);

    send(&mut w, &key(KEY_UP, 1));
    wait_events(&op, 3);
    assert_eq!(tick(&mut op, &mut ctx, 50 * MS), (12.0, 50 * MS));
    for (i, now) in [100, 150, 200].into_iter().enumerate() {
        send(&mut w, &key(KEY_UP, 2));
        wait_events(&op, 6 + 3 * i as u64);
        assert_eq!(tick(&mut op, &mut ctx, now * MS).0, 12.0, "autorepeat");
    }
    send(&mut w, &key(KEY_UP, 0));
    wait_events(&op, 15);
    assert_eq!(tick(&mut op, &mut ctx, 250 * MS).0, 0.0, "released");

    // Another key moves nothing; W does, and two held keys need both released.
    send(&mut w, &key(KEY_DOWN, 1));
    wait_events(&op, 18);
    assert_eq!(tick(&mut op, &mut ctx, 300 * MS).0, 0.0);
    send(&mut w, &key(KEY_W, 1));
    send(&mut w, &key(KEY_UP, 1));
    wait_events(&op, 24);
    assert_eq!(tick(&mut op, &mut ctx, 350 * MS).0, 12.0);
    send(&mut w, &key(KEY_W, 0));
    wait_events(&op, 27);
    assert_eq!(tick(&mut op, &mut ctx, 400 * MS).0, 12.0);

    // The kernel dropped events: maybe a release, so stop.
    send(&mut w, &ev(EV_SYN, 3, 0));
    let s = wait_events(&op, 28);
    assert_eq!(s["syn_dropped"], 1);
    assert_eq!(tick(&mut op, &mut ctx, 450 * MS).0, 0.0);

    // Garbage, then a press: only the press counts.
    let mut b = vec![0xFF; 13];
    b.extend(ev(EV_KEY, KEY_UP, 1));
    send(&mut w, &b);
    let s = wait_events(&op, 29);
    assert!(s["garbage_bytes"].as_u64() >= Some(13), "{s}");
    assert_eq!(tick(&mut op, &mut ctx, 500 * MS).0, 12.0);
}

#[test]
fn script_interpolates_in_graph_time_from_the_first_tick() {
    let p = TeleopParams {
        input: Input::Script,
        script: vec![[1.0, 0.0], [2.0, 10.0], [4.0, 5.0]],
        ..TeleopParams::default()
    };
    p.check().expect("valid params");
    let mut op = Teleop::new(&p).expect("teleop");
    let mut ctx = Context::new(KIND.outputs);
    let t0 = 7_000 * MS;
    for (t_ms, want) in [
        (0, 0.0),
        (500, 0.0),
        (1_000, 0.0),
        (1_500, 5.0),
        (2_000, 10.0),
        (3_000, 7.5),
        (4_000, 5.0),
        (4_050, 0.0),
        (9_000, 0.0),
    ] {
        let now = t0 + t_ms * MS;
        let (tilt, stamp) = tick(&mut op, &mut ctx, now);
        assert!((tilt - want).abs() < 1e-9, "at {t_ms} ms: {tilt} vs {want}");
        assert_eq!(stamp, now, "a script is always current");
    }
    assert_eq!(op.status()["connected"], true);
}

#[test]
fn script_tilt_edges() {
    assert_eq!(script_tilt(&[], 0.0), 0.0);
    assert_eq!(script_tilt(&[[1.0, 4.0]], 1.0), 4.0);
    assert_eq!(script_tilt(&[[1.0, 4.0]], 0.99), 0.0);
    assert_eq!(script_tilt(&[[1.0, 4.0]], 1.01), 0.0);
    assert_eq!(script_tilt(&[[0.0, 3.0], [1.0, 3.0]], 0.0), 3.0);
}

fn check(yaml: &str) -> Result<TeleopParams, (String, String)> {
    let v: serde_yaml::Value = serde_yaml::from_str(yaml).expect("yaml");
    operator::parse_params::<TeleopParams>(&v).map_err(|e| (e.path, e.message))
}

#[test]
fn params_are_checked_naming_the_param() {
    let p = check("input: script\nscript: [[0, 0], [1.5, 8]]").expect("valid");
    assert_eq!(p.script, vec![[0.0, 0.0], [1.5, 8.0]]);
    let p = check("device: /dev/input/js0").expect("valid");
    assert_eq!(
        (p.input, p.axis, p.deadman_button, p.rate_hz, p.max_forward),
        (Input::Joystick, 1, 4, 20.0, 10.0)
    );
    assert_eq!(p.forward_keys, vec![103, 17]);
    assert!(check("input: keyboard\ndevice: /dev/input/event3").is_ok());
    assert!(
        KIND.check_params(&serde_yaml::Value::Null).is_err(),
        "joystick needs a device"
    );

    for (yaml, param) in [
        ("input: joystick", "device"),
        ("input: keyboard", "device"),
        ("input: keyboard\ndevice: ''", "device"),
        ("input: script", "script"),
        ("input: script\nscript: [[0, 1], [0, 2]]", "script[1]"),
        ("input: script\nscript: [[1, 1], [0.5, 2]]", "script[1]"),
        ("input: script\nscript: [[.nan, 1]]", "script[0]"),
        ("input: script\nscript: [[.inf, 1]]", "script[0]"),
        ("input: script\nscript: [[-1, 1]]", "script[0]"),
        ("input: script\nscript: [[0, 101]]", "script[0]"),
        ("input: script\nscript: [[0, -1]]", "script[0]"),
        ("input: script\nscript: [[0, 1], [1, .nan]]", "script[1]"),
        ("device: /dev/input/js0\nmax_forward: 101", "max_forward"),
        ("device: /dev/input/js0\nmax_forward: -1", "max_forward"),
        ("device: /dev/input/js0\nrate_hz: 0", "rate_hz"),
        ("device: /dev/input/js0\nrate_hz: 5000", "rate_hz"),
        ("device: /dev/input/js0\ndead_zone: 1", "dead_zone"),
        ("device: /dev/input/js0\ndead_zone: -0.1", "dead_zone"),
        (
            "input: keyboard\ndevice: /dev/input/event3\nforward_keys: []",
            "forward_keys",
        ),
        (
            "input: keyboard\ndevice: /dev/input/event3\nforward_keys: [1000]",
            "forward_keys",
        ),
        ("device: /dev/input/js0\naxis: 256", "axis"),
        ("input: mouse", "input"),
        ("device: /dev/input/js0\nspeed: 3", "speed"),
    ] {
        match check(yaml) {
            Ok(p) => panic!("{yaml:?} accepted: {p:?}"),
            Err((path, message)) => {
                assert_eq!(path, param, "{yaml:?}: {message}");
                assert!(!message.is_empty());
            }
        }
    }
}

#[test]
fn a_missing_device_at_start_gives_tilt_zero_and_no_panic() {
    let p = TeleopParams {
        device: Some("/nonexistent/dressflow-teleop/js0".into()),
        ..TeleopParams::default()
    };
    let mut op = Teleop::new(&p).expect("constructs without the device");
    let mut ctx = Context::new(KIND.outputs);
    let s = wait_for(&op, "the failed open", Duration::from_secs(2), |s| {
        s["last_error"].is_string()
    });
    assert_eq!(s["connected"], false);
    assert_eq!(s["opens"], 0);
    // Never current: stamped 0, stale for the gate as well as zero.
    assert_eq!(tick(&mut op, &mut ctx, 100 * MS), (0.0, 0));
    assert_eq!(tick(&mut op, &mut ctx, 150 * MS), (0.0, 0));
    op.stop(&mut ctx);
    assert_eq!(ctx.take_emitted().len(), 1);
}

#[test]
fn a_device_input_without_a_device_is_an_error_not_a_panic() {
    let p = TeleopParams::default();
    assert!(matches!(
        Teleop::new(&p),
        Err(TeleopError::NoDevice("joystick"))
    ));
}
