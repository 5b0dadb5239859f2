//! Plant parameters from TOML. The defaults are docs/control.md §3–4's values and are compiled in; a plant file changes any
//! of them, so the plant can differ from the controller's nominal model. Unknown keys are refused.

use crate::chain::{Wall, WallSection};
use fbc_model::config::{MachineError, toml_error};
use fbc_model::{LinkMasses, Machine};
use serde::Deserialize;

/// The default plant file.
pub const DEFAULT_PLANT_TOML: &str = include_str!("../../plants/paper.toml");

/// The paper's plant file with `n` arms, as `rt-launch --arms N` runs it: integrated by Dormand–Prince 5(4) where the
/// paper's plant takes five RK4 steps a period. At 48 arms the five steps took half the period on a 2-vCPU machine,
/// and with hal-sim and rt-core on one CPU the run fell to 0.6–0.85× real time; the error-controlled steps keep the
/// claims' figures to four digits (docs/timing.md, "The simulated plant").
pub fn paper_toml_for_arms(n: usize) -> String {
    DEFAULT_PLANT_TOML
        .replacen("arms = 3", &format!("arms = {n}"), 1)
        .replacen(
            PAPER_INTEGRATOR_LINE,
            "method = \"dopri5\"        # error-controlled steps (rt-launch --arms: docs/timing.md)",
            1,
        )
}

/// The paper's `[integrator]` line in plants/paper.toml.
const PAPER_INTEGRATOR_LINE: &str = "substeps = 5             # RK4 steps per control period";

/// Why a plant file cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlantError {
    #[error("{origin}: cannot read: {reason}")]
    Io { origin: String, reason: String },
    #[error("{origin}:{line}:{column}: {message}")]
    Syntax {
        origin: String,
        line: usize,
        column: usize,
        message: String,
    },
    #[error("{origin}: {field} = {value}: {expected}")]
    Value {
        origin: String,
        field: &'static str,
        value: f64,
        expected: &'static str,
    },
    #[error("{0}")]
    Machine(#[from] MachineError),
    #[error("{origin}: {what}: {reason}")]
    Entry {
        origin: String,
        what: String,
        reason: String,
    },
}

/// Friction of one motor (docs/control.md §3): f(ω) = [F_c + (F_s − F_c) e^{−(ω/ω_st)²}] tanh(ω/ε) + B ω.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MotorParams {
    /// Rotor inertia J_m [kg·m²].
    pub inertia: f64,
    /// Coulomb friction F_c [N·m].
    pub coulomb: f64,
    /// Static (Stribeck peak) friction F_s [N·m].
    pub stribeck: f64,
    /// Stribeck speed ω_st [rad/s].
    pub stribeck_speed: f64,
    /// Viscous friction B [N·m·s/rad].
    pub viscous: f64,
    /// Smoothing ε of the sign [rad/s].
    pub epsilon: f64,
    /// The drive's own torque limit [N·m].
    pub tau_max: f64,
}

impl Default for MotorParams {
    fn default() -> Self {
        MotorParams {
            inertia: 2e-5,
            coulomb: 2e-3,
            stribeck: 3e-3,
            stribeck_speed: 2.0,
            viscous: 1e-5,
            epsilon: 0.01,
            tau_max: 0.1,
        }
    }
}

impl MotorParams {
    /// f(ω).
    pub fn friction(&self, w: f64) -> f64 {
        let x = w / self.stribeck_speed;
        // Beyond these arguments the two functions are exactly 0 and ±1 in double precision (e^-746 is below half
        // the least subnormal; 1 − tanh 22 < 2^-62), and the plant's spinning sum motors are far beyond both: it
        // skips the two calls that were a third of its step, and gives the same bits.
        let stribeck = if x * x > 746.0 { 0.0 } else { (-x * x).exp() };
        let u = w / self.epsilon;
        let sign = if u.abs() >= 22.0 {
            1f64.copysign(u)
        } else {
            u.tanh()
        };
        (self.coulomb + (self.stribeck - self.coulomb) * stribeck) * sign + self.viscous * w
    }
}

/// The cylinder and the tip pads (docs/control.md §4).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObjectParams {
    /// Radius R_o \[m\].
    pub radius: f64,
    /// Height \[m\].
    pub height: f64,
    /// Mass m_o \[kg\].
    pub mass: f64,
    /// Tip pad radius r_t \[m\].
    pub pad_radius: f64,
    /// Normal stiffness K_c [N/m].
    pub contact_stiffness: f64,
    /// Normal damping C_c [N·s/m].
    pub contact_damping: f64,
    /// Tangential stick stiffness K_t [N/m].
    pub tangential_stiffness: f64,
    /// Tangential damping C_t [N·s/m].
    pub tangential_damping: f64,
    /// Coulomb coefficient μ.
    pub friction: f64,
    /// Stiffness of the hand that inserts the object and lets it go [N/m].
    pub hand_stiffness: f64,
    /// Damping of that hand [N·s/m].
    pub hand_damping: f64,
}

impl Default for ObjectParams {
    fn default() -> Self {
        ObjectParams {
            radius: 0.04,
            height: 0.10,
            mass: 0.2,
            pad_radius: 0.01,
            contact_stiffness: 500.0,
            contact_damping: 5.0,
            tangential_stiffness: 2000.0,
            tangential_damping: 10.0,
            friction: 0.8,
            hand_stiffness: 300.0,
            hand_damping: 10.0,
        }
    }
}

/// What the drives measure (docs/files.md, "Plant files"): the ideal sensors by default. A real drive reports its
/// angle through an encoder of finite resolution and its speed with noise; these let a plant do the same, so that
/// what runs on it (the observers, an identification) meets a measurement and not the truth.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorParams {
    /// Encoder counts per motor revolution; the reported angle is the count's. 0: the exact angle.
    pub encoder_counts: u64,
    /// Standard deviation of white Gaussian noise on the reported speed [rad/s]. 0: the exact speed.
    pub speed_noise: f64,
    /// Seed of the noise, so that a noisy run repeats exactly.
    pub seed: u64,
}

impl Default for SensorParams {
    fn default() -> Self {
        SensorParams {
            encoder_counts: 0,
            speed_noise: 0.0,
            seed: 1,
        }
    }
}

impl SensorParams {
    /// Whether the drives report the truth.
    pub fn ideal(&self) -> bool {
        self.encoder_counts == 0 && self.speed_noise == 0.0
    }
}

#[derive(Deserialize, Default, Clone, Copy, PartialEq)]
#[serde(rename_all = "lowercase")]
enum Method {
    #[default]
    Rk4,
    Dopri5,
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
struct IntegratorSection {
    method: Method,
    substeps: Option<usize>,
    tolerance: Option<f64>,
}

/// How the plant integrates a control period, the torques held (docs/control.md §1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Integrator {
    /// `substeps` classical RK4 steps a period: the paper's plant (5), and the robots from URDF.
    Rk4 { substeps: usize },
    /// Dormand–Prince 5(4) with step-size control: as few steps a period as keep every step's error estimate within
    /// `tolerance` · (1 + |x_i|) in every state component x_i. The paper's arms only (docs/timing.md, "The
    /// simulated plant": what it does to the 48-arm plant's step and to its trajectories).
    Dopri5 { tolerance: f64 },
}

impl Integrator {
    /// The paper's plant's: 5 RK4 steps a period.
    pub const PAPER: Integrator = Integrator::Rk4 { substeps: 5 };
    /// The step-size control's default tolerance.
    pub const DOPRI5_TOLERANCE: f64 = 1e-9;
}

impl std::fmt::Display for Integrator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Integrator::Rk4 { substeps } => write!(f, "RK4, {substeps} steps a period"),
            Integrator::Dopri5 { tolerance } => {
                write!(f, "Dormand–Prince 5(4), tolerance {tolerance:e}")
            }
        }
    }
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct PlantFile {
    /// `[robot]` (the paper's arms) or `[[robot]]` entries (robots from URDF): [`fbc_model::config::load_machine`].
    robot: Option<toml::Value>,
    /// Walls the URDF robots' tips may meet (docs/robots.md).
    #[serde(default)]
    wall: Vec<WallSection>,
    #[serde(default)]
    motors: MotorParams,
    #[serde(default)]
    object: ObjectParams,
    #[serde(default)]
    sensors: SensorParams,
    #[serde(default)]
    integrator: IntegratorSection,
}

/// A validated plant description.
#[derive(Debug, Clone, PartialEq)]
pub struct PlantParams {
    /// The paper's arms or robots from URDF (direct drives).
    pub machine: Machine,
    /// Walls in the world, for the URDF robots' tips, each with the robot it is for (`None`: every robot).
    pub walls: Vec<(Wall, Option<usize>)>,
    pub masses: LinkMasses,
    pub motors: MotorParams,
    pub object: ObjectParams,
    pub sensors: SensorParams,
    /// How a control period is integrated (`[integrator]`).
    pub integrator: Integrator,
}

impl PlantParams {
    /// The compiled-in default plant: docs/control.md §3–4.
    pub fn paper() -> PlantParams {
        PlantParams::from_toml(DEFAULT_PLANT_TOML, "plants/paper.toml (compiled in)")
            .expect("the shipped plant is valid")
    }

    /// Reads and validates a plant file.
    pub fn load(path: &std::path::Path) -> Result<PlantParams, PlantError> {
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| PlantError::Io {
            origin: origin.clone(),
            reason: e.to_string(),
        })?;
        PlantParams::from_toml(&text, &origin)
    }

    /// Parses and validates plant TOML; `origin` names it in messages.
    pub fn from_toml(text: &str, origin: &str) -> Result<PlantParams, PlantError> {
        let o = || origin.to_string();
        let file: PlantFile = toml::from_str(text).map_err(|e| {
            let (line, column, message) = toml_error(text, &e);
            PlantError::Syntax {
                origin: o(),
                line,
                column,
                message,
            }
        })?;
        let dir = std::path::Path::new(origin)
            .parent()
            .unwrap_or(std::path::Path::new("."));
        let (machine, masses) = fbc_model::config::load_machine(file.robot, dir, origin)?;
        if let Some(r) = machine
            .urdf()
            .into_iter()
            .flatten()
            .find(|r| r.drive != fbc_model::urdf::Drive::Direct)
        {
            return Err(PlantError::Entry {
                origin: o(),
                what: format!("robot `{}`", r.name),
                reason: "hal-sim simulates URDF robots with direct drives; a twin drive is for role files".into(),
            });
        }
        if machine.arms().is_some() && !file.wall.is_empty() {
            return Err(PlantError::Entry {
                origin: o(),
                what: "[[wall]]".into(),
                reason:
                    "walls are for robots from URDF ([[robot]]); the paper's arms meet the object"
                        .into(),
            });
        }
        let mut walls = Vec::with_capacity(file.wall.len());
        for (k, w) in file.wall.iter().enumerate() {
            let bad = |reason: String| PlantError::Entry {
                origin: o(),
                what: format!("[[wall]] number {}", k + 1),
                reason,
            };
            let wall = w.into_wall().map_err(|e| bad(e.to_string()))?;
            let robot = match &w.robot {
                None => None,
                Some(name) => Some(machine.robot_index(name).ok_or_else(|| {
                    bad(format!(
                        "robot = \"{name}\": no such robot (this plant's are {})",
                        machine.robot_names()
                    ))
                })?),
            };
            walls.push((wall, robot));
        }
        let (m, ob) = (&file.motors, &file.object);
        let positive: [(&'static str, f64); 9] = [
            ("motors.inertia", m.inertia),
            ("motors.stribeck_speed", m.stribeck_speed),
            ("motors.epsilon", m.epsilon),
            ("motors.tau_max", m.tau_max),
            ("object.radius", ob.radius),
            ("object.height", ob.height),
            ("object.mass", ob.mass),
            ("object.contact_stiffness", ob.contact_stiffness),
            ("object.tangential_stiffness", ob.tangential_stiffness),
        ];
        for (field, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(PlantError::Value {
                    origin: o(),
                    field,
                    value,
                    expected: "must be finite and > 0",
                });
            }
        }
        let non_negative: [(&'static str, f64); 9] = [
            ("motors.coulomb", m.coulomb),
            ("motors.stribeck", m.stribeck),
            ("motors.viscous", m.viscous),
            ("object.pad_radius", ob.pad_radius),
            ("object.contact_damping", ob.contact_damping),
            ("object.tangential_damping", ob.tangential_damping),
            ("object.friction", ob.friction),
            ("object.hand_stiffness", ob.hand_stiffness),
            ("object.hand_damping", ob.hand_damping),
        ];
        for (field, value) in non_negative {
            if !(value.is_finite() && value >= 0.0) {
                return Err(PlantError::Value {
                    origin: o(),
                    field,
                    value,
                    expected: "must be finite and >= 0",
                });
            }
        }
        let sn = file.sensors.speed_noise;
        if !(sn.is_finite() && sn >= 0.0) {
            return Err(PlantError::Value {
                origin: o(),
                field: "sensors.speed_noise",
                value: sn,
                expected: "must be finite and >= 0",
            });
        }
        let counts = file.sensors.encoder_counts;
        if counts != 0 && !(16..=1 << 32).contains(&counts) {
            return Err(PlantError::Value {
                origin: o(),
                field: "sensors.encoder_counts",
                value: counts as f64,
                expected: "must be 0 (exact) or 16 to 2^32 counts per revolution",
            });
        }
        let integrator = integrator(&file.integrator, machine.arms().is_some(), origin)?;
        Ok(PlantParams {
            machine,
            walls,
            masses,
            motors: file.motors,
            object: file.object,
            sensors: file.sensors,
            integrator,
        })
    }
}

/// `[integrator]`, checked: each key for its method, within range.
fn integrator(
    section: &IntegratorSection,
    paper_arms: bool,
    origin: &str,
) -> Result<Integrator, PlantError> {
    let entry = |reason: &str| PlantError::Entry {
        origin: origin.to_string(),
        what: "[integrator]".into(),
        reason: reason.into(),
    };
    match section.method {
        Method::Rk4 => {
            if section.tolerance.is_some() {
                return Err(entry(
                    "tolerance is for method = \"dopri5\"; RK4 takes substeps",
                ));
            }
            let substeps = section.substeps.unwrap_or(5);
            if !(1..=100).contains(&substeps) {
                return Err(PlantError::Value {
                    origin: origin.to_string(),
                    field: "integrator.substeps",
                    value: substeps as f64,
                    expected: "must be 1 to 100",
                });
            }
            Ok(Integrator::Rk4 { substeps })
        }
        Method::Dopri5 => {
            if section.substeps.is_some() {
                return Err(entry(
                    "substeps is for method = \"rk4\"; dopri5 chooses its steps to meet its tolerance",
                ));
            }
            if !paper_arms {
                return Err(entry(
                    "method = \"dopri5\" is for the paper's arms; robots from URDF integrate with RK4",
                ));
            }
            let tolerance = section.tolerance.unwrap_or(Integrator::DOPRI5_TOLERANCE);
            if !(tolerance.is_finite() && (1e-14..=1e-3).contains(&tolerance)) {
                return Err(PlantError::Value {
                    origin: origin.to_string(),
                    field: "integrator.tolerance",
                    value: tolerance,
                    expected: "must be 1e-14 to 1e-3",
                });
            }
            Ok(Integrator::Dopri5 { tolerance })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::{DEFAULT_PLANT_TOML, Integrator, MotorParams, PlantParams};

    #[test]
    fn the_plant_for_n_arms_is_the_papers_with_n_arms_and_dopri5() {
        assert_eq!(PlantParams::paper().integrator, Integrator::PAPER);
        for n in [3, 12, 48] {
            let text = super::paper_toml_for_arms(n);
            let p = PlantParams::from_toml(&text, "n arms").expect("valid");
            assert_eq!(p.machine.robots(), n);
            assert_eq!(
                p.integrator,
                Integrator::Dopri5 {
                    tolerance: Integrator::DOPRI5_TOLERANCE
                }
            );
            // nothing else differs from the paper's plant
            let paper = PlantParams::paper();
            assert_eq!(
                (p.motors, p.object, p.masses),
                (paper.motors, paper.object, paper.masses)
            );
        }
    }

    /// Each `[integrator]` key belongs to one method; a value out of range or a method from nowhere is refused and
    /// named.
    #[test]
    fn integrator_keys_are_checked() {
        let with =
            |section: &str| DEFAULT_PLANT_TOML.replacen(super::PAPER_INTEGRATOR_LINE, section, 1);
        for (section, needle) in [
            ("substeps = 0", "integrator.substeps"),
            ("tolerance = 1e-9", "tolerance is for method = \"dopri5\""),
            (
                "method = \"dopri5\"\nsubsteps = 5",
                "substeps is for method = \"rk4\"",
            ),
            (
                "method = \"dopri5\"\ntolerance = 0.1",
                "integrator.tolerance",
            ),
            (
                "method = \"dopri5\"\ntolerance = nan",
                "integrator.tolerance",
            ),
            ("method = \"euler\"", "unknown variant `euler`"),
        ] {
            let e = PlantParams::from_toml(&with(section), "p.toml")
                .expect_err(section)
                .to_string();
            assert!(e.contains(needle), "{section}: {e}");
        }
        let ok = PlantParams::from_toml(&with("method = \"dopri5\"\ntolerance = 1e-11"), "p.toml")
            .expect("valid");
        assert_eq!(ok.integrator, Integrator::Dopri5 { tolerance: 1e-11 });
        // robots from URDF take RK4's fixed steps
        let bilateral = concat!(env!("CARGO_MANIFEST_DIR"), "/../plants/bilateral.toml");
        let text = std::fs::read_to_string(bilateral).expect("the shipped bilateral plant");
        assert!(PlantParams::from_toml(&text, bilateral).is_ok());
        let e = PlantParams::from_toml(
            &text.replacen("substeps = 2", "method = \"dopri5\"", 1),
            bilateral,
        )
        .expect_err("dopri5 for URDF robots")
        .to_string();
        assert!(e.contains("is for the paper's arms"), "{e}");
        let rk = PlantParams::from_toml(&with("method = \"rk4\"\nsubsteps = 8"), "p.toml")
            .expect("valid");
        assert_eq!(rk.integrator, Integrator::Rk4 { substeps: 8 });
    }

    /// The friction's shortcuts give the bits of the whole formula, at the thresholds, across them and far beyond
    /// (the paper's runs repeat byte for byte on them: docs/timing.md, "The simulated plant").
    #[test]
    fn friction_shortcuts_give_the_formulas_bits() {
        let m = MotorParams::default();
        let whole = |w: f64| {
            let x = w / m.stribeck_speed;
            (m.coulomb + (m.stribeck - m.coulomb) * (-x * x).exp()) * (w / m.epsilon).tanh()
                + m.viscous * w
        };
        let mut speeds = vec![
            0.0,
            1e-300,
            0.219,
            0.22,
            0.2201,
            54.6,
            54.64,
            54.65,
            100.0,
            1e6,
            f64::MAX,
        ];
        speeds.extend((0..20_000).map(|k| k as f64 * 0.005));
        for w in speeds {
            for w in [w, -w] {
                assert_eq!(m.friction(w).to_bits(), whole(w).to_bits(), "ω = {w}");
            }
        }
    }
}
