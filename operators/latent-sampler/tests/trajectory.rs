//! The sampler plays back the demonstration the shipped model was trained on.
use dressing::synth::{pose, Subject};
use latent_sampler::{LatentSamplerParams, Sampler};
use std::path::Path;

#[test]
fn the_played_trajectory_follows_the_synthetic_demonstration() {
    let model = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../models/demo.mrd"
    ));
    let p = LatentSamplerParams::default();
    let sampler = Sampler::new(model, &p).expect("models/demo.mrd loads");
    let poses = sampler.poses();
    assert_eq!(poses.len(), (p.duration_s * p.rate_hz) as usize);
    // recordings/demo.mcap is seed 3 of the demonstrator (recordings/README.md).
    let subject = Subject::sample(3);
    let n = poses.len();
    let mae: f64 = poses
        .iter()
        .enumerate()
        .map(|(i, q)| {
            let (want, _) = pose(&subject, i as f64 / (n - 1) as f64);
            q.iter().zip(want).map(|(a, b)| (a - b).abs()).sum::<f64>() / 14.0
        })
        .sum::<f64>()
        / n as f64;
    println!("mean absolute joint error of the played trajectory: {mae:.4} rad");
    assert!(
        mae < 0.1,
        "played trajectory strays from the demonstration: MAE {mae} rad"
    );
    // It must actually move: the demonstration spans more than a radian at the shoulders.
    let s1: Vec<f64> = poses.iter().map(|q| q[1]).collect();
    let span =
        s1.iter().cloned().fold(f64::MIN, f64::max) - s1.iter().cloned().fold(f64::MAX, f64::min);
    assert!(span > 0.5, "left s1 spans only {span} rad");
}
