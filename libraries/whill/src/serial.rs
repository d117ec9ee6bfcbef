//! The serial line to the chair (termios through libc, no udev) and pseudo-terminals that
//! stand in for it in simulation and tests.
use std::fs::{File, OpenOptions};
use std::io::{self, Write};
use std::os::fd::{AsRawFd, FromRawFd, RawFd};
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};

/// Baud rates the line can be set to (the WHILL speaks 38400).
pub const SUPPORTED_BAUDS: [u32; 5] = [9600, 19200, 38400, 57600, 115200];

/// The line settings: raw 8 data bits, no parity, `stop_bits` stop bits, no flow control.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LineSettings {
    pub baud: u32,
    /// 1 or 2 (whillpy and the WHILL manual: 2).
    pub stop_bits: u8,
}

impl Default for LineSettings {
    fn default() -> Self {
        LineSettings {
            baud: 38400,
            stop_bits: 2,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum SerialError {
    #[error("cannot open serial port {}: {source}{}", .path.display(), open_hint(.source))]
    Open { path: PathBuf, source: io::Error },
    #[error("cannot configure serial port {} ({what}): {source}", .path.display())]
    Configure {
        path: PathBuf,
        what: &'static str,
        source: io::Error,
    },
    #[error("{} is not a serial port: {what} read back as {got} after setting it", .path.display())]
    ReadBack {
        path: PathBuf,
        what: &'static str,
        got: String,
    },
    #[error("baud {0} is not supported; use one of {SUPPORTED_BAUDS:?}")]
    Baud(u32),
    #[error("{0} stop bits are not supported; use 1 or 2")]
    StopBits(u8),
    #[error("cannot create a pseudo-terminal ({what}): {source}")]
    Pty {
        what: &'static str,
        source: io::Error,
    },
}

/// What to do about the usual reasons a port does not open.
fn open_hint(e: &io::Error) -> &'static str {
    match e.kind() {
        io::ErrorKind::NotFound => {
            "; plug in the USB-RS232 adapter, or point `port` at it (ls /dev/ttyUSB* /dev/serial/by-id)"
        }
        io::ErrorKind::PermissionDenied => {
            "; add the user to the `dialout` group (sudo usermod -aG dialout $USER) and log in again"
        }
        _ => "",
    }
}

fn speed_constant(baud: u32) -> Result<libc::speed_t, SerialError> {
    Ok(match baud {
        9600 => libc::B9600,
        19200 => libc::B19200,
        38400 => libc::B38400,
        57600 => libc::B57600,
        115200 => libc::B115200,
        other => return Err(SerialError::Baud(other)),
    })
}

fn cvt(r: libc::c_int) -> io::Result<libc::c_int> {
    if r < 0 {
        Err(io::Error::last_os_error())
    } else {
        Ok(r)
    }
}

fn get_termios(fd: RawFd) -> io::Result<libc::termios> {
    // SAFETY: termios is plain data; tcgetattr fills it or fails.
    let mut t: libc::termios = unsafe { std::mem::zeroed() };
    cvt(unsafe { libc::tcgetattr(fd, &mut t) })?;
    Ok(t)
}

/// An open, configured serial line (write-only use: the bridge never reads, as whillpy).
pub struct SerialPort {
    file: File,
    path: PathBuf,
}

impl SerialPort {
    /// Opens `path` and sets it raw at `settings`, then checks the settings read back.
    pub fn open(path: &Path, settings: LineSettings) -> Result<SerialPort, SerialError> {
        let speed = speed_constant(settings.baud)?;
        if !(1..=2).contains(&settings.stop_bits) {
            return Err(SerialError::StopBits(settings.stop_bits));
        }
        // Non-blocking open: a port without carrier detect would otherwise block here.
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .custom_flags(libc::O_NOCTTY | libc::O_NONBLOCK)
            .open(path)
            .map_err(|source| SerialError::Open {
                path: path.into(),
                source,
            })?;
        let port = SerialPort {
            file,
            path: path.into(),
        };
        port.configure(speed, settings)?;
        Ok(port)
    }

    fn configure(&self, speed: libc::speed_t, settings: LineSettings) -> Result<(), SerialError> {
        let fd = self.file.as_raw_fd();
        let err = |what| {
            let path = self.path.clone();
            move |source| SerialError::Configure { path, what, source }
        };
        // SAFETY: fcntl on our own open descriptor.
        let flags = cvt(unsafe { libc::fcntl(fd, libc::F_GETFL) }).map_err(err("F_GETFL"))?;
        cvt(unsafe { libc::fcntl(fd, libc::F_SETFL, flags & !libc::O_NONBLOCK) })
            .map_err(err("blocking mode"))?;
        let mut t = get_termios(fd).map_err(err("tcgetattr; is it a terminal?"))?;
        // SAFETY: cfmakeraw/cfset*speed only write the struct we own.
        unsafe {
            libc::cfmakeraw(&mut t);
        }
        t.c_cflag &= !(libc::CSIZE | libc::PARENB | libc::CSTOPB | libc::CRTSCTS);
        t.c_cflag |= libc::CS8 | libc::CLOCAL | libc::CREAD;
        if settings.stop_bits == 2 {
            t.c_cflag |= libc::CSTOPB;
        }
        cvt(unsafe { libc::cfsetispeed(&mut t, speed) }).map_err(err("input speed"))?;
        cvt(unsafe { libc::cfsetospeed(&mut t, speed) }).map_err(err("output speed"))?;
        // SAFETY: tcsetattr reads the struct we own.
        cvt(unsafe { libc::tcsetattr(fd, libc::TCSANOW, &t) }).map_err(err("tcsetattr"))?;

        // tcsetattr succeeds if any one setting took: check each.
        let back = get_termios(fd).map_err(err("tcgetattr"))?;
        let read_back = |what, got: String| SerialError::ReadBack {
            path: self.path.clone(),
            what,
            got,
        };
        // SAFETY: cfgetospeed reads the struct we own.
        let got_speed = unsafe { libc::cfgetospeed(&back) };
        if got_speed != speed {
            return Err(read_back("speed", format!("{got_speed:#o}")));
        }
        if back.c_cflag & libc::CSIZE != libc::CS8 || back.c_cflag & libc::PARENB != 0 {
            return Err(read_back("8N", format!("c_cflag {:#o}", back.c_cflag)));
        }
        if (back.c_cflag & libc::CSTOPB != 0) != (settings.stop_bits == 2) {
            return Err(read_back(
                "stop bits",
                format!("c_cflag {:#o}", back.c_cflag),
            ));
        }
        if back.c_oflag & libc::OPOST != 0 {
            return Err(read_back(
                "raw output",
                format!("c_oflag {:#o}", back.c_oflag),
            ));
        }
        Ok(())
    }

    /// The settings the line has now, as the driver reports them.
    pub fn settings(&self) -> io::Result<LineSettings> {
        let t = get_termios(self.file.as_raw_fd())?;
        // SAFETY: cfgetospeed reads the struct we own.
        let speed = unsafe { libc::cfgetospeed(&t) };
        let baud = SUPPORTED_BAUDS
            .into_iter()
            .find(|&b| speed_constant(b).ok() == Some(speed))
            .unwrap_or(0);
        Ok(LineSettings {
            baud,
            stop_bits: if t.c_cflag & libc::CSTOPB != 0 { 2 } else { 1 },
        })
    }

    /// Writes a whole frame and waits until the driver has sent it, so that pauses between
    /// frames are pauses on the wire.
    pub fn send(&mut self, frame: &[u8]) -> io::Result<()> {
        self.file.write_all(frame)?;
        // SAFETY: tcdrain on our own descriptor.
        cvt(unsafe { libc::tcdrain(self.file.as_raw_fd()) })?;
        Ok(())
    }

    /// Fails once the port is gone (a USB adapter unplugged), without sending anything.
    pub fn check(&self) -> io::Result<()> {
        get_termios(self.file.as_raw_fd()).map(|_| ())
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// A pseudo-terminal: the bridge opens [`Pty::path`] as its serial port; whoever holds the
/// `Pty` reads what it sends from [`Pty::master`].
pub struct Pty {
    master: File,
    /// Held open so that the master never sees a hang-up while the bridge reconnects.
    _slave: File,
    path: PathBuf,
}

impl Pty {
    pub fn open() -> Result<Pty, SerialError> {
        let err = |what| move |source| SerialError::Pty { what, source };
        // SAFETY: posix_openpt returns a new descriptor we own, or -1.
        let fd = cvt(unsafe { libc::posix_openpt(libc::O_RDWR | libc::O_NOCTTY) })
            .map_err(err("posix_openpt"))?;
        // SAFETY: fd is a fresh descriptor owned by nothing else.
        let master = unsafe { File::from_raw_fd(fd) };
        cvt(unsafe { libc::grantpt(fd) }).map_err(err("grantpt"))?;
        cvt(unsafe { libc::unlockpt(fd) }).map_err(err("unlockpt"))?;
        let mut name = [0 as libc::c_char; 128];
        // SAFETY: ptsname_r writes at most name.len() bytes, NUL-terminated.
        let r = unsafe { libc::ptsname_r(fd, name.as_mut_ptr(), name.len()) };
        if r != 0 {
            return Err(SerialError::Pty {
                what: "ptsname_r",
                source: io::Error::from_raw_os_error(r),
            });
        }
        // SAFETY: ptsname_r succeeded, so name holds a NUL-terminated string.
        let path = PathBuf::from(
            unsafe { std::ffi::CStr::from_ptr(name.as_ptr()) }
                .to_string_lossy()
                .into_owned(),
        );
        let slave = OpenOptions::new()
            .read(true)
            .write(true)
            .custom_flags(libc::O_NOCTTY)
            .open(&path)
            .map_err(err("opening the slave"))?;
        Ok(Pty {
            master,
            _slave: slave,
            path,
        })
    }

    /// The device path to give the bridge as its `port`.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The chair's end: read what the bridge wrote.
    pub fn master(&self) -> &File {
        &self.master
    }

    /// Waits up to `timeout` for bytes from the bridge; `Ok(0)` when none came.
    pub fn read_timeout(&self, buf: &mut [u8], timeout: std::time::Duration) -> io::Result<usize> {
        let mut pfd = libc::pollfd {
            fd: self.master.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        };
        let ms = timeout.as_millis().min(i32::MAX as u128) as libc::c_int;
        // SAFETY: poll on one pollfd we own.
        let ready = cvt(unsafe { libc::poll(&mut pfd, 1, ms) })?;
        if ready == 0 {
            return Ok(0);
        }
        io::Read::read(&mut &self.master, buf)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn a_pty_takes_the_whill_line_settings_and_passes_bytes_unchanged() {
        let pty = Pty::open().unwrap();
        for settings in [
            LineSettings::default(),
            LineSettings {
                baud: 115200,
                stop_bits: 1,
            },
        ] {
            let port = SerialPort::open(pty.path(), settings).unwrap();
            assert_eq!(port.settings().unwrap(), settings);
        }
        let mut port = SerialPort::open(pty.path(), LineSettings::default()).unwrap();
        // 0x0A would become 0D 0A and 0x11/0x13 would be eaten if the line were not raw.
        let frame = super::super::Command::Joystick {
            host_control: true,
            forward: 10,
            sideways: 0x11,
        }
        .frame()
        .unwrap();
        port.send(&frame).unwrap();
        let mut buf = [0u8; 64];
        let n = pty.read_timeout(&mut buf, Duration::from_secs(5)).unwrap();
        assert_eq!(&buf[..n], &frame[..]);
    }

    #[test]
    fn opening_a_missing_port_says_what_to_do() {
        let e = SerialPort::open(Path::new("/dev/ttyNOPE9"), LineSettings::default())
            .err()
            .unwrap();
        let msg = e.to_string();
        assert!(msg.contains("/dev/ttyNOPE9"), "{msg}");
        assert!(msg.contains("plug in the USB-RS232 adapter"), "{msg}");
    }

    #[test]
    fn a_file_that_is_not_a_terminal_is_refused() {
        let path = std::env::temp_dir().join(format!("dressflow-not-a-tty-{}", std::process::id()));
        std::fs::write(&path, b"").unwrap();
        let e = SerialPort::open(&path, LineSettings::default())
            .err()
            .unwrap();
        std::fs::remove_file(&path).unwrap();
        assert!(e.to_string().contains("is it a terminal?"), "{e}");
    }

    #[test]
    fn unsupported_settings_are_refused_before_opening() {
        assert!(matches!(
            SerialPort::open(
                Path::new("/dev/null"),
                LineSettings {
                    baud: 1234,
                    stop_bits: 2
                }
            ),
            Err(SerialError::Baud(1234))
        ));
        assert!(matches!(
            SerialPort::open(
                Path::new("/dev/null"),
                LineSettings {
                    baud: 38400,
                    stop_bits: 3
                }
            ),
            Err(SerialError::StopBits(3))
        ));
    }
}
