//! Baxter bridge. Backend `sim`: a kinematic Baxter that tracks joint position commands within
//! Baxter's joint and velocity limits, holds position when commands stop for 0.2 s (as the
//! real arm does), and publishes noisy joint states. Backend `ros1`: the real robot (see
//! [`ros`]).
mod params;
pub use params::*;
pub mod ros;

use msg::{
    Body, JointCommand, JointState, JointVector, ARM_JOINTS, JOINT_LIMITS, JOINT_NAMES,
    JOINT_VELOCITY_LIMITS,
};
use operator::{Context, Event, Operator, StepError};

/// The arm stops tracking a command older than this, like Baxter's own command timeout.
pub const COMMAND_TIMEOUT_NS: u64 = 200_000_000;

/// Arms raised in front of the body, elbows bent: where a dressing starts.
pub const HOME: JointVector = [
    0.08, -1.0, -0.4, 2.5, -0.7, 1.0, 0.2, -0.08, -1.0, 0.4, 2.5, 0.7, 1.0, -0.2,
];

fn limits(joint: usize) -> (f64, f64) {
    JOINT_LIMITS[joint % ARM_JOINTS]
}

fn velocity_limit(joint: usize) -> f64 {
    JOINT_VELOCITY_LIMITS[joint % ARM_JOINTS]
}

/// The simulated arms.
pub struct SimBaxter {
    period_ns: u64,
    position: JointVector,
    target: JointVector,
    last_command_ns: Option<u64>,
    noise_std: f64,
    rng: u64,
    demonstration: Option<Demonstration>,
}

/// The synthetic demonstrator's hands on the arms: its pose at the time since the first tick.
struct Demonstration {
    subject: demonstrator::Subject,
    duration_ns: u64,
    started_ns: Option<u64>,
}

impl Demonstration {
    fn pose(&mut self, now: u64) -> JointVector {
        let t0 = *self.started_ns.get_or_insert(now);
        let u = now.saturating_sub(t0) as f64 / self.duration_ns as f64;
        demonstrator::pose(&self.subject, u.min(1.0)).0
    }
}

impl SimBaxter {
    pub fn new(p: &BaxterBridgeParams) -> SimBaxter {
        SimBaxter {
            period_ns: (1e9 / p.rate_hz) as u64,
            position: HOME,
            target: HOME,
            last_command_ns: None,
            noise_std: p.noise_std,
            rng: p.seed.max(1),
            demonstration: p.sim_demonstrator.map(|d| Demonstration {
                subject: demonstrator::Subject::sample(d.seed),
                duration_ns: (d.duration_s * 1e9) as u64,
                started_ns: None,
            }),
        }
    }

    fn apply(&mut self, cmd: &JointCommand, now: u64) {
        for arm in [&cmd.left, &cmd.right] {
            for (name, &q) in arm.names.iter().zip(&arm.positions) {
                if let Some(j) = JOINT_NAMES.iter().position(|n| n == name) {
                    if q.is_finite() {
                        let (lo, hi) = limits(j);
                        self.target[j] = q.clamp(lo, hi);
                    }
                }
            }
        }
        self.last_command_ns = Some(now);
    }

    fn advance(&mut self, now: u64) {
        if self
            .last_command_ns
            .is_none_or(|t| now.saturating_sub(t) > COMMAND_TIMEOUT_NS)
        {
            self.target = self.position;
        }
        let dt = self.period_ns as f64 * 1e-9;
        for j in 0..14 {
            let step = velocity_limit(j) * dt;
            let d = (self.target[j] - self.position[j]).clamp(-step, step);
            self.position[j] += d;
        }
    }

    /// Gaussian noise by Box–Muller over xorshift64: deterministic for a seed.
    fn noise(&mut self) -> f64 {
        let mut next = || {
            self.rng ^= self.rng << 13;
            self.rng ^= self.rng >> 7;
            self.rng ^= self.rng << 17;
            (self.rng >> 11) as f64 / (1u64 << 53) as f64
        };
        let (u1, u2) = (next().max(1e-300), next());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

impl Operator for SimBaxter {
    fn tick_period_ns(&self) -> Option<u64> {
        Some(self.period_ns)
    }

    fn step(&mut self, ctx: &mut Context, event: Event<'_>) -> Result<(), StepError> {
        match event {
            Event::Input { sample, .. } => {
                if let (Body::JointCommand(cmd), None) = (&sample.body, &self.demonstration) {
                    self.apply(cmd, ctx.now_ns());
                }
            }
            Event::Tick => {
                match &mut self.demonstration {
                    Some(d) => self.position = d.pose(ctx.now_ns()),
                    None => self.advance(ctx.now_ns()),
                }
                let mut positions = self.position;
                if self.noise_std > 0.0 {
                    for q in &mut positions {
                        *q += self.noise_std * self.noise();
                    }
                }
                ctx.emit(
                    JOINT_STATE,
                    Body::JointState(JointState {
                        positions,
                        velocities: None,
                    }),
                )?;
            }
            _ => {}
        }
        Ok(())
    }
}

/// The bridge with the backend its params name; `commands`: whether its `command` input is
/// wired (a demonstration graph leaves it unwired, and the bridge then never commands the arms).
pub fn with_backend(
    p: &BaxterBridgeParams,
    node_id: &str,
    commands: bool,
) -> Result<Box<dyn Operator>, StepError> {
    Ok(match p.backend {
        Backend::Sim => Box::new(SimBaxter::new(p)),
        Backend::Ros1 => Box::new(ros::RosBaxter::new(p, node_id, commands)?),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use msg::{ArmCommand, CommandMode, Header, Sample};

    /// With `sim_demonstrator` the arms go where the demonstrator's hands take them, from the
    /// first tick to its last pose, and an arm command does not move them.
    #[test]
    fn the_simulated_demonstrator_moves_the_arms_and_commands_do_not() {
        let p = BaxterBridgeParams {
            noise_std: 0.0,
            sim_demonstrator: Some(SimDemonstrator {
                seed: 3,
                duration_s: 10.0,
            }),
            ..Default::default()
        };
        let subject = demonstrator::Subject::sample(3);
        let mut arms = SimBaxter::new(&p);
        let mut ctx = Context::new(KIND.outputs);
        let t0 = 5_000_000_000u64;
        let arm = |names: &[&str]| ArmCommand {
            names: names.iter().map(|s| s.to_string()).collect(),
            positions: vec![0.0; ARM_JOINTS],
            mode: CommandMode::Position,
        };
        let command = Sample {
            header: Header::default(),
            body: Body::JointCommand(JointCommand {
                left: arm(&JOINT_NAMES[..ARM_JOINTS]),
                right: arm(&JOINT_NAMES[ARM_JOINTS..]),
            }),
        };
        for (at_s, u) in [(0.0, 0.0), (2.5, 0.25), (10.0, 1.0), (20.0, 1.0)] {
            let now = t0 + (at_s * 1e9) as u64;
            ctx.set_now_ns(now);
            arms.step(
                &mut ctx,
                Event::Input {
                    port: COMMAND,
                    sample: &command,
                },
            )
            .unwrap();
            arms.step(&mut ctx, Event::Tick).unwrap();
            let emitted = ctx.take_emitted();
            let [(_, Body::JointState(js))] = emitted.as_slice() else {
                panic!("one joint state per tick, got {emitted:?}");
            };
            assert_eq!(
                js.positions,
                demonstrator::pose(&subject, u).0,
                "at {at_s} s"
            );
        }
    }
}
