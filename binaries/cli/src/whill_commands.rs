//! `whill frame`, `whill calibrate`, `whill-sim`: for people wiring a WHILL Model CK, and for
//! tests.
use anyhow::Context as _;
use clap::{Args, Subcommand, ValueEnum};
use std::io::{BufRead, Write};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tracing::{info, warn};
use whill::calibration::{Calibration, Run, Stated};
use whill::chair::{Motion, SimChair};
use whill::serial::{LineSettings, Pty, SerialPort};
use whill::{hex, Command, Parsed, Parser};

#[derive(Subcommand)]
pub enum WhillCommand {
    /// Print the bytes of one frame in hex, as they go on the serial line.
    Frame {
        #[command(subcommand)]
        frame: FrameArgs,
    },
    /// Measure the chair's speed per tilt unit: drive it at a few tilts for a set time each
    /// (host control, an Enter to start each run, Ctrl-C stops it at once), ask for the
    /// distance measured after each, and write the calibration file the bridge's
    /// `calibration` param names.
    Calibrate(CalibrateArgs),
}

#[derive(Args)]
pub struct CalibrateArgs {
    /// Serial device of the USB-RS232 adapter, e.g. /dev/ttyUSB0.
    #[arg(long)]
    pub port: PathBuf,
    #[arg(long, default_value_t = 38400)]
    pub baud: u32,
    #[arg(long, default_value_t = 2)]
    pub stop_bits: u8,
    /// Forward tilts to run at, each once.
    #[arg(long, value_delimiter = ',', default_values_t = [5, 10, 15])]
    pub tilts: Vec<i8>,
    /// How long each tilt is held, s.
    #[arg(long, default_value_t = 4.0)]
    pub seconds: f64,
    /// The chair's smallest and largest acceleration and braking, m/s² (stated: runs cannot
    /// measure them).
    #[arg(long, default_value_t = Stated::DEFAULT.accel_min_mps2)]
    pub accel_min_mps2: f64,
    #[arg(long, default_value_t = Stated::DEFAULT.accel_max_mps2)]
    pub accel_max_mps2: f64,
    /// The chair's largest reaction delay to a frame, s (stated).
    #[arg(long, default_value_t = Stated::DEFAULT.delay_max_s)]
    pub delay_max_s: f64,
    /// The error of each distance you measure, m.
    #[arg(long, default_value_t = Stated::DEFAULT.measure_error_m)]
    pub measure_error_m: f64,
    /// The least error of the speed written, as a fraction: what a few runs do not see
    /// (floor, slope, battery charge, the occupant's weight).
    #[arg(long, default_value_t = Stated::DEFAULT.error_floor)]
    pub error_floor: f64,
    /// The calibration file to write.
    #[arg(short, long)]
    pub out: PathBuf,
}

#[derive(Subcommand)]
pub enum FrameArgs {
    /// SetJoystick: forward and sideways tilt, -100..100 each.
    #[command(allow_negative_numbers = true)]
    Joystick {
        forward: i8,
        sideways: i8,
        /// Hand the chair back to the user's joystick (`03 01 ..`) instead of taking control.
        #[arg(long)]
        user_control: bool,
    },
    /// SetPower.
    Power { state: PowerState },
}

#[derive(Clone, Copy, ValueEnum)]
pub enum PowerState {
    On,
    Off,
}

pub fn whill(command: WhillCommand) -> anyhow::Result<()> {
    let frame = match command {
        WhillCommand::Frame { frame } => frame,
        WhillCommand::Calibrate(a) => return calibrate(a),
    };
    let command = match frame {
        FrameArgs::Joystick {
            forward,
            sideways,
            user_control,
        } => Command::Joystick {
            host_control: !user_control,
            forward,
            sideways,
        },
        FrameArgs::Power { state } => Command::Power {
            on: matches!(state, PowerState::On),
        },
    };
    println!("{}", hex(&command.frame()?));
    Ok(())
}

#[derive(Args)]
pub struct SimArgs {
    /// Serve on a new pseudo-terminal (its path is printed on stdout).
    #[arg(long, required = true)]
    pub pty: bool,
    /// Simulated speed at full forward tilt (100), m/s.
    #[arg(long, default_value_t = 1.0)]
    pub max_speed_mps: f64,
    /// Simulated acceleration limit, m/s².
    #[arg(long, default_value_t = 0.5)]
    pub max_accel_mps2: f64,
    /// The chair's true speed relative to `--max-speed-mps` (0.1: 10 % faster), so that a
    /// bridge calibrated for the nominal chair meets a faster or slower one.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub speed_error: f64,
}

/// The line is idle (and a frame in progress cut short) after this long without a byte; a
/// byte takes 0.3 ms at 38400 baud.
const IDLE: Duration = Duration::from_millis(50);

/// A simulated chair on a pseudo-terminal, until SIGINT or SIGTERM.
pub fn sim(a: SimArgs) -> anyhow::Result<()> {
    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, stop.clone())?;
    }
    let pty = Pty::open()?;
    let mut stdout = std::io::stdout();
    writeln!(stdout, "{}", pty.path().display())?;
    stdout.flush()?;
    info!(path = %pty.path().display(), "simulated WHILL listening");

    anyhow::ensure!(
        a.speed_error.abs() < 1.0,
        "--speed-error must be a fraction within -1..1"
    );
    let true_speed = a.max_speed_mps * (1.0 + a.speed_error);
    let mut chair = SimChair::new(Motion::new(true_speed, a.max_accel_mps2));
    let mut parser = Parser::new();
    let mut buf = [0u8; 256];
    let mut last = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        let n = match pty.read_timeout(&mut buf, IDLE) {
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(e).context("reading the pseudo-terminal"),
        };
        chair.advance(last.elapsed().as_secs_f64());
        last = Instant::now();
        let items = if n == 0 {
            parser.flush()
        } else {
            parser.feed(&buf[..n])
        };
        for item in items {
            log_item(&mut chair, &item);
        }
    }
    info!("simulated WHILL stopped");
    Ok(())
}

fn log_item(chair: &mut SimChair, item: &Parsed) {
    let bytes = hex(item.bytes());
    match item {
        Parsed::Frame { .. } => match Command::decode(item.payload().unwrap_or_default()) {
            Ok(command) => {
                chair.apply(command);
                info!(
                    frame = %bytes,
                    powered = chair.powered,
                    host_control = chair.host_control,
                    speed_mps = chair.motion.speed_mps,
                    travelled_m = chair.motion.travelled_m,
                    "{command}"
                );
            }
            Err(e) => warn!(frame = %bytes, "ignored: {e}"),
        },
        Parsed::Rejected { reason, .. } => warn!(bytes = %bytes, "rejected: {reason}"),
    }
}

/// How often `calibrate` repeats the joystick frame during a run, and how long it keeps
/// sending (0, 0) after one before asking for the distance (the chair brakes meanwhile).
const CALIBRATE_RESEND: Duration = Duration::from_millis(100);
const CALIBRATE_SETTLE: Duration = Duration::from_secs(2);

/// The chair end of `calibrate`: frames paced as the bridge paces them, and a stop on Ctrl-C.
struct Chair {
    port: SerialPort,
    stop: Arc<AtomicBool>,
}

impl Chair {
    fn send(&mut self, command: Command) -> anyhow::Result<()> {
        self.port
            .send(&command.frame()?)
            .context("writing to the WHILL")?;
        std::thread::sleep(whill_bridge::serial::FRAME_GAP);
        Ok(())
    }

    /// Sends `command` every resend period for `how_long`; on Ctrl-C stops the chair and fails.
    fn hold(&mut self, command: Command, how_long: Duration) -> anyhow::Result<()> {
        let until = Instant::now() + how_long;
        while Instant::now() < until {
            if self.stop.load(Ordering::Relaxed) {
                self.send(Command::STOP)?;
                self.send(Command::RELEASE)?;
                anyhow::bail!("interrupted: the chair was stopped and handed back to its joystick; nothing written");
            }
            self.send(command)?;
            std::thread::sleep(
                CALIBRATE_RESEND.min(until.saturating_duration_since(Instant::now())),
            );
        }
        Ok(())
    }
}

fn calibrate(a: CalibrateArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        a.tilts.iter().all(|t| (1..=100).contains(t)),
        "--tilts must be forward tilts within 1..100"
    );
    anyhow::ensure!(a.seconds > 0.0, "--seconds must be > 0");
    let stated = Stated {
        accel_min_mps2: a.accel_min_mps2,
        accel_max_mps2: a.accel_max_mps2,
        delay_min_s: Stated::DEFAULT.delay_min_s,
        delay_max_s: a.delay_max_s,
        measure_error_m: a.measure_error_m,
        error_floor: a.error_floor,
    };
    let stop = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register(signal_hook::consts::SIGINT, stop.clone())?;
    let settings = LineSettings {
        baud: a.baud,
        stop_bits: a.stop_bits,
    };
    let port = SerialPort::open(&a.port, settings)
        .with_context(|| format!("opening the WHILL at {}", a.port.display()))?;
    let mut chair = Chair { port, stop };
    chair.send(Command::Power { on: true })?;
    std::thread::sleep(whill_bridge::serial::POWER_ON_REPEAT);
    chair.send(Command::Power { on: true })?;
    chair.send(Command::STOP)?;
    let mut stdout = std::io::stdout();
    let mut lines = std::io::stdin().lock().lines();
    let mut ask = |prompt: &str| -> anyhow::Result<String> {
        write!(stdout, "{prompt}")?;
        stdout.flush()?;
        lines
            .next()
            .context("standard input ended")?
            .context("reading standard input")
    };
    let held = Duration::from_secs_f64(a.seconds);
    let mut runs = Vec::new();
    for (i, &tilt) in a.tilts.iter().enumerate() {
        ask(&format!(
            "run {} of {}: forward {tilt} for {} s. Clear the way, mark the chair's position, press Enter to start (Ctrl-C stops the chair)\n",
            i + 1,
            a.tilts.len(),
            a.seconds
        ))?;
        let forward = Command::Joystick {
            host_control: true,
            forward: tilt,
            sideways: 0,
        };
        chair.hold(forward, held)?;
        chair.hold(Command::STOP, CALIBRATE_SETTLE)?;
        let distance_m = loop {
            let answer = ask("distance rolled (m)?\n")?;
            match answer.trim().parse::<f64>() {
                Ok(d) if d.is_finite() && d > 0.0 => break d,
                _ => writeln!(std::io::stdout(), "not a distance in m: {answer:?}")?,
            }
        };
        info!(tilt, seconds = a.seconds, distance_m, "run measured");
        runs.push(Run {
            tilt,
            seconds: a.seconds,
            distance_m,
        });
    }
    chair.send(Command::RELEASE)?;
    let c = Calibration::fit(runs, stated)?;
    c.save(&a.out)?;
    println!(
        "speed per tilt unit {:.5} m/s ± {:.0} %; written to {}: name it in the WHILL bridge's `calibration` param",
        c.model.mps_per_unit,
        c.model.speed_error * 100.0,
        a.out.display()
    );
    Ok(())
}
