//! The gate and a write-only chair in closed loop (issue #20): the chair's distance comes only
//! from dead reckoning of the commands the gate sent (`whill::reckoning`, as the WHILL bridge
//! runs it), the true chair's figures lie anywhere within its calibration's bounds, and
//! whatever tilts are predicted, the true chair never comes closer than the clearance.
use msg::{
    Body, Header, JointState, LatentPoint, PredictionMethod, Sample, TrajectoryPhase,
    WheelchairCommand, WheelchairPrediction, WheelchairState,
};
use operator::{Context, Event, Operator};
use proptest::prelude::*;
use safety_gate::{
    SafetyGate, SafetyGateParams, JOINTS, KIND, PREDICTION, TRAJECTORY, WHEELCHAIR_STATE,
};
use std::collections::VecDeque;
use whill::calibration::{Calibration, Stated};
use whill::chair::Motion;
use whill::reckoning::{DistanceEstimate, Reckoner, SpeedModel};

const MS: u64 = 1_000_000;

fn model() -> SpeedModel {
    Calibration::stated(0.005, Stated::DEFAULT).model
}

/// The gate as the robot graph configures it for this calibration.
fn gate_params(m: &SpeedModel) -> SafetyGateParams {
    SafetyGateParams {
        braking_mps2: m.accel_min_mps2,
        accel_mps2: m.accel_max_mps2,
        reaction_ms: (m.delay_max_s * 1e3).ceil() as u64,
        max_speed_mps: Some(
            m.mps_per_unit
                * (1.0 + m.speed_error)
                * f64::from(SafetyGateParams::default().max_forward),
        ),
        ..Default::default()
    }
}

struct Outcome {
    closest_m: f64,
    travelled_m: f64,
}

/// Runs the loop for `tilts` (predicted tilt, ms held) with the true chair's speed, acceleration
/// and delay at the given fractions of their bounds (speed in -1..=1 of the error bound).
fn run(start_m: f64, speed: f64, accel: f64, delay: f64, tilts: &[(f64, u32)]) -> Outcome {
    let m = model();
    let p = gate_params(&m);
    let mut gate = SafetyGate::new(&p);
    let mut ctx = Context::new(KIND.outputs);
    let per_unit = m.mps_per_unit * (1.0 + m.speed_error * speed);
    let true_accel = m.accel_min_mps2 + (m.accel_max_mps2 - m.accel_min_mps2) * accel;
    let true_delay_ms = (m.delay_min_s + (m.delay_max_s - m.delay_min_s) * delay) * 1e3;
    let mut chair = Motion::new(per_unit * 100.0, true_accel);
    let mut reckoner = Reckoner::new(m);
    let estimate = DistanceEstimate::new(Some(start_m));
    let period_ms = gate.tick_period_ns().unwrap() / MS;
    let t0 = 10_000 * MS;
    let mut arriving: VecDeque<(u64, i8)> = VecDeque::new();
    let mut in_force = 0i8;
    let mut closest = start_m;
    let mut ms = 0u64;
    let give = |gate: &mut SafetyGate, ctx: &mut Context, port, stamp, body| {
        let s = Sample {
            header: Header {
                stamp_ns: stamp,
                source: "test".into(),
                ..Default::default()
            },
            body,
        };
        gate.step(ctx, Event::Input { port, sample: &s }).unwrap();
    };
    for &(tilt, hold_ms) in tilts {
        for _ in 0..hold_ms {
            let now = t0 + ms * MS;
            ctx.set_now_ns(now);
            while arriving.front().is_some_and(|a| a.0 <= ms) {
                in_force = arriving.pop_front().unwrap().1;
            }
            chair.advance(in_force, 0.001);
            closest = closest.min(start_m - chair.travelled_m);
            let s = ms as f64 * 1e-3;
            if ms.is_multiple_of(10) {
                let inputs = [
                    (
                        JOINTS,
                        Body::JointState(JointState {
                            positions: [0.1; 14],
                            velocities: None,
                        }),
                    ),
                    (
                        PREDICTION,
                        Body::WheelchairPrediction(WheelchairPrediction {
                            tilt_mean: tilt,
                            tilt_variance: 0.1,
                            method: PredictionMethod::Paper,
                            input_stamp_ns: now,
                        }),
                    ),
                    (
                        TRAJECTORY,
                        Body::LatentPoint(LatentPoint {
                            mean: vec![],
                            variance: vec![],
                            progress: 0.5,
                            phase: TrajectoryPhase::Playing,
                        }),
                    ),
                ];
                for (port, body) in inputs {
                    give(&mut gate, &mut ctx, port, now, body);
                }
            }
            if ms.is_multiple_of(20) {
                // The bridge's state at 50 Hz, from what it sent alone.
                reckoner.advance_to(s);
                let b = reckoner.bounds();
                let state = WheelchairState {
                    speed_mps: b.speed_max_mps,
                    travelled_m: b.travelled_m(),
                    distance_to_robot_m: estimate.distance_m(&b),
                    distance_uncertainty_m: None,
                    applied: WheelchairCommand::default(),
                    powered: true,
                    host_control: true,
                };
                give(
                    &mut gate,
                    &mut ctx,
                    WHEELCHAIR_STATE,
                    now,
                    Body::WheelchairState(state),
                );
            }
            if ms.is_multiple_of(period_ms) {
                gate.step(&mut ctx, Event::Tick).unwrap();
            }
            for (_, body) in ctx.take_emitted() {
                if let Body::WheelchairCommand(c) = body {
                    reckoner.sent(s, c.forward);
                    arriving.push_back((ms + true_delay_ms.ceil() as u64, c.forward));
                }
            }
            ms += 1;
        }
    }
    Outcome {
        closest_m: closest,
        travelled_m: chair.travelled_m,
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn the_true_chair_never_comes_closer_than_the_clearance(
        start_m in 0.3..2.0f64,
        speed in -1.0..=1.0f64,
        accel in 0.0..=1.0f64,
        delay in 0.0..=1.0f64,
        tilts in prop::collection::vec((0.0..40.0f64, 100u32..3000), 1..12),
    ) {
        let o = run(start_m, speed, accel, delay, &tilts);
        let clearance = SafetyGateParams::default().clearance_m;
        prop_assert!(
            o.closest_m >= clearance.min(start_m) - 1e-9,
            "came to {} m (clearance {clearance} m)", o.closest_m
        );
    }
}

/// The positive control: with room to move, the chair moves well into it, fastest chair or
/// slowest, and stops outside the clearance.
#[test]
fn with_room_the_chair_moves_most_of_the_way_and_stops_outside() {
    for speed in [-1.0, 1.0] {
        let o = run(1.0, speed, 0.5, 1.0, &[(12.0, 30_000)]);
        let clearance = SafetyGateParams::default().clearance_m;
        assert!(
            o.closest_m >= clearance,
            "{speed}: came to {} m",
            o.closest_m
        );
        assert!(
            o.travelled_m > 0.3,
            "{speed}: rolled only {} m",
            o.travelled_m
        );
    }
}
