//! A serial chain from URDF as a plant (docs/robots.md): direct-drive joints, each driven by a motor with the
//! friction of [`MotorParams`], the chain's rigid-body dynamics from its URDF inertials (`fbc_model::urdf`), the tip
//! against walls (spring–damper contact, pushing only) and an external force on the tip (the operator's hand).
//! Integrated with RK4 over `substeps` steps a period, the motor torques held over the period as a drive holds a
//! command:
//!
//!   (M(q) + diag J_m) q̈ = τ − f(q̇) − C(q, q̇) q̇ − g(q) + J_tip(q)ᵀ (F_walls + F_ext)

use crate::params::MotorParams;
use fbc_model::urdf::SerialChain;
use nalgebra::{DVector, Unit, Vector3};

/// Why a wall or a chain plant cannot be built. One line, naming the value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ChainPlantError {
    #[error("wall: {0}")]
    Wall(String),
    #[error("{0}")]
    Plant(String),
}

/// A plane the tip cannot pass without pushing back: the wall fills the half-space behind `point` against
/// `normal`. In contact the tip feels f_n = max(0, k·depth − c·v_n) along the normal, v_n the tip's speed along it
/// (outward positive): a spring–damper that pushes and never pulls, as a surface does.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Wall {
    pub point: Vector3<f64>,
    pub normal: Unit<Vector3<f64>>,
    /// \[N/m\]
    pub stiffness: f64,
    /// \[N·s/m\]
    pub damping: f64,
}

impl Wall {
    pub fn new(
        point: Vector3<f64>,
        normal: Vector3<f64>,
        stiffness: f64,
        damping: f64,
    ) -> Result<Wall, ChainPlantError> {
        if !point.iter().chain(normal.iter()).all(|v| v.is_finite()) {
            return Err(ChainPlantError::Wall(format!(
                "point {point:?} and normal {normal:?} must be finite"
            )));
        }
        if normal.norm() < 1e-9 {
            return Err(ChainPlantError::Wall("the normal is zero".into()));
        }
        if !(stiffness.is_finite() && stiffness > 0.0) {
            return Err(ChainPlantError::Wall(format!(
                "stiffness {stiffness} must be a positive number [N/m]"
            )));
        }
        if !(damping.is_finite() && damping >= 0.0) {
            return Err(ChainPlantError::Wall(format!(
                "damping {damping} must be a number at least 0 [N·s/m]"
            )));
        }
        Ok(Wall {
            point,
            normal: Unit::new_normalize(normal),
            stiffness,
            damping,
        })
    }

    /// How far `x` is inside the wall \[m\] (≤ 0 outside).
    pub fn depth(&self, x: &Vector3<f64>) -> f64 {
        -(x - self.point).dot(&self.normal)
    }

    /// The force on a tip at `x` moving at `v`.
    pub fn force(&self, x: &Vector3<f64>, v: &Vector3<f64>) -> Vector3<f64> {
        let depth = self.depth(x);
        if depth <= 0.0 {
            return Vector3::zeros();
        }
        let f = (self.stiffness * depth - self.damping * v.dot(&self.normal)).max(0.0);
        self.normal.into_inner() * f
    }

    /// The energy in the wall's spring \[J\].
    pub fn energy(&self, x: &Vector3<f64>) -> f64 {
        let d = self.depth(x).max(0.0);
        0.5 * self.stiffness * d * d
    }
}

/// One `[[wall]]` entry of a scenario or plant file, as written; unknown keys are refused.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WallSection {
    /// A point of the surface \[m\].
    pub point: [f64; 3],
    /// Out of the wall, toward free space (normalised here).
    pub normal: [f64; 3],
    /// \[N/m\]
    pub stiffness: f64,
    /// \[N·s/m\]
    #[serde(default)]
    pub damping: f64,
    /// The one robot whose tip meets it (by name); every robot's when absent.
    pub robot: Option<String>,
}

impl WallSection {
    pub fn into_wall(&self) -> Result<Wall, ChainPlantError> {
        Wall::new(
            Vector3::from(self.point),
            Vector3::from(self.normal),
            self.stiffness,
            self.damping,
        )
    }
}

/// One serial chain, direct drive: motor k turns joint k.
#[derive(Debug, Clone)]
pub struct ChainPlant {
    chain: SerialChain,
    motors: Vec<MotorParams>,
    gravity: Vector3<f64>,
    walls: Vec<Wall>,
    substeps: usize,
    q: DVector<f64>,
    qd: DVector<f64>,
    /// The external force on the tip \[N\], in the world (the operator's hand); held until changed.
    pub tip_force: Vector3<f64>,
}

impl ChainPlant {
    /// The chain at rest at `q0`, one motor per joint, `substeps` RK4 steps per period.
    pub fn new(
        chain: SerialChain,
        motors: Vec<MotorParams>,
        gravity: Vector3<f64>,
        walls: Vec<Wall>,
        q0: &[f64],
        substeps: usize,
    ) -> Result<ChainPlant, ChainPlantError> {
        let n = chain.dof();
        if motors.len() != n || q0.len() != n {
            return Err(ChainPlantError::Plant(format!(
                "chain `{}` has {n} joints: it needs {n} motors and {n} start angles, not {} and {}",
                chain.name,
                motors.len(),
                q0.len()
            )));
        }
        if let Some(k) = motors
            .iter()
            .position(|m| !(m.inertia.is_finite() && m.inertia > 0.0))
        {
            // a rotor keeps M(q) + J_m positive definite at every pose, whatever the links' inertials
            return Err(ChainPlantError::Plant(format!(
                "motor {k} of chain `{}`: rotor inertia {} must be positive",
                chain.name, motors[k].inertia
            )));
        }
        if !q0.iter().chain(gravity.iter()).all(|v| v.is_finite()) || substeps == 0 {
            return Err(ChainPlantError::Plant(
                "the start angles and gravity must be finite, and substeps at least 1".into(),
            ));
        }
        Ok(ChainPlant {
            chain,
            motors,
            gravity,
            walls,
            substeps,
            q: DVector::from_column_slice(q0),
            qd: DVector::zeros(n),
            tip_force: Vector3::zeros(),
        })
    }

    pub fn chain(&self) -> &SerialChain {
        &self.chain
    }

    /// Puts another wall in the tip's way (a scenario's).
    pub fn add_wall(&mut self, wall: Wall) {
        self.walls.push(wall);
    }

    /// Joint angles \[rad\] (the motors' angles: direct drive).
    pub fn q(&self) -> &DVector<f64> {
        &self.q
    }

    pub fn qd(&self) -> &DVector<f64> {
        &self.qd
    }

    pub fn set_state(&mut self, q: &[f64], qd: &[f64]) {
        self.q.copy_from_slice(q);
        self.qd.copy_from_slice(qd);
    }

    pub fn tip_position(&self) -> Vector3<f64> {
        self.chain.tip_position(&self.q)
    }

    /// The walls' force on the tip now \[N\].
    pub fn contact_force(&self) -> Vector3<f64> {
        self.wall_force(&self.q, &self.qd)
    }

    fn wall_force(&self, q: &DVector<f64>, qd: &DVector<f64>) -> Vector3<f64> {
        if self.walls.is_empty() {
            return Vector3::zeros();
        }
        let x = self.chain.tip_position(q);
        let v = self.chain.tip_jacobian(q) * qd;
        self.walls.iter().map(|w| w.force(&x, &v)).sum()
    }

    fn accel(&self, q: &DVector<f64>, qd: &DVector<f64>, tau: &DVector<f64>) -> DVector<f64> {
        let mut m = self.chain.mass_matrix(q);
        let bias = self
            .chain
            .inverse_dynamics(q, qd, &DVector::zeros(q.len()), &self.gravity);
        let jac = self.chain.tip_jacobian(q);
        let f_tip = self.wall_force(q, qd) + self.tip_force;
        let mut rhs = tau - bias + jac.transpose() * f_tip;
        for (k, motor) in self.motors.iter().enumerate() {
            m[(k, k)] += motor.inertia;
            rhs[k] -= motor.friction(qd[k]);
        }
        m.cholesky()
            .expect("M(q) + J_m is positive definite: every rotor inertia is positive (ChainPlant::new)")
            .solve(&rhs)
    }

    /// One control period of `dt` under the motor torques `tau` \[N·m\], each clamped at its drive's `tau_max`.
    pub fn step(&mut self, tau: &[f64], dt: f64) {
        let tau = DVector::from_iterator(
            tau.len(),
            tau.iter()
                .zip(&self.motors)
                .map(|(t, m)| t.clamp(-m.tau_max, m.tau_max)),
        );
        let h = dt / self.substeps as f64;
        for _ in 0..self.substeps {
            let (q, qd) = (&self.q, &self.qd);
            let a1 = self.accel(q, qd, &tau);
            let v2 = qd + &a1 * (h / 2.0);
            let a2 = self.accel(&(q + qd * (h / 2.0)), &v2, &tau);
            let v3 = qd + &a2 * (h / 2.0);
            let a3 = self.accel(&(q + &v2 * (h / 2.0)), &v3, &tau);
            let v4 = qd + &a3 * h;
            let a4 = self.accel(&(q + &v3 * h), &v4, &tau);
            let dq = (qd + &v2 * 2.0 + &v3 * 2.0 + &v4) * (h / 6.0);
            let dqd = (a1 + a2 * 2.0 + a3 * 2.0 + a4) * (h / 6.0);
            self.q += dq;
            self.qd += dqd;
        }
    }

    /// Kinetic (links and rotors) plus potential plus the walls' spring energy \[J\]: what friction, wall damping,
    /// the motors and the external force change, and nothing else.
    pub fn energy(&self) -> f64 {
        let rotors: f64 = self
            .motors
            .iter()
            .zip(self.qd.iter())
            .map(|(m, w)| 0.5 * m.inertia * w * w)
            .sum();
        let x = self.tip_position();
        self.chain.kinetic_energy(&self.q, &self.qd)
            + rotors
            + self.chain.potential_energy(&self.q, &self.gravity)
            + self.walls.iter().map(|w| w.energy(&x)).sum::<f64>()
    }
}
