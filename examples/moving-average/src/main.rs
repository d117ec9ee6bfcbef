//! An operator as a lab would write its own: a moving average over the last `window` joint
//! states, with the preprocessor's ports, so `dressflow swap preprocessor --exec` can put it
//! in a running graph. It needs only `dressflow-msg` and `dressflow-runtime`.
use msg::{Body, JointState, JointVector, MsgType};
use runtime::{Context, Event, Operator, OperatorKind, Params, Port, StepError, Traits};
use serde::Deserialize;
use std::collections::VecDeque;

/// The ports of the preprocessor it stands in for: the graph wires them by these names.
const JOINTS: Port = Port::new("joints", MsgType::JointState);
const JOINT_STATE: Port = Port::new("joint_state", MsgType::JointState);

static KIND: OperatorKind = OperatorKind::new::<AverageParams>(
    "moving-average",
    &[JOINTS],
    &[JOINT_STATE],
    Traits::COMPUTE,
);

#[derive(Deserialize, Clone, Debug)]
#[serde(deny_unknown_fields, default)]
struct AverageParams {
    /// Joint states averaged (1 = pass-through).
    window: usize,
}

impl Default for AverageParams {
    fn default() -> Self {
        Self { window: 3 }
    }
}

impl Params for AverageParams {
    fn check(&self) -> Result<(), (String, String)> {
        if self.window == 0 {
            return Err(("window".into(), "must be ≥ 1".into()));
        }
        Ok(())
    }
}

struct MovingAverage {
    window: usize,
    recent: VecDeque<JointVector>,
}

impl Operator for MovingAverage {
    fn step(&mut self, ctx: &mut Context, event: Event<'_>) -> Result<(), StepError> {
        let Event::Input {
            port: JOINTS,
            sample,
        } = event
        else {
            return Ok(());
        };
        let Body::JointState(js) = &sample.body else {
            return Ok(());
        };
        if self.recent.len() == self.window {
            self.recent.pop_front();
        }
        self.recent.push_back(js.positions);
        let mut positions = [0.0; msg::JOINTS];
        for q in &self.recent {
            for (p, v) in positions.iter_mut().zip(q) {
                *p += v / self.recent.len() as f64;
            }
        }
        ctx.emit(
            JOINT_STATE,
            Body::JointState(JointState {
                positions,
                velocities: None,
            }),
        )?;
        Ok(())
    }
}

fn main() -> std::process::ExitCode {
    runtime::run_node(&KIND, |init| {
        let p: AverageParams = init.params()?;
        Ok(MovingAverage {
            window: p.window,
            recent: VecDeque::with_capacity(p.window),
        })
    })
}
