//! The in-process runner (docs/design.md, "Run modes"): the plant, the kernel and the supervisor's soft loop stepped
//! in one thread in a fixed order — state of tick k, the kernel's cycle on it, the plant advanced one period under
//! the command, and every plan period a new plan linearised at the state. The same library code as the real-time
//! processes; deterministic, and faster than real time.

use crate::scenario::Scenario;
use fbc_contract::{MotorState, Telemetry, TorqueCommand};
use fbc_kernel::{ObserverState, cycle};
use fbc_timing::PlanCadence;
use hal_sim::params::PlantParams;
use hal_sim::world::World;
use nalgebra::{DVector, Vector3};
use supervisor::excitation::Excitation;
use supervisor::plan::{PlanBuildError, PlanBuilder};
use supervisor::role::Role;
use supervisor::soft_loop::{SoftLoop, SoftLoopStats};

/// How a run is driven.
#[derive(Debug, Clone, PartialEq)]
pub struct RunSettings {
    /// Control rate \[Hz\].
    pub rate_hz: f64,
    /// Soft-loop period: a new plan every this long \[s\].
    pub plan_period_s: f64,
    /// Feed the DOB's estimate back (false: the paper's ablation).
    pub dob: bool,
    /// Record every this many ticks.
    pub record_every: usize,
    /// The plans' form (docs/plans.md); the supervisor's choice by default.
    pub form: supervisor::plan::FormChoice,
}

impl Default for RunSettings {
    fn default() -> Self {
        RunSettings {
            rate_hz: 10_000.0,
            plan_period_s: 1e-3,
            dob: true,
            record_every: 10,
            form: supervisor::plan::FormChoice::Auto,
        }
    }
}

/// Why a run could not start or went wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RunError {
    #[error("{0}")]
    Settings(String),
    #[error(
        "the role's machine ({role}) is not the plant's ({plant}): the robots must be the same kind, as many, with the same names and motors"
    )]
    Machine { role: String, plant: String },
    #[error("{0}")]
    Scenario(#[from] crate::scenario::ScenarioError),
    /// A hook ended the run.
    #[error("{0}")]
    Hook(String),
    /// The start or a step switch could not build its plan.
    #[error("at t = {t:.4} s: {source}")]
    Plan { t: f64, source: PlanBuildError },
}

/// One recorded instant.
#[derive(Debug, Clone, PartialEq)]
pub struct Record {
    pub t: f64,
    pub step: u32,
    pub plan_version: u64,
    /// Function coordinates of the step in force, from the plant's true motor angles through the exact kinematics.
    pub x_f: Vec<f64>,
    /// Function forces from the RFOB (the kernel's f_f).
    pub f_f: Vec<f64>,
    /// The operator's force in function coordinates, F_f = fT_a F_a (eq. 4), F_a at the tips in (d, θ, z).
    pub operator_f: Vec<f64>,
    /// Function accelerations u_f.
    pub u_f: Vec<f64>,
    /// Motor torques.
    pub tau: Vec<f64>,
    /// Motor speeds.
    pub omega: Vec<f64>,
    /// The plant's normal contact force per tip.
    pub normal: Vec<f64>,
    /// Robots from URDF: per robot, its tip, the operator's force on it (pushes and hands) and the walls', in the
    /// world frame. Empty for the paper's arms.
    pub tips: Tips,
    /// Each role limit's variable, exact, from the state's angles and speeds.
    pub limits: Vec<f64>,
    /// Bit l set: limit l was substituted in the plan the cycle used.
    pub active_limits: u64,
}

/// The URDF robots' tips at one instant, per robot, in the world frame: where each is and the forces on it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Tips {
    /// \[m\], from the state's angles (make_record fills it).
    pub position: Vec<[f64; 3]>,
    /// The operator's force \[N\] (pushes and hands).
    pub operator: Vec<[f64; 3]>,
    /// The walls'.
    pub contact: Vec<[f64; 3]>,
}

impl Tips {
    /// What the world's robots feel now; empty for the paper's arms.
    pub fn of<const M: usize>(world: &World<M>) -> Tips {
        let Some(c) = world.chains() else {
            return Tips::default();
        };
        let n = c.robots().len();
        Tips {
            position: Vec::new(),
            operator: (0..n).map(|i| c.operator_force(i).into()).collect(),
            contact: (0..n).map(|i| c.contact_force(i).into()).collect(),
        }
    }
}

/// What a run produced.
#[derive(Debug, Clone)]
pub struct RunOutput {
    /// `in-process`, `realtime` or `lockstep`.
    pub mode: String,
    /// Ticks whose command was missing or late: in real time; `Some(0)` in process (the runner cannot miss) and
    /// `None` in lockstep, which has no deadlines.
    pub deadline_misses: Option<u64>,
    /// What the real-time processes reported (timing, counters, what they were granted); `None` otherwise.
    pub realtime: Option<serde_json::Value>,
    /// What the lockstep processes reported; `None` otherwise.
    pub lockstep: Option<serde_json::Value>,
    /// Simulated time of the first safe stop of the drives, if they stopped (real time only).
    pub safe_stop_s: Option<f64>,
    pub records: Vec<Record>,
    pub ticks: u64,
    pub plans: SoftLoopStats,
    /// How long the supervisor took per plan \[µs\] (`None` where it did not say).
    pub plan_build_us: Option<supervisor::soft_loop::Quantiles>,
    /// The cycle's arithmetic per tick \[µs\]: timed around the kernel's call in process, rt-core's own
    /// `compute_ns` in real time (`None` in lockstep, whose rt-core does not time it).
    pub cycle_compute_us: Option<supervisor::soft_loop::Quantiles>,
    /// The form of the plans (`dense`, `factored`, or both when the steps differ).
    pub plan_forms: Vec<String>,
    /// Every substitution, refusal and release, oldest first.
    pub exceptions: Vec<supervisor::exceptions::ExceptionEvent>,
    /// Per engagement, ticks from the first state beyond the bound to the first cycle using the limit's plan.
    pub limit_latency_ticks: Vec<u64>,
    /// Minimum |ω| over all motors after the first 0.2 s, at full rate ([`crate::metrics::counts_for_min_speed`]).
    pub min_motor_speed: f64,
    /// Wall time of the whole run \[s\]: start-up (the processes, the first plan), the run and shutdown.
    pub wall_s: f64,
    /// Wall time while the simulated world ran \[s\]: from its first tick to the end of the duration, so that
    /// `duration / running_s` is the run's real-time factor.
    pub running_s: f64,
}

/// What a caller adds to a run: the identification's excitation, and a look at every cycle (its state and
/// telemetry), which may end the run with an error.
pub struct Hooks<'a, const M: usize> {
    pub excitation: Option<Excitation>,
    pub on_cycle: Option<CycleHook<'a, M>>,
}

/// See [`Hooks::on_cycle`].
pub type CycleHook<'a, const M: usize> =
    &'a mut dyn FnMut(&MotorState<M>, &Telemetry<M>) -> Result<(), String>;

impl<const M: usize> Hooks<'_, M> {
    pub fn none() -> Self {
        Hooks {
            excitation: None,
            on_cycle: None,
        }
    }
}

/// Runs `scenario` with `role` on `plant` for `duration` seconds. `progress(simulated_s)` is called about
/// every 0.1 s of simulated time.
pub fn run<const M: usize>(
    role: Role,
    plant: PlantParams,
    scenario: &Scenario,
    settings: &RunSettings,
    duration: f64,
    progress: impl FnMut(f64),
) -> Result<RunOutput, RunError> {
    run_with::<M>(
        role,
        plant,
        scenario,
        settings,
        duration,
        progress,
        Hooks::none(),
    )
}

/// [`run`] with `hooks`.
pub fn run_with<const M: usize>(
    role: Role,
    plant: PlantParams,
    scenario: &Scenario,
    settings: &RunSettings,
    duration: f64,
    mut progress: impl FnMut(f64),
    mut hooks: Hooks<'_, M>,
) -> Result<RunOutput, RunError> {
    let started = std::time::Instant::now();
    if !(settings.rate_hz.is_finite() && (100.0..=100_000.0).contains(&settings.rate_hz)) {
        return Err(RunError::Settings(format!(
            "rate {} Hz: must be 100 to 100000",
            settings.rate_hz
        )));
    }
    let ts = 1.0 / settings.rate_hz;
    let cadence = PlanCadence::new(settings.plan_period_s, ts)
        .map_err(|e| RunError::Settings(e.to_string()))?;
    if !(duration.is_finite() && duration > 0.0) {
        return Err(RunError::Settings(format!(
            "duration {duration} s: must be finite and > 0"
        )));
    }
    check_machines(&role.machine, &plant.machine)?;
    let mut bound = scenario.clone();
    bound.check_against(&role)?;
    let scenario = &bound;
    let machine = role.machine.clone();
    let builder = PlanBuilder::new(role, ts)
        .map_err(|e| RunError::Settings(e.to_string()))?
        .with_dob(settings.dob)
        .with_form(settings.form);
    let mut plant = World::<M>::new(plant, ts, scenario.sum_speed)
        .map_err(|e| RunError::Settings(e.to_string()))?;
    plant.set_hands(scenario.hands.clone());
    for &(wall, robot) in &scenario.walls {
        plant.add_wall(wall, robot);
    }
    let mut soft = SoftLoop::<M>::start(builder, scenario.initial_step, &plant.state(), 0.0)
        .map_err(|source| RunError::Plan { t: 0.0, source })?;
    if let Some(ex) = hooks.excitation.take() {
        soft.set_excitation(ex);
    }
    let mut obs = ObserverState::<M>::new();
    let mut cmd = TorqueCommand::<M>::zeroed();
    let mut tel = Telemetry::<M>::zeroed();
    let ticks = (duration * settings.rate_hz).round() as u64;
    let mut records = Vec::with_capacity((ticks as usize) / settings.record_every.max(1) + 1);
    let (mut steps, mut inserts) = scenario.timelines();
    let mut min_speed = f64::INFINITY;
    let mut latency = crate::metrics::LimitLatency::new(soft.builder().role());
    let arms = machine.robots();
    let mut compute_ns: Vec<u32> = Vec::with_capacity(ticks as usize);
    let mut forms: Vec<String> = Vec::new();
    let running = std::time::Instant::now();
    for k in 0..ticks {
        let t = k as f64 * ts;
        while let Some(release_s) = inserts.take_due(k, ts) {
            plant.insert_object(release_s);
        }
        for arm in 0..arms {
            plant.set_operator_force(arm, scenario.operator_force(&machine, arm, t));
        }
        let state = plant.state();
        let mut switched = false;
        while let Some(step) = steps.take_due(k, ts) {
            soft.switch_step(step, &state, &tel.tau_reac, t)
                .map_err(|source| RunError::Plan { t, source })?;
            switched = true;
        }
        if !switched && cadence.refresh_due(k) {
            // A refused plan (say, a singular pose) leaves the plan in force, as in the real-time supervisor; the
            // soft loop counts it and the summary reports it.
            let _ = soft.refresh(&state, &tel.tau_reac, t);
        }
        let started = std::time::Instant::now();
        cycle(&state, soft.plan(), &mut obs, &mut cmd, &mut tel);
        compute_ns.push(started.elapsed().as_nanos() as u32);
        note_form(&mut forms, soft.plan());
        if let Some(hook) = hooks.on_cycle.as_mut() {
            hook(&state, &tel).map_err(RunError::Hook)?;
        }
        latency.observe(k, &state.theta[..], &state.omega[..], tel.active_limits);
        if crate::metrics::counts_for_min_speed(t) {
            min_speed = state.omega.iter().fold(min_speed, |m, w| m.min(w.abs()));
        }
        if k % settings.record_every as u64 == 0 {
            records.push(record(&soft, &plant, &state, &tel, &cmd, scenario, t));
        }
        plant.step(&cmd.tau);
        if k % (settings.rate_hz as u64 / 10).max(1) == 0 {
            progress(t);
        }
    }
    Ok(RunOutput {
        mode: "in-process".into(),
        deadline_misses: Some(0),
        realtime: None,
        lockstep: None,
        safe_stop_s: None,
        records,
        ticks,
        plans: soft.stats(),
        plan_build_us: supervisor::soft_loop::Quantiles::of(soft.build_times_us()),
        cycle_compute_us: supervisor::soft_loop::Quantiles::of(
            &compute_ns
                .iter()
                .map(|&n| n as f64 / 1e3)
                .collect::<Vec<_>>(),
        ),
        plan_forms: forms,
        exceptions: soft.events().to_vec(),
        limit_latency_ticks: latency.latencies,
        min_motor_speed: min_speed,
        running_s: running.elapsed().as_secs_f64(),
        wall_s: started.elapsed().as_secs_f64(),
    })
}

/// Adds the form of `plan` to `forms` if it is not there yet.
pub fn note_form<const M: usize>(forms: &mut Vec<String>, plan: &fbc_contract::Plan<M>) {
    let form = if plan.header.form == fbc_contract::PLAN_FACTORED {
        "factored"
    } else {
        "dense"
    };
    if !forms.iter().any(|f| f == form) {
        forms.push(form.to_string());
    }
}

/// The role's machine must be the plant's in kind, robots (names, order) and motors; geometry and masses may differ
/// (the plant is the truth, the role the model).
pub fn check_machines(
    role: &fbc_model::Machine,
    plant: &fbc_model::Machine,
) -> Result<(), RunError> {
    let describe = |m: &fbc_model::Machine| match m {
        fbc_model::Machine::Arms(r) => format!("{} paper arms", r.arms),
        fbc_model::Machine::Urdf(_) => format!(
            "robots {} from URDF, {} motors",
            m.robot_names(),
            m.motors()
        ),
    };
    let same = role.arms().is_some() == plant.arms().is_some()
        && role.robots() == plant.robots()
        && role.motors() == plant.motors()
        && (0..role.robots()).all(|i| {
            role.robot_name(i) == plant.robot_name(i) && role.motor_block(i) == plant.motor_block(i)
        });
    if same {
        Ok(())
    } else {
        Err(RunError::Machine {
            role: describe(role),
            plant: describe(plant),
        })
    }
}

fn record<const M: usize>(
    soft: &SoftLoop<M>,
    plant: &World<M>,
    state: &fbc_contract::MotorState<M>,
    tel: &Telemetry<M>,
    cmd: &TorqueCommand<M>,
    scenario: &Scenario,
    t: f64,
) -> Record {
    make_record(
        soft.builder(),
        soft.step(),
        &state.theta,
        &state.omega,
        tel,
        &cmd.tau,
        plant.normal_forces().to_vec(),
        Tips::of(plant),
        scenario,
        t,
    )
}

/// One record from what a tick produced: the state's angles and speeds, the cycle's telemetry and torques, the
/// plant's normal forces. Shared by the in-process runner and the real-time launcher, so both record alike.
#[allow(clippy::too_many_arguments)]
pub fn make_record<const M: usize>(
    builder: &PlanBuilder,
    step_id: u32,
    theta: &[f64; M],
    omega: &[f64; M],
    tel: &Telemetry<M>,
    tau: &[f64; M],
    normal: Vec<f64>,
    mut tips: Tips,
    scenario: &Scenario,
    t: f64,
) -> Record {
    let role = builder.role();
    let step = role
        .step(step_id)
        .or_else(|_| role.step(scenario.initial_step))
        .expect("the recorded step exists in the role");
    let robot = &role.machine;
    // the operator's pushes as generalised forces on x_a (a paper arm's (d, θ, z): f_d = F·e_r, f_θ = d F·e_θ,
    // f_z = F_z; a URDF robot's x, y, z)
    let mut f_a = DVector::zeros(robot.coordinates());
    for arm in 0..robot.robots() {
        let f = scenario.operator_force(robot, arm, t);
        if f == Vector3::zeros() {
            continue;
        }
        robot.tip_force_on_coordinates(arm, &f, theta, f_a.as_mut_slice());
    }
    let operator_f = (&step.function_matrix * f_a).as_slice().to_vec();
    if robot.urdf().is_some() {
        tips.position = (0..robot.robots())
            .map(|i| robot.tip(i, theta).into())
            .collect();
    }
    Record {
        t,
        step: step.id,
        plan_version: tel.plan_version,
        x_f: builder.function_coordinates(step, theta),
        f_f: tel.f_f.to_vec(),
        operator_f,
        u_f: tel.u_f.to_vec(),
        tau: tau.to_vec(),
        omega: omega.to_vec(),
        normal,
        tips,
        limits: role
            .limits
            .iter()
            .map(|l| l.variable.value(robot, theta, omega))
            .collect(),
        active_limits: tel.active_limits,
    }
}
