//! What the role file (the controller's nominal model) and the plant file (the simulated truth) share: the
//! `[robot]` section — geometry, nominal pose and link masses — and the position of a TOML error, so that both
//! report `file:line:column: message` the same way. Never used by the cycle.

use crate::urdf::{Drive, UrdfRobot};
use crate::{LinkMasses, Robot, RobotError};
use serde::Deserialize;

/// The `[robot]` section as written. Every key has docs/control.md §3–4's default; unknown keys are refused.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobotSection {
    pub arms: usize,
    pub link1: f64,
    pub link2: f64,
    pub base_radius: f64,
    pub base_height: f64,
    pub gear_ratio: f64,
    pub nominal_joints: [f64; 3],
    pub link1_mass: f64,
    pub link2_mass: f64,
    pub tip_mass: f64,
    pub yaw_inertia: f64,
    pub gravity: f64,
}

impl Default for RobotSection {
    fn default() -> Self {
        let r = Robot::paper(3);
        let m = LinkMasses::paper();
        RobotSection {
            arms: r.arms,
            link1: r.link1,
            link2: r.link2,
            base_radius: r.base_radius,
            base_height: r.base_height,
            gear_ratio: r.gear_ratio,
            nominal_joints: r.nominal_joints,
            link1_mass: m.link1,
            link2_mass: m.link2,
            tip_mass: m.tip,
            yaw_inertia: m.yaw_inertia,
            gravity: m.gravity,
        }
    }
}

/// Why a `[robot]` section cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RobotSectionError {
    #[error("{0}")]
    Robot(#[from] RobotError),
    #[error("robot.{field} = {value}: must be finite and >= 0")]
    Mass { field: &'static str, value: f64 },
}

impl RobotSection {
    /// The validated robot and its link masses.
    pub fn into_parts(self) -> Result<(Robot, LinkMasses), RobotSectionError> {
        let robot = Robot {
            arms: self.arms,
            link1: self.link1,
            link2: self.link2,
            base_radius: self.base_radius,
            base_height: self.base_height,
            gear_ratio: self.gear_ratio,
            nominal_joints: self.nominal_joints,
        };
        robot.validate()?;
        for (field, value) in [
            ("link1_mass", self.link1_mass),
            ("link2_mass", self.link2_mass),
            ("tip_mass", self.tip_mass),
            ("yaw_inertia", self.yaw_inertia),
            ("gravity", self.gravity),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(RobotSectionError::Mass { field, value });
            }
        }
        let masses = LinkMasses {
            link1: self.link1_mass,
            link2: self.link2_mass,
            tip: self.tip_mass,
            yaw_inertia: self.yaw_inertia,
            gravity: self.gravity,
        };
        Ok((robot, masses))
    }
}

/// A TOML error of `text` as (line, column, one-line message); line and column start at 1 (0 if unknown).
pub fn toml_error(text: &str, e: &toml::de::Error) -> (usize, usize, String) {
    let (line, column) = e.span().map_or((0, 0), |s| {
        let before = &text[..s.start.min(text.len())];
        (
            before.matches('\n').count() + 1,
            before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1,
        )
    });
    (
        line,
        column,
        e.message().replace('\n', " ").trim().to_string(),
    )
}

/// How a URDF robot's motors drive its joints (docs/robots.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DriveKind {
    /// One motor per joint: θ_k = q_k.
    #[default]
    Direct,
    /// Two motors per joint through a differential (docs/control.md §3): q_k = (θ_2k − θ_2k+1)/(2N).
    Twin,
}

/// One `[[robot]]` entry of a role or plant file: a robot from URDF, placed in the world. Unknown keys are refused.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UrdfRobotSection {
    /// What coordinates call it: `x(M)`, `q(M,2)`.
    pub name: String,
    /// The URDF file, relative to the file that names it.
    pub urdf: String,
    /// The root link's origin in the world \[m\].
    #[serde(default)]
    pub base: [f64; 3],
    /// The root link's turn about the world's z \[rad\].
    #[serde(default)]
    pub yaw: f64,
    /// The link whose origin is the robot's tip.
    pub tip: String,
    #[serde(default)]
    pub drive: DriveKind,
    /// N of a twin drive; not taken with a direct one.
    pub gear_ratio: Option<f64>,
    /// The joint angles at the start, root first \[rad\] (default 0 for every joint).
    pub q0: Option<Vec<f64>>,
}

/// Why a `[[robot]]` entry cannot be used. One line, naming the file and the robot.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum UrdfRobotError {
    #[error("{origin}: robot `{robot}`: {reason}")]
    Entry {
        origin: String,
        robot: String,
        reason: String,
    },
    /// The URDF itself; its message names the URDF file.
    #[error("{origin}: robot `{robot}`: {source}")]
    Urdf {
        origin: String,
        robot: String,
        source: Box<crate::urdf::UrdfError>,
    },
}

impl UrdfRobotSection {
    /// Loads the URDF (relative to `dir`, the directory of `origin`, the file that names it), takes the chain to
    /// the tip and places it.
    pub fn load(&self, dir: &std::path::Path, origin: &str) -> Result<UrdfRobot, UrdfRobotError> {
        let bad = |reason: String| UrdfRobotError::Entry {
            origin: origin.to_string(),
            robot: self.name.clone(),
            reason,
        };
        let mut chars = self.name.chars();
        let named = chars.next().is_some_and(|c| c.is_ascii_alphabetic())
            && chars.all(|c| c.is_ascii_alphanumeric() || c == '_');
        if !named {
            return Err(bad(
                "a name is a letter, then letters, digits or _ (coordinates call it: x(NAME))"
                    .into(),
            ));
        }
        if !self.base.iter().chain([&self.yaw]).all(|v| v.is_finite()) {
            return Err(bad(format!(
                "base = {:?}, yaw = {}: must be finite",
                self.base, self.yaw
            )));
        }
        let drive = match (self.drive, self.gear_ratio) {
            (DriveKind::Direct, None) => Drive::Direct,
            (DriveKind::Direct, Some(n)) => {
                return Err(bad(format!(
                    "gear_ratio = {n} is for drive = \"twin\"; a direct drive has none"
                )));
            }
            (DriveKind::Twin, Some(n)) if n.is_finite() && n > 0.0 => Drive::Twin { gear_ratio: n },
            (DriveKind::Twin, Some(n)) => {
                return Err(bad(format!("gear_ratio = {n}: must be a positive number")));
            }
            (DriveKind::Twin, None) => {
                return Err(bad("drive = \"twin\" needs its gear_ratio".into()));
            }
        };
        let mut chain =
            crate::urdf::SerialChain::load(&dir.join(&self.urdf), &self.tip).map_err(|source| {
                UrdfRobotError::Urdf {
                    origin: origin.to_string(),
                    robot: self.name.clone(),
                    source: Box::new(source),
                }
            })?;
        if chain.dof() != 3 {
            return Err(bad(format!(
                "{} has {} movable joints from `{}` to `{}`; a URDF robot's coordinates are its tip's x, y and z, \
                 which take 3",
                self.urdf,
                chain.dof(),
                chain.root,
                chain.tip
            )));
        }
        let start = match &self.q0 {
            None => vec![0.0; chain.dof()],
            Some(q) if q.len() != chain.dof() => {
                return Err(bad(format!(
                    "q0 has {} angles and the chain {} joints",
                    q.len(),
                    chain.dof()
                )));
            }
            Some(q) if !q.iter().all(|v| v.is_finite()) => {
                return Err(bad(format!("q0 = {q:?}: must be finite")));
            }
            Some(q) => q.clone(),
        };
        chain.base = nalgebra::Isometry3::from_parts(
            nalgebra::Translation3::new(self.base[0], self.base[1], self.base[2]),
            nalgebra::UnitQuaternion::from_euler_angles(0.0, 0.0, self.yaw),
        );
        Ok(UrdfRobot {
            name: self.name.clone(),
            chain,
            drive,
            start,
        })
    }
}

/// Loads every `[[robot]]` entry of `origin` (whose directory is `dir`), in order; two with one name are refused.
pub fn load_urdf_robots(
    sections: &[UrdfRobotSection],
    dir: &std::path::Path,
    origin: &str,
) -> Result<Vec<UrdfRobot>, UrdfRobotError> {
    let mut robots: Vec<UrdfRobot> = Vec::with_capacity(sections.len());
    for s in sections {
        if robots.iter().any(|r| r.name == s.name) {
            return Err(UrdfRobotError::Entry {
                origin: origin.to_string(),
                robot: s.name.clone(),
                reason: "a second robot with this name".into(),
            });
        }
        robots.push(s.load(dir, origin)?);
    }
    Ok(robots)
}

/// Why the `robot` entries of a role or plant file cannot be used. One line, naming the file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MachineError {
    #[error("{origin}: {source}")]
    Robot {
        origin: String,
        source: RobotSectionError,
    },
    #[error("{origin}: {message}")]
    Entry { origin: String, message: String },
    #[error("{0}")]
    Urdf(#[from] UrdfRobotError),
}

/// The machine of a role or plant file from its `robot` key, kept as TOML: absent or a table (`[robot]`) is the
/// paper's arms; an array of tables (`[[robot]]`) is robots from URDF, their files relative to `dir`. The link
/// masses are the paper arms' (a URDF robot's come from its URDF; the paper's defaults stand in for them).
pub fn load_machine(
    robot: Option<toml::Value>,
    dir: &std::path::Path,
    origin: &str,
) -> Result<(crate::Machine, LinkMasses), MachineError> {
    let entry = |message: String| MachineError::Entry {
        origin: origin.to_string(),
        message,
    };
    let tidy = |e: toml::de::Error| e.message().replace('\n', " ").trim().to_string();
    match robot {
        None => {
            let (robot, masses) =
                RobotSection::default()
                    .into_parts()
                    .map_err(|source| MachineError::Robot {
                        origin: origin.to_string(),
                        source,
                    })?;
            Ok((crate::Machine::Arms(robot), masses))
        }
        Some(toml::Value::Table(t)) => {
            let section: RobotSection = toml::Value::Table(t)
                .try_into()
                .map_err(|e| entry(format!("[robot]: {}", tidy(e))))?;
            let (robot, masses) = section.into_parts().map_err(|source| MachineError::Robot {
                origin: origin.to_string(),
                source,
            })?;
            Ok((crate::Machine::Arms(robot), masses))
        }
        Some(toml::Value::Array(entries)) => {
            let mut sections = Vec::with_capacity(entries.len());
            for (k, e) in entries.into_iter().enumerate() {
                let s: UrdfRobotSection = e
                    .try_into()
                    .map_err(|e| entry(format!("[[robot]] number {}: {}", k + 1, tidy(e))))?;
                sections.push(s);
            }
            if sections.is_empty() {
                return Err(entry(
                    "`robot` is an empty list: declare at least one [[robot]]".into(),
                ));
            }
            let robots = load_urdf_robots(&sections, dir, origin)?;
            Ok((crate::Machine::Urdf(robots), LinkMasses::paper()))
        }
        Some(other) => Err(entry(format!(
            "`robot` is a {}: write a [robot] table (the paper's arms) or [[robot]] entries (robots from URDF)",
            other.type_str()
        ))),
    }
}
