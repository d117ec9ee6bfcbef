//! MRD inferencer: each preprocessed joint state becomes a wheelchair-tilt prediction.
//!
//! `paper` (default) infers q(x*) from the joints, warm-started from the previous sample's
//! solution and optimiser curvature (or, with `warm_start: false`, from the nearest training
//! row, as GPy does), and takes the WHILL-private latent dims from the training point nearest in the
//! shared dims; `nn` uses the latent mean of the nearest training row in joint space. The
//! tilt is the mean over the model's WHILL columns.
mod params;
use dressing_model::LoadedModel;
use mrd::cross_view::{CrossView, PaperStream, ARD_THRESHOLD};
use msg::{Body, JointVector, PredictionMethod, WheelchairPrediction};
use operator::{Context, Event, Operator, StepError};
pub use params::*;
use std::path::Path;

pub struct Inferencer {
    model: LoadedModel,
    cross: CrossView,
    method: PredictionMethod,
    /// The warm start carried between samples; `None` with `warm_start: false`.
    stream: Option<PaperStream>,
    y: Vec<f64>,
}

impl Inferencer {
    pub fn new(model_path: &Path, p: &MrdInferencerParams) -> Result<Inferencer, StepError> {
        // A DRESSFLOW_SIMD this CPU cannot run fails the node's start, not a silent fallback.
        mrd::simd::from_env()?;
        let mut model = LoadedModel::load(model_path)?;
        let cross = CrossView::new(&mut model.mrd, 0, 1, ARD_THRESHOLD)?;
        Ok(Inferencer {
            y: vec![0.0; model.columns.len()],
            model,
            cross,
            method: p.method,
            stream: p.warm_start.then(PaperStream::default),
        })
    }

    /// (tilt mean, tilt variance) for one joint state.
    pub fn predict(&mut self, positions: &JointVector) -> Result<(f64, f64), StepError> {
        self.model.view0_from_joints(positions, &mut self.y);
        let (mean, variance) = match self.method {
            PredictionMethod::Paper => {
                let p = match &mut self.stream {
                    Some(stream) => self.cross.paper_streaming(&self.y, stream)?,
                    None => self.cross.paper(&self.y)?,
                };
                (p.mean, p.variance)
            }
            PredictionMethod::Nn => {
                let p = self.cross.nn(&self.y)?;
                let variance = self.cross.at_train_row(p.train_row)?.variance.get(0, 0);
                (p.mean, variance)
            }
            // Refused by the params' check; a model cannot play a person's input.
            PredictionMethod::Teleop => {
                return Err(
                    "method `teleop` is a person's input, not a model: use `paper` or `nn`".into(),
                )
            }
        };
        Ok((
            mean.iter().sum::<f64>() / mean.len().max(1) as f64,
            variance,
        ))
    }
}

impl Operator for Inferencer {
    fn step(&mut self, ctx: &mut Context, event: Event<'_>) -> Result<(), StepError> {
        let Event::Input { sample, .. } = event else {
            return Ok(());
        };
        let Body::JointState(js) = &sample.body else {
            return Ok(());
        };
        // A failed sample resets the warm start (paper_streaming), so it cannot poison the next.
        let (tilt_mean, tilt_variance) = self.predict(&js.positions)?;
        ctx.emit(
            PREDICTION,
            Body::WheelchairPrediction(WheelchairPrediction {
                tilt_mean,
                tilt_variance,
                method: self.method,
                input_stamp_ns: sample.header.stamp_ns,
            }),
        )?;
        Ok(())
    }
}
