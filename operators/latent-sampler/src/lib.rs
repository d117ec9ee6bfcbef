//! Latent trajectory sampler: plays the model's mean latent trajectory, decoded to joint
//! commands.
//!
//! The trajectory is the training latent means in time order, smoothed, resampled to the
//! command rate over `duration_s`; the chosen dims move (default: those the joints depend
//! on), the others stay at their training mean. It first holds the trajectory's first pose for `home_s` (the arms
//! travel there under the gate's velocity limits), then plays; `pause`, `resume` and `abort`
//! arrive on the control input.
mod params;
use dressing_model::LoadedModel;
use mrd::matrix::Matrix;
use msg::{
    ArmCommand, Body, CommandMode, Control, JointCommand, JointVector, LatentPoint,
    TrajectoryPhase, ARM_JOINTS, JOINT_NAMES,
};
use operator::{Context, Event, Operator, StepError};
pub use params::*;
use signal::cubic_resample;
use std::path::Path;

#[derive(Clone, Copy, Debug, PartialEq)]
enum Phase {
    /// Not started (no tick yet).
    Idle,
    Homing {
        until_ns: u64,
    },
    Playing {
        index: usize,
    },
    Paused {
        index: usize,
    },
    /// Finished or aborted: the last pose is held.
    Done {
        index: usize,
    },
}

pub struct Sampler {
    period_ns: u64,
    home_ns: u64,
    latents: Vec<Vec<f64>>,
    poses: Vec<JointVector>,
    phase: Phase,
}

/// Moving average over `w` rows (centred, shrinking at the ends).
fn smooth(rows: &[Vec<f64>], w: usize) -> Vec<Vec<f64>> {
    let half = w / 2;
    (0..rows.len())
        .map(|i| {
            let (lo, hi) = (i.saturating_sub(half), (i + half + 1).min(rows.len()));
            let n = (hi - lo) as f64;
            (0..rows[i].len())
                .map(|d| rows[lo..hi].iter().map(|r| r[d]).sum::<f64>() / n)
                .collect()
        })
        .collect()
}

impl Sampler {
    pub fn new(model_path: &Path, p: &LatentSamplerParams) -> Result<Sampler, StepError> {
        let mut model = LoadedModel::load(model_path)?;
        let mu = model.mrd.params().mu.clone();
        let q = mu.cols();
        let dims = match &p.dims {
            Some(d) => {
                if let Some(bad) = d.iter().find(|&&x| x >= q) {
                    return Err(format!(
                        "param `dims` names latent dim {bad}, but the model has {q} (0..{})",
                        q - 1
                    )
                    .into());
                }
                d.clone()
            }
            // The dims the joints depend on: in the authors' model these are its shared dims,
            // which they play; where some are private to the joints (the shipped model's dim
            // 1), playing only the shared ones would leave part of the arm motion out.
            None => model.joint_dims()?,
        };
        let rows: Vec<Vec<f64>> = (0..mu.rows()).map(|r| mu.row(r).to_vec()).collect();
        let mean: Vec<f64> = (0..q)
            .map(|d| rows.iter().map(|r| r[d]).sum::<f64>() / rows.len() as f64)
            .collect();
        let smoothed = smooth(&rows, p.smoothing);
        let steps = ((p.duration_s * p.rate_hz).round() as usize).max(2);
        let t: Vec<f64> = (0..rows.len())
            .map(|i| i as f64 / (rows.len() - 1).max(1) as f64)
            .collect();
        let at: Vec<f64> = (0..steps).map(|i| i as f64 / (steps - 1) as f64).collect();
        let mut latents = vec![mean.clone(); steps];
        for &d in &dims {
            let column: Vec<f64> = smoothed.iter().map(|r| r[d]).collect();
            for (l, v) in latents.iter_mut().zip(cubic_resample(&t, &column, &at)) {
                l[d] = v;
            }
        }
        let flat: Vec<f64> = latents.iter().flatten().copied().collect();
        let decoded = model
            .mrd
            .posterior(0)?
            .decode(&Matrix::new(steps, q, flat)?)?;
        let poses = (0..steps)
            .map(|i| model.joints_from_view0(decoded.row(i)))
            .collect();
        Ok(Sampler {
            period_ns: (1e9 / p.rate_hz) as u64,
            home_ns: (p.home_s * 1e9) as u64,
            latents,
            poses,
            phase: Phase::Idle,
        })
    }

    /// The decoded joint trajectory (dressflow joint order), one pose per command period.
    pub fn poses(&self) -> &[JointVector] {
        &self.poses
    }

    fn index(&self) -> usize {
        match self.phase {
            Phase::Idle | Phase::Homing { .. } => 0,
            Phase::Playing { index } | Phase::Paused { index } | Phase::Done { index } => index,
        }
    }

    fn advance(&mut self, now: u64) {
        let last = self.poses.len() - 1;
        self.phase = match self.phase {
            Phase::Idle => Phase::Homing {
                until_ns: now + self.home_ns,
            },
            Phase::Homing { until_ns } if now >= until_ns => Phase::Playing { index: 0 },
            Phase::Playing { index } if index >= last => Phase::Done { index: last },
            Phase::Playing { index } => Phase::Playing { index: index + 1 },
            other => other,
        };
    }

    fn control(&mut self, c: Control) {
        self.phase = match (self.phase, c) {
            (Phase::Playing { index }, Control::Pause) => Phase::Paused { index },
            (Phase::Paused { index }, Control::Resume) => Phase::Playing { index },
            (_, Control::Abort) => Phase::Done {
                index: self.index(),
            },
            (p, _) => p,
        };
    }
}

fn arm(q: &JointVector, offset: usize) -> ArmCommand {
    ArmCommand {
        names: JOINT_NAMES[offset..offset + ARM_JOINTS]
            .iter()
            .map(|s| s.to_string())
            .collect(),
        positions: q[offset..offset + ARM_JOINTS].to_vec(),
        mode: CommandMode::Position,
    }
}

impl Operator for Sampler {
    fn tick_period_ns(&self) -> Option<u64> {
        Some(self.period_ns)
    }

    fn step(&mut self, ctx: &mut Context, event: Event<'_>) -> Result<(), StepError> {
        match event {
            Event::Input { sample, .. } => {
                if let Body::Control(c) = sample.body {
                    self.control(c);
                }
            }
            Event::Tick => {
                self.advance(ctx.now_ns());
                let i = self.index();
                let q = self.poses[i];
                ctx.emit(
                    JOINT_COMMAND,
                    Body::JointCommand(JointCommand {
                        left: arm(&q, 0),
                        right: arm(&q, ARM_JOINTS),
                    }),
                )?;
                let progress = match self.phase {
                    Phase::Idle | Phase::Homing { .. } => 0.0,
                    _ => i as f64 / (self.poses.len() - 1) as f64,
                };
                ctx.emit(
                    LATENT,
                    Body::LatentPoint(LatentPoint {
                        mean: self.latents[i].clone(),
                        variance: vec![0.0; self.latents[i].len()],
                        progress,
                        phase: match self.phase {
                            Phase::Idle | Phase::Homing { .. } => TrajectoryPhase::Homing,
                            Phase::Playing { .. } => TrajectoryPhase::Playing,
                            Phase::Paused { .. } => TrajectoryPhase::Paused,
                            Phase::Done { .. } => TrajectoryPhase::Done,
                        },
                    }),
                )?;
            }
            _ => {}
        }
        Ok(())
    }

    fn status(&self) -> serde_json::Value {
        serde_json::json!({ "phase": format!("{:?}", self.phase), "steps": self.poses.len() })
    }
}
