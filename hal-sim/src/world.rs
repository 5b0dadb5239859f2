//! The simulated world of a plant file, whatever its machine: the paper's arms with the object ([`Plant`]), or
//! robots from URDF with the walls ([`ChainPlant`] each). The in-process runner and the hal-sim process drive a
//! `World`, so both run the same plant for either kind, through the same calls.

use crate::chain::ChainPlant;
use crate::operator::Hand;
use crate::params::{Integrator, PlantParams};
use crate::plant::{Noise, Plant, sense};
use fbc_contract::MotorState;
use fbc_model::Machine;
use nalgebra::Vector3;

/// Why a world cannot be built from a plant.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WorldError {
    #[error("the plant has {plant} motors and this build runs {built}")]
    Motors { plant: usize, built: usize },
    #[error("{0}")]
    Chain(String),
}

/// Robots from URDF, each a direct-drive chain, their motors one after another.
pub struct Chains<const M: usize> {
    robots: Vec<ChainPlant>,
    /// Each robot's first motor.
    offsets: Vec<usize>,
    /// Each tip's start, where a hand's path begins.
    starts: Vec<Vector3<f64>>,
    hands: Vec<Hand>,
    params: PlantParams,
    dt: f64,
    tick: u64,
    measured: MotorState<M>,
    noise: Noise,
    /// Per robot, |the walls' force on its tip| \[N\] after the last step.
    normal: Vec<f64>,
    /// Per robot, the walls' force on its tip and the operator's (pushes and hands) \[N\].
    contact: Vec<Vector3<f64>>,
    operator: Vec<Vector3<f64>>,
}

/// The plant of either kind.
pub enum World<const M: usize> {
    Arms(Box<Plant<M>>),
    Chains(Box<Chains<M>>),
}

impl<const M: usize> World<M> {
    /// The world of `params` at rest in its start pose (the paper's sum motors at `sum_speed`), stepped every
    /// `dt`.
    pub fn new(params: PlantParams, dt: f64, sum_speed: f64) -> Result<World<M>, WorldError> {
        let motors = params.machine.motors();
        if motors != M {
            return Err(WorldError::Motors {
                plant: motors,
                built: M,
            });
        }
        let Machine::Urdf(robots) = &params.machine else {
            return Ok(World::Arms(Box::new(Plant::new(params, dt, sum_speed))));
        };
        let mut plants = Vec::with_capacity(robots.len());
        let mut offsets = Vec::with_capacity(robots.len());
        let mut next = 0;
        for r in robots {
            let p = ChainPlant::new(
                r.chain.clone(),
                vec![params.motors; r.chain.dof()],
                fbc_model::machine::URDF_GRAVITY,
                Vec::new(),
                &r.start,
                match params.integrator {
                    Integrator::Rk4 { substeps } => substeps,
                    // refused for URDF robots when a plant file is read; here for plants built in code
                    Integrator::Dopri5 { .. } => {
                        return Err(WorldError::Chain(
                            "robots from URDF integrate with RK4, not dopri5".into(),
                        ));
                    }
                },
            )
            .map_err(|e| WorldError::Chain(e.to_string()))?;
            offsets.push(next);
            next += r.chain.dof();
            plants.push(p);
        }
        let n = plants.len();
        let mut world = Chains {
            starts: plants.iter().map(ChainPlant::tip_position).collect(),
            robots: plants,
            offsets,
            hands: Vec::new(),
            noise: Noise::new(params.sensors.seed),
            params,
            dt,
            tick: 0,
            measured: MotorState::<M>::zeroed(),
            normal: vec![0.0; n],
            contact: vec![Vector3::zeros(); n],
            operator: vec![Vector3::zeros(); n],
        };
        world.measure();
        let walls = world.params.walls.clone();
        let mut world = World::Chains(Box::new(world));
        // the plant's walls go where a scenario's do
        for (wall, robot) in walls {
            world.add_wall(wall, robot);
        }
        Ok(world)
    }

    pub fn machine(&self) -> &Machine {
        match self {
            World::Arms(p) => &p.params().machine,
            World::Chains(c) => &c.params.machine,
        }
    }

    pub fn params(&self) -> &PlantParams {
        match self {
            World::Arms(p) => p.params(),
            World::Chains(c) => &c.params,
        }
    }

    /// What the drives report now.
    pub fn state(&self) -> MotorState<M> {
        match self {
            World::Arms(p) => p.state(),
            World::Chains(c) => c.measured,
        }
    }

    /// Per robot, the magnitude of the contact force on its tip \[N\]: the object's normal force on a paper arm's
    /// pad, the walls' force on a URDF robot's tip.
    pub fn normal_forces(&self) -> &[f64] {
        match self {
            World::Arms(p) => &p.truth().normal_force,
            World::Chains(c) => &c.normal,
        }
    }

    /// The paper plant, for what only it has (the object's truth).
    pub fn arms(&self) -> Option<&Plant<M>> {
        match self {
            World::Arms(p) => Some(p),
            World::Chains(_) => None,
        }
    }

    /// The URDF robots' world.
    pub fn chains(&self) -> Option<&Chains<M>> {
        match self {
            World::Arms(_) => None,
            World::Chains(c) => Some(c),
        }
    }

    /// The operator's push on robot `arm`'s tip, held until changed.
    pub fn set_operator_force(&mut self, arm: usize, force: Vector3<f64>) {
        match self {
            World::Arms(p) => p.set_operator_force(arm, force),
            World::Chains(c) => {
                if let Some(f) = c.operator.get_mut(arm) {
                    *f = force;
                }
            }
        }
    }

    /// Hands on the URDF robots' tips (ignored on the paper's arms, which scenarios refuse them for).
    pub fn set_hands(&mut self, hands: Vec<Hand>) {
        if let World::Chains(c) = self {
            c.hands = hands;
        }
    }

    /// Puts a wall in the world for robot `robot`'s tip, or every robot's (`None`); ignored on the paper's arms,
    /// which scenarios refuse walls for.
    pub fn add_wall(&mut self, wall: crate::chain::Wall, robot: Option<usize>) {
        if let World::Chains(c) = self {
            for (i, r) in c.robots.iter_mut().enumerate() {
                if robot.is_none_or(|j| j == i) {
                    r.add_wall(wall);
                }
            }
        }
    }

    /// Inserts the paper's object (nothing on robots from URDF, which scenarios refuse it for).
    pub fn insert_object(&mut self, release_s: f64) {
        if let World::Arms(p) = self {
            p.insert_object(release_s);
        }
    }

    /// The steps the paper's arms' integrator has taken so far (`None` for robots from URDF, which take RK4's
    /// fixed steps).
    pub fn integrator_steps(&self) -> Option<crate::plant::IntegratorSteps> {
        match self {
            World::Arms(p) => Some(p.integrator_steps()),
            World::Chains(_) => None,
        }
    }

    /// Advances one control period under `tau`, held.
    pub fn step(&mut self, tau: &[f64; M]) {
        match self {
            World::Arms(p) => p.step(tau),
            World::Chains(c) => c.step(tau),
        }
    }
}

impl<const M: usize> Chains<M> {
    pub fn robots(&self) -> &[ChainPlant] {
        &self.robots
    }

    /// Robot `i`'s tip where it started \[m\].
    pub fn start(&self, i: usize) -> Vector3<f64> {
        self.starts[i]
    }

    /// The walls' force on robot `i`'s tip after the last step \[N\].
    pub fn contact_force(&self, i: usize) -> Vector3<f64> {
        self.contact[i]
    }

    /// The operator's force on robot `i`'s tip now, which the coming step applies (pushes and hands) \[N\].
    pub fn operator_force(&self, i: usize) -> Vector3<f64> {
        let t = self.tick as f64 * self.dt;
        let r = &self.robots[i];
        let x = r.tip_position();
        let v = r.chain().tip_jacobian(r.q()) * r.qd();
        self.hands
            .iter()
            .filter(|h| h.robot == i)
            .fold(self.operator[i], |f, h| {
                f + h.force(t, &self.starts[i], &x, &v)
            })
    }

    fn step(&mut self, tau: &[f64; M]) {
        let tmax = self.params.motors.tau_max;
        for i in 0..self.robots.len() {
            let f = self.operator_force(i);
            let (m0, n) = (self.offsets[i], self.robots[i].chain().dof());
            let t: Vec<f64> = tau[m0..m0 + n]
                .iter()
                .map(|&x| {
                    if x.is_finite() {
                        x.clamp(-tmax, tmax)
                    } else {
                        0.0
                    }
                })
                .collect();
            let r = &mut self.robots[i];
            r.tip_force = f;
            r.step(&t, self.dt);
        }
        self.tick += 1;
        for i in 0..self.robots.len() {
            self.contact[i] = self.robots[i].contact_force();
            self.normal[i] = self.contact[i].norm();
        }
        self.measure();
    }

    fn measure(&mut self) {
        let s = &mut self.measured;
        s.tick = self.tick;
        s.stamp_ns = (self.tick as f64 * self.dt * 1e9).round() as u64;
        for (r, &m0) in self.robots.iter().zip(&self.offsets) {
            for k in 0..r.chain().dof() {
                s.theta[m0 + k] = r.q()[k];
                s.omega[m0 + k] = r.qd()[k];
            }
        }
        sense(&self.params.sensors, &mut self.noise, s);
    }
}
