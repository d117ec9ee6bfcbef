//! Preprocessor: a causal median filter over the joint stream and, with `rate_hz`, resampling
//! onto the control rate — the same code (the `signal` crate) that prepares recordings for
//! training.
mod params;
use msg::{Body, JointState, JointVector};
use operator::{Context, Event, Operator, StepError};
pub use params::*;
use signal::{CausalMedian, CausalResampler};

/// Samples the online spline spans: enough for a cubic, few enough to follow the arm.
const SPLINE_KNOTS: usize = 4;

pub struct Preprocessor {
    filter: CausalMedian,
    resampling: Option<Resampling>,
}

/// Output on the control rate's ticks instead of per input.
struct Resampling {
    period_ns: u64,
    spline: CausalResampler,
    velocities: Option<JointVector>,
    /// Stamp of the newest input already reflected in an output: without a newer one a tick
    /// emits nothing, so a stalled joint stream goes stale downstream instead of being
    /// re-stamped as fresh.
    emitted_up_to: Option<u64>,
}

impl Preprocessor {
    pub fn new(p: &PreprocessorParams) -> Preprocessor {
        Preprocessor {
            filter: CausalMedian::new(14, p.median_window),
            resampling: p.rate_hz.map(|r| Resampling {
                period_ns: (1e9 / r) as u64,
                spline: CausalResampler::new(SPLINE_KNOTS),
                velocities: None,
                emitted_up_to: None,
            }),
        }
    }
}

impl Resampling {
    /// The filtered stream one input interval before `now` (the newest interval is where the
    /// spline is least certain), if anything new arrived since the last output.
    fn resample(&mut self, now: u64) -> Option<JointState> {
        let newest = self.spline.newest_ns()?;
        if self.emitted_up_to.is_some_and(|t| t >= newest) {
            return None;
        }
        self.emitted_up_to = Some(newest);
        let lag = self.spline.interval_ns().unwrap_or(0);
        let mut positions = [0.0; 14];
        self.spline
            .at(now.saturating_sub(lag), &mut positions)
            .then_some(JointState {
                positions,
                velocities: self.velocities,
            })
    }
}

impl Operator for Preprocessor {
    fn tick_period_ns(&self) -> Option<u64> {
        self.resampling.as_ref().map(|r| r.period_ns)
    }

    fn step(&mut self, ctx: &mut Context, event: Event<'_>) -> Result<(), StepError> {
        match event {
            Event::Input { sample, .. } => {
                let Body::JointState(js) = &sample.body else {
                    return Ok(());
                };
                let mut positions = [0.0; 14];
                self.filter.push(&js.positions, &mut positions);
                match &mut self.resampling {
                    Some(r) => {
                        r.spline.push(sample.header.stamp_ns, &positions);
                        r.velocities = js.velocities;
                    }
                    None => ctx.emit(
                        JOINT_STATE,
                        Body::JointState(JointState {
                            positions,
                            velocities: js.velocities,
                        }),
                    )?,
                }
            }
            Event::Tick => {
                if let Some(js) = self
                    .resampling
                    .as_mut()
                    .and_then(|r| r.resample(ctx.now_ns()))
                {
                    ctx.emit(JOINT_STATE, Body::JointState(js))?;
                }
            }
            _ => {}
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use msg::{Header, Sample};

    fn joint(stamp_ns: u64, q: f64) -> Sample {
        Sample {
            header: Header {
                stamp_ns,
                source: "baxter-bridge".into(),
                ..Default::default()
            },
            body: Body::JointState(JointState {
                positions: [q; 14],
                velocities: None,
            }),
        }
    }

    /// A 100 Hz ramp resampled at 20 Hz: one output per tick, on the ramp one input interval
    /// back; a stalled input produces no output.
    #[test]
    fn resamples_to_the_control_rate_and_goes_quiet_when_input_stops() {
        let p = PreprocessorParams {
            median_window: 1,
            rate_hz: Some(20.0),
        };
        let mut pre = Preprocessor::new(&p);
        assert_eq!(pre.tick_period_ns(), Some(50_000_000));
        let mut ctx = Context::new(KIND.outputs);
        let ms = 1_000_000u64;
        let mut outputs = Vec::new();
        for i in 0..=100u64 {
            let now = i * 10 * ms;
            ctx.set_now_ns(now);
            let s = joint(now, now as f64 * 1e-9);
            pre.step(
                &mut ctx,
                Event::Input {
                    port: JOINTS,
                    sample: &s,
                },
            )
            .unwrap();
            assert!(ctx.take_emitted().is_empty(), "no output between ticks");
            if now.is_multiple_of(50 * ms) {
                pre.step(&mut ctx, Event::Tick).unwrap();
                for (_, b) in ctx.take_emitted() {
                    let Body::JointState(js) = b else { panic!() };
                    outputs.push((now, js.positions[0]));
                }
            }
        }
        assert_eq!(outputs.len(), 21);
        for &(now, q) in &outputs[1..] {
            let want = (now - 10 * ms) as f64 * 1e-9;
            assert!((q - want).abs() < 1e-9, "at {now}: {q} vs {want}");
        }
        ctx.set_now_ns(1_050 * ms);
        pre.step(&mut ctx, Event::Tick).unwrap();
        assert!(ctx.take_emitted().is_empty(), "no new input, no output");
    }
}
