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
                if let Body::JointCommand(cmd) = &sample.body {
                    self.apply(cmd, ctx.now_ns());
                }
            }
            Event::Tick => {
                self.advance(ctx.now_ns());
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

/// The bridge with the backend its params name.
pub fn with_backend(p: &BaxterBridgeParams, node_id: &str) -> Result<Box<dyn Operator>, StepError> {
    Ok(match p.backend {
        Backend::Sim => Box::new(SimBaxter::new(p)),
        Backend::Ros1 => Box::new(ros::RosBaxter::new(p, node_id)?),
    })
}
