//! The identification's excitation (docs/calibration.md, "The excitation"): the role's first step with every
//! force-controlled law replaced by rigid coupling (nothing leans on the uncalibrated RFOB), its references
//! moved by slow sines that take the tips through poses — gravity's regressors — and its sum-motor speeds by
//! faster ones that accelerate the rotors — the inertia's — over a range of speeds that separates Coulomb from
//! viscous friction. The sines are smoothed in and out by a raised-cosine window.
//!
//! Every sine has its own frequency, so that no two regressors move alike. The amplitudes are checked against
//! the role's limits before anything runs: the reference trajectory is followed through the arms' inverse
//! kinematics, and the whole excitation is scaled down until every limit's watched value (a position limit's
//! stopping point) stays inside its bound by twice its hysteresis. The soft loop's limits stay armed while it runs.

use crate::role::{Function, Role, Step};
use fbc_contract::Law;
use fbc_model::{ARM_COORDINATES, ArmAxis, arm_coordinate_index};
use nalgebra::{Matrix3, Vector3};
use serde::Serialize;

/// What the excitation does, before the limits scale it.
#[derive(Debug, Clone, PartialEq)]
pub struct ExcitationSettings {
    /// Length of the run \[s\]: a settling time, the window's ramps, and the excitation at full amplitude.
    pub duration_s: f64,
    /// From the start to the window's first rise \[s\]: the observers converge.
    pub settle_s: f64,
    /// Each of the window's two ramps \[s\].
    pub ramp_s: f64,
    /// Amplitude of each tip's d and z \[m\].
    pub tip_amplitude_m: f64,
    /// Amplitude of each tip's azimuth \[rad\].
    pub azimuth_amplitude_rad: f64,
    /// Amplitude of each sum motor's speed, as a fraction of its VC reference.
    pub speed_fraction: f64,
}

impl Default for ExcitationSettings {
    fn default() -> Self {
        ExcitationSettings {
            duration_s: 12.0,
            settle_s: 0.5,
            ramp_s: 1.0,
            tip_amplitude_m: 0.015,
            azimuth_amplitude_rad: 0.1,
            speed_fraction: 0.4,
        }
    }
}

/// Why the role cannot be excited.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ExcitationError {
    #[error("{0}")]
    Settings(String),
    #[error("step {step}, function \"{function}\": {problem}")]
    Function {
        step: u32,
        function: String,
        problem: String,
    },
    #[error(
        "the role's limits leave no room to excite: at 1/{scale_down:.0} of its amplitudes limit \"{limit}\" is \
         still within {margin} {unit} of its bound; loosen the limit or identify with a role that has room"
    )]
    NoRoom {
        limit: String,
        margin: f64,
        unit: &'static str,
        scale_down: f64,
    },
    #[error(
        "the inverse kinematics of arm {arm} did not converge at t = {t:.2} s: the excitation leaves the workspace"
    )]
    Workspace { arm: usize, t: f64 },
}

/// One sine of one arm coordinate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Wave {
    /// Index in x_a.
    pub coordinate: usize,
    pub amplitude: f64,
    pub frequency_hz: f64,
    pub phase_rad: f64,
}

/// The excitation, ready to run: the step it runs in and the sines of the arm coordinates.
#[derive(Debug, Clone, PartialEq)]
pub struct Excitation {
    pub step: Step,
    pub settings: ExcitationSettings,
    pub waves: Vec<Wave>,
    /// The factor the limits scaled the settings' amplitudes by (1: not scaled).
    pub scale: f64,
    /// The smallest margin to any limit's bound along the checked trajectory, in that limit's unit, and its name.
    pub closest_limit: Option<(String, f64)>,
    /// Per function row: its coordinate over x_a.
    rows: Vec<Vec<f64>>,
}

/// The window: 0 until `settle`, a raised cosine up over `ramp`, 1, and down over `ramp` to the end. With its
/// derivative.
fn window(s: &ExcitationSettings, t: f64) -> (f64, f64) {
    let (a, r, end) = (s.settle_s, s.ramp_s, s.duration_s);
    let up = |u: f64| {
        let u = u.clamp(0.0, 1.0);
        (
            0.5 - 0.5 * (std::f64::consts::PI * u).cos(),
            0.5 * std::f64::consts::PI * (std::f64::consts::PI * u).sin(),
        )
    };
    if t <= a || t >= end {
        (0.0, 0.0)
    } else if t < a + r {
        let (w, dw) = up((t - a) / r);
        (w, dw / r)
    } else if t > end - r {
        let (w, dw) = up((end - t) / r);
        (w, -dw / r)
    } else {
        (1.0, 0.0)
    }
}

impl Excitation {
    /// The excitation of `role`: the role with the identification step added (its id one above the role's
    /// highest), and the excitation that runs in it, checked against the role's limits.
    pub fn for_role(
        role: &Role,
        settings: &ExcitationSettings,
    ) -> Result<(Role, Excitation), ExcitationError> {
        let s = settings;
        let ok = |v: f64, lo: f64| v.is_finite() && v >= lo;
        if !(ok(s.settle_s, 0.0)
            && ok(s.ramp_s, 0.0)
            && ok(s.tip_amplitude_m, 0.0)
            && ok(s.azimuth_amplitude_rad, 0.0)
            && ok(s.speed_fraction, 0.0)
            && s.speed_fraction < 1.0
            && s.duration_s.is_finite()
            && s.duration_s > s.settle_s + 2.0 * s.ramp_s)
        {
            return Err(ExcitationError::Settings(format!(
                "duration {} s must exceed the settling {} s and both ramps ({} s each); amplitudes must be \
                 finite and >= 0, the speed fraction below 1",
                s.duration_s, s.settle_s, s.ramp_s
            )));
        }
        let first = role
            .steps
            .first()
            .ok_or_else(|| ExcitationError::Settings("the role has no step".into()))?;
        let step = identification_step(role, first)?;
        let mut role = role.clone();
        role.steps.push(step.clone());
        let rows: Vec<Vec<f64>> = (0..step.function_matrix.nrows())
            .map(|i| step.function_matrix.row(i).iter().copied().collect())
            .collect();
        let arms = role
            .paper_arms("the identification's excitation")
            .map_err(ExcitationError::Settings)?
            .arms;
        let mut waves = Vec::new();
        // frequencies cycle through nine values, so that many arms do not reach fast sines
        let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
        for arm in 0..arms {
            for (q, (axis, amp)) in [
                (ArmAxis::D, s.tip_amplitude_m),
                (ArmAxis::Theta, s.azimuth_amplitude_rad),
                (ArmAxis::Z, s.tip_amplitude_m),
            ]
            .into_iter()
            .enumerate()
            {
                let k = (3 * arm + q) % 9;
                waves.push(Wave {
                    coordinate: arm_coordinate_index(arm, axis),
                    amplitude: amp,
                    frequency_hz: 0.4 + 0.12 * k as f64,
                    phase_rad: golden * (3 * arm + q) as f64,
                });
            }
            for j in 0..3 {
                let c = arm_coordinate_index(arm, ArmAxis::Sum(j));
                let base = sum_speed(&step, &rows, c)?;
                let k = (3 * arm + j) % 9;
                waves.push(Wave {
                    coordinate: c,
                    amplitude: s.speed_fraction * base.abs(),
                    frequency_hz: 0.9 + 0.21 * k as f64,
                    phase_rad: golden * (7 * arm + j + 1) as f64,
                });
            }
        }
        let mut ex = Excitation {
            step,
            settings: s.clone(),
            waves,
            scale: 1.0,
            closest_limit: None,
            rows,
        };
        ex.fit_to_limits(&role)?;
        Ok((role, ex))
    }

    /// The step's id.
    pub fn step_id(&self) -> u32 {
        self.step.id
    }

    /// The arm coordinates' offsets and rates from the start at time `t`, into `dx` and `dv` (length M).
    fn arm_offsets(&self, t: f64, dx: &mut [f64], dv: &mut [f64]) {
        dx.fill(0.0);
        dv.fill(0.0);
        let (w, dw) = window(&self.settings, t);
        for wave in &self.waves {
            let om = std::f64::consts::TAU * wave.frequency_hz;
            let (sn, cs) = (om * t + wave.phase_rad).sin_cos();
            let a = wave.amplitude * self.scale;
            dx[wave.coordinate] += a * w * sn;
            dv[wave.coordinate] += a * (dw * sn + w * om * cs);
        }
    }

    /// Per function row at time `t`: the offset of its position reference from where it was latched, and of its
    /// speed reference from the law's own (VC's ω_ref, 0 for the others).
    pub fn reference_offsets(&self, t: f64, x_offset: &mut [f64], v_offset: &mut [f64]) {
        let m = self.rows.len();
        let mut dx = vec![0.0; m];
        let mut dv = vec![0.0; m];
        self.arm_offsets(t, &mut dx, &mut dv);
        for (i, row) in self.rows.iter().enumerate() {
            let f = &self.step.functions[i];
            let dot = |v: &[f64]| row.iter().zip(v).map(|(a, b)| a * b).sum::<f64>();
            if f.law == Law::VelocityControl {
                x_offset[i] = 0.0;
                v_offset[i] = dot(&dv);
            } else {
                x_offset[i] = dot(&dx);
                v_offset[i] = dot(&dv);
            }
        }
    }

    /// A description for the recording's header and the report.
    pub fn describe(&self) -> serde_json::Value {
        let s = &self.settings;
        serde_json::json!({
            "step": self.step.id,
            "duration_s": s.duration_s,
            "settle_s": s.settle_s,
            "ramp_s": s.ramp_s,
            "tip_amplitude_m": s.tip_amplitude_m * self.scale,
            "azimuth_amplitude_rad": s.azimuth_amplitude_rad * self.scale,
            "speed_fraction": s.speed_fraction * self.scale,
            "scaled_by_limits": self.scale,
            "closest_limit": self.closest_limit.as_ref().map(|(n, m)| serde_json::json!({"limit": n, "margin": m})),
            "waves": self.waves,
        })
    }

    /// Scales the amplitudes down until the reference trajectory keeps every limit inside its bound by twice its
    /// hysteresis.
    fn fit_to_limits(&mut self, role: &Role) -> Result<(), ExcitationError> {
        if role.limits.is_empty() {
            return Ok(());
        }
        for attempt in 0..12 {
            match self.worst_margin(role)? {
                None => return Ok(()),
                Some((name, margin, need, unit)) => {
                    if margin >= need {
                        self.closest_limit = Some((name, margin));
                        return Ok(());
                    }
                    if attempt == 11 {
                        return Err(ExcitationError::NoRoom {
                            limit: name,
                            margin: need,
                            unit,
                            scale_down: 1.0 / self.scale,
                        });
                    }
                    self.scale *= 0.75;
                }
            }
        }
        Ok(())
    }

    /// Along the reference trajectory sampled every 10 ms: the limit closest to its bound (relative to the margin
    /// it needs), its margin, the margin it needs and its unit.
    fn worst_margin(
        &self,
        role: &Role,
    ) -> Result<Option<(String, f64, f64, &'static str)>, ExcitationError> {
        let robot = role
            .paper_arms("the identification's excitation")
            .map_err(ExcitationError::Settings)?;
        let m = robot.motors();
        let arms = robot.arms;
        let theta0 = robot.nominal_motor_angles();
        let xa0 = robot.arm_coordinates(&theta0);
        let sum_base: Vec<f64> = (0..m)
            .map(|c| {
                if c % ARM_COORDINATES < 3 {
                    sum_speed(&self.step, &self.rows, c).unwrap_or(0.0)
                } else {
                    0.0
                }
            })
            .collect();
        let mut q: Vec<[f64; 3]> = (0..arms).map(|_| robot.nominal_joints).collect();
        let (mut dx, mut dv) = (vec![0.0; m], vec![0.0; m]);
        let mut theta = vec![0.0; m];
        let mut omega = vec![0.0; m];
        let mut worst: Option<(String, f64, f64, &'static str)> = None;
        let steps = (self.settings.duration_s / 0.01).ceil() as usize;
        let g2n = 2.0 * robot.gear_ratio;
        for n in 0..=steps {
            let t = n as f64 * 0.01;
            self.arm_offsets(t, &mut dx, &mut dv);
            for arm in 0..arms {
                let a = robot.arm(arm);
                let idx = |axis| arm_coordinate_index(arm, axis);
                let target = Vector3::new(
                    xa0[idx(ArmAxis::D)] + dx[idx(ArmAxis::D)],
                    xa0[idx(ArmAxis::Theta)] + dx[idx(ArmAxis::Theta)],
                    xa0[idx(ArmAxis::Z)] + dx[idx(ArmAxis::Z)],
                );
                let mut qa = q[arm];
                let mut converged = false;
                for _ in 0..20 {
                    let tip = Vector3::from(a.tip(qa).to_array());
                    let e = target - tip;
                    if e.norm() < 1e-12 {
                        converged = true;
                        break;
                    }
                    let Some(inv) = a.jacobian(qa).try_inverse() else {
                        break;
                    };
                    let step = inv * e;
                    for k in 0..3 {
                        qa[k] += step[k];
                    }
                }
                if !converged {
                    return Err(ExcitationError::Workspace { arm, t });
                }
                q[arm] = qa;
                let jac: Matrix3<f64> = a.jacobian(qa);
                let rate = Vector3::new(
                    dv[idx(ArmAxis::D)],
                    dv[idx(ArmAxis::Theta)],
                    dv[idx(ArmAxis::Z)],
                );
                let qd = jac.try_inverse().map_or(Vector3::zeros(), |inv| inv * rate);
                for k in 0..3 {
                    let s_dot = sum_base[idx(ArmAxis::Sum(k))] + dv[idx(ArmAxis::Sum(k))];
                    let d = g2n * qa[k];
                    theta[6 * arm + 2 * k] = 0.5 * d;
                    theta[6 * arm + 2 * k + 1] = -0.5 * d;
                    omega[6 * arm + 2 * k] = 0.5 * (s_dot + g2n * qd[k]);
                    omega[6 * arm + 2 * k + 1] = 0.5 * (s_dot - g2n * qd[k]);
                }
            }
            for l in &role.limits {
                let w = l.watched(&role.machine, &theta, &omega);
                let inside = match l.bound {
                    crate::limit::Bound::Upper(x) => x - w,
                    crate::limit::Bound::Lower(x) => w - x,
                    crate::limit::Bound::Magnitude(v) => v - w.abs(),
                };
                let need = 2.0 * l.hysteresis;
                let worse = worst
                    .as_ref()
                    .is_none_or(|(_, margin, need_w, _)| inside / need < margin / need_w);
                if worse {
                    worst = Some((l.name.clone(), inside, need, l.variable.unit()));
                }
            }
        }
        Ok(worst)
    }
}

/// The VC reference of sum coordinate `c`: the VC row that is that coordinate alone.
fn sum_speed(step: &Step, rows: &[Vec<f64>], c: usize) -> Result<f64, ExcitationError> {
    for (i, row) in rows.iter().enumerate() {
        let f = &step.functions[i];
        if f.law == Law::VelocityControl && row[c] != 0.0 {
            return Ok(f.v_ref / row[c]);
        }
    }
    Err(ExcitationError::Settings(format!(
        "step {}: no VC function drives sum coordinate {c}: the excitation needs one per sum motor",
        step.id
    )))
}

/// `first` with SC and GR made RC (the RC gain of the step, or of the role's first RC function), for the
/// excitation: position laws only, so nothing depends on the RFOB before it is calibrated.
fn identification_step(role: &Role, first: &Step) -> Result<Step, ExcitationError> {
    let rc = first
        .functions
        .iter()
        .chain(role.steps.iter().flat_map(|s| s.functions.iter()))
        .find(|f| f.law == Law::RigidCoupling)
        .map(|f| (f.kp, f.kv))
        .ok_or_else(|| {
            ExcitationError::Settings("the role has no RC function to take gains from".into())
        })?;
    let m = first.functions.len();
    let mut functions = Vec::with_capacity(m);
    for (i, f) in first.functions.iter().enumerate() {
        let row: Vec<f64> = first.function_matrix.row(i).iter().copied().collect();
        let sums = (0..m).any(|c| c % ARM_COORDINATES < 3 && row[c] != 0.0);
        let tips = (0..m).any(|c| c % ARM_COORDINATES >= 3 && row[c] != 0.0);
        let problem = match f.law {
            Law::VelocityControl if tips => Some("a VC function may involve sum motors only"),
            Law::VelocityControl if row.iter().filter(|&&v| v != 0.0).count() != 1 => {
                Some("a VC function must drive one sum motor")
            }
            Law::VelocityControl => None,
            _ if sums => Some("a position function may involve tip coordinates only"),
            _ => None,
        };
        if let Some(problem) = problem {
            return Err(ExcitationError::Function {
                step: first.id,
                function: f.name.clone(),
                problem: format!("{problem} for the excitation"),
            });
        }
        let mut g: Function = f.clone();
        if matches!(f.law, Law::SpringCoupling | Law::Grasp) {
            g.law = Law::RigidCoupling;
            g.kp = rc.0;
            g.kv = rc.1;
            g.kf = 0.0;
            g.spring = None;
            g.grasp = None;
            g.reference = None;
        }
        functions.push(g);
    }
    Ok(Step {
        id: role.steps.iter().map(|s| s.id).max().unwrap_or(0) + 1,
        name: "Identification: the excitation, hand empty, position laws only".into(),
        functions,
        function_matrix: first.function_matrix.clone(),
        nominal: first.nominal,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_window_rises_holds_and_falls_smoothly() {
        let s = ExcitationSettings::default();
        assert_eq!(window(&s, 0.2), (0.0, 0.0));
        assert_eq!(window(&s, 5.0), (1.0, 0.0));
        assert_eq!(window(&s, s.duration_s), (0.0, 0.0));
        let (w, dw) = window(&s, s.settle_s + 0.5 * s.ramp_s);
        assert!((w - 0.5).abs() < 1e-12 && dw > 0.0);
        // the derivative is the window's slope
        let t = s.duration_s - 0.3;
        let h = 1e-6;
        let fd = (window(&s, t + h).0 - window(&s, t - h).0) / (2.0 * h);
        assert!((fd - window(&s, t).1).abs() < 1e-6);
    }

    #[test]
    fn the_paper_role_is_excited_inside_its_limits() {
        let role = Role::paper();
        let (with, ex) = Excitation::for_role(&role, &ExcitationSettings::default()).unwrap();
        assert_eq!(with.steps.len(), role.steps.len() + 1);
        assert_eq!(ex.step_id(), 5);
        assert!(
            ex.step
                .functions
                .iter()
                .all(|f| matches!(f.law, Law::RigidCoupling | Law::VelocityControl))
        );
        let (name, margin) = ex.closest_limit.clone().unwrap();
        let l = with.limit(&name).unwrap().1;
        assert!(margin >= 2.0 * l.hysteresis, "{name}: {margin}");
        // references are continuous at the window's edges and the speed offsets are the position offsets' rates
        let m = role.motors();
        let (mut x0, mut v0, mut x1, mut v1) =
            (vec![0.0; m], vec![0.0; m], vec![0.0; m], vec![0.0; m]);
        ex.reference_offsets(0.0, &mut x0, &mut v0);
        assert!(x0.iter().chain(&v0).all(|&v| v == 0.0));
        let (t, h) = (4.0, 1e-6);
        ex.reference_offsets(t - h, &mut x0, &mut v0);
        ex.reference_offsets(t + h, &mut x1, &mut v1);
        let mut mid_x = vec![0.0; m];
        let mut mid_v = vec![0.0; m];
        ex.reference_offsets(t, &mut mid_x, &mut mid_v);
        for i in 0..m {
            if ex.step.functions[i].law != Law::VelocityControl {
                let fd = (x1[i] - x0[i]) / (2.0 * h);
                assert!(
                    (fd - mid_v[i]).abs() < 1e-6,
                    "row {i}: {fd} vs {}",
                    mid_v[i]
                );
            }
        }
    }
}
