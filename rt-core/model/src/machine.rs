//! The machine a role or plant file describes: the paper's arms (the built-in kind, `[robot]`) or robots from URDF
//! (`[[robot]]`, docs/robots.md). Everything the plan builder, the limits and the recordings need from the
//! machine comes through here, so a role's functions, its plans and the kernel are the same for both kinds.
//!
//! x_a, the arm coordinates (eq. 1's domain), is the robots' coordinates one after another:
//! - a paper arm: (s1, s2, s3, d, θ, z), eqs. 19–22 ([`crate::arm_coordinate_index`]);
//! - a URDF robot with a direct drive: (x, y, z, q1, q2, q3), the tip in the world then the joints; with a twin
//!   drive the pairs' sums (s1, s2, s3) first.
//!
//! A URDF robot has more coordinates than motors: fT_a is then wider than it is tall, and fT_r = fT_a · aT_r
//! (eq. 7, aT_r = ∂x_a/∂θ, one block per robot) is still square. A function may be written on any of them.

use crate::transforms::{arm_to_motor_transform, cooperative_jacobian, times_block_diagonal};
use crate::urdf::{Drive, UrdfRobot};
use crate::{ArmAxis, ArmName, LinkMasses, Robot, arm_coordinate_index};
use nalgebra::{DMatrix, Matrix6, Vector3};

/// Gravity for URDF robots, in the world frame: 9.81 m/s² down the world's z (URDF has no gravity of its own).
pub const URDF_GRAVITY: Vector3<f64> = Vector3::new(0.0, 0.0, -9.81);

/// One coordinate of one robot, as role files name it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Axis {
    /// Sum s_k of twin pair k ∈ {0, 1, 2}: `s(X,k+1)`.
    Sum(usize),
    /// A paper arm's tip distance from the centre axis: `d(X)`.
    D,
    /// A paper arm's tip azimuth: `th(X)`.
    Theta,
    /// A URDF robot's tip x in the world: `x(R)`.
    X,
    /// A URDF robot's tip y in the world: `y(R)`.
    Y,
    /// The tip's height: `z(X)`.
    Z,
    /// Joint k ∈ {0, 1, 2}: `q(R,k+1)`.
    Joint(usize),
}

/// The machine: what motors there are and how they move the robots' coordinates.
#[derive(Debug, Clone, PartialEq)]
pub enum Machine {
    /// The paper's N twin-drive arms about a common centre.
    Arms(Robot),
    /// Robots from URDF, each with its own block of motors and coordinates.
    Urdf(Vec<UrdfRobot>),
}

impl Machine {
    /// The paper's arms, if that is the kind.
    pub fn arms(&self) -> Option<&Robot> {
        match self {
            Machine::Arms(r) => Some(r),
            Machine::Urdf(_) => None,
        }
    }

    /// The URDF robots, if that is the kind.
    pub fn urdf(&self) -> Option<&[UrdfRobot]> {
        match self {
            Machine::Arms(_) => None,
            Machine::Urdf(r) => Some(r),
        }
    }

    /// The number of real motors M.
    pub fn motors(&self) -> usize {
        match self {
            Machine::Arms(r) => r.motors(),
            Machine::Urdf(rs) => rs.iter().map(UrdfRobot::motors).sum(),
        }
    }

    /// The number of robots (arms).
    pub fn robots(&self) -> usize {
        match self {
            Machine::Arms(r) => r.arms,
            Machine::Urdf(rs) => rs.len(),
        }
    }

    /// Robot `i`'s name as coordinates write it: A, B, … for the paper's arms; the entry's name otherwise.
    pub fn robot_name(&self, i: usize) -> String {
        match self {
            Machine::Arms(_) => ArmName(i).to_string(),
            Machine::Urdf(rs) => rs[i].name.clone(),
        }
    }

    /// The robot called `name`.
    pub fn robot_index(&self, name: &str) -> Option<usize> {
        match self {
            Machine::Arms(r) => ArmName::parse(name).filter(|&i| i < r.arms),
            Machine::Urdf(rs) => rs.iter().position(|r| r.name == name),
        }
    }

    /// The robots' names for a message: "A to C" or "M, S".
    pub fn robot_names(&self) -> String {
        match self {
            Machine::Arms(r) => format!("A to {}", ArmName(r.arms.saturating_sub(1))),
            Machine::Urdf(rs) => rs
                .iter()
                .map(|r| r.name.as_str())
                .collect::<Vec<_>>()
                .join(", "),
        }
    }

    /// The first motor of robot `i` and its motor count.
    pub fn motor_block(&self, i: usize) -> (usize, usize) {
        match self {
            Machine::Arms(_) => (6 * i, 6),
            Machine::Urdf(rs) => (rs[..i].iter().map(UrdfRobot::motors).sum(), rs[i].motors()),
        }
    }

    /// The first arm coordinate of robot `i` and its coordinate count.
    pub fn coordinate_block(&self, i: usize) -> (usize, usize) {
        match self {
            Machine::Arms(_) => (6 * i, 6),
            Machine::Urdf(rs) => (
                rs[..i].iter().map(urdf_coordinates).sum(),
                urdf_coordinates(&rs[i]),
            ),
        }
    }

    /// The length of x_a.
    pub fn coordinates(&self) -> usize {
        match self {
            Machine::Arms(r) => 6 * r.arms,
            Machine::Urdf(rs) => rs.iter().map(urdf_coordinates).sum(),
        }
    }

    /// The index in x_a of `axis` of robot `robot`, or `None` if that robot has no such coordinate.
    pub fn coordinate_index(&self, robot: usize, axis: Axis) -> Option<usize> {
        match self {
            Machine::Arms(r) => {
                if robot >= r.arms {
                    return None;
                }
                let a = match axis {
                    Axis::Sum(k) if k < 3 => ArmAxis::Sum(k),
                    Axis::D => ArmAxis::D,
                    Axis::Theta => ArmAxis::Theta,
                    Axis::Z => ArmAxis::Z,
                    _ => return None,
                };
                Some(arm_coordinate_index(robot, a))
            }
            Machine::Urdf(rs) => {
                let r = rs.get(robot)?;
                let (base, _) = self.coordinate_block(robot);
                let sums = if let Drive::Twin { .. } = r.drive {
                    r.chain.dof()
                } else {
                    0
                };
                let local = match axis {
                    Axis::Sum(k) if k < sums => k,
                    Axis::X => sums,
                    Axis::Y => sums + 1,
                    Axis::Z => sums + 2,
                    Axis::Joint(k) if k < r.chain.dof() => sums + 3 + k,
                    _ => return None,
                };
                Some(base + local)
            }
        }
    }

    /// The coordinates a robot of this machine has, for a message.
    pub fn coordinate_names(&self) -> &'static str {
        match self {
            Machine::Arms(_) => "d(X), th(X), z(X) or s(X,k)",
            Machine::Urdf(_) => "x(R), y(R), z(R), q(R,k) or, with a twin drive, s(R,k)",
        }
    }

    /// Motor angles at the start: the paper's nominal pose (all sums 0), or each URDF robot's `q0`.
    pub fn nominal_motor_angles(&self) -> Vec<f64> {
        match self {
            Machine::Arms(r) => r.nominal_motor_angles(),
            Machine::Urdf(rs) => rs.iter().flat_map(|r| r.motor_angles(&r.start)).collect(),
        }
    }

    /// x_a at motor angles `theta`, with exact kinematics.
    pub fn arm_coordinates(&self, theta: &[f64]) -> Vec<f64> {
        match self {
            Machine::Arms(r) => r.arm_coordinates(theta),
            Machine::Urdf(rs) => {
                let mut x = Vec::with_capacity(self.coordinates());
                let mut m0 = 0;
                for r in rs {
                    x.extend(urdf_robot_coordinates(r, &theta[m0..m0 + r.motors()]));
                    m0 += r.motors();
                }
                x
            }
        }
    }

    /// Robot `i`'s block of aT_r = ∂x_a/∂θ at `theta` (its coordinates × its motors).
    fn urdf_block(r: &UrdfRobot, theta: &[f64]) -> DMatrix<f64> {
        let square = r.arm_jacobian(theta);
        let n = r.chain.dof();
        let m = r.motors();
        let mut b = DMatrix::zeros(m + n, m);
        b.view_mut((0, 0), (m, m)).copy_from(&square);
        for k in 0..n {
            match r.drive {
                Drive::Direct => b[(m + k, k)] = 1.0,
                Drive::Twin { gear_ratio } => {
                    b[(m + k, 2 * k)] = 1.0 / (2.0 * gear_ratio);
                    b[(m + k, 2 * k + 1)] = -1.0 / (2.0 * gear_ratio);
                }
            }
        }
        b
    }

    /// fT_r = fT_a aT_r at `theta` (eq. 7): `function_matrix` has one row per function over x_a.
    pub fn cooperative_jacobian(
        &self,
        function_matrix: &DMatrix<f64>,
        theta: &[f64],
    ) -> DMatrix<f64> {
        match self {
            Machine::Arms(r) => cooperative_jacobian(function_matrix, r, theta),
            Machine::Urdf(rs) => {
                let mut out = DMatrix::zeros(function_matrix.nrows(), self.motors());
                for (i, r) in rs.iter().enumerate() {
                    let (m0, m) = self.motor_block(i);
                    let (c0, c) = self.coordinate_block(i);
                    let b = Machine::urdf_block(r, &theta[m0..m0 + m]);
                    out.columns_mut(m0, m)
                        .copy_from(&(function_matrix.columns(c0, c) * b));
                }
                out
            }
        }
    }

    /// The map from the RFOB's reaction torques τ̂_reac to the functions' forces (eq. 4 with
    /// F̂_ext,a = −aT_r^{-T} τ̂_reac, docs/control.md §1), `to_functions` over x_a (fT_a, or its dual). For a URDF
    /// robot, the forces on its tip coordinates are −J^{-T} τ̂_reac (with the sums' rows when twin-driven) and those
    /// on its joints the joints' reaction torques. `Err(i)`: robot `i` is at a singular pose.
    pub fn reaction_force_map(
        &self,
        to_functions: &DMatrix<f64>,
        theta: &[f64],
    ) -> Result<DMatrix<f64>, usize> {
        match self {
            Machine::Arms(r) => {
                let blocks = arm_to_motor_transform(r, theta);
                let mut inv_t_blocks: Vec<Matrix6<f64>> = Vec::with_capacity(blocks.len());
                for (arm, b) in blocks.iter().enumerate() {
                    let inv = b.try_inverse().ok_or(arm)?;
                    inv_t_blocks.push(-inv.transpose());
                }
                Ok(times_block_diagonal(to_functions, &inv_t_blocks))
            }
            Machine::Urdf(rs) => {
                let mut out = DMatrix::zeros(to_functions.nrows(), self.motors());
                for (i, r) in rs.iter().enumerate() {
                    let (m0, m) = self.motor_block(i);
                    let (c0, c) = self.coordinate_block(i);
                    let th = &theta[m0..m0 + m];
                    let square = r.arm_jacobian(th);
                    let inv = square.try_inverse().ok_or(i)?;
                    let n = r.chain.dof();
                    let mut b = DMatrix::zeros(c, m);
                    b.view_mut((0, 0), (m, m)).copy_from(&(-inv.transpose()));
                    // a joint's torque from its motors: τ_q,k = τ_k (direct), N (τ_2k − τ_2k+1) (twin)
                    for k in 0..n {
                        match r.drive {
                            Drive::Direct => b[(m + k, k)] = -1.0,
                            Drive::Twin { gear_ratio } => {
                                b[(m + k, 2 * k)] = -gear_ratio;
                                b[(m + k, 2 * k + 1)] = gear_ratio;
                            }
                        }
                    }
                    out.columns_mut(m0, m)
                        .copy_from(&(to_functions.columns(c0, c) * b));
                }
                Ok(out)
            }
        }
    }

    /// The row of aT_r for `axis` of `robot` over the M motors at `theta`: the function mode t_PL of a limit on
    /// that coordinate (eq. 13). `None` if the robot has no such coordinate.
    pub fn coordinate_row(&self, robot: usize, axis: Axis, theta: &[f64]) -> Option<Vec<f64>> {
        let index = self.coordinate_index(robot, axis)?;
        let mut row = vec![0.0; self.motors()];
        let (m0, m) = self.motor_block(robot);
        let (c0, _) = self.coordinate_block(robot);
        match self {
            Machine::Arms(r) => {
                let block = &arm_to_motor_transform(r, theta)[robot];
                for c in 0..6 {
                    row[m0 + c] = block[(index - c0, c)];
                }
            }
            Machine::Urdf(rs) => {
                let b = Machine::urdf_block(&rs[robot], &theta[m0..m0 + m]);
                for c in 0..m {
                    row[m0 + c] = b[(index - c0, c)];
                }
            }
        }
        Some(row)
    }

    /// The value of `axis` of `robot` at `theta`, exact. `None` if the robot has no such coordinate.
    pub fn coordinate_value(&self, robot: usize, axis: Axis, theta: &[f64]) -> Option<f64> {
        match self {
            Machine::Arms(r) => {
                self.coordinate_index(robot, axis)?;
                let tip = r.arm(robot).tip(r.joint_angles(theta, robot));
                let (m0, _) = self.motor_block(robot);
                Some(match axis {
                    Axis::Sum(k) => theta[m0 + 2 * k] + theta[m0 + 2 * k + 1],
                    Axis::D => tip.d,
                    Axis::Theta => tip.theta,
                    _ => tip.z,
                })
            }
            Machine::Urdf(rs) => {
                let index = self.coordinate_index(robot, axis)?;
                let (c0, _) = self.coordinate_block(robot);
                let (m0, m) = self.motor_block(robot);
                Some(urdf_robot_coordinates(&rs[robot], &theta[m0..m0 + m])[index - c0])
            }
        }
    }

    /// Joint k of robot `i` at `theta` \[rad\].
    pub fn joint_angle(&self, i: usize, k: usize, theta: &[f64]) -> f64 {
        match self {
            Machine::Arms(r) => r.joint_angles(theta, i)[k],
            Machine::Urdf(rs) => {
                let (m0, m) = self.motor_block(i);
                rs[i].joint_angles(&theta[m0..m0 + m])[k]
            }
        }
    }

    /// The tip of robot `i` in the world's Cartesian frame \[m\].
    pub fn tip(&self, i: usize, theta: &[f64]) -> Vector3<f64> {
        match self {
            Machine::Arms(r) => r.arm(i).tip_cartesian(r.joint_angles(theta, i)),
            Machine::Urdf(rs) => {
                let (m0, m) = self.motor_block(i);
                let r = &rs[i];
                r.chain.tip_position(&r.joint_angles(&theta[m0..m0 + m]))
            }
        }
    }

    /// The generalised forces on x_a of a Cartesian force `f` on robot `i`'s tip at `theta`: for a paper arm
    /// (f·e_r, d f·e_θ, f_z) on (d, θ, z); for a URDF robot f on (x, y, z). Zero elsewhere.
    pub fn tip_force_on_coordinates(
        &self,
        i: usize,
        f: &Vector3<f64>,
        theta: &[f64],
        out: &mut [f64],
    ) {
        match self {
            Machine::Arms(r) => {
                let tip = r.arm(i).tip(r.joint_angles(theta, i));
                let (s, c) = tip.theta.sin_cos();
                let base = 6 * i;
                out[base + 3] = f.x * c + f.y * s;
                out[base + 4] = tip.d * (-f.x * s + f.y * c);
                out[base + 5] = f.z;
            }
            Machine::Urdf(_) => {
                for (k, axis) in [Axis::X, Axis::Y, Axis::Z].into_iter().enumerate() {
                    if let Some(j) = self.coordinate_index(i, axis) {
                        out[j] = f[k];
                    }
                }
            }
        }
    }

    /// The torque each motor needs to hold the machine against gravity at `theta`, with the model's masses (the
    /// RFOB's modelled load τ_known, docs/control.md §1). `masses` are the paper arms' links; a URDF robot's come
    /// from its URDF's inertials.
    pub fn motor_gravity(&self, theta: &[f64], masses: &LinkMasses) -> Vec<f64> {
        match self {
            Machine::Arms(robot) => {
                // q = (θ1 − θ2)/(2N), so joint torque g_q loads the pair ±g_q/(2N).
                let mut out = vec![0.0; robot.motors()];
                for arm in 0..robot.arms {
                    let q = robot.joint_angles(theta, arm);
                    let g = robot.arm(arm).dynamics(masses, q, [0.0; 3]).gravity;
                    for k in 0..3 {
                        let per_motor = g[k] / (2.0 * robot.gear_ratio);
                        out[6 * arm + 2 * k] = per_motor;
                        out[6 * arm + 2 * k + 1] = -per_motor;
                    }
                }
                out
            }
            Machine::Urdf(rs) => {
                let mut out = Vec::with_capacity(self.motors());
                let mut m0 = 0;
                for r in rs {
                    out.extend(r.motor_gravity(&theta[m0..m0 + r.motors()], &URDF_GRAVITY));
                    m0 += r.motors();
                }
                out
            }
        }
    }
}

/// A URDF robot's block of x_a at its own motor angles `theta`: its tip coordinates, then its joints.
fn urdf_robot_coordinates(r: &UrdfRobot, theta: &[f64]) -> Vec<f64> {
    let mut x = r.arm_coordinates(theta);
    x.extend(r.joint_angles(theta).iter());
    x
}

fn urdf_coordinates(r: &UrdfRobot) -> usize {
    r.motors() + r.chain.dof()
}
