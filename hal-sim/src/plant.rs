//! The simulated machine (docs/control.md §3–4): N arms with twin-drive joints, the cylinder as a rigid body held by contact
//! forces at the tips, and an operator pushing one tip. Integrated over each control period with the motor torques
//! held (zero-order hold, as a drive applies a command): by RK4 in `substeps` steps (the paper's plant), or by
//! Dormand–Prince 5(4) in as few steps as its tolerance allows ([`Integrator`]).
//!
//! Per arm, in virtual coordinates (s, d) with θ_1,2 = (s ± d)/2, q = d/(2N):
//!   (J_m/2) s̈ = τ_s − (f_1 + f_2)/2
//!   (J_m/2 · I + M_q/(4N²)) d̈ = τ_d − (f_1 − f_2)/2 + (1/2N)(J_cᵀ F_tip − C_q q̇ − g_q)
//! with τ_s,d = (τ_1 ± τ_2)/2 and f_i the friction of motor i, which couples s and d through ω_i = (ṡ ± ḋ)/2.

use crate::lanes::{ArmGroup, Contact, FrameLanes, LANES};
use crate::params::{Integrator, PlantParams, SensorParams};
use fbc_contract::MotorState;
use fbc_model::{Arm, Facing};
use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

/// What the plant knows and a drive would not report: for metrics and figures.
#[derive(Debug, Clone, PartialEq)]
pub struct Truth {
    /// Normal contact force at each tip \[N\] (0 where not touching).
    pub normal_force: Vec<f64>,
    /// Tangential contact force magnitude at each tip \[N\].
    pub tangential_force: Vec<f64>,
    /// Object centre \[m\], if present.
    pub object_position: Option<Vector3<f64>>,
    /// Object axis direction, if present.
    pub object_axis: Option<Vector3<f64>>,
}

/// The object's pose and motion in one state vector, which every tip's contact reads: computed once per
/// evaluation rather than once per arm.
struct ObjectFrame {
    centre: Vector3<f64>,
    rotation: UnitQuaternion<f64>,
    axis: Vector3<f64>,
    velocity: Vector3<f64>,
    angular_velocity: Vector3<f64>,
}

impl ObjectFrame {
    /// The frame in every lane of an arm group.
    fn lanes(&self) -> FrameLanes {
        FrameLanes::new(
            &self.centre,
            &self.axis,
            &self.velocity,
            &self.angular_velocity,
            self.rotation.to_rotation_matrix().matrix(),
        )
    }
}

#[derive(Debug, Clone)]
struct Hand {
    inserted_at: f64,
    release_s: f64,
    position: Vector3<f64>,
}

/// Layout of the flat state vector: motor angles, motor speeds, then the object's position, velocity,
/// orientation quaternion (w, i, j, k) and angular velocity (world frame).
struct Layout {
    m: usize,
}

impl Layout {
    fn theta(&self) -> std::ops::Range<usize> {
        0..self.m
    }
    fn omega(&self) -> std::ops::Range<usize> {
        self.m..2 * self.m
    }
    fn pos(&self) -> usize {
        2 * self.m
    }
    fn vel(&self) -> usize {
        2 * self.m + 3
    }
    fn quat(&self) -> usize {
        2 * self.m + 6
    }
    fn angvel(&self) -> usize {
        2 * self.m + 10
    }
    fn len(&self) -> usize {
        2 * self.m + 13
    }
}

fn v3(x: &[f64], i: usize) -> Vector3<f64> {
    Vector3::new(x[i], x[i + 1], x[i + 2])
}

fn rotation(x: &[f64], i: usize) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(Quaternion::new(x[i], x[i + 1], x[i + 2], x[i + 3]))
}

/// `a x = b` by LU with partial pivoting, the very operations of nalgebra's `a.lu().solve(b)` in their order (so the
/// same bits: the paper's runs repeat byte for byte), without its generic machinery, which took a quarter of the
/// plant's step: the arms' 3×3 systems are solved four times a substep each (docs/timing.md, "The simulated
/// plant"). `None` where a pivot is zero, as nalgebra's.
fn solve3(a: &Matrix3<f64>, b: &Vector3<f64>) -> Option<Vector3<f64>> {
    // rows and right-hand side in locals, swapped together (nalgebra swaps b's rows by the same sequence before
    // its substitutions, and b takes no part in the factorisation), so that nothing goes through memory
    let (mut r0, mut r1, mut r2) = (
        [a[(0, 0)], a[(0, 1)], a[(0, 2)]],
        [a[(1, 0)], a[(1, 1)], a[(1, 2)]],
        [a[(2, 0)], a[(2, 1)], a[(2, 2)]],
    );
    let (mut x0, mut x1, mut x2) = (b[0], b[1], b[2]);
    // column 0: the first row of the largest magnitude (nalgebra's icamax, strictly greater to move)
    if r1[0].abs() > r0[0].abs() {
        if r2[0].abs() > r1[0].abs() {
            (r0, r2, x0, x2) = (r2, r0, x2, x0);
        } else {
            (r0, r1, x0, x1) = (r1, r0, x1, x0);
        }
    } else if r2[0].abs() > r0[0].abs() {
        (r0, r2, x0, x2) = (r2, r0, x2, x0);
    }
    if r0[0] != 0.0 {
        let inv = 1.0 / r0[0];
        r1[0] *= inv;
        r2[0] *= inv;
        r1[1] += -r0[1] * r1[0];
        r2[1] += -r0[1] * r2[0];
        r1[2] += -r0[2] * r1[0];
        r2[2] += -r0[2] * r2[0];
    }
    // column 1
    if r2[1].abs() > r1[1].abs() {
        (r1, r2, x1, x2) = (r2, r1, x2, x1);
    }
    if r1[1] != 0.0 {
        r2[1] *= 1.0 / r1[1];
        r2[2] += -r1[2] * r2[1];
    }
    // L y = P b (unit diagonal), then U x = y
    x1 += -x0 * r1[0];
    x2 += -x0 * r2[0];
    x2 += -x1 * r2[1];
    if r2[2] == 0.0 {
        return None;
    }
    x2 /= r2[2];
    x0 += -x2 * r0[2];
    x1 += -x2 * r1[2];
    if r1[1] == 0.0 {
        return None;
    }
    x1 /= r1[1];
    x0 += -x1 * r0[1];
    if r0[0] == 0.0 {
        return None;
    }
    x0 /= r0[0];
    Some(Vector3::new(x0, x1, x2))
}

/// What the integrator has done since the plant was made: steps kept, steps refused by the step-size control, and
/// steps kept at the shortest step although over the tolerance.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct IntegratorSteps {
    pub accepted: u64,
    pub rejected: u64,
    pub forced: u64,
}

/// The plant of M motors.
pub struct Plant<const M: usize> {
    params: PlantParams,
    /// The paper's arms of `params.machine`.
    robot: fbc_model::Robot,
    /// Each arm and its azimuth's sine and cosine, which the kinematics would otherwise compute at every call.
    arms: Vec<(Arm, Facing)>,
    /// The arms evaluated four at a time (docs/timing.md, "The simulated plant"): `arms[..groups.len() * LANES]`;
    /// the rest one at a time. None for the paper's three arms, whose runs keep their bits.
    groups: Vec<ArmGroup>,
    /// Each tip and its contact at the last state looked at (normalise_and_anchor, update_contacts), kept to
    /// allocate nothing in the step.
    tips: Vec<(Vector3<f64>, Option<Contact>)>,
    dt: f64,
    x: Vec<f64>,
    object_present: bool,
    /// Tangential anchors of the tip contacts, in the object's body frame.
    anchors: Vec<Option<Vector3<f64>>>,
    hand: Option<Hand>,
    operator: Vec<Vector3<f64>>,
    time: f64,
    tick: u64,
    truth: Truth,
    /// RK4's four slopes and stage (the first five), Dormand–Prince's seven slopes, stage and candidate.
    scratch: [Vec<f64>; 9],
    /// Dormand–Prince: the step the control proposes next, carried from period to period.
    next_step: f64,
    steps: IntegratorSteps,
    /// What the drives report of the current state: the truth through the sensors (`[sensors]`).
    measured: MotorState<M>,
    noise: Noise,
}

/// The speed sensors' noise: a SplitMix64 stream turned Gaussian by Box–Muller, seeded from the plant file, so a
/// noisy run repeats exactly and needs no dependency.
/// The drives' reading of the true angles and speeds in `s` (docs/files.md, "Plant files"): each angle rounded to
/// its encoder's count, each speed with white Gaussian noise.
pub(crate) fn sense<const M: usize>(
    sensors: &SensorParams,
    noise: &mut Noise,
    s: &mut MotorState<M>,
) {
    if sensors.encoder_counts > 0 {
        let per_count = std::f64::consts::TAU / sensors.encoder_counts as f64;
        for th in s.theta.iter_mut() {
            *th = (*th / per_count).round() * per_count;
        }
    }
    if sensors.speed_noise > 0.0 {
        for w in s.omega.iter_mut() {
            *w += sensors.speed_noise * noise.gaussian();
        }
    }
}

#[derive(Debug, Clone)]
pub(crate) struct Noise {
    state: u64,
    spare: Option<f64>,
}

impl Noise {
    pub(crate) fn new(seed: u64) -> Self {
        Noise {
            state: seed,
            spare: None,
        }
    }

    fn uniform(&mut self) -> f64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        // 53 bits in (0, 1]: the logarithm below never sees 0
        ((z >> 11) + 1) as f64 / (1u64 << 53) as f64
    }

    fn gaussian(&mut self) -> f64 {
        if let Some(s) = self.spare.take() {
            return s;
        }
        let (u, v) = (self.uniform(), self.uniform());
        let r = (-2.0 * u.ln()).sqrt();
        let (s, c) = (std::f64::consts::TAU * v).sin_cos();
        self.spare = Some(r * s);
        r * c
    }
}

impl<const M: usize> Plant<M> {
    /// The plant at its nominal pose, every motor turning at `sum_speed / 2` (so each sum motor turns at
    /// `sum_speed`), control period `dt`.
    /// The plant of `params`, whose machine is the paper's arms with M motors ([`crate::world::World::new`]
    /// checks both before it calls this).
    pub fn new(params: PlantParams, dt: f64, sum_speed: f64) -> Plant<M> {
        let robot = params
            .machine
            .arms()
            .cloned()
            .expect("a plant of the paper's arms (World::new checks)");
        assert_eq!(
            robot.motors(),
            M,
            "the plant's robot has {} motors",
            robot.motors()
        );
        let layout = Layout { m: M };
        let mut x = vec![0.0; layout.len()];
        x[layout.theta()].copy_from_slice(&robot.nominal_motor_angles());
        x[layout.omega()].fill(sum_speed / 2.0);
        x[layout.quat()] = 1.0;
        let arms = robot.arms;
        let n = layout.len();
        let each_arm: Vec<(Arm, Facing)> = (0..arms)
            .map(|i| {
                let arm = robot.arm(i);
                (arm, arm.facing())
            })
            .collect();
        let plain: Vec<Arm> = each_arm.iter().map(|(a, _)| *a).collect();
        let groups = (0..arms / LANES)
            .map(|g| ArmGroup::new(&plain, g * LANES, &params.masses))
            .collect();
        let params_seed = params.sensors.seed;
        let mut plant = Plant {
            params,
            robot,
            arms: each_arm,
            groups,
            tips: Vec::with_capacity(arms),
            dt,
            x,
            object_present: false,
            anchors: vec![None; arms],
            hand: None,
            operator: vec![Vector3::zeros(); arms],
            time: 0.0,
            tick: 0,
            truth: Truth {
                normal_force: vec![0.0; arms],
                tangential_force: vec![0.0; arms],
                object_position: None,
                object_axis: None,
            },
            scratch: std::array::from_fn(|_| vec![0.0; n]),
            next_step: dt,
            steps: IntegratorSteps::default(),
            measured: MotorState::<M>::zeroed(),
            noise: Noise::new(params_seed),
        };
        plant.measure();
        plant
    }

    /// Reads the sensors: the state the drives report until the next step.
    fn measure(&mut self) {
        let l = Layout { m: M };
        let s = &mut self.measured;
        s.tick = self.tick;
        s.stamp_ns = (self.time * 1e9).round() as u64;
        s.theta.copy_from_slice(&self.x[l.theta()]);
        s.omega.copy_from_slice(&self.x[l.omega()]);
        sense(&self.params.sensors, &mut self.noise, s);
    }

    /// The same plant with every arm evaluated one at a time, in libm's arithmetic: what a plant of any number of arms
    /// gives bit for bit on any run (the paper's three arms always are). 2–4× slower from 12 arms (`cargo bench -p
    /// hal-sim --bench plant`).
    pub fn one_arm_at_a_time(mut self) -> Self {
        self.groups.clear();
        self
    }

    pub fn params(&self) -> &PlantParams {
        &self.params
    }

    /// Simulated time \[s\].
    pub fn time(&self) -> f64 {
        self.time
    }

    /// The state the drives report now: the truth through the sensors of the plant file's `[sensors]` (exact by
    /// default).
    pub fn state(&self) -> MotorState<M> {
        self.measured
    }

    /// Ground truth at the last step.
    pub fn truth(&self) -> &Truth {
        &self.truth
    }

    /// The operator's Cartesian force on arm `arm`'s tip \[N\], held until changed.
    pub fn set_operator_force(&mut self, arm: usize, force: Vector3<f64>) {
        if let Some(f) = self.operator.get_mut(arm) {
            *f = force;
        }
    }

    /// Places the cylinder at the centre, axis vertical, its middle at the tips' nominal height, held by a hand
    /// that carries its weight and lets go smoothly over `release_s`.
    pub fn insert_object(&mut self, release_s: f64) {
        let l = Layout { m: M };
        let centre = Vector3::new(0.0, 0.0, self.robot.base_height);
        self.x[l.pos()..l.pos() + 3].copy_from_slice(centre.as_slice());
        self.x[l.vel()..l.vel() + 3].fill(0.0);
        self.x[l.quat()..l.quat() + 4].copy_from_slice(&[1.0, 0.0, 0.0, 0.0]);
        self.x[l.angvel()..l.angvel() + 3].fill(0.0);
        self.object_present = true;
        self.anchors.iter_mut().for_each(|a| *a = None);
        self.hand = Some(Hand {
            inserted_at: self.time,
            release_s: release_s.max(0.0),
            position: centre,
        });
        self.update_contacts();
    }

    /// Advances one control period with the torques `tau` held (clipped to the drive's limit).
    pub fn step(&mut self, tau: &[f64; M]) {
        let tmax = self.params.motors.tau_max;
        let mut t = [0.0; M];
        for (o, &i) in t.iter_mut().zip(tau) {
            *o = if i.is_finite() {
                i.clamp(-tmax, tmax)
            } else {
                0.0
            };
        }
        match self.params.integrator {
            Integrator::Rk4 { substeps } => {
                let h = self.dt / substeps as f64;
                for _ in 0..substeps {
                    self.rk4(&t, h);
                    self.time += h;
                    self.normalise_and_anchor();
                }
                self.steps.accepted += substeps as u64;
            }
            Integrator::Dopri5 { tolerance } => self.dopri5(&t, tolerance),
        }
        self.tick += 1;
        self.update_contacts();
        self.measure();
    }

    fn rk4(&mut self, tau: &[f64; M], h: f64) {
        let mut s = std::mem::take(&mut self.scratch);
        let [k1, k2, k3, k4, tmp, ..] = &mut s;
        // zipped slices, not indices: the same operations without a bounds check each, so that they vectorise
        let stage = |tmp: &mut [f64], x: &[f64], k: &[f64], c: f64| {
            for ((t, x), k) in tmp.iter_mut().zip(x).zip(k) {
                *t = x + c * k;
            }
        };
        self.derivative(&self.x, self.time, tau, k1);
        stage(tmp, &self.x, k1, 0.5 * h);
        self.derivative(tmp, self.time + 0.5 * h, tau, k2);
        stage(tmp, &self.x, k2, 0.5 * h);
        self.derivative(tmp, self.time + 0.5 * h, tau, k3);
        stage(tmp, &self.x, k3, h);
        self.derivative(tmp, self.time + h, tau, k4);
        let sixth = h / 6.0;
        for ((((x, a), b), c), d) in self.x.iter_mut().zip(&*k1).zip(&*k2).zip(&*k3).zip(&*k4) {
            *x += sixth * (a + 2.0 * b + 2.0 * c + d);
        }
        self.scratch = s;
    }

    /// One control period by Dormand–Prince 5(4) (Hairer, Nørsett and Wanner, *Solving ODEs I*, II.4 and II.5):
    /// each step's fifth-order solution is kept when the embedded fourth-order one is within `tolerance` · (1 + |x_i|)
    /// of it in every component, and the next step is 0.9 err^(−1/5) times this one (within ×0.2 and ×5). The
    /// anchors move after each accepted step, as after each RK4 step. A step the control would make shorter than
    /// [`Self::SHORTEST_STEP`] of the period is taken anyway and counted (`forced`), so a period costs at most
    /// a bounded number of evaluations.
    fn dopri5(&mut self, tau: &[f64; M], tolerance: f64) {
        // the tableau's nodes, its rows a_ij, its fifth-order weights (the last row) and the weights' difference
        // from the fourth-order ones
        const C: [f64; 6] = [1.0 / 5.0, 3.0 / 10.0, 4.0 / 5.0, 8.0 / 9.0, 1.0, 1.0];
        const A2: [f64; 1] = [1.0 / 5.0];
        const A3: [f64; 2] = [3.0 / 40.0, 9.0 / 40.0];
        const A4: [f64; 3] = [44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0];
        const A5: [f64; 4] = [
            19372.0 / 6561.0,
            -25360.0 / 2187.0,
            64448.0 / 6561.0,
            -212.0 / 729.0,
        ];
        const A6: [f64; 5] = [
            9017.0 / 3168.0,
            -355.0 / 33.0,
            46732.0 / 5247.0,
            49.0 / 176.0,
            -5103.0 / 18656.0,
        ];
        const B: [f64; 6] = [
            35.0 / 384.0,
            0.0,
            500.0 / 1113.0,
            125.0 / 192.0,
            -2187.0 / 6784.0,
            11.0 / 84.0,
        ];
        const E: [f64; 7] = [
            71.0 / 57600.0,
            0.0,
            -71.0 / 16695.0,
            71.0 / 1920.0,
            -17253.0 / 339200.0,
            22.0 / 525.0,
            -1.0 / 40.0,
        ];
        /// `out = x + h Σ a_j k_j`.
        fn stage(out: &mut [f64], x: &[f64], h: f64, a: &[f64], k: &[&[f64]]) {
            out.copy_from_slice(x);
            for (&a, k) in a.iter().zip(k) {
                if a != 0.0 {
                    let ha = h * a;
                    for (o, k) in out.iter_mut().zip(k.iter()) {
                        *o += ha * k;
                    }
                }
            }
        }
        let mut s = std::mem::take(&mut self.scratch);
        let [k1, k2, k3, k4, k5, k6, k7, tmp, xn] = &mut s;
        let start = self.time;
        let shortest = self.dt * Self::SHORTEST_STEP;
        let mut done = 0.0;
        while done < self.dt {
            let left = self.dt - done;
            let mut h = self.next_step.clamp(shortest, self.dt);
            // a sliver left over would cost a step of its own: stretch this one over it
            let last = h >= left * (1.0 - 1e-9) || left - h < shortest;
            if last {
                h = left;
            }
            let t = start + done;
            self.derivative(&self.x, t, tau, k1);
            stage(tmp, &self.x, h, &A2, &[k1]);
            self.derivative(tmp, t + C[0] * h, tau, k2);
            stage(tmp, &self.x, h, &A3, &[k1, k2]);
            self.derivative(tmp, t + C[1] * h, tau, k3);
            stage(tmp, &self.x, h, &A4, &[k1, k2, k3]);
            self.derivative(tmp, t + C[2] * h, tau, k4);
            stage(tmp, &self.x, h, &A5, &[k1, k2, k3, k4]);
            self.derivative(tmp, t + C[3] * h, tau, k5);
            stage(tmp, &self.x, h, &A6, &[k1, k2, k3, k4, k5]);
            self.derivative(tmp, t + C[4] * h, tau, k6);
            stage(xn, &self.x, h, &B, &[k1, k2, k3, k4, k5, k6]);
            self.derivative(xn, t + C[5] * h, tau, k7);
            // the error estimate h Σ e_j k_j against the tolerance, component by component (max norm); a
            // non-finite component refuses the step
            let mut err = 0f64;
            let mut finite = true;
            for i in 0..xn.len() {
                let e = h
                    * (E[0] * k1[i]
                        + E[2] * k3[i]
                        + E[3] * k4[i]
                        + E[4] * k5[i]
                        + E[5] * k6[i]
                        + E[6] * k7[i]);
                finite &= e.is_finite() && xn[i].is_finite();
                err = err.max((e / (tolerance * (1.0 + self.x[i].abs().max(xn[i].abs())))).abs());
            }
            if !finite {
                err = f64::INFINITY;
            }
            let factor = if err == 0.0 {
                5.0
            } else {
                (0.9 * err.powf(-0.2)).clamp(0.2, 5.0)
            };
            let forced = h <= shortest * (1.0 + 1e-9) && err > 1.0;
            if err <= 1.0 || forced {
                std::mem::swap(&mut self.x, xn);
                done = if last { self.dt } else { done + h };
                self.time = start + done;
                self.normalise_and_anchor();
                self.steps.accepted += 1;
                self.steps.forced += u64::from(forced);
                // a step cut short by the period's end says little about the next one: keep the longer proposal
                let proposal = h * factor;
                self.next_step = if last {
                    self.next_step.max(proposal)
                } else {
                    proposal
                };
            } else {
                // err > 1, so the factor is under 0.9: the step shrinks
                self.steps.rejected += 1;
                self.next_step = h * factor;
            }
        }
        self.time = start + self.dt;
        self.scratch = s;
    }

    /// Dormand–Prince's shortest step, as a fraction of the period.
    const SHORTEST_STEP: f64 = 1.0 / 256.0;

    /// The steps the integrator has taken since the plant was made.
    pub fn integrator_steps(&self) -> IntegratorSteps {
        self.steps
    }

    /// Joint angles and speeds of arm `i` from a state vector.
    fn joints(&self, x: &[f64], i: usize) -> ([f64; 3], [f64; 3]) {
        let g = 2.0 * self.robot.gear_ratio;
        let (th, w) = (&x[6 * i..6 * i + 6], &x[M + 6 * i..M + 6 * i + 6]);
        (
            [
                (th[0] - th[1]) / g,
                (th[2] - th[3]) / g,
                (th[4] - th[5]) / g,
            ],
            [(w[0] - w[1]) / g, (w[2] - w[3]) / g, (w[4] - w[5]) / g],
        )
    }

    /// The object's frame in state `x`, if the object is in.
    fn object_frame(&self, x: &[f64]) -> Option<ObjectFrame> {
        if !self.object_present {
            return None;
        }
        let l = Layout { m: M };
        let rotation = rotation(x, l.quat());
        Some(ObjectFrame {
            centre: v3(x, l.pos()),
            axis: rotation * Vector3::z(),
            rotation,
            velocity: v3(x, l.vel()),
            angular_velocity: v3(x, l.angvel()),
        })
    }

    /// The contact at tip `i` (at position p, velocity v), if the tip touches the object in `frame`.
    fn contact(
        &self,
        frame: Option<&ObjectFrame>,
        i: usize,
        p: Vector3<f64>,
        v: Vector3<f64>,
    ) -> Option<Contact> {
        let f = frame?;
        let ob = &self.params.object;
        let (c, rot, axis) = (f.centre, f.rotation, f.axis);
        let r = p - c;
        let along = r.dot(&axis);
        if along.abs() > ob.height / 2.0 {
            return None;
        }
        let perp = r - along * axis;
        let dist = perp.norm();
        let penetration = ob.radius + ob.pad_radius - dist;
        if penetration <= 0.0 || dist < 1e-9 {
            return None;
        }
        let n = perp / dist;
        let point = c + along * axis + ob.radius * n;
        let w = f.angular_velocity;
        let v_rel = v - (f.velocity + w.cross(&(point - c)));
        let normal =
            (ob.contact_stiffness * penetration - ob.contact_damping * v_rel.dot(&n)).max(0.0);
        let v_t = v_rel - v_rel.dot(&n) * n;
        let mut f_t = -ob.tangential_damping * v_t;
        if let Some(anchor) = self.anchors[i] {
            let e = p - (c + rot * anchor);
            f_t -= ob.tangential_stiffness * (e - e.dot(&n) * n);
        }
        let cap = ob.friction * normal;
        let mag = f_t.norm();
        if mag > cap {
            f_t *= cap / mag;
        }
        Some(Contact {
            force: normal * n + f_t,
            point,
            normal,
            direction: n,
            stretch: None,
        })
    }

    /// The hand's share λ ∈ [0, 1] of holding the object: 1 at insertion, 0 after the release (smoothstep).
    fn hand_share(&self, t: f64) -> f64 {
        match &self.hand {
            None => 0.0,
            Some(h) if h.release_s <= 0.0 => 0.0,
            Some(h) => {
                let u = ((t - h.inserted_at) / h.release_s).clamp(0.0, 1.0);
                1.0 - u * u * (3.0 - 2.0 * u)
            }
        }
    }

    fn derivative(&self, x: &[f64], t: f64, tau: &[f64; M], dx: &mut [f64]) {
        let l = Layout { m: M };
        let p = &self.params;
        let jm = p.motors.inertia;
        let g_ratio = 1.0 / (2.0 * self.robot.gear_ratio);
        dx[l.theta()].copy_from_slice(&x[l.omega()]);
        let mut object_force = Vector3::zeros();
        let mut object_torque = Vector3::zeros();
        let c = v3(x, l.pos());
        let frame = self.object_frame(x);
        let lanes_frame = frame
            .as_ref()
            .filter(|_| !self.groups.is_empty())
            .map(ObjectFrame::lanes);
        let two_gear = 2.0 * self.robot.gear_ratio;
        let (theta, omega) = (&x[l.theta()], &x[l.omega()]);
        for group in &self.groups {
            let motors = M + 6 * group.first..M + 6 * (group.first + LANES);
            let pushes = group.derivative(
                &p.motors,
                lanes_frame
                    .as_ref()
                    .map(|f| (&p.object, f, &self.anchors[..])),
                &self.operator,
                (theta, omega),
                tau,
                two_gear,
                (&mut dx[motors]).try_into().expect("a group's 24 motors"),
            );
            // in arm order, as the arms one at a time add them
            for (force, torque) in pushes.into_iter().flatten() {
                object_force -= force;
                object_torque -= torque;
            }
        }
        let grouped = self.groups.len() * LANES;
        for (i, (arm, facing)) in self.arms.iter().enumerate().skip(grouped) {
            let (q, qd) = self.joints(x, i);
            let pose = arm.pose(q);
            let jc = arm.tip_jacobian_cartesian_at(&pose, *facing);
            let tip = arm.tip_cartesian_at(&pose, *facing);
            let tip_v = jc * Vector3::from(qd);
            let mut f_tip = self.operator[i];
            if let Some(ct) = self.contact(frame.as_ref(), i, tip, tip_v) {
                f_tip += ct.force;
                object_force -= ct.force;
                object_torque -= (ct.point - c).cross(&ct.force);
            }
            let dynamics = arm.dynamics_at(&p.masses, &pose, qd);
            let a = Matrix3::identity() * (jm / 2.0) + dynamics.mass_matrix * (g_ratio * g_ratio);
            let link = jc.transpose() * f_tip - dynamics.velocity_product - dynamics.gravity;
            let mut rhs = Vector3::zeros();
            let mut sdd = [0.0; 3];
            for k in 0..3 {
                let (m1, m2) = (6 * i + 2 * k, 6 * i + 2 * k + 1);
                let (f1, f2) = (p.motors.friction(x[M + m1]), p.motors.friction(x[M + m2]));
                rhs[k] = (tau[m1] - tau[m2]) / 2.0 - (f1 - f2) / 2.0 + g_ratio * link[k];
                sdd[k] = ((tau[m1] + tau[m2]) / 2.0 - (f1 + f2) / 2.0) / (jm / 2.0);
            }
            let ddd = solve3(&a, &rhs).unwrap_or_else(Vector3::zeros);
            for k in 0..3 {
                let (m1, m2) = (6 * i + 2 * k, 6 * i + 2 * k + 1);
                dx[M + m1] = (sdd[k] + ddd[k]) / 2.0;
                dx[M + m2] = (sdd[k] - ddd[k]) / 2.0;
            }
        }
        let Some(frame) = frame else {
            dx[l.pos()..].fill(0.0);
            return;
        };
        let ob = &p.object;
        let (v, w, rot) = (frame.velocity, frame.angular_velocity, frame.rotation);
        let share = self.hand_share(t);
        object_force += Vector3::new(0.0, 0.0, -ob.mass * p.masses.gravity);
        if let Some(h) = &self.hand {
            object_force += share
                * (Vector3::new(0.0, 0.0, ob.mass * p.masses.gravity)
                    + ob.hand_stiffness * (h.position - c)
                    - ob.hand_damping * v);
            // The hand also keeps the object upright while it lets go.
            let (k_r, c_r) = (0.5, 0.02);
            object_torque += share * (-k_r * rot.scaled_axis() - c_r * w);
        }
        let (r2, h2) = (ob.radius * ob.radius, ob.height * ob.height);
        let i_body = Matrix3::from_diagonal(&Vector3::new(
            ob.mass * (3.0 * r2 + h2) / 12.0,
            ob.mass * (3.0 * r2 + h2) / 12.0,
            ob.mass * r2 / 2.0,
        ));
        let rm = rot.to_rotation_matrix();
        let i_world = rm.matrix() * i_body * rm.matrix().transpose();
        let wd = solve3(&i_world, &(object_torque - w.cross(&(i_world * w))))
            .unwrap_or_else(Vector3::zeros);
        let qd = 0.5 * Quaternion::from_parts(0.0, w) * rot.into_inner();
        dx[l.pos()..l.pos() + 3].copy_from_slice(v.as_slice());
        dx[l.vel()..l.vel() + 3].copy_from_slice((object_force / ob.mass).as_slice());
        dx[l.quat()..l.quat() + 4].copy_from_slice(&[qd.w, qd.i, qd.j, qd.k]);
        dx[l.angvel()..l.angvel() + 3].copy_from_slice(wd.as_slice());
    }

    /// After a substep: renormalise the quaternion and move the tangential anchors (stick, or slip at the
    /// Coulomb cap, or contact lost).
    fn normalise_and_anchor(&mut self) {
        if !self.object_present {
            return;
        }
        let l = Layout { m: M };
        let q = rotation(&self.x, l.quat());
        self.x[l.quat()..l.quat() + 4].copy_from_slice(&[q.w, q.i, q.j, q.k]);
        let ob = self.params.object;
        let c = v3(&self.x, l.pos());
        let mut tips = std::mem::take(&mut self.tips);
        self.tip_contacts(&mut tips);
        for (i, &(tip, contact)) in tips.iter().enumerate() {
            match contact {
                None => self.anchors[i] = None,
                Some(ct) => match self.anchors[i] {
                    None => self.anchors[i] = Some(q.inverse() * (tip - c)),
                    Some(anchor) => {
                        let (n, normal) = (ct.direction, ct.normal);
                        let e_t = ct.stretch.unwrap_or_else(|| {
                            let e = tip - (c + q * anchor);
                            e - e.dot(&n) * n
                        });
                        let spring = ob.tangential_stiffness * e_t.norm();
                        let cap = ob.friction * normal;
                        if spring > cap && spring > 0.0 {
                            let anchor_world = tip - e_t * (cap / spring);
                            self.anchors[i] = Some(q.inverse() * (anchor_world - c));
                        }
                    }
                },
            }
        }
        self.tips = tips;
    }

    /// Each tip and its contact in the current state, into `tips` (arm order): the grouped arms four at a time.
    fn tip_contacts(&self, tips: &mut Vec<(Vector3<f64>, Option<Contact>)>) {
        tips.clear();
        let l = Layout { m: M };
        let frame = self.object_frame(&self.x);
        let two_gear = 2.0 * self.robot.gear_ratio;
        if let Some(f) = frame.as_ref().filter(|_| !self.groups.is_empty()) {
            let lanes_frame = f.lanes();
            for group in &self.groups {
                group.contacts(
                    &self.params.object,
                    &lanes_frame,
                    &self.anchors,
                    (&self.x[l.theta()], &self.x[l.omega()]),
                    two_gear,
                    |tip, c| tips.push((tip, c)),
                );
            }
        }
        for (i, &(arm, facing)) in self.arms.iter().enumerate().skip(tips.len()) {
            let (q, qd) = self.joints(&self.x, i);
            let pose = arm.pose(q);
            let tip = arm.tip_cartesian_at(&pose, facing);
            let tip_v = arm.tip_velocity_cartesian_at(&pose, facing, qd);
            tips.push((tip, self.contact(frame.as_ref(), i, tip, tip_v)));
        }
    }

    fn update_contacts(&mut self) {
        let l = Layout { m: M };
        let mut tips = std::mem::take(&mut self.tips);
        self.tip_contacts(&mut tips);
        for (i, &(_, c)) in tips.iter().enumerate() {
            let (n, t) = match c {
                Some(ct) => (ct.normal, (ct.force - ct.normal * ct.direction).norm()),
                None => (0.0, 0.0),
            };
            self.truth.normal_force[i] = n;
            self.truth.tangential_force[i] = t;
        }
        self.tips = tips;
        if self.object_present {
            self.truth.object_position = Some(v3(&self.x, l.pos()));
            self.truth.object_axis = Some(rotation(&self.x, l.quat()) * Vector3::z());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::solve3;
    use nalgebra::{Matrix3, Vector3};

    /// solve3 gives nalgebra's LU solve bit for bit: on random matrices, on the plant's symmetric block form
    /// [a 0 0; 0 b c; 0 c d], with zeros, ties and swaps, and on singular ones.
    #[test]
    fn solve3_gives_nalgebras_bits() {
        let mut state = 0x1234_5678_9abc_def0_u64;
        let mut next = move || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        };
        let picks = [0.0, 1.0, -1.0, 0.5];
        for case in 0..200_000 {
            let mut a = Matrix3::from_fn(|_, _| next());
            match case % 4 {
                1 => {
                    a[(0, 1)] = 0.0;
                    a[(0, 2)] = 0.0;
                    a[(1, 0)] = 0.0;
                    a[(2, 0)] = 0.0;
                    a[(2, 1)] = a[(1, 2)];
                }
                2 => a
                    .iter_mut()
                    .for_each(|v| *v = picks[((*v + 1.0) * 2.0) as usize % 4]),
                3 => {
                    let r = a.row(0).into_owned();
                    a.set_row(2, &(r * 2.0));
                }
                _ => {}
            }
            let b = Vector3::new(next(), next(), next());
            let ours = solve3(&a, &b).map(|v| v.map(f64::to_bits));
            let theirs = a.lu().solve(&b).map(|v| v.map(f64::to_bits));
            assert_eq!(ours, theirs, "case {case}: {a} {b}");
        }
    }
}

/// The arm groups (crate::lanes) against the arms one at a time.
#[cfg(test)]
mod lanes_tests {
    use super::{Layout, Plant};
    use crate::params::{DEFAULT_PLANT_TOML, PlantParams};
    use nalgebra::Vector3;

    const M: usize = 72;

    fn plant() -> Plant<M> {
        plant_of(DEFAULT_PLANT_TOML)
    }

    fn plant_of(toml: &str) -> Plant<M> {
        let text = toml.replacen("arms = 3", "arms = 12", 1);
        let params = PlantParams::from_toml(&text, "12 arms").expect("the paper's plant");
        let mut p = Plant::<M>::new(params, 1e-4, 200.0);
        p.insert_object(0.05);
        p
    }

    /// A small deterministic stream in [-1, 1).
    fn stream(mut state: u64) -> impl FnMut() -> f64 {
        move || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        }
    }

    /// `(with the groups, one arm at a time)` derivatives of plant `p` at its state.
    fn both(p: &mut Plant<M>, tau: &[f64; M]) -> (Vec<f64>, Vec<f64>) {
        let n = p.x.len();
        let (mut grouped, mut single) = (vec![0.0; n], vec![0.0; n]);
        p.derivative(&p.x, p.time, tau, &mut grouped);
        let groups = std::mem::take(&mut p.groups);
        p.derivative(&p.x, p.time, tau, &mut single);
        p.groups = groups;
        (grouped, single)
    }

    /// The largest difference in `range`, relative to the largest magnitude of `b` there.
    fn relative(a: &[f64], b: &[f64], range: std::ops::Range<usize>) -> f64 {
        let scale = b[range.clone()].iter().fold(0f64, |m, v| m.max(v.abs()));
        let diff = a[range.clone()]
            .iter()
            .zip(&b[range])
            .fold(0f64, |m, (x, y)| m.max((x - y).abs()));
        diff / scale.max(f64::MIN_POSITIVE)
    }

    /// At states across every branch of the contact and the friction — tips touching and not, anchors set and
    /// not, sticking and slipping, motors spinning and at rest — each group's motor accelerations and the
    /// object's accelerations are the arms' one at a time within 1e-12 of their scale.
    #[test]
    fn arm_groups_give_the_derivative_of_the_arms_one_at_a_time() {
        let mut p = plant();
        let l = Layout { m: M };
        for _ in 0..50 {
            p.step(&[0.0; M]);
        }
        let (nominal_theta, nominal_omega) = (p.x[l.theta()].to_vec(), p.x[l.omega()].to_vec());
        let mut next = stream(0x5eed);
        let (mut touching, mut apart, mut anchored, mut slipping, mut resting) = (0, 0, 0, 0, 0);
        let mut worst = (0f64, 0f64);
        for case in 0..400 {
            // joint offsets of a few mrad move tips in and out of the object; speeds from rest to 200 rad/s
            for (i, th) in p.x[l.theta()].iter_mut().enumerate() {
                *th = nominal_theta[i] + 0.3 * next();
            }
            for (i, w) in p.x[M..2 * M].iter_mut().enumerate() {
                *w = match case % 3 {
                    0 => nominal_omega[i] + 5.0 * next(),
                    1 => 0.02 * next(),
                    _ => 3.0 * next(),
                };
            }
            for k in 0..3 {
                p.x[l.vel() + k] = 0.05 * next();
                p.x[l.angvel() + k] = 0.5 * next();
            }
            for a in p.anchors.iter_mut() {
                *a = (next() > -0.3)
                    .then(|| Vector3::new(0.05 * next(), 0.05 * next(), 0.02 * next()));
            }
            let tau: [f64; M] = std::array::from_fn(|_| 0.05 * next());
            let (grouped, single) = both(&mut p, &tau);
            worst.0 = worst.0.max(relative(&grouped, &single, l.omega()));
            worst.1 = worst.1.max(relative(&grouped, &single, l.pos()..l.len()));
            let frame = p.object_frame(&p.x);
            for (i, &(arm, facing)) in p.arms.iter().enumerate() {
                let (q, qd) = p.joints(&p.x, i);
                let pose = arm.pose(q);
                let tip = arm.tip_cartesian_at(&pose, facing);
                let v = arm.tip_velocity_cartesian_at(&pose, facing, qd);
                match p.contact(frame.as_ref(), i, tip, v) {
                    None => apart += 1,
                    Some(c) => {
                        touching += 1;
                        anchored += p.anchors[i].is_some() as usize;
                        let tangential = c.force - c.force.dot(&c.direction) * c.direction;
                        slipping += (tangential.norm()
                            >= 0.999_999 * p.params.object.friction * c.normal)
                            as usize;
                    }
                }
            }
            resting += p.x[M..2 * M].iter().filter(|w| w.abs() < 0.01).count();
        }
        assert!(
            touching > 500 && apart > 500 && anchored > 200 && slipping > 50 && resting > 500,
            "the states miss a branch: {touching} touching, {apart} apart, {anchored} anchored, {slipping} \
             slipping, {resting} motors at rest"
        );
        assert!(
            worst.0 <= 1e-12 && worst.1 <= 1e-12,
            "motor accelerations {:.2e}, object {:.2e} of their scale",
            worst.0,
            worst.1
        );
    }

    /// Over a second with the object held by the hand and every tip pushed into it (so the contacts stick and
    /// slip; 10 000 periods, the torques a deterministic wobble), the grouped plant follows the arms one at a
    /// time: rounding, not a different plant.
    #[test]
    fn arm_groups_follow_the_plant_of_the_arms_one_at_a_time() {
        // without gravity, so that the tips stay on the object for the whole second
        let weightless = DEFAULT_PLANT_TOML.replacen("gravity = 9.81", "gravity = 0.0", 1);
        let held = || {
            let mut p = plant_of(&weightless);
            p.insert_object(100.0);
            for (i, &(arm, _)) in p.arms.clone().iter().enumerate() {
                let inward = -Vector3::new(arm.azimuth.cos(), arm.azimuth.sin(), 0.0);
                p.set_operator_force(i, 3.0 * inward);
            }
            p
        };
        let (mut grouped, mut single) = (held(), held().one_arm_at_a_time());
        for k in 0..10_000 {
            let t = k as f64 * 1e-4;
            let tau: [f64; M] = std::array::from_fn(|i| 0.002 * (7.0 * t + i as f64).sin());
            grouped.step(&tau);
            single.step(&tau);
        }
        let l = Layout { m: M };
        let theta = relative(&grouped.x, &single.x, l.theta());
        let object = relative(&grouped.x, &single.x, l.pos()..l.pos() + 3);
        let touching = single
            .truth()
            .normal_force
            .iter()
            .filter(|n| **n > 0.0)
            .count();
        assert!(touching == 12, "only {touching} tips touch the object");
        assert!(
            theta <= 1e-12 && object <= 1e-12,
            "motor angles {theta:.2e}, object position {object:.2e} apart"
        );
    }
}

/// Dormand–Prince against RK4 in many small steps (the reference) and the paper's five.
#[cfg(test)]
mod integrator_tests {
    use super::{Layout, Plant};
    use crate::params::{DEFAULT_PLANT_TOML, PlantParams};

    const M: usize = 72;

    fn plant(integrator: &str, object: bool) -> Plant<M> {
        let text = DEFAULT_PLANT_TOML
            .replacen("arms = 3", "arms = 12", 1)
            .replacen("substeps = 5 ", integrator, 1);
        let params = PlantParams::from_toml(&text, integrator).expect("valid");
        let mut p = Plant::<M>::new(params, 1e-4, 200.0);
        if object {
            p.insert_object(0.02);
        }
        p
    }

    /// The state after `periods` under torques that change every period (a fixed stream), the steps taken.
    fn run(integrator: &str, object: bool, periods: usize) -> (Vec<f64>, super::IntegratorSteps) {
        let mut p = plant(integrator, object);
        let mut state = 0x1234_5678u64;
        for _ in 0..periods {
            let tau: [f64; M] = std::array::from_fn(|k| {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let u = ((state >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0;
                // the sum motors pushed apart, the arms held against gravity, and a little noise
                0.02 * u + if k % 2 == 0 { 0.01 } else { -0.01 }
            });
            p.step(&tau);
        }
        (p.x.clone(), p.integrator_steps())
    }

    /// Largest difference over `range`, relative to the reference's largest magnitude there.
    fn relative(a: &[f64], reference: &[f64], range: std::ops::Range<usize>) -> f64 {
        let scale = reference[range.clone()]
            .iter()
            .fold(0f64, |m, v| m.max(v.abs()));
        a[range.clone()]
            .iter()
            .zip(&reference[range])
            .fold(0f64, |m, (x, y)| m.max((x - y).abs()))
            / scale
    }

    /// Free arms (no object): one Dormand–Prince step a period, and the state of 100 RK4 steps a period to rounding.
    /// With the object, its contacts and their anchors: the anchors move after each step (stick or slip), so the
    /// trajectory depends on the steps taken, not only on the tolerance. 50 ms from the insertion, through the tips'
    /// first contact: RK4 in 5 steps measured 8.8e-9 (θ), 2.3e-7 (ω) and 2.4e-4 (object) of each part's scale from
    /// the reference, Dormand–Prince 4.6e-8, 1.2e-6 and 1.3e-3 at 1e-9, and no closer at 1e-13 (4.2e-8, 9.0e-7,
    /// 9.0e-4). The bounds hold those figures with room; docs/timing.md has what it does to the experiment.
    #[test]
    fn dopri5_follows_rk4_in_small_steps() {
        let l = Layout { m: M };
        let periods = 500;
        let (reference, _) = run("substeps = 100 ", false, periods);
        let (d5, steps) = run("method = \"dopri5\" ", false, periods);
        assert_eq!(
            (steps.accepted, steps.rejected, steps.forced),
            (periods as u64, 0, 0)
        );
        for r in [l.theta(), l.omega()] {
            let e = relative(&d5, &reference, r);
            assert!(e <= 1e-12, "free arms: {e:e} from the reference");
        }
        let (reference, _) = run("substeps = 100 ", true, periods);
        let (d5, steps) = run("method = \"dopri5\" ", true, periods);
        for (name, r, bound) in [
            ("θ", l.theta(), 2e-7),
            ("ω", l.omega(), 5e-6),
            ("the object", l.pos()..l.len(), 5e-3),
        ] {
            let e = relative(&d5, &reference, r);
            assert!(
                e <= bound,
                "with the object, {name}: {e:e} from the reference"
            );
        }
        assert!(
            steps.accepted <= periods as u64 * 11 / 10 && steps.rejected <= periods as u64 / 10,
            "{steps:?} over {periods} periods"
        );
    }
}
