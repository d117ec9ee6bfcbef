//! Property tests: whatever arrives, in whatever order, no output of the gate breaks a rule.
use msg::{
    ArmCommand, Body, CommandMode, Control, Header, JointCommand, JointState, LatentPoint,
    PredictionMethod, SafetyReason, Sample, TrajectoryPhase, WheelchairCommand,
    WheelchairPrediction, WheelchairState, ARM_JOINTS, JOINT_LIMITS, JOINT_NAMES,
    JOINT_VELOCITY_LIMITS,
};
use operator::{Context, Event, Operator, Params};
use proptest::prelude::*;
use safety_gate::{
    SafetyGate, SafetyGateParams, ARM_COMMAND_IN, CONTROL, JOINTS, KIND, PREDICTION, TRAJECTORY,
    WHEELCHAIR_STATE,
};

const MS: u64 = 1_000_000;

/// Values the outside world may send: ordinary, extreme and not-a-number.
fn wild() -> impl Strategy<Value = f64> {
    prop_oneof![
        6 => -20.0..20.0f64,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(1e300),
        1 => Just(-1e300),
    ]
}

#[derive(Clone, Debug)]
enum In {
    Joints {
        age_ms: i64,
        q: f64,
    },
    Prediction {
        age_ms: i64,
        input_age_ms: i64,
        mean: f64,
        variance: f64,
    },
    Wheelchair {
        age_ms: i64,
        distance: Option<f64>,
        speed: f64,
    },
    Control(Control),
    Trajectory {
        age_ms: i64,
        playing: bool,
    },
    Arm {
        q: Vec<f64>,
    },
    /// Time passes by this much, then the control tick.
    Tick {
        advance_ms: u64,
    },
}

fn input() -> impl Strategy<Value = In> {
    // Ages may be negative (stamps from the future) and repeat: out of order on purpose.
    let age = -50i64..400;
    prop_oneof![
        3 => (age.clone(), wild()).prop_map(|(age_ms, q)| In::Joints { age_ms, q }),
        3 => (age.clone(), age.clone(), wild(), prop_oneof![3 => 0.0..40.0f64, 1 => wild()])
            .prop_map(|(age_ms, input_age_ms, mean, variance)| In::Prediction { age_ms, input_age_ms, mean, variance }),
        3 => (age, proptest::option::of(wild()), wild())
            .prop_map(|(age_ms, distance, speed)| In::Wheelchair { age_ms, distance, speed }),
        1 => prop_oneof![Just(Control::EStop), Just(Control::Reset), Just(Control::Pause)].prop_map(In::Control),
        2 => proptest::collection::vec(wild(), 14).prop_map(|q| In::Arm { q }),
        2 => (-50i64..400, prop_oneof![4 => Just(true), 1 => Just(false)]).prop_map(|(age_ms, playing)| In::Trajectory { age_ms, playing }),
        4 => (1u64..120).prop_map(|advance_ms| In::Tick { advance_ms }),
    ]
}

fn sample(stamp_ns: u64, body: Body) -> Sample {
    Sample {
        header: Header {
            stamp_ns,
            source: "test".into(),
            ..Default::default()
        },
        body,
    }
}

fn stamp(now: u64, age_ms: i64) -> u64 {
    (now as i64 - age_ms * MS as i64).max(0) as u64
}

/// What the rules allow, from the newest (by stamp) input of each kind, as the gate keeps it.
#[derive(Default)]
struct Newest {
    joints: Option<(u64, bool)>,
    prediction: Option<(u64, f64, f64)>,
    wheelchair: Option<(u64, Option<f64>, f64)>,
    trajectory: Option<(u64, bool)>,
    estop: bool,
}

fn keep<T>(slot: &mut Option<T>, stamp: u64, value: T, stamp_of: impl Fn(&T) -> u64) {
    if slot.as_ref().is_none_or(|old| stamp >= stamp_of(old)) {
        *slot = Some(value);
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    #[test]
    fn no_output_breaks_a_rule(inputs in proptest::collection::vec(input(), 1..120)) {
        let p = SafetyGateParams::default();
        p.check().unwrap();
        let mut gate = SafetyGate::new(&p);
        let mut ctx = Context::new(KIND.outputs);
        let stale = p.stale_ms * MS;
        let period = gate.tick_period_ns().unwrap();
        let mut now: u64 = 10_000 * MS;
        let mut newest = Newest::default();
        let mut last_forward: i8 = 0;
        let mut last_decision: Option<u64> = None;
        let mut last_arm: Option<(u64, Vec<(String, f64)>)> = None;
        for i in inputs {
            let event_sample;
            let mut port = CONTROL;
            match i {
                In::Tick { advance_ms } => {
                    now += advance_ms * MS;
                    ctx.set_now_ns(now);
                    gate.step(&mut ctx, Event::Tick).unwrap();
                    event_sample = None;
                }
                In::Joints { age_ms, q } => {
                    let t = stamp(now, age_ms);
                    keep(&mut newest.joints, t, (t, q.is_finite()), |o| o.0);
                    port = JOINTS;
                    event_sample = Some(sample(t, Body::JointState(JointState { positions: [q; 14], velocities: None })));
                }
                In::Prediction { age_ms, input_age_ms, mean, variance } => {
                    let t = stamp(now, age_ms);
                    let input_stamp_ns = stamp(now, input_age_ms);
                    keep(&mut newest.prediction, t, (t.min(input_stamp_ns), mean, variance), |o| o.0);
                    port = PREDICTION;
                    event_sample = Some(sample(t, Body::WheelchairPrediction(WheelchairPrediction {
                        tilt_mean: mean, tilt_variance: variance, method: PredictionMethod::Paper, input_stamp_ns,
                    })));
                }
                In::Wheelchair { age_ms, distance, speed } => {
                    let t = stamp(now, age_ms);
                    keep(&mut newest.wheelchair, t, (t, distance, speed), |o| o.0);
                    port = WHEELCHAIR_STATE;
                    event_sample = Some(sample(t, Body::WheelchairState(WheelchairState {
                        speed_mps: speed, travelled_m: 0.0, distance_to_robot_m: distance, distance_uncertainty_m: None,
                        applied: WheelchairCommand::default(), powered: true, host_control: true,
                    })));
                }
                In::Trajectory { age_ms, playing } => {
                    let t = stamp(now, age_ms);
                    keep(&mut newest.trajectory, t, (t, playing), |o| o.0);
                    port = TRAJECTORY;
                    event_sample = Some(sample(t, Body::LatentPoint(LatentPoint { mean: vec![], variance: vec![], progress: 0.5, phase: if playing { TrajectoryPhase::Playing } else { TrajectoryPhase::Paused } })));
                }
                In::Control(c) => {
                    match c {
                        Control::EStop => newest.estop = true,
                        Control::Reset => newest.estop = false,
                        _ => {}
                    }
                    port = CONTROL;
                    event_sample = Some(sample(now, Body::Control(c)));
                }
                In::Arm { q } => {
                    port = ARM_COMMAND_IN;
                    let arm = |o: usize| ArmCommand {
                        names: JOINT_NAMES[o..o + ARM_JOINTS].iter().map(|s| s.to_string()).collect(),
                        positions: q[o..o + ARM_JOINTS].to_vec(),
                        mode: CommandMode::Position,
                    };
                    event_sample = Some(sample(now, Body::JointCommand(JointCommand { left: arm(0), right: arm(ARM_JOINTS) })));
                }
            }
            if let Some(s) = &event_sample {
                ctx.set_now_ns(now);
                gate.step(&mut ctx, Event::Input { port, sample: s }).unwrap();
            }
            for (out, body) in ctx.take_emitted() {
                match body {
                    Body::WheelchairCommand(c) => {
                        prop_assert_eq!(c.sideways, 0, "sideways is always 0");
                        prop_assert!((0..=p.max_forward).contains(&c.forward), "forward {} out of 0..={}", c.forward, p.max_forward);
                        if c.forward > 0 {
                            prop_assert!(!newest.estop, "moved while the e-stop is latched");
                            let (tj, ok) = newest.joints.expect("moved without joint states");
                            prop_assert!(ok && now.saturating_sub(tj) <= stale, "moved on a stale or broken joint state");
                            let (tp, m, v) = newest.prediction.expect("moved without a prediction");
                            prop_assert!(now.saturating_sub(tp) <= stale, "moved on a stale prediction");
                            prop_assert!(m.is_finite() && v.is_finite() && v <= p.max_variance, "moved on a bad prediction");
                            let (tw, d, speed) = newest.wheelchair.expect("moved without wheelchair state");
                            prop_assert!(now.saturating_sub(tw) <= stale, "moved on a stale wheelchair state");
                            let (tt, playing) = newest.trajectory.expect("moved without a trajectory");
                            prop_assert!(playing && now.saturating_sub(tt) <= stale, "moved while the trajectory was not playing");
                            let d = d.expect("moved without a distance estimate");
                            prop_assert!(d.is_finite() && speed.is_finite(), "moved on a broken wheelchair state");
                            let v = speed.max(0.0);
                            // Accelerating at the limit until the next decision, then braking.
                            let h = (now.saturating_sub(tw) + period) as f64 * 1e-9;
                            let v_then = v + p.accel_mps2 * h;
                            let rest = d - v * h - 0.5 * p.accel_mps2 * h * h - v_then * v_then / (2.0 * p.braking_mps2);
                            prop_assert!(rest > p.clearance_m, "moved although it would stop inside the clearance");
                            // The level rises by at most slew x time; its floor by one more.
                            let dt = last_decision.map_or(0.0, |t| now.saturating_sub(t) as f64 * 1e-9);
                            let step = (p.slew_per_s * dt).floor() as i8 + 1;
                            prop_assert!(c.forward - last_forward <= step, "slew limit broken: {} -> {} in {} s", last_forward, c.forward, dt);
                        }
                        last_forward = c.forward;
                        last_decision = Some(now);
                    }
                    Body::JointCommand(cmd) => {
                        prop_assert_eq!(out.as_str(), "arm_command");
                        let mut sent = Vec::new();
                        for a in [&cmd.left, &cmd.right] {
                            prop_assert_eq!(a.names.len(), a.positions.len());
                            for (n, &x) in a.names.iter().zip(&a.positions) {
                                let j = JOINT_NAMES.iter().position(|k| k == n).expect("a Baxter joint");
                                let (lo, hi) = JOINT_LIMITS[j % ARM_JOINTS];
                                prop_assert!(x.is_finite() && x >= lo && x <= hi, "{n} = {x} outside {lo}..{hi}");
                                if let Some((t, prev)) = &last_arm {
                                    if let Some((_, q0)) = prev.iter().find(|(m, _)| m == n) {
                                        let dt = now.saturating_sub(*t) as f64 * 1e-9;
                                        let vmax = JOINT_VELOCITY_LIMITS[j % ARM_JOINTS];
                                        prop_assert!((x - q0).abs() <= vmax * dt + 1e-9, "{n} jumps {} rad in {dt} s", (x - q0).abs());
                                    }
                                }
                                sent.push((n.clone(), x));
                            }
                        }
                        last_arm = Some((now, sent));
                    }
                    _ => {}
                }
            }
        }
    }

    #[test]
    fn the_estop_latches_until_an_explicit_reset(extra in proptest::collection::vec(input(), 0..40)) {
        let p = SafetyGateParams::default();
        let mut gate = SafetyGate::new(&p);
        let mut ctx = Context::new(KIND.outputs);
        let mut now = 10_000 * MS;
        let fresh = |gate: &mut SafetyGate, ctx: &mut Context, now: u64| {
            ctx.set_now_ns(now);
            for (port, body) in [
                (TRAJECTORY, Body::LatentPoint(LatentPoint { mean: vec![], variance: vec![], progress: 0.5, phase: TrajectoryPhase::Playing })),
                (JOINTS, Body::JointState(JointState { positions: [0.1; 14], velocities: None })),
                (PREDICTION, Body::WheelchairPrediction(WheelchairPrediction { tilt_mean: 8.0, tilt_variance: 0.1, method: PredictionMethod::Paper, input_stamp_ns: now })),
                (WHEELCHAIR_STATE, Body::WheelchairState(WheelchairState { speed_mps: 0.0, travelled_m: 0.0, distance_to_robot_m: Some(1.0), distance_uncertainty_m: None, applied: WheelchairCommand::default(), powered: true, host_control: true })),
            ] {
                gate.step(ctx, Event::Input { port, sample: &sample(now, body) }).unwrap();
            }
        };
        // The tick a control period after fresh inputs (the slew limit needs time to rise).
        let forward_after_tick = |gate: &mut SafetyGate, ctx: &mut Context, now: u64| -> i8 {
            ctx.set_now_ns(now + 100 * MS);
            gate.step(ctx, Event::Tick).unwrap();
            ctx.take_emitted().into_iter().filter_map(|(_, b)| match b { Body::WheelchairCommand(c) => Some(c.forward), _ => None }).next_back().unwrap()
        };
        fresh(&mut gate, &mut ctx, now);
        prop_assert!(forward_after_tick(&mut gate, &mut ctx, now) > 0, "fresh, certain inputs far from the robot move the chair");
        gate.step(&mut ctx, Event::Input { port: safety_gate::CONTROL, sample: &sample(now, Body::Control(Control::EStop)) }).unwrap();
        // Anything but a reset — including fresh inputs and other controls — keeps it stopped.
        for i in extra {
            now += 50 * MS;
            if let In::Control(Control::Reset) = i { continue; }
            if let In::Control(c) = i {
                gate.step(&mut ctx, Event::Input { port: safety_gate::CONTROL, sample: &sample(now, Body::Control(c)) }).unwrap();
            }
            fresh(&mut gate, &mut ctx, now);
            prop_assert_eq!(forward_after_tick(&mut gate, &mut ctx, now), 0, "e-stop released without a reset");
        }
        gate.step(&mut ctx, Event::Input { port: safety_gate::CONTROL, sample: &sample(now, Body::Control(Control::Reset)) }).unwrap();
        fresh(&mut gate, &mut ctx, now);
        prop_assert!(forward_after_tick(&mut gate, &mut ctx, now) > 0, "reset releases the e-stop");
    }
}

/// Stopped by the clearance, the chair stays stopped even where one more creep would still end
/// outside it, until it is back out by `clearance_release_m`; a chair state gone stale in
/// between keeps the hold, and its status keeps naming the clearance.
#[test]
fn a_clearance_stop_holds_until_the_chair_is_back_out() {
    let p = SafetyGateParams::default();
    let mut gate = SafetyGate::new(&p);
    let mut ctx = Context::new(KIND.outputs);
    let mut now = 10_000 * MS;
    // Fresh inputs at `now`, the chair's only if `distance` is given; the command and the
    // status's reasons.
    let mut decide = |gate: &mut SafetyGate, now: u64, distance: Option<f64>| {
        ctx.set_now_ns(now);
        let chair = distance.map(|d| {
            (
                WHEELCHAIR_STATE,
                Body::WheelchairState(WheelchairState {
                    speed_mps: 0.0,
                    travelled_m: 0.0,
                    distance_to_robot_m: Some(d),
                    distance_uncertainty_m: None,
                    applied: WheelchairCommand::default(),
                    powered: true,
                    host_control: true,
                }),
            )
        });
        let inputs = [
            (
                TRAJECTORY,
                Body::LatentPoint(LatentPoint {
                    mean: vec![],
                    variance: vec![],
                    progress: 0.5,
                    phase: TrajectoryPhase::Playing,
                }),
            ),
            (
                JOINTS,
                Body::JointState(JointState {
                    positions: [0.1; 14],
                    velocities: None,
                }),
            ),
        ]
        .into_iter()
        .chain(chair)
        .chain([(
            PREDICTION,
            Body::WheelchairPrediction(WheelchairPrediction {
                tilt_mean: 8.0,
                tilt_variance: 0.1,
                method: PredictionMethod::Paper,
                input_stamp_ns: now,
            }),
        )]);
        for (port, body) in inputs {
            gate.step(
                &mut ctx,
                Event::Input {
                    port,
                    sample: &sample(now, body),
                },
            )
            .unwrap();
        }
        let emitted = ctx.take_emitted();
        let forward = emitted.iter().rev().find_map(|(_, b)| match b {
            Body::WheelchairCommand(c) => Some(c.forward),
            _ => None,
        });
        let reasons = emitted.iter().rev().find_map(|(_, b)| match b {
            Body::SafetyStatus(st) => Some(st.reasons.clone()),
            _ => None,
        });
        (forward.unwrap(), reasons.unwrap())
    };
    let mut step = |gate: &mut SafetyGate, d: Option<f64>, advance_ms: u64| {
        now += advance_ms * MS;
        decide(gate, now, d)
    };
    assert!(
        step(&mut gate, Some(1.0), 100).0 > 0 || step(&mut gate, Some(1.0), 100).0 > 0,
        "far out it moves"
    );
    let (forward, reasons) = step(&mut gate, Some(p.clearance_m), 100);
    assert_eq!(forward, 0, "at the clearance it stops");
    assert_eq!(reasons, [SafetyReason::Clearance]);
    let (forward, reasons) = step(&mut gate, None, p.stale_ms + 100);
    assert_eq!(forward, 0, "a stale chair state keeps the hold");
    assert!(
        reasons.contains(&SafetyReason::NoInput) && reasons.contains(&SafetyReason::Clearance),
        "the status names both: {reasons:?}"
    );
    let just_out = p.clearance_m + p.clearance_release_m / 2.0;
    assert_eq!(
        step(&mut gate, Some(just_out), 100),
        (0, vec![SafetyReason::Clearance]),
        "held: no creeping back up to the limit"
    );
    let back_out = p.clearance_m + 2.0 * p.clearance_release_m;
    assert!(
        step(&mut gate, Some(back_out), 100).0 > 0 || step(&mut gate, Some(back_out), 100).0 > 0,
        "released once back out"
    );
}
