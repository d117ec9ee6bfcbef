//! Safety gate: the only producer of wheelchair commands, and the last stage of arm commands.
//!
//! Every rule is evaluated from the latest inputs and their stamps (never arrival times), so a
//! replay is judged exactly as the live run was. A decision is made as soon as a prediction
//! arrives (the chair reacts without waiting for a tick) and on every control tick (so a
//! stale or missing input stops it even when nothing arrives). Stops take effect immediately;
//! only increases of the forward command are slew-limited, by the time since the last
//! decision.
mod params;
use msg::{
    ArmCommand, Body, Control, JointCommand, SafetyReason, SafetyState, SafetyStatus, Sample,
    TrajectoryPhase, WheelchairCommand, ARM_JOINTS, JOINT_LIMITS, JOINT_NAMES,
    JOINT_VELOCITY_LIMITS,
};
use operator::{Context, Event, Operator, Port, StepError};
pub use params::*;
use std::collections::{BTreeMap, BTreeSet};

pub struct SafetyGate {
    p: SafetyGateParams,
    period_ns: u64,
    joints: Option<(u64, bool)>,
    /// (stamp, mean, variance, stamp of the joint state it was computed from).
    prediction: Option<(u64, f64, f64, u64)>,
    wheelchair: Option<(u64, Option<f64>, f64)>,
    /// (stamp, playing) of the newest trajectory sample.
    trajectory: Option<(u64, bool)>,
    estop: bool,
    /// The clearance rule stopped the chair and holds it until it is back out.
    clearance_held: bool,
    lost: BTreeSet<String>,
    /// The slew-limited forward level (fractional: decisions may come faster than one step);
    /// the command sent is its floor.
    level: f64,
    last_decision_ns: Option<u64>,
    last_arm: Option<(u64, BTreeMap<String, f64>)>,
    interventions: BTreeMap<SafetyReason, u64>,
}

impl SafetyGate {
    pub fn new(p: &SafetyGateParams) -> SafetyGate {
        SafetyGate {
            p: p.clone(),
            period_ns: (1e9 / p.rate_hz) as u64,
            joints: None,
            prediction: None,
            wheelchair: None,
            trajectory: None,
            estop: false,
            clearance_held: false,
            lost: BTreeSet::new(),
            level: 0.0,
            last_decision_ns: None,
            last_arm: None,
            interventions: BTreeMap::new(),
        }
    }

    fn stale(&self, now: u64, stamp: u64) -> bool {
        now.saturating_sub(stamp) > self.p.stale_ms * 1_000_000
    }

    /// Keeps the newest input by stamp: out-of-order or repeated stamps never move it back.
    fn newer(old: Option<u64>, stamp: u64) -> bool {
        old.is_none_or(|t| stamp >= t)
    }

    fn take(&mut self, port: Port, s: &Sample) {
        let stamp = s.header.stamp_ns;
        match &s.body {
            Body::JointState(js)
                if port == JOINTS && Self::newer(self.joints.map(|j| j.0), stamp) =>
            {
                self.joints = Some((stamp, js.positions.iter().all(|q| q.is_finite())));
            }
            Body::WheelchairPrediction(pr) if Self::newer(self.prediction.map(|p| p.0), stamp) => {
                // A prediction is as old as the joint state it was computed from.
                self.prediction = Some((
                    stamp.min(pr.input_stamp_ns),
                    pr.tilt_mean,
                    pr.tilt_variance,
                    pr.input_stamp_ns,
                ));
            }
            Body::WheelchairState(ws) if Self::newer(self.wheelchair.map(|w| w.0), stamp) => {
                self.wheelchair = Some((stamp, ws.distance_to_robot_m, ws.speed_mps));
            }
            Body::LatentPoint(lp) if Self::newer(self.trajectory.map(|t| t.0), stamp) => {
                self.trajectory = Some((stamp, lp.phase == TrajectoryPhase::Playing));
            }
            Body::Control(Control::EStop) => self.estop = true,
            Body::Control(Control::Reset) => self.estop = false,
            _ => {}
        }
    }

    /// The reasons the chair must not move now (empty: it may).
    fn stop_reasons(&self, now: u64) -> Vec<SafetyReason> {
        use SafetyReason::*;
        let mut r = Vec::new();
        if self.estop {
            r.push(EStop);
        }
        if !self.lost.is_empty() {
            r.push(UpstreamLost);
        }
        match self.joints {
            None => r.push(NoInput),
            Some((t, _)) if self.stale(now, t) => r.push(StaleJointState),
            Some((_, false)) => r.push(NonFiniteInput),
            _ => {}
        }
        match self.prediction {
            None => r.push(NoInput),
            Some((t, ..)) if self.stale(now, t) => r.push(StalePrediction),
            Some((_, m, v, _)) if !m.is_finite() || !v.is_finite() => r.push(NonFiniteInput),
            Some((_, _, v, _)) if v > self.p.max_variance => r.push(HighVariance),
            _ => {}
        }
        if self.p.require_trajectory
            && !self
                .trajectory
                .is_some_and(|(t, playing)| playing && !self.stale(now, t))
        {
            r.push(NotPlaying);
        }
        match self.wheelchair {
            None => r.push(NoInput),
            Some((t, ..)) if self.stale(now, t) => {
                r.push(NoInput);
                // Without a fresh chair state the clearance cannot be judged: a hold stays,
                // and says so, so that one hold reads as one clearance stop.
                if self.clearance_held {
                    r.push(Clearance);
                }
            }
            Some((t, d, v)) => {
                let v = if v.is_finite() {
                    v.max(0.0)
                } else {
                    f64::INFINITY
                };
                let h = (now.saturating_sub(t) + self.period_ns + self.p.reaction_ms * 1_000_000)
                    as f64
                    * 1e-9;
                let rest = d.map(|d| d - self.p.worst_case_travel(v, h));
                // Once stopped by the clearance, the chair stays stopped until it is clearly
                // back out (moved away): no creeping up on the limit a decision at a time,
                // where one late decision would be enough to cross it.
                let limit = self.p.clearance_m
                    + if self.clearance_held {
                        self.p.clearance_release_m
                    } else {
                        0.0
                    };
                if !rest.is_some_and(|x| x.is_finite() && x > limit) {
                    r.push(Clearance);
                }
            }
        }
        r.dedup();
        r
    }

    /// One decision: the command and the status with its reasons, emitted together.
    fn control(&mut self, ctx: &mut Context) -> Result<(), StepError> {
        let now = ctx.now_ns();
        let mut reasons = self.stop_reasons(now);
        self.clearance_held = reasons.contains(&SafetyReason::Clearance);
        let state = if self.estop {
            SafetyState::EStop
        } else if reasons.is_empty() {
            SafetyState::Active
        } else {
            SafetyState::Stopped
        };
        let dt = self
            .last_decision_ns
            .map_or(0.0, |t| now.saturating_sub(t) as f64 * 1e-9);
        self.last_decision_ns = Some(now);
        let forward = if state == SafetyState::Active {
            let (_, mean, ..) = self.prediction.unwrap_or_default();
            let wanted = mean.round().clamp(0.0, f64::from(self.p.max_forward));
            if wanted != mean.round() {
                reasons.push(SafetyReason::ForwardClamped);
            }
            self.level = wanted.min(self.level + self.p.slew_per_s * dt);
            if self.level < wanted {
                reasons.push(SafetyReason::SlewLimited);
            }
            self.level.floor() as i8
        } else {
            self.level = 0.0;
            0
        };
        for r in &reasons {
            *self.interventions.entry(*r).or_default() += 1;
        }
        ctx.emit(
            WHEELCHAIR_COMMAND,
            Body::WheelchairCommand(WheelchairCommand {
                forward,
                sideways: 0,
            }),
        )?;
        ctx.emit(
            STATUS,
            Body::SafetyStatus(SafetyStatus {
                state,
                reasons,
                forward,
                input_stamp_ns: self.prediction.map(|p| p.3),
            }),
        )?;
        Ok(())
    }

    /// Clamps an arm command into Baxter's joint limits and, against the previous command,
    /// its velocity limits.
    fn clamp_arms(&mut self, now: u64, cmd: &JointCommand) -> (JointCommand, bool) {
        let dt = self
            .last_arm
            .as_ref()
            .map(|(t, _)| now.saturating_sub(*t) as f64 * 1e-9);
        let mut clamped = false;
        let mut sent = BTreeMap::new();
        let mut arm = |a: &ArmCommand| -> ArmCommand {
            let mut names = Vec::new();
            let mut positions = Vec::new();
            for (name, &q) in a.names.iter().zip(&a.positions) {
                let Some(j) = JOINT_NAMES.iter().position(|n| n == name) else {
                    clamped = true;
                    continue;
                };
                let (lo, hi) = JOINT_LIMITS[j % ARM_JOINTS];
                let prev = self
                    .last_arm
                    .as_ref()
                    .and_then(|(_, m)| m.get(name).copied());
                let mut v = if q.is_finite() {
                    q.clamp(lo, hi)
                } else {
                    prev.unwrap_or(f64::NAN)
                };
                if let (Some(prev), Some(dt)) = (prev, dt) {
                    let step = JOINT_VELOCITY_LIMITS[j % ARM_JOINTS] * dt;
                    v = v.clamp(prev - step, prev + step);
                }
                if !v.is_finite() {
                    clamped = true;
                    continue;
                }
                clamped |= v != q;
                sent.insert(name.clone(), v);
                names.push(name.clone());
                positions.push(v);
            }
            ArmCommand {
                names,
                positions,
                mode: a.mode,
            }
        };
        let out = JointCommand {
            left: arm(&cmd.left),
            right: arm(&cmd.right),
        };
        self.last_arm = Some((now, sent));
        (out, clamped)
    }
}

impl Operator for SafetyGate {
    fn tick_period_ns(&self) -> Option<u64> {
        Some(self.period_ns)
    }

    fn step(&mut self, ctx: &mut Context, event: Event<'_>) -> Result<(), StepError> {
        match event {
            Event::Input { port, sample } => {
                if let (Body::JointCommand(cmd), ARM_COMMAND_IN) = (&sample.body, port) {
                    let (out, clamped) = self.clamp_arms(ctx.now_ns(), cmd);
                    if clamped {
                        *self
                            .interventions
                            .entry(SafetyReason::ArmClamped)
                            .or_default() += 1;
                    }
                    ctx.emit(ARM_COMMAND, Body::JointCommand(out))?;
                } else {
                    self.take(port, sample);
                    if port == PREDICTION {
                        self.control(ctx)?;
                    }
                }
            }
            Event::Tick => self.control(ctx)?,
            Event::Liveliness { node, alive } => {
                if alive {
                    self.lost.remove(node);
                } else {
                    self.lost.insert(node.to_string());
                    // React now, not at the next tick.
                    self.control(ctx)?;
                }
            }
            Event::Observed { .. } => {}
        }
        Ok(())
    }

    fn stop(&mut self, ctx: &mut Context) {
        self.estop = true;
        let _ = self.control(ctx);
    }

    fn status(&self) -> serde_json::Value {
        serde_json::json!({ "interventions": self.interventions, "forward": self.level.floor() as i8 })
    }
}
