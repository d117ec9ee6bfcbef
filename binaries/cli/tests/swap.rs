//! Hot-swapping nodes of running graphs with `dressflow swap`: real launchers, real operator
//! binaries, real zenoh on loopback.
mod common;

use common::*;
use dressing::catalog::CATALOG;
use graph::LoadedGraph;
use msg::{Body, SafetyReason, Sample};
use record::{RecordingReader, NOTE_METADATA_NAME, SESSION_METADATA_NAME};
use runtime::status::NodeStatus;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;

/// The gate's control period: `rate_hz` 20 (its default) in graph time.
const PERIOD_MS: u64 = 50;

/// Samples received on a key, with their arrival time.
type Received = Arc<Mutex<Vec<(Instant, Sample)>>>;

fn subscribe(session: &zenoh::Session, key: String) -> (Received, zenoh::pubsub::Subscriber<()>) {
    let got: Received = Arc::default();
    let sink = got.clone();
    let sub = session
        .declare_subscriber(key)
        .callback(move |s| {
            let sample = Sample::decode(&s.payload().to_bytes()).expect("samples decode");
            sink.lock().unwrap().push((Instant::now(), sample));
        })
        .wait()
        .expect("subscribe");
    (got, sub)
}

fn taken(r: &Received) -> Vec<(Instant, Sample)> {
    r.lock().unwrap().clone()
}

/// `dressflow swap NODE --graph G ARGS...`.
fn swap(graph: &Path, node: &str, args: &[&str]) -> Output {
    Command::new(dressflow())
        .args(["swap", node, "--graph"])
        .arg(graph)
        .args(args)
        .output()
        .expect("run dressflow swap")
}

fn assert_swapped(out: &Output, what: &str) -> String {
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{what} failed: {}{stdout}",
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

fn status_of(session: &zenoh::Session, g: &LoadedGraph, node: &str) -> Vec<NodeStatus> {
    statuses(session, g)
        .into_iter()
        .filter(|s| s.node == node)
        .collect()
}

/// The default graph (simulated session, shipped model) on a free port, its recorder writing
/// into `dir/rec`, without the nodes in `drop`.
fn default_graph(dir: &Path, drop: &[&str]) -> (PathBuf, LoadedGraph) {
    let root = workspace_root();
    let model = root.join("models/demo.mrd");
    let text = std::fs::read_to_string(root.join("dataflow.yaml"))
        .unwrap()
        .replace(
            "model: models/demo.mrd",
            &format!("model: {}", model.display()),
        )
        .replace("dir: recordings", "dir: rec");
    let mut g: graph::Graph = serde_yaml::from_str(&text).unwrap();
    g.nodes.retain(|n| !drop.contains(&n.id.as_str()));
    g.zenoh.listen = vec![format!("{}/127.0.0.1:{}", graph::SECURE_LINK, free_port())];
    let path = dir.join("dataflow.yaml");
    std::fs::write(&path, serde_yaml::to_string(&g).unwrap()).unwrap();
    keys_init(&path);
    let loaded = LoadedGraph::load(&path, CATALOG).unwrap_or_else(|e| panic!("{e}"));
    (path, loaded)
}

#[test]
fn swapping_the_inferencer_and_the_preprocessor_keeps_the_gate_commanding_safely() {
    for b in ["dressflow-mrd-inferencer", "dressflow-safety-gate"] {
        operator_binary(b);
    }
    let dir = TempDir::new("swap-session");
    let (path, g) = default_graph(dir.path(), &["recorder"]);
    let mut launcher = launch(&path, &[]);
    let session = peer(&g);
    let ids: Vec<&str> = g.graph.nodes.iter().map(|n| n.id.as_str()).collect();
    wait_up(&session, &g, &ids);
    let (commands, _c) = subscribe(&session, g.graph.key("safety-gate", "wheelchair_command"));
    let (verdicts, _v) = subscribe(&session, g.graph.key("safety-gate", "status"));
    let (predictions, _p) = subscribe(&session, g.graph.key("mrd-inferencer", "prediction"));
    eventually(Duration::from_secs(10), "gate commands", || {
        (taken(&commands).len() > 10).then_some(())
    });

    let nn = dir.path().join("nn.yaml");
    let model = workspace_root().join("models/demo.mrd");
    std::fs::write(&nn, format!("model: {}\nmethod: nn\n", model.display())).unwrap();
    let out = swap(&path, "mrd-inferencer", &["--params", nn.to_str().unwrap()]);
    let said = assert_swapped(&out, "swapping the inferencer");
    assert!(said.contains("generation 0 -> 1"), "{said}");
    let window = dir.path().join("window.yaml");
    std::fs::write(&window, "median_window: 3\n").unwrap();
    let out = swap(
        &path,
        "preprocessor",
        &["--params", window.to_str().unwrap()],
    );
    assert_swapped(&out, "swapping the preprocessor");
    // The new inferencer's predictions reach the gate: it predicts with `nn`.
    eventually(
        Duration::from_secs(10),
        "predictions of generation 1",
        || {
            taken(&predictions)
                .iter()
                .any(|(_, s)| s.header.generation == 1)
                .then_some(())
        },
    );
    std::thread::sleep(Duration::from_millis(500));

    let gens: BTreeMap<String, u32> = statuses(&session, &g)
        .into_iter()
        .map(|s| (s.node, s.generation))
        .collect();
    assert_eq!(gens.get("mrd-inferencer"), Some(&1), "{gens:?}");
    assert_eq!(gens.get("preprocessor"), Some(&1), "{gens:?}");
    assert_eq!(gens.get("safety-gate"), Some(&0), "{gens:?}");
    assert_eq!(gens.len(), ids.len(), "one instance per node: {gens:?}");

    let sent = taken(&commands);
    let mut longest_wall = Duration::ZERO;
    for pair in sent.windows(2) {
        let ((t0, a), (t1, b)) = (&pair[0], &pair[1]);
        assert_eq!(b.header.seq, a.header.seq + 1, "gate seqs repeat or skip");
        let gap_ms = (b.header.stamp_ns - a.header.stamp_ns) / 1_000_000;
        assert!(gap_ms <= PERIOD_MS + 20, "gate output gap {gap_ms} ms");
        longest_wall = longest_wall.max(*t1 - *t0);
    }
    // Arrival gaps depend on the machine's load; a gate blocked by a swap would show here.
    assert!(
        longest_wall < Duration::from_secs(1),
        "gate silent for {longest_wall:?}"
    );
    for (_, s) in &sent {
        let Body::WheelchairCommand(c) = s.body else {
            panic!("not a command: {s:?}")
        };
        assert!((0..=15).contains(&c.forward) && c.sideways == 0, "{c:?}");
    }
    // Make-before-break: some instance of every feeding node was live all along.
    for (_, s) in taken(&verdicts) {
        let Body::SafetyStatus(st) = &s.body else {
            panic!("not a status: {s:?}")
        };
        assert!(!st.reasons.contains(&SafetyReason::UpstreamLost), "{st:?}");
    }
    // No inferencer seq was sent twice, and what a consumer takes (the newest generation that
    // has spoken) kept increasing through the swap.
    let mut seen = BTreeSet::new();
    let (mut newest, mut last) = (0, None);
    for (_, s) in taken(&predictions) {
        let h = &s.header;
        assert!(seen.insert(h.seq), "prediction seq {} repeats", h.seq);
        if h.generation < newest {
            continue;
        }
        newest = h.generation;
        assert!(last.is_none_or(|l| h.seq > l), "seq went back at {h:?}");
        last = Some(h.seq);
        if let Body::WheelchairPrediction(p) = &s.body {
            let want = if h.generation == 1 { "nn" } else { "paper" };
            assert_eq!(serde_json::to_value(p.method).unwrap(), want, "{h:?}");
        }
    }

    // With no inferencer left at all, the gate stops the chair.
    let pid = status_of(&session, &g, "mrd-inferencer")[0].pid;
    // SAFETY: kill(2) on a node process this test's launcher started.
    unsafe {
        libc::kill(pid as i32, libc::SIGKILL);
    }
    let lost_at = taken(&verdicts).len();
    eventually(
        Duration::from_secs(10),
        "the gate to see the inferencer gone",
        || {
            taken(&verdicts)[lost_at..]
            .iter()
            .any(|(_, s)| {
                matches!(&s.body, Body::SafetyStatus(st) if st.reasons.contains(&SafetyReason::UpstreamLost))
            })
            .then_some(())
        },
    );
    eventually(
        Duration::from_secs(5),
        "the chair commanded to stop",
        || {
            let after = taken(&commands);
            let (_, last) = after.last()?;
            matches!(last.body, Body::WheelchairCommand(c) if c.forward == 0).then_some(())
        },
    );
    launcher.terminate();
}

/// Waits (generously: the machine may be loaded) until `nodes` answer and are linked to us.
fn wait_up(session: &zenoh::Session, g: &LoadedGraph, nodes: &[&str]) {
    wait_ready(session, g, nodes, Duration::from_secs(60));
}

const CHAIN_NODES: [&str; 2] = ["baxter-bridge", "preprocessor"];

/// A two-node chain: a simulated Baxter feeding a preprocessor.
const CHAIN: &str = "clock: sim
nodes:
  - id: baxter-bridge
    operator: baxter-bridge
    outputs: [joint_state]
  - id: preprocessor
    operator: preprocessor
    inputs: {joints: baxter-bridge/joint_state}
    outputs: [joint_state]
";

#[test]
fn a_swap_to_a_binary_that_fails_leaves_the_old_instance_running() {
    let dir = TempDir::new("swap-crash");
    let (crash, hang) = (dir.path().join("crash.sh"), dir.path().join("hang.sh"));
    let body = format!(
        "{CHAIN}machines:\n  local:\n    allow_exec: [{}, {}]\n",
        crash.display(),
        hang.display()
    );
    let (path, g) = write_graph(dir.path(), "swap-crash", &body, free_port());
    let mut launcher = launch(&path, &[]);
    let session = peer(&g);
    wait_up(&session, &g, &CHAIN_NODES);
    let before = status_of(&session, &g, "preprocessor");

    let script = |name: &str, text: &str| {
        let file = dir.path().join(name);
        std::fs::write(&file, text).unwrap();
        std::fs::set_permissions(&file, std::os::unix::fs::PermissionsExt::from_mode(0o755))
            .unwrap();
        file.display().to_string()
    };
    let crash = script(
        "crash.sh",
        "#!/bin/sh\necho 'no such device: /dev/ttyWHILL' >&2\nexit 1\n",
    );
    // A program the machine does not list is refused before anything runs.
    let planted = dir.path().join("planted");
    let shell = format!("sh -c 'id>{}'", planted.display());
    let out = swap(&path, "preprocessor", &["--exec", &shell]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success(),
        "a swap to an unlisted program succeeded"
    );
    assert!(
        err.contains("does not allow swap requests to run") && err.contains("allow_exec"),
        "{err}"
    );
    assert!(!planted.exists(), "the unlisted program ran");

    let out = swap(&path, "preprocessor", &["--exec", &crash]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "a crashing swap succeeded");
    assert!(err.contains("exited at start"), "{err}");
    assert!(err.contains("no such device: /dev/ttyWHILL"), "{err}");
    assert!(err.contains("the old one keeps running"), "{err}");

    // One that never comes up is given up on after the timeout.
    let hang = script("hang.sh", "#!/bin/sh\nexec sleep 30\n");
    let out = swap(&path, "preprocessor", &["--exec", &hang, "--timeout", "1"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success(),
        "a swap that never got ready succeeded"
    );
    assert!(err.contains("not ready within 1 s"), "{err}");
    assert!(err.contains("does not answer status queries"), "{err}");

    let after = status_of(&session, &g, "preprocessor");
    assert_eq!(after.len(), 1, "{after:?}");
    assert_eq!(
        (after[0].instance, after[0].generation),
        (before[0].instance, 0)
    );
    // The old instance still works: its output keeps counting.
    let sent = |s: &NodeStatus| s.outputs["joint_state"].sent;
    eventually(
        Duration::from_secs(10),
        "the old preprocessor to publish",
        || {
            let now = status_of(&session, &g, "preprocessor");
            (now.len() == 1 && sent(&now[0]) > sent(&after[0])).then_some(())
        },
    );
    launcher.terminate();
}

/// An operator built outside dressflow's own crates (examples/moving-average, on msg +
/// runtime only) takes over the preprocessor of a running graph: with `window: 1` every joint
/// state it publishes is one the Baxter bridge published, unchanged.
#[test]
fn an_operator_written_against_the_sdk_alone_is_swapped_into_a_running_graph() {
    let dir = TempDir::new("swap-example");
    let example = operator_binary("dressflow-example-moving-average");
    let body = format!(
        "{CHAIN}machines:\n  local:\n    allow_exec: [{}]\n",
        example.display()
    );
    let (path, g) = write_graph(dir.path(), "swap-example", &body, free_port());
    let mut launcher = launch(&path, &[]);
    let session = peer(&g);
    wait_up(&session, &g, &CHAIN_NODES);
    let (raw, _r) = subscribe(&session, g.graph.key("baxter-bridge", "joint_state"));
    let (filtered, _f) = subscribe(&session, g.graph.key("preprocessor", "joint_state"));

    let params = dir.path().join("window.yaml");
    std::fs::write(&params, "window: 1\n").unwrap();
    let out = swap(
        &path,
        "preprocessor",
        &[
            "--exec",
            &example.display().to_string(),
            "--params",
            &params.display().to_string(),
        ],
    );
    assert_swapped(&out, "swapping in the example operator");
    let now = status_of(&session, &g, "preprocessor");
    assert_eq!(now.len(), 1, "{now:?}");
    assert_eq!(now[0].generation, 1);

    let by_example = eventually(
        Duration::from_secs(20),
        "20 joint states from the example operator",
        || {
            let got: Vec<Sample> = taken(&filtered)
                .into_iter()
                .map(|(_, s)| s)
                .filter(|s| s.header.generation == 1)
                .collect();
            (got.len() >= 20).then_some(got)
        },
    );
    let inputs: Vec<msg::JointVector> = taken(&raw)
        .into_iter()
        .filter_map(|(_, s)| match s.body {
            Body::JointState(js) => Some(js.positions),
            _ => None,
        })
        .collect();
    for s in &by_example {
        let Body::JointState(js) = &s.body else {
            panic!("the example published {:?}", s.body)
        };
        assert!(
            js.velocities.is_none(),
            "a moving average has no velocities"
        );
        assert!(
            inputs.contains(&js.positions),
            "with window 1 the output is an input: {:?}",
            js.positions
        );
    }
    launcher.terminate();
}

/// A recording part: (source, seq) of every sample, its session metadata, its notes' texts.
struct Part {
    /// (source, generation, seq)
    ids: Vec<(String, u32, u64)>,
    session: BTreeMap<String, String>,
    notes: Vec<String>,
}

fn read_part(file: &Path) -> Part {
    let reader = RecordingReader::open(file).unwrap();
    assert!(reader.info().complete, "{} not finished", file.display());
    let metadata = &reader.info().metadata;
    let session = metadata
        .iter()
        .find(|m| m.name == SESSION_METADATA_NAME)
        .map(|m| m.entries.clone())
        .unwrap_or_else(|| panic!("{} has no session metadata", file.display()));
    let notes = metadata
        .iter()
        .filter(|m| m.name == NOTE_METADATA_NAME)
        .filter(|m| m.entries["stamp_ns"] != "0")
        .map(|m| m.entries["text"].clone())
        .collect();
    let ids = reader
        .messages()
        .unwrap()
        .map(|m| {
            let h = m.sample().unwrap().header;
            (h.source, h.generation, h.seq)
        })
        .collect();
    Part {
        ids,
        session,
        notes,
    }
}

#[test]
fn swapping_the_recorder_continues_the_session_in_a_new_file_losing_nothing() {
    let dir = TempDir::new("swap-recorder");
    let body =
        format!("{CHAIN}  - id: recorder\n    operator: recorder\n    params: {{dir: rec}}\n");
    let (path, g) = write_graph(dir.path(), "swap-rec", &body, free_port());
    let mut launcher = launch(&path, &[]);
    let session = peer(&g);
    wait_up(&session, &g, &[&CHAIN_NODES[..], &["recorder"]].concat());
    let (s, gr) = (&session, &g);
    let recorded = |min: u64| {
        move || {
            status_of(s, gr, "recorder")
                .first()
                .and_then(|s| s.operator_status["messages"].as_u64())
                .filter(|&n| n >= min)
        }
    };
    eventually(Duration::from_secs(10), "samples recorded", recorded(100));
    let out = swap(&path, "recorder", &[]);
    assert_swapped(&out, "swapping the recorder");
    eventually(
        Duration::from_secs(10),
        "the new part recording",
        recorded(100),
    );
    // The new recorder notes a swap of another node.
    let out = swap(&path, "preprocessor", &[]);
    assert_swapped(&out, "swapping the preprocessor");
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(launcher.terminate().code(), Some(0));

    let mut files: Vec<PathBuf> = std::fs::read_dir(dir.path().join("rec"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(files.len(), 2, "{files:?}");
    files.sort_by_key(|f| f.to_string_lossy().contains("-part2"));
    assert!(
        files[1].to_string_lossy().ends_with("-part2.mcap"),
        "{files:?}"
    );
    let (first, second) = (read_part(&files[0]), read_part(&files[1]));
    let (m1, m2) = (&first.session, &second.session);
    assert!(
        second
            .notes
            .iter()
            .any(|n| n.starts_with("preprocessor hot-swapped: generation 0 -> 1")),
        "{:?}",
        second.notes
    );
    assert_eq!(m1["part"], "1");
    assert_eq!(m2["part"], "2");
    assert_eq!(m2["swapped_from_generation"], "0");
    assert_eq!(m1["session"], m2["session"], "the parts name one session");

    // Per source and generation: neither part repeats a sample, and together they hold an
    // unbroken run of seqs (the overlap is recorded twice, identifiable by (source, seq)).
    let runs: BTreeSet<(&str, u32)> = first
        .ids
        .iter()
        .chain(&second.ids)
        .map(|(s, g, _)| (s.as_str(), *g))
        .collect();
    assert!(runs.contains(&("preprocessor", 1)), "{runs:?}");
    for (source, generation) in runs {
        let seqs = |part: &Part| -> Vec<u64> {
            part.ids
                .iter()
                .filter(|(s, g, _)| s == source && *g == generation)
                .map(|(.., q)| *q)
                .collect()
        };
        let (a, b) = (seqs(&first), seqs(&second));
        for part in [&a, &b] {
            let unique: BTreeSet<_> = part.iter().collect();
            assert_eq!(
                unique.len(),
                part.len(),
                "{source}: a part repeats a sample"
            );
        }
        let all: BTreeSet<u64> = a.iter().chain(&b).copied().collect();
        let (lo, hi) = (*all.first().unwrap(), *all.last().unwrap());
        assert_eq!(
            all.len() as u64,
            hi - lo + 1,
            "{source} generation {generation}: samples lost across the swap"
        );
        if generation == 0 {
            assert!(
                b.iter().any(|q| a.contains(q)),
                "{source}: the parts do not overlap"
            );
        }
    }
}

#[test]
fn a_node_on_another_machine_is_swapped_by_that_machines_launcher() {
    let dir = TempDir::new("swap-remote");
    let (pa, pb) = (free_port(), free_port());
    let placed = "clock: sim
nodes:
  - id: baxter-bridge
    operator: baxter-bridge
    machine: a
    outputs: [joint_state]
  - id: preprocessor
    operator: preprocessor
    machine: b
    inputs: {joints: baxter-bridge/joint_state}
    outputs: [joint_state]
  - id: spare
    operator: preprocessor
    machine: c
    inputs: {joints: baxter-bridge/joint_state}
    outputs: [joint_state]
";
    let (file_a, g) = write_graph(dir.path(), "swap-remote", placed, pa);
    // Machine b's copy of the graph: its own endpoint, connecting to a's.
    let file_b = dir.path().join("b.yaml");
    let text_b = std::fs::read_to_string(&file_a).unwrap().replace(
        &format!("  listen: [tcp/127.0.0.1:{pa}]\n"),
        &format!("  listen: [tcp/127.0.0.1:{pb}]\n  connect: [tcp/127.0.0.1:{pa}]\n"),
    );
    std::fs::write(&file_b, text_b).unwrap();
    let mut a = launch(&file_a, &["--machine", "a"]);
    let mut b = launch(&file_b, &["--machine", "b"]);
    let session = peer(&g);
    wait_up(&session, &g, &CHAIN_NODES);

    let out = swap(&file_a, "preprocessor", &["--json"]);
    let said = assert_swapped(&out, "swapping the node on b");
    let outcome: serde_json::Value = serde_json::from_str(&said).unwrap();
    assert_eq!(outcome["launcher"], "b", "{outcome}");
    assert_eq!(outcome["new_generation"], 1, "{outcome}");
    let now = status_of(&session, &g, "preprocessor");
    assert_eq!(now.len(), 1, "{now:?}");
    assert_eq!(
        (now[0].generation, now[0].machine.as_deref()),
        (1, Some("b"))
    );

    let started = Instant::now();
    let out = swap(&file_a, "spare", &[]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("no launcher running node `spare`") && err.contains("machine `c`"),
        "{err}"
    );
    assert!(started.elapsed() < Duration::from_secs(30));
    b.terminate();
    a.terminate();
}
