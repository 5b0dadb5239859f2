//! The metrics contract of docs/control.md §8: per step window the Δ of every tip mode, the cross-coupling ratio (CCR), the
//! compliance ratio, the return, the hold error and the grasp force; and the run's totals. Field names are the
//! contract of `summary.json`.

use crate::in_process::{Record, RunOutput, RunSettings};
use crate::scenario::Scenario;
use fbc_contract::Law;
use fbc_model::Axis;
use serde::Serialize;
use std::collections::BTreeMap;
use supervisor::role::{Role, Step};

/// One step's metrics.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct StepMetrics {
    pub step: u32,
    pub t_start: f64,
    pub t_end: f64,
    /// The spring-coupled (SC) functions of the step.
    pub compliant: Vec<String>,
    /// max |x_f,k(t) − x_f,k(t_start)| per tip mode \[m\]; θ modes times the nominal tip radius.
    pub delta_m: BTreeMap<String, f64>,
    pub ccr: Option<f64>,
    pub compliance_ratio: Option<f64>,
    pub return_m: Option<f64>,
    pub hold_error_m: Option<f64>,
    pub grasp_force_mean_n: Option<f64>,
    pub grasp_force_min_n: Option<f64>,
    pub grasp_force_rfob_mean_n: Option<f64>,
    /// The peak operator force in the compliant mode's coordinate (eq. 4) \[N\].
    pub operator_peak_n: Option<f64>,
    /// The share of the step's telemetry records that reached the recorder (1 in process).
    pub records_kept: f64,
    /// The longest stretch of the step's window without a record \[s\] (the record interval in process), and
    /// where it began (the last record before it, or the window's start) \[s\].
    pub longest_hole_s: f64,
    pub longest_hole_from_s: f64,
}

/// The least share of a step's records its figures are taken from.
pub const MIN_RECORDS_KEPT: f64 = 0.9;

/// The longest stretch of a step without records that its figures survive \[s\]. Records lost one by one (as the
/// one-CPU runs at 48 arms lose them) leave a push's peak and a grip's mean as they were; a hole of a tenth of
/// a second can take a push's peak or the grip's minimum with it. A real-time run whose recorder was starved
/// (rt-launch `--arms 48 --cpus 0,1` on the 2-vCPU VM, 2026-12-24) had holes of 0.5–0.9 s in Step 1 and failed or
/// passed claims on what was left.
pub const MAX_RECORD_HOLE_S: f64 = 0.02;

/// Why a step's figures, and so its claims, are void.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum VoidReason {
    /// The drives were in their safe stop before the step's window ended: the robot was stopped, not controlled.
    #[serde(rename = "safe stop")]
    SafeStop,
    /// The recorder kept under [`MIN_RECORDS_KEPT`] of the step's records, or left a hole over
    /// [`MAX_RECORD_HOLE_S`]: the figures would be of what was left.
    #[serde(rename = "records lost")]
    RecordsLost,
}

impl std::fmt::Display for VoidReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            VoidReason::SafeStop => "safe stop",
            VoidReason::RecordsLost => "records lost",
        })
    }
}

impl StepMetrics {
    /// Why the step's figures are not the controller's, if they are not: the drives stopped (`safe_stop_s`) before
    /// its window ended, or too few of its records were kept.
    pub fn void_reason(&self, safe_stop_s: Option<f64>) -> Option<VoidReason> {
        void_reason(
            self.t_end,
            self.records_kept,
            self.longest_hole_s,
            safe_stop_s,
        )
    }
}

/// Why the figures of a step window ending at `t_end` are void, if they are: the paper's steps and the bilateral
/// system's alike.
pub(crate) fn void_reason(
    t_end: f64,
    records_kept: f64,
    longest_hole_s: f64,
    safe_stop_s: Option<f64>,
) -> Option<VoidReason> {
    if safe_stop_s.is_some_and(|t| t < t_end) {
        Some(VoidReason::SafeStop)
    } else if records_kept < MIN_RECORDS_KEPT || longest_hole_s > MAX_RECORD_HOLE_S {
        Some(VoidReason::RecordsLost)
    } else {
        None
    }
}

/// `summary.json`.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Summary {
    pub mode: String,
    pub dob: bool,
    pub rate_hz: f64,
    pub plan_period_s: f64,
    pub duration_s: f64,
    /// The whole run's wall time, start-up and shutdown included \[s\].
    pub wall_s: f64,
    /// Wall time while the simulated world ran \[s\] ([`crate::in_process::RunOutput::running_s`]).
    pub running_s: f64,
    pub ticks: u64,
    pub plans_built: u64,
    pub plans_refused: u64,
    /// The plans' form (docs/plans.md): `dense` or `factored`.
    pub plan_forms: Vec<String>,
    /// How long the supervisor took per plan \[µs\], p50, p99 and max.
    pub plan_build_us: Option<supervisor::soft_loop::Quantiles>,
    /// The cycle's arithmetic per tick \[µs\] (in process timed around the kernel's call, in real time rt-core's
    /// own), p50, p99 and max; `null` in lockstep.
    pub cycle_compute_us: Option<supervisor::soft_loop::Quantiles>,
    /// `null` in lockstep, which has no deadlines.
    pub deadline_misses: Option<u64>,
    pub rank_min: u32,
    pub cond_min: f64,
    pub cond_max: f64,
    pub min_motor_speed_rad_s: f64,
    pub role: String,
    pub plant: String,
    pub scenario: String,
    pub steps: Vec<StepMetrics>,
    pub exceptions: Vec<serde_json::Value>,
    /// From a limit crossed in the state stream to the first cycle that used the plan with it; `null` without
    /// engagements.
    pub exception_latency: Option<ExceptionLatency>,
    /// The real-time processes' own report (timing, misses, plans refused, what each was granted).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub realtime: Option<serde_json::Value>,
    /// The lockstep processes' report (and why it has no deadline figures).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lockstep: Option<serde_json::Value>,
    /// Simulated time of the first safe stop while the scenario ran; `null` when the drives never stopped.
    pub safe_stop_s: Option<f64>,
    /// Steps whose figures are void: their window reached into the safe stop, or their records were lost
    /// ([`StepMetrics::void_reason`]).
    pub void_steps: Vec<u32>,
    /// The claims, each with its target, the value measured and whether it holds: the paper's
    /// ([`crate::claims`]), or the bilateral system's ([`crate::bilateral::claims`]) for robots from URDF.
    pub claims: Vec<crate::claims::Claim>,
    /// The bilateral system's metrics ([`crate::bilateral`]); absent for the paper's arms.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bilateral: Option<crate::bilateral::BilateralSummary>,
}

/// When the minimum motor speed starts counting: after the first 0.2 s, in which the sum motors spin up and the
/// observers converge (docs/control.md §8, "Sum-motor speed").
pub const MIN_SPEED_FROM_S: f64 = 0.2;

/// Whether a tick at simulated time `t` counts for the minimum motor speed; one rule for every mode, so that a
/// tick on the boundary counts alike in all of them.
pub fn counts_for_min_speed(t: f64) -> bool {
    t >= MIN_SPEED_FROM_S - 1e-9
}

/// Whether a function's coordinate is a tip mode (no sum motors), and whether it involves an azimuth.
fn tip_mode(role: &Role, step: &Step, i: usize) -> Option<bool> {
    let row = &step.functions[i].coordinate;
    let mut angular = false;
    let machine = &role.machine;
    let used = |robot: usize, axis: Axis| {
        machine
            .coordinate_index(robot, axis)
            .is_some_and(|c| row[c] != 0.0)
    };
    for robot in 0..machine.robots() {
        if (0..3).any(|k| used(robot, Axis::Sum(k))) {
            return None;
        }
        angular |= used(robot, Axis::Theta);
    }
    Some(angular)
}

fn window(records: &[Record], t0: f64, t1: f64) -> impl Iterator<Item = &Record> {
    records
        .iter()
        .filter(move |r| r.t >= t0 - 1e-9 && r.t < t1 - 1e-9)
}

/// The share of the records due in [t0, t1) (one every `record_every` ticks) that `records` holds, at most 1.
pub(crate) fn records_kept(records: &[Record], t0: f64, t1: f64, settings: &RunSettings) -> f64 {
    let every = settings.record_every.max(1) as f64;
    let due = ((t1 - t0) * settings.rate_hz / every).round();
    if due < 1.0 {
        return 1.0;
    }
    (window(records, t0, t1).count() as f64 / due).min(1.0)
}

/// The longest stretch of [t0, t1) with no record in it, its ends included, and where it began \[s\]: the first
/// of the longest, if several are as long.
pub(crate) fn longest_hole(records: &[Record], t0: f64, t1: f64) -> (f64, f64) {
    let mut last = t0;
    let mut longest = (0.0f64, t0);
    for t in window(records, t0, t1).map(|r| r.t).chain([t1]) {
        if t - last > longest.0 {
            longest = (t - last, last);
        }
        last = t;
    }
    longest
}

/// max |x_i(t) − x_i(t_from)| over the records from `from` on, times `scale`.
fn max_delta(records: &[&Record], from: f64, i: usize, scale: f64) -> f64 {
    let mut it = records.iter().filter(|r| r.t >= from - 1e-9);
    let Some(first) = it.next() else { return 0.0 };
    let x0 = first.x_f[i];
    it.fold(0.0f64, |m, r| m.max((r.x_f[i] - x0).abs())) * scale
}

/// Computes the summary of a run.
pub fn summarise(
    role: &Role,
    scenario: &Scenario,
    settings: &RunSettings,
    out: &RunOutput,
    duration: f64,
    sources: [&str; 3],
) -> Summary {
    // the paper's grasp radius; 0 on robots from URDF, which have no grasp of the paper's kind
    let r0 = role
        .machine
        .arms()
        .map_or(0.0, |r| r.arm(0).tip(r.nominal_joints).d);
    let mut steps = Vec::new();
    // the paper's step metrics are the paper arms' (tip modes d, θ, z, the grasp); robots from URDF have their own
    let windows = if role.machine.arms().is_some() {
        scenario.step_windows()
    } else {
        Vec::new()
    };
    for (id, t0, t1) in windows {
        let t1 = t1.min(duration);
        if t1 <= t0 {
            continue;
        }
        let Ok(step) = role.step(id) else { continue };
        let owned: Vec<&Record> = window(&out.records, t0, t1)
            .filter(|r| r.step == id)
            .collect();
        let mut delta = BTreeMap::new();
        let (mut held, mut compliant, mut grasp) = (Vec::new(), Vec::new(), Vec::new());
        for (i, f) in step.functions.iter().enumerate() {
            let Some(angular) = tip_mode(role, step, i) else {
                continue;
            };
            let scale = if angular { r0 } else { 1.0 };
            delta.insert(f.name.clone(), max_delta(&owned, t0, i, scale));
            match f.law {
                Law::RigidCoupling => held.push((i, scale)),
                Law::SpringCoupling => compliant.push((i, scale)),
                Law::Grasp => grasp.push(i),
                _ => {}
            }
        }
        let max_of = |set: &[(usize, f64)]| {
            set.iter()
                .map(|&(i, _)| delta[&step.functions[i].name])
                .fold(0.0f64, f64::max)
        };
        let (ccr, compliance, ret, peak) = if compliant.is_empty() {
            (None, None, None, None)
        } else {
            let c = max_of(&compliant);
            let (ci, cs) = compliant[0];
            let f = &step.functions[ci];
            let peak = owned
                .iter()
                .map(|r| r.operator_f[ci].abs())
                .fold(0.0f64, f64::max);
            let spring = f.spring.unwrap_or(f.kp);
            let predicted = if spring > 0.0 {
                f.kf / spring * peak * cs
            } else {
                f64::NAN
            };
            let ret = match (owned.first(), owned.last()) {
                (Some(a), Some(b)) => Some((b.x_f[ci] - a.x_f[ci]).abs() * cs),
                _ => None,
            };
            (
                Some(max_of(&held) / c),
                Some(delta[&f.name] / predicted),
                ret,
                Some(peak),
            )
        };
        // hold error: from the onset of the first push in the window to the end
        let hold = if compliant.is_empty() && !held.is_empty() {
            let onset = scenario
                .pushes
                .iter()
                .filter(|p| p.start >= t0 && p.start < t1)
                .map(|p| p.start)
                .fold(f64::INFINITY, f64::min);
            onset.is_finite().then(|| {
                held.iter()
                    .map(|&(i, s)| max_delta(&owned, onset, i, s))
                    .fold(0.0, f64::max)
            })
        } else {
            None
        };
        let (gmean, gmin, grfob) = if !grasp.is_empty() {
            let half = 0.5 * (t0 + t1);
            let total = |r: &Record| r.normal.iter().sum::<f64>();
            let second: Vec<&Record> = owned.iter().copied().filter(|r| r.t >= half).collect();
            let mean = second.iter().map(|r| total(r)).sum::<f64>() / second.len().max(1) as f64;
            let min = owned
                .iter()
                .filter(|r| r.t >= t0 + 0.5)
                .map(|r| total(r))
                .fold(f64::INFINITY, f64::min);
            let rfob =
                second.iter().map(|r| r.f_f[grasp[0]]).sum::<f64>() / second.len().max(1) as f64;
            (Some(mean), min.is_finite().then_some(min), Some(rfob))
        } else {
            (None, None, None)
        };
        let hole = longest_hole(&out.records, t0, t1);
        steps.push(StepMetrics {
            step: id,
            t_start: t0,
            t_end: t1,
            compliant: compliant
                .iter()
                .map(|&(i, _)| step.functions[i].name.clone())
                .collect(),
            delta_m: delta,
            ccr,
            compliance_ratio: compliance,
            return_m: ret,
            hold_error_m: hold,
            grasp_force_mean_n: gmean,
            grasp_force_min_n: gmin,
            grasp_force_rfob_mean_n: grfob,
            operator_peak_n: peak,
            records_kept: records_kept(&out.records, t0, t1, settings),
            longest_hole_s: hole.0,
            longest_hole_from_s: hole.1,
        });
    }
    let safe_stop_s = out.safe_stop_s.filter(|&t| t < duration);
    let void_steps = steps
        .iter()
        .filter(|s| s.void_reason(safe_stop_s).is_some())
        .map(|s| s.step)
        .collect();
    let mut summary = Summary {
        mode: out.mode.clone(),
        dob: settings.dob,
        rate_hz: settings.rate_hz,
        plan_period_s: settings.plan_period_s,
        duration_s: duration,
        wall_s: out.wall_s,
        running_s: out.running_s,
        ticks: out.ticks,
        plans_built: out.plans.plans_built,
        plans_refused: out.plans.plans_refused,
        plan_forms: out.plan_forms.clone(),
        plan_build_us: out.plan_build_us,
        cycle_compute_us: out.cycle_compute_us,
        deadline_misses: out.deadline_misses,
        rank_min: out.plans.rank_min,
        cond_min: out.plans.condition_min,
        cond_max: out.plans.condition_max,
        min_motor_speed_rad_s: out.min_motor_speed,
        role: sources[0].to_string(),
        plant: sources[1].to_string(),
        scenario: sources[2].to_string(),
        steps,
        exceptions: out
            .exceptions
            .iter()
            .filter_map(|e| serde_json::to_value(e).ok())
            .collect(),
        exception_latency: exception_latency(
            &out.limit_latency_ticks,
            settings.rate_hz,
            settings.plan_period_s,
        ),
        realtime: out.realtime.clone(),
        lockstep: out.lockstep.clone(),
        safe_stop_s,
        void_steps,
        claims: Vec::new(),
        bilateral: None,
    };
    if role.machine.arms().is_some() {
        summary.claims = crate::claims::claims(role, &summary, safe_stop_s);
    }
    summary
}

/// Adds the bilateral system's metrics and claims to `summary` for a run of two robots from URDF ([`crate::bilateral`]);
/// `walls` are the plant's (normal, stiffness). Nothing for the paper's arms.
pub fn add_bilateral(
    summary: &mut Summary,
    role: &Role,
    scenario: &Scenario,
    settings: &RunSettings,
    out: &RunOutput,
    walls: &[(nalgebra::Vector3<f64>, f64)],
) {
    let Some(b) = crate::bilateral::summarise(
        role,
        scenario,
        settings,
        &out.records,
        summary.duration_s,
        walls,
    ) else {
        return;
    };
    summary.void_steps = b
        .steps
        .iter()
        .filter(|s| s.void_reason(summary.safe_stop_s).is_some())
        .map(|s| s.step)
        .collect();
    summary.claims = crate::bilateral::claims(&b, summary.safe_stop_s);
    summary.bilateral = Some(b);
}

/// Measures, per engagement, the time from the first state beyond a limit's bound to the first cycle that runs a
/// plan with that limit substituted in (the issue's "limit crossed in the state stream → first rt-core cycle that
/// uses the new plan"). Fed every tick in tick order: the state's angles and speeds and the mask of limits in the
/// plan the cycle on that state used.
#[derive(Debug, Clone)]
pub struct LimitLatency {
    machine: fbc_model::Machine,
    limits: Vec<supervisor::limit::Limit>,
    pending: Vec<Option<u64>>,
    /// The mask of limits in force at the last tick.
    active: u64,
    /// Ticks from crossing to use, one per engagement.
    pub latencies: Vec<u64>,
}

impl LimitLatency {
    pub fn new(role: &Role) -> LimitLatency {
        LimitLatency {
            machine: role.machine.clone(),
            limits: role.limits.clone(),
            pending: vec![None; role.limits.len()],
            active: 0,
            latencies: Vec::new(),
        }
    }

    /// Takes in tick `tick`: its state and the limits in force in the cycle on it. A limit that engages on the
    /// very state that crossed (the supervisor's period fell on it) counts 0.
    pub fn observe(&mut self, tick: u64, theta: &[f64], omega: &[f64], active_limits: u64) {
        for (l, limit) in self.limits.iter().enumerate() {
            let bit = 1u64 << l;
            if active_limits & bit != 0 {
                let k0 = self.pending[l].take();
                if self.active & bit == 0 {
                    self.latencies.push(tick.saturating_sub(k0.unwrap_or(tick)));
                }
            } else if limit
                .crossed(limit.watched(&self.machine, theta, omega))
                .is_some()
            {
                self.pending[l].get_or_insert(tick);
            } else {
                // back inside before anything was done: too brief to act on
                self.pending[l] = None;
            }
        }
        self.active = active_limits;
    }
}

/// The crossing-to-use latency over a run.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ExceptionLatency {
    pub engagements: usize,
    pub p50_s: f64,
    pub max_s: f64,
    /// The worst, in soft-loop periods (the target is at most 2).
    pub max_plan_periods: f64,
}

/// Summarises latencies measured in ticks at `rate_hz` against the soft-loop period.
pub fn exception_latency(
    ticks: &[u64],
    rate_hz: f64,
    plan_period_s: f64,
) -> Option<ExceptionLatency> {
    if ticks.is_empty() {
        return None;
    }
    let mut v = ticks.to_vec();
    v.sort_unstable();
    let ts = 1.0 / rate_hz;
    let max_s = *v.last().unwrap_or(&0) as f64 * ts;
    Some(ExceptionLatency {
        engagements: v.len(),
        p50_s: v[v.len() / 2] as f64 * ts,
        max_s,
        max_plan_periods: max_s / plan_period_s,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(t: f64) -> Record {
        Record {
            t,
            step: 1,
            plan_version: 0,
            x_f: Vec::new(),
            f_f: Vec::new(),
            operator_f: Vec::new(),
            u_f: Vec::new(),
            tau: Vec::new(),
            omega: Vec::new(),
            normal: Vec::new(),
            tips: Default::default(),
            limits: Vec::new(),
            active_limits: 0,
        }
    }

    #[test]
    fn records_kept_counts_the_records_due_in_the_window() {
        let settings = RunSettings::default();
        let every = settings.record_every as f64 / settings.rate_hz;
        let all: Vec<Record> = (0..13_000).map(|k| at(k as f64 * every)).collect();
        assert_eq!(records_kept(&all, 1.0, 4.0, &settings), 1.0);
        // a hole of 0.5 s in [1, 4): 5/6 of the window kept
        let holed: Vec<Record> = all
            .iter()
            .filter(|r| !(2.0..2.5).contains(&r.t))
            .cloned()
            .collect();
        let kept = records_kept(&holed, 1.0, 4.0, &settings);
        assert!((kept - 2.5 / 3.0).abs() < 1e-3, "{kept}");
        assert_eq!(records_kept(&[], 1.0, 4.0, &settings), 0.0);
        assert!((longest_hole(&all, 1.0, 4.0).0 - every).abs() < 1e-9);
        let (hole, from) = longest_hole(&holed, 1.0, 4.0);
        assert!((hole - (0.5 + every)).abs() < 1e-9);
        // from the last record before the hole
        assert!((from - (2.0 - every)).abs() < 1e-9, "{from}");
        // records lost one by one leave no hole longer than two intervals
        let sparse: Vec<Record> = all.iter().step_by(2).cloned().collect();
        assert!((longest_hole(&sparse, 1.0, 4.0).0 - 2.0 * every).abs() < 1e-9);
        assert_eq!(longest_hole(&[], 1.0, 4.0), (3.0, 1.0));
        // a hole at the window's end runs to it
        let early: Vec<Record> = all.iter().filter(|r| r.t < 1.5).cloned().collect();
        let (hole, from) = longest_hole(&early, 1.0, 4.0);
        assert!(
            (hole + from - 4.0).abs() < 1e-9 && from < 1.5,
            "{hole} from {from}"
        );
    }
}
