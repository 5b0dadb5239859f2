//! Plan building: from a role step and the latest motor angles to a certified, sealed [`Plan`].
//!
//! At the linearisation point θ0 (the latest measured motor angles) the builder evaluates the exact kinematics
//! (x_f0 = fT_a x_a(θ0)), the cooperative Jacobian T = fT_r(θ0) (eq. 7), its SVD, the pseudo-inverse and
//! K = M_n T⁺ (eq. 8), and the force map from the RFOB's motor torques to function forces (eq. 4 with
//! F̂_ext,a = −aT_r^{-T} τ̂_reac, docs/control.md §1). A plan whose T is rank-deficient is refused: condition (9) must hold
//! for every plan that reaches the hard loop.

use crate::layers::{Correction, Row, SparseLu, row_dot, sparse_rows};
use crate::limit::Limit;
use crate::linalg::svd;
use crate::role::{ForceMap, Role, Step};
use fbc_contract::{
    ABI_VERSION, ARM_BLOCK, CERTIFICATE_BOUND, CERTIFICATE_EXACT, Law, MAX_CORRECTIONS, PLAN_DENSE,
    PLAN_FACTORED, Plan, Sparse,
};
use nalgebra::{DMatrix, DVector, Matrix6};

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

/// Which form the builder gives its plans (docs/plans.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FormChoice {
    /// The factored form where the step's structure allows it and the machine has more than
    /// [`FACTORED_ABOVE_MOTORS`] motors, the dense form otherwise.
    Auto,
    /// Always dense.
    Dense,
    /// Factored wherever the structure allows it, whatever the size.
    Factored,
}

/// Up to this many motors [`FormChoice::Auto`] builds dense plans: at 18 the dense cycle is the faster
/// (docs/plans.md, "Which form"), and the paper's experiment keeps the bits it always had.
pub const FACTORED_ABOVE_MOTORS: usize = 18;

/// Why a step has no factored form; `supervisor role` reports it.
#[derive(Debug, Clone, PartialEq)]
pub enum Factorable {
    Yes,
    No(String),
}

/// A step's constant layer, fT_a (eq. 7's top), factored once: its rows, the force map's rows, its sparse LU and
/// its singular values.
#[derive(Debug, Clone)]
pub struct StepLayers {
    pub functions: Vec<Row>,
    pub forces: Vec<Row>,
    pub lu: SparseLu,
    pub sigma_max: f64,
    pub sigma_min: f64,
    /// ‖A⁻¹ e_j‖ for each row j of fT_a: with σ_max(B), a lower bound of ‖T⁻¹ e_j‖ that lets a substitution's
    /// rank-safe test turn most rows down without a solve each ([`PlanBuilder::substitute_factored`]).
    pub inverse_column_norms: Vec<f64>,
}

impl StepLayers {
    /// The layers of a step of `role`, or why it has none: the paper's arms (6×6 blocks of aT_r), a square
    /// regular fT_a, factors and force rows within the plan's room.
    pub fn new(
        role: &Role,
        step: &Step,
        to_functions: &DMatrix<f64>,
    ) -> Result<StepLayers, String> {
        let m = role.motors();
        if role.machine.arms().is_none() {
            return Err("robots from URDF have more coordinates than motors".into());
        }
        let a = &step.function_matrix;
        if a.nrows() != m || a.ncols() != m {
            return Err(format!("fT_a is {}×{}, not square", a.nrows(), a.ncols()));
        }
        let lu = SparseLu::factor(a).ok_or("fT_a is singular")?;
        let functions = sparse_rows(a);
        let forces = sparse_rows(to_functions);
        let room = Sparse::<1>::CAPACITY * m;
        let (l, u) = lu.entries();
        for (what, n) in [
            ("fT_a", functions.iter().map(Vec::len).sum::<usize>()),
            ("the force rows", forces.iter().map(Vec::len).sum()),
            ("L", l),
            ("U", u),
        ] {
            if n > room {
                return Err(format!(
                    "{what} has {n} entries, more than the plan's room of {room}"
                ));
            }
        }
        let dec = svd(a);
        let mut e = vec![0.0; m];
        let inverse_column_norms = (0..m)
            .map(|j| {
                e[j] = 1.0;
                let norm = lu.solve(&e).iter().map(|x| x * x).sum::<f64>().sqrt();
                e[j] = 0.0;
                norm
            })
            .collect();
        Ok(StepLayers {
            functions,
            forces,
            lu,
            sigma_max: dec.sigma_max(),
            sigma_min: dec.sigma_min(),
            inverse_column_norms,
        })
    }
}

/// What a full build computed besides the plan, kept by the soft loop until the next build. For a dense plan,
/// the task functions' own rows at θ0 and the inverse of the plan's T (for O(M²) substitutions); for a factored
/// plan, its layers.
#[derive(Debug, Clone, PartialEq)]
pub struct BuildProducts {
    /// [`PLAN_DENSE`] or [`PLAN_FACTORED`].
    pub form: u32,
    /// fT_r of the step's task functions at θ0, before any substitution (eq. 7).
    pub task_jacobian: DMatrix<f64>,
    /// The task functions' force map at θ0 (eq. 4).
    pub task_force_map: DMatrix<f64>,
    /// T⁻¹ (= T⁺) of the plan as built, substitutions included (empty for a factored plan).
    pub inverse: DMatrix<f64>,
    /// A factored plan's task rows of fT_a and of the force map over the arm coordinates (empty for a dense one).
    pub task_rows: Vec<Row>,
    pub task_force_rows: Vec<Row>,
    /// A factored plan's blocks' extreme singular values (σ_max, σ_min), for its substitutions.
    pub block_sigma: Option<(f64, f64)>,
}

impl BuildProducts {
    /// Every task function's speed at ω through `plan` (the plan these products came with), its own row even
    /// where a limit holds it.
    pub fn task_speeds<const M: usize>(&self, plan: &Plan<M>, omega: &[f64; M]) -> Vec<f64> {
        if self.form == PLAN_FACTORED {
            let y = fbc_contract::blocks_times(&plan.layers.arm_jacobian, omega);
            return self.task_rows.iter().map(|r| row_dot(r, &y)).collect();
        }
        dense_rows_times(&self.task_jacobian, omega)
    }

    /// Every task function's force at τ̂_reac through `plan`, as [`BuildProducts::task_speeds`].
    pub fn task_forces<const M: usize>(&self, plan: &Plan<M>, tau_reac: &[f64; M]) -> Vec<f64> {
        if self.form == PLAN_FACTORED {
            let y = fbc_contract::blocks_times(&plan.layers.arm_force, tau_reac);
            return self
                .task_force_rows
                .iter()
                .map(|r| row_dot(r, &y))
                .collect();
        }
        dense_rows_times(&self.task_force_map, tau_reac)
    }
}

/// κ₂(T) of a plan by an SVD of its T, formed from the layers for a factored plan: what decides where the
/// layers' bound is above a cap.
pub fn exact_condition<const M: usize>(plan: &Plan<M>) -> f64 {
    let t = if plan.header.form == PLAN_FACTORED {
        let mut t = DMatrix::zeros(M, M);
        for j in 0..M {
            let mut e = [0.0; M];
            e[j] = 1.0;
            let col = plan.layers.jacobian_times(&e);
            t.column_mut(j).copy_from_slice(&col);
        }
        t
    } else {
        DMatrix::from_fn(M, M, |i, j| plan.jacobian.get(i, j))
    };
    crate::exceptions::condition(&t)
}

/// A factored plan's blocks B (and B⁻¹ from M_n B⁻¹), with their extreme singular values.
pub struct PlanBlocks {
    /// Per arm, B_a and B_a⁻¹.
    pub blocks: Vec<(Matrix6<f64>, Matrix6<f64>)>,
    pub sigma_max: f64,
    pub sigma_min: f64,
}

impl PlanBlocks {
    /// The blocks of a factored plan, with their extreme singular values (σ_max, σ_min) known already (the
    /// build's, [`BuildProducts::block_sigma`]).
    pub fn with_sigma<const M: usize>(
        plan: &Plan<M>,
        (sigma_max, sigma_min): (f64, f64),
    ) -> PlanBlocks {
        PlanBlocks {
            blocks: Self::blocks(plan),
            sigma_max,
            sigma_min,
        }
    }

    fn blocks<const M: usize>(plan: &Plan<M>) -> Vec<(Matrix6<f64>, Matrix6<f64>)> {
        let l = &plan.layers;
        let inertia = &plan.motors.inertia;
        (0..M / ARM_BLOCK)
            .map(|a| {
                let o = ARM_BLOCK * a;
                (
                    Matrix6::from_fn(|r, c| l.arm_jacobian[o + c].0[r]),
                    Matrix6::from_fn(|r, c| l.arm_gain[o + c].0[r] / inertia[o + r]),
                )
            })
            .collect()
    }

    /// The blocks of a factored plan, their singular values from an SVD each.
    pub fn of<const M: usize>(plan: &Plan<M>) -> PlanBlocks {
        let blocks = Self::blocks(plan);
        let (mut sigma_max, mut sigma_min) = (0.0f64, f64::INFINITY);
        for (b, _) in &blocks {
            let sv = b.singular_values();
            sigma_max = sigma_max.max(sv.max());
            sigma_min = sigma_min.min(sv.min());
        }
        PlanBlocks {
            blocks,
            sigma_max,
            sigma_min,
        }
    }

    /// ĉ = B⁻ᵀ t for a row t over the motors that moves one arm's motors only (eq. 13's modes); `None` otherwise.
    pub fn arm_row(&self, t: &[f64]) -> Option<Row> {
        let mut arms = t
            .iter()
            .enumerate()
            .filter(|(_, v)| **v != 0.0)
            .map(|(j, _)| j / ARM_BLOCK);
        let arm = arms.next()?;
        if arms.any(|a| a != arm) {
            return None;
        }
        let o = ARM_BLOCK * arm;
        let part = nalgebra::Vector6::from_fn(|k, _| t[o + k]);
        let c = self.blocks[arm].1.transpose() * part;
        Some(
            (0..ARM_BLOCK)
                .filter(|&k| c[k] != 0.0)
                .map(|k| (o + k, c[k]))
                .collect(),
        )
    }

    fn per_arm(
        &self,
        x: &[f64],
        f: impl Fn(usize, &nalgebra::Vector6<f64>) -> nalgebra::Vector6<f64>,
    ) -> Vec<f64> {
        let mut y = vec![0.0; x.len()];
        for a in 0..self.blocks.len() {
            let o = ARM_BLOCK * a;
            let v = f(a, &nalgebra::Vector6::from_fn(|k, _| x[o + k]));
            y[o..o + ARM_BLOCK].copy_from_slice(v.as_slice());
        }
        y
    }

    /// B⁻¹ x.
    pub fn solve_b(&self, x: &[f64]) -> Vec<f64> {
        self.per_arm(x, |a, v| self.blocks[a].1 * v)
    }
}

/// Sparse rows: a step's own, some of them replaced (the substituted rows), without copying the rest.
#[derive(Clone)]
pub struct Rows<'a> {
    pub base: &'a [Row],
    pub replaced: Vec<(usize, Row)>,
}

impl Rows<'_> {
    /// Row i.
    pub fn get(&self, i: usize) -> &[(usize, f64)] {
        self.replaced
            .iter()
            .find(|(r, _)| *r == i)
            .map_or(&self.base[i][..], |(_, row)| &row[..])
    }

    pub fn len(&self) -> usize {
        self.base.len()
    }

    pub fn is_empty(&self) -> bool {
        self.base.is_empty()
    }
}

/// T = A′ B of a factored plan as an operator, for the substitution's tests and its condition estimate.
pub struct Operator<'a> {
    pub rows: Rows<'a>,
    pub lu: &'a SparseLu,
    pub correction: Option<Correction>,
    pub blocks: &'a PlanBlocks,
}

impl<'a> Operator<'a> {
    /// The operator of a factored plan (the plan in force) of a step whose rows are `base`: the substituted rows
    /// and the correction are read from the plan.
    pub fn of<const M: usize>(
        plan: &Plan<M>,
        base: &'a [Row],
        lu: &'a SparseLu,
        blocks: &'a PlanBlocks,
    ) -> Operator<'a> {
        let l = &plan.layers;
        let k = l.correction_count();
        let mut replaced: Vec<(usize, Row)> = (0..M)
            .filter(|&i| plan.functions.limit[i] != 0)
            .map(|i| (i, Vec::new()))
            .collect();
        let (r, c, v) = l.functions.used();
        for ((&i, &j), &a) in r.iter().zip(c).zip(v) {
            if let Some((_, row)) = replaced.iter_mut().find(|(q, _)| *q == i as usize) {
                row.push((j as usize, a));
            }
        }
        Operator {
            rows: Rows { base, replaced },
            lu,
            correction: (k > 0).then(|| Correction {
                cols: l.correction_cols[..k]
                    .iter()
                    .map(|c| c.0.to_vec())
                    .collect(),
                rows: l.correction_rows[..k]
                    .iter()
                    .map(|c| c.0.to_vec())
                    .collect(),
                change_norm: 0.0,
                inverse_change_norm: 0.0,
            }),
            blocks,
        }
    }

    /// A′⁻¹ b.
    pub fn solve_a(&self, b: &[f64]) -> Vec<f64> {
        let mut z = self.lu.solve(b);
        if let Some(c) = &self.correction {
            c.apply(&mut z, b);
        }
        z
    }

    /// A′⁻ᵀ b = A⁻ᵀ b − Rᵀ (Wᵀ b).
    pub fn solve_a_transposed(&self, b: &[f64]) -> Vec<f64> {
        let mut z = self.lu.solve_transposed(b);
        if let Some(c) = &self.correction {
            for (w, r) in c.cols.iter().zip(&c.rows) {
                let s: f64 = w.iter().zip(b).map(|(x, y)| x * y).sum();
                for (zi, &ri) in z.iter_mut().zip(r) {
                    *zi -= ri * s;
                }
            }
        }
        z
    }

    /// T x = A′ (B x).
    pub fn times(&self, x: &[f64]) -> Vec<f64> {
        let y = self.blocks.per_arm(x, |a, v| self.blocks.blocks[a].0 * v);
        (0..self.rows.len())
            .map(|i| row_dot(self.rows.get(i), &y))
            .collect()
    }

    /// Tᵀ y = Bᵀ (A′ᵀ y).
    pub fn times_transposed(&self, y: &[f64]) -> Vec<f64> {
        let mut z = vec![0.0; y.len()];
        for (i, &yi) in y.iter().enumerate() {
            for &(j, v) in self.rows.get(i) {
                z[j] += v * yi;
            }
        }
        self.blocks
            .per_arm(&z, |a, v| self.blocks.blocks[a].0.transpose() * v)
    }

    /// T⁻¹ x = B⁻¹ A′⁻¹ x.
    pub fn solve(&self, x: &[f64]) -> Vec<f64> {
        self.blocks.solve_b(&self.solve_a(x))
    }

    /// T⁻ᵀ x = A′⁻ᵀ B⁻ᵀ x.
    pub fn solve_transposed(&self, x: &[f64]) -> Vec<f64> {
        let y = self
            .blocks
            .per_arm(x, |a, v| self.blocks.blocks[a].1.transpose() * v);
        self.solve_a_transposed(&y)
    }
}

/// Iterations of [`condition_estimate`]'s power iterations, at most.
pub const ESTIMATE_ITERATIONS: usize = 30;

/// κ₂(T) estimated by power iteration on TᵀT for σ_max and on T⁻¹T⁻ᵀ for 1/σ_min, each to 1e-3 relative or
/// [`ESTIMATE_ITERATIONS`]: a lower bound of κ₂ (each iteration's Rayleigh quotient is), close once converged. It
/// decides a substitution only where the layers' bound is above the policy's cap (the dense form runs an SVD
/// there, 12 ms at 288 motors).
pub fn condition_estimate(t: &Operator) -> f64 {
    let n = t.rows.len();
    let start: Vec<f64> = (0..n)
        .map(|k| 1.0 + 0.1 * ((k as f64) * 0.7).sin())
        .collect();
    let power = |apply: &dyn Fn(&[f64]) -> Vec<f64>| -> f64 {
        let mut x = start.clone();
        let mut last = 0.0;
        for _ in 0..ESTIMATE_ITERATIONS {
            let norm = x.iter().map(|v| v * v).sum::<f64>().sqrt();
            if !(norm > 0.0 && norm.is_finite()) {
                return f64::NAN;
            }
            x.iter_mut().for_each(|v| *v /= norm);
            let y = apply(&x);
            let rayleigh: f64 = x.iter().zip(&y).map(|(a, b)| a * b).sum();
            x = y;
            if (rayleigh - last).abs() <= 1e-3 * rayleigh.abs() {
                return rayleigh;
            }
            last = rayleigh;
        }
        last
    };
    let big = power(&|x| t.times_transposed(&t.times(x)));
    let inverse = power(&|x| t.solve(&t.solve_transposed(x)));
    (big * inverse).sqrt()
}

/// Writes a Woodbury correction into a plan's layers (the room past it is neither hashed nor read).
fn write_correction<const M: usize>(l: &mut fbc_contract::Layers<M>, c: &Correction) {
    l.corrections = c.rows.len().min(MAX_CORRECTIONS) as u64;
    for (k, (r, w)) in c.rows.iter().zip(&c.cols).take(MAX_CORRECTIONS).enumerate() {
        l.correction_rows[k].copy_from_slice(&r[..M]);
        l.correction_cols[k].copy_from_slice(&w[..M]);
    }
}

/// The entries (row, column, value) of sparse rows, row by row.
fn entries(rows: &[Row]) -> impl Iterator<Item = (usize, usize, f64)> + '_ {
    rows.iter()
        .enumerate()
        .flat_map(|(i, r)| r.iter().map(move |&(j, v)| (i, j, v)))
}

/// The entries of sparse rows taken in turns, the k-th entry of every row before any (k + 1)-th: a product down the
/// list then adds to a row's sum at most once per turn, so that the additions to one row are not a chain through
/// memory, one after the other. In row order (CSR-like), S x over the paper's fT_a at 72 motors (138 entries) took
/// 324 ns, 2.3 ns an entry: a sum row's twelve entries waited on each other's stores.
fn interleaved(rows: &[Row]) -> Vec<(usize, usize, f64)> {
    in_turns(&rows.iter().map(|r| &r[..]).collect::<Vec<_>>())
}

/// [`interleaved`] for rows with some replaced.
fn interleaved_rows(rows: &Rows) -> Vec<(usize, usize, f64)> {
    in_turns(&(0..rows.len()).map(|i| rows.get(i)).collect::<Vec<_>>())
}

/// Each turn visits only the rows with an entry left (after two turns, the paper's sum rows alone). The rows of
/// more than two entries are taken in turns apart and spread evenly through the rest: taken in the same turns, the
/// last turns of the paper's fT_a held its three centroid rows alone (at 72 motors twelve entries each, ten turns
/// of three), and each turn waited on the one before it through memory. Every row's entries stay in their order,
/// so each row's sum is the same.
fn in_turns(rows: &[&[(usize, f64)]]) -> Vec<(usize, usize, f64)> {
    let turns = |long: bool| {
        let mut out = Vec::new();
        let mut live: Vec<usize> = (0..rows.len())
            .filter(|&i| !rows[i].is_empty() && (rows[i].len() > 2) == long)
            .collect();
        let mut k = 0;
        while !live.is_empty() {
            out.extend(live.iter().map(|&i| (i, rows[i][k].0, rows[i][k].1)));
            k += 1;
            live.retain(|&i| rows[i].len() > k);
        }
        out
    };
    let (short, long) = (turns(false), turns(true));
    let (a, b) = (short.len(), long.len());
    let mut out = Vec::with_capacity(a + b);
    let (mut i, mut j) = (0, 0);
    while i < a || j < b {
        // the next long entry when the long ones are no further along than the short ones (j / b ≤ i / a)
        if j < b && (i == a || j * a <= i * b) {
            out.push(long[j]);
            j += 1;
        } else {
            out.push(short[i]);
            i += 1;
        }
    }
    out
}

/// Each row of `m` times `v`, summed in the row's order.
fn dense_rows_times(m: &DMatrix<f64>, v: &[f64]) -> Vec<f64> {
    (0..m.nrows())
        .map(|i| m.row(i).iter().zip(v).map(|(a, b)| a * b).sum())
        .collect()
}

/// Why a factored build gave way to a dense one.
enum NotFactored {
    /// A limit's mode spans more than one arm, or there are more substitutions than the plan corrects.
    Structure,
    /// The bound from the layers does not certify rank M; the dense build's SVD decides.
    Certificate,
    Error(PlanBuildError),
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
    /// Per step, its factored layer, or why it has none.
    layers: Vec<Result<StepLayers, String>>,
    form: FormChoice,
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
        let layers = role
            .steps
            .iter()
            .zip(&dual)
            .map(|(s, d): (&Step, &Option<DMatrix<f64>>)| {
                StepLayers::new(&role, s, d.as_ref().unwrap_or(&s.function_matrix))
            })
            .collect();
        Ok(PlanBuilder {
            role,
            sample_period_s,
            dob_enabled: true,
            dual,
            layers,
            form: FormChoice::Auto,
        })
    }

    /// Step `step`'s factored layer, if it has one.
    pub fn step_layers(&self, step: u32) -> Option<&StepLayers> {
        let i = self.role.steps.iter().position(|s| s.id == step)?;
        self.layers[i].as_ref().ok()
    }

    /// Which form the plans take ([`FormChoice::Auto`] by default).
    pub fn with_form(mut self, form: FormChoice) -> Self {
        self.form = form;
        self
    }

    /// Whether step `step`'s plans are factored (before substitutions, which may need the dense form), and why
    /// not.
    pub fn step_form(&self, step: u32) -> Result<u32, String> {
        let i = self
            .role
            .steps
            .iter()
            .position(|s| s.id == step)
            .ok_or_else(|| self.role.step(step).unwrap_err())?;
        let m = self.role.motors();
        match (&self.layers[i], self.form) {
            (_, FormChoice::Dense) => Err("dense form asked for".into()),
            (Err(why), _) => Err(why.clone()),
            (Ok(_), FormChoice::Auto) if m <= FACTORED_ABOVE_MOTORS => Err(format!(
                "{m} motors: the dense form is the faster up to {FACTORED_ABOVE_MOTORS}"
            )),
            (Ok(_), _) => Ok(PLAN_FACTORED),
        }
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
        if self.step_form(step.id).is_ok()
            && let Some(Ok(layers)) = step_index.map(|i| &self.layers[i])
        {
            match self.build_factored(req, step, layers, plan) {
                Ok((report, block_sigma)) => {
                    return Ok((
                        report,
                        BuildProducts {
                            form: PLAN_FACTORED,
                            task_jacobian: DMatrix::zeros(0, 0),
                            task_force_map: DMatrix::zeros(0, 0),
                            inverse: DMatrix::zeros(0, 0),
                            task_rows: layers.functions.clone(),
                            task_force_rows: layers.forces.clone(),
                            block_sigma: Some(block_sigma),
                        },
                    ));
                }
                Err(NotFactored::Error(e)) => return Err(e),
                Err(NotFactored::Structure | NotFactored::Certificate) => {}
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

        self.fill_common(req, step, &report, &x_f0, plan);
        plan.header.form = PLAN_DENSE;
        plan.header.certificate = CERTIFICATE_EXACT;
        plan.jacobian.fill_with(|i, j| t[(i, j)]);
        let inverse = dec.pseudoinverse();
        let mo = &role.motors;
        plan.gain.fill_with(|i, j| mo.inertia[i] * inverse[(i, j)]);
        plan.force_map.fill_with(|i, j| force_map[(i, j)]);
        // seal() derives 1/T_s, the low-pass coefficients, J_n/T_s and the laws' constant terms.
        plan.seal();
        Ok((
            report,
            BuildProducts {
                form: PLAN_DENSE,
                task_jacobian: task_t,
                task_force_map,
                inverse,
                task_rows: Vec::new(),
                task_force_rows: Vec::new(),
                block_sigma: None,
            },
        ))
    }

    /// Function-mode substitution on a factored plan in force (docs/plans.md, "Substitutions"): limit `limit` on
    /// `side` takes the first of `candidates` (lowest priority first) that the rank-safe test admits,
    /// |c_j| ≥ ε ‖t_PL‖ ‖b_j‖ with c = T⁻ᵀ t_PL and b_j = T⁻¹ e_j computed through the layers (T⁻ᵀ t_PL =
    /// A′⁻ᵀ ĉ, ĉ = B⁻ᵀ t_PL on one arm), and whose condition is admitted: the layers' bound within the policy's cap,
    /// or else an estimate of κ₂(T′) by power iteration ([`condition_estimate`]) within the cap or no worse than
    /// the plan in force's. The plan in force is copied into `out` and updated there: the row of A′, the
    /// Woodbury correction with one more row, the force row emptied, the limit's law, the certificate. Its blocks
    /// and the step's LU are kept: nothing pose-dependent is recomputed. Returns the row, its coefficient c_j
    /// (det T′ = c_j det T) and the report.
    #[allow(clippy::too_many_arguments)]
    pub fn substitute_factored<const M: usize>(
        &self,
        plan: &Plan<M>,
        limit: usize,
        side: f64,
        candidates: &[usize],
        policy: &crate::exceptions::Policy,
        in_force: &[Substitution],
        block_sigma: Option<(f64, f64)>,
        out: &mut Plan<M>,
    ) -> Result<(usize, f64, PlanReport), PlanBuildError> {
        let role = &self.role;
        let refuse = |why: &str| PlanBuildError::Substitution(why.to_string());
        if plan.header.form != PLAN_FACTORED || limit >= role.limits.len() {
            return Err(refuse("not a factored plan, or no such limit"));
        }
        if in_force.len() >= MAX_CORRECTIONS {
            return Err(refuse("the plan corrects no more rows"));
        }
        let index = role
            .steps
            .iter()
            .position(|s| s.id == plan.header.step)
            .ok_or_else(|| refuse("the plan's step is not the role's"))?;
        let Ok(layers) = &self.layers[index] else {
            return Err(refuse("the plan's step has no factored layer"));
        };
        let blocks = match block_sigma {
            Some(sigma) => PlanBlocks::with_sigma(plan, sigma),
            None => PlanBlocks::of(plan),
        };
        let t_pl = role.limits[limit]
            .variable
            .mode(&role.machine, &plan.theta0);
        let t_norm = t_pl.iter().map(|x| x * x).sum::<f64>().sqrt();
        let Some(c_hat) = blocks.arm_row(&t_pl) else {
            return Err(refuse("the limit's mode moves more than one arm"));
        };
        let current = Operator::of(plan, &layers.functions, &layers.lu, &blocks);
        // c = T⁻ᵀ t_PL = A′⁻ᵀ ĉ
        let mut dense_c = vec![0.0; M];
        for &(j, v) in &c_hat {
            dense_c[j] = v;
        }
        let c = current.solve_a_transposed(&dense_c);
        let mut rows: Vec<usize> = in_force.iter().map(|s| s.row).collect();
        let mut new_rows: Vec<Row> = rows.iter().map(|&r| current.rows.get(r).to_vec()).collect();
        rows.push(0);
        new_rows.push(c_hat.clone());
        let mut in_force_estimate: Option<f64> = None;
        // ‖b_j‖ ≥ 1/σ_max(T): a coefficient below ε ‖t_PL‖ / σ_max fails the test whatever b_j is, and most rows
        // fail it so (a limit on one arm leaves the other arms' rows at c_j = 0): no solve for them.
        let floor = policy.tolerance * t_norm / plan.certificate.sigma_max;
        // With no correction in force, b_j = B⁻¹ A⁻¹ e_j and ‖b_j‖ ≥ ‖A⁻¹ e_j‖ / σ_max(B), the step's own column
        // norms: at 288 motors this turns down 47 of the 49 rows the floor lets through for an elbow limit (rows
        // of other arms coupled to it through the grasp's centroid, |c_j| ≈ 5e-6), each a solve of ~4 µs. The
        // margin keeps the bound below the true one through the rounding of the norms.
        let column_floor =
            |j: usize| match (in_force.is_empty(), layers.inverse_column_norms.get(j)) {
                (true, Some(&n)) => (1.0 - 1e-9) * policy.tolerance * t_norm * n / blocks.sigma_max,
                _ => 0.0,
            };
        for &j in candidates {
            if in_force.iter().any(|s| s.row == j)
                || !crate::exceptions::at_least(c[j].abs(), floor)
                || !crate::exceptions::at_least(c[j].abs(), column_floor(j))
            {
                continue;
            }
            // b_j = B⁻¹ A′⁻¹ e_j
            let mut e = vec![0.0; M];
            e[j] = 1.0;
            let b = blocks.solve_b(&current.solve_a(&e));
            let threshold = policy.tolerance * t_norm * b.iter().map(|x| x * x).sum::<f64>().sqrt();
            if !crate::exceptions::at_least(c[j].abs(), threshold) {
                continue;
            }
            *rows.last_mut().unwrap_or(&mut 0) = j;
            let Some(correction) = Correction::new(&layers.lu, &layers.functions, &rows, &new_rows)
            else {
                continue;
            };
            let a_max = layers.sigma_max + correction.change_norm;
            let a_inv = 1.0 / layers.sigma_min + correction.inverse_change_norm;
            let (sigma_max, sigma_min) = (a_max * blocks.sigma_max, blocks.sigma_min / a_inv);
            if !crate::exceptions::at_least(sigma_min, f64::EPSILON * M as f64 * sigma_max)
                || sigma_min == 0.0
            {
                continue;
            }
            let bound = sigma_max / sigma_min;
            let after = Operator {
                rows: Rows {
                    base: &layers.functions,
                    replaced: rows.iter().copied().zip(new_rows.iter().cloned()).collect(),
                },
                lu: &layers.lu,
                correction: Some(correction),
                blocks: &blocks,
            };
            let admitted = crate::exceptions::at_least(policy.condition_max, bound) || {
                let estimate = condition_estimate(&after);
                crate::exceptions::admits(policy, estimate, || {
                    *in_force_estimate.get_or_insert_with(|| condition_estimate(&current))
                })
            };
            if !admitted {
                continue;
            }
            // write: the plan in force, then the changes
            out.assign_active(plan);
            let l = &mut out.layers;
            let forces = Rows {
                base: &layers.forces,
                replaced: rows.iter().map(|&r| (r, Vec::new())).collect(),
            };
            let (Some(_), Some(_)) = (
                l.functions.fill(interleaved_rows(&after.rows)),
                l.forces.fill(interleaved_rows(&forces)),
            ) else {
                return Err(refuse("the substituted rows do not fit the plan's room"));
            };
            let Some(correction) = &after.correction else {
                continue;
            };
            write_correction(l, correction);
            out.x_f0[j] = role.limits[limit]
                .variable
                .position(&role.machine, &plan.theta0);
            write_limit_row(&role.limits[limit], limit, side, j, &mut out.functions);
            out.header.substitutions = rows.len() as u32;
            out.header.active_limits = in_force
                .iter()
                .fold(1u64 << limit, |m, s| m | 1u64 << s.limit);
            let report = PlanReport {
                rank: M,
                condition: bound,
                sigma_min,
                sigma_max,
            };
            let cert = &mut out.certificate;
            cert.sigma_max = sigma_max;
            cert.sigma_min = sigma_min;
            cert.condition = bound;
            out.header.version = plan.header.version + 1;
            out.seal();
            return Ok((j, c[j], report));
        }
        Err(refuse(
            "no task row can be displaced with a certified, well-conditioned plan",
        ))
    }

    /// Everything both forms share: the header, the certificate's figures, the observers, θ0 and x_f0, the function
    /// table and the motors.
    fn fill_common<const M: usize>(
        &self,
        req: &PlanRequest,
        step: &Step,
        report: &PlanReport,
        x_f0: &[f64],
        plan: &mut Plan<M>,
    ) {
        let role = &self.role;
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
        plan.certificate.rank = report.rank as u32;
        plan.certificate.functions = M as u32;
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
        plan.x_f0.copy_from_slice(x_f0);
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
            .copy_from_slice(&role.machine.motor_gravity(req.theta0, &role.masses));
    }

    /// The factored plan (docs/plans.md): B's blocks at θ0 and their inverses, A′ with the substituted rows
    /// ĉ = t_PL B⁻¹ (each on one arm), the Woodbury correction, and a certificate bound from the layers:
    /// σ_max(T) ≤ σ_max(A′) max σ_max(B_a), σ_min(T) ≥ σ_min(A′) min σ_min(B_a), with σ(A) exact from the step's SVD
    /// and, after substitutions, σ_max(A′) ≤ σ_max(A) + ‖V‖_F and 1/σ_min(A′) ≤ 1/σ_min(A) + ‖W‖_F ‖R‖_F.
    fn build_factored<const M: usize>(
        &self,
        req: &PlanRequest,
        step: &Step,
        layers: &StepLayers,
        plan: &mut Plan<M>,
    ) -> Result<(PlanReport, (f64, f64)), NotFactored> {
        let role = &self.role;
        let Some(robot) = role.machine.arms() else {
            return Err(NotFactored::Structure);
        };
        if req.substitutions.len() > MAX_CORRECTIONS {
            return Err(NotFactored::Structure);
        }
        let blocks = fbc_model::arm_to_motor_transform(robot, req.theta0);
        let mut inverses: Vec<Matrix6<f64>> = Vec::with_capacity(blocks.len());
        let (mut b_max, mut b_min) = (0.0f64, f64::INFINITY);
        for (arm, b) in blocks.iter().enumerate() {
            let inv = b
                .try_inverse()
                .ok_or(NotFactored::Error(PlanBuildError::SingularArm { arm }))?;
            inverses.push(inv);
            let sv = b.singular_values();
            b_max = b_max.max(sv.max());
            b_min = b_min.min(sv.min());
        }
        // the substituted rows over the arm coordinates: ĉ = B_a^{-T} t_PL,a on the one arm a the mode moves
        let mut rows: Vec<usize> = Vec::with_capacity(req.substitutions.len());
        let mut new_rows: Vec<Row> = Vec::with_capacity(req.substitutions.len());
        for sub in req.substitutions {
            let t_pl = role.limits[sub.limit]
                .variable
                .mode(&role.machine, req.theta0);
            let mut arms = t_pl
                .iter()
                .enumerate()
                .filter(|(_, v)| **v != 0.0)
                .map(|(j, _)| j / ARM_BLOCK);
            let Some(arm) = arms.next() else {
                return Err(NotFactored::Structure);
            };
            if arms.any(|a| a != arm) {
                return Err(NotFactored::Structure);
            }
            let part = nalgebra::Vector6::from_fn(|k, _| t_pl[ARM_BLOCK * arm + k]);
            let c = inverses[arm].transpose() * part;
            new_rows.push(
                (0..ARM_BLOCK)
                    .filter(|&k| c[k] != 0.0)
                    .map(|k| (ARM_BLOCK * arm + k, c[k]))
                    .collect(),
            );
            rows.push(sub.row);
        }
        let correction = if rows.is_empty() {
            None
        } else {
            Some(
                Correction::new(&layers.lu, &layers.functions, &rows, &new_rows).ok_or(
                    NotFactored::Error(PlanBuildError::RankDeficient {
                        step: step.id,
                        rank: M - 1,
                        motors: M,
                        condition: f64::INFINITY,
                    }),
                )?,
            )
        };
        let (a_max, a_inv) = match &correction {
            None => (layers.sigma_max, 1.0 / layers.sigma_min),
            Some(c) => (
                layers.sigma_max + c.change_norm,
                1.0 / layers.sigma_min + c.inverse_change_norm,
            ),
        };
        let sigma_max = a_max * b_max;
        let sigma_min = b_min / a_inv;
        // NaN fails this too
        if !crate::exceptions::at_least(sigma_min, f64::EPSILON * M as f64 * sigma_max)
            || sigma_min == 0.0
        {
            return Err(NotFactored::Certificate);
        }
        let report = PlanReport {
            rank: M,
            condition: sigma_max / sigma_min,
            sigma_min,
            sigma_max,
        };
        let mut functions = layers.functions.clone();
        let mut forces = layers.forces.clone();
        for (&r, new) in rows.iter().zip(&new_rows) {
            functions[r] = new.clone();
            forces[r].clear();
        }
        // x_f0 = fT_a x_a(θ0), a limit's row its variable's position
        let xa = role.machine.arm_coordinates(req.theta0);
        let mut x_f0: Vec<f64> = layers.functions.iter().map(|r| row_dot(r, &xa)).collect();
        for sub in req.substitutions {
            x_f0[sub.row] = role.limits[sub.limit]
                .variable
                .position(&role.machine, req.theta0);
        }
        // every check is done: write
        let l = &mut plan.layers;
        let (Some(_), Some(_), Some(_), Some(_)) = (
            l.functions.fill(interleaved(&functions)),
            l.forces.fill(interleaved(&forces)),
            l.lower.fill(entries(&layers.lu.lower)),
            // U by rows descending, each row divided by its pivot (Layers::solve)
            l.upper.fill((0..M).rev().flat_map(|k| {
                let d = layers.lu.pivot[k];
                layers.lu.upper[k].iter().map(move |&(j, v)| (k, j, v / d))
            })),
        ) else {
            return Err(NotFactored::Structure);
        };
        let inertia = &role.motors.inertia;
        for (a, (b, inv)) in blocks.iter().zip(&inverses).enumerate() {
            for c in 0..ARM_BLOCK {
                let j = ARM_BLOCK * a + c;
                let mut jac = [0.0; 8];
                let mut gain = [0.0; 8];
                let mut force = [0.0; 8];
                for r in 0..ARM_BLOCK {
                    jac[r] = b[(r, c)];
                    gain[r] = inertia[ARM_BLOCK * a + r] * inv[(r, c)];
                    force[r] = -inv[(c, r)];
                }
                l.arm_jacobian[j].0 = jac;
                l.arm_gain[j].0 = gain;
                l.arm_force[j].0 = force;
            }
        }
        for k in 0..M {
            l.inv_pivot[k] = 1.0 / layers.lu.pivot[k];
            l.row_order[k] = layers.lu.row_order[k] as u32;
            l.col_position[layers.lu.col_order[k]] = k as u32;
        }
        l.reserved = [0; 3];
        match &correction {
            Some(c) => write_correction(l, c),
            None => write_correction(
                l,
                &Correction {
                    cols: Vec::new(),
                    rows: Vec::new(),
                    change_norm: 0.0,
                    inverse_change_norm: 0.0,
                },
            ),
        }
        self.fill_common(req, step, &report, &x_f0, plan);
        plan.header.form = PLAN_FACTORED;
        plan.header.certificate = CERTIFICATE_BOUND;
        plan.seal();
        Ok((report, (b_max, b_min)))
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
