//! The real chair can move (issue #20): the WHILL bridge's `serial` backend dead-reckons the
//! distance to the robot from the frames it sent and a calibration, against
//! `dressflow whill-sim --pty`, whose log shows every frame and the distance its chair truly
//! rolled. And `dressflow whill calibrate` recovers the simulator's speed.
mod common;

use common::*;
use serde_json::Value;
use std::io::{BufRead, BufReader, Write};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use whill::calibration::Calibration;

/// The default graph's clearance.
const CLEARANCE_M: f64 = 0.35;
/// Close enough that the chair reaches the clearance within the session: the gate must stop
/// it there on the estimate alone.
const START_M: f64 = 0.6;

/// `whill-sim --pty` with its chair `speed_error` off its nominal speed.
struct Chair(WhillSim);

impl Chair {
    fn start(speed_error: f64) -> Chair {
        let mut sim = Command::new(dressflow());
        sim.args([
            "whill-sim",
            "--pty",
            "--speed-error",
            &speed_error.to_string(),
        ]);
        Chair(start_whill_sim(sim))
    }

    /// The distance the simulated chair has truly rolled, as of its last logged frame.
    fn travelled_m(&self) -> f64 {
        self.0
            .log
            .lock()
            .unwrap()
            .iter()
            .rev()
            .find_map(|(_, l)| {
                l.split_once("travelled_m=")?
                    .1
                    .split_whitespace()
                    .next()?
                    .parse()
                    .ok()
            })
            .unwrap_or(0.0)
    }

    /// The largest forward tilt the chair was sent.
    fn max_forward(&self) -> i8 {
        self.0
            .log
            .lock()
            .unwrap()
            .iter()
            .filter_map(|(_, l)| {
                l.split_once("SetJoystick forward ")?
                    .1
                    .split_whitespace()
                    .next()?
                    .parse()
                    .ok()
            })
            .max()
            .unwrap_or(0)
    }
}

const GATE_OUTPUTS: &str = "    outputs: [wheelchair_command, arm_command, status]\n";

/// The gate's outputs and the params that make its clearance projection assume what the
/// calibration allows: the largest acceleration and delay, the smallest braking, the largest
/// speed at its `max_forward` (15), as README's "Running on the robot" says to set them.
fn gate_for(c: &Calibration) -> String {
    let m = &c.model;
    format!(
        "{GATE_OUTPUTS}    params:\n      accel_mps2: {}\n      braking_mps2: {}\n      reaction_ms: {}\n      max_speed_mps: {}\n",
        m.accel_max_mps2,
        m.accel_min_mps2,
        (m.delay_max_s * 1e3).ceil(),
        m.mps_per_unit * (1.0 + m.speed_error) * 15.0
    )
}

/// A session of the default graph (a 12 s trajectory) with the bridge on `serial` and a
/// calibration of the nominal chair, against a chair `speed_error` off it.
fn session(speed_error: f64) {
    let chair = Chair::start(speed_error);
    let dir = TempDir::new("chair-distance");
    let calibration = write_calibration(dir.path(), WHILL_SIM_MPS_PER_UNIT);
    let serial = format!(
        "backend: serial\n      port: {}\n      start_distance_m: {START_M}\n      calibration: {calibration}",
        chair.0.pty
    );
    let gate = gate_for(&Calibration::load(&dir.path().join(calibration)).unwrap());
    let graph = default_graph_copy(
        dir.path(),
        &[
            ("backend: sim\n      start_distance_m: 1.0", &serial),
            ("duration_s: 40", "duration_s: 12\n      home_s: 1"),
            (GATE_OUTPUTS, &gate),
        ],
    );
    let json = dir.path().join("summary.json");
    let stdout = launch_to_end(
        &graph,
        &["--speed", "1", "--summary-json", json.to_str().unwrap()],
        Duration::from_secs(90),
    );
    assert!(stdout.contains("session    completed"), "{stdout}");
    let s: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let distance = s["distance_m"].as_f64().unwrap();
    assert!(
        distance > 0.05,
        "the chair barely moved ({distance} m): {s}"
    );
    let min = s["min_clearance_m"].as_f64().unwrap();
    assert!(min >= CLEARANCE_M, "the estimate came within {min} m: {s}");
    assert!(
        s["interventions"]["clearance"].as_u64() >= Some(1),
        "the clearance rule never stopped the chair (this run does not test it): {s}"
    );
    let (rolled, forward) = (chair.travelled_m(), chair.max_forward());
    assert!(forward > 0, "the chair was never driven");
    assert!(rolled > 0.05, "the simulated chair rolled only {rolled} m");
    assert!(
        START_M - rolled >= CLEARANCE_M,
        "{speed_error:+}: the simulated chair truly came to {} m of the robot",
        START_M - rolled
    );
    eprintln!(
        "speed error {speed_error:+}: rolled {rolled:.3} m, estimate's closest {min:.3} m, true closest {:.3} m",
        START_M - rolled
    );
}

#[test]
fn a_chair_ten_percent_faster_than_calibrated_moves_and_stops_outside_the_clearance() {
    session(0.1);
}

#[test]
fn a_chair_ten_percent_slower_than_calibrated_moves_and_stops_outside_the_clearance() {
    session(-0.1);
}

#[test]
fn a_serial_bridge_without_a_calibration_holds_the_chair_and_says_why() {
    let chair = Chair::start(0.0);
    let dir = TempDir::new("chair-uncalibrated");
    let serial = format!(
        "backend: serial\n      port: {}\n      start_distance_m: 1.0",
        chair.0.pty
    );
    let graph = default_graph_copy(
        dir.path(),
        &[
            ("backend: sim\n      start_distance_m: 1.0", &serial),
            ("duration_s: 40", "duration_s: 4\n      home_s: 1"),
        ],
    );
    let json = dir.path().join("summary.json");
    launch_to_end(
        &graph,
        &["--speed", "1", "--summary-json", json.to_str().unwrap()],
        Duration::from_secs(60),
    );
    let s: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(chair.max_forward(), 0, "moved without a calibration: {s}");
    assert_eq!(chair.travelled_m(), 0.0);
}

#[test]
fn whill_calibrate_recovers_the_simulators_speed_within_its_bound() {
    let chair = Chair::start(0.0);
    let dir = TempDir::new("whill-calibrate");
    let out = dir.path().join("cal.json");
    let mut child = Command::new(dressflow())
        .args(["whill", "calibrate", "--port", &chair.0.pty])
        .args([
            "--tilts",
            "10,20",
            "--seconds",
            "1.5",
            "--error-floor",
            "0.05",
        ])
        .arg("-o")
        .arg(&out)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("spawn whill calibrate");
    let mut stdin = child.stdin.take().unwrap();
    let mut before = 0.0;
    let deadline = Instant::now() + Duration::from_secs(60);
    for line in BufReader::new(child.stdout.take().unwrap()).lines() {
        let line = line.unwrap();
        eprintln!("calibrate: {line}");
        assert!(Instant::now() < deadline, "calibrate took over a minute");
        if line.contains("press Enter") {
            before = chair.travelled_m();
            writeln!(stdin).unwrap();
        } else if line.contains("distance rolled") {
            // What a tape measure would say: the simulated chair's true distance.
            writeln!(stdin, "{}", chair.travelled_m() - before).unwrap();
        }
    }
    assert!(child.wait().unwrap().success(), "calibrate failed");
    let c = Calibration::load(&out).unwrap();
    let (k, bound) = (c.model.mps_per_unit, c.model.speed_error);
    assert_eq!(c.runs.len(), 2);
    assert!((0.05..0.2).contains(&bound), "{c:?}");
    assert!(
        (k - WHILL_SIM_MPS_PER_UNIT).abs() <= bound * k,
        "fitted {k} ± {} % against the simulator's {WHILL_SIM_MPS_PER_UNIT}",
        bound * 100.0
    );
    // Back in the user's hands at the end.
    assert!(chair
        .0
        .log
        .lock()
        .unwrap()
        .iter()
        .any(|(_, l)| l.contains("user control") || l.contains("host_control=false")));
}
