//! `whill frame`, `whill-sim`: for people wiring a WHILL Model CK, and for tests.
use anyhow::Context as _;
use clap::{Args, Subcommand, ValueEnum};
use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tracing::{info, warn};
use whill::chair::{Motion, SimChair};
use whill::serial::Pty;
use whill::{hex, Command, Parsed, Parser};

#[derive(Subcommand)]
pub enum WhillCommand {
    /// Print the bytes of one frame in hex, as they go on the serial line.
    Frame {
        #[command(subcommand)]
        frame: FrameArgs,
    },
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
    let WhillCommand::Frame { frame } = command;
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

    let mut chair = SimChair::new(Motion::new(a.max_speed_mps, a.max_accel_mps2));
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
                    "{command}"
                );
            }
            Err(e) => warn!(frame = %bytes, "ignored: {e}"),
        },
        Parsed::Rejected { reason, .. } => warn!(bytes = %bytes, "rejected: {reason}"),
    }
}
