//! Performance limits (paper §III-C, eqs. 10–13): the variables a role may bound, their values at a motor state,
//! and their function modes t_PL, the row that replaces a task function's row of fT_r when the limit is hit.
//!
//! - `q(X,k)`: joint k of arm X, i.e. its virtual difference motor θ_2k − θ_2k+1 divided by 2·n_gear: t_PL is
//!   row 3 + k of the arm's vT_r block, scaled by 1/(2 n_gear) (eq. 12, the elbow limit that keeps an arm off its
//!   stretched singularity). Scaling a row changes neither which substitution keeps the rank nor the law's poles.
//! - `d(X)`, `th(X)`, `z(X)`: a tip coordinate: t_PL is that row of aT_r = aT_v vT_r at θ (eq. 13).
//! - `omega(X,n)`: the speed of real motor n ∈ 1…6 of arm X (motors 2k+1 and 2k+2 drive joint k): t_PL = e_k
//!   (eq. 11).
//!
//! On a robot from URDF (docs/robots.md) the same: `q(R,k)` is its joint k, `x(R)`, `y(R)`, `z(R)` its tip in the
//! world, each with its row of aT_r as t_PL, and `omega(R,n)` its motor n.

use fbc_model::{Axis, Machine};

/// What a limit bounds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LimitVariable {
    /// Joint angle q_k of an arm \[rad\] (eq. 12).
    Joint { arm: usize, joint: usize },
    /// A tip coordinate of an arm: d \[m\], θ \[rad\] or z \[m\] (eq. 13); x, y, z \[m\] of a URDF robot.
    Tip { arm: usize, axis: Axis },
    /// Speed of one real motor [rad/s] (eq. 11).
    MotorSpeed { motor: usize },
}

impl LimitVariable {
    /// Parses `q(X,k)`, a tip coordinate (`d(X)`, `th(X)`, `z(X)` on the paper's arms, `x(R)`, `y(R)`, `z(R)` on a
    /// URDF robot) or `omega(X,n)` for `machine`.
    pub fn parse(text: &str, machine: &Machine) -> Result<LimitVariable, String> {
        let paper = machine.arms().is_some();
        let usage = if paper {
            "q(X,k), d(X), th(X), z(X) or omega(X,n)"
        } else {
            "q(R,k), x(R), y(R), z(R) or omega(R,n)"
        };
        let s: String = text.chars().filter(|c| !c.is_whitespace()).collect();
        let (name, args) = s
            .strip_suffix(')')
            .and_then(|r| r.split_once('('))
            .ok_or_else(|| format!("\"{text}\": write {usage}"))?;
        let mut parts = args.split(',');
        let arm_name = parts.next().unwrap_or("");
        let arm = match machine.robot_index(arm_name) {
            Some(i) => i,
            None if paper => {
                return Err(format!(
                    "\"{text}\": no arm \"{arm_name}\" (this robot's arms are {})",
                    machine.robot_names()
                ));
            }
            None => {
                return Err(format!(
                    "\"{text}\": no robot \"{arm_name}\" (this machine's robots are {})",
                    machine.robot_names()
                ));
            }
        };
        let index = parts.next();
        if parts.next().is_some() {
            return Err(format!("\"{text}\": too many arguments"));
        }
        let numbered =
            |range: std::ops::RangeInclusive<usize>, what: &str| -> Result<usize, String> {
                let found = index.unwrap_or("");
                match found.parse::<usize>() {
                    Ok(n) if range.contains(&n) => Ok(n - 1),
                    _ => Err(format!(
                        "\"{text}\": {what} \"{found}\" must be {} to {}",
                        range.start(),
                        range.end()
                    )),
                }
            };
        let tip = |axis| {
            if index.is_some() {
                Err(format!("\"{text}\": a tip coordinate takes only an arm"))
            } else {
                Ok(LimitVariable::Tip { arm, axis })
            }
        };
        let (m0, motors) = machine.motor_block(arm);
        match name {
            "q" => Ok(LimitVariable::Joint {
                arm,
                joint: numbered(1..=3, "joint")?,
            }),
            "omega" => Ok(LimitVariable::MotorSpeed {
                motor: m0 + numbered(1..=motors, "motor")?,
            }),
            "d" if paper => tip(Axis::D),
            "th" if paper => tip(Axis::Theta),
            "x" if !paper => tip(Axis::X),
            "y" if !paper => tip(Axis::Y),
            "z" => tip(Axis::Z),
            _ => Err(format!(
                "\"{text}\": unknown variable \"{name}\": use {usage}"
            )),
        }
    }

    /// Whether the variable is a speed (velocity-limit law) rather than a position (position-limit law).
    pub fn is_speed(&self) -> bool {
        matches!(self, LimitVariable::MotorSpeed { .. })
    }

    /// The unit of the variable, its bound and its hysteresis: "rad", "m" or "rad/s".
    pub fn unit(&self) -> &'static str {
        match self {
            LimitVariable::Joint { .. }
            | LimitVariable::Tip {
                axis: Axis::Theta, ..
            } => "rad",
            LimitVariable::Tip { .. } => "m",
            LimitVariable::MotorSpeed { .. } => "rad/s",
        }
    }

    /// The variable's value at motor angles `theta` and speeds `omega`, with exact kinematics.
    pub fn value(&self, machine: &Machine, theta: &[f64], omega: &[f64]) -> f64 {
        match *self {
            LimitVariable::Joint { arm, joint } => machine.joint_angle(arm, joint, theta),
            LimitVariable::Tip { arm, axis } => machine
                .coordinate_value(arm, axis, theta)
                .unwrap_or(f64::NAN),
            LimitVariable::MotorSpeed { motor } => omega[motor],
        }
    }

    /// The position coordinate whose row is t_PL, at `theta`: for a speed limit, the motor's angle (its law has no
    /// position term, but the kernel evaluates x_f0 + t_PL (θ − θ0) on every row).
    pub fn position(&self, machine: &Machine, theta: &[f64]) -> f64 {
        match *self {
            LimitVariable::MotorSpeed { motor } => theta[motor],
            _ => self.value(machine, theta, theta),
        }
    }

    /// The variable's rate ẋ = t_PL(θ) ω, and the deceleration Σ_k |t_PL,k| a_m the motors give it when each
    /// decelerates at `motor_acceleration` a_m against the motion.
    pub fn rate_and_capacity(
        &self,
        machine: &Machine,
        theta: &[f64],
        omega: &[f64],
        motor_acceleration: f64,
    ) -> (f64, f64) {
        let row = self.mode(machine, theta);
        let rate = row.iter().zip(omega).map(|(a, b)| a * b).sum();
        let capacity = motor_acceleration * row.iter().map(|a| a.abs()).sum::<f64>();
        (rate, capacity)
    }

    /// The function mode t_PL over the M real motors at `theta` (eqs. 11–13).
    pub fn mode(&self, machine: &Machine, theta: &[f64]) -> Vec<f64> {
        match (*self, machine.arms()) {
            (LimitVariable::Joint { arm, joint }, Some(robot)) => {
                let mut row = vec![0.0; robot.motors()];
                let g = 1.0 / (2.0 * robot.gear_ratio);
                row[6 * arm + 2 * joint] = g;
                row[6 * arm + 2 * joint + 1] = -g;
                row
            }
            (LimitVariable::Joint { arm, joint }, None) => machine
                .coordinate_row(arm, Axis::Joint(joint), theta)
                .unwrap_or_else(|| vec![0.0; machine.motors()]),
            // aT_r is block-diagonal: only this arm's motors move its tip
            (LimitVariable::Tip { arm, axis }, _) => machine
                .coordinate_row(arm, axis, theta)
                .unwrap_or_else(|| vec![0.0; machine.motors()]),
            (LimitVariable::MotorSpeed { motor }, _) => {
                let mut row = vec![0.0; machine.motors()];
                row[motor] = 1.0;
                row
            }
        }
    }
}

/// Which side a limit bounds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Bound {
    /// value ≤ max.
    Upper(f64),
    /// value ≥ min.
    Lower(f64),
    /// |value| ≤ max (speed limits: u = K_v (±v_max − ẋ)).
    Magnitude(f64),
}

/// A performance limit of the role: a named bound on one variable, with its hysteresis and gains.
///
/// A position limit watches its variable's stopping point ([`Limit::watched`]), a speed limit the speed itself.
/// Engaged when the watched value crosses the bound; its law then holds the variable `hysteresis` inside the bound
/// (u = K_p (x_hold − x) − K_v ẋ, or u = K_v (±v_hold − ẋ)); released once the watched value is at least half the
/// hysteresis inside and the original functions would not drive it back (docs/control.md §5, "Practical"). Engaging at the
/// bound, holding a full margin inside it and releasing half-way leaves a dead band of h/2 against chatter.
///
/// The paper engages at the crossing itself (`braking` = 0 here). That cannot hold a variable that arrives fast:
/// with the hand empty, an elbow driven at its torque limit reached the bound at 13.7 rad/s, and braking at the same
/// limit stopped it 0.9 rad further on, through the stretched singularity (q3 = 0) to +0.30 rad.
#[derive(Debug, Clone, PartialEq)]
pub struct Limit {
    /// Unique among the limits; events and plots use it.
    pub name: String,
    /// The variable as written.
    pub variable_text: String,
    pub variable: LimitVariable,
    pub bound: Bound,
    /// Margin h > 0, in the variable's unit.
    pub hysteresis: f64,
    pub kp: f64,
    pub kv: f64,
    /// The deceleration each motor is counted on for, to stop a position variable \[rad/s²\]: the role's braking
    /// fraction of τ_max / J_n. 0 (and every speed limit) engages at the crossing.
    pub braking: f64,
}

impl Limit {
    /// The side of the bound `value` is beyond (+1 above an upper bound or a positive speed, −1 below a lower bound
    /// or a negative speed), or `None` while it is inside.
    pub fn crossed(&self, value: f64) -> Option<f64> {
        match self.bound {
            Bound::Upper(x) => (value > x).then_some(1.0),
            Bound::Lower(x) => (value < x).then_some(-1.0),
            Bound::Magnitude(v) => (value.abs() > v).then_some(value.signum()),
        }
    }

    /// What engagement and release compare with the bound, at motor angles `theta` and speeds `omega`: for a
    /// position limit, where its variable would stop if braked from now on at a = `braking` · Σ_k |t_PL,k|, the
    /// motors' share of the deceleration along its mode ([`Limit::stopping_point`]); for a speed limit, or with
    /// `braking` = 0, the value itself.
    pub fn watched(&self, machine: &Machine, theta: &[f64], omega: &[f64]) -> f64 {
        let value = self.variable.value(machine, theta, omega);
        if self.variable.is_speed() || self.braking <= 0.0 {
            return value;
        }
        let (rate, capacity) = self
            .variable
            .rate_and_capacity(machine, theta, omega, self.braking);
        self.stopping_point(value, rate, capacity)
    }

    /// Where a position variable at `value`, moving at `rate`, would stop under the deceleration `braking`:
    /// x + ẋ|ẋ|/(2a) while it moves toward the bound; `value` itself while it moves away, for a speed limit (a
    /// magnitude bound), or when `braking` is not positive.
    pub fn stopping_point(&self, value: f64, rate: f64, braking: f64) -> f64 {
        if braking.is_nan() || braking <= 0.0 {
            return value;
        }
        let toward = match self.bound {
            Bound::Upper(_) => rate.max(0.0),
            Bound::Lower(_) => rate.min(0.0),
            Bound::Magnitude(_) => return value,
        };
        value + toward * toward.abs() / (2.0 * braking)
    }

    /// The bound on `side`.
    pub fn bound_on(&self, side: f64) -> f64 {
        match self.bound {
            Bound::Upper(x) | Bound::Lower(x) => x,
            Bound::Magnitude(v) => side * v,
        }
    }

    /// Where the law holds the variable while engaged on `side`: a full hysteresis inside the bound.
    pub fn hold(&self, side: f64) -> f64 {
        self.bound_on(side) - side * self.hysteresis
    }

    /// Whether `value` is back inside by at least half the hysteresis (the first release condition).
    pub fn inside_for_release(&self, value: f64, side: f64) -> bool {
        side * (self.bound_on(side) - value) >= 0.5 * self.hysteresis
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use fbc_model::Robot;

    fn arms3() -> Machine {
        Machine::Arms(Robot::paper(3))
    }

    #[test]
    fn parses_and_refuses() {
        assert_eq!(
            LimitVariable::parse("q(B, 3)", &arms3()),
            Ok(LimitVariable::Joint { arm: 1, joint: 2 })
        );
        assert_eq!(
            LimitVariable::parse("omega(A,1)", &arms3()),
            Ok(LimitVariable::MotorSpeed { motor: 0 })
        );
        assert_eq!(
            LimitVariable::parse("omega(C,6)", &arms3()),
            Ok(LimitVariable::MotorSpeed { motor: 17 })
        );
        assert_eq!(
            LimitVariable::parse("z(A)", &arms3()),
            Ok(LimitVariable::Tip {
                arm: 0,
                axis: Axis::Z
            })
        );
        for (text, needle) in [
            ("q(D,3)", "no arm \"D\""),
            ("q(A,4)", "joint \"4\" must be 1 to 3"),
            ("omega(A,7)", "motor \"7\" must be 1 to 6"),
            ("z(A,1)", "takes only an arm"),
            ("x(A)", "unknown variable"),
            ("q A 3", "write q(X,k)"),
        ] {
            let e = LimitVariable::parse(text, &arms3()).unwrap_err();
            assert!(e.contains(needle), "{text}: {e}");
        }
    }

    #[test]
    fn the_stopping_point_leads_a_position_variable_toward_its_bound_only() {
        let elbow = |braking| Limit {
            name: "elbow".into(),
            variable_text: "q(A,3)".into(),
            variable: LimitVariable::Joint { arm: 0, joint: 2 },
            bound: Bound::Upper(-0.6),
            hysteresis: 0.02,
            kp: 600.0,
            kv: 70.0,
            braking,
        };
        let l = elbow(2500.0);
        // 10 rad/s toward the bound at 50 rad/s²: 1 rad further on
        assert_eq!(l.stopping_point(-1.5, 10.0, 50.0), -0.5);
        assert_eq!(l.crossed(l.stopping_point(-1.5, 10.0, 50.0)), Some(1.0));
        // moving away, or nothing to brake with: the value itself
        assert_eq!(l.stopping_point(-1.5, -10.0, 50.0), -1.5);
        assert_eq!(l.stopping_point(-1.5, 10.0, 0.0), -1.5);
        let lower = Limit {
            bound: Bound::Lower(0.04),
            ..elbow(2500.0)
        };
        assert_eq!(lower.stopping_point(0.1, -1.0, 10.0), 0.05);
        assert_eq!(lower.stopping_point(0.1, 1.0, 10.0), 0.1);

        // the elbow's two motors at a_m = 2500 rad/s² each give q3 2 · 2500 / (2 · 50) = 50 rad/s²
        let paper = Robot::paper(3);
        let robot = Machine::Arms(paper.clone());
        let mut theta = paper.nominal_motor_angles();
        let mut omega = vec![0.0; 18];
        let q3 = paper.joint_angles(&theta, 0)[2];
        assert_eq!(l.watched(&robot, &theta, &omega), q3);
        omega[4] = 500.0;
        omega[5] = -500.0; // q3 rises at 1000 / 100 = 10 rad/s
        let w = l.watched(&robot, &theta, &omega);
        assert!((w - (q3 + 1.0)).abs() < 1e-12, "{w} vs {}", q3 + 1.0);
        assert_eq!(elbow(0.0).watched(&robot, &theta, &omega), q3);
        theta[4] += 1.0;
        let speed = Limit {
            variable: LimitVariable::MotorSpeed { motor: 4 },
            bound: Bound::Magnitude(165.0),
            ..elbow(2500.0)
        };
        assert_eq!(speed.watched(&robot, &theta, &omega), 500.0);
    }

    #[test]
    fn tip_mode_is_the_derivative_of_the_value() {
        let paper = Robot::paper(3);
        let robot = Machine::Arms(paper.clone());
        let mut theta = paper.nominal_motor_angles();
        theta[2] += 3.0;
        theta[4] -= 5.0;
        for v in [
            LimitVariable::Tip {
                arm: 0,
                axis: Axis::D,
            },
            LimitVariable::Tip {
                arm: 0,
                axis: Axis::Z,
            },
            LimitVariable::Joint { arm: 0, joint: 2 },
        ] {
            let row = v.mode(&robot, &theta);
            for k in 0..18 {
                let h = 1e-4;
                let mut p = theta.clone();
                p[k] += h;
                let mut n = theta.clone();
                n[k] -= h;
                let fd = (v.position(&robot, &p) - v.position(&robot, &n)) / (2.0 * h);
                assert!(
                    (fd - row[k]).abs() < 1e-8,
                    "{v:?} motor {k}: {fd} vs {}",
                    row[k]
                );
            }
        }
    }
}
