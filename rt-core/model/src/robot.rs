//! The whole machine: N arms spaced evenly about the centre, twin drives with a common gear ratio.

use super::arm::Arm;
use std::fmt;

/// Why a robot description cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RobotError {
    #[error("robot needs at least 2 arms, got {0}")]
    TooFewArms(usize),
    #[error("robot.{field} must be finite and positive, got {value}")]
    NotPositive { field: &'static str, value: f64 },
    #[error("robot.{field} must be finite, got {value}")]
    NotFinite { field: &'static str, value: f64 },
    #[error("nominal pose is singular or out of reach (|det J_q| = {det:.3e}, d = {d:.4} m)")]
    SingularNominalPose { det: f64, d: f64 },
}

/// Display name of arm `i`: A, B, …, Z, AA, AB, … (spreadsheet columns), as role files and plots use it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ArmName(pub usize);

impl fmt::Display for ArmName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut n = self.0 + 1;
        let mut letters = [0u8; 8];
        let mut len = 0;
        while n > 0 {
            n -= 1;
            letters[len] = b'A' + (n % 26) as u8;
            len += 1;
            n /= 26;
        }
        letters[..len].reverse();
        f.write_str(std::str::from_utf8(&letters[..len]).unwrap_or("?"))
    }
}

impl ArmName {
    /// Inverse of `Display`: "A" → 0, "C" → 2, "AA" → 26. Only upper-case letters.
    pub fn parse(s: &str) -> Option<usize> {
        if s.is_empty() || s.len() > 6 || !s.bytes().all(|b| b.is_ascii_uppercase()) {
            return None;
        }
        let mut n = 0usize;
        for b in s.bytes() {
            n = n * 26 + (b - b'A') as usize + 1;
        }
        Some(n - 1)
    }
}

/// The controller's description of the machine (its nominal geometry; the plant may differ).
#[derive(Debug, Clone, PartialEq)]
pub struct Robot {
    /// Number of arms N; the machine has M = 6N motors.
    pub arms: usize,
    /// L1 \[m\].
    pub link1: f64,
    /// L2 \[m\].
    pub link2: f64,
    /// R_b \[m\].
    pub base_radius: f64,
    /// h0 \[m\].
    pub base_height: f64,
    /// Twin-drive gear ratio n_gear: q = (θ_1 − θ_2) / (2 n_gear).
    pub gear_ratio: f64,
    /// Joint angles (q1, q2, q3) of every arm at the start \[rad\].
    pub nominal_joints: [f64; 3],
}

impl Robot {
    /// docs/control.md §4's machine with `arms` arms: L1 = L2 = 0.15 m, R_b = 0.32 m, h0 = 0.10 m, n_gear = 50, nominal pose
    /// q3 = −2 arccos 0.9, q2 = −q3/2 (tip at d = 0.05 m, z = h0).
    pub fn paper(arms: usize) -> Self {
        let q3 = -2.0 * 0.9f64.acos();
        Robot {
            arms,
            link1: 0.15,
            link2: 0.15,
            base_radius: 0.32,
            base_height: 0.10,
            gear_ratio: 50.0,
            nominal_joints: [0.0, -q3 / 2.0, q3],
        }
    }

    /// Checks that the description is physically meaningful and that the nominal pose is not singular.
    pub fn validate(&self) -> Result<(), RobotError> {
        if self.arms < 2 {
            return Err(RobotError::TooFewArms(self.arms));
        }
        for (field, value) in [
            ("link1", self.link1),
            ("link2", self.link2),
            ("base_radius", self.base_radius),
            ("gear_ratio", self.gear_ratio),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(RobotError::NotPositive { field, value });
            }
        }
        if !self.base_height.is_finite() {
            return Err(RobotError::NotFinite {
                field: "base_height",
                value: self.base_height,
            });
        }
        for &q in &self.nominal_joints {
            if !q.is_finite() {
                return Err(RobotError::NotFinite {
                    field: "nominal_joints",
                    value: q,
                });
            }
        }
        let arm = self.arm(0);
        let det = arm.jacobian_determinant(self.nominal_joints);
        let d = arm.tip(self.nominal_joints).d;
        if !(det.abs() > 1e-9 && d > 1e-6) {
            return Err(RobotError::SingularNominalPose { det, d });
        }
        Ok(())
    }

    /// Total number of real motors M = 6N.
    pub fn motors(&self) -> usize {
        6 * self.arms
    }

    /// Arm `i`, its base at azimuth ψ_i = 2π i / N.
    pub fn arm(&self, i: usize) -> Arm {
        Arm {
            link1: self.link1,
            link2: self.link2,
            base_radius: self.base_radius,
            base_height: self.base_height,
            azimuth: std::f64::consts::TAU * i as f64 / self.arms as f64,
        }
    }

    /// Joint angles of arm `i` from the real motor angles: q_k = (θ_{6i+2k} − θ_{6i+2k+1}) / (2 n_gear).
    pub fn joint_angles(&self, motor_angles: &[f64], i: usize) -> [f64; 3] {
        let m = &motor_angles[6 * i..6 * i + 6];
        let g = 2.0 * self.gear_ratio;
        [(m[0] - m[1]) / g, (m[2] - m[3]) / g, (m[4] - m[5]) / g]
    }

    /// Joint angles of every arm.
    pub fn all_joint_angles(&self, motor_angles: &[f64]) -> Vec<[f64; 3]> {
        (0..self.arms)
            .map(|i| self.joint_angles(motor_angles, i))
            .collect()
    }

    /// Motor angles that put every arm at the nominal pose with all sums at zero.
    pub fn nominal_motor_angles(&self) -> Vec<f64> {
        let mut m = vec![0.0; self.motors()];
        for i in 0..self.arms {
            for k in 0..3 {
                let half = self.gear_ratio * self.nominal_joints[k];
                m[6 * i + 2 * k] = half;
                m[6 * i + 2 * k + 1] = -half;
            }
        }
        m
    }

    /// Arm coordinates x_a from motor angles: per arm (s1, s2, s3, d, θ, z), with exact kinematics.
    pub fn arm_coordinates(&self, motor_angles: &[f64]) -> Vec<f64> {
        let mut xa = vec![0.0; self.motors()];
        for i in 0..self.arms {
            let m = &motor_angles[6 * i..6 * i + 6];
            xa[6 * i] = m[0] + m[1];
            xa[6 * i + 1] = m[2] + m[3];
            xa[6 * i + 2] = m[4] + m[5];
            let tip = self.arm(i).tip(self.joint_angles(motor_angles, i));
            xa[6 * i + 3] = tip.d;
            xa[6 * i + 4] = tip.theta;
            xa[6 * i + 5] = tip.z;
        }
        xa
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arm_names_round_trip() {
        for (i, s) in [
            (0, "A"),
            (2, "C"),
            (25, "Z"),
            (26, "AA"),
            (47, "AV"),
            (701, "ZZ"),
            (702, "AAA"),
        ] {
            assert_eq!(ArmName(i).to_string(), s);
            assert_eq!(ArmName::parse(s), Some(i));
        }
        assert_eq!(ArmName::parse("a"), None);
        assert_eq!(ArmName::parse(""), None);
    }

    #[test]
    fn nominal_pose_is_spec_pose() {
        let r = Robot::paper(3);
        r.validate().unwrap();
        let xa = r.arm_coordinates(&r.nominal_motor_angles());
        for i in 0..3 {
            assert!(
                (xa[6 * i + 3] - 0.05).abs() < 1e-12,
                "d = {}",
                xa[6 * i + 3]
            );
            assert!(
                (xa[6 * i + 5] - 0.10).abs() < 1e-12,
                "z = {}",
                xa[6 * i + 5]
            );
            let psi = std::f64::consts::TAU * i as f64 / 3.0;
            assert!((xa[6 * i + 4] - psi).abs() < 1e-12);
        }
    }

    #[test]
    fn invalid_robots_refused() {
        let mut r = Robot::paper(3);
        r.link1 = -0.1;
        assert!(matches!(
            r.validate(),
            Err(RobotError::NotPositive { field: "link1", .. })
        ));
        let mut r = Robot::paper(1);
        assert_eq!(r.validate(), Err(RobotError::TooFewArms(1)));
        r = Robot::paper(3);
        r.nominal_joints = [0.0, 0.0, 0.0]; // stretched: singular
        assert!(matches!(
            r.validate(),
            Err(RobotError::SingularNominalPose { .. })
        ));
    }
}
