//! What the role file (the controller's nominal model) and the plant file (the simulated truth) share: the
//! `[robot]` section — geometry, nominal pose and link masses — and the position of a TOML error, so that both
//! report `file:line:column: message` the same way. Never used by the cycle.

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
