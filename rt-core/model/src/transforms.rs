//! The transformation chain of the paper: vT_r (eqs. 23–26), aT_v (eqs. 19–22), fT_a with fS_a (eqs. 15–18), and
//! the cooperative Jacobian fT_r = fT_a aT_v vT_r (eq. 7).
//!
//! aT_v and vT_r are block-diagonal per arm, so fT_r is formed one arm's column block at a time:
//! fT_r[:, arm i] = fT_a[:, arm i] · (aT_v,i vT_r,i). That is O(6·M²) instead of a dense O(M³) product, which
//! matters at 288 motors.

use super::robot::Robot;
use nalgebra::{DMatrix, Matrix2, Matrix6};

/// Number of arm coordinates per arm: three sum motors, then d, θ, z.
pub const ARM_COORDINATES: usize = 6;

/// One of an arm's six coordinates in x_a.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ArmAxis {
    /// Virtual sum motor of joint k ∈ {0, 1, 2}: s_k = θ_2k + θ_2k+1.
    Sum(usize),
    /// Tip distance from the centre axis.
    D,
    /// Tip azimuth.
    Theta,
    /// Tip height.
    Z,
}

/// Index of `axis` of arm `arm` in x_a.
pub fn arm_coordinate_index(arm: usize, axis: ArmAxis) -> usize {
    ARM_COORDINATES * arm
        + match axis {
            ArmAxis::Sum(k) => k,
            ArmAxis::D => 3,
            ArmAxis::Theta => 4,
            ArmAxis::Z => 5,
        }
}

/// vT_r of one arm (eq. 24): vS_r · diag(H2, H2, H2), with H2 the second-order Hadamard matrix (eq. 26) and vS_r
/// the permutation of eq. (25) that puts the three sums first and the three differences after them.
fn twin_drive_block() -> Matrix6<f64> {
    let h2 = Matrix2::new(1.0, 1.0, 1.0, -1.0);
    let mut h = Matrix6::zeros();
    for k in 0..3 {
        h.fixed_view_mut::<2, 2>(2 * k, 2 * k).copy_from(&h2);
    }
    // eq. (25): rows of vS_r pick elements 0, 2, 4 (sums) then 1, 3, 5 (differences) of diag(H2, H2, H2)·x
    let mut s = Matrix6::zeros();
    for (row, col) in [0, 2, 4, 1, 3, 5].into_iter().enumerate() {
        s[(row, col)] = 1.0;
    }
    s * h
}

/// aT_v of one arm (eq. 20): diag(I3, J_i) with J_i = J_q / (2 n_gear) mapping the virtual difference motors to
/// the tip (d, θ, z).
fn arm_block(robot: &Robot, arm: usize, q: [f64; 3]) -> Matrix6<f64> {
    let mut a = Matrix6::identity();
    let j = robot.arm(arm).jacobian(q) / (2.0 * robot.gear_ratio);
    a.fixed_view_mut::<3, 3>(3, 3).copy_from(&j);
    a
}

/// vT_r for the whole machine (eq. 23): block-diagonal, one `twin_drive_block` per arm.
pub fn twin_drive_transform(robot: &Robot) -> DMatrix<f64> {
    block_diagonal(robot.arms, |_| twin_drive_block())
}

/// aT_v for the whole machine at the given motor angles (eq. 19).
pub fn arm_transform(robot: &Robot, motor_angles: &[f64]) -> DMatrix<f64> {
    block_diagonal(robot.arms, |i| {
        arm_block(robot, i, robot.joint_angles(motor_angles, i))
    })
}

/// aT_r,i = aT_v,i vT_r,i for every arm: the 6×6 Jacobian from arm i's motors to its arm coordinates. Row k of the
/// whole aT_r is the function mode of a position limit on arm coordinate k (eq. 13).
pub fn arm_to_motor_transform(robot: &Robot, motor_angles: &[f64]) -> Vec<Matrix6<f64>> {
    let v = twin_drive_block();
    (0..robot.arms)
        .map(|i| arm_block(robot, i, robot.joint_angles(motor_angles, i)) * v)
        .collect()
}

fn block_diagonal(arms: usize, block: impl Fn(usize) -> Matrix6<f64>) -> DMatrix<f64> {
    let m = ARM_COORDINATES * arms;
    let mut out = DMatrix::zeros(m, m);
    for i in 0..arms {
        out.view_mut((6 * i, 6 * i), (6, 6)).copy_from(&block(i));
    }
    out
}

/// fS_a: the permutation from the arm-based order of x_a to the function-based order (d of every arm, θ of every
/// arm, z of every arm, then the sums arm by arm), used in eq. (15).
pub fn function_permutation(arms: usize) -> DMatrix<f64> {
    let m = ARM_COORDINATES * arms;
    let mut s = DMatrix::zeros(m, m);
    for i in 0..arms {
        s[(i, arm_coordinate_index(i, ArmAxis::D))] = 1.0;
        s[(arms + i, arm_coordinate_index(i, ArmAxis::Theta))] = 1.0;
        s[(2 * arms + i, arm_coordinate_index(i, ArmAxis::Z))] = 1.0;
        for k in 0..3 {
            s[(
                3 * arms + 3 * i + k,
                arm_coordinate_index(i, ArmAxis::Sum(k)),
            )] = 1.0;
        }
    }
    s
}

/// The paper's function matrix fT_a = diag(T_d, T_θ, T_z, I) · fS_a (eqs. 15–18), generalised to N arms: the first
/// row of each T_* sums the arms' coordinates (Mode 1), row r takes arm A minus arm r (Modes 2…N).
pub fn paper_function_matrix(arms: usize) -> DMatrix<f64> {
    let m = ARM_COORDINATES * arms;
    let mut t_modes = DMatrix::zeros(arms, arms);
    for j in 0..arms {
        t_modes[(0, j)] = 1.0;
    }
    for r in 1..arms {
        t_modes[(r, 0)] = 1.0;
        t_modes[(r, r)] = -1.0;
    }
    let mut blocks = DMatrix::identity(m, m);
    for b in 0..3 {
        blocks
            .view_mut((b * arms, b * arms), (arms, arms))
            .copy_from(&t_modes);
    }
    blocks * function_permutation(arms)
}

/// The cooperative Jacobian fT_r = fT_a aT_v vT_r (eq. 7) at the given motor angles. `function_matrix` has one row
/// per function over x_a (M columns); the result has one row per function over the real motors.
pub fn cooperative_jacobian(
    function_matrix: &DMatrix<f64>,
    robot: &Robot,
    motor_angles: &[f64],
) -> DMatrix<f64> {
    times_block_diagonal(
        function_matrix,
        &arm_to_motor_transform(robot, motor_angles),
    )
}

/// A · diag(B_0, B_1, …) for 6×6 blocks, one arm's column block at a time (O(6·rows·M)).
pub fn times_block_diagonal(a: &DMatrix<f64>, blocks: &[Matrix6<f64>]) -> DMatrix<f64> {
    let mut out = DMatrix::zeros(a.nrows(), 6 * blocks.len());
    for (i, b) in blocks.iter().enumerate() {
        out.columns_mut(6 * i, 6)
            .copy_from(&(a.columns(6 * i, 6) * b));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn max_abs(m: &DMatrix<f64>) -> f64 {
        m.iter().fold(0.0f64, |a, &b| a.max(b.abs()))
    }

    /// eq. (24) as written: per pair (θ1, θ2) the sum θ1 + θ2 lands in rows 0..3 and the difference in rows 3..6.
    #[test]
    fn twin_drive_block_is_sum_then_difference() {
        let v = twin_drive_block();
        let x = nalgebra::Vector6::new(1.0, 2.0, 3.0, 5.0, 7.0, 11.0);
        let y = v * x;
        assert_eq!(y.as_slice(), &[3.0, 8.0, 18.0, -1.0, -2.0, -4.0]);
    }

    #[test]
    fn paper_function_matrix_rows_for_three_arms() {
        let f = paper_function_matrix(3);
        let xa: Vec<f64> = (0..18).map(|k| (k * k) as f64 + 1.0).collect();
        let xf = &f * nalgebra::DVector::from_column_slice(&xa);
        let d = |i: usize| xa[arm_coordinate_index(i, ArmAxis::D)];
        let z = |i: usize| xa[arm_coordinate_index(i, ArmAxis::Z)];
        assert_eq!(xf[0], d(0) + d(1) + d(2)); // grasping mode
        assert_eq!(xf[1], d(0) - d(1));
        assert_eq!(xf[2], d(0) - d(2));
        assert_eq!(xf[6], z(0) + z(1) + z(2)); // up-down
        assert_eq!(xf[7], z(0) - z(1)); // pitching
        assert_eq!(xf[9], xa[arm_coordinate_index(0, ArmAxis::Sum(0))]); // s1 = sum motor A1
        assert_eq!(xf[17], xa[arm_coordinate_index(2, ArmAxis::Sum(2))]); // s9 = sum motor C3
    }

    #[test]
    fn block_product_equals_dense_chain() {
        for arms in [3, 4] {
            let r = Robot::paper(arms);
            let mut theta = r.nominal_motor_angles();
            for (k, t) in theta.iter_mut().enumerate() {
                *t += 0.3 * ((k as f64) * 0.7).sin();
            }
            let f = paper_function_matrix(arms);
            let dense = &f * arm_transform(&r, &theta) * twin_drive_transform(&r);
            let fast = cooperative_jacobian(&f, &r, &theta);
            assert!(max_abs(&(dense - fast)) < 1e-15);
        }
    }
}

#[cfg(test)]
mod oracle_tests {
    //! docs/control.md §6.1 for the whole machine.
    use super::*;
    use nalgebra::DVector;

    fn perturbed_angles(r: &Robot) -> Vec<f64> {
        let mut theta = r.nominal_motor_angles();
        for (k, t) in theta.iter_mut().enumerate() {
            // Sums wander freely (they are the spinning VC modes); differences move the joints by a few 0.01 rad.
            *t += 2.0 * ((k as f64) * 1.3).sin() + 1000.0;
        }
        theta
    }

    /// fT_r equals the finite-difference derivative ∂x_f/∂x_r of the exact kinematics, x_f = fT_a x_a(x_r).
    #[test]
    fn cooperative_jacobian_matches_finite_differences() {
        for arms in [3, 12] {
            let r = Robot::paper(arms);
            let f = paper_function_matrix(arms);
            let theta = perturbed_angles(&r);
            let t = cooperative_jacobian(&f, &r, &theta);
            let xf = |th: &[f64]| &f * DVector::from_vec(r.arm_coordinates(th));
            let h = 1e-4;
            let mut worst = 0.0f64;
            for j in 0..r.motors() {
                let (mut p, mut m) = (theta.clone(), theta.clone());
                p[j] += h;
                m[j] -= h;
                let fd = (xf(&p) - xf(&m)) / (2.0 * h);
                for i in 0..r.motors() {
                    worst = worst.max((fd[i] - t[(i, j)]).abs());
                }
            }
            assert!(worst < 1e-6, "{arms} arms: max |T − FD| = {worst:e}");
        }
    }

    /// |det T| = |det T_d|³ · 2^{3N} · Π|det J_qi| / (2 n_gear)^{3N}; for three arms 27 · 8³ · Π|det J_qi| / (2N)⁹.
    #[test]
    fn determinant_formula() {
        for arms in [3, 4] {
            let r = Robot::paper(arms);
            let theta = perturbed_angles(&r);
            let t = cooperative_jacobian(&paper_function_matrix(arms), &r, &theta);
            let det = t.clone().lu().determinant().abs();
            let mut formula = (arms as f64).powi(3) * 8f64.powi(arms as i32)
                / (2.0 * r.gear_ratio).powi(3 * arms as i32);
            for i in 0..arms {
                formula *= r
                    .arm(i)
                    .jacobian_determinant(r.joint_angles(&theta, i))
                    .abs();
            }
            assert!(
                ((det - formula) / formula).abs() < 1e-9,
                "{arms} arms: det {det:e} vs formula {formula:e}"
            );
        }
    }
}
