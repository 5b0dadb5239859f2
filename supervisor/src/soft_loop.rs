//! The supervisor's soft loop: the active step, its latched references, the plan refreshed at the latest motor
//! angles, and exception handling — performance limits watched every period, substituted in and released (paper
//! §III-C, docs/control.md §5). The in-process runner and the supervisor daemon both drive this.
//!
//! A substitution or release is made on the plan in force with an O(M²) Sherman–Morrison update and published at
//! once; the next period's full build (faer's SVD at the new linearisation point, with the substitutions in its
//! request) re-syncs it, and first checks the update against a fresh pseudo-inverse at the same pose, recording the
//! error and the exact rank and condition in the event.

use crate::exceptions::{
    EventKind, ExceptionEvent, Refusal, admits, coefficients, condition, condition_after,
    substitute,
};
use crate::excitation::Excitation;
use crate::linalg::svd;
use crate::plan::{
    BuildProducts, PlanBuildError, PlanBuilder, PlanRequest, References, Substitution,
    write_limit_row, write_task_row,
};
use fbc_contract::{Law, MotorState, Plan};
use nalgebra::DMatrix;

/// Sets every GR row's force reference to its command at time `t`, its ramp having started at `since`, above its
/// tare.
fn set_grasp_commands(
    step: &crate::role::Step,
    since: &[Option<f64>],
    tare: &[f64],
    t: f64,
    refs: &mut References,
) {
    for (i, f) in step.functions.iter().enumerate() {
        if let (Some(g), Some(t0)) = (f.grasp, since[i]) {
            refs.f_ref[i] = g.at(t - t0) + tare[i];
        }
    }
}

/// Sets every VC row's speed reference on its return after a safe stop: from the speed it had to the role's over
/// `ramp_s`, linearly; a finished return is dropped.
fn set_speed_commands(
    step: &crate::role::Step,
    ramp: &mut [Option<(f64, f64)>],
    ramp_s: f64,
    t: f64,
    refs: &mut References,
) {
    for (i, f) in step.functions.iter().enumerate() {
        let Some((t0, from)) = ramp[i] else { continue };
        let k = if ramp_s > 0.0 {
            ((t - t0) / ramp_s).clamp(0.0, 1.0)
        } else {
            1.0
        };
        refs.v_ref[i] = from + (f.v_ref - from) * k;
        if k >= 1.0 {
            ramp[i] = None;
        }
    }
}

/// The record of limit `l` engaging on `side` (a substitution until told otherwise), its variable at `value`,
/// watched at `watched`, for an M-motor plan.
#[allow(clippy::too_many_arguments)]
fn substitution_event(
    role: &crate::role::Role,
    l: usize,
    side: f64,
    value: f64,
    watched: f64,
    tick: u64,
    t: f64,
    motors: usize,
) -> ExceptionEvent {
    let limit = &role.limits[l];
    ExceptionEvent {
        t,
        tick,
        kind: EventKind::Substituted,
        limit: limit.name.clone(),
        variable: limit.variable_text.clone(),
        value,
        stopping_point: watched,
        bound: limit.bound_on(side),
        displaced: None,
        rule: role.policy.rule,
        coefficient: None,
        rank_after: motors,
        cond_after: None,
        update_error: None,
        plan_version: 0,
        reason: None,
    }
}

/// How many exception events a soft loop keeps (the newest; see `SoftLoop::trim_events`).
pub const EVENT_HISTORY: usize = 4096;

/// Counters and extremes over the plans built.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SoftLoopStats {
    pub plans_built: u64,
    pub plans_refused: u64,
    pub rank_min: u32,
    pub condition_min: f64,
    pub condition_max: f64,
    /// Limit functions substituted in, crossings refused (once per crossing, however often it is tried again),
    /// displaced functions released.
    pub substitutions: u64,
    pub refusals: u64,
    pub releases: u64,
}

/// The soft loop of one supervisor.
pub struct SoftLoop<const M: usize> {
    builder: PlanBuilder,
    step: u32,
    references: References,
    /// Per function row: since when its GR law has been in force (None for other laws). A GR function that stays
    /// GR across a step switch keeps its time, so its force command does not restart its ramp.
    grasp_since: Vec<Option<f64>>,
    /// Per GR row with `tare`: the RFOB's reading when the law took over, which its command is added to (0
    /// otherwise). Kept across a step switch with the ramp's time.
    grasp_tare: Vec<f64>,
    /// Per VC function, the return of its speed reference after a safe stop: (start time, speed it starts from).
    speed_ramp: Vec<Option<(f64, f64)>>,
    /// The drives were in their safe stop at the last refresh.
    stopped: bool,
    /// When the start step's force latches are taken again: SC's F₀ and a tared GR's tare, latched at the start
    /// from observers that had read nothing yet, are re-taken once they have converged (docs/control.md §2,
    /// "The start"). None once taken, after a step switch, and after a takeover.
    start_latch: Option<f64>,
    /// Where the next refresh builds, so that a build that fails leaves the plan in force as it was.
    spare: Option<Box<Plan<M>>>,
    next_version: u64,
    plan: Box<Plan<M>>,
    stats: SoftLoopStats,
    /// Limit functions in the plan in force, in the order they engaged.
    substitutions: Vec<Substitution>,
    /// The last full build's task rows and the inverse of the plan in force.
    products: Option<BuildProducts>,
    /// Per limit: crossed, but refused. The refusal is recorded once until the variable is back inside; the
    /// substitution is tried again every period meanwhile, since the pose, and with it T, changes.
    refused: Vec<bool>,
    events: Vec<ExceptionEvent>,
    /// Events whose Sherman–Morrison update the next refresh checks against a fresh SVD.
    unverified: Vec<usize>,
    /// The identification's excitation, and the references its step latched (taken at its first refresh).
    excitation: Option<Excitation>,
    excitation_base: Option<References>,
    /// How long each plan took to build, newest last \[µs\] (at most [`BUILD_HISTORY`]).
    build_us: Vec<f64>,
}

/// How many plan build times a soft loop keeps (the newest; 512 KB, allocated at the start): a 13-s run at 1 kHz
/// keeps them all, a daemon the last 48 to 64 thousand.
pub const BUILD_HISTORY: usize = 1 << 16;

/// p50, p99 and max of a sample \[µs\], as `summary.json` and `supervisor status` report them.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Quantiles {
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
    pub count: usize,
}

impl Quantiles {
    /// The quantiles of `v` (nearest rank); `None` for no samples.
    pub fn of(v: &[f64]) -> Option<Quantiles> {
        if v.is_empty() {
            return None;
        }
        let mut s = v.to_vec();
        s.sort_by(f64::total_cmp);
        let at = |q: f64| s[((s.len() - 1) as f64 * q).round() as usize];
        Some(Quantiles {
            p50: at(0.5),
            p99: at(0.99),
            max: s[s.len() - 1],
            count: s.len(),
        })
    }
}

impl<const M: usize> SoftLoop<M> {
    /// Starts in `step` at `state` (time `t`), with references latched there and no force yet.
    pub fn start(
        builder: PlanBuilder,
        step: u32,
        state: &MotorState<M>,
        t: f64,
    ) -> Result<Self, PlanBuildError> {
        Self::start_at_version(builder, step, state, t, 1)
    }

    /// Like [`SoftLoop::start`], numbering plans from `first_version`: a supervisor that takes over from one that
    /// died continues above the version rt-core runs, which rt-core would otherwise refuse as stale.
    pub fn start_at_version(
        builder: PlanBuilder,
        step: u32,
        state: &MotorState<M>,
        t: f64,
        first_version: u64,
    ) -> Result<Self, PlanBuildError> {
        let mut s = SoftLoop {
            builder,
            step,
            references: References {
                x_ref: vec![0.0; M],
                v_ref: vec![0.0; M],
                f_ref: vec![0.0; M],
            },
            grasp_since: vec![None; M],
            grasp_tare: vec![0.0; M],
            speed_ramp: vec![None; M],
            stopped: false,
            start_latch: None,
            spare: None,
            next_version: first_version.max(1),
            plan: Plan::<M>::boxed_zeroed(),
            stats: SoftLoopStats {
                plans_built: 0,
                plans_refused: 0,
                rank_min: u32::MAX,
                condition_min: f64::INFINITY,
                condition_max: 0.0,
                substitutions: 0,
                refusals: 0,
                releases: 0,
            },
            substitutions: Vec::new(),
            products: None,
            refused: Vec::new(),
            events: Vec::new(),
            unverified: Vec::new(),
            excitation: None,
            excitation_base: None,
            // the whole history at once: it never grows after the start (tests/tests/supervisor_memory.rs)
            build_us: Vec::with_capacity(BUILD_HISTORY),
        };
        s.refused = vec![false; s.builder.role().limits.len()];
        s.switch_step(step, state, &[0.0; M], t)?;
        s.start_latch = Some(t + s.builder.role().observer.settle_s());
        Ok(s)
    }

    /// Takes over a running rt-core whose supervisor died, from its latest telemetry `tel` (of the same `step`),
    /// plans numbered from `first_version`. The plan in force is continued, not re-latched: every limit stays in
    /// the row it holds there (`tel.row_limit`), and every task law gives, at the handover, the u_f the cycle
    /// gave (bumpless transfer): with u = b − K_p x − K_v ẋ + K_f f, b is solved from the telemetry's u_f and the
    /// new plan's x, ẋ and f at the same state. So RC and SC keep the errors they were correcting (latching them
    /// afresh would drop them, and the torques they were asking for), GR keeps its command on its ramp, and the
    /// release tests see the laws the dead supervisor had. Only the frozen plan's linearisation drift moves into
    /// the references. SC's force reference is the force measured now, its position reference what then
    /// reproduces u. A GR row displaced by a limit resumes at its full command.
    pub fn take_over(
        builder: PlanBuilder,
        step: u32,
        state: &MotorState<M>,
        tel: &fbc_contract::Telemetry<M>,
        t: f64,
        first_version: u64,
    ) -> Result<Self, PlanBuildError> {
        let mut s = Self::start_at_version(builder, step, state, t, first_version)?;
        let role = s.builder.role();
        let st = role.step(step).map_err(PlanBuildError::UnknownStep)?;
        let mut subs = Vec::new();
        for (row, &code) in tel.row_limit.iter().enumerate() {
            if code == 0 {
                continue;
            }
            let l = code as usize - 1;
            let limit = role.limits.get(l).ok_or_else(|| {
                PlanBuildError::Substitution(format!(
                    "the running plan holds limit {l} in row {row}; this role has {} limits",
                    role.limits.len()
                ))
            })?;
            let side = match limit.bound {
                crate::limit::Bound::Upper(_) => 1.0,
                crate::limit::Bound::Lower(_) => -1.0,
                crate::limit::Bound::Magnitude(_) => {
                    let v = limit
                        .variable
                        .value(&role.machine, &state.theta[..], &state.omega[..]);
                    if v < 0.0 { -1.0 } else { 1.0 }
                }
            };
            subs.push(Substitution {
                row,
                limit: l,
                side,
            });
        }
        // x, ẋ and f of the task rows in the new plan's terms (start_at_version built it at this state)
        let x_new = s.builder.function_coordinates(st, &state.theta[..]);
        let v_new = fbc_kernel::plan_speeds(&s.plan, &state.omega);
        let f_new = fbc_kernel::plan_forces(&s.plan, &tel.tau_reac);
        let mut refs = s.references.clone();
        let mut since = vec![None; M];
        let mut tare = vec![0.0; M];
        for (i, f) in st.functions.iter().enumerate() {
            let displaced = tel.row_limit[i] != 0;
            if let Some(g) = f.grasp {
                let frac = if displaced || f.kf <= 0.0 || g.force == 0.0 {
                    1.0
                } else {
                    // GR: b = K_v v_ref − K_f f_cmd
                    let b = tel.u_f[i] + f.kv * v_new[i] - f.kf * f_new[i];
                    let cmd = (f.kv * refs.v_ref[i] - b) / f.kf;
                    if !cmd.is_finite() {
                        1.0
                    } else if g.tare {
                        // the command and its tare cannot be told apart: the ramp is taken as done, and the rest
                        // of the command as the tare, exact once the ramp has run (docs/control.md §2)
                        tare[i] = cmd - g.force;
                        1.0
                    } else {
                        (cmd / g.force).clamp(0.0, 1.0)
                    }
                };
                since[i] = Some(t - frac * g.ramp_s);
                continue;
            }
            if displaced {
                continue;
            }
            let b = tel.u_f[i] + f.kp * x_new[i] + f.kv * v_new[i] - f.kf * f_new[i];
            if f.law == Law::VelocityControl && f.kv > 0.0 {
                // VC: b = K_v v_ref; a speed reference still on its way back after a safe stop goes on from there
                let v_ref = b / f.kv;
                if v_ref.is_finite() && (v_ref - f.v_ref).abs() > 1e-9 * f.v_ref.abs().max(1.0) {
                    refs.v_ref[i] = v_ref;
                    s.speed_ramp[i] = Some((t, v_ref));
                }
                continue;
            }
            if f.kp <= 0.0 || f.reference.is_some() {
                continue;
            }
            let f_ref = if f.law == Law::SpringCoupling {
                f_new[i]
            } else {
                refs.f_ref[i]
            };
            let x_ref = (b - f.kv * refs.v_ref[i] + f.kf * f_ref) / f.kp;
            if x_ref.is_finite() {
                refs.x_ref[i] = x_ref;
                refs.f_ref[i] = f_ref;
            }
        }
        set_grasp_commands(st, &since, &tare, t, &mut refs);
        let mut plan = Plan::<M>::boxed_zeroed();
        let products = s.build_into(step, state, &refs, &subs, &mut plan)?;
        s.references = refs;
        s.grasp_since = since;
        s.grasp_tare = tare;
        s.substitutions = subs;
        s.plan = plan;
        s.products = Some(products);
        s.unverified.clear();
        // the running plan's latches were taken by the supervisor that died, from converged observers
        s.start_latch = None;
        Ok(s)
    }

    pub fn builder(&self) -> &PlanBuilder {
        &self.builder
    }

    /// Runs `excitation` while its step is in force: every refresh moves the step's references, latched when the
    /// step began, by the excitation's offsets at that time (docs/calibration.md, "The excitation").
    pub fn set_excitation(&mut self, excitation: Excitation) {
        self.excitation = Some(excitation);
        self.excitation_base = None;
    }

    /// The plan in force.
    pub fn plan(&self) -> &Plan<M> {
        &self.plan
    }

    pub fn step(&self) -> u32 {
        self.step
    }

    pub fn stats(&self) -> SoftLoopStats {
        self.stats
    }

    /// The substitutions, refusals and releases so far, oldest first: all of them up to [`EVENT_HISTORY`], then
    /// the newest.
    pub fn events(&self) -> &[ExceptionEvent] {
        &self.events
    }

    /// The limit functions in the plan in force, in the order they engaged.
    pub fn substitutions(&self) -> &[Substitution] {
        &self.substitutions
    }

    /// Switches to `step` with bumpless transfer (docs/control.md §2): every position reference is the exact function
    /// coordinate now, every SC force reference the force the RFOB measures now in the new step's coordinates
    /// (F τ̂_reac through the new plan's force map), and a GR function that was GR in the old step keeps its
    /// command where it was. On error nothing changes.
    pub fn switch_step(
        &mut self,
        step: u32,
        state: &MotorState<M>,
        tau_reac: &[f64; M],
        t: f64,
    ) -> Result<(), PlanBuildError> {
        let s = self
            .builder
            .role()
            .step(step)
            .map_err(PlanBuildError::UnknownStep)?
            .clone();
        let x_f = self.builder.function_coordinates(&s, &state.theta[..]);
        let mut refs = References::latch(&s, &x_f, &[0.0; M]);
        let mut plan = Plan::<M>::boxed_zeroed();
        self.build_into(step, state, &refs, &[], &mut plan)?;
        let f_f = fbc_kernel::plan_forces(&plan, tau_reac);
        refs = References::latch(&s, &x_f, &f_f);
        let old = self.builder.role().step(self.step).ok();
        let mut since: Vec<Option<f64>> = vec![None; s.functions.len()];
        let mut tare = vec![0.0; M];
        for (i, f) in s.functions.iter().enumerate() {
            let Some(g) = f.grasp else { continue };
            let kept = old
                .and_then(|o| {
                    o.functions
                        .iter()
                        .position(|h| h.name == f.name && h.grasp.is_some())
                })
                .filter(|&k| self.grasp_since[k].is_some());
            (since[i], tare[i]) = match kept {
                Some(k) => (self.grasp_since[k], self.grasp_tare[k]),
                // a fresh grasp: its tare is what the RFOB reads now, before the tips press
                None => (Some(t), if g.tare { f_f[i] } else { 0.0 }),
            };
        }
        set_grasp_commands(&s, &since, &tare, t, &mut refs);
        // A VC speed reference still on its way back after a safe stop goes on from where it is, toward the new
        // step's speed, rather than jumping to it; ramps are kept by function name, since rows may differ.
        let mut speed_ramp = vec![None; M];
        for (i, f) in s.functions.iter().enumerate() {
            if f.law != Law::VelocityControl {
                continue;
            }
            let on_ramp = old.and_then(|o| {
                o.functions
                    .iter()
                    .position(|g| g.name == f.name && g.law == Law::VelocityControl)
            });
            if let Some(k) = on_ramp.filter(|&k| self.speed_ramp[k].is_some()) {
                refs.v_ref[i] = self.references.v_ref[k];
                speed_ramp[i] = Some((t, refs.v_ref[i]));
            }
        }
        let products = self.build_into(step, state, &refs, &[], &mut plan)?;
        self.step = step;
        self.references = refs;
        self.start_latch = None;
        self.excitation_base = None;
        self.grasp_since = since;
        self.grasp_tare = tare;
        self.speed_ramp = speed_ramp;
        self.plan = plan;
        self.products = Some(products);
        // A limit in force stays in force across the switch: it is substituted into the new step's functions at
        // once, by the same rule, before the plan is published.
        let held = std::mem::take(&mut self.substitutions);
        self.unverified.clear();
        if self.plan.header.form == fbc_contract::PLAN_FACTORED {
            for sub in held {
                self.engage_factored(state, t, sub.limit, sub.side)?;
            }
        } else if !held.is_empty() {
            let mut work = self.plan.clone();
            let mut changed = false;
            for sub in held {
                changed |= self.engage(&mut work, state, t, sub.limit, sub.side);
            }
            if changed {
                self.publish_update(work)?;
            }
        }
        Ok(())
    }

    /// One soft-loop period at `state` (time `t`), `tau_reac` the RFOB's latest reaction torques:
    /// - checks the last period's Sherman–Morrison updates against a fresh SVD;
    /// - releases limits whose displaced function may return, and substitutes limits whose variable crossed its
    ///   bound (a position variable's stopping point, [`crate::limit::Limit::watched`]) — each an O(M²) update of
    ///   the plan in force, published as [`RefreshOutcome::Exception`];
    /// - otherwise rebuilds the plan at the new linearisation point, the GR command advanced along its ramp.
    ///
    /// On error the plan in force stays and the refusal is counted.
    pub fn refresh(
        &mut self,
        state: &MotorState<M>,
        tau_reac: &[f64; M],
        t: f64,
    ) -> Result<RefreshOutcome, PlanBuildError> {
        self.follow_drives(state, tau_reac, t);
        self.latch_converged(tau_reac, t);
        let s = self
            .builder
            .role()
            .step(self.step)
            .map_err(PlanBuildError::UnknownStep)?;
        set_grasp_commands(
            s,
            &self.grasp_since,
            &self.grasp_tare,
            t,
            &mut self.references,
        );
        set_speed_commands(
            s,
            &mut self.speed_ramp,
            self.builder.role().resume_ramp_s,
            t,
            &mut self.references,
        );
        if let Some(ex) = self
            .excitation
            .as_ref()
            .filter(|e| e.step_id() == self.step)
        {
            let base = self
                .excitation_base
                .get_or_insert_with(|| self.references.clone());
            let m = base.x_ref.len();
            let (mut dx, mut dv) = (vec![0.0; m], vec![0.0; m]);
            ex.reference_offsets(t, &mut dx, &mut dv);
            for i in 0..m {
                self.references.x_ref[i] = base.x_ref[i] + dx[i];
                self.references.v_ref[i] = base.v_ref[i] + dv[i];
            }
        }
        self.verify_updates();
        if self.handle_limits(state, tau_reac, t)? {
            return Ok(RefreshOutcome::Exception);
        }
        let refs = self.references.clone();
        let subs = self.substitutions.clone();
        // Built into the spare, which becomes the plan in force only once the build passed its validation: a
        // build that fails may have written the plan half-way (a soak showed 42 such plans in 1.7 million, each
        // published and then refused by rt-core, when the build wrote into the plan in force itself).
        let mut spare = self.spare.take().unwrap_or_else(Plan::<M>::boxed_zeroed);
        let result = self.build_into(self.step, state, &refs, &subs, &mut spare);
        match result {
            Ok(products) => {
                std::mem::swap(&mut self.plan, &mut spare);
                self.spare = Some(spare);
                self.products = Some(products);
                Ok(RefreshOutcome::Rebuilt)
            }
            Err(e) => {
                // the plan in force stays
                self.spare = Some(spare);
                self.stats.plans_refused += 1;
                Err(e)
            }
        }
    }

    /// At the start, once the observers have converged: every SC function's F₀, and every tared GR function's
    /// tare, becomes the RFOB's reading in its coordinate (the task rows' force map), as a step switch would have
    /// latched it. Before, the start's latch had only the observers' zero: what the model gets wrong about the
    /// pose held (links 25 % heavier than modelled read −2.4 to −3.3 N in the grasping mode) then drove Step 1's
    /// spring 40 mm off its position.
    fn latch_converged(&mut self, tau_reac: &[f64; M], t: f64) {
        if self.start_latch.is_none_or(|t_l| t < t_l) || self.stopped {
            return;
        }
        self.start_latch = None;
        let (Ok(step), Some(products)) =
            (self.builder.role().step(self.step), self.products.as_ref())
        else {
            return;
        };
        let forces = products.task_forces(&self.plan, tau_reac);
        for (i, f) in step.functions.iter().enumerate() {
            if f.law == Law::SpringCoupling {
                self.references.f_ref[i] = forces[i];
            } else if f.grasp.is_some_and(|g| g.tare) {
                self.grasp_tare[i] = forces[i];
            }
        }
    }

    /// While the drives are in their safe stop, the references follow the robot — RC and SC positions latched at
    /// the exact coordinates, SC forces at the force measured, VC speeds at the speed measured — so that the
    /// resume starts from where the robot is: no position error to correct at once and no spin-up at the torque
    /// limit. At the resume each VC speed reference returns to the role's over `resume_ramp_s`.
    fn follow_drives(&mut self, state: &MotorState<M>, tau_reac: &[f64; M], t: f64) {
        let stopped = state.drives_off == fbc_contract::DRIVES_SAFE_STOP;
        let Ok(step) = self.builder.role().step(self.step) else {
            return;
        };
        if stopped {
            let Some(products) = self.products.as_ref() else {
                return;
            };
            let x = self.builder.function_coordinates(step, &state.theta[..]);
            let speeds = products.task_speeds(&self.plan, &state.omega);
            let forces = products.task_forces(&self.plan, tau_reac);
            for (i, f) in step.functions.iter().enumerate() {
                match f.law {
                    Law::VelocityControl => {
                        self.references.v_ref[i] = speeds[i];
                        self.speed_ramp[i] = None;
                    }
                    Law::RigidCoupling | Law::SpringCoupling if f.reference.is_none() => {
                        self.references.x_ref[i] = x[i];
                        if f.law == Law::SpringCoupling {
                            self.references.f_ref[i] = forces[i];
                        }
                    }
                    _ => {}
                }
            }
        } else if self.stopped {
            for (i, f) in step.functions.iter().enumerate() {
                if f.law == Law::VelocityControl {
                    self.speed_ramp[i] = Some((t, self.references.v_ref[i]));
                }
            }
        }
        self.stopped = stopped;
    }

    /// Compares the inverse the updates produced with faer's pseudo-inverse of the same T, and puts the exact rank
    /// and condition into the events.
    fn verify_updates(&mut self) {
        if self.unverified.is_empty() {
            return;
        }
        if self.plan.header.form == fbc_contract::PLAN_FACTORED {
            // a factored plan is rebuilt, not updated: its certificate is the rebuild's
            self.unverified.clear();
            return;
        }
        let Some(products) = self.products.as_ref() else {
            return;
        };
        let t = DMatrix::from_fn(M, M, |i, j| self.plan.jacobian.get(i, j));
        let dec = svd(&t);
        let fresh = dec.pseudoinverse();
        let scale = fresh.amax().max(f64::MIN_POSITIVE);
        let error = (&fresh - &products.inverse).amax() / scale;
        let rank = dec.rank(f64::EPSILON * M as f64 * dec.sigma_max());
        let condition = dec.sigma_max() / dec.sigma_min();
        for &k in &self.unverified {
            let e = &mut self.events[k];
            e.update_error = Some(error);
            e.rank_after = rank;
            e.cond_after = Some(condition);
        }
        if error > 1e-9 {
            log::warn!(
                "a Sherman–Morrison update is off by {error:.2e} (relative) against a fresh SVD; the rebuild this \
                 period re-syncs it"
            );
        }
        self.unverified.clear();
    }

    /// Releases, then engages, limits on the plan in force. Returns whether a new plan was made (and is in force).
    fn handle_limits(
        &mut self,
        state: &MotorState<M>,
        tau_reac: &[f64; M],
        t: f64,
    ) -> Result<bool, PlanBuildError> {
        let limits = self.builder.role().limits.len();
        if limits == 0 || self.products.is_none() {
            return Ok(false);
        }
        // Most periods nothing is near a bound: find that out before copying the plan (2 MB at 288 motors).
        let role = self.builder.role();
        let watched =
            |l: usize| role.limits[l].watched(&role.machine, &state.theta[..], &state.omega[..]);
        let may_release = self
            .substitutions
            .iter()
            .any(|s| role.limits[s.limit].inside_for_release(watched(s.limit), s.side));
        let may_engage = (0..limits).any(|l| {
            !self.substitutions.iter().any(|s| s.limit == l)
                && role.limits[l].crossed(watched(l)).is_some()
        });
        if !(may_release || may_engage) {
            for l in 0..limits {
                if self.refused[l] && role.limits[l].crossed(watched(l)).is_none() {
                    self.refused[l] = false;
                }
            }
            return Ok(false);
        }
        let started = std::time::Instant::now();
        if self.plan.header.form == fbc_contract::PLAN_FACTORED {
            let changed = self.handle_limits_factored(state, tau_reac, t)?;
            if changed {
                self.record_build(started);
            }
            return Ok(changed);
        }
        let mut work = self.plan.clone();
        let mut changed = false;
        // releases first: a freed row is a candidate for a limit crossed in the same period
        for k in (0..self.substitutions.len()).rev() {
            changed |= self.try_release(&mut work, state, tau_reac, t, k);
        }
        for l in 0..limits {
            if self.substitutions.iter().any(|s| s.limit == l) {
                continue;
            }
            let role = self.builder.role();
            let watched = role.limits[l].watched(&role.machine, &state.theta[..], &state.omega[..]);
            let Some(side) = role.limits[l].crossed(watched) else {
                self.refused[l] = false;
                continue;
            };
            // A limit refused once is tried again while it stays crossed: the pose, and with it T, moves on. Refused
            // for good, a limit went unenforced for the rest of its crossing, however far past the bound it went.
            changed |= self.engage(&mut work, state, t, l, side);
        }
        if changed {
            self.publish_update(work)?;
            self.record_build(started);
        }
        Ok(changed)
    }

    /// The current laws' u_f at `state` through `plan`: the kernel's own law function (docs/control.md §2).
    fn laws(plan: &Plan<M>, state: &MotorState<M>, tau_reac: &[f64; M]) -> [f64; M] {
        // the kernel writes its scratch into a telemetry record, as the cycle does
        let mut tel = Box::new(fbc_contract::Telemetry::<M>::zeroed());
        fbc_kernel::function_state_and_laws(state, plan, tau_reac, &mut tel);
        *tel.u_f
    }

    /// Releases substitution `k` if its variable is back inside by half the hysteresis and the original function
    /// would not drive it back toward the bound: side · t_PL · (T_orig⁻¹ u_orig) ≤ 0, with T_orig the plan's T with
    /// the task row back and u_orig its laws, the returning function's reference latched at the current value
    /// (RC), a spring keeping its rest position (SC).
    fn try_release(
        &mut self,
        work: &mut Plan<M>,
        state: &MotorState<M>,
        tau_reac: &[f64; M],
        t: f64,
        k: usize,
    ) -> bool {
        let sub = self.substitutions[k];
        let role = self.builder.role();
        let limit = &role.limits[sub.limit];
        let value = limit
            .variable
            .value(&role.machine, &state.theta[..], &state.omega[..]);
        let watched = limit.watched(&role.machine, &state.theta[..], &state.omega[..]);
        if !limit.inside_for_release(watched, sub.side) {
            return false;
        }
        let Some(products) = self.products.as_mut() else {
            return false;
        };
        let j = sub.row;
        let Ok(step) = role.step(self.step) else {
            return false;
        };
        let f = &step.functions[j];
        let task_row: Vec<f64> = products.task_jacobian.row(j).iter().copied().collect();
        let c = coefficients(&products.inverse, &task_row);
        let threshold = crate::exceptions::coefficient_threshold(
            role.policy.tolerance,
            &task_row,
            &products.inverse,
            j,
        );
        if !crate::exceptions::at_least(c[j].abs(), threshold) {
            return false; // the task row cannot come back at this pose without a singular T
        }
        let inverse = crate::exceptions::sherman_morrison(&products.inverse, j, &c);
        // u_orig: the laws in force, with row j the task law at its release references
        let mut u = Self::laws(work, state, tau_reac);
        let x_now = self.builder.function_coordinates(step, &state.theta[..])[j];
        let v_now: f64 = task_row.iter().zip(&state.omega).map(|(a, b)| a * b).sum();
        let f_now: f64 = products
            .task_force_map
            .row(j)
            .iter()
            .zip(tau_reac)
            .map(|(a, b)| a * b)
            .sum();
        let x_ref = if f.law == Law::RigidCoupling {
            x_now
        } else {
            self.references.x_ref[j]
        };
        u[j] = f.kp * (x_ref - x_now)
            + f.kv * (self.references.v_ref[j] - v_now)
            + f.kf * (f_now - self.references.f_ref[j]);
        let t_pl: Vec<f64> = (0..M).map(|c| work.jacobian.get(j, c)).collect();
        let terms: Vec<f64> = (0..M)
            .map(|r| t_pl[r] * (0..M).map(|c| inverse[(r, c)] * u[c]).sum::<f64>())
            .collect();
        let accel: f64 = terms.iter().sum();
        // Rounding: functions that cannot move the variable (the sum motors' VC against a difference motor) leave
        // terms that cancel only to rounding; below that the original set does not drive it either way.
        let rounding = 1e-9 * terms.iter().map(|x| x.abs()).sum::<f64>();
        if sub.side * accel > rounding {
            return false;
        }
        // A release is a substitution back, and obeys the same conditioning rule: the limit stays in force until
        // the task row can return. Without it, in Steps 1 → 4 twice with the hand empty (in-process), every
        // substitution or release above cond 1e5 was a release (up to 2.8e6), and the elbows of B and C ran
        // through their stretched singularity, to q3 = +0.16 and +0.18 rad.
        let tm = DMatrix::from_fn(M, M, |r, c| work.jacobian.get(r, c));
        let cond_after = condition_after(&tm, j, &task_row, &inverse, role.policy.condition_max);
        if !admits(&role.policy, cond_after, || condition(&tm)) {
            return false;
        }
        // restore row j: the task function's mode, position, force row and law
        if f.law == Law::RigidCoupling {
            self.references.x_ref[j] = x_now;
        }
        let x_f0 = self.builder.function_coordinates(step, &work.theta0)[j];
        for (c, &v) in task_row.iter().enumerate() {
            work.jacobian.set(j, c, v);
            work.force_map.set(j, c, products.task_force_map[(j, c)]);
        }
        work.x_f0[j] = x_f0;
        write_task_row(f, &self.references, j, &mut work.functions);
        products.inverse = inverse;
        self.substitutions.remove(k);
        self.stats.releases += 1;
        let event = ExceptionEvent {
            t,
            tick: state.tick,
            kind: EventKind::Released,
            limit: limit.name.clone(),
            variable: limit.variable_text.clone(),
            value,
            stopping_point: watched,
            bound: limit.bound_on(sub.side),
            displaced: Some(f.name.clone()),
            rule: role.policy.rule,
            coefficient: Some(c[j]),
            rank_after: M,
            cond_after: None,
            update_error: None,
            plan_version: 0,
            reason: None,
        };
        self.push_event(event);
        true
    }

    /// Substitutes limit `l` on `side` into `work` by the role's rule (or records the refusal). Returns whether
    /// `work` changed.
    fn engage(
        &mut self,
        work: &mut Plan<M>,
        state: &MotorState<M>,
        t: f64,
        l: usize,
        side: f64,
    ) -> bool {
        let role = self.builder.role();
        let Ok(step) = role.step(self.step) else {
            return false;
        };
        let Some(products) = self.products.as_mut() else {
            return false;
        };
        let limit = &role.limits[l];
        let robot = &role.machine;
        let value = limit
            .variable
            .value(robot, &state.theta[..], &state.omega[..]);
        let watched = limit.watched(robot, &state.theta[..], &state.omega[..]);
        let t_pl = limit.variable.mode(robot, &work.theta0);
        // task rows, lowest priority first; rows already held by limits are never candidates
        let mut candidates: Vec<usize> = (0..M)
            .filter(|&j| !self.substitutions.iter().any(|s| s.row == j))
            .collect();
        candidates.sort_by_key(|&j| std::cmp::Reverse(step.functions[j].priority));
        let tm = DMatrix::from_fn(M, M, |i, j| work.jacobian.get(i, j));
        let mut event = substitution_event(role, l, side, value, watched, state.tick, t, M);
        match substitute(&role.policy, &tm, &products.inverse, &t_pl, &candidates) {
            Ok((choice, inverse)) => {
                let j = choice.row;
                for (c, &v) in t_pl.iter().enumerate() {
                    work.jacobian.set(j, c, v);
                    work.force_map.set(j, c, 0.0);
                }
                work.x_f0[j] = limit.variable.position(robot, &work.theta0);
                write_limit_row(limit, l, side, j, &mut work.functions);
                products.inverse = inverse;
                event.displaced = Some(step.functions[j].name.clone());
                event.coefficient = Some(choice.coefficient);
                event.cond_after = Some(choice.condition_bound);
                self.substitutions.push(Substitution {
                    row: j,
                    limit: l,
                    side,
                });
                self.stats.substitutions += 1;
                self.push_event(event);
                true
            }
            Err(refusal) => {
                let row = match refusal {
                    Refusal::Singular { row, .. }
                    | Refusal::IllConditioned { row, .. }
                    | Refusal::NoSafeRow { row, .. } => Some(row),
                    _ => None,
                };
                event.displaced = row.map(|j| step.functions[j].name.clone());
                self.refuse(l, event, refusal.to_string());
                false
            }
        }
    }

    /// [`SoftLoop::handle_limits`] on a factored plan in force: each release and substitution is a rebuild of the
    /// plan at its θ0 with the substitutions changed (the Woodbury correction, docs/plans.md), published at once.
    fn handle_limits_factored(
        &mut self,
        state: &MotorState<M>,
        tau_reac: &[f64; M],
        t: f64,
    ) -> Result<bool, PlanBuildError> {
        let mut changed = false;
        for k in (0..self.substitutions.len()).rev() {
            changed |= self.release_factored(state, tau_reac, t, k)?;
        }
        for l in 0..self.builder.role().limits.len() {
            if self.substitutions.iter().any(|s| s.limit == l) {
                continue;
            }
            let role = self.builder.role();
            let watched = role.limits[l].watched(&role.machine, &state.theta[..], &state.omega[..]);
            let Some(side) = role.limits[l].crossed(watched) else {
                self.refused[l] = false;
                continue;
            };
            changed |= self.engage_factored(state, t, l, side)?;
        }
        Ok(changed)
    }

    /// Seals `plan` as the next version, validates it and puts it in force; the old plan becomes the spare.
    fn put_in_force(&mut self, mut plan: Box<Plan<M>>) -> Result<u64, PlanBuildError> {
        plan.header.version = self.next_version;
        plan.header.built_ns = self.plan.header.built_ns;
        plan.seal();
        plan.validate().map_err(PlanBuildError::Invalid)?;
        self.next_version += 1;
        self.stats.plans_built += 1;
        let old = std::mem::replace(&mut self.plan, plan);
        self.spare = Some(old);
        Ok(self.plan.header.version)
    }

    /// Substitutes limit `l` on `side` into the factored plan in force ([`PlanBuilder::substitute_factored`]), or
    /// records the refusal. Returns whether a new plan is in force.
    fn engage_factored(
        &mut self,
        state: &MotorState<M>,
        t: f64,
        l: usize,
        side: f64,
    ) -> Result<bool, PlanBuildError> {
        let role = self.builder.role();
        let Ok(step) = role.step(self.step) else {
            return Ok(false);
        };
        let limit = &role.limits[l];
        let value = limit
            .variable
            .value(&role.machine, &state.theta[..], &state.omega[..]);
        let watched = limit.watched(&role.machine, &state.theta[..], &state.omega[..]);
        let mut candidates: Vec<usize> = (0..M)
            .filter(|&j| !self.substitutions.iter().any(|s| s.row == j))
            .collect();
        candidates.sort_by_key(|&j| std::cmp::Reverse(step.functions[j].priority));
        let mut out = self.spare.take().unwrap_or_else(Plan::<M>::boxed_zeroed);
        let result = self.builder.substitute_factored(
            &self.plan,
            l,
            side,
            &candidates,
            &role.policy,
            &self.substitutions,
            self.products.as_ref().and_then(|p| p.block_sigma),
            &mut out,
        );
        let mut event = substitution_event(role, l, side, value, watched, state.tick, t, M);
        match result {
            Ok((row, coefficient, report)) => {
                event.displaced = Some(step.functions[row].name.clone());
                event.coefficient = Some(coefficient);
                event.cond_after = Some(report.condition);
                self.substitutions.push(Substitution {
                    row,
                    limit: l,
                    side,
                });
                event.plan_version = self.put_in_force(out)?;
                self.stats.substitutions += 1;
                self.record(event);
                Ok(true)
            }
            Err(e) => {
                self.spare = Some(out);
                self.refuse(l, event, e.to_string());
                Ok(false)
            }
        }
    }

    /// Releases substitution `k` of the factored plan in force, by the dense form's rules
    /// ([`SoftLoop::try_release`]): the variable back inside by half the hysteresis, the plan with the task row
    /// back certified (its bound is the rank test) and no worse conditioned than the policy admits, and the task
    /// law not driving the variable back toward the bound (side · t_PL · T⁻¹ u ≤ rounding, through the rebuilt
    /// plan's layers).
    fn release_factored(
        &mut self,
        state: &MotorState<M>,
        tau_reac: &[f64; M],
        t: f64,
        k: usize,
    ) -> Result<bool, PlanBuildError> {
        let sub = self.substitutions[k];
        let role = self.builder.role();
        let limit = &role.limits[sub.limit];
        let value = limit
            .variable
            .value(&role.machine, &state.theta[..], &state.omega[..]);
        let watched = limit.watched(&role.machine, &state.theta[..], &state.omega[..]);
        if !limit.inside_for_release(watched, sub.side) {
            return Ok(false);
        }
        let Ok(step) = role.step(self.step) else {
            return Ok(false);
        };
        let j = sub.row;
        let f = &step.functions[j];
        let x_now = self.builder.function_coordinates(step, &state.theta[..])[j];
        let mut refs = self.references.clone();
        if f.law == Law::RigidCoupling {
            refs.x_ref[j] = x_now;
        }
        let mut subs = self.substitutions.clone();
        subs.remove(k);
        let req = PlanRequest {
            step: self.step,
            theta0: &self.plan.theta0,
            references: &refs,
            version: self.next_version,
            linearised_tick: self.plan.header.linearised_tick,
            built_ns: self.plan.header.built_ns,
            substitutions: &subs,
        };
        let mut out = self.spare.take().unwrap_or_else(Plan::<M>::boxed_zeroed);
        let built = self.builder.build(&req, &mut out);
        let admitted = match &built {
            Ok(report) => {
                // the cap against the bound; "no worse than in force" between exact figures only
                out.header.form == fbc_contract::PLAN_FACTORED
                    && (crate::exceptions::at_least(role.policy.condition_max, report.condition)
                        || crate::exceptions::admits(
                            &role.policy,
                            crate::plan::exact_condition(&out),
                            || crate::plan::exact_condition(&self.plan),
                        ))
            }
            Err(_) => false,
        };
        if !admitted {
            self.spare = Some(out);
            return Ok(false);
        }
        // u with the task law back (the rebuilt plan's laws at this state), then t_PL · T⁻¹ u
        let u = Self::laws(&out, state, tau_reac);
        let mut tu = out.layers.gain_times(&u);
        for (v, &jn) in tu.iter_mut().zip(&out.motors.inertia) {
            *v /= jn;
        }
        let t_pl = limit.variable.mode(&role.machine, &out.theta0);
        let terms: Vec<f64> = t_pl.iter().zip(&tu).map(|(a, b)| a * b).collect();
        let accel: f64 = terms.iter().sum();
        let rounding = 1e-9 * terms.iter().map(|x| x.abs()).sum::<f64>();
        if sub.side * accel > rounding {
            self.spare = Some(out);
            return Ok(false);
        }
        let condition = built.map(|r| r.condition).ok();
        let displaced = f.name.clone();
        self.references = refs;
        self.substitutions = subs;
        let version = self.put_in_force(out)?;
        self.stats.releases += 1;
        let role = self.builder.role();
        let limit = &role.limits[sub.limit];
        let event = ExceptionEvent {
            t,
            tick: state.tick,
            kind: EventKind::Released,
            limit: limit.name.clone(),
            variable: limit.variable_text.clone(),
            value,
            stopping_point: watched,
            bound: limit.bound_on(sub.side),
            displaced: Some(displaced),
            rule: role.policy.rule,
            coefficient: None,
            rank_after: M,
            cond_after: condition,
            update_error: None,
            plan_version: version,
            reason: None,
        };
        self.record(event);
        Ok(true)
    }

    /// Keeps an event of a dense plan's update, to be checked against an SVD at the period's end
    /// ([`SoftLoop::verify_updates`]).
    fn push_event(&mut self, event: ExceptionEvent) {
        let k = self.record(event);
        self.unverified.push(k);
    }

    /// Logs an event and keeps it; returns its index.
    fn record(&mut self, event: ExceptionEvent) -> usize {
        log::info!(
            "t = {:.4} s: limit \"{}\" {:?}, function {}",
            event.t,
            event.limit,
            event.kind,
            event.displaced.as_deref().unwrap_or("-")
        );
        self.trim_events();
        self.events.push(event);
        self.events.len() - 1
    }

    /// A substitution of limit `l` refused, either form: logged, counted and kept once per crossing (at its first
    /// attempt; the later attempts of the same crossing are not reported again).
    fn refuse(&mut self, l: usize, mut event: ExceptionEvent, reason: String) {
        if self.refused[l] {
            return;
        }
        log::warn!(
            "limit \"{}\" ({} = {:.6}, bound {}) crossed, substitution refused: {reason}",
            event.limit,
            event.variable,
            event.value,
            event.bound
        );
        event.kind = EventKind::Refused;
        event.reason = Some(reason);
        self.refused[l] = true;
        self.stats.refusals += 1;
        self.trim_events();
        self.events.push(event);
    }

    /// A daemon runs for days, and a task that keeps meeting its limits makes events all along (a soak of steps
    /// 1 → 4 with the hand empty: about 12 a second). The oldest go once there are [`EVENT_HISTORY`]; the
    /// counters in [`SoftLoopStats`] keep the totals.
    fn trim_events(&mut self) {
        if self.events.len() < EVENT_HISTORY {
            return;
        }
        let drop = EVENT_HISTORY / 4;
        self.events.drain(..drop);
        self.unverified.retain(|&k| k >= drop);
        for k in &mut self.unverified {
            *k -= drop;
        }
    }

    /// Seals the updated plan — K = M_n T′⁻¹ from the inverse the updates produced, a new version, a certificate
    /// of rank M (|c_j| passed its test, so det T′ ≠ 0) with ‖·‖_F bounds on the singular values — validates it and
    /// puts it in force.
    fn record_build(&mut self, started: std::time::Instant) {
        if self.build_us.len() >= BUILD_HISTORY {
            self.build_us.drain(..BUILD_HISTORY / 4);
        }
        self.build_us.push(started.elapsed().as_secs_f64() * 1e6);
    }

    /// How long the plans took to build (full builds and substitution updates), newest last \[µs\].
    pub fn build_times_us(&self) -> &[f64] {
        &self.build_us
    }

    fn publish_update(&mut self, mut work: Box<Plan<M>>) -> Result<(), PlanBuildError> {
        let Some(products) = self.products.as_ref() else {
            return Ok(());
        };
        let inv = &products.inverse;
        for i in 0..M {
            for j in 0..M {
                work.gain.set(i, j, work.motors.inertia[i] * inv[(i, j)]);
            }
        }
        let t_norm = (0..M)
            .flat_map(|i| (0..M).map(move |j| (i, j)))
            .map(|(i, j)| work.jacobian.get(i, j).powi(2))
            .sum::<f64>()
            .sqrt();
        let inv_norm = inv.norm();
        work.certificate.rank = M as u32;
        work.certificate.sigma_max = t_norm;
        work.certificate.sigma_min = 1.0 / inv_norm;
        work.certificate.condition = t_norm * inv_norm;
        work.header.version = self.next_version;
        work.header.substitutions = self.substitutions.len() as u32;
        work.header.active_limits = self
            .substitutions
            .iter()
            .fold(0, |m, s| m | 1u64 << s.limit);
        work.seal();
        work.validate().map_err(PlanBuildError::Invalid)?;
        self.next_version += 1;
        let version = work.header.version;
        for &k in &self.unverified {
            if self.events[k].plan_version == 0 {
                self.events[k].plan_version = version;
            }
        }
        self.plan = work;
        self.stats.plans_built += 1;
        Ok(())
    }

    fn build_into(
        &mut self,
        step: u32,
        state: &MotorState<M>,
        refs: &References,
        substitutions: &[Substitution],
        plan: &mut Plan<M>,
    ) -> Result<BuildProducts, PlanBuildError> {
        let req = PlanRequest {
            step,
            theta0: &state.theta[..],
            references: refs,
            version: self.next_version,
            linearised_tick: state.tick,
            built_ns: 0,
            substitutions,
        };
        let started = std::time::Instant::now();
        let built = self.builder.build_with_products(&req, plan);
        self.record_build(started);
        let (report, products) = built?;
        // The soft loop publishes only what rt-core would accept: a defect in plan building stops here.
        plan.validate().map_err(PlanBuildError::Invalid)?;
        self.next_version += 1;
        let st = &mut self.stats;
        st.plans_built += 1;
        st.rank_min = st.rank_min.min(report.rank as u32);
        st.condition_min = st.condition_min.min(report.condition);
        st.condition_max = st.condition_max.max(report.condition);
        Ok(products)
    }
}

/// What a refresh did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RefreshOutcome {
    /// A full build at the new linearisation point.
    Rebuilt,
    /// A substitution or release, by an O(M²) update of the plan in force.
    Exception,
}
