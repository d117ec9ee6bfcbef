//! Two machines, two clocks. Stamps are made by the wall clock of the machine that made the
//! sample; a Raspberry Pi's can be tens of ms off the PC's, and jumps when NTP corrects it.
//! The launchers measure the offsets between their machines (a time query each way, the
//! offset of the exchange with the shortest round trip) and tell their nodes; a node then reads
//! every input stamp from another machine in its own clock, so the staleness rules compare
//! times of one clock.
use graph::{Graph, EXTERNAL, LOCAL_MACHINE};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The environment variable that shifts this process's wall clock by a number of ms. For
/// tests of two machines whose clocks disagree; never set it on a robot.
pub const TEST_OFFSET_VAR: &str = "DRESSFLOW_TEST_CLOCK_OFFSET_MS";

/// One machine's clock as another measured it.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq)]
pub struct ClockOffset {
    /// Its clock minus ours, in ns.
    pub offset_ns: i64,
    /// Round trip of the exchange the offset comes from: the offset is right to within half.
    pub rtt_ns: u64,
}

/// What a launcher says about clocks: its own time, and the offsets it measured.
#[derive(Serialize, Deserialize, Clone, Debug, Default, PartialEq)]
pub struct ClockReport {
    pub machine: String,
    pub now_ns: u64,
    /// Other machine → its clock offset against this one.
    pub offsets: BTreeMap<String, ClockOffset>,
}

/// The offset of a remote clock from one exchange: asked at `sent`, answered `remote`,
/// received at `received` (local ns).
pub fn exchange(sent: u64, remote: u64, received: u64) -> ClockOffset {
    let mid = sent / 2 + received / 2;
    ClockOffset {
        offset_ns: remote as i64 - mid as i64,
        rtt_ns: received.saturating_sub(sent),
    }
}

/// Whether a graph's stamps come from more than one clock: live graphs on several machines.
pub fn spans_clocks(g: &Graph) -> bool {
    g.clock == graph::ClockSource::Wall && g.machines().len() > 1
}

/// A node's view of the other machines' clocks.
pub(crate) struct RemoteClocks {
    /// Per input port: the machine of its producer when that is not ours.
    port_machines: Vec<Option<String>>,
    offsets: BTreeMap<String, ClockOffset>,
}

impl RemoteClocks {
    /// For node `id` of `g` running on `machine`; `None` when no input crosses machines.
    pub(crate) fn new(g: &Graph, id: &str, machine: &str) -> Option<RemoteClocks> {
        let spec = g.node(id)?;
        let port_machines: Vec<Option<String>> = spec
            .inputs
            .values()
            .map(|source| {
                let up = graph::source_node(source);
                if up == EXTERNAL {
                    return None;
                }
                let m = g
                    .node(up)
                    .and_then(|n| n.machine.as_deref())
                    .unwrap_or(LOCAL_MACHINE);
                (m != machine).then(|| m.to_string())
            })
            .collect();
        port_machines
            .iter()
            .any(Option::is_some)
            .then_some(RemoteClocks {
                port_machines,
                offsets: BTreeMap::new(),
            })
    }

    pub(crate) fn update(&mut self, report: ClockReport) {
        self.offsets = report.offsets;
    }

    /// An input stamp of `port` in this machine's clock. A sample is never younger than its
    /// arrival, so a stamp from a clock running ahead cannot look fresh for longer than it
    /// is, even before an offset is known; one from a clock running behind looks stale (the
    /// gate holds) until it is.
    pub(crate) fn to_local(&self, port: usize, stamp: u64, arrival: u64) -> u64 {
        let Some(Some(machine)) = self.port_machines.get(port) else {
            return stamp;
        };
        let shifted = match self.offsets.get(machine) {
            Some(o) => stamp.saturating_add_signed(-o.offset_ns),
            None => stamp,
        };
        shifted.min(arrival)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn graph() -> Graph {
        let text = "graph: g\nsecurity: off\nzenoh:\n  listen: [tcp/127.0.0.1:7447]\nnodes:\n  - id: bridge\n    operator: x\n    machine: pi\n    outputs: [state]\n  - id: gate\n    operator: y\n    machine: pc\n    inputs: {state: bridge/state, control: external/control}\n    outputs: [cmd]\n";
        graph::LoadedGraph::from_text(
            std::path::Path::new("g.yaml"),
            text.into(),
            graph::Catalog::default(),
        )
        .unwrap()
        .graph
    }

    #[test]
    fn stamps_of_another_machine_are_read_in_this_ones_clock() {
        let g = graph();
        assert!(spans_clocks(&g));
        assert!(RemoteClocks::new(&g, "bridge", "pi").is_none());
        // Inputs in name order: control (external), state (from the Pi).
        let mut c = RemoteClocks::new(&g, "gate", "pc").unwrap();
        let s = 1_000_000_000_000;
        // Unknown offset: a stamp ahead of arrival is clamped to it, one behind kept.
        assert_eq!(c.to_local(1, s + 500_000_000, s), s);
        assert_eq!(c.to_local(1, s - 500_000_000, s), s - 500_000_000);
        assert_eq!(
            c.to_local(0, s + 5, s),
            s + 5,
            "external inputs are not shifted"
        );
        // The Pi 700 ms behind: its stamps move forward by that much.
        let offsets = [(
            "pi".to_string(),
            ClockOffset {
                offset_ns: -700_000_000,
                rtt_ns: 1_000_000,
            },
        )];
        c.update(ClockReport {
            offsets: offsets.into_iter().collect(),
            ..Default::default()
        });
        assert_eq!(c.to_local(1, s - 710_000_000, s), s - 10_000_000);
    }

    #[test]
    fn an_exchange_takes_the_middle_of_the_round_trip() {
        let o = exchange(1_000, 5_600, 1_200);
        assert_eq!(
            o,
            ClockOffset {
                offset_ns: 4_500,
                rtt_ns: 200
            }
        );
    }
}
