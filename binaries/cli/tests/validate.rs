//! `dressflow validate` refuses broken graphs with the file, line and what to change.
mod common;

use common::{dressflow, workspace_root, TempDir};
use dressing::catalog::CATALOG;
use graph::{ClockSource, LoadedGraph};
use std::process::Command;

const GOOD: &str = "\
graph: v
nodes:
  - id: baxter-bridge
    operator: baxter-bridge
    outputs: [joint_state]
  - id: preprocessor
    operator: preprocessor
    inputs:
      joints: baxter-bridge/joint_state
    outputs: [joint_state]
  - id: gate
    operator: safety-gate
    inputs:
      joints: preprocessor/joint_state
    outputs: [wheelchair_command]
    params:
      max_forward: 10
";

/// Runs validate on `text`; returns (success, stderr).
fn validate(text: &str) -> (bool, String) {
    let dir = TempDir::new("validate");
    let path = dir.path().join("dataflow.yaml");
    std::fs::write(&path, text).unwrap();
    let out = Command::new(dressflow())
        .arg("validate")
        .arg(&path)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn assert_rejected(text: &str, line: usize, needle: &str) {
    let (ok, err) = validate(text);
    assert!(!ok, "validate accepted a broken graph:\n{text}");
    assert!(
        err.contains(&format!("dataflow.yaml:{line}:")),
        "error should name line {line}: {err}"
    );
    assert!(err.contains(needle), "error should say `{needle}`: {err}");
}

#[test]
fn accepts_a_good_graph_and_the_default_one() {
    let (ok, err) = validate(GOOD);
    assert!(ok, "{err}");
    let default = std::fs::read_to_string(workspace_root().join("dataflow.yaml")).unwrap();
    let (ok, err) = validate(&default);
    assert!(ok, "{err}");
}

#[test]
fn unknown_input_node() {
    let bad = GOOD.replace(
        "joints: baxter-bridge/joint_state",
        "joints: baxter/joint_state",
    );
    assert_rejected(&bad, 9, "names node `baxter`, which is not in the graph");
}

#[test]
fn type_mismatch() {
    let bad = GOOD.replace(
        "      joints: preprocessor/joint_state\n    outputs: [wheelchair_command]",
        "      prediction: preprocessor/joint_state\n    outputs: [wheelchair_command]",
    );
    assert_rejected(&bad, 14, "type mismatch: input `prediction` of `gate` takes WheelchairPrediction, but `preprocessor/joint_state` carries JointState");
}

#[test]
fn duplicate_id() {
    let bad = GOOD.replace("  - id: gate", "  - id: preprocessor");
    assert_rejected(&bad, 11, "duplicate node id `preprocessor`");
}

#[test]
fn unknown_field() {
    let bad = GOOD.replace(
        "    outputs: [joint_state]\n  - id: preprocessor",
        "    outputz: [joint_state]\n  - id: preprocessor",
    );
    assert_rejected(&bad, 5, "unknown field `outputz`");
}

#[test]
fn bad_param() {
    let bad = GOOD.replace("max_forward: 10", "max_forward: 150");
    assert_rejected(&bad, 17, "bad param `max_forward` of node `gate`");
    let bad = GOOD.replace("max_forward: 10", "max_forwad: 10");
    assert_rejected(&bad, 17, "unknown field `max_forwad`");
}

#[test]
fn unreadable_file_is_named() {
    let out = Command::new(dressflow())
        .args(["validate", "/nonexistent/dataflow.yaml"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("/nonexistent/dataflow.yaml: cannot read the graph file"),
        "{err}"
    );
}

#[test]
fn bad_ros1_params() {
    let with = |params: &str| {
        GOOD.replace(
            "    outputs: [joint_state]\n  - id: preprocessor",
            &format!("    outputs: [joint_state]\n    params: {{backend: ros1, {params}}}\n  - id: preprocessor"),
        )
    };
    for (params, needle) in [
        (
            "ros_master_uri: baxter:11311",
            "bad param `ros_master_uri` of node `baxter-bridge`: must look like http://HOST:PORT",
        ),
        (
            "ros_ip: baxter.local",
            "bad param `ros_ip` of node `baxter-bridge`: must be an IPv4 address",
        ),
        (
            "command_rate_hz: 5",
            "bad param `command_rate_hz` of node `baxter-bridge`: must be ≥ 10",
        ),
        (
            "speed_ratio: 1.5",
            "bad param `speed_ratio` of node `baxter-bridge`: must be within 0..=1",
        ),
    ] {
        assert_rejected(&with(params), 6, needle);
    }
    let (ok, err) = validate(&with(
        "ros_master_uri: 'http://baxter.local:11311', ros_ip: 10.0.0.2",
    ));
    assert!(ok, "{err}");
}

#[test]
fn the_robot_graph_is_valid_and_placed_on_two_machines() {
    let path = workspace_root().join("dataflow.robot.yaml");
    let (ok, err) = validate(&std::fs::read_to_string(&path).unwrap());
    assert!(ok, "{err}");
    let g = LoadedGraph::load(&path, CATALOG).unwrap().graph;
    assert_eq!(g.clock, ClockSource::Wall);
    let on = |machine| -> Vec<&str> {
        g.nodes_for(Some(machine))
            .iter()
            .map(|n| n.id.as_str())
            .collect()
    };
    assert_eq!(on("whill-pi"), ["whill-bridge"]);
    assert_eq!(
        on("baxter-pc").len(),
        g.nodes.len() - 1,
        "every other node on baxter-pc"
    );
    let backend = |id| g.node(id).unwrap().params["backend"].as_str();
    assert_eq!(backend("baxter-bridge"), Some("ros1"));
    assert_eq!(backend("whill-bridge"), Some("serial"));
}

/// Whether the zenoh key expression `expr` (`*` one chunk, `**` any number) matches `key`.
fn key_expr_matches(expr: &str, key: &str) -> bool {
    fn go(e: &[&str], k: &[&str]) -> bool {
        match (e.first(), k.first()) {
            (None, None) => true,
            (Some(&"**"), _) => go(&e[1..], k) || (!k.is_empty() && go(e, &k[1..])),
            (Some(c), Some(x)) => (*c == "*" || c == x) && go(&e[1..], &k[1..]),
            _ => false,
        }
    }
    let e: Vec<&str> = expr.split('/').collect();
    let k: Vec<&str> = key.split('/').collect();
    go(&e, &k)
}

#[test]
fn the_robot_policy_lets_only_the_safety_gate_command_the_wheelchair() {
    let out = Command::new(dressflow())
        .arg("policy")
        .arg(workspace_root().join("dataflow.robot.yaml"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let json: String = text
        .lines()
        .filter(|l| !l.trim_start().starts_with("//"))
        .collect::<Vec<_>>()
        .join("\n");
    let policy: serde_json::Value = serde_json::from_str(&json).expect("the policy is JSON");
    assert_eq!(policy["default_permission"], "deny");
    let key = "dressflow/dressing/safety-gate/wheelchair_command";
    let mut putters = std::collections::BTreeSet::new();
    for rule in policy["rules"].as_array().unwrap() {
        let ingress = rule["flows"] == serde_json::json!(["ingress"]);
        let puts = rule["messages"]
            .as_array()
            .unwrap()
            .iter()
            .any(|m| m == "put");
        let matches = rule["key_exprs"]
            .as_array()
            .unwrap()
            .iter()
            .any(|e| key_expr_matches(e.as_str().unwrap(), key));
        if ingress && puts && matches && rule["permission"] == "allow" {
            for p in policy["policies"].as_array().unwrap() {
                if p["rules"].as_array().unwrap().contains(&rule["id"]) {
                    putters.extend(
                        p["subjects"]
                            .as_array()
                            .unwrap()
                            .iter()
                            .filter_map(|s| s.as_str().map(str::to_string)),
                    );
                }
            }
        }
    }
    assert_eq!(putters, ["safety-gate".to_string()].into());
}

#[test]
fn keys_init_gives_each_machine_only_its_own_keys() {
    let dir = TempDir::new("keys");
    let out = Command::new(dressflow())
        .args(["keys", "init"])
        .arg(workspace_root().join("dataflow.robot.yaml"))
        .arg("--out")
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let pi = dir.path().join("whill-pi");
    assert!(pi.join("whill-bridge.key").is_file());
    assert!(
        !pi.join("safety-gate.key").exists(),
        "the Pi holds the gate's key"
    );
    assert!(!pi.join("ca.key").exists(), "a machine holds the CA's key");
    assert!(dir.path().join("baxter-pc/safety-gate.key").is_file());
    let mode = std::fs::metadata(pi.join("whill-bridge.key")).unwrap();
    assert_eq!(
        std::os::unix::fs::PermissionsExt::mode(&mode.permissions()) & 0o777,
        0o600
    );
    // A second init refuses to overwrite them.
    let again = Command::new(dressflow())
        .args(["keys", "init"])
        .arg(workspace_root().join("dataflow.robot.yaml"))
        .arg("--out")
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(!again.status.success());
}

#[test]
fn security_off_is_refused_unless_every_endpoint_is_loopback() {
    let with = |head: &str| GOOD.replace("graph: v\n", &format!("graph: v\n{head}"));
    let open = with("security: off\nzenoh:\n  listen: [tcp/0.0.0.0:7447]\n");
    assert_rejected(&open, 2, "allowed only when every endpoint is loopback");
    assert_rejected(&open, 2, "dressflow keys init");
    let (ok, err) = validate(&with(
        "security: off\nzenoh:\n  listen: [tcp/127.0.0.1:7447]\n  connect: [tcp/localhost:7448]\n",
    ));
    assert!(ok, "{err}");
    // Security on: plain TCP endpoints are refused, naming the link to use.
    let plain = with("zenoh:\n  listen: [tcp/127.0.0.1:7447]\n");
    assert_rejected(&plain, 3, "write it as `quic/<host>:<port>`");
    let machine = with("machines:\n  pi:\n    allow_exec: [bin/gate]\n");
    assert_rejected(&machine, 3, "no node runs on machine `pi`");
    let relative = with("machines:\n  local:\n    allow_exec: [bin/gate]\n");
    assert_rejected(&relative, 4, "is not an absolute path");
}

/// The demonstration graphs: valid, no arm command anywhere (the Baxter bridge's `command`
/// input unwired), the chair driven by the teleop through the safety gate; the robot variant
/// on the two machines with the real devices.
#[test]
fn the_demonstration_graphs_are_valid_and_never_command_the_arms() {
    for (file, machines) in [
        ("dataflow.demo.yaml", false),
        ("dataflow.demo.robot.yaml", true),
    ] {
        let g = LoadedGraph::load(&workspace_root().join(file), CATALOG)
            .unwrap_or_else(|e| panic!("{file}: {e}"))
            .graph;
        let of = |kind: &str| {
            g.nodes
                .iter()
                .find(|n| n.operator == kind)
                .unwrap_or_else(|| panic!("{file} has no {kind}"))
        };
        assert!(of("baxter-bridge").inputs.is_empty(), "{file}");
        assert!(
            g.nodes
                .iter()
                .all(|n| !n.outputs.iter().any(|o| o == "arm_command")),
            "{file}: something outputs arm commands"
        );
        let gate = of("safety-gate");
        assert_eq!(
            gate.inputs["prediction"],
            format!("{}/tilt", of("teleop").id),
            "{file}"
        );
        assert_eq!(
            of("whill-bridge").inputs["command"],
            format!("{}/wheelchair_command", gate.id),
            "{file}"
        );
        if machines {
            assert_eq!(of("whill-bridge").machine.as_deref(), Some("whill-pi"));
            assert_eq!(of("teleop").params["input"].as_str(), Some("joystick"));
        }
    }
}
