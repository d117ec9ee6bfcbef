//! What a node reports about itself on its status queryable (read by `dressflow ps`).
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, VecDeque};
use std::time::Duration;

/// Counters of one input port.
#[derive(Serialize, Deserialize, Clone, Debug, Default, PartialEq)]
pub struct InputCounts {
    pub received: u64,
    /// Not a dressflow sample, or undecodable.
    pub malformed: u64,
    /// Another wire version.
    pub wrong_version: u64,
    /// A message type other than the port's.
    pub wrong_type: u64,
    /// From an older generation of the producer than one already seen (hot-swap).
    pub stale_generation: u64,
    pub rate_hz: f64,
}

#[derive(Serialize, Deserialize, Clone, Debug, Default, PartialEq)]
pub struct OutputCounts {
    pub sent: u64,
    pub rate_hz: f64,
}

/// The status document of one node instance.
#[derive(Serialize, Deserialize, Clone, Debug, Default, PartialEq)]
pub struct NodeStatus {
    pub graph: String,
    pub node: String,
    pub operator: String,
    pub instance: u64,
    pub generation: u32,
    pub machine: Option<String>,
    pub pid: u32,
    pub uptime_s: f64,
    /// zenoh peers this instance is linked to (the launcher waits for a full mesh).
    pub peers: usize,
    pub inputs: BTreeMap<String, InputCounts>,
    /// Nodes that see every key (the recorder): samples observed per source node.
    #[serde(default)]
    pub observed: BTreeMap<String, u64>,
    pub outputs: BTreeMap<String, OutputCounts>,
    /// Time the operator took per input sample (µs), over the last samples.
    pub step_us_p50: f64,
    pub step_us_p99: f64,
    pub step_errors: u64,
    pub last_error: Option<String>,
    /// What the operator itself reports.
    pub operator_status: serde_json::Value,
}

/// The last step durations, for the status percentiles.
#[derive(Default)]
pub(crate) struct StepTimes {
    us: VecDeque<f64>,
}

impl StepTimes {
    const KEEP: usize = 1000;

    pub(crate) fn record(&mut self, d: Duration) {
        if self.us.len() == Self::KEEP {
            self.us.pop_front();
        }
        self.us.push_back(d.as_secs_f64() * 1e6);
    }

    pub(crate) fn percentiles(&self) -> (f64, f64) {
        if self.us.is_empty() {
            return (0.0, 0.0);
        }
        let mut v: Vec<f64> = self.us.iter().copied().collect();
        v.sort_by(f64::total_cmp);
        let at = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
        (at(0.5), at(0.99))
    }
}
