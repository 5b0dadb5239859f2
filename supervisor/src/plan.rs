//! Plan building: from a role step and the latest motor angles to a certified, sealed [`Plan`].
//!
//! At the linearisation point θ0 (the latest measured motor angles) the builder evaluates the exact kinematics
//! (x_f0 = fT_a x_a(θ0)), the cooperative Jacobian T = fT_r(θ0) (eq. 7), its SVD, the pseudo-inverse and
//! K = M_n T⁺ (eq. 8), and the force map from the RFOB's motor torques to function forces (eq. 4 with
//! F̂_ext,a = −aT_r^{-T} τ̂_reac, docs/control.md §1). A plan whose T is rank-deficient is refused: condition (9) must hold
//! for every plan that reaches the hard loop.

use crate::limit::Limit;
use crate::linalg::svd;
use crate::role::{ForceMap, Role, Step};
use fbc_contract::{ABI_VERSION, Law, Plan};
use nalgebra::{DMatrix, DVector};

/// Why no plan was built. Nothing is published; the running plan stays in force.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanBuildError {
    #[error("the built plan failed its own validation: {0}")]
    Invalid(fbc_contract::PlanError),
    #[error("role \"{role}\" has {role_motors} motors but the plan type holds {plan_motors}")]
    MotorCount {
        role: String,
        role_motors: usize,
        plan_motors: usize,
    },
    #[error("{0}")]
    UnknownStep(String),
    #[error("invalid substitution: {0}")]
    Substitution(String),
    #[error("sample period {0} s must be finite and positive")]
    SamplePeriod(f64),
    #[error("{what} has {found} entries, expected {expected}")]
    Length {
        what: &'static str,
        found: usize,
        expected: usize,
    },
    #[error("motor angle {index} is not finite ({value})")]
    NonFiniteState { index: usize, value: f64 },
    #[error("reference of function {function} is not finite")]
    NonFiniteReference { function: String },
    #[error("arm {arm} is at a singular pose (its 6×6 Jacobian aT_r is not invertible)")]
    SingularArm { arm: usize },
    #[error(
        "step {step}: fT_r has rank {rank} of {motors} at this pose (condition {condition:.3e}): refused"
    )]
    RankDeficient {
        step: u32,
        rank: usize,
        motors: usize,
        condition: f64,
    },
}

/// Position and force references per function row, absolute, in function coordinates.
#[derive(Debug, Clone, PartialEq)]
pub struct References {
    pub x_ref: Vec<f64>,
    /// VC's speed reference: the role's, except while it returns to it after a safe stop.
    pub v_ref: Vec<f64>,
    pub f_ref: Vec<f64>,
}

impl References {
    /// Bumpless activation of `step` (docs/control.md §2): RC and SC hold the position they have now, SC also the force it
    /// feels now (without the force latch, Step 4's spring would start by carrying the object's weight); GR's
    /// command is set by the caller (it ramps from the law's activation); a function with a fixed `reference` takes it.
    pub fn latch(step: &Step, x_f: &[f64], f_f: &[f64]) -> References {
        let mut r = References {
            x_ref: x_f.to_vec(),
            v_ref: step.functions.iter().map(|f| f.v_ref).collect(),
            f_ref: vec![0.0; step.functions.len()],
        };
        for (i, f) in step.functions.iter().enumerate() {
            if let Some(x) = f.reference {
                r.x_ref[i] = x;
            }
            if f.law == Law::SpringCoupling {
                r.f_ref[i] = f_f[i];
            }
        }
        r
    }
}

/// What one build certified.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanReport {
    pub rank: usize,
    pub condition: f64,
    pub sigma_min: f64,
    pub sigma_max: f64,
}

/// A performance-limit function in place of a task function's row (docs/control.md §5).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Substitution {
    /// The row (task function) displaced.
    pub row: usize,
    /// Index of the limit in the role.
    pub limit: usize,
    /// Which side of the bound it guards (+1 an upper bound or a positive speed, −1 the other).
    pub side: f64,
}

/// What a full build computed besides the plan, kept by the soft loop for O(M²) substitutions until the next
/// build: the task functions' own rows at θ0, and the inverse of the plan's T.
#[derive(Debug, Clone, PartialEq)]
pub struct BuildProducts {
    /// fT_r of the step's task functions at θ0, before any substitution (eq. 7).
    pub task_jacobian: DMatrix<f64>,
    /// The task functions' force map at θ0 (eq. 4).
    pub task_force_map: DMatrix<f64>,
    /// T⁻¹ (= T⁺) of the plan as built, substitutions included.
    pub inverse: DMatrix<f64>,
}

/// What to build.
#[derive(Debug, Clone, Copy)]
pub struct PlanRequest<'a> {
    /// Role step id.
    pub step: u32,
    /// Linearisation point: the latest motor angles.
    pub theta0: &'a [f64],
    pub references: &'a References,
    /// Must increase from plan to plan.
    pub version: u64,
    pub linearised_tick: u64,
    pub built_ns: u64,
    /// Limit functions in place of task functions.
    pub substitutions: &'a [Substitution],
}

/// Builds plans for one role at one sample period.
#[derive(Clone)]
pub struct PlanBuilder {
    role: Role,
    sample_period_s: f64,
    dob_enabled: bool,
    /// fT_a^{-T} per step, for the dual force map (constant per step, so computed once).
    dual: Vec<Option<DMatrix<f64>>>,
}

impl PlanBuilder {
    /// A builder for `role` at control period `sample_period_s`.
    pub fn new(role: Role, sample_period_s: f64) -> Result<PlanBuilder, PlanBuildError> {
        if !(sample_period_s.is_finite() && sample_period_s > 0.0) {
            return Err(PlanBuildError::SamplePeriod(sample_period_s));
        }
        let dual = role
            .steps
            .iter()
            .map(|s| {
                (role.observer.force_map == ForceMap::Dual)
                    .then(|| svd(&s.function_matrix).pseudoinverse().transpose())
            })
            .collect();
        Ok(PlanBuilder {
            role,
            sample_period_s,
            dob_enabled: true,
            dual,
        })
    }

    /// Feeds the disturbance estimate back (the default) or not (the ablation of the paper's claim).
    pub fn with_dob(mut self, enabled: bool) -> Self {
        self.dob_enabled = enabled;
        self
    }

    pub fn role(&self) -> &Role {
        &self.role
    }

    pub fn sample_period_s(&self) -> f64 {
        self.sample_period_s
    }

    /// Exact function coordinates x_f = fT_a x_a(θ) of `step` (no linearisation).
    pub fn function_coordinates(&self, step: &Step, theta: &[f64]) -> Vec<f64> {
        let xa = DVector::from_vec(self.role.machine.arm_coordinates(theta));
        (&step.function_matrix * xa).as_slice().to_vec()
    }

    /// A plan of `step` at the robot's nominal pose with every reference latched there and no force yet:
    /// what a system at rest runs after activating `step`.
    pub fn build_nominal<const M: usize>(&self, step: u32) -> Result<Box<Plan<M>>, PlanBuildError> {
        let theta0 = self.role.machine.nominal_motor_angles();
        let s = self.role.step(step).map_err(PlanBuildError::UnknownStep)?;
        let refs = References::latch(
            s,
            &self.function_coordinates(s, &theta0),
            &vec![0.0; theta0.len()],
        );
        let mut plan = Plan::<M>::boxed_zeroed();
        let req = PlanRequest {
            step,
            theta0: &theta0,
            references: &refs,
            version: 1,
            linearised_tick: 0,
            built_ns: 0,
            substitutions: &[],
        };
        self.build(&req, &mut plan)?;
        Ok(plan)
    }

    /// Builds, certifies and seals a plan into `plan`. Every check comes before the first write: on error `plan`
    /// is untouched.
    pub fn build<const M: usize>(
        &self,
        req: &PlanRequest,
        plan: &mut Plan<M>,
    ) -> Result<PlanReport, PlanBuildError> {
        self.build_with_products(req, plan).map(|(r, _)| r)
    }

    /// [`PlanBuilder::build`], also returning what the soft loop needs for substitutions until the next build.
    pub fn build_with_products<const M: usize>(
        &self,
        req: &PlanRequest,
        plan: &mut Plan<M>,
    ) -> Result<(PlanReport, BuildProducts), PlanBuildError> {
        let role = &self.role;
        let m = role.motors();
        if m != M {
            return Err(PlanBuildError::MotorCount {
                role: role.name.clone(),
                role_motors: m,
                plan_motors: M,
            });
        }
        let step_index = role.steps.iter().position(|s| s.id == req.step);
        let step = step_index
            .map(|i| &role.steps[i])
            .ok_or_else(|| PlanBuildError::UnknownStep(role.step(req.step).unwrap_err()))?;
        for (what, len) in [
            ("theta0", req.theta0.len()),
            ("x_ref", req.references.x_ref.len()),
            ("v_ref", req.references.v_ref.len()),
            ("f_ref", req.references.f_ref.len()),
        ] {
            if len != m {
                return Err(PlanBuildError::Length {
                    what,
                    found: len,
                    expected: m,
                });
            }
        }
        if let Some(index) = req.theta0.iter().position(|x| !x.is_finite()) {
            return Err(PlanBuildError::NonFiniteState {
                index,
                value: req.theta0[index],
            });
        }
        for (i, f) in step.functions.iter().enumerate() {
            let r = req.references;
            if !(r.x_ref[i].is_finite() && r.v_ref[i].is_finite() && r.f_ref[i].is_finite()) {
                return Err(PlanBuildError::NonFiniteReference {
                    function: f.name.clone(),
                });
            }
        }

        for sub in req.substitutions {
            if sub.row >= m || sub.limit >= role.limits.len() || sub.side.abs() != 1.0 {
                return Err(PlanBuildError::Substitution(format!(
                    "row {} / limit {} / side {} out of range",
                    sub.row, sub.limit, sub.side
                )));
            }
        }
        let robot = &role.machine;
        let task_t = robot.cooperative_jacobian(&step.function_matrix, req.theta0);
        let mut t = task_t.clone();
        for sub in req.substitutions {
            let row = role.limits[sub.limit].variable.mode(robot, req.theta0);
            for (c, v) in row.into_iter().enumerate() {
                t[(sub.row, c)] = v;
            }
        }
        let dec = svd(&t);
        let rank = dec.rank(f64::EPSILON * m as f64 * dec.sigma_max());
        let report = PlanReport {
            rank,
            condition: dec.sigma_max() / dec.sigma_min(),
            sigma_min: dec.sigma_min(),
            sigma_max: dec.sigma_max(),
        };
        if rank < m {
            return Err(PlanBuildError::RankDeficient {
                step: step.id,
                rank,
                motors: m,
                condition: report.condition,
            });
        }

        // f̂_ext,a = −aT_r^{-T} τ̂_reac per arm, then eq. (4) (or its dual) to function forces.
        let to_functions = self.dual[step_index.unwrap_or(0)]
            .as_ref()
            .unwrap_or(&step.function_matrix);
        let task_force_map = robot
            .reaction_force_map(to_functions, req.theta0)
            .map_err(|arm| PlanBuildError::SingularArm { arm })?;
        let mut force_map = task_force_map.clone();
        let mut x_f0 = self.function_coordinates(step, req.theta0);
        for sub in req.substitutions {
            // a limit's law has no force term
            force_map.row_mut(sub.row).fill(0.0);
            x_f0[sub.row] = role.limits[sub.limit].variable.position(robot, req.theta0);
        }

        let mo = &role.motors;
        let ts = self.sample_period_s;
        plan.header.abi_version = ABI_VERSION;
        plan.header.motors = M as u32;
        plan.header.version = req.version;
        plan.header.step = step.id;
        plan.header.substitutions = req.substitutions.len() as u32;
        plan.header.active_limits = req
            .substitutions
            .iter()
            .fold(0, |mask, s| mask | 1u64 << s.limit);
        plan.header.linearised_tick = req.linearised_tick;
        plan.header.built_ns = req.built_ns;
        plan.certificate.rank = rank as u32;
        plan.certificate.functions = m as u32;
        plan.certificate.sigma_max = report.sigma_max;
        plan.certificate.sigma_min = report.sigma_min;
        plan.certificate.condition = report.condition;
        let o = &mut plan.observer;
        o.sample_period_s = ts;
        o.dob_cutoff = role.observer.dob_cutoff;
        o.rfob_cutoff = role.observer.rfob_cutoff;
        o.dob_gain = if self.dob_enabled { 1.0 } else { 0.0 };
        o.friction_inv_epsilon = 1.0 / mo.friction_epsilon;
        plan.theta0.copy_from_slice(req.theta0);
        plan.x_f0.copy_from_slice(&x_f0);
        plan.jacobian.fill_with(|i, j| t[(i, j)]);
        let inverse = dec.pseudoinverse();
        plan.gain.fill_with(|i, j| mo.inertia[i] * inverse[(i, j)]);
        plan.force_map.fill_with(|i, j| force_map[(i, j)]);
        let ft = &mut plan.functions;
        for (i, f) in step.functions.iter().enumerate() {
            write_task_row(f, req.references, i, ft);
        }
        for sub in req.substitutions {
            write_limit_row(&role.limits[sub.limit], sub.limit, sub.side, sub.row, ft);
        }
        let mp = &mut plan.motors;
        mp.inertia.copy_from_slice(&mo.inertia);
        for (f, &j) in mp.rfob_inertia.iter_mut().zip(&mo.inertia) {
            *f = j * role.observer.rfob_inertia_scale;
        }
        mp.tau_max = [mo.tau_max; M];
        mp.coulomb.copy_from_slice(&mo.coulomb);
        mp.viscous.copy_from_slice(&mo.viscous);
        // Gravity at θ0 as the motors feel it (docs/control.md §1).
        mp.known_bias
            .copy_from_slice(&robot.motor_gravity(req.theta0, &role.masses));
        // seal() derives 1/T_s, the low-pass coefficients, J_n/T_s and the laws' constant terms.
        plan.seal();
        Ok((
            report,
            BuildProducts {
                task_jacobian: task_t,
                task_force_map,
                inverse,
            },
        ))
    }
}

/// Row `row` of the function table as task function `f`'s law, at the references in `refs`.
pub fn write_task_row<const M: usize>(
    f: &crate::role::Function,
    refs: &References,
    row: usize,
    ft: &mut fbc_contract::FunctionTable<M>,
) {
    ft.law[row] = f.law as u32;
    ft.priority[row] = f.priority;
    ft.limit[row] = 0;
    ft.a_ff[row] = 0.0;
    ft.kp[row] = f.kp;
    ft.kv[row] = f.kv;
    ft.kf[row] = f.kf;
    ft.x_ref[row] = refs.x_ref[row];
    ft.v_ref[row] = refs.v_ref[row];
    ft.f_ref[row] = refs.f_ref[row];
}

/// Row `row` of the function table as limit `limit`'s law on `side` (docs/control.md §2, performance-limit controllers).
pub fn write_limit_row<const M: usize>(
    limit: &Limit,
    index: usize,
    side: f64,
    row: usize,
    ft: &mut fbc_contract::FunctionTable<M>,
) {
    let hold = limit.hold(side);
    let speed = limit.variable.is_speed();
    ft.law[row] = if speed {
        Law::VelocityLimit
    } else {
        Law::PositionLimit
    } as u32;
    // limits rank above every task function (priorities 1… are the tasks')
    ft.priority[row] = 0;
    ft.limit[row] = index as u32 + 1;
    ft.a_ff[row] = 0.0;
    ft.kp[row] = limit.kp;
    ft.kv[row] = limit.kv;
    ft.kf[row] = 0.0;
    ft.x_ref[row] = if speed { 0.0 } else { hold };
    ft.v_ref[row] = if speed { hold } else { 0.0 };
    ft.f_ref[row] = 0.0;
}
