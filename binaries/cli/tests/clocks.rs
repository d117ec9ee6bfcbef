//! Two machines whose clocks disagree by more than the gate's staleness limit, both ways: the
//! launchers measure the offset, `ps` shows it, and the gate reads the Pi's stamps in its own
//! clock, so the chair moves when its state is fresh and stops when it goes stale.
//! The "machines" are two launchers on loopback; the Pi's processes run with a shifted wall
//! clock (`DRESSFLOW_TEST_CLOCK_OFFSET_MS`).
mod common;

use common::*;
use dressing::catalog::CATALOG;
use graph::{ClockSource, LoadedGraph};
use msg::SafetyReason;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The gate's default `stale_ms` and control period (20 Hz).
const STALE_LIMIT: Duration = Duration::from_millis(200);
const CONTROL_PERIOD: Duration = Duration::from_millis(50);
/// How far off the Pi's clock is: five times the staleness limit.
const SKEW_MS: i64 = 1000;

/// The default graph live (`clock: wall`) on machines `pc` and `pi` (the WHILL bridge), as
/// two files: the PC's launcher listens on `pa`, the Pi's on `pb` and connects to the PC.
fn two_machine_graph(dir: &Path) -> (PathBuf, PathBuf) {
    let base = default_graph_copy(
        dir,
        &[
            ("clock: sim", "clock: wall"),
            ("duration_s: 40", "duration_s: 10"),
        ],
    );
    let mut g: graph::Graph =
        serde_yaml::from_str(&std::fs::read_to_string(&base).unwrap()).unwrap();
    assert_eq!(g.clock, ClockSource::Wall);
    for n in &mut g.nodes {
        n.machine = Some(if n.id == "whill-bridge" { "pi" } else { "pc" }.into());
    }
    g.keys_dir = Some(dir.join("keys"));
    let (pa, pb) = (free_port(), free_port());
    let endpoint = |p: u16| format!("{}/127.0.0.1:{p}", graph::SECURE_LINK);
    g.zenoh.listen = vec![endpoint(pa)];
    let pc = dir.join("pc.yaml");
    std::fs::write(&pc, serde_yaml::to_string(&g).unwrap()).unwrap();
    g.zenoh.listen = vec![endpoint(pb)];
    g.zenoh.connect = vec![endpoint(pa)];
    let pi = dir.join("pi.yaml");
    std::fs::write(&pi, serde_yaml::to_string(&g).unwrap()).unwrap();
    keys_init(&pc);
    (pc, pi)
}

fn launch_machine(graph: &Path, machine: &str, skew_ms: i64) -> Proc {
    Proc(
        Command::new(dressflow())
            .arg("launch")
            .arg(graph)
            .args(["--machine", machine])
            .env(runtime::clocks::TEST_OFFSET_VAR, skew_ms.to_string())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn dressflow launch"),
    )
}

/// The PC launcher's measured offset of the Pi's clock, from `dressflow ps --json`.
fn measured_offset_ms(graph: &Path) -> Option<f64> {
    let out = Command::new(dressflow())
        .args(["ps", "--json", "--graph"])
        .arg(graph)
        .output()
        .unwrap();
    String::from_utf8_lossy(&out.stdout).lines().find_map(|l| {
        let v: serde_json::Value = serde_json::from_str(l).ok()?;
        (v["clock"]["machine"] == "pc")
            .then(|| v["clock"]["offsets"]["pi"]["offset_ns"].as_f64())
            .flatten()
            .map(|ns| ns * 1e-6)
    })
}

fn skewed_pi(skew_ms: i64) {
    let dir = TempDir::new(&format!("clock{skew_ms}"));
    let (pc, pi) = two_machine_graph(dir.path());
    let g = LoadedGraph::load(&pc, CATALOG).unwrap();
    let _pc = launch_machine(&pc, "pc", 0);
    let _pi = launch_machine(&pi, "pi", skew_ms);
    let peer = peer(&g);
    let (seen, _sub) = gate_decisions(&peer, &g);

    // A clock behind by more than the staleness limit would make every chair state look
    // stale, and the gate would hold the chair for the whole session.
    eventually(Duration::from_secs(60), "the chair moving", || {
        seen.lock().unwrap().iter().any(|s| s.1 > 0).then_some(())
    });
    let offset = eventually(Duration::from_secs(10), "ps to show the offset", || {
        measured_offset_ms(&pc)
    });
    assert!(
        (offset - skew_ms as f64).abs() < 50.0,
        "ps shows the Pi's clock {offset:+.1} ms off; it is {skew_ms:+} ms"
    );

    // Freeze the WHILL bridge: its state goes stale, whichever way its clock is off.
    let bridge = eventually(Duration::from_secs(5), "the bridge's status", || {
        statuses(&peer, &g)
            .into_iter()
            .find(|s| s.node == "whill-bridge")
    });
    let moving = eventually(Duration::from_secs(20), "the chair moving again", || {
        let s = seen.lock().unwrap();
        s.last().filter(|d| d.1 > 0).map(|d| d.0)
    });
    let frozen = Instant::now();
    // SAFETY: kill(2) on a process of this test's launcher.
    assert_eq!(unsafe { libc::kill(bridge.pid as i32, libc::SIGSTOP) }, 0);
    let (stopped_at, reasons) = first_stop_after(&seen, frozen);
    // SAFETY: as above.
    unsafe { libc::kill(bridge.pid as i32, libc::SIGCONT) };
    let reaction = stopped_at - frozen;
    // The last state may have left just before the freeze; a slew-limited ramp down adds
    // nothing here, the stale rule commands 0 at once.
    assert!(
        reaction <= STALE_LIMIT + 2 * CONTROL_PERIOD,
        "the gate stopped the chair {reaction:?} after its state went stale (clock {skew_ms:+} ms; moving at {:?})",
        frozen - moving
    );
    assert!(reasons.contains(&SafetyReason::NoInput), "{reasons:?}");
}

#[test]
fn a_pi_clock_a_second_behind_neither_holds_the_chair_nor_hides_a_stale_state() {
    skewed_pi(-SKEW_MS);
}

#[test]
fn a_pi_clock_a_second_ahead_neither_holds_the_chair_nor_hides_a_stale_state() {
    skewed_pi(SKEW_MS);
}
