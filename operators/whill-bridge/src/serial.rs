//! Backend `serial`: a WHILL Model CK on a serial line (USB-RS232 adapter), spoken to as
//! ShibataLab/whillpy and the official WHILL drivers do.
//!
//! Commands arrive in a zenoh callback, so they never touch the port there: they go through a
//! queue to one writer thread that owns the port and enforces the line's timing rules.
//!
//! * At least [`FRAME_GAP`] between any two frames (WHILL/ros_whill#19). Joystick commands
//!   that queue up meanwhile are coalesced: only the newest is sent, a stale tilt never is.
//! * Power: at start the chair is switched on twice, [`POWER_ON_REPEAT`] apart, as pywhill
//!   does, because newer firmware ignores the first (ros_whill#19). whillpy's rule "never two
//!   power commands within 5 s" exists to stop the chair being toggled; the repeated power-on
//!   toggles nothing, so the pair counts as one power operation: the repeat is the retry the
//!   rule permits, and any other power operation (power-on after a reconnect, power-off at
//!   shutdown) waits until [`POWER_GAP`] after the last power frame.
//! * Joystick (0, 0) when no command came for [`COMMAND_WATCHDOG_NS`] (a tick checks), when
//!   the line is lost, and at shutdown; then control goes back to the user's joystick.
//!
//! The link is write-only, as whillpy's: the published state is dead-reckoned from the frames
//! sent, when they left, with the chair's calibration (`calibration`) from the measured start
//! distance (`start_distance_m`): the largest speed the chair can have and the smallest
//! distance to the robot it can be at ([`crate::estimate`]). Without either the distance is
//! unknown, and the bridge holds the chair whatever the gate commands, and says why.
use crate::estimate::{Estimate, RangeCounts};
use crate::COMMAND_WATCHDOG_NS;
use crate::{WhillBridgeParams, STATE};
use msg::{Body, WheelchairCommand, WheelchairState};
use operator::{lock, Context, Event, Operator, StepError};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender, SyncSender};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tracing::{debug, error, info, warn};
use whill::calibration::Calibration;
use whill::chair::{Motion, SimChair};
use whill::serial::{LineSettings, SerialPort};
use whill::{Command, JOYSTICK_RANGE};

/// Least pause between two frames on the wire.
pub const FRAME_GAP: Duration = Duration::from_millis(5);
/// Least time between two power operations.
pub const POWER_GAP: Duration = Duration::from_secs(5);
/// Pause between the two power-on frames of the start sequence.
pub const POWER_ON_REPEAT: Duration = Duration::from_millis(200);
/// First and longest wait before reopening a port that failed.
const BACKOFF_FIRST: Duration = Duration::from_millis(250);
const BACKOFF_MAX: Duration = Duration::from_secs(5);
/// How often an idle port is checked for having vanished.
const CHECK_EVERY: Duration = Duration::from_secs(1);
/// How long `stop` waits for the shutdown sequence (the launcher kills after 5 s).
const SHUTDOWN_WAIT: Duration = Duration::from_secs(4);
/// At shutdown, the longest wait for the power rule before giving up on powering off.
const POWER_OFF_WAIT: Duration = Duration::from_secs(2);

const NO_CALIBRATION: &str = "no calibration: the distance to the robot cannot be estimated; run `dressflow whill calibrate --port … -o whill-calibration.json` and name the file in the bridge's `calibration` param";
const NO_DISTANCE: &str = "no distance to the robot yet: measure it from the chair's front to the robot base and set the bridge's `start_distance_m` param, or wire a range sensor to its `range` input";

/// What the writer thread knows, shared with the operator.
struct Link {
    connected: bool,
    /// The chair as the frames sent so far have set it (powered off when not connected).
    chair: SimChair,
    frames_sent: u64,
    connects: u64,
    last_error: Option<String>,
    /// The dead reckoning of the frames sent, on the clock of `origin` (`None`: the chair's
    /// distance cannot be known and it is held).
    estimate: Option<Estimate>,
    origin: Instant,
}

impl Link {
    /// Seconds on the estimate's clock.
    fn now_s(&self) -> f64 {
        self.origin.elapsed().as_secs_f64()
    }
}

enum Request {
    Joystick(WheelchairCommand),
    Shutdown(Shutdown),
}

struct Shutdown {
    power_off: bool,
    /// Told when the sequence is done; `None` when the operator went away without `stop`.
    done: Option<SyncSender<()>>,
}

/// The WHILL bridge on a serial port.
pub struct SerialWhill {
    gate: String,
    port: String,
    period_ns: u64,
    power_off_at_shutdown: bool,
    /// Gate commands replaced by (0, 0) because of `holding`.
    held_commands: u64,
    range_stale_ms: u64,
    ranges: RangeCounts,
    requests: Sender<Request>,
    link: Arc<Mutex<Link>>,
    last_command_ns: Option<u64>,
    /// The watchdog has stopped the chair since the last command.
    watchdog_fired: bool,
    watchdog_stops: u64,
    last_tick_ns: Option<u64>,
    /// Commands dropped because they came from another node than the gate, per node.
    foreign: BTreeMap<String, u64>,
    out_of_range: u64,
}

impl SerialWhill {
    /// Starts the writer thread; a missing port is retried there, never an error here.
    pub fn new(
        p: &WhillBridgeParams,
        calibration: Option<Calibration>,
    ) -> Result<SerialWhill, StepError> {
        let port = p
            .port
            .clone()
            .ok_or("backend serial needs `port`, e.g. `port: /dev/ttyUSB0`")?;
        if calibration.is_none() {
            error!(%port, "holding the chair: {NO_CALIBRATION}");
        } else if p.start_distance_m.is_none() {
            warn!(%port, "holding the chair until a range reading comes: {NO_DISTANCE}");
        }
        let link = Arc::new(Mutex::new(Link {
            connected: false,
            chair: SimChair::new(Motion::new(p.max_speed_mps, p.max_accel_mps2)),
            frames_sent: 0,
            connects: 0,
            last_error: None,
            estimate: calibration.map(|c| Estimate::new(&c, p.start_distance_m)),
            origin: Instant::now(),
        }));
        let (requests, rx) = mpsc::channel();
        let writer = Writer {
            path: PathBuf::from(&port),
            settings: LineSettings {
                baud: p.baud,
                stop_bits: p.stop_bits,
            },
            rx,
            link: link.clone(),
            last_frame: None,
            last_power: None,
        };
        std::thread::Builder::new()
            .name("whill-serial".into())
            .spawn(move || writer.run())?;
        Ok(SerialWhill {
            gate: p.gate.clone(),
            port,
            period_ns: (1e9 / p.rate_hz) as u64,
            power_off_at_shutdown: p.power_off_at_shutdown,
            held_commands: 0,
            range_stale_ms: p.range_stale_ms,
            ranges: RangeCounts::default(),
            requests,
            link,
            last_command_ns: None,
            watchdog_fired: false,
            watchdog_stops: 0,
            last_tick_ns: None,
            foreign: BTreeMap::new(),
            out_of_range: 0,
        })
    }

    fn request(&self, r: Request) {
        // The writer only ends after a shutdown request; nothing is lost before that.
        let _ = self.requests.send(r);
    }

    /// Queues a command if it is the gate's and in range; drops and counts it otherwise.
    fn command(&mut self, now: u64, source: &str, c: &WheelchairCommand) {
        if source != self.gate {
            let n = self.foreign.entry(source.to_string()).or_default();
            *n += 1;
            if *n == 1 {
                warn!(%source, gate = %self.gate, "ignoring wheelchair commands from a node other than the gate");
            }
            return;
        }
        if !(JOYSTICK_RANGE.contains(&c.forward) && JOYSTICK_RANGE.contains(&c.sideways)) {
            self.out_of_range += 1;
            if self.out_of_range == 1 {
                warn!(
                    forward = c.forward,
                    sideways = c.sideways,
                    "ignoring a wheelchair command outside -100..100"
                );
            }
            return;
        }
        self.last_command_ns = Some(now);
        self.watchdog_fired = false;
        let c = if self.holding_now().is_some() {
            if *c != WheelchairCommand::default() {
                self.held_commands += 1;
            }
            WheelchairCommand::default()
        } else {
            *c
        };
        self.request(Request::Joystick(c));
    }

    /// Why the chair must be held now, whatever the gate says.
    fn holding_now(&self) -> Option<&'static str> {
        let mut link = lock(&self.link);
        let now_s = link.now_s();
        match link.estimate.as_mut().map(|e| e.at(now_s).1) {
            None => Some(NO_CALIBRATION),
            Some(None) => Some(NO_DISTANCE),
            Some(Some(_)) => None,
        }
    }

    fn watchdog(&mut self, now: u64) {
        let expired = self
            .last_command_ns
            .is_some_and(|t| now.saturating_sub(t) > COMMAND_WATCHDOG_NS);
        if expired && !self.watchdog_fired {
            self.watchdog_fired = true;
            self.watchdog_stops += 1;
            warn!(gate = %self.gate, "no wheelchair command for 300 ms: joystick (0, 0)");
            self.request(Request::Joystick(WheelchairCommand::default()));
        }
    }

    fn state(&self) -> WheelchairState {
        let mut link = lock(&self.link);
        let j = link.chair.effective();
        let applied = WheelchairCommand {
            forward: j.forward,
            sideways: j.sideways,
        };
        let online = link.connected;
        let (powered, host_control) = (
            online && link.chair.powered,
            online && link.chair.host_control,
        );
        let now_s = link.now_s();
        match &mut link.estimate {
            Some(e) => {
                let (b, d) = e.interval(now_s);
                WheelchairState {
                    powered,
                    host_control,
                    ..Estimate::state(&b, d, applied)
                }
            }
            None => WheelchairState {
                speed_mps: link.chair.motion.speed_mps,
                travelled_m: link.chair.motion.travelled_m,
                distance_to_robot_m: None,
                distance_uncertainty_m: None,
                applied,
                powered,
                host_control,
            },
        }
    }

    fn advance(&mut self, now: u64) {
        let dt = crate::seconds_since(&mut self.last_tick_ns, now);
        lock(&self.link).chair.advance(dt);
    }
}

impl Operator for SerialWhill {
    fn tick_period_ns(&self) -> Option<u64> {
        Some(self.period_ns)
    }

    fn step(&mut self, ctx: &mut Context, event: Event<'_>) -> Result<(), StepError> {
        match event {
            Event::Input { sample, .. } => match &sample.body {
                Body::WheelchairCommand(c) => {
                    self.command(ctx.now_ns(), &sample.header.source, c);
                }
                Body::Range(r) => {
                    let age = ctx.now_ns().saturating_sub(sample.header.stamp_ns);
                    let mut link = lock(&self.link);
                    let now_s = link.now_s();
                    let stale = self.range_stale_ms;
                    self.ranges
                        .take(link.estimate.as_mut(), r, age, stale, now_s);
                }
                _ => {}
            },
            Event::Tick => {
                self.watchdog(ctx.now_ns());
                self.advance(ctx.now_ns());
                ctx.emit(STATE, Body::WheelchairState(self.state()))?;
            }
            _ => {}
        }
        Ok(())
    }

    fn stop(&mut self, ctx: &mut Context) {
        let (done, finished) = mpsc::sync_channel(1);
        self.request(Request::Shutdown(Shutdown {
            power_off: self.power_off_at_shutdown,
            done: Some(done),
        }));
        if finished.recv_timeout(SHUTDOWN_WAIT).is_err() {
            error!(port = %self.port, "the WHILL shutdown sequence did not finish within {SHUTDOWN_WAIT:?}");
        }
        let _ = ctx.emit(STATE, Body::WheelchairState(self.state()));
    }

    fn status(&self) -> serde_json::Value {
        let holding = self.holding_now();
        let mut link = lock(&self.link);
        let now_s = link.now_s();
        let estimate = link.estimate.as_mut().map(|e| {
            let (b, d) = e.interval(now_s);
            Estimate::status(&b, d)
        });
        serde_json::json!({
            "holding": holding,
            "held_commands": self.held_commands,
            "range_readings": self.ranges,
            "estimate": estimate,
            "port": self.port,
            "connected": link.connected,
            "connects": link.connects,
            "frames_sent": link.frames_sent,
            "last_error": link.last_error,
            "watchdog_stops": self.watchdog_stops,
            "dropped_foreign_source": self.foreign,
            "dropped_out_of_range": self.out_of_range,
        })
    }
}

/// Requests that arrived while the writer was busy, folded: the newest joystick wins.
#[derive(Default)]
struct Pending {
    joystick: Option<WheelchairCommand>,
    shutdown: Option<Shutdown>,
}

impl Pending {
    fn fold(&mut self, r: Request) {
        match r {
            Request::Joystick(c) => self.joystick = Some(c),
            Request::Shutdown(s) => self.shutdown = Some(s),
        }
    }
}

/// How a connected session ended.
enum Ended {
    Shutdown,
    Lost,
}

/// The thread that owns the port.
struct Writer {
    path: PathBuf,
    settings: LineSettings,
    rx: Receiver<Request>,
    link: Arc<Mutex<Link>>,
    /// When the last frame left (after it was drained onto the wire).
    last_frame: Option<Instant>,
    /// When the last power frame left (kept across reconnects: the chair remembers).
    last_power: Option<Instant>,
}

impl Writer {
    fn run(mut self) {
        let port_name = self.path.display().to_string();
        let mut backoff = BACKOFF_FIRST;
        let mut failures = 0u32;
        loop {
            let mut pending = Pending::default();
            match SerialPort::open(&self.path, self.settings) {
                Ok(port) => {
                    info!(port = %port_name, baud = self.settings.baud, stop_bits = self.settings.stop_bits, "WHILL serial port open");
                    backoff = BACKOFF_FIRST;
                    failures = 0;
                    {
                        let mut link = lock(&self.link);
                        link.connected = true;
                        link.connects += 1;
                        link.last_error = None;
                    }
                    if let Ended::Shutdown = self.session(port, &mut pending) {
                        return;
                    }
                }
                Err(e) => {
                    failures += 1;
                    if failures == 1 {
                        error!(port = %port_name, "{e}; retrying with backoff up to {BACKOFF_MAX:?}");
                    } else {
                        warn!(port = %port_name, attempt = failures, "still cannot open the WHILL port: {e}");
                    }
                    lock(&self.link).last_error = Some(e.to_string());
                }
            }
            // Disconnected: wait out the backoff; joystick commands have nowhere to go.
            self.pause(Instant::now() + backoff, &mut pending);
            if let Some(s) = pending.shutdown {
                warn!(port = %port_name, "shutting down with the WHILL not connected: nothing sent");
                acknowledge(s);
                return;
            }
            backoff = (backoff * 2).min(BACKOFF_MAX);
        }
    }

    /// Serves requests until `deadline` (or a shutdown request), folding them into `pending`.
    fn pause(&mut self, deadline: Instant, pending: &mut Pending) {
        while pending.shutdown.is_none() {
            let now = Instant::now();
            if now >= deadline {
                return;
            }
            match self.rx.recv_timeout(deadline - now) {
                Ok(r) => pending.fold(r),
                Err(RecvTimeoutError::Timeout) => return,
                Err(RecvTimeoutError::Disconnected) => pending.fold(orphan_shutdown()),
            }
        }
    }

    /// Everything already queued, without waiting.
    fn drain(&mut self, pending: &mut Pending) {
        while let Ok(r) = self.rx.try_recv() {
            pending.fold(r);
        }
    }

    /// One connected session: start sequence, commands, and shutdown or loss of the line.
    fn session(&mut self, mut port: SerialPort, pending: &mut Pending) -> Ended {
        match self.serve(&mut port, pending) {
            Ok(()) => {
                if let Some(s) = pending.shutdown.take() {
                    if let Err(e) = self.shut_down(&mut port, s.power_off) {
                        error!(port = %self.path.display(), "shutdown sequence failed: {e}");
                    }
                    acknowledge(s);
                }
                Ended::Shutdown
            }
            Err(e) => {
                error!(port = %self.path.display(), "WHILL serial line lost: {e}; stopping the chair and reconnecting");
                // Most likely fails too, but costs nothing to try.
                if let Ok(stop) = Command::STOP.frame() {
                    let _ = port.send(&stop);
                }
                let mut link = lock(&self.link);
                link.connected = false;
                link.chair.apply(Command::Power { on: false });
                link.last_error = Some(format!("line lost: {e}"));
                drop(link);
                match pending.shutdown.take() {
                    Some(s) => {
                        acknowledge(s);
                        Ended::Shutdown
                    }
                    None => Ended::Lost,
                }
            }
        }
    }

    /// Start sequence, then commands until a shutdown is pending.
    fn serve(&mut self, port: &mut SerialPort, pending: &mut Pending) -> std::io::Result<()> {
        let power_at = self.power_allowed_at();
        self.pause(power_at, pending);
        if pending.shutdown.is_some() {
            return Ok(());
        }
        self.send(port, Command::Power { on: true })?;
        self.pause(Instant::now() + POWER_ON_REPEAT, pending);
        self.send(port, Command::Power { on: true })?;
        self.send(port, Command::STOP)?;
        loop {
            if pending.shutdown.is_some() {
                return Ok(());
            }
            if pending.joystick.is_some() {
                // Whatever comes in during the gap supersedes what is pending.
                self.wait_gap();
                self.drain(pending);
                if pending.shutdown.is_some() {
                    return Ok(());
                }
                if let Some(c) = pending.joystick.take() {
                    self.send(port, joystick(c))?;
                }
                continue;
            }
            match self.rx.recv_timeout(CHECK_EVERY) {
                Ok(r) => pending.fold(r),
                Err(RecvTimeoutError::Timeout) => port.check()?,
                Err(RecvTimeoutError::Disconnected) => pending.fold(orphan_shutdown()),
            }
        }
    }

    /// Joystick (0, 0), control back to the user's joystick, and power off if asked to and
    /// the power rule allows it soon enough.
    fn shut_down(&mut self, port: &mut SerialPort, power_off: bool) -> std::io::Result<()> {
        self.send(port, Command::STOP)?;
        self.send(port, Command::RELEASE)?;
        if power_off {
            let at = self.power_allowed_at();
            if at.saturating_duration_since(Instant::now()) > POWER_OFF_WAIT {
                warn!(port = %self.path.display(), "not switching the WHILL off: it was switched on less than {POWER_GAP:?} ago; switch it off by hand");
            } else {
                std::thread::sleep(at.saturating_duration_since(Instant::now()));
                self.send(port, Command::Power { on: false })?;
            }
        }
        info!(port = %self.path.display(), "WHILL stopped and handed back to its joystick");
        Ok(())
    }

    fn power_allowed_at(&self) -> Instant {
        self.last_power.map_or_else(Instant::now, |t| t + POWER_GAP)
    }

    fn wait_gap(&self) {
        if let Some(t) = self.last_frame {
            std::thread::sleep((t + FRAME_GAP).saturating_duration_since(Instant::now()));
        }
    }

    /// Sends one frame, no sooner than the gap after the last.
    fn send(&mut self, port: &mut SerialPort, command: Command) -> std::io::Result<()> {
        let bytes = match command.frame() {
            Ok(bytes) => bytes,
            // Joystick values are range-checked before they are queued; never on the line.
            Err(e) => {
                error!("not sent: {e}");
                return Ok(());
            }
        };
        self.wait_gap();
        port.send(&bytes)?;
        let now = Instant::now();
        self.last_frame = Some(now);
        if let Command::Power { .. } = command {
            self.last_power = Some(now);
        }
        debug!(%command, "sent");
        let mut link = lock(&self.link);
        link.frames_sent += 1;
        link.chair.apply(command);
        // What the chair now follows, from when the frame left. A lost line sends nothing
        // more: the last tilt sent stays in force for the estimate, as it may for the chair.
        let forward = link.chair.effective().forward;
        let t = now.duration_since(link.origin).as_secs_f64();
        if let Some(e) = &mut link.estimate {
            e.sent(t, forward);
        }
        Ok(())
    }
}

fn joystick(c: WheelchairCommand) -> Command {
    Command::Joystick {
        host_control: true,
        forward: c.forward,
        sideways: c.sideways,
    }
}

/// The operator went away without `stop`: shut down all the same.
fn orphan_shutdown() -> Request {
    Request::Shutdown(Shutdown {
        power_off: false,
        done: None,
    })
}

fn acknowledge(s: Shutdown) {
    if let Some(done) = s.done {
        let _ = done.try_send(());
    }
}
