//! System roles (paper §II-A): for each step, every function with its coordinate, law, gains, reference and
//! priority, read from TOML. Unknown keys are refused; a step whose functions are dependent (rank fT_a < M) is
//! refused at load time, naming the step and the functions involved (the paper's rule after eq. (9): "if any of
//! functions are dependent on each other, a new function should be added").

use crate::coordinate::parse_coordinate;
use crate::exceptions::{Policy, Rule};
use crate::limit::{Bound, Limit, LimitVariable};
use crate::linalg::{Svd, svd};
use fbc_contract::Law;
use fbc_model::config::{MachineError, toml_error};
use fbc_model::{LinkMasses, Machine};
use nalgebra::DMatrix;
use serde::Deserialize;
use std::collections::HashSet;
use std::path::Path;

/// The paper's role: its Tables I and II as written.
pub const PAPER_ROLE_TOML: &str = include_str!("../../roles/paper.toml");
/// The role the binaries run without `--role` (docs/calibration.md, "Before calibrating").
pub const DEFAULT_ROLE_TOML: &str = include_str!("../../roles/uncalibrated.toml");

/// Why a role cannot be used. The message is one line and names the place.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RoleError {
    #[error("{origin}: cannot read: {reason}")]
    Io { origin: String, reason: String },
    #[error("{origin}:{line}:{column}: {message}")]
    Syntax {
        origin: String,
        line: usize,
        column: usize,
        message: String,
    },
    #[error("{0}")]
    Machine(#[from] MachineError),
    #[error("{origin}: {field} = {value}: {expected}")]
    Parameter {
        origin: String,
        field: String,
        value: f64,
        expected: &'static str,
    },
    #[error(
        "{origin}: {field} has {given} values and the robot {motors} motors: give one value for every motor, or \
         one per motor"
    )]
    PerMotor {
        origin: String,
        field: String,
        given: usize,
        motors: usize,
    },
    #[error("{origin}: the role has no [[step]]")]
    NoSteps { origin: String },
    #[error("{origin}: step {step} is defined twice")]
    DuplicateStep { origin: String, step: u32 },
    #[error("{origin}: step {step}: {problem}")]
    Step {
        origin: String,
        step: u32,
        problem: String,
    },
    #[error("{origin}: step {step}, function \"{function}\": {problem}")]
    Function {
        origin: String,
        step: u32,
        function: String,
        problem: String,
    },
    #[error("{origin}: limit \"{limit}\": {problem}")]
    Limit {
        origin: String,
        limit: String,
        problem: String,
    },
    #[error(
        "{origin}: step {step}: functions are dependent (rank {rank} of {motors}): {} — condition (9) needs \
         independent functions; replace one of them",
        functions.join(", ")
    )]
    Dependent {
        origin: String,
        step: u32,
        rank: usize,
        motors: usize,
        functions: Vec<String>,
    },
}

// ---- the file as written -------------------------------------------------------------------------------------

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RoleFile {
    name: Option<String>,
    /// `[robot]` (the paper's arms) or `[[robot]]` entries (robots from URDF): [`fbc_model::config::load_machine`].
    robot: Option<toml::Value>,
    #[serde(default)]
    motors: MotorSection,
    #[serde(default)]
    observer: ObserverSection,
    #[serde(default)]
    gains: GainSection,
    #[serde(default)]
    step: Vec<StepSection>,
    #[serde(default)]
    exceptions: ExceptionSection,
    #[serde(default)]
    limit: Vec<LimitSection>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields, default)]
struct ExceptionSection {
    rule: Rule,
    tolerance: f64,
    condition_max: f64,
    braking: f64,
}

impl Default for ExceptionSection {
    fn default() -> Self {
        let p = Policy::default();
        ExceptionSection {
            rule: p.rule,
            tolerance: p.tolerance,
            condition_max: p.condition_max,
            braking: DEFAULT_BRAKING,
        }
    }
}

/// The fraction of τ_max / J_n a position limit counts on to stop its variable, unless the role says otherwise:
/// half, since the other functions keep part of the torque and a margin costs only an earlier engagement.
pub const DEFAULT_BRAKING: f64 = 0.5;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct LimitSection {
    name: String,
    variable: String,
    min: Option<f64>,
    max: Option<f64>,
    hysteresis: f64,
    kp: Option<f64>,
    kv: Option<f64>,
    braking: Option<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields, default)]
struct MotorSection {
    inertia: PerMotor,
    tau_max: f64,
    coulomb: PerMotor,
    viscous: PerMotor,
    friction_epsilon: f64,
}

impl Default for MotorSection {
    fn default() -> Self {
        MotorSection {
            inertia: PerMotor::One(2e-5),
            tau_max: 0.1,
            coulomb: PerMotor::One(2e-3),
            viscous: PerMotor::One(1e-5),
            friction_epsilon: 0.01,
        }
    }
}

/// A motor parameter as written: one value for every motor, or one per motor (what an identification writes).
#[derive(Debug, Clone, PartialEq)]
enum PerMotor {
    One(f64),
    Each(Vec<f64>),
}

impl<'de> Deserialize<'de> for PerMotor {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Visitor;
        impl<'de> serde::de::Visitor<'de> for Visitor {
            type Value = PerMotor;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a number, or an array of numbers with one per motor")
            }
            fn visit_f64<E>(self, v: f64) -> Result<PerMotor, E> {
                Ok(PerMotor::One(v))
            }
            fn visit_i64<E>(self, v: i64) -> Result<PerMotor, E> {
                Ok(PerMotor::One(v as f64))
            }
            fn visit_u64<E>(self, v: u64) -> Result<PerMotor, E> {
                Ok(PerMotor::One(v as f64))
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(
                self,
                mut seq: A,
            ) -> Result<PerMotor, A::Error> {
                let mut v = Vec::new();
                while let Some(x) = seq.next_element::<f64>()? {
                    v.push(x);
                }
                Ok(PerMotor::Each(v))
            }
        }
        d.deserialize_any(Visitor)
    }
}

impl PerMotor {
    /// One value per motor, each checked by `ok`; the field is named with its index where one is wrong.
    fn resolve(
        &self,
        field: &str,
        motors: usize,
        origin: &str,
        expected: &'static str,
        ok: impl Fn(f64) -> bool,
    ) -> Result<Vec<f64>, RoleError> {
        let values = match self {
            PerMotor::One(v) => vec![*v; motors],
            PerMotor::Each(v) if v.len() == motors => v.clone(),
            PerMotor::Each(v) => {
                return Err(RoleError::PerMotor {
                    origin: origin.to_string(),
                    field: field.to_string(),
                    given: v.len(),
                    motors,
                });
            }
        };
        for (j, &v) in values.iter().enumerate() {
            if !ok(v) {
                let field = match self {
                    PerMotor::One(_) => field.to_string(),
                    PerMotor::Each(_) => format!("{field}[{j}]"),
                };
                return Err(RoleError::Parameter {
                    origin: origin.to_string(),
                    field,
                    value: v,
                    expected,
                });
            }
        }
        Ok(values)
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields, default)]
struct ObserverSection {
    dob_cutoff: f64,
    rfob_cutoff: f64,
    force_map: ForceMap,
    rfob_inertia_scale: f64,
}

impl Default for ObserverSection {
    fn default() -> Self {
        ObserverSection {
            dob_cutoff: 30.0,
            rfob_cutoff: 15.0,
            force_map: ForceMap::Paper,
            rfob_inertia_scale: 1.0,
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields, default)]
struct GainSection {
    kp: f64,
    kv: f64,
    kf: f64,
    ks: Option<f64>,
    omega_ref: f64,
    grasp_force: f64,
    grasp_ramp_s: f64,
    grasp_tare: bool,
    resume_ramp_s: f64,
}

impl Default for GainSection {
    fn default() -> Self {
        GainSection {
            kp: 600.0,
            kv: 70.0,
            kf: 8.0,
            ks: None,
            omega_ref: 200.0,
            grasp_force: 9.0,
            grasp_ramp_s: 0.2,
            grasp_tare: false,
            resume_ramp_s: 0.5,
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct StepSection {
    step: u32,
    name: Option<String>,
    functions: Vec<FunctionSection>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FunctionSection {
    name: String,
    coordinate: String,
    law: LawName,
    priority: u32,
    kp: Option<f64>,
    kv: Option<f64>,
    kf: Option<f64>,
    ks: Option<f64>,
    compensation: Option<f64>,
    omega_ref: Option<f64>,
    force: Option<f64>,
    ramp_s: Option<f64>,
    tare: Option<bool>,
    reference: Option<f64>,
}

#[derive(Deserialize, Clone, Copy, PartialEq, Eq, Debug)]
enum LawName {
    RC,
    SC,
    GR,
    VC,
}

// ---- the role as the supervisor uses it ----------------------------------------------------------------------

/// Which matrix maps the arm-space forces to function forces.
#[derive(Deserialize, Debug, Clone, Copy, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum ForceMap {
    /// F_f = fT_a F_a, the paper's eq. (4).
    Paper,
    /// F_f = fT_a^{-T} F_a, the virtual-work dual (docs/control.md §2, "Note on force duality").
    Dual,
}

/// The controller's nominal motor model: inertia and friction per motor (one value for all in the paper's role,
/// one each after an identification), the torque limit and the friction model's ε for all.
#[derive(Debug, Clone, PartialEq)]
pub struct MotorModel {
    /// J_n per motor [kg·m²]: the diagonal of M_n.
    pub inertia: Vec<f64>,
    /// |τ| ≤ τ_max [N·m].
    pub tau_max: f64,
    /// F̂_c per motor [N·m].
    pub coulomb: Vec<f64>,
    /// B̂ per motor [N·m·s/rad].
    pub viscous: Vec<f64>,
    /// ε of sat(ω/ε) in the friction model [rad/s].
    pub friction_epsilon: f64,
}

/// Observer cutoffs and the force map.
#[derive(Debug, Clone, PartialEq)]
pub struct ObserverModel {
    /// g_dis [rad/s].
    pub dob_cutoff: f64,
    /// g_f [rad/s].
    pub rfob_cutoff: f64,
    pub force_map: ForceMap,
    /// J_f / J_n: the fraction of the nominal inertia the RFOB removes.
    pub rfob_inertia_scale: f64,
}

impl ObserverModel {
    /// The time the observers take to converge from rest: five time constants of the slower one, when what
    /// is left of a step in its input is e⁻⁵ < 1 %.
    pub fn settle_s(&self) -> f64 {
        5.0 / self.dob_cutoff.min(self.rfob_cutoff)
    }
}

/// A function of one step, with its gains resolved against the role's defaults.
#[derive(Debug, Clone, PartialEq)]
pub struct Function {
    /// Name, unique in the step; logs, plots and `summary.json` use it.
    pub name: String,
    /// The coordinate as written.
    pub coordinate_text: String,
    /// The coordinate as a row of fT_a over x_a.
    pub coordinate: Vec<f64>,
    pub law: Law,
    /// 1 is the highest.
    pub priority: u32,
    /// Position gain in the law (for SC the spring K_s plus its compensation; 0 for GR and VC).
    pub kp: f64,
    /// SC: the designed spring K_s, the stiffness the mode should show (without the compensation of a known
    /// negative stiffness that `kp` includes); the compliance metric predicts the travel with it.
    pub spring: Option<f64>,
    /// Velocity gain.
    pub kv: f64,
    /// Force gain (0 for RC and VC).
    pub kf: f64,
    /// Velocity reference (ω_ref for VC, 0 otherwise).
    pub v_ref: f64,
    /// GR: the force command and the time it ramps over after activation.
    pub grasp: Option<GraspCommand>,
    /// A fixed position reference; `None` latches the position at activation (bumpless).
    pub reference: Option<f64>,
}

/// The GR law's command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GraspCommand {
    /// F_g,cmd \[N\].
    pub force: f64,
    /// Ramp duration from 0 \[s\].
    pub ramp_s: f64,
    /// Regulate the RFOB's reading above what it read when the law took over (before contact), not the reading
    /// itself: what the RFOB gets wrong about a pose it holds (its model of gravity and friction) then does not
    /// count as grip (docs/control.md §2).
    pub tare: bool,
}

impl GraspCommand {
    /// The command `t` seconds after activation.
    pub fn at(&self, t: f64) -> f64 {
        if self.ramp_s <= 0.0 {
            self.force
        } else {
            self.force * (t / self.ramp_s).clamp(0.0, 1.0)
        }
    }
}

/// The certificate of condition (9) for a step at the robot's nominal pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NominalCertificate {
    pub rank: usize,
    pub condition: f64,
    pub sigma_min: f64,
    pub sigma_max: f64,
}

/// One step of the role: exactly M functions.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    pub id: u32,
    pub name: String,
    pub functions: Vec<Function>,
    /// fT_a: one row per function over x_a.
    pub function_matrix: DMatrix<f64>,
    /// Rank and condition of fT_r at the nominal pose.
    pub nominal: NominalCertificate,
}

/// A validated role.
#[derive(Debug, Clone, PartialEq)]
pub struct Role {
    pub name: String,
    /// Where it came from, for messages.
    pub origin: String,
    /// The paper's arms or robots from URDF.
    pub machine: Machine,
    /// The nominal link masses, for the gravity the RFOB removes (τ_known, docs/control.md §1).
    pub masses: LinkMasses,
    pub motors: MotorModel,
    pub observer: ObserverModel,
    pub steps: Vec<Step>,
    /// Performance limits, highest priority first; every one ranks above every task function.
    pub limits: Vec<Limit>,
    /// How a limit chooses the function it displaces.
    pub policy: Policy,
    /// After a safe stop, the time over which each VC reference returns from the speed its coordinate had to its
    /// own value \[s\] (0: at once).
    pub resume_ramp_s: f64,
}

impl Role {
    /// The paper's role, compiled in.
    pub fn paper() -> Role {
        // The shipped file is checked by the tests; failing here is a build defect, not a user error.
        Role::from_toml(PAPER_ROLE_TOML, "roles/paper.toml (compiled in)")
            .expect("the shipped paper role is valid")
    }

    /// The role the binaries run without `--role`, compiled in: the paper's functions and steps with the margins
    /// a machine not yet calibrated needs (roles/uncalibrated.toml; docs/calibration.md, "Before calibrating").
    pub fn default_role() -> Role {
        Role::from_toml(DEFAULT_ROLE_TOML, "roles/uncalibrated.toml (compiled in)")
            .expect("the shipped default role is valid")
    }

    /// Reads and validates a role file.
    pub fn load(path: &Path) -> Result<Role, RoleError> {
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| RoleError::Io {
            origin: origin.clone(),
            reason: e.to_string(),
        })?;
        Role::from_toml(&text, &origin)
    }

    /// Parses and validates a role from TOML text; `origin` names it in messages.
    pub fn from_toml(text: &str, origin: &str) -> Result<Role, RoleError> {
        let file: RoleFile = toml::from_str(text).map_err(|e| {
            let (line, column, message) = toml_error(text, &e);
            RoleError::Syntax {
                origin: origin.to_string(),
                line,
                column,
                message,
            }
        })?;
        Role::from_file(file, origin)
    }

    fn from_file(file: RoleFile, origin: &str) -> Result<Role, RoleError> {
        let o = || origin.to_string();
        let dir = Path::new(origin).parent().unwrap_or(Path::new("."));
        let (machine, masses) = fbc_model::config::load_machine(file.robot, dir, origin)?;

        let positive = |field: &str, value: f64| -> Result<(), RoleError> {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                Err(RoleError::Parameter {
                    origin: o(),
                    field: field.to_string(),
                    value,
                    expected: "must be finite and > 0",
                })
            }
        };
        let non_negative = |field: &str, value: f64| -> Result<(), RoleError> {
            if value.is_finite() && value >= 0.0 {
                Ok(())
            } else {
                Err(RoleError::Parameter {
                    origin: o(),
                    field: field.to_string(),
                    value,
                    expected: "must be finite and >= 0",
                })
            }
        };
        let m = &file.motors;
        let motors = machine.motors();
        let inertia = m.inertia.resolve(
            "motors.inertia",
            motors,
            origin,
            "must be finite and > 0",
            |v| v.is_finite() && v > 0.0,
        )?;
        positive("motors.tau_max", m.tau_max)?;
        let friction = |p: &PerMotor, field: &str| {
            p.resolve(field, motors, origin, "must be finite and >= 0", |v| {
                v.is_finite() && v >= 0.0
            })
        };
        let coulomb = friction(&m.coulomb, "motors.coulomb")?;
        let viscous = friction(&m.viscous, "motors.viscous")?;
        positive("motors.friction_epsilon", m.friction_epsilon)?;
        let ob = &file.observer;
        positive("observer.dob_cutoff", ob.dob_cutoff)?;
        positive("observer.rfob_cutoff", ob.rfob_cutoff)?;
        positive("observer.rfob_inertia_scale", ob.rfob_inertia_scale)?;
        let g = &file.gains;
        for (f, v) in [
            ("gains.kp", g.kp),
            ("gains.kv", g.kv),
            ("gains.kf", g.kf),
            ("gains.grasp_ramp_s", g.grasp_ramp_s),
            ("gains.resume_ramp_s", g.resume_ramp_s),
        ] {
            non_negative(f, v)?;
        }
        if let Some(ks) = g.ks {
            non_negative("gains.ks", ks)?;
        }
        for (f, v) in [
            ("gains.omega_ref", g.omega_ref),
            ("gains.grasp_force", g.grasp_force),
        ] {
            if !v.is_finite() {
                return Err(RoleError::Parameter {
                    origin: o(),
                    field: f.to_string(),
                    value: v,
                    expected: "must be finite",
                });
            }
        }

        if file.step.is_empty() {
            return Err(RoleError::NoSteps { origin: o() });
        }
        let mut seen = HashSet::new();
        let mut steps = Vec::with_capacity(file.step.len());
        for s in &file.step {
            if !seen.insert(s.step) {
                return Err(RoleError::DuplicateStep {
                    origin: o(),
                    step: s.step,
                });
            }
            steps.push(build_step(s, &machine, g, origin)?);
        }
        steps.sort_by_key(|s| s.id);
        let ex = &file.exceptions;
        positive("exceptions.tolerance", ex.tolerance)?;
        if !(ex.condition_max.is_finite() && ex.condition_max >= 1.0) {
            return Err(RoleError::Parameter {
                origin: o(),
                field: "exceptions.condition_max".into(),
                value: ex.condition_max,
                expected: "must be finite and >= 1",
            });
        }
        if !(0.0..=1.0).contains(&ex.braking) {
            return Err(RoleError::Parameter {
                origin: o(),
                field: "exceptions.braking".into(),
                value: ex.braking,
                expected: "must be in [0, 1] (a fraction of the torque limit; 0 engages at the crossing)",
            });
        }
        // The slowest motor sets what every position limit counts on: a limit then never expects more.
        let heaviest = inertia.iter().copied().fold(0.0, f64::max);
        let braking = Braking {
            fraction: ex.braking,
            motor_acceleration: m.tau_max / heaviest,
        };
        let limits = build_limits(&file.limit, &machine, g, braking, origin)?;
        Ok(Role {
            name: file.name.unwrap_or_else(|| "unnamed".to_string()),
            origin: o(),
            machine,
            masses,
            motors: MotorModel {
                inertia,
                tau_max: m.tau_max,
                coulomb,
                viscous,
                friction_epsilon: m.friction_epsilon,
            },
            observer: ObserverModel {
                dob_cutoff: ob.dob_cutoff,
                rfob_cutoff: ob.rfob_cutoff,
                force_map: ob.force_map,
                rfob_inertia_scale: ob.rfob_inertia_scale,
            },
            steps,
            limits,
            policy: Policy {
                rule: ex.rule,
                tolerance: ex.tolerance,
                condition_max: ex.condition_max,
            },
            resume_ramp_s: g.resume_ramp_s,
        })
    }

    /// The limit with this name.
    pub fn limit(&self, name: &str) -> Option<(usize, &Limit)> {
        self.limits.iter().enumerate().find(|(_, l)| l.name == name)
    }

    /// The paper's arms, or why `what` needs them: calibration, the excitation and the paper's metrics are for
    /// that machine (docs/calibration.md); a role of robots from URDF says so and changes nothing.
    pub fn paper_arms(&self, what: &str) -> Result<&fbc_model::Robot, String> {
        self.machine.arms().ok_or_else(|| {
            format!(
                "{}: {what} is for the paper's arms ([robot]); this role declares robots from URDF ([[robot]]: {})",
                self.origin,
                self.machine.robot_names()
            )
        })
    }

    /// Number of motors M.
    pub fn motors(&self) -> usize {
        self.machine.motors()
    }

    /// The step with this id, or an error that lists the ones there are.
    pub fn step(&self, id: u32) -> Result<&Step, String> {
        self.steps.iter().find(|s| s.id == id).ok_or_else(|| {
            let ids: Vec<String> = self.steps.iter().map(|s| s.id.to_string()).collect();
            format!(
                "role \"{}\" has no step {id} (it has {})",
                self.name,
                ids.join(", ")
            )
        })
    }
}

/// What a position limit counts on to stop its variable: `fraction` of each motor's `motor_acceleration`
/// τ_max / J_n \[rad/s²\].
#[derive(Clone, Copy)]
struct Braking {
    fraction: f64,
    motor_acceleration: f64,
}

fn build_limits(
    sections: &[LimitSection],
    machine: &Machine,
    g: &GainSection,
    braking: Braking,
    origin: &str,
) -> Result<Vec<Limit>, RoleError> {
    let mut names = HashSet::new();
    let mut out = Vec::with_capacity(sections.len());
    if sections.len() > 64 {
        return Err(RoleError::Limit {
            origin: origin.into(),
            limit: sections[64].name.clone(),
            problem: "at most 64 limits (the plan marks the engaged ones in a 64-bit mask)".into(),
        });
    }
    for l in sections {
        let err = |problem: String| RoleError::Limit {
            origin: origin.into(),
            limit: l.name.clone(),
            problem,
        };
        if l.name.is_empty()
            || !l
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        {
            return Err(err("a name is letters, digits, '_' or '-'".into()));
        }
        if !names.insert(l.name.as_str()) {
            return Err(err("name used twice".into()));
        }
        let variable = LimitVariable::parse(&l.variable, machine).map_err(err)?;
        let finite = |key: &str, v: f64| {
            if v.is_finite() {
                Ok(v)
            } else {
                Err(err(format!("`{key}` = {v} must be finite")))
            }
        };
        let bound = match (l.min, l.max, variable.is_speed()) {
            (None, Some(v), true) if v.is_finite() && v > 0.0 => Bound::Magnitude(v),
            (_, _, true) => {
                return Err(err(
                    "a speed limit takes `max` > 0 alone: it bounds |ω| on both sides".into(),
                ));
            }
            (Some(x), None, false) => Bound::Lower(finite("min", x)?),
            (None, Some(x), false) => Bound::Upper(finite("max", x)?),
            (_, _, false) => {
                return Err(err(
                    "give exactly one of `min` and `max` (declare two limits to bound both sides)"
                        .into(),
                ));
            }
        };
        if !(l.hysteresis.is_finite() && l.hysteresis > 0.0) {
            return Err(err(format!(
                "`hysteresis` = {} must be finite and > 0",
                l.hysteresis
            )));
        }
        if let Bound::Magnitude(v) = bound
            && l.hysteresis >= v
        {
            return Err(err(format!(
                "`hysteresis` = {} must be below the speed bound {v}",
                l.hysteresis
            )));
        }
        let kp = if variable.is_speed() {
            if l.kp.is_some() {
                return Err(err(
                    "`kp` does not apply to a speed limit (its law is u = K_v (±v_max − ẋ))".into(),
                ));
            }
            0.0
        } else {
            l.kp.unwrap_or(g.kp)
        };
        let kv = l.kv.unwrap_or(g.kv);
        for (key, v) in [("kp", kp), ("kv", kv)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(err(format!("`{key}` = {v} must be finite and >= 0")));
            }
        }
        if kv == 0.0 {
            return Err(err("`kv` = 0 leaves the limit's law undamped".into()));
        }
        let fraction = match (l.braking, variable.is_speed()) {
            (Some(_), true) => {
                return Err(err(
                    "`braking` does not apply to a speed limit (it engages at the crossing)".into(),
                ));
            }
            (Some(b), false) if !(0.0..=1.0).contains(&b) => {
                return Err(err(format!(
                    "`braking` = {b} must be in [0, 1] (a fraction of the torque limit; 0 engages at the crossing)"
                )));
            }
            (Some(b), false) => b,
            (None, true) => 0.0,
            (None, false) => braking.fraction,
        };
        out.push(Limit {
            name: l.name.clone(),
            variable_text: l.variable.clone(),
            variable,
            bound,
            hysteresis: l.hysteresis,
            kp,
            kv,
            braking: fraction * braking.motor_acceleration,
        });
    }
    Ok(out)
}

fn build_step(
    s: &StepSection,
    machine: &Machine,
    g: &GainSection,
    origin: &str,
) -> Result<Step, RoleError> {
    let m = machine.motors();
    let step_err = |problem: String| RoleError::Step {
        origin: origin.to_string(),
        step: s.step,
        problem,
    };
    if s.functions.len() != m {
        return Err(step_err(format!(
            "has {} functions; a square cooperative Jacobian needs exactly {m}, one per motor (condition (9))",
            s.functions.len()
        )));
    }
    let mut names = HashSet::new();
    let mut priorities = HashSet::new();
    let mut functions = Vec::with_capacity(m);
    for f in &s.functions {
        let fn_err = |problem: String| RoleError::Function {
            origin: origin.to_string(),
            step: s.step,
            function: f.name.clone(),
            problem,
        };
        if f.name.is_empty()
            || !f
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        {
            return Err(fn_err("a name is letters, digits, '_' or '-'".into()));
        }
        if !names.insert(f.name.as_str()) {
            return Err(fn_err("name used twice in this step".into()));
        }
        if f.priority == 0 {
            return Err(fn_err(
                "priority 0: priorities start at 1 (the highest)".into(),
            ));
        }
        if !priorities.insert(f.priority) {
            return Err(fn_err(format!(
                "priority {} used twice in this step",
                f.priority
            )));
        }
        let coordinate =
            parse_coordinate(&f.coordinate, machine).map_err(|e| fn_err(e.to_string()))?;
        let allowed: &[&str] = match f.law {
            LawName::RC => &["kp", "kv", "reference"],
            LawName::SC => &["ks", "compensation", "kv", "kf", "reference"],
            LawName::GR => &["kv", "kf", "force", "ramp_s"],
            LawName::VC => &["kv", "omega_ref"],
        };
        if f.tare.is_some() && f.law != LawName::GR {
            return Err(fn_err(format!(
                "`tare` does not apply to law {:?} (only GR takes it)",
                f.law
            )));
        }
        let given = [
            ("kp", f.kp),
            ("kv", f.kv),
            ("kf", f.kf),
            ("ks", f.ks),
            ("compensation", f.compensation),
            ("omega_ref", f.omega_ref),
            ("force", f.force),
            ("ramp_s", f.ramp_s),
            ("reference", f.reference),
        ];
        for (key, value) in given {
            let Some(v) = value else { continue };
            if !allowed.contains(&key) {
                return Err(fn_err(format!(
                    "`{key}` does not apply to law {:?} (it takes {})",
                    f.law,
                    allowed.join(", ")
                )));
            }
            let ok = match key {
                "omega_ref" | "force" | "reference" | "compensation" => v.is_finite(),
                _ => v.is_finite() && v >= 0.0,
            };
            if !ok {
                return Err(fn_err(format!(
                    "`{key}` = {v} must be finite{}",
                    if matches!(key, "omega_ref" | "force" | "reference") {
                        ""
                    } else {
                        " and >= 0"
                    }
                )));
            }
        }
        let kv = f.kv.unwrap_or(g.kv);
        let kf = f.kf.unwrap_or(g.kf);
        let (law, kp, kf, v_ref, grasp) = match f.law {
            LawName::RC => (Law::RigidCoupling, f.kp.unwrap_or(g.kp), 0.0, 0.0, None),
            LawName::SC => (
                Law::SpringCoupling,
                f.ks.or(g.ks).unwrap_or(g.kp) + f.compensation.unwrap_or(0.0),
                kf,
                0.0,
                None,
            ),
            LawName::GR => (
                Law::Grasp,
                0.0,
                kf,
                0.0,
                Some(GraspCommand {
                    force: f.force.unwrap_or(g.grasp_force),
                    ramp_s: f.ramp_s.unwrap_or(g.grasp_ramp_s),
                    tare: f.tare.unwrap_or(g.grasp_tare),
                }),
            ),
            LawName::VC => (
                Law::VelocityControl,
                0.0,
                0.0,
                f.omega_ref.unwrap_or(g.omega_ref),
                None,
            ),
        };
        if kp < 0.0 {
            return Err(RoleError::Function {
                origin: origin.to_string(),
                step: s.step,
                function: f.name.clone(),
                problem: format!("spring plus compensation is {kp}, a negative stiffness"),
            });
        }
        let spring = (f.law == LawName::SC).then(|| f.ks.or(g.ks).unwrap_or(g.kp));
        functions.push(Function {
            name: f.name.clone(),
            spring,
            coordinate_text: f.coordinate.clone(),
            coordinate,
            law,
            priority: f.priority,
            kp,
            kv,
            kf,
            v_ref,
            grasp,
            reference: f.reference,
        });
    }
    let function_matrix =
        DMatrix::from_fn(m, machine.coordinates(), |i, j| functions[i].coordinate[j]);
    let t = machine.cooperative_jacobian(&function_matrix, &machine.nominal_motor_angles());

    // On the paper's arms dependence is a property of fT_a alone (aT_v vT_r is invertible away from singular
    // poses): a left null vector c of fT_a, cᵀ fT_a = 0, names the functions that combine to nothing. A URDF robot
    // has more coordinates than motors (x and q), so its functions may be independent over x_a and still
    // dependent through aT_r: there the test is on fT_r at the start pose.
    let fa: Svd = if machine.arms().is_some() {
        svd(&function_matrix)
    } else {
        svd(&t)
    };
    let tol = 1e-9 * fa.sigma_max();
    let rank = fa.rank(tol);
    if rank < m {
        let mut involved = vec![false; m];
        for k in rank..m {
            let c = fa.left_vector(k);
            let scale = c.iter().fold(0.0f64, |a, &b| a.max(b.abs()));
            for (i, &ci) in c.iter().enumerate() {
                involved[i] |= ci.abs() > 1e-6 * scale;
            }
        }
        let functions = functions
            .iter()
            .zip(&involved)
            .filter(|(_, b)| **b)
            .map(|(f, _)| f.name.clone())
            .collect();
        return Err(RoleError::Dependent {
            origin: origin.to_string(),
            step: s.step,
            rank,
            motors: m,
            functions,
        });
    }
    let ts = svd(&t);
    let nominal = NominalCertificate {
        rank: ts.rank(f64::EPSILON * m as f64 * ts.sigma_max()),
        condition: ts.sigma_max() / ts.sigma_min(),
        sigma_min: ts.sigma_min(),
        sigma_max: ts.sigma_max(),
    };
    if nominal.rank < m {
        return Err(step_err(format!(
            "fT_r has rank {} of {m} at the nominal pose: the functions are independent but the pose is singular",
            nominal.rank
        )));
    }
    Ok(Step {
        id: s.step,
        name: s.name.clone().unwrap_or_default(),
        functions,
        function_matrix,
        nominal,
    })
}

/// The paper's role generalised to `arms` arms, as TOML: per axis a sum mode and N − 1 differences "arm A minus
/// arm k", VC on every sum motor, the laws of Table I (SC on the grasping mode in Step 1, GR from Step 2, SC on the
/// pitching mode z2 in Step 3 and on the up-down mode z1 in Step 4), priorities ordered as in Table I
/// (d modes, then z modes from the last, then θ modes from the last, then the sums). For three arms it states the
/// same functions as `roles/paper.toml`, its Step 3 compensation included, but not its performance limits, which
/// are the paper's three arms' own. This is how the 12- and 48-arm systems (72 and 288 motors) are built.
///
/// The compensation: in Step 3 the tips stick to the object, and with three arms the pitching mode z2 = z(A) − z(B),
/// the other z modes held, is a rigid tilt of the object (three points make a plane). The grip tilts with it, and
/// eq. (4)'s force on z2 gains a negative stiffness K_f F_g/(3 r₀) = 8 · 9 / (3 · 0.05) = 480, which the role adds
/// to the spring (docs/control.md §8). With more arms the other N − 1 tips, held level with each other, fix the
/// object's plane: z2 moves B's tip alone, no tilt, and there is nothing to compensate. Without it, `rt-launch
/// --arms 3` missed the Step 3 return claim (4.34 mm against ≤ 1 mm, in process) that the paper's role meets.
pub fn paper_pattern_toml(arms: usize) -> String {
    use fbc_model::ArmName;
    use std::fmt::Write;
    let n = arms;
    let name = |i: usize| ArmName(i).to_string();
    let mut coords: Vec<(String, String, u32)> = Vec::new();
    for (axis, var, prio) in [
        (
            "d",
            "d",
            Box::new(|k: usize| k as u32) as Box<dyn Fn(usize) -> u32>,
        ),
        ("th", "th", Box::new(move |k: usize| (3 * n + 1 - k) as u32)),
        ("z", "z", Box::new(move |k: usize| (2 * n + 1 - k) as u32)),
    ] {
        let sum: Vec<String> = (0..n).map(|i| format!("{var}({})", name(i))).collect();
        coords.push((format!("{axis}1"), sum.join(" + "), prio(1)));
        for k in 1..n {
            coords.push((
                format!("{axis}{}", k + 1),
                format!("{var}(A) - {var}({})", name(k)),
                prio(k + 1),
            ));
        }
    }
    let mut s = String::new();
    let _ = writeln!(s, "name = \"paper-{n}-arms\"\n\n[robot]\narms = {n}\n");
    let names = [
        "Open and close in the grasping mode only",
        "Grasp the object; hold its position and attitude",
        "Tilt the object in the pitching mode while grasping it",
        "Move the object up and down while grasping it",
    ];
    for (step, title) in (1..=4u32).zip(names) {
        let _ = writeln!(
            s,
            "[[step]]\nstep = {step}\nname = \"{title}\"\nfunctions = ["
        );
        for (fname, coord, prio) in &coords {
            let law = match (step, fname.as_str()) {
                (1, "d1") => "SC",
                (_, "d1") => "GR",
                (3, "z2") | (4, "z1") => "SC",
                _ => "RC",
            };
            // the paper's three arms' pitch (above): K_f F_g / (3 r₀) with Table II's K_f and the scenario's grip
            let compensation = match (step, fname.as_str(), n) {
                (3, "z2", 3) => ", compensation = 480.0",
                _ => "",
            };
            let _ = writeln!(
                s,
                "  {{ name = \"{fname}\", coordinate = \"{coord}\", law = \"{law}\", priority = {prio}{compensation} }},"
            );
        }
        for i in 0..n {
            for j in 1..=3 {
                let k = 3 * i + j;
                let _ = writeln!(
                    s,
                    "  {{ name = \"s{k}\", coordinate = \"s({},{j})\", law = \"VC\", priority = {} }},",
                    name(i),
                    3 * n + k
                );
            }
        }
        let _ = writeln!(s, "]\n");
    }
    s
}
