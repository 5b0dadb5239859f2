//! Scenario files: a timeline of step changes, operator pushes and object insertion (docs/control.md §8). The default is the
//! paper's experiment, compiled in. Unknown keys are refused; values are checked against the role and the robot
//! before a run starts.

use fbc_model::{ArmName, Machine};
use fbc_timing::Timeline;
use nalgebra::Vector3;
use serde::Deserialize;

pub use hal_sim::operator::{Hand, Profile, Push};

/// The default scenario.
pub const DEFAULT_SCENARIO_TOML: &str = include_str!("../../scenarios/paper.toml");

/// Why a scenario cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScenarioError {
    #[error("{origin}: cannot read: {reason}")]
    Io { origin: String, reason: String },
    #[error("{origin}:{line}:{column}: {message}")]
    Syntax {
        origin: String,
        line: usize,
        column: usize,
        message: String,
    },
    #[error("{origin}: {what}: {problem}")]
    Value {
        origin: String,
        what: String,
        problem: String,
    },
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ScenarioFile {
    duration: f64,
    #[serde(default = "one")]
    initial_step: u32,
    #[serde(default)]
    sum_speed: f64,
    #[serde(default)]
    settle: f64,
    #[serde(default)]
    step: Vec<StepChange>,
    #[serde(default)]
    push: Vec<PushSection>,
    #[serde(default)]
    insert: Vec<Insert>,
    #[serde(default)]
    hand: Vec<HandSection>,
    #[serde(default)]
    wall: Vec<hal_sim::chain::WallSection>,
}

/// A hand on a URDF robot's tip (docs/files.md, "Scenario files").
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct HandSection {
    robot: String,
    stiffness: f64,
    #[serde(default)]
    damping: f64,
    /// [t, dx, dy, dz] per point: the offset from the tip's start \[m\] at t \[s\].
    path: Vec<[f64; 4]>,
}

fn one() -> u32 {
    1
}

/// A step change at time `t`.
#[derive(Deserialize, Debug, Clone, Copy, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct StepChange {
    pub t: f64,
    pub step: u32,
}

/// The cylinder inserted at time `t`, the hand letting go over `release_s`.
#[derive(Deserialize, Debug, Clone, Copy, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Insert {
    pub t: f64,
    pub release_s: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PushSection {
    /// The arm's or robot's name (`robot` says the same).
    #[serde(alias = "robot")]
    arm: String,
    start: f64,
    duration: f64,
    peak: f64,
    direction: [f64; 3],
    #[serde(default)]
    profile: Profile,
}

/// A validated scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    pub origin: String,
    pub duration: f64,
    pub initial_step: u32,
    /// Initial speed of every sum motor [rad/s].
    pub sum_speed: f64,
    /// Time from the start excluded from the first step's metrics, while the observers converge \[s\].
    pub settle: f64,
    /// Step changes, in time order.
    pub steps: Vec<StepChange>,
    pub pushes: Vec<Push>,
    /// The robot each push names, as written; [`Scenario::check_against`] resolves them.
    pub push_robots: Vec<String>,
    pub inserts: Vec<Insert>,
    /// Hands on URDF robots' tips, and the robot each names.
    pub hands: Vec<Hand>,
    pub hand_robots: Vec<String>,
    /// Walls in the world for URDF robots' tips, beside the plant's, each for one robot or every one (`None`;
    /// [`Scenario::check_against`] resolves the names).
    pub walls: Vec<(hal_sim::chain::Wall, Option<usize>)>,
    pub wall_robots: Vec<Option<String>>,
}

impl Scenario {
    /// The paper's experiment, compiled in.
    pub fn paper() -> Scenario {
        Scenario::from_toml(DEFAULT_SCENARIO_TOML, "scenarios/paper.toml (compiled in)")
            .expect("the shipped scenario is valid")
    }

    /// Reads a scenario file.
    pub fn load(path: &std::path::Path) -> Result<Scenario, ScenarioError> {
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| ScenarioError::Io {
            origin: origin.clone(),
            reason: e.to_string(),
        })?;
        Scenario::from_toml(&text, &origin)
    }

    /// Parses scenario TOML and checks what can be checked without the role.
    pub fn from_toml(text: &str, origin: &str) -> Result<Scenario, ScenarioError> {
        let f: ScenarioFile = toml::from_str(text).map_err(|e| {
            let (line, column, message) = fbc_model::config::toml_error(text, &e);
            ScenarioError::Syntax {
                origin: origin.to_string(),
                line,
                column,
                message,
            }
        })?;
        let bad = |what: String, problem: &str| ScenarioError::Value {
            origin: origin.to_string(),
            what,
            problem: problem.to_string(),
        };
        if !(f.duration.is_finite() && f.duration > 0.0 && f.duration <= 86_400.0) {
            return Err(bad(
                format!("duration = {}", f.duration),
                "must be finite, > 0 and at most a day",
            ));
        }
        if !(f.settle.is_finite() && (0.0..f.duration).contains(&f.settle)) {
            return Err(bad(
                format!("settle = {}", f.settle),
                "must be finite, >= 0 and shorter than the run",
            ));
        }
        if !f.sum_speed.is_finite() {
            return Err(bad(
                format!("sum_speed = {}", f.sum_speed),
                "must be finite",
            ));
        }
        let in_run = |t: f64| t.is_finite() && (0.0..=f.duration).contains(&t);
        for (k, s) in f.step.iter().enumerate() {
            if !in_run(s.t) {
                return Err(bad(
                    format!("step[{k}].t = {}", s.t),
                    "must lie within the run",
                ));
            }
        }
        for (k, i) in f.insert.iter().enumerate() {
            if !in_run(i.t) {
                return Err(bad(
                    format!("insert[{k}].t = {}", i.t),
                    "must lie within the run",
                ));
            }
            if !(i.release_s.is_finite() && i.release_s >= 0.0) {
                return Err(bad(
                    format!("insert[{k}].release_s = {}", i.release_s),
                    "must be finite and >= 0",
                ));
            }
        }
        let mut pushes = Vec::new();
        for (k, p) in f.push.iter().enumerate() {
            let mut chars = p.arm.chars();
            let named = chars.next().is_some_and(|c| c.is_ascii_alphabetic())
                && chars.all(|c| c.is_ascii_alphanumeric() || c == '_');
            if !named {
                return Err(bad(
                    format!("push[{k}].arm = \"{}\"", p.arm),
                    "is not an arm name (A, B, C, …) or a robot's",
                ));
            }
            // an arm's index now; a URDF robot's once the role is known (check_against)
            let arm = ArmName::parse(&p.arm).unwrap_or(usize::MAX);
            if !in_run(p.start) {
                return Err(bad(
                    format!("push[{k}].start = {}", p.start),
                    "must lie within the run",
                ));
            }
            if !(p.duration.is_finite() && p.duration > 0.0) {
                return Err(bad(
                    format!("push[{k}].duration = {}", p.duration),
                    "must be finite and > 0",
                ));
            }
            if !(p.peak.is_finite() && p.peak >= 0.0) {
                return Err(bad(
                    format!("push[{k}].peak = {}", p.peak),
                    "must be finite and >= 0",
                ));
            }
            let Some(direction) = hal_sim::operator::unit_direction(p.direction) else {
                return Err(bad(
                    format!("push[{k}].direction = {:?}", p.direction),
                    "must be a finite, non-zero vector",
                ));
            };
            pushes.push(Push {
                arm,
                start: p.start,
                duration: p.duration,
                peak: p.peak,
                direction,
                profile: p.profile,
            });
        }
        let mut hands = Vec::new();
        for (k, h) in f.hand.iter().enumerate() {
            for (key, v) in [("stiffness", h.stiffness), ("damping", h.damping)] {
                if !(v.is_finite() && v >= 0.0) {
                    return Err(bad(
                        format!("hand[{k}].{key} = {v}"),
                        "must be finite and >= 0",
                    ));
                }
            }
            if h.path.is_empty() {
                return Err(bad(
                    format!("hand[{k}].path"),
                    "needs at least one point [t, dx, dy, dz]",
                ));
            }
            let mut last = 0.0;
            for (j, p) in h.path.iter().enumerate() {
                if !p.iter().all(|v| v.is_finite()) || p[0] <= last || p[0] > f.duration {
                    return Err(bad(
                        format!("hand[{k}].path[{j}] = {p:?}"),
                        "must be finite, its time after the previous point's (the first after 0) and within the run",
                    ));
                }
                if p[1..].iter().any(|d| d.abs() > 1.0) {
                    return Err(bad(
                        format!("hand[{k}].path[{j}] = {p:?}"),
                        "an offset is at most 1 m along each axis",
                    ));
                }
                last = p[0];
            }
            hands.push(Hand {
                robot: usize::MAX,
                stiffness: h.stiffness,
                damping: h.damping,
                path: h.path.iter().map(|p| (p[0], [p[1], p[2], p[3]])).collect(),
            });
        }
        let mut walls = Vec::with_capacity(f.wall.len());
        for (k, w) in f.wall.iter().enumerate() {
            let wall = w
                .into_wall()
                .map_err(|e| bad(format!("wall[{k}]"), &e.to_string()))?;
            walls.push((wall, None));
        }
        let mut steps = f.step.clone();
        steps.sort_by(|a, b| a.t.total_cmp(&b.t));
        Ok(Scenario {
            origin: origin.to_string(),
            duration: f.duration,
            initial_step: f.initial_step,
            sum_speed: f.sum_speed,
            settle: f.settle,
            steps,
            pushes,
            push_robots: f.push.iter().map(|p| p.arm.clone()).collect(),
            inserts: f.insert,
            hands,
            hand_robots: f.hand.iter().map(|h| h.robot.clone()).collect(),
            walls,
            wall_robots: f.wall.iter().map(|w| w.robot.clone()).collect(),
        })
    }

    /// Checks the scenario against the role's steps and robots, and resolves the robots its pushes and hands name.
    pub fn check_against(&mut self, role: &supervisor::Role) -> Result<(), ScenarioError> {
        let bad = |what: String, problem: String| ScenarioError::Value {
            origin: self.origin.clone(),
            what,
            problem,
        };
        for (k, id) in std::iter::once(self.initial_step)
            .chain(self.steps.iter().map(|s| s.step))
            .enumerate()
        {
            if let Err(e) = role.step(id) {
                let what = if k == 0 {
                    format!("initial_step = {id}")
                } else {
                    format!("step[{}].step = {id}", k - 1)
                };
                return Err(bad(what, e));
            }
        }
        let machine = &role.machine;
        let paper = machine.arms().is_some();
        let unknown = |name: &str| {
            if paper {
                format!(
                    "the robot has {} arms ({})",
                    machine.robots(),
                    machine.robot_names()
                )
            } else {
                format!(
                    "no robot \"{name}\" (this machine's robots are {})",
                    machine.robot_names()
                )
            }
        };
        let index = |what: String, name: &str| {
            machine
                .robot_index(name)
                .ok_or_else(|| bad(format!("{what} = \"{name}\""), unknown(name)))
        };
        for (k, name) in self.push_robots.iter().enumerate() {
            self.pushes[k].arm = index(format!("push[{k}].arm"), name)?;
        }
        if !self.hands.is_empty() && paper {
            return Err(bad(
                "[[hand]]".into(),
                "hands hold a URDF robot's tip ([[robot]] in the role); push the paper's arms with [[push]]".into(),
            ));
        }
        for (k, name) in self.hand_robots.iter().enumerate() {
            self.hands[k].robot = index(format!("hand[{k}].robot"), name)?;
        }
        if !self.walls.is_empty() && paper {
            return Err(bad(
                "[[wall]]".into(),
                "walls are for robots from URDF ([[robot]] in the role); the paper's arms meet the object".into(),
            ));
        }
        for (k, name) in self.wall_robots.iter().enumerate() {
            if let Some(name) = name {
                self.walls[k].1 = Some(index(format!("wall[{k}].robot"), name)?);
            }
        }
        if !self.inserts.is_empty() && !paper {
            return Err(bad(
                "[[insert]]".into(),
                "the object is the paper's, for its arms; this role's robots are from URDF".into(),
            ));
        }
        Ok(())
    }

    /// The operator's Cartesian force on arm `arm`'s tip at time `t` (the sum of its active pushes).
    pub fn operator_force(&self, machine: &Machine, arm: usize, t: f64) -> Vector3<f64> {
        hal_sim::operator::force_on(machine, &self.pushes, arm, t)
    }

    /// The scenario's step changes (the step each switches to) and object insertions (each one's release time) as
    /// timelines, which put each on the tick the mid-period rule gives ([`fbc_timing::schedule`]).
    pub fn timelines(&self) -> (Timeline<u32>, Timeline<f64>) {
        let mut steps = Timeline::new();
        for s in &self.steps {
            steps.add(s.t, s.step);
        }
        let mut inserts = Timeline::new();
        for i in &self.inserts {
            inserts.add(i.t, i.release_s);
        }
        (steps, inserts)
    }

    /// The step in force at time `t`.
    pub fn step_at(&self, t: f64) -> u32 {
        self.steps
            .iter()
            .rev()
            .find(|s| s.t <= t)
            .map_or(self.initial_step, |s| s.step)
    }

    /// The windows [t_start, t_end) in which each step is in force, in order; the first starts after the settle.
    pub fn step_windows(&self) -> Vec<(u32, f64, f64)> {
        let mut out = Vec::new();
        let mut current = (self.initial_step, self.settle);
        for s in &self.steps {
            if s.t > current.1 {
                out.push((current.0, current.1, s.t));
            }
            current = (s.step, s.t);
        }
        out.push((current.0, current.1, self.duration));
        out
    }
}
