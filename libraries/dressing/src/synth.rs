//! Synthetic demonstrations: the synthetic demonstrator's (see the `demonstrator` crate)
//! dressing recorded as a dressflow recording, so the project can ship a model it made itself.
use crate::dataset::DemonstrationWriter;
use demonstrator::SplitMix;
pub use demonstrator::{pose, Subject};
use record::{GraphMeta, RecordError};
use std::path::Path;

/// Options of one synthetic demonstration.
#[derive(Clone, Debug)]
pub struct DemoOptions {
    pub seed: u64,
    pub duration_s: f64,
    /// Joint-state rate (the WHILL state goes at half of it).
    pub rate_hz: f64,
    /// Sensor noise on the joints (rad).
    pub noise_std: f64,
    /// Graph name used for the recording's keys.
    pub graph: String,
}

impl Default for DemoOptions {
    fn default() -> Self {
        Self {
            seed: 3,
            duration_s: 40.0,
            rate_hz: 100.0,
            noise_std: 0.002,
            graph: "dressing".into(),
        }
    }
}

/// Writes one demonstration as a recording of the two bridges' outputs; returns the subject.
pub fn write_demo(path: &Path, o: &DemoOptions, graph_yaml: &str) -> Result<Subject, RecordError> {
    let subject = Subject::sample(o.seed);
    let mut rng = SplitMix(o.seed ^ 0x5eed);
    let mut w = DemonstrationWriter::create(
        path,
        &GraphMeta {
            name: o.graph.clone(),
            yaml: graph_yaml.to_string(),
        },
        subject.start_distance_m,
        &format!(
            "synthetic demonstration (dressflow synth-demo, seed {}): {subject:?}",
            o.seed
        ),
    )?;
    let n = (o.duration_s * o.rate_hz).round() as u64;
    let period_ns = (1e9 / o.rate_hz) as u64;
    for i in 0..n {
        let u = i as f64 / (n - 1).max(1) as f64;
        let (mut q, tilt) = pose(&subject, u);
        for x in &mut q {
            *x += o.noise_std * rng.normal();
        }
        // The WHILL state goes at half the joint rate, as the bridges publish them.
        w.write(i * period_ns, &q, tilt, i % 2 == 0)?;
    }
    w.finish()?;
    Ok(subject)
}
