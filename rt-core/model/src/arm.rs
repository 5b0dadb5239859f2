//! One arm: yaw q1, shoulder pitch q2, elbow q3 (relative), tip in cylindrical coordinates (docs/control.md §4).

use nalgebra::{Matrix3, Vector3};

/// Geometry of one arm. Its base sits at `base_radius` from the common centre, at azimuth `azimuth`, facing the
/// centre; with q1 = 0 the arm reaches radially inwards.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Arm {
    /// Upper link length L1 \[m\].
    pub link1: f64,
    /// Forearm length L2 \[m\].
    pub link2: f64,
    /// Distance R_b of the base from the common centre \[m\].
    pub base_radius: f64,
    /// Height h0 of the shoulder above the reference plane \[m\].
    pub base_height: f64,
    /// Azimuth ψ of the base about the centre \[rad\].
    pub azimuth: f64,
}

/// Tip position in cylindrical coordinates about the common centre: x_ai of eq. (14).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TipCoordinates {
    /// Distance from the z-axis through the centre \[m\].
    pub d: f64,
    /// Azimuth of the tip, unwrapped around the arm's own azimuth \[rad\].
    pub theta: f64,
    /// Height \[m\].
    pub z: f64,
}

impl TipCoordinates {
    pub fn to_array(self) -> [f64; 3] {
        [self.d, self.theta, self.z]
    }
}

/// The sines and cosines that an arm's kinematics and dynamics share at one joint vector q.
/// The plant evaluates the tip, the tip Jacobian and the link dynamics of every arm four times a substep, and the
/// sines and cosines were most of their cost (docs/timing.md, "The simulated plant"): a `Pose` computes each once.
/// Every function of a pose gives bit for bit what the same function of q gives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub(crate) s1: f64,
    pub(crate) c1: f64,
    pub(crate) s2: f64,
    pub(crate) c2: f64,
    pub(crate) s23: f64,
    pub(crate) c23: f64,
}

/// sin ψ and cos ψ of an arm's azimuth ψ, for the Cartesian functions of a [`Pose`]: constant for an arm, so a
/// caller that evaluates the same arm many times keeps it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Facing {
    pub(crate) sin: f64,
    pub(crate) cos: f64,
}

/// Intermediate quantities shared by the kinematics and its Jacobian.
struct Planar {
    rho: f64,
    z: f64,
    a: f64,
    b: f64,
}

impl Arm {
    /// sin and cos of the arm's azimuth.
    pub fn facing(&self) -> Facing {
        let (sin, cos) = self.azimuth.sin_cos();
        Facing { sin, cos }
    }

    /// The arm's sines and cosines at q.
    pub fn pose(&self, q: [f64; 3]) -> Pose {
        let (s1, c1) = q[0].sin_cos();
        let (s2, c2) = q[1].sin_cos();
        let (s23, c23) = (q[1] + q[2]).sin_cos();
        Pose {
            s1,
            c1,
            s2,
            c2,
            s23,
            c23,
        }
    }

    fn planar(&self, p: &Pose) -> Planar {
        let rho = self.link1 * p.c2 + self.link2 * p.c23;
        let z = self.base_height + self.link1 * p.s2 + self.link2 * p.s23;
        Planar {
            rho,
            z,
            a: self.base_radius - rho * p.c1,
            b: -rho * p.s1,
        }
    }

    /// Forward kinematics: joint angles → (d, θ, z).
    ///
    /// ρ = L1 c2 + L2 c23, z = h0 + L1 s2 + L2 s23; in the arm's local horizontal frame the tip is at
    /// a = R_b − ρ cos q1 (towards the base), b = −ρ sin q1, so d = √(a² + b²) and θ = ψ + atan2(b, a).
    /// a > 0 in the workspace, so θ never wraps.
    pub fn tip(&self, q: [f64; 3]) -> TipCoordinates {
        let p = self.planar(&self.pose(q));
        TipCoordinates {
            d: p.a.hypot(p.b),
            theta: self.azimuth + p.b.atan2(p.a),
            z: p.z,
        }
    }

    /// Tip position in Cartesian coordinates of the common frame (centre at the origin).
    pub fn tip_cartesian(&self, q: [f64; 3]) -> Vector3<f64> {
        self.tip_cartesian_at(&self.pose(q), self.facing())
    }

    /// [`Arm::tip_cartesian`] at a pose.
    pub fn tip_cartesian_at(&self, pose: &Pose, facing: Facing) -> Vector3<f64> {
        let p = self.planar(pose);
        let (sp, cp) = (facing.sin, facing.cos);
        // local radial axis e_r = (cos ψ, sin ψ), tangential e_t = (−sin ψ, cos ψ)
        Vector3::new(p.a * cp - p.b * sp, p.a * sp + p.b * cp, p.z)
    }

    /// Analytic Jacobian ∂(d, θ, z)/∂(q1, q2, q3) (docs/control.md §4, verified against finite differences in the tests).
    pub fn jacobian(&self, q: [f64; 3]) -> Matrix3<f64> {
        let t = self.pose(q);
        let p = self.planar(&t);
        let d = p.a.hypot(p.b);
        let rb = self.base_radius;
        let d_d_q1 = rb * p.rho * t.s1 / d;
        let d_th_q1 = p.rho * (p.rho - rb * t.c1) / (d * d);
        let d_d_rho = (p.rho - rb * t.c1) / d;
        let d_th_rho = -rb * t.s1 / (d * d);
        let rho_q2 = -self.link1 * t.s2 - self.link2 * t.s23;
        let rho_q3 = -self.link2 * t.s23;
        let z_q2 = self.link1 * t.c2 + self.link2 * t.c23;
        let z_q3 = self.link2 * t.c23;
        Matrix3::new(
            d_d_q1,
            d_d_rho * rho_q2,
            d_d_rho * rho_q3,
            d_th_q1,
            d_th_rho * rho_q2,
            d_th_rho * rho_q3,
            0.0,
            z_q2,
            z_q3,
        )
    }

    /// det J_q = −(ρ/d) L1 L2 sin q3: zero when the arm is stretched (q3 = 0), and at ρ = 0 or d = 0.
    ///
    /// docs/control.md §4 writes (ρ/d) L1 L2 sin q3; expanding the determinant gives
    /// (∂ρ/∂q2 ∂z/∂q3 − ∂ρ/∂q3 ∂z/∂q2)(∂d/∂q1 ∂θ/∂ρ − ∂θ/∂q1 ∂d/∂ρ) = (L1 L2 sin q3)(−ρ/d), so the sign differs.
    /// Only |det| enters the |det T| oracle, which holds either way.
    pub fn jacobian_determinant(&self, q: [f64; 3]) -> f64 {
        let p = self.planar(&self.pose(q));
        -(p.rho / p.a.hypot(p.b)) * self.link1 * self.link2 * q[2].sin()
    }
}

#[cfg(test)]
mod tests {
    use crate::Robot;

    fn poses() -> Vec<[f64; 3]> {
        let q0 = Robot::paper(3).nominal_joints;
        vec![
            q0,
            [0.05, q0[1], q0[2]],
            [0.2, 0.3, -1.2],
            [-0.15, 0.6, -0.5],
            [0.1, -0.2, -1.8],
        ]
    }

    /// docs/control.md §6.1: the analytic Jacobian matches central differences of the forward kinematics.
    #[test]
    fn jacobian_matches_finite_differences() {
        let robot = Robot::paper(3);
        for i in 0..3 {
            let arm = robot.arm(i);
            for q in poses() {
                let j = arm.jacobian(q);
                let h = 1e-6;
                for k in 0..3 {
                    let (mut qp, mut qm) = (q, q);
                    qp[k] += h;
                    qm[k] -= h;
                    let (tp, tm) = (arm.tip(qp).to_array(), arm.tip(qm).to_array());
                    for r in 0..3 {
                        let fd = (tp[r] - tm[r]) / (2.0 * h);
                        assert!(
                            (fd - j[(r, k)]).abs() < 1e-8,
                            "arm {i} q {q:?} J[{r},{k}] = {} vs fd {fd}",
                            j[(r, k)]
                        );
                    }
                }
            }
        }
    }

    /// det J_q = (ρ/d) L1 L2 sin q3, the closed form of docs/control.md §4, and zero when the arm is stretched.
    #[test]
    fn jacobian_determinant_closed_form() {
        let arm = Robot::paper(3).arm(1);
        for q in poses() {
            let det = arm.jacobian(q).determinant();
            assert!(
                (det - arm.jacobian_determinant(q)).abs() < 1e-12 * det.abs().max(1e-3),
                "{q:?}"
            );
        }
        assert!(arm.jacobian([0.1, 0.4, 0.0]).determinant().abs() < 1e-15);
    }

    /// The cylindrical tip coordinates agree with the Cartesian tip position.
    #[test]
    fn cartesian_and_cylindrical_agree() {
        let robot = Robot::paper(3);
        for i in 0..3 {
            for q in poses() {
                let (t, p) = (robot.arm(i).tip(q), robot.arm(i).tip_cartesian(q));
                assert!((p.x.hypot(p.y) - t.d).abs() < 1e-14);
                assert!((p.x - t.d * t.theta.cos()).abs() < 1e-14);
                assert!((p.z - t.z).abs() < 1e-15);
            }
        }
    }
}
