//! Four arms at once: the plant's per-arm derivative (docs/control.md §3–4) in the four lanes of an AVX2 register.
//!
//! At 48 arms, every tip on the object, the plant evaluated one arm at a time takes 220 µs a 100-µs period
//! (docs/timing.md, "The simulated plant"): `rt-launch --arms 48` could not run in real time however fast the
//! controller was. The arms' equations are the same for every arm and independent given the object's state, so a
//! group of four is evaluated in `wide::f64x4` (in the tree already through nalgebra's simba), the branches of the
//! contact and of the friction as lane masks.
//!
//! The lanes give the one-arm-at-a-time plant's numbers to rounding, not to the bit: the sines and cosines are this
//! module's (`sin_cos`), `exp` and `tanh` wide's, the link dynamics is summed over the point masses in closed form,
//! the 3×3 solve uses the mass matrix's block form (the yaw row is decoupled), divisions by constants are products
//! by their reciprocals, and the object's attitude acts on the anchors as a matrix. The tests (here and in
//! plant.rs) hold every lane's derivative to the scalar one within 1e-12 of its scale, and a second of contact to
//! 1e-12. The paper's three arms form no group, so its runs keep their bits (`telemetry.csv` of `rt-launch --mode
//! in-process` is unchanged).

use crate::params::{MotorParams, ObjectParams};
use fbc_model::{Arm, LinkMasses};
use nalgebra::{Matrix3, Vector3};
use wide::f64x4;

/// Arms a group evaluates together.
pub(crate) const LANES: usize = 4;

type L = f64x4;

/// A vector of R³ in each lane.
#[derive(Clone, Copy)]
struct V3 {
    x: L,
    y: L,
    z: L,
}

impl V3 {
    #[inline(always)]
    fn splat(v: &Vector3<f64>) -> V3 {
        V3 {
            x: L::splat(v.x),
            y: L::splat(v.y),
            z: L::splat(v.z),
        }
    }
    #[inline(always)]
    fn dot(self, o: V3) -> L {
        self.x * o.x + self.y * o.y + self.z * o.z
    }
    #[inline(always)]
    fn cross(self, o: V3) -> V3 {
        V3 {
            x: self.y * o.z - self.z * o.y,
            y: self.z * o.x - self.x * o.z,
            z: self.x * o.y - self.y * o.x,
        }
    }
    #[inline(always)]
    fn scale(self, s: L) -> V3 {
        V3 {
            x: self.x * s,
            y: self.y * s,
            z: self.z * s,
        }
    }
    #[inline(always)]
    fn add(self, o: V3) -> V3 {
        V3 {
            x: self.x + o.x,
            y: self.y + o.y,
            z: self.z + o.z,
        }
    }
    #[inline(always)]
    fn sub(self, o: V3) -> V3 {
        V3 {
            x: self.x - o.x,
            y: self.y - o.y,
            z: self.z - o.z,
        }
    }
    /// Keeps the lanes where `mask` is set, zero elsewhere.
    #[inline(always)]
    fn keep(self, mask: L) -> V3 {
        let z = L::ZERO;
        V3 {
            x: mask.select(self.x, z),
            y: mask.select(self.y, z),
            z: mask.select(self.z, z),
        }
    }
    fn lane(&self, l: usize) -> Vector3<f64> {
        Vector3::new(
            self.x.to_array()[l],
            self.y.to_array()[l],
            self.z.to_array()[l],
        )
    }
    fn lanes(&self) -> [Vector3<f64>; LANES] {
        let (x, y, z) = (self.x.to_array(), self.y.to_array(), self.z.to_array());
        std::array::from_fn(|l| Vector3::new(x[l], y[l], z[l]))
    }
}

/// The object's frame, the same in every lane.
pub(crate) struct FrameLanes {
    centre: V3,
    axis: V3,
    velocity: V3,
    angular_velocity: V3,
    /// The object's attitude as a matrix (rows), for the anchors.
    rotation: [V3; 3],
}

impl FrameLanes {
    pub(crate) fn new(
        centre: &Vector3<f64>,
        axis: &Vector3<f64>,
        velocity: &Vector3<f64>,
        angular_velocity: &Vector3<f64>,
        rotation: &Matrix3<f64>,
    ) -> FrameLanes {
        let row = |i: usize| V3::splat(&rotation.row(i).transpose());
        FrameLanes {
            centre: V3::splat(centre),
            axis: V3::splat(axis),
            velocity: V3::splat(velocity),
            angular_velocity: V3::splat(angular_velocity),
            rotation: [row(0), row(1), row(2)],
        }
    }
}

/// The object as a group's contacts see it: its parameters, its frame in lanes, and every tip's anchor.
pub(crate) type ObjectLanes<'a> = (&'a ObjectParams, &'a FrameLanes, &'a [Option<Vector3<f64>>]);

/// One tip touching the object, from a group's lanes or from the plant's arm-at-a-time `contact`.
#[derive(Clone, Copy)]
pub(crate) struct Contact {
    /// Force on the tip (normal plus tangential); the object feels its opposite.
    pub(crate) force: Vector3<f64>,
    /// Point of the object's surface it acts through.
    pub(crate) point: Vector3<f64>,
    /// Normal force magnitude N ≥ 0.
    pub(crate) normal: f64,
    /// Outward normal of the object at the contact.
    pub(crate) direction: Vector3<f64>,
    /// The tangential spring's stretch e_t, where a group computed it for an anchored tip; `None` has the plant's
    /// `normalise_and_anchor` compute it, in the arithmetic the paper's runs have always had.
    pub(crate) stretch: Option<Vector3<f64>>,
}

/// A group's contacts in lanes (the plant's `contact`): force, point, normal force and direction where
/// `touching` is set, and the anchored lanes' stretch.
struct LaneContact {
    touching: L,
    force: V3,
    point: V3,
    normal: L,
    direction: V3,
    stretch: Option<V3>,
}

/// Four arms' geometry and point masses, lane by lane.
pub(crate) struct ArmGroup {
    /// The group's first arm; its arms are `first..first + LANES`.
    pub(crate) first: usize,
    link1: L,
    link2: L,
    base_radius: L,
    base_height: L,
    /// sin ψ, cos ψ of each arm's azimuth.
    sin_psi: L,
    cos_psi: L,
    /// The point masses (m, a, b) of fbc_model's `point_masses` summed: Σ m a², Σ m a b, Σ m b² (the link
    /// dynamics' closed form in `derivative`), and g Σ m a, g Σ m b (gravity).
    maa: L,
    mab: L,
    mbb: L,
    gma: L,
    gmb: L,
    yaw_inertia: L,
}

/// What the kinematics of a group gives at one state: the sines and cosines, the tip, its Jacobian's columns and
/// velocity, and q̇.
struct Kinematics {
    s2: L,
    c2: L,
    s23: L,
    c23: L,
    tip: V3,
    jacobian: [V3; 3],
    tip_velocity: V3,
    qd: [L; 3],
    /// ω of the six motors.
    omega: [L; 6],
}

#[inline(always)]
fn lanes(f: impl Fn(usize) -> f64) -> L {
    L::new([f(0), f(1), f(2), f(3)])
}

/// Motor `k` of each of a group's arms, from its 24 motors.
#[inline(always)]
fn motor(v: &[f64; 6 * LANES], k: usize) -> L {
    L::new([v[k], v[6 + k], v[12 + k], v[18 + k]])
}

impl ArmGroup {
    /// The group of `arms[first..first + LANES]`.
    pub(crate) fn new(arms: &[Arm], first: usize, masses: &LinkMasses) -> ArmGroup {
        let arm = |l: usize| &arms[first + l];
        let sum = |f: fn(f64, f64, f64) -> f64| {
            lanes(|l| {
                arm(l)
                    .point_masses(masses)
                    .iter()
                    .map(|&(m, a, b)| f(m, a, b))
                    .sum()
            })
        };
        ArmGroup {
            first,
            link1: lanes(|l| arm(l).link1),
            link2: lanes(|l| arm(l).link2),
            base_radius: lanes(|l| arm(l).base_radius),
            base_height: lanes(|l| arm(l).base_height),
            sin_psi: lanes(|l| arm(l).azimuth.sin()),
            cos_psi: lanes(|l| arm(l).azimuth.cos()),
            maa: sum(|m, a, _| m * a * a),
            mab: sum(|m, a, b| m * a * b),
            mbb: sum(|m, _, b| m * b * b),
            gma: sum(|m, a, _| m * a) * L::splat(masses.gravity),
            gmb: sum(|m, _, b| m * b) * L::splat(masses.gravity),
            yaw_inertia: L::splat(masses.yaw_inertia),
        }
    }

    /// The group's 24 motors of `v` (θ, ω or τ of every motor).
    #[inline(always)]
    fn motors<'a>(&self, v: &'a [f64]) -> &'a [f64; 6 * LANES] {
        v[6 * self.first..6 * (self.first + LANES)]
            .try_into()
            .expect("a group's arms are the plant's")
    }

    /// (q, q̇, ω of the six motors): q_k = (θ_{2k} − θ_{2k+1}) / (2 n_gear) and the same of ω (fbc_model's
    /// `Robot::joint_angles`).
    #[inline(always)]
    fn joints(&self, theta: &[f64], omega: &[f64], two_gear: f64) -> ([L; 3], [L; 3], [L; 6]) {
        // a product by the reciprocal, not fbc_model's division: a divide costs as much as ten products
        let inv = L::splat(1.0 / two_gear);
        let (th, w) = (self.motors(theta), self.motors(omega));
        let w: [L; 6] = std::array::from_fn(|k| motor(w, k));
        let q = std::array::from_fn(|k| (motor(th, 2 * k) - motor(th, 2 * k + 1)) * inv);
        let qd = std::array::from_fn(|k| (w[2 * k] - w[2 * k + 1]) * inv);
        (q, qd, w)
    }

    /// fbc_model's `Arm::pose`, `tip_cartesian_at` and `tip_jacobian_cartesian_at`, and J_c q̇.
    #[inline(always)]
    fn kinematics(&self, theta: &[f64], omega: &[f64], two_gear: f64) -> Kinematics {
        let (q, qd, omega) = self.joints(theta, omega, two_gear);
        let (s1, c1) = sin_cos(q[0]);
        let (s2, c2) = sin_cos(q[1]);
        let (s23, c23) = sin_cos(q[1] + q[2]);
        let (l1, l2) = (self.link1, self.link2);
        let (sp, cp) = (self.sin_psi, self.cos_psi);
        let rho = l1 * c2 + l2 * c23;
        let a = self.base_radius - rho * c1;
        let b = -rho * s1;
        let tip = V3 {
            x: a * cp - b * sp,
            y: a * sp + b * cp,
            z: self.base_height + l1 * s2 + l2 * s23,
        };
        // the arm's horizontal direction w(q1) = −c1 e_r − s1 e_t and w' = s1 e_r − c1 e_t
        let w = V3 {
            x: -c1 * cp + s1 * sp,
            y: -c1 * sp - s1 * cp,
            z: L::ZERO,
        };
        let wp = V3 {
            x: s1 * cp + c1 * sp,
            y: s1 * sp - c1 * cp,
            z: L::ZERO,
        };
        let (r2, r3) = (-l1 * s2 - l2 * s23, -l2 * s23);
        let z3 = l2 * c23;
        let jacobian = [
            wp.scale(rho),
            V3 {
                x: w.x * r2,
                y: w.y * r2,
                z: rho,
            },
            V3 {
                x: w.x * r3,
                y: w.y * r3,
                z: z3,
            },
        ];
        let tip_velocity = jacobian[0]
            .scale(qd[0])
            .add(jacobian[1].scale(qd[1]))
            .add(jacobian[2].scale(qd[2]));
        Kinematics {
            s2,
            c2,
            s23,
            c23,
            tip,
            jacobian,
            tip_velocity,
            qd,
            omega,
        }
    }

    /// The plant's `contact` in lanes; `anchors` are the tangential anchors in the object's body frame.
    #[inline(always)]
    fn contact(
        &self,
        ob: &ObjectParams,
        frame: &FrameLanes,
        anchors: &[Option<Vector3<f64>>],
        p: V3,
        v: V3,
    ) -> LaneContact {
        let c = frame.centre;
        let r = p.sub(c);
        let along = r.dot(frame.axis);
        let perp = r.sub(frame.axis.scale(along));
        let dist = perp.dot(perp).sqrt();
        let penetration = L::splat(ob.radius + ob.pad_radius) - dist;
        let touching = !along.abs().simd_gt(L::splat(ob.height / 2.0))
            & !penetration.simd_le(L::ZERO)
            & !dist.simd_lt(L::splat(1e-9));
        // the lanes that do not touch divide by something finite and are dropped at the end
        let n = perp.scale(touching.select(dist, L::ONE).recip());
        let point = c
            .add(frame.axis.scale(along))
            .add(n.scale(L::splat(ob.radius)));
        let v_rel = v.sub(
            frame
                .velocity
                .add(frame.angular_velocity.cross(point.sub(c))),
        );
        let vn = v_rel.dot(n);
        let normal = (L::splat(ob.contact_stiffness) * penetration
            - L::splat(ob.contact_damping) * vn)
            .max(L::ZERO);
        let v_t = v_rel.sub(n.scale(vn));
        let mut f_t = v_t.scale(L::splat(-ob.tangential_damping));
        let anchor = |l: usize| anchors[self.first + l];
        let mut stretch = None;
        if (0..LANES).any(|l| anchor(l).is_some()) {
            let has = lanes(|l| if anchor(l).is_some() { 1.0 } else { 0.0 });
            let local = V3 {
                x: lanes(|l| anchor(l).map_or(0.0, |a| a.x)),
                y: lanes(|l| anchor(l).map_or(0.0, |a| a.y)),
                z: lanes(|l| anchor(l).map_or(0.0, |a| a.z)),
            };
            let world = V3 {
                x: frame.rotation[0].dot(local),
                y: frame.rotation[1].dot(local),
                z: frame.rotation[2].dot(local),
            };
            let e = p.sub(c.add(world));
            let e_t = e.sub(n.scale(e.dot(n)));
            f_t = f_t.sub(e_t.scale(L::splat(ob.tangential_stiffness) * has));
            stretch = Some(e_t);
        }
        let cap = L::splat(ob.friction) * normal;
        let mag = f_t.dot(f_t).sqrt();
        let slip = mag.simd_gt(cap);
        f_t = f_t.scale(slip.select(cap * slip.select(mag, L::ONE).recip(), L::ONE));
        let force = n.scale(normal).add(f_t);
        LaneContact {
            touching,
            force: force.keep(touching),
            point,
            normal,
            direction: n,
            stretch,
        }
    }

    /// The group's tips and their contacts at state (θ, ω), arm by arm into `each`, for the anchors' update and
    /// the truth (handed over one by one: a group's contacts returned whole were a copy of half a kilobyte).
    pub(crate) fn contacts(
        &self,
        ob: &ObjectParams,
        frame: &FrameLanes,
        anchors: &[Option<Vector3<f64>>],
        (theta, omega): (&[f64], &[f64]),
        two_gear: f64,
        mut each: impl FnMut(Vector3<f64>, Option<Contact>),
    ) {
        let k = self.kinematics(theta, omega, two_gear);
        let c = self.contact(ob, frame, anchors, k.tip, k.tip_velocity);
        let t = c.touching.to_bitmask();
        let (tip, force, point, direction) = (
            k.tip.lanes(),
            c.force.lanes(),
            c.point.lanes(),
            c.direction.lanes(),
        );
        let stretch = c.stretch.map(|e| e.lanes());
        let normal = c.normal.to_array();
        for l in 0..LANES {
            let contact = (t & (1 << l) != 0).then(|| Contact {
                force: force[l],
                point: point[l],
                normal: normal[l],
                direction: direction[l],
                stretch: stretch
                    .filter(|_| anchors[self.first + l].is_some())
                    .map(|e| e[l]),
            });
            each(tip[l], contact);
        }
    }

    /// The group's motor accelerations into `domega` (ω̇ of its 24 motors, the first arm's first) and its contacts'
    /// push on the object (force and torque about the centre, lane by lane, for the caller to add in arm order).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn derivative(
        &self,
        motors: &MotorParams,
        ob: Option<ObjectLanes<'_>>,
        operator: &[Vector3<f64>],
        (theta, omega): (&[f64], &[f64]),
        tau: &[f64],
        two_gear: f64,
        domega: &mut [f64; 6 * LANES],
    ) -> [Option<(Vector3<f64>, Vector3<f64>)>; LANES] {
        let k = self.kinematics(theta, omega, two_gear);
        let op = |c: fn(&Vector3<f64>) -> f64| lanes(|l| c(&operator[self.first + l]));
        let mut f_tip = V3 {
            x: op(|v| v.x),
            y: op(|v| v.y),
            z: op(|v| v.z),
        };
        let mut pushes = [None; LANES];
        if let Some((ob, frame, anchors)) = ob {
            let LaneContact {
                touching,
                force,
                point,
                ..
            } = self.contact(ob, frame, anchors, k.tip, k.tip_velocity);
            f_tip = f_tip.add(force);
            let t = touching.to_bitmask();
            if t != 0 {
                let torque = point.sub(frame.centre).cross(force);
                for (l, push) in pushes.iter_mut().enumerate() {
                    if t & (1 << l) != 0 {
                        *push = Some((force.lane(l), torque.lane(l)));
                    }
                }
            }
        }
        // fbc_model's `dynamics_at` summed over its point masses in closed form: with ρ_p = a c2 + b c23 and
        // z_p = h0 + a s2 + b s23, the products of a point's terms are a², ab and b² times functions of the pose
        // (c3 = cos q3 and s3 = sin q3 from the angle differences), so the three points are three sums fixed for
        // the arm. The yaw row and column are decoupled (M_01 = M_02 = 0).
        let (s2, c2, s23, c23, qd) = (k.s2, k.c2, k.s23, k.c23, k.qd);
        let (c3, s3) = (c2 * c23 + s2 * s23, s23 * c2 - c23 * s2);
        let (w2, w23) = (qd[1], qd[1] + qd[2]);
        let (maa, mab, mbb) = (self.maa, self.mab, self.mbb);
        let m00 =
            self.yaw_inertia + maa * c2 * c2 + L::splat(2.0) * mab * c2 * c23 + mbb * c23 * c23;
        let m11 = maa + mbb + L::splat(2.0) * mab * c3;
        let m12 = mbb + mab * c3;
        let m22 = mbb;
        // Σ m ρ_p ∂ρ_p/∂q2 (negated) and Σ m ρ_p ∂ρ_p/∂q3 (negated)
        let rho_r2 = maa * s2 * c2 + mab * (s2 * c23 + s23 * c2) + mbb * s23 * c23;
        let rho_r3 = s23 * (mab * c2 + mbb * c23);
        let yaw2 = qd[0] * qd[0];
        let cq = [
            L::splat(-2.0) * qd[0] * (qd[1] * rho_r2 + qd[2] * rho_r3),
            mab * s3 * (w2 * w2 - w23 * w23) + yaw2 * rho_r2,
            mab * s3 * w2 * w2 + yaw2 * rho_r3,
        ];
        let g = [L::ZERO, self.gma * c2 + self.gmb * c23, self.gmb * c23];
        let half_jm = L::splat(motors.inertia / 2.0);
        let inv_half_jm = L::splat(2.0 / motors.inertia);
        let gr = L::splat(1.0 / two_gear);
        let gr2 = gr * gr;
        let (a00, a11, a12, a22) = (
            half_jm + m00 * gr2,
            half_jm + m11 * gr2,
            m12 * gr2,
            half_jm + m22 * gr2,
        );
        let mut rhs = [L::ZERO; 3];
        let mut sdd = [L::ZERO; 3];
        let half = L::splat(0.5);
        let tau = self.motors(tau);
        for j in 0..3 {
            let link = k.jacobian[j].dot(f_tip) - cq[j] - g[j];
            let (t1, t2) = (motor(tau, 2 * j), motor(tau, 2 * j + 1));
            let (f1, f2) = (
                friction(motors, k.omega[2 * j]),
                friction(motors, k.omega[2 * j + 1]),
            );
            rhs[j] = (t1 - t2) * half - (f1 - f2) * half + gr * link;
            sdd[j] = ((t1 + t2) * half - (f1 + f2) * half) * inv_half_jm;
        }
        let inv_det = (a11 * a22 - a12 * a12).recip();
        let ddd = [
            rhs[0] / a00,
            (a22 * rhs[1] - a12 * rhs[2]) * inv_det,
            (a11 * rhs[2] - a12 * rhs[1]) * inv_det,
        ];
        for j in 0..3 {
            let (plus, minus) = (
                ((sdd[j] + ddd[j]) * half).to_array(),
                ((sdd[j] - ddd[j]) * half).to_array(),
            );
            for l in 0..LANES {
                domega[6 * l + 2 * j] = plus[l];
                domega[6 * l + 2 * j + 1] = minus[l];
            }
        }
        pushes
    }
}

/// sin x and cos x in lanes, for the joint angles (finite, far below 2^50). wide's `sin_cos` converts the quadrant
/// to integers, which AVX2 cannot do for 64-bit lanes and wide does lane by lane (this one took 62 µs where wide's
/// took 64.5 at 48 arms). Here the quadrant stays a double: x = jπ/2 + r with |r| ≤ π/4, π/2 in three parts (Cody and Waite's
/// reduction), and sin r, cos r by Cephes' polynomials (the ones wide uses); within 1e-15 of libm (the test).
#[inline(always)]
// Cephes' coefficients as published; the compiler takes the nearest doubles
#[allow(clippy::excessive_precision)]
fn sin_cos(x: L) -> (L, L) {
    const SIN: [f64; 6] = [
        -1.66666666666666307295E-1,
        8.33333333332211858878E-3,
        -1.98412698295895385996E-4,
        2.75573136213857245213E-6,
        -2.50507477628578072866E-8,
        1.58962301576546568060E-10,
    ];
    const COS: [f64; 6] = [
        4.16666666666665929218E-2,
        -1.38888888888730564116E-3,
        2.48015872888517045348E-5,
        -2.75573141792967388112E-7,
        2.08757008419747316778E-9,
        -1.13585365213876817300E-11,
    ];
    // π/2 = P1 + P2 + P3, P1 and P2 with trailing zeros so that j·P1 and j·P2 are exact
    const P1: f64 = 7.853981554508209228515625E-1 * 2.0;
    const P2: f64 = 7.94662735614792836714E-9 * 2.0;
    const P3: f64 = 3.06161699786838294307E-17 * 2.0;
    let j = (x * L::splat(std::f64::consts::FRAC_2_PI)).round();
    let r = j.mul_neg_add(
        L::splat(P3),
        j.mul_neg_add(L::splat(P2), j.mul_neg_add(L::splat(P1), x)),
    );
    let r2 = r * r;
    let poly = |c: &[f64; 6]| {
        let mut p = L::splat(c[5]);
        for &k in c[..5].iter().rev() {
            p = p.mul_add(r2, L::splat(k));
        }
        p
    };
    let sin_r = (r * r2).mul_add(poly(&SIN), r);
    let cos_r = (r2 * r2).mul_add(poly(&COS), r2.mul_neg_add(L::splat(0.5), L::ONE));
    // the quadrant j mod 4, exactly, as a double
    let quadrant = j - L::splat(4.0) * (j * L::splat(0.25)).floor();
    let (one, two, three) = (L::ONE, L::splat(2.0), L::splat(3.0));
    let odd = quadrant.simd_eq(one) | quadrant.simd_eq(three);
    let (sin, cos) = (odd.select(cos_r, sin_r), odd.select(sin_r, cos_r));
    let sin_negative = quadrant.simd_ge(two);
    let cos_negative = quadrant.simd_eq(one) | quadrant.simd_eq(two);
    (
        sin_negative.select(-sin, sin),
        cos_negative.select(-cos, cos),
    )
}

/// `MotorParams::friction` in lanes.
#[inline(always)]
fn friction(p: &MotorParams, w: L) -> L {
    let x = w / L::splat(p.stribeck_speed);
    let stribeck = (-(x * x)).exp();
    let sign = (w / L::splat(p.epsilon)).tanh();
    (L::splat(p.coulomb) + L::splat(p.stribeck - p.coulomb) * stribeck) * sign
        + L::splat(p.viscous) * w
}

#[cfg(test)]
mod tests {
    use super::{L, sin_cos};

    /// The lanes' sine and cosine are libm's within 1e-15, over every quadrant of ±20 rad and at its edges.
    #[test]
    fn sin_cos_is_libms() {
        let quarter = std::f64::consts::FRAC_PI_4;
        let mut xs: Vec<f64> = (-200_000..=200_000).map(|k| k as f64 * 1e-4).collect();
        for j in -25..=25 {
            for d in [-1e-12, 0.0, 1e-12] {
                xs.push(j as f64 * quarter + d);
            }
        }
        xs.extend([0.0, -0.0, 1e-300, -1e-300, 1e-8]);
        let mut worst = 0f64;
        for chunk in xs.chunks_exact(4) {
            let (s, c) = sin_cos(L::new([chunk[0], chunk[1], chunk[2], chunk[3]]));
            for (l, &x) in chunk.iter().enumerate() {
                let (es, ec) = x.sin_cos();
                worst = worst
                    .max((s.to_array()[l] - es).abs())
                    .max((c.to_array()[l] - ec).abs());
            }
        }
        assert!(worst <= 1e-15, "{worst:e} from libm");
    }
}
