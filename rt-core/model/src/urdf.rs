//! Serial chains from URDF (docs/robots.md): the kinematics and the rigid-body dynamics of a robot described in the
//! ecosystem's format, for robots that are not the paper's arms.
//!
//! `urdf-rs` parses the file; the rest is here, over the workspace's nalgebra. A chain runs from the URDF's root
//! link to a named tip link through revolute, continuous, prismatic and fixed joints. Links hung off the chain by
//! fixed joints ride on the movable joint before them, and their inertials are lumped into its body. Everything
//! that would make the model something other than a serial chain (a loop, a link with two parents, a movable joint
//! off the path to the tip, a floating or planar joint) is refused with one line naming the file.
//!
//! Frames: joint i's frame is F_i = F_{i−1} · O_i · motion_i(q_i), F_0 the base pose (the robot's placement in the
//! world), O_i the fixed transform from the previous movable joint's frame (fixed joints between them composed in).
//! Body i is everything joint i moves and joint i+1 does not, its inertial in F_i. The dynamics are recursive
//! Newton–Euler in the world frame: τ = M(q) q̈ + C(q, q̇) q̇ + g(q).

use nalgebra::{
    DMatrix, DVector, Isometry3, Matrix3, Matrix3xX, Translation3, UnitQuaternion, Vector3,
};
use std::collections::{HashMap, HashSet};
use std::path::Path;

/// A name or reason from the file as one line: control characters (a newline inside a mangled attribute) escaped.
fn escaped(s: String) -> String {
    if !s.chars().any(char::is_control) {
        return s;
    }
    s.chars()
        .flat_map(|c| {
            let e: Vec<char> = if c.is_control() {
                c.escape_default().collect()
            } else {
                vec![c]
            };
            e
        })
        .collect()
}

impl UrdfError {
    /// The error with every text from the file escaped to one line.
    fn one_line(self) -> UrdfError {
        use UrdfError::*;
        match self {
            Io { origin, reason } => Io {
                origin,
                reason: escaped(reason),
            },
            Parse { origin, reason } => Parse {
                origin,
                reason: escaped(reason),
            },
            NoSuchLink {
                origin,
                link,
                known,
            } => NoSuchLink {
                origin,
                link: escaped(link),
                known: escaped(known),
            },
            JointLink {
                origin,
                joint,
                link,
                known,
            } => JointLink {
                origin,
                joint: escaped(joint),
                link: escaped(link),
                known: escaped(known),
            },
            NotSerial { origin, reason } => NotSerial {
                origin,
                reason: escaped(reason),
            },
            JointType {
                origin,
                joint,
                kind,
            } => JointType {
                origin,
                joint: escaped(joint),
                kind: escaped(kind),
            },
            NotFinite {
                origin,
                what,
                value,
            } => NotFinite {
                origin,
                what: escaped(what),
                value,
            },
            Invalid {
                origin,
                what,
                reason,
            } => Invalid {
                origin,
                what: escaped(what),
                reason: escaped(reason),
            },
        }
    }
}

/// Why a URDF cannot be used. The message is one line and names the file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum UrdfError {
    #[error("{origin}: cannot read: {reason}")]
    Io { origin: String, reason: String },
    #[error("{origin}: not a URDF robot: {reason}")]
    Parse { origin: String, reason: String },
    #[error("{origin}: there is no link `{link}` (links: {known})")]
    NoSuchLink {
        origin: String,
        link: String,
        known: String,
    },
    #[error("{origin}: joint `{joint}` names link `{link}`, which does not exist (links: {known})")]
    JointLink {
        origin: String,
        joint: String,
        link: String,
        known: String,
    },
    #[error("{origin}: {reason}; fbc drives serial chains")]
    NotSerial { origin: String, reason: String },
    #[error(
        "{origin}: joint `{joint}` is {kind}; fbc drives revolute, continuous, prismatic and fixed joints"
    )]
    JointType {
        origin: String,
        joint: String,
        kind: String,
    },
    #[error("{origin}: {what} is {value}, not a finite number")]
    NotFinite {
        origin: String,
        what: String,
        value: f64,
    },
    #[error("{origin}: {what}: {reason}")]
    Invalid {
        origin: String,
        what: String,
        reason: String,
    },
}

/// How a movable joint moves its body.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    /// About the axis, q in rad (URDF revolute and continuous).
    Revolute,
    /// Along the axis, q in m.
    Prismatic,
}

/// A movable joint of the chain.
#[derive(Debug, Clone, PartialEq)]
pub struct ChainJoint {
    pub name: String,
    pub kind: JointKind,
    /// O_i: from the previous movable joint's frame (the base for the first) to this joint's frame at q = 0.
    pub origin: Isometry3<f64>,
    /// The unit axis in this joint's frame.
    pub axis: Vector3<f64>,
    /// The URDF's limits: position (±∞ for a continuous joint), effort \[N·m or N\] and speed.
    pub lower: f64,
    pub upper: f64,
    pub effort: f64,
    pub velocity: f64,
}

/// A rigid body's inertial in its joint's frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Body {
    /// \[kg\]
    pub mass: f64,
    /// The centre of mass \[m\].
    pub com: Vector3<f64>,
    /// About the centre of mass, in the joint frame's axes \[kg·m²\].
    pub inertia: Matrix3<f64>,
}

impl Body {
    const ZERO: Body = Body {
        mass: 0.0,
        com: Vector3::new(0.0, 0.0, 0.0),
        inertia: Matrix3::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    };

    /// The two bodies as one rigid body (the parallel-axis theorem about the joint centre of mass).
    fn plus(&self, other: &Body) -> Body {
        let mass = self.mass + other.mass;
        if mass <= 0.0 {
            return Body {
                inertia: self.inertia + other.inertia,
                ..Body::ZERO
            };
        }
        let com = (self.com * self.mass + other.com * other.mass) / mass;
        let shift = |b: &Body| {
            let d = b.com - com;
            b.inertia + b.mass * (Matrix3::identity() * d.norm_squared() - d * d.transpose())
        };
        Body {
            mass,
            com,
            inertia: shift(self) + shift(other),
        }
    }
}

/// The state of every frame of a chain at one pose, in the world.
struct Frames {
    /// Per joint: the joint frame's origin and the axis, in the world.
    origin: Vec<Vector3<f64>>,
    axis: Vec<Vector3<f64>>,
    /// Per body: its centre of mass and its inertia about it, in the world.
    com: Vec<Vector3<f64>>,
    inertia: Vec<Matrix3<f64>>,
    tip: Vector3<f64>,
}

/// A serial chain from a URDF, from its root link to a tip link.
#[derive(Debug, Clone, PartialEq)]
pub struct SerialChain {
    pub name: String,
    pub root: String,
    pub tip: String,
    /// F_0: the root link's pose in the world.
    pub base: Isometry3<f64>,
    joints: Vec<ChainJoint>,
    bodies: Vec<Body>,
    /// From the last movable joint's frame to the tip link's frame.
    tip_offset: Isometry3<f64>,
}

fn isometry(p: &urdf_rs::Pose) -> Isometry3<f64> {
    let [x, y, z] = *p.xyz;
    let [r, pi, yaw] = *p.rpy;
    // URDF's rpy: roll about x, then pitch about y, then yaw about z, all about the fixed axes: Rz Ry Rx
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_euler_angles(r, pi, yaw),
    )
}

impl SerialChain {
    /// Reads a URDF file and takes the chain from its root to `tip`.
    pub fn load(path: &Path, tip: &str) -> Result<SerialChain, UrdfError> {
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| UrdfError::Io {
            origin: origin.clone(),
            reason: e.to_string(),
        })?;
        SerialChain::from_urdf(&text, &origin, tip)
    }

    /// Parses URDF text (`origin` names it in messages) and takes the chain from its root to `tip`.
    pub fn from_urdf(text: &str, origin: &str, tip: &str) -> Result<SerialChain, UrdfError> {
        SerialChain::parse(text, origin, tip).map_err(UrdfError::one_line)
    }

    fn parse(text: &str, origin: &str, tip: &str) -> Result<SerialChain, UrdfError> {
        let o = || origin.to_string();
        let robot = urdf_rs::read_from_string(text).map_err(|e| UrdfError::Parse {
            origin: o(),
            reason: e.to_string().lines().next().unwrap_or("").to_string(),
        })?;
        if robot.links.is_empty() {
            return Err(UrdfError::Parse {
                origin: o(),
                reason: "it has no <link>".into(),
            });
        }
        let finite = |what: String, v: f64| {
            if v.is_finite() {
                Ok(())
            } else {
                Err(UrdfError::NotFinite {
                    origin: o(),
                    what,
                    value: v,
                })
            }
        };
        let mut links: HashMap<&str, &urdf_rs::Link> = HashMap::new();
        for l in &robot.links {
            if links.insert(l.name.as_str(), l).is_some() {
                return Err(UrdfError::Invalid {
                    origin: o(),
                    what: format!("link `{}`", l.name),
                    reason: "defined twice".into(),
                });
            }
            let i = &l.inertial;
            for (k, v) in [
                ("mass", i.mass.value),
                ("ixx", i.inertia.ixx),
                ("ixy", i.inertia.ixy),
                ("ixz", i.inertia.ixz),
                ("iyy", i.inertia.iyy),
                ("iyz", i.inertia.iyz),
                ("izz", i.inertia.izz),
            ]
            .into_iter()
            .chain(i.origin.xyz.iter().map(|&v| ("inertial origin", v)))
            .chain(i.origin.rpy.iter().map(|&v| ("inertial rpy", v)))
            {
                finite(format!("link `{}`: {k}", l.name), v)?;
            }
        }
        let known = || {
            let mut names: Vec<&str> = robot.links.iter().map(|l| l.name.as_str()).collect();
            names.sort();
            names.join(", ")
        };
        let mut parent_joint: HashMap<&str, &urdf_rs::Joint> = HashMap::new();
        for j in &robot.joints {
            for l in [&j.parent.link, &j.child.link] {
                if !links.contains_key(l.as_str()) {
                    return Err(UrdfError::JointLink {
                        origin: o(),
                        joint: j.name.clone(),
                        link: l.clone(),
                        known: known(),
                    });
                }
            }
            if parent_joint.insert(j.child.link.as_str(), j).is_some() {
                return Err(UrdfError::NotSerial {
                    origin: o(),
                    reason: format!("link `{}` is the child of two joints", j.child.link),
                });
            }
            let kind = match j.joint_type {
                urdf_rs::JointType::Revolute
                | urdf_rs::JointType::Continuous
                | urdf_rs::JointType::Prismatic
                | urdf_rs::JointType::Fixed => None,
                urdf_rs::JointType::Floating => Some("floating"),
                urdf_rs::JointType::Planar => Some("planar"),
                urdf_rs::JointType::Spherical => Some("spherical"),
            };
            if let Some(kind) = kind {
                return Err(UrdfError::JointType {
                    origin: o(),
                    joint: j.name.clone(),
                    kind: kind.into(),
                });
            }
            for v in j.origin.xyz.iter().chain(j.origin.rpy.iter()) {
                finite(format!("joint `{}`: origin", j.name), *v)?;
            }
            for v in j.axis.xyz.iter() {
                finite(format!("joint `{}`: axis", j.name), *v)?;
            }
            for (k, v) in [
                ("lower", j.limit.lower),
                ("upper", j.limit.upper),
                ("effort", j.limit.effort),
                ("velocity", j.limit.velocity),
            ] {
                finite(format!("joint `{}`: limit {k}", j.name), v)?;
            }
        }
        if !links.contains_key(tip) {
            return Err(UrdfError::NoSuchLink {
                origin: o(),
                link: tip.to_string(),
                known: known(),
            });
        }
        // the path from the root to the tip, walked up from the tip
        let mut path: Vec<&urdf_rs::Joint> = Vec::new();
        let mut seen: HashSet<&str> = HashSet::new();
        let mut at = tip;
        while let Some(j) = parent_joint.get(at) {
            if !seen.insert(at) {
                return Err(UrdfError::NotSerial {
                    origin: o(),
                    reason: format!("the joints above link `{tip}` form a loop"),
                });
            }
            path.push(j);
            at = j.parent.link.as_str();
        }
        path.reverse();
        let root = at.to_string();
        let on_path: HashSet<&str> = path.iter().map(|j| j.name.as_str()).collect();
        if let Some(j) = robot.joints.iter().find(|j| {
            j.joint_type != urdf_rs::JointType::Fixed && !on_path.contains(j.name.as_str())
        }) {
            return Err(UrdfError::NotSerial {
                origin: o(),
                reason: format!(
                    "joint `{}` moves link `{}`, which is not on the chain from `{root}` to `{tip}`",
                    j.name, j.child.link
                ),
            });
        }

        // the movable joints, with the fixed joints between them composed into their origins
        let mut joints = Vec::new();
        let mut pending = Isometry3::identity();
        for j in &path {
            let t = isometry(&j.origin);
            let kind = match j.joint_type {
                urdf_rs::JointType::Fixed => {
                    pending *= t;
                    continue;
                }
                urdf_rs::JointType::Prismatic => JointKind::Prismatic,
                _ => JointKind::Revolute,
            };
            let axis = Vector3::from(*j.axis.xyz);
            if axis.norm() < 1e-9 {
                return Err(UrdfError::Invalid {
                    origin: o(),
                    what: format!("joint `{}`", j.name),
                    reason: "its axis is zero".into(),
                });
            }
            let (lower, upper) = if j.joint_type == urdf_rs::JointType::Continuous {
                (f64::NEG_INFINITY, f64::INFINITY)
            } else {
                (j.limit.lower, j.limit.upper)
            };
            joints.push(ChainJoint {
                name: j.name.clone(),
                kind,
                origin: pending * t,
                axis: axis.normalize(),
                lower,
                upper,
                effort: j.limit.effort,
                velocity: j.limit.velocity,
            });
            pending = Isometry3::identity();
        }
        if joints.is_empty() {
            return Err(UrdfError::NotSerial {
                origin: o(),
                reason: format!("no movable joint lies between `{root}` and `{tip}`"),
            });
        }

        // every link's owner (the movable joint that carries it; None: the base) and its pose in that joint's frame
        let mut children: HashMap<&str, Vec<&urdf_rs::Joint>> = HashMap::new();
        for j in &robot.joints {
            children.entry(j.parent.link.as_str()).or_default().push(j);
        }
        let index: HashMap<&str, usize> = joints
            .iter()
            .enumerate()
            .map(|(i, j)| (j.name.as_str(), i))
            .collect();
        let mut bodies = vec![Body::ZERO; joints.len()];
        let mut stack: Vec<(&str, Option<usize>, Isometry3<f64>)> =
            vec![(root.as_str(), None, Isometry3::identity())];
        // every link has at most one parent, so the walk down from the root meets each link once
        while let Some((name, owner, pose)) = stack.pop() {
            let link = links[name];
            if let Some(k) = owner {
                let i = &link.inertial;
                let m = i.mass.value;
                let inertia = Matrix3::new(
                    i.inertia.ixx,
                    i.inertia.ixy,
                    i.inertia.ixz,
                    i.inertia.ixy,
                    i.inertia.iyy,
                    i.inertia.iyz,
                    i.inertia.ixz,
                    i.inertia.iyz,
                    i.inertia.izz,
                );
                check_inertial(origin, name, m, &inertia)?;
                let frame = pose * isometry(&i.origin);
                let r = frame.rotation.to_rotation_matrix();
                let body = Body {
                    mass: m,
                    com: frame.translation.vector,
                    inertia: r.matrix() * inertia * r.matrix().transpose(),
                };
                bodies[k] = bodies[k].plus(&body);
            }
            for j in children.get(name).into_iter().flatten() {
                let t = isometry(&j.origin);
                match index.get(j.name.as_str()) {
                    Some(&k) => stack.push((j.child.link.as_str(), Some(k), Isometry3::identity())),
                    None => stack.push((j.child.link.as_str(), owner, pose * t)),
                }
            }
        }
        let chain = SerialChain {
            name: robot.name.clone(),
            root,
            tip: tip.to_string(),
            base: Isometry3::identity(),
            joints,
            bodies,
            tip_offset: pending,
        };
        // a joint that moves nothing makes M(q) singular: the observer's nominal inertia would be zero there
        let m = chain.mass_matrix(&DVector::zeros(chain.dof()));
        for (i, j) in chain.joints.iter().enumerate() {
            if m[(i, i)].is_nan() || m[(i, i)] <= 1e-12 {
                return Err(UrdfError::Invalid {
                    origin: o(),
                    what: format!("joint `{}`", j.name),
                    reason: "it moves no mass or inertia".into(),
                });
            }
        }
        Ok(chain)
    }

    /// The number of movable joints.
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    pub fn joints(&self) -> &[ChainJoint] {
        &self.joints
    }

    /// Per movable joint, the body it carries (in its frame).
    pub fn bodies(&self) -> &[Body] {
        &self.bodies
    }

    /// The total mass the joints move \[kg\].
    pub fn moving_mass(&self) -> f64 {
        self.bodies.iter().map(|b| b.mass).sum()
    }

    fn frames(&self, q: &DVector<f64>) -> Frames {
        assert_eq!(q.len(), self.dof(), "one coordinate per movable joint");
        let n = self.dof();
        let mut f = Frames {
            origin: Vec::with_capacity(n),
            axis: Vec::with_capacity(n),
            com: Vec::with_capacity(n),
            inertia: Vec::with_capacity(n),
            tip: Vector3::zeros(),
        };
        let mut pose = self.base;
        for (i, j) in self.joints.iter().enumerate() {
            pose *= j.origin;
            pose *= match j.kind {
                JointKind::Revolute => Isometry3::from_parts(
                    Translation3::identity(),
                    UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_unchecked(j.axis), q[i]),
                ),
                JointKind::Prismatic => Isometry3::from_parts(
                    Translation3::from(j.axis * q[i]),
                    UnitQuaternion::identity(),
                ),
            };
            // after the motion: a revolute joint turns about its origin and axis, a prismatic one slides along its
            // axis, so both stay on the axis; the origin is then body i's own
            f.origin.push(pose.translation.vector);
            f.axis.push(pose.rotation * j.axis);
            let b = &self.bodies[i];
            let r = pose.rotation.to_rotation_matrix();
            f.com.push((pose * nalgebra::Point3::from(b.com)).coords);
            f.inertia
                .push(r.matrix() * b.inertia * r.matrix().transpose());
        }
        f.tip = (pose * self.tip_offset).translation.vector;
        f
    }

    /// The tip link's origin in the world \[m\].
    pub fn tip_position(&self, q: &DVector<f64>) -> Vector3<f64> {
        self.frames(q).tip
    }

    /// ∂(tip position)/∂q, 3 × dof: ẋ_tip = J q̇.
    pub fn tip_jacobian(&self, q: &DVector<f64>) -> Matrix3xX<f64> {
        let f = self.frames(q);
        let mut jac = Matrix3xX::zeros(self.dof());
        for (i, j) in self.joints.iter().enumerate() {
            let col = match j.kind {
                JointKind::Revolute => f.axis[i].cross(&(f.tip - f.origin[i])),
                JointKind::Prismatic => f.axis[i],
            };
            jac.set_column(i, &col);
        }
        jac
    }

    /// The joint torques (forces, for prismatic joints) that give `qdd` at (`q`, `qd`) with `gravity` the
    /// acceleration of gravity in the world \[m/s², e.g. (0, 0, −9.81)\]: recursive Newton–Euler.
    pub fn inverse_dynamics(
        &self,
        q: &DVector<f64>,
        qd: &DVector<f64>,
        qdd: &DVector<f64>,
        gravity: &Vector3<f64>,
    ) -> DVector<f64> {
        let n = self.dof();
        assert!(
            qd.len() == n && qdd.len() == n,
            "one coordinate per movable joint"
        );
        let f = self.frames(q);
        // forward: angular velocity and acceleration of each body, linear acceleration of each joint origin
        // (the base accelerating upward at −g stands for gravity)
        let (mut w, mut dw) = (Vector3::zeros(), Vector3::zeros());
        let mut a = -gravity;
        let mut prev = self.base.translation.vector;
        let mut acc_com = Vec::with_capacity(n);
        let mut ws = Vec::with_capacity(n);
        let mut dws = Vec::with_capacity(n);
        for i in 0..n {
            let r = f.origin[i] - prev;
            // the point of the previous body that is at this joint's origin
            a += dw.cross(&r) + w.cross(&w.cross(&r));
            let z = f.axis[i];
            match self.joints[i].kind {
                JointKind::Revolute => {
                    dw += z * qdd[i] + w.cross(&(z * qd[i]));
                    w += z * qd[i];
                }
                JointKind::Prismatic => {
                    a += 2.0 * w.cross(&(z * qd[i])) + z * qdd[i];
                }
            }
            let c = f.com[i] - f.origin[i];
            acc_com.push(a + dw.cross(&c) + w.cross(&w.cross(&c)));
            ws.push(w);
            dws.push(dw);
            prev = f.origin[i];
        }
        // backward: force and moment (about the joint's origin) on each body from the one before
        let mut tau = DVector::zeros(n);
        let (mut force, mut moment) = (Vector3::zeros(), Vector3::zeros());
        let mut next_origin = Vector3::zeros();
        for i in (0..n).rev() {
            let m = self.bodies[i].mass;
            let fi = m * acc_com[i];
            let inertia = &f.inertia[i];
            let c = f.com[i] - f.origin[i];
            let outer = if i + 1 < n {
                (next_origin - f.origin[i]).cross(&force)
            } else {
                Vector3::zeros()
            };
            moment =
                inertia * dws[i] + ws[i].cross(&(inertia * ws[i])) + c.cross(&fi) + moment + outer;
            force += fi;
            tau[i] = match self.joints[i].kind {
                JointKind::Revolute => f.axis[i].dot(&moment),
                JointKind::Prismatic => f.axis[i].dot(&force),
            };
            next_origin = f.origin[i];
        }
        tau
    }

    /// M(q), dof × dof, symmetric positive definite.
    pub fn mass_matrix(&self, q: &DVector<f64>) -> DMatrix<f64> {
        let n = self.dof();
        let zero = DVector::zeros(n);
        let mut m = DMatrix::zeros(n, n);
        for k in 0..n {
            let mut e = DVector::zeros(n);
            e[k] = 1.0;
            m.set_column(k, &self.inverse_dynamics(q, &zero, &e, &Vector3::zeros()));
        }
        // exact up to rounding; symmetrised so that a Cholesky factor exists to the last bit
        (&m + m.transpose()) * 0.5
    }

    /// g(q): the torques that hold the chain still against `gravity`.
    pub fn gravity_torques(&self, q: &DVector<f64>, gravity: &Vector3<f64>) -> DVector<f64> {
        let zero = DVector::zeros(self.dof());
        self.inverse_dynamics(q, &zero, &zero, gravity)
    }

    /// ½ q̇ᵀ M(q) q̇ \[J\].
    pub fn kinetic_energy(&self, q: &DVector<f64>, qd: &DVector<f64>) -> f64 {
        0.5 * qd.dot(&(self.mass_matrix(q) * qd))
    }

    /// −Σ m_i g · c_i \[J\], zero with every centre of mass at the world's origin.
    pub fn potential_energy(&self, q: &DVector<f64>, gravity: &Vector3<f64>) -> f64 {
        let f = self.frames(q);
        -self
            .bodies
            .iter()
            .zip(&f.com)
            .map(|(b, c)| b.mass * gravity.dot(c))
            .sum::<f64>()
    }
}

/// A URDF robot's drive, validated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Drive {
    Direct,
    Twin { gear_ratio: f64 },
}

/// A URDF robot: its chain, placed, and its drive.
#[derive(Debug, Clone, PartialEq)]
pub struct UrdfRobot {
    pub name: String,
    pub chain: SerialChain,
    pub drive: Drive,
    /// Joint angles at the start \[rad\] (the entry's `q0`).
    pub start: Vec<f64>,
}

impl UrdfRobot {
    /// The motors it takes: one per joint, two with a twin drive.
    pub fn motors(&self) -> usize {
        match self.drive {
            Drive::Direct => self.chain.dof(),
            Drive::Twin { .. } => 2 * self.chain.dof(),
        }
    }

    /// The joint angles at this robot's motor angles `theta` (its slice of x_r): θ_k with a direct drive,
    /// (θ_2k − θ_2k+1)/(2N) with a twin one (eq. 26).
    pub fn joint_angles(&self, theta: &[f64]) -> DVector<f64> {
        assert_eq!(theta.len(), self.motors(), "one angle per motor");
        match self.drive {
            Drive::Direct => DVector::from_column_slice(theta),
            Drive::Twin { gear_ratio } => DVector::from_fn(self.chain.dof(), |k, _| {
                (theta[2 * k] - theta[2 * k + 1]) / (2.0 * gear_ratio)
            }),
        }
    }

    /// Motor angles that give the joint angles `q`, every twin pair's sum at 0.
    pub fn motor_angles(&self, q: &[f64]) -> Vec<f64> {
        match self.drive {
            Drive::Direct => q.to_vec(),
            Drive::Twin { gear_ratio } => q
                .iter()
                .flat_map(|&qk| [qk * gear_ratio, -qk * gear_ratio])
                .collect(),
        }
    }

    /// The robot's arm coordinates x_a (docs/robots.md), as many as its motors: with a twin drive the pairs'
    /// sums s_k = θ_2k + θ_2k+1 (eqs. 23–26), then the tip's x, y, z in the world; with a direct drive the tip's
    /// x, y, z. Three joints, so that the tip's three coordinates and the joints are as many.
    pub fn arm_coordinates(&self, theta: &[f64]) -> Vec<f64> {
        let tip = self.chain.tip_position(&self.joint_angles(theta));
        let mut x = Vec::with_capacity(self.motors());
        if let Drive::Twin { .. } = self.drive {
            x.extend((0..self.chain.dof()).map(|k| theta[2 * k] + theta[2 * k + 1]));
        }
        x.extend(tip.iter());
        x
    }

    /// aT_r = ∂x_a/∂θ, motors × motors: the tip Jacobian J(q) (direct), or the sums' rows above J(q) · ∂q/∂θ
    /// (twin; ∂q_k/∂θ_2k = −∂q_k/∂θ_2k+1 = 1/(2N)).
    pub fn arm_jacobian(&self, theta: &[f64]) -> DMatrix<f64> {
        let jac = self.chain.tip_jacobian(&self.joint_angles(theta));
        let n = self.chain.dof();
        match self.drive {
            Drive::Direct => DMatrix::from_fn(3, n, |i, j| jac[(i, j)]),
            Drive::Twin { gear_ratio } => {
                let mut t = DMatrix::zeros(2 * n, 2 * n);
                for k in 0..n {
                    t[(k, 2 * k)] = 1.0;
                    t[(k, 2 * k + 1)] = 1.0;
                    for i in 0..3 {
                        t[(n + i, 2 * k)] = jac[(i, k)] / (2.0 * gear_ratio);
                        t[(n + i, 2 * k + 1)] = -jac[(i, k)] / (2.0 * gear_ratio);
                    }
                }
                t
            }
        }
    }

    /// The torque each motor needs to hold the robot against `gravity` at `theta` (the RFOB's modelled gravity,
    /// docs/control.md §1): g(q) with a direct drive; ±g_k(q)/(2N) on the pair of a twin one.
    pub fn motor_gravity(&self, theta: &[f64], gravity: &Vector3<f64>) -> Vec<f64> {
        let g = self
            .chain
            .gravity_torques(&self.joint_angles(theta), gravity);
        match self.drive {
            Drive::Direct => g.as_slice().to_vec(),
            Drive::Twin { gear_ratio } => g
                .iter()
                .flat_map(|&gk| [gk / (2.0 * gear_ratio), -gk / (2.0 * gear_ratio)])
                .collect(),
        }
    }
}

/// A link's inertial must be a body: a mass at least 0 and an inertia tensor that is positive semidefinite and
/// obeys the triangle inequalities of its principal moments.
fn check_inertial(
    origin: &str,
    link: &str,
    mass: f64,
    inertia: &Matrix3<f64>,
) -> Result<(), UrdfError> {
    let bad = |reason: String| UrdfError::Invalid {
        origin: origin.to_string(),
        what: format!("link `{link}`"),
        reason,
    };
    if mass < 0.0 {
        return Err(bad(format!("mass {mass} is negative")));
    }
    let e = inertia.symmetric_eigenvalues();
    let scale = e.amax().max(f64::MIN_POSITIVE);
    let tol = 1e-9 * scale;
    if e.iter().any(|&v| v < -tol) {
        return Err(bad(format!(
            "its inertia is not positive semidefinite (principal moments {:.3e}, {:.3e}, {:.3e})",
            e[0], e[1], e[2]
        )));
    }
    let (a, b, c) = (e[0], e[1], e[2]);
    if a + b < c - tol || b + c < a - tol || a + c < b - tol {
        return Err(bad(format!(
            "its principal moments {a:.3e}, {b:.3e}, {c:.3e} break the triangle inequality: no body has them"
        )));
    }
    Ok(())
}
