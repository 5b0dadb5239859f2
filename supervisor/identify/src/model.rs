//! What is identified, and the linear model the fit solves (docs/calibration.md, "The model").
//!
//! Over the period that ends at cycle n, motor m of joint k (sign s = +1 for the first motor of the pair, −1 for
//! the second) obeys, with the torque τ_{n−1} held:
//!
//!   J_m a_n = τ_{n−1} − F_c,m sat(ω/ε) − B_m ω − s/(2N) · h_k(q, q̇, q̈),   h = M_q q̈ + C_q q̇ + g_q,
//!
//! a_n the speed change over the period divided by its length. The kernel's DOB forms e_n = τ_{n−1} − J_n a_n, so
//!
//!   e_n = (J_m − J_n) a_n + F_c,m sat(ω/ε) + B_m ω + s/(2N) · Σ_p μ_p h_k,p
//!
//! with h linear in the masses μ = (link1, link2, tip, yaw inertia): h_p is the dynamics with a unit mass at p and
//! the others zero. Every coefficient is a parameter of the role's model, and the equation is linear in all of
//! them. The velocity-dependent terms are evaluated at the period's midpoint.

use fbc_model::{LinkMasses, Robot};
use serde::{Deserialize, Serialize};

/// The role's nominal model as the fit needs it: the geometry, the DOB the recording ran with, and the values the
/// identified ones are compared with.
#[derive(Debug, Clone, PartialEq)]
pub struct NominalModel {
    pub robot: Robot,
    pub masses: LinkMasses,
    /// J_n per motor: the DOB's nominal inertia in the recording [kg·m²].
    pub inertia: Vec<f64>,
    pub coulomb: Vec<f64>,
    pub viscous: Vec<f64>,
    /// ε of sat(ω/ε) [rad/s].
    pub friction_epsilon: f64,
    /// g_dis [rad/s].
    pub dob_cutoff: f64,
    /// T_s \[s\].
    pub sample_period_s: f64,
}

impl NominalModel {
    pub fn motors(&self) -> usize {
        self.robot.motors()
    }

    /// The DOB's low-pass coefficient, exactly as the plan derives it.
    pub fn dob_alpha(&self) -> f64 {
        fbc_contract::low_pass_alpha(self.dob_cutoff, self.sample_period_s)
    }
}

/// The four mass parameters, in the order of the parameter vector.
pub const MASSES: [MassParameter; 4] = [
    MassParameter::Link1,
    MassParameter::Link2,
    MassParameter::Tip,
    MassParameter::YawInertia,
];

/// One of the masses of every arm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MassParameter {
    Link1,
    Link2,
    Tip,
    YawInertia,
}

impl MassParameter {
    /// The key in the role's `[robot]` section.
    pub fn key(self) -> &'static str {
        match self {
            MassParameter::Link1 => "link1_mass",
            MassParameter::Link2 => "link2_mass",
            MassParameter::Tip => "tip_mass",
            MassParameter::YawInertia => "yaw_inertia",
        }
    }

    pub fn unit(self) -> &'static str {
        match self {
            MassParameter::YawInertia => "kg·m²",
            _ => "kg",
        }
    }

    fn of(self, m: &LinkMasses) -> f64 {
        match self {
            MassParameter::Link1 => m.link1,
            MassParameter::Link2 => m.link2,
            MassParameter::Tip => m.tip,
            MassParameter::YawInertia => m.yaw_inertia,
        }
    }

    /// The unit mass at this place (and gravity `g`), every other mass zero.
    fn unit_masses(self, g: f64) -> LinkMasses {
        let mut m = LinkMasses {
            link1: 0.0,
            link2: 0.0,
            tip: 0.0,
            yaw_inertia: 0.0,
            gravity: g,
        };
        match self {
            MassParameter::Link1 => m.link1 = 1.0,
            MassParameter::Link2 => m.link2 = 1.0,
            MassParameter::Tip => m.tip = 1.0,
            MassParameter::YawInertia => m.yaw_inertia = 1.0,
        }
        m
    }
}

/// One parameter of the model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Parameter {
    Inertia { motor: usize },
    Coulomb { motor: usize },
    Viscous { motor: usize },
    Mass { mass: MassParameter },
}

/// Parameters per motor in the vector: inertia, Coulomb, viscous.
pub const PER_MOTOR: usize = 3;

/// The parameter vector: per motor (J, F_c, B), then the four masses.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    pub motors: usize,
}

impl Layout {
    pub fn len(&self) -> usize {
        PER_MOTOR * self.motors + MASSES.len()
    }

    pub fn is_empty(&self) -> bool {
        false
    }

    pub fn parameter(&self, index: usize) -> Parameter {
        if index < PER_MOTOR * self.motors {
            let motor = index / PER_MOTOR;
            match index % PER_MOTOR {
                0 => Parameter::Inertia { motor },
                1 => Parameter::Coulomb { motor },
                _ => Parameter::Viscous { motor },
            }
        } else {
            Parameter::Mass {
                mass: MASSES[index - PER_MOTOR * self.motors],
            }
        }
    }

    pub fn parameters(&self) -> impl Iterator<Item = Parameter> + '_ {
        (0..self.len()).map(|i| self.parameter(i))
    }

    /// Index of the first mass parameter.
    pub fn masses_at(&self) -> usize {
        PER_MOTOR * self.motors
    }
}

impl Parameter {
    /// The role key it is written to, with the motor's index where it has one: `motors.inertia[3]`.
    pub fn name(&self) -> String {
        match *self {
            Parameter::Inertia { motor } => format!("motors.inertia[{motor}]"),
            Parameter::Coulomb { motor } => format!("motors.coulomb[{motor}]"),
            Parameter::Viscous { motor } => format!("motors.viscous[{motor}]"),
            Parameter::Mass { mass } => format!("robot.{}", mass.key()),
        }
    }

    pub fn unit(&self) -> &'static str {
        match self {
            Parameter::Inertia { .. } => "kg·m²",
            Parameter::Coulomb { .. } => "N·m",
            Parameter::Viscous { .. } => "N·m·s/rad",
            Parameter::Mass { mass } => mass.unit(),
        }
    }

    /// The role's value.
    pub fn nominal(&self, n: &NominalModel) -> f64 {
        match *self {
            Parameter::Inertia { motor } => n.inertia[motor],
            Parameter::Coulomb { motor } => n.coulomb[motor],
            Parameter::Viscous { motor } => n.viscous[motor],
            Parameter::Mass { mass } => mass.of(&n.masses),
        }
    }

    /// What the DOB already subtracts of this term: J_n for the inertia, nothing for the others.
    fn in_observer(&self, n: &NominalModel) -> f64 {
        match *self {
            Parameter::Inertia { motor } => n.inertia[motor],
            _ => 0.0,
        }
    }

    /// The magnitude a change of this parameter is measured against: its nominal value, or where the role has 0,
    /// a hundredth of what would matter to the machine (so that "relative" stays defined). The fit works in
    /// these units, so a standard error of 0.01 is 1 % of the parameter.
    pub fn scale(&self, n: &NominalModel) -> f64 {
        let v = self.nominal(n).abs();
        if v > 0.0 {
            return v;
        }
        match self {
            // never: the role refuses J_n ≤ 0
            Parameter::Inertia { .. } => 1e-6,
            Parameter::Coulomb { .. } => 1e-4,
            Parameter::Viscous { .. } => 1e-6,
            Parameter::Mass {
                mass: MassParameter::YawInertia,
            } => 1e-5,
            Parameter::Mass { .. } => 1e-3,
        }
    }
}

/// The regressors of one period for every motor, before the DOB's filter: per motor its own three (a, sat(ω/ε),
/// ω), and the four mass columns s/(2N) h_k,p.
#[derive(Debug, Clone, PartialEq)]
pub struct Regressors {
    pub local: Vec<[f64; PER_MOTOR]>,
    pub masses: Vec<[f64; 4]>,
}

impl Regressors {
    pub fn zeros(motors: usize) -> Self {
        Regressors {
            local: vec![[0.0; PER_MOTOR]; motors],
            masses: vec![[0.0; 4]; motors],
        }
    }
}

/// The regressors of the period from the state (θ0, ω0) to (θ1, ω1), `dt` long, into `out`.
pub fn regressors(
    n: &NominalModel,
    theta0: &[f64],
    omega0: &[f64],
    theta1: &[f64],
    omega1: &[f64],
    dt: f64,
    out: &mut Regressors,
) {
    let robot = &n.robot;
    let motors = robot.motors();
    let inv_eps = 1.0 / n.friction_epsilon;
    let inv_dt = 1.0 / dt;
    for m in 0..motors {
        let w = 0.5 * (omega0[m] + omega1[m]);
        out.local[m] = [
            (omega1[m] - omega0[m]) * inv_dt,
            (w * inv_eps).clamp(-1.0, 1.0),
            w,
        ];
    }
    let g2n = 2.0 * robot.gear_ratio;
    let mut mid = [0.0; 6];
    for arm in 0..robot.arms {
        let a = robot.arm(arm);
        let joints = |th: &[f64]| robot.joint_angles(th, arm);
        let (q0, q1) = (joints(theta0), joints(theta1));
        let (qd0, qd1) = (joints(omega0), joints(omega1));
        let mut q = [0.0; 3];
        let mut qd = [0.0; 3];
        let mut qdd = [0.0; 3];
        for k in 0..3 {
            q[k] = 0.5 * (q0[k] + q1[k]);
            qd[k] = 0.5 * (qd0[k] + qd1[k]);
            qdd[k] = (qd1[k] - qd0[k]) * inv_dt;
        }
        let qdd = nalgebra::Vector3::from(qdd);
        for (p, mass) in MASSES.iter().enumerate() {
            let d = a.dynamics(&mass.unit_masses(n.masses.gravity), q, qd);
            let h = d.mass_matrix * qdd + d.velocity_product + d.gravity;
            for k in 0..3 {
                mid[2 * k] = h[k] / g2n;
                mid[2 * k + 1] = -h[k] / g2n;
            }
            for (c, v) in mid.iter().enumerate() {
                out.masses[6 * arm + c][p] = *v;
            }
        }
    }
}

/// The offset and the scaled columns of parameter `p` for motor `m`'s row: e = Σ_p x_p (nominal_p − observer_p)
/// + Σ_p x_p scale_p δ_p, δ_p the relative change the fit solves for.
pub(crate) fn nominal_part(n: &NominalModel, layout: &Layout) -> (Vec<f64>, Vec<f64>) {
    let offsets = layout
        .parameters()
        .map(|p| p.nominal(n) - p.in_observer(n))
        .collect();
    let scales = layout.parameters().map(|p| p.scale(n)).collect();
    (offsets, scales)
}
