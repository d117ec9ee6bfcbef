//! The synthetic demonstrator: a plausible expert's kinesthetic dressing demonstration, as
//! joint angles and joystick tilt over normalised time. The synthetic recordings (`dressflow
//! synth-demo`) are written from it, and in simulation the Baxter bridge's arms and the teleop's
//! script play it, so demonstrating runs on any machine.
//!
//! A demonstration moves both arms from the home pose forward through the arm holes, over the
//! head and down the torso, while the joystick gives the short forward pulses that keep the
//! torso within reach (none in the first half, as in the HSI2020 demonstrations). Subjects
//! differ in height, shoulder width and start distance.
use msg::{JointVector, ARM_JOINTS, JOINT_LIMITS};

/// A seated person and where they start.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Subject {
    /// Sitting shoulder height relative to the average subject (m).
    pub height_offset_m: f64,
    /// Shoulder width relative to the average subject (m).
    pub shoulder_offset_m: f64,
    /// Distance from the chair's front to the robot base at the start (m).
    pub start_distance_m: f64,
}

impl Subject {
    /// A subject drawn from the seeded generator (±4 cm height, ±3 cm shoulders, 0.9..1.1 m).
    pub fn sample(seed: u64) -> Subject {
        let mut r = SplitMix(seed);
        Subject {
            height_offset_m: 0.04 * (2.0 * r.unit() - 1.0),
            shoulder_offset_m: 0.03 * (2.0 * r.unit() - 1.0),
            start_distance_m: 0.9 + 0.2 * r.unit(),
        }
    }
}

/// The demonstration at normalised time `u` in [0, 1]: 14 joint angles (dressflow order) and
/// the joystick forward tilt.
pub fn pose(s: &Subject, u: f64) -> (JointVector, f64) {
    // Key poses of the left arm (s0, s1, e0, e1, w0, w1, w2) at the phase boundaries:
    // home, at the arm holes, arms through, over the head, down the torso.
    let h = s.height_offset_m * 4.0;
    let w = s.shoulder_offset_m * 5.0;
    // The arms move steadily one way, as in the HSI2020 demonstrations: elbows open, shoulders
    // rise and turn out, so most of the motion is one smooth progression through the dressing.
    let keys: [(f64, [f64; 7]); 6] = [
        (0.00, [0.08, -1.00, -0.40, 2.50, -0.70, 1.00, 0.20]),
        (0.15, [0.08 + w, -0.90 - h, -0.52, 2.10, -1.00, 1.15, 0.22]),
        (0.35, [-0.15 + w, -0.45 - h, -0.53, 1.20, -1.13, 0.98, 0.22]),
        (0.55, [-0.25 + w, -0.27 - h, -0.54, 0.72, -1.34, 1.20, 0.21]),
        (0.75, [-0.43 + w, -0.14 - h, -0.42, 0.54, -1.38, 0.72, 0.21]),
        (1.00, [-0.64 + w, 0.38 - h, -0.19, 0.19, -1.37, 0.36, 0.29]),
    ];
    // Down the torso the arms pull while the chair rolls: their progress there is the
    // integral of the joystick pulses, so arms and chair move together.
    let v = if u >= TORSO_START {
        TORSO_START + (1.0 - TORSO_START) * pulse_progress(u)
    } else {
        u
    };
    let k = keys
        .iter()
        .rposition(|(t, _)| *t <= v)
        .unwrap_or(0)
        .min(keys.len() - 2);
    let (t0, a) = keys[k];
    let (t1, b) = keys[k + 1];
    let x = ((v - t0) / (t1 - t0)).clamp(0.0, 1.0);
    let e = x * x * (3.0 - 2.0 * x); // smoothstep: zero velocity at the key poses
    let mut q = [0.0; 14];
    for j in 0..ARM_JOINTS {
        let left = a[j] + (b[j] - a[j]) * e;
        // The right arm mirrors the left: s0, e0, w0, w2 change sign.
        let right = if matches!(j, 0 | 2 | 4 | 6) {
            -left
        } else {
            left
        };
        let (lo, hi) = JOINT_LIMITS[j];
        q[j] = left.clamp(lo, hi);
        q[j + ARM_JOINTS] = right.clamp(lo, hi);
    }
    (q, tilt(s, u))
}

/// Where the torso phase starts (normalised time).
const TORSO_START: f64 = 0.55;
/// Where the joystick is let go again (normalised time).
const TORSO_END: f64 = 0.95;
/// Rise and fall time of the joystick at the torso phase's ends (normalised time).
const EDGE: f64 = 0.04;
/// Centre and half-width of the extra pushes on top of the steady tilt (normalised time).
const PULSES: [(f64, f64); 3] = [(0.64, 0.04), (0.76, 0.04), (0.88, 0.04)];

/// A raised-cosine bump of height 1.
fn bump(u: f64, c: f64, half: f64) -> f64 {
    let d = (u - c) / half;
    if d.abs() < 1.0 {
        0.5 * (1.0 + (std::f64::consts::PI * d).cos())
    } else {
        0.0
    }
}

/// The joystick's shape in [0, 1]: held forward through the torso phase, as in the HSI2020
/// demonstrations (zero in the first half, then a steady tilt with a few pushes on top).
fn tilt_shape(u: f64) -> f64 {
    let rise = ((u - TORSO_START) / EDGE).clamp(0.0, 1.0);
    let fall = ((TORSO_END - u) / EDGE).clamp(0.0, 1.0);
    let smooth = |x: f64| x * x * (3.0 - 2.0 * x);
    let pushes: f64 = PULSES.iter().map(|&(c, h)| bump(u, c, h)).sum();
    smooth(rise) * smooth(fall) * (0.7 + 0.3 * pushes)
}

/// Joystick tilt; a subject further away needs a stronger one.
fn tilt(s: &Subject, u: f64) -> f64 {
    8.0 * s.start_distance_m * tilt_shape(u)
}

/// Fraction of the joystick's total integral given by time `u` (0 before the torso phase,
/// 1 after it): the trapezoid rule on a fixed grid, so it is exactly 1 at the end.
fn pulse_progress(u: f64) -> f64 {
    const STEPS: usize = 400;
    let h = (TORSO_END - TORSO_START) / STEPS as f64;
    let integral = |upto: f64| {
        (0..STEPS)
            .map(|i| {
                let a = TORSO_START + i as f64 * h;
                let b = (a + h).min(upto);
                if b <= a {
                    0.0
                } else {
                    0.5 * (b - a) * (tilt_shape(a) + tilt_shape(b))
                }
            })
            .sum::<f64>()
    };
    integral(u) / integral(TORSO_END)
}

/// splitmix64: a small seeded generator, the same on every platform.
pub struct SplitMix(pub u64);

impl SplitMix {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e3779b97f4a7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58476d1ce4e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d049bb133111eb);
        z ^ (z >> 31)
    }
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    pub fn normal(&mut self) -> f64 {
        let (u1, u2) = (self.unit().max(1e-300), self.unit());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn starts_at_home_and_pulses_only_in_the_second_half() {
        let s = Subject::sample(1);
        let (q0, t0) = pose(&s, 0.0);
        assert!((q0[0] - 0.08).abs() < 1e-12 && (q0[7] + 0.08).abs() < 1e-12);
        assert_eq!(t0, 0.0);
        for i in 0..=100 {
            let u = i as f64 / 100.0;
            let (q, t) = pose(&s, u);
            if u < 0.5 {
                assert_eq!(t, 0.0);
            }
            assert!((0.0..=10.0).contains(&t), "tilt {t} at {u}");
            for (j, x) in q.iter().enumerate() {
                let (lo, hi) = JOINT_LIMITS[j % ARM_JOINTS];
                assert!((lo..=hi).contains(x));
            }
        }
        assert!(pose(&s, 0.6).1 > 5.0);
    }
}
