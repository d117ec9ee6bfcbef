//! Preprocessor: a causal median filter over the joint stream, the same code
//! (`dressflow::signal`) that prepares recordings for training.
use dressflow::catalog::PreprocessorParams;
use dressflow::msg::{Body, JointState};
use dressflow::runtime::{Context, Event, Operator, StepError};
use dressflow::signal::CausalMedian;

pub struct Preprocessor {
    filter: CausalMedian,
}

impl Preprocessor {
    pub fn new(p: &PreprocessorParams) -> Preprocessor {
        Preprocessor {
            filter: CausalMedian::new(14, p.median_window),
        }
    }
}

impl Operator for Preprocessor {
    fn step(&mut self, ctx: &mut Context, event: Event<'_>) -> Result<(), StepError> {
        let Event::Input { sample, .. } = event else {
            return Ok(());
        };
        let Body::JointState(js) = &sample.body else {
            return Ok(());
        };
        let mut positions = [0.0; 14];
        self.filter.push(&js.positions, &mut positions);
        ctx.emit(
            "joint_state",
            Body::JointState(JointState {
                positions,
                velocities: js.velocities,
            }),
        )?;
        Ok(())
    }
}
