//! Link dynamics of one arm from point masses (docs/control.md §3): the joint-space mass matrix M_q(q), the Coriolis and
//! centrifugal torque C_q(q, q̇) q̇, gravity g_q(q), and the Cartesian tip Jacobian. The plant integrates them
//! with its own (true) parameters; the supervisor evaluates gravity with the role's nominal ones, to remove it from
//! the reaction-force observer.
//!
//! Each point sits at planar radius ρ_p = a c2 + b c23 from the yaw axis and height z_p = h0 + a s2 + b s23 in the
//! arm's vertical plane, P = base + ρ_p w(q1) + z_p ẑ, with w the arm's horizontal direction (|w| = 1, w' ⊥ w,
//! w'' = −w). Then J_p = [ρ_p w', ∂ρ_p/∂q2 w + ∂z_p/∂q2 ẑ, ∂ρ_p/∂q3 w + ∂z_p/∂q3 ẑ], M_q = Σ m J_pᵀ J_p + I_yaw
//! e1 e1ᵀ, and, since the dynamics of point masses is Σ m J_pᵀ (J_p q̈ + J̇_p q̇), C_q q̇ = Σ m J_pᵀ (J̇_p q̇): all
//! in closed form, no finite differences.

use super::arm::{Arm, Facing, Pose};
use nalgebra::{Matrix3, Vector3};

/// Masses of one arm (docs/control.md §3: link 1 0.3 kg, link 2 0.2 kg at their centres, 0.05 kg at the tip, base yaw
/// inertia 1e-3 kg·m²).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkMasses {
    /// Mass of the upper link, at its centre \[kg\].
    pub link1: f64,
    /// Mass of the forearm, at its centre \[kg\].
    pub link2: f64,
    /// Mass at the tip \[kg\].
    pub tip: f64,
    /// Inertia of the base about the yaw axis [kg·m²].
    pub yaw_inertia: f64,
    /// Gravitational acceleration [m/s²]; 0 switches gravity off.
    pub gravity: f64,
}

impl LinkMasses {
    /// docs/control.md §3's values with gravity on.
    pub fn paper() -> Self {
        LinkMasses {
            link1: 0.3,
            link2: 0.2,
            tip: 0.05,
            yaw_inertia: 1e-3,
            gravity: 9.81,
        }
    }
}

/// Everything the dynamics needs at one (q, q̇).
#[derive(Debug, Clone, Copy)]
pub struct ArmDynamics {
    /// M_q(q).
    pub mass_matrix: Matrix3<f64>,
    /// C_q(q, q̇) q̇.
    pub velocity_product: Vector3<f64>,
    /// g_q(q) = ∂V/∂q: the joint torque that holds the arm against gravity.
    pub gravity: Vector3<f64>,
}

impl Arm {
    /// The arm's point masses as (mass, a, b): ρ_p = a c2 + b c23, z_p = h0 + a s2 + b s23.
    pub fn point_masses(&self, m: &LinkMasses) -> [(f64, f64, f64); 3] {
        [
            (m.link1, self.link1 / 2.0, 0.0),
            (m.link2, self.link1, self.link2 / 2.0),
            (m.tip, self.link1, self.link2),
        ]
    }

    /// The arm's horizontal unit direction w(q1) and its derivative w'(q1), in the common frame.
    fn horizontal(pose: &Pose, facing: Facing) -> (Vector3<f64>, Vector3<f64>) {
        let (sp, cp) = (facing.sin, facing.cos);
        let (er, et) = (Vector3::new(cp, sp, 0.0), Vector3::new(-sp, cp, 0.0));
        let (s1, c1) = (pose.s1, pose.c1);
        (-c1 * er - s1 * et, s1 * er - c1 * et)
    }

    /// ∂p_tip/∂q in Cartesian coordinates of the common frame: joint torques from a tip force are J_cᵀ F.
    pub fn tip_jacobian_cartesian(&self, q: [f64; 3]) -> Matrix3<f64> {
        self.tip_jacobian_cartesian_at(&self.pose(q), self.facing())
    }

    /// [`Arm::tip_jacobian_cartesian`] at a pose.
    pub fn tip_jacobian_cartesian_at(&self, pose: &Pose, facing: Facing) -> Matrix3<f64> {
        let (w, wp) = Self::horizontal(pose, facing);
        let (s2, c2) = (pose.s2, pose.c2);
        let (s23, c23) = (pose.s23, pose.c23);
        let rho = self.link1 * c2 + self.link2 * c23;
        let (r2, r3) = (-self.link1 * s2 - self.link2 * s23, -self.link2 * s23);
        let (z2, z3) = (self.link1 * c2 + self.link2 * c23, self.link2 * c23);
        let ez = Vector3::z();
        Matrix3::from_columns(&[rho * wp, r2 * w + z2 * ez, r3 * w + z3 * ez])
    }

    /// Tip velocity in Cartesian coordinates, at a pose.
    pub fn tip_velocity_cartesian_at(
        &self,
        pose: &Pose,
        facing: Facing,
        qd: [f64; 3],
    ) -> Vector3<f64> {
        self.tip_jacobian_cartesian_at(pose, facing) * Vector3::from(qd)
    }

    /// Mass matrix, velocity product and gravity of the links at (q, q̇).
    pub fn dynamics(&self, masses: &LinkMasses, q: [f64; 3], qd: [f64; 3]) -> ArmDynamics {
        self.dynamics_at(masses, &self.pose(q), qd)
    }

    /// [`Arm::dynamics`] at a pose.
    pub fn dynamics_at(&self, masses: &LinkMasses, pose: &Pose, qd: [f64; 3]) -> ArmDynamics {
        let (s2, c2) = (pose.s2, pose.c2);
        let (s23, c23) = (pose.s23, pose.c23);
        let (w2, w23) = (qd[1], qd[1] + qd[2]);
        let mut mm = Matrix3::zeros();
        let mut cq = Vector3::zeros();
        let mut g = Vector3::zeros();
        mm[(0, 0)] = masses.yaw_inertia;
        for (m, a, b) in self.point_masses(masses) {
            let rho = a * c2 + b * c23;
            let (r2, r3) = (-a * s2 - b * s23, -b * s23);
            let (z2, z3) = (a * c2 + b * c23, b * c23);
            mm[(0, 0)] += m * rho * rho;
            mm[(1, 1)] += m * (r2 * r2 + z2 * z2);
            mm[(1, 2)] += m * (r2 * r3 + z2 * z3);
            mm[(2, 2)] += m * (r3 * r3 + z3 * z3);
            // acceleration of the point at q̈ = 0, split along w', w and ẑ
            let rho_dot = r2 * qd[1] + r3 * qd[2];
            let rho_dd = -a * c2 * w2 * w2 - b * c23 * w23 * w23;
            let z_dd = -a * s2 * w2 * w2 - b * s23 * w23 * w23;
            let along_wp = 2.0 * rho_dot * qd[0];
            let along_w = rho_dd - rho * qd[0] * qd[0];
            cq[0] += m * rho * along_wp;
            cq[1] += m * (r2 * along_w + z2 * z_dd);
            cq[2] += m * (r3 * along_w + z3 * z_dd);
            g[1] += m * masses.gravity * z2;
            g[2] += m * masses.gravity * z3;
        }
        mm[(2, 1)] = mm[(1, 2)];
        ArmDynamics {
            mass_matrix: mm,
            velocity_product: cq,
            gravity: g,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Robot;

    fn kinetic(arm: &Arm, m: &LinkMasses, q: [f64; 3], qd: [f64; 3]) -> f64 {
        let v = Vector3::from(qd);
        0.5 * (v.transpose() * arm.dynamics(m, q, qd).mass_matrix * v)[0]
    }

    fn potential(arm: &Arm, m: &LinkMasses, q: [f64; 3]) -> f64 {
        arm.point_masses(m)
            .iter()
            .map(|&(mass, a, b)| {
                mass * m.gravity * (arm.base_height + a * q[1].sin() + b * (q[1] + q[2]).sin())
            })
            .sum()
    }

    /// The tip Jacobian is the derivative of the tip position.
    #[test]
    fn tip_jacobian_matches_finite_differences() {
        let arm = Robot::paper(3).arm(2);
        let q = [0.1, 0.5, -1.0];
        let j = arm.tip_jacobian_cartesian(q);
        for k in 0..3 {
            let (mut qp, mut qm) = (q, q);
            qp[k] += 1e-6;
            qm[k] -= 1e-6;
            let fd = (arm.tip_cartesian(qp) - arm.tip_cartesian(qm)) / 2e-6;
            assert!((fd - j.column(k)).norm() < 1e-8, "column {k}");
        }
    }

    /// Gravity is ∂V/∂q, and C q̇ is the Lagrangian's velocity term: d/dt(∂T/∂q̇) − ∂T/∂q at q̈ = 0, i.e.
    /// Ṁ q̇ − ½ ∂(q̇ᵀ M q̇)/∂q, here by finite differences of the closed-form M.
    #[test]
    fn gravity_and_coriolis_match_the_lagrangian() {
        let arm = Robot::paper(3).arm(1);
        let m = LinkMasses::paper();
        let q = [0.2, 0.4, -0.9];
        let qd = [0.7, -1.1, 1.9];
        let dy = arm.dynamics(&m, q, qd);
        let h = 1e-6;
        let mut mdot = Matrix3::zeros();
        for k in 0..3 {
            let (mut qp, mut qm) = (q, q);
            qp[k] += h;
            qm[k] -= h;
            assert!(
                ((potential(&arm, &m, qp) - potential(&arm, &m, qm)) / (2.0 * h) - dy.gravity[k])
                    .abs()
                    < 1e-7
            );
            mdot += (arm.dynamics(&m, qp, qd).mass_matrix - arm.dynamics(&m, qm, qd).mass_matrix)
                / (2.0 * h)
                * qd[k];
        }
        let v = Vector3::from(qd);
        let mut grad_t = Vector3::zeros();
        for k in 0..3 {
            let (mut qp, mut qm) = (q, q);
            qp[k] += h;
            qm[k] -= h;
            grad_t[k] = (kinetic(&arm, &m, qp, qd) - kinetic(&arm, &m, qm, qd)) / (2.0 * h);
        }
        let lagrange = mdot * v - grad_t;
        assert!(
            (lagrange - dy.velocity_product).norm() < 1e-7,
            "{lagrange} vs {}",
            dy.velocity_product
        );
        assert!(
            dy.mass_matrix.cholesky().is_some(),
            "M_q is positive definite"
        );
    }
}
