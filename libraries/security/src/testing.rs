//! Graphs shared by the unit tests.

use crate::access::{GraphAccess, LauncherPut, NodeAccess, Port};

pub(crate) fn node(
    id: &str,
    machine: Option<&str>,
    outputs: &[&str],
    inputs: &[(&str, &str)],
) -> NodeAccess {
    NodeAccess {
        id: id.into(),
        machine: machine.map(Into::into),
        outputs: outputs.iter().map(|s| s.to_string()).collect(),
        inputs: inputs.iter().map(|(n, o)| Port::new(*n, *o)).collect(),
        records_all: false,
    }
}

/// `a` → `gate` → `bridge`, all on the local machine; `gate` also reads `external/control`.
pub(crate) fn small_graph() -> GraphAccess {
    GraphAccess {
        graph: "g".into(),
        nodes: vec![
            node("a", None, &["out"], &[]),
            node(
                "gate",
                None,
                &["cmd"],
                &[("a", "out"), ("external", "control")],
            ),
            node("bridge", None, &[], &[("gate", "cmd")]),
        ],
        launcher_puts: vec![],
    }
}

/// The robot graph on two machines, with a recorder and a replayed chair source.
pub(crate) fn dressflow_graph() -> GraphAccess {
    let mut recorder = node("recorder", Some("baxter-pc"), &[], &[]);
    recorder.records_all = true;
    GraphAccess {
        graph: "dress".into(),
        nodes: vec![
            node(
                "baxter-bridge",
                Some("baxter-pc"),
                &["joints"],
                &[("safety-gate", "cmd")],
            ),
            node("whill-bridge", Some("whill-pi"), &["chair"], &[]),
            node(
                "preprocessor",
                Some("baxter-pc"),
                &["features"],
                &[("baxter-bridge", "joints"), ("whill-bridge", "chair")],
            ),
            node(
                "latent-sampler",
                Some("baxter-pc"),
                &["latent"],
                &[("preprocessor", "features")],
            ),
            node(
                "mrd-inferencer",
                Some("baxter-pc"),
                &["pose"],
                &[("latent-sampler", "latent")],
            ),
            node(
                "safety-gate",
                Some("baxter-pc"),
                &["cmd"],
                &[
                    ("mrd-inferencer", "pose"),
                    ("whill-bridge", "chair"),
                    ("external", "control"),
                ],
            ),
            recorder,
        ],
        launcher_puts: vec![LauncherPut {
            machine: "whill-pi".into(),
            ports: vec![Port::new("whill-bridge", "chair")],
        }],
    }
}
