//! The bilateral system's metrics (docs/robots.md, "The bilateral system"), in the manner of bilateral-control
//! papers: how well the slave's tip follows the master's, how well the operator's force and the environment's
//! balance (the law of action and reaction f_M + f_S = 0), and the stiffness the operator feels in contact beside
//! the wall's own.
//!
//! The machine has two robots from URDF: the first the master M, which the operator holds, the second the slave S,
//! which meets the walls. Per step window of the scenario, from the records:
//! - the position error |(x_M − x_S) − (x_M − x_S)(t_start)| (the offset of the bases latched at activation, as RC
//!   latches it), RMS and max, in free motion (no force from a wall) and in contact;
//! - the action–reaction error |f_M + f_S|, f_M the operator's force on M's tip and f_S the wall's on S's, RMS over
//!   the contact, as a percentage of the contact's peak |f_S|;
//! - the felt stiffness: the slope of the operator's force along the wall's normal against M's displacement along
//!   it, by least squares over the contact.
//!
//! A step is *bilateral* when one of its force-controlled (GR) functions involves both robots — the common modes
//! of the action–reaction law — and *unilateral* otherwise.

use crate::claims::Claim;
use crate::in_process::{Record, RunSettings};
use crate::metrics::VoidReason;
use crate::scenario::Scenario;
use fbc_contract::Law;
use fbc_model::Machine;
use nalgebra::Vector3;
use serde::Serialize;
use supervisor::role::{Role, Step};

/// A wall's force above this counts as contact \[N\]: below it the spring is barely touched.
pub const CONTACT_N: f64 = 0.5;

/// One step's figures.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct BilateralStep {
    pub step: u32,
    pub t_start: f64,
    pub t_end: f64,
    /// "bilateral" or "unilateral".
    pub kind: &'static str,
    pub free_error_rms_mm: Option<f64>,
    pub free_error_max_mm: Option<f64>,
    pub contact_error_rms_mm: Option<f64>,
    pub contact_error_max_mm: Option<f64>,
    /// Time in contact \[s\].
    pub contact_s: f64,
    pub peak_contact_force_n: Option<f64>,
    pub action_reaction_rms_n: Option<f64>,
    /// `action_reaction_rms_n` as a percentage of `peak_contact_force_n`.
    pub action_reaction_percent: Option<f64>,
    pub felt_stiffness_n_per_m: Option<f64>,
    /// The share of the window's records the recorder kept, and the longest stretch without one \[s\], as the
    /// paper's steps have them ([`crate::metrics::StepMetrics`]).
    pub records_kept: f64,
    pub longest_hole_s: f64,
    pub longest_hole_from_s: f64,
}

impl BilateralStep {
    /// Why the step's figures are void, if they are: a safe stop before its window ended, or records lost (the
    /// paper's steps' rule, [`crate::metrics::MIN_RECORDS_KEPT`] and [`crate::metrics::MAX_RECORD_HOLE_S`]).
    pub fn void_reason(&self, safe_stop_s: Option<f64>) -> Option<VoidReason> {
        crate::metrics::void_reason(
            self.t_end,
            self.records_kept,
            self.longest_hole_s,
            safe_stop_s,
        )
    }
}

/// `summary.json`'s `bilateral`.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct BilateralSummary {
    pub master: String,
    pub slave: String,
    /// The stiffness of the wall the slave pressed on \[N/m\] (the plant's).
    pub wall_stiffness_n_per_m: Option<f64>,
    pub steps: Vec<BilateralStep>,
    /// The unilateral step's action–reaction error over the bilateral step's (first of each kind).
    pub action_reaction_improvement: Option<f64>,
}

/// Whether `step` is bilateral: a force-controlled function over both robots' coordinates.
pub fn is_bilateral(machine: &Machine, step: &Step) -> bool {
    step.functions.iter().any(|f| {
        f.law == Law::Grasp
            && (0..machine.robots()).all(|r| {
                let (c0, n) = machine.coordinate_block(r);
                f.coordinate[c0..c0 + n].iter().any(|&c| c != 0.0)
            })
    })
}

fn rms(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt())
}

fn max(v: &[f64]) -> Option<f64> {
    v.iter().copied().reduce(f64::max)
}

/// Least-squares slope of y against x; `None` with fewer than 10 points or no spread in x.
fn slope(points: &[(f64, f64)]) -> Option<f64> {
    if points.len() < 10 {
        return None;
    }
    let n = points.len() as f64;
    let (mx, my) = points
        .iter()
        .fold((0.0, 0.0), |a, p| (a.0 + p.0 / n, a.1 + p.1 / n));
    let (sxy, sxx) = points.iter().fold((0.0, 0.0), |a, p| {
        (a.0 + (p.0 - mx) * (p.1 - my), a.1 + (p.0 - mx).powi(2))
    });
    (sxx > 0.0).then(|| sxy / sxx)
}

/// The metrics of a run of two URDF robots; `None` for any other machine. `walls`: (normal, stiffness) of the
/// plant's walls, to name the one the slave pressed on.
pub fn summarise(
    role: &Role,
    scenario: &Scenario,
    settings: &RunSettings,
    records: &[Record],
    duration: f64,
    walls: &[(Vector3<f64>, f64)],
) -> Option<BilateralSummary> {
    let machine = &role.machine;
    if machine.urdf().is_none() || machine.robots() != 2 {
        return None;
    }
    let tip = |r: &Record, i: usize| {
        r.tips
            .position
            .get(i)
            .map_or(Vector3::zeros(), |p| Vector3::from(*p))
    };
    let force = |v: &[[f64; 3]], i: usize| v.get(i).map_or(Vector3::zeros(), |f| Vector3::from(*f));
    let mut steps = Vec::new();
    let mut pressed_normal: Option<Vector3<f64>> = None;
    for (id, t0, t1) in scenario.step_windows() {
        let t1 = t1.min(duration);
        let Ok(step) = role.step(id) else { continue };
        let window: Vec<&Record> = records
            .iter()
            .filter(|r| r.t >= t0 - 1e-9 && r.t < t1 - 1e-9)
            .collect();
        let Some(first) = window.first() else {
            continue;
        };
        // the reference RC holds: the tips' offset when the step took over (or the settle ended)
        let offset0 = tip(first, 0) - tip(first, 1);
        let (mut free, mut contact) = (Vec::new(), Vec::new());
        let (mut ar, mut peak) = (Vec::new(), 0.0f64);
        let mut felt = Vec::new();
        let dt = window.get(1).map_or(0.0, |r| r.t - first.t);
        for r in &window {
            let e = ((tip(r, 0) - tip(r, 1)) - offset0).norm() * 1e3;
            let f_m = force(&r.tips.operator, 0);
            let f_s = force(&r.tips.contact, 1);
            if f_s.norm() > CONTACT_N {
                contact.push(e);
                ar.push((f_m + f_s).norm());
                peak = peak.max(f_s.norm());
                let n = f_s / f_s.norm();
                pressed_normal.get_or_insert(n);
                // into the wall is −n: the operator pushes along −n and M moves along −n
                felt.push((-(tip(r, 0).dot(&n)), -(f_m.dot(&n))));
            } else if f_s.norm() == 0.0 {
                free.push(e);
            }
        }
        let ar_rms = rms(&ar);
        let hole = crate::metrics::longest_hole(records, t0, t1);
        steps.push(BilateralStep {
            step: id,
            t_start: t0,
            t_end: t1,
            kind: if is_bilateral(machine, step) {
                "bilateral"
            } else {
                "unilateral"
            },
            free_error_rms_mm: rms(&free),
            free_error_max_mm: max(&free),
            contact_error_rms_mm: rms(&contact),
            contact_error_max_mm: max(&contact),
            contact_s: contact.len() as f64 * dt,
            peak_contact_force_n: (peak > 0.0).then_some(peak),
            action_reaction_rms_n: ar_rms,
            action_reaction_percent: ar_rms.filter(|_| peak > 0.0).map(|a| 100.0 * a / peak),
            felt_stiffness_n_per_m: slope(&felt),
            records_kept: crate::metrics::records_kept(records, t0, t1, settings),
            longest_hole_s: hole.0,
            longest_hole_from_s: hole.1,
        });
    }
    let wall_stiffness = pressed_normal.and_then(|n| {
        walls
            .iter()
            .max_by(|a, b| a.0.dot(&n).total_cmp(&b.0.dot(&n)))
            .map(|w| w.1)
    });
    let first_of = |kind: &str| {
        steps
            .iter()
            .find(|s| s.kind == kind)
            .and_then(|s| s.action_reaction_percent)
    };
    let improvement = match (first_of("bilateral"), first_of("unilateral")) {
        (Some(b), Some(u)) if b > 0.0 => Some(u / b),
        _ => None,
    };
    Some(BilateralSummary {
        master: machine.robot_name(0),
        slave: machine.robot_name(1),
        wall_stiffness_n_per_m: wall_stiffness,
        steps,
        action_reaction_improvement: improvement,
    })
}

/// The bilateral system's claims (issue "Any robot", docs/robots.md): on the bilateral step, position error
/// ≤ 1 mm RMS in free motion, action–reaction error ≤ 5 % of the peak force in contact, felt stiffness within ±20 %
/// of the wall's; and the unilateral step's action–reaction error at least 5 times the bilateral's. A step whose
/// window reaches into a safe stop (`safe_stop_s`), or whose records were lost, is void, and so is the ratio when
/// either of its steps is.
pub fn claims(summary: &BilateralSummary, safe_stop_s: Option<f64>) -> Vec<Claim> {
    let mut out = Vec::new();
    let mut row = |name: String,
                   target: String,
                   unit: &'static str,
                   value: Option<f64>,
                   pass: fn(f64) -> bool,
                   void: Option<VoidReason>| {
        out.push(Claim::judged(name, target, unit, value, pass, void));
    };
    let mut bilateral_void = None;
    for s in summary
        .steps
        .iter()
        .filter(|s| s.kind == "bilateral")
        .take(1)
    {
        let v = s.void_reason(safe_stop_s);
        bilateral_void = v;
        row(
            format!("Step {} free-motion error RMS", s.step),
            "≤ 1 mm".into(),
            "mm",
            s.free_error_rms_mm,
            |x| x <= 1.0,
            v,
        );
        row(
            format!("Step {} action–reaction error", s.step),
            "≤ 5 % of peak".into(),
            "%",
            s.action_reaction_percent,
            |x| x <= 5.0,
            v,
        );
        let k = summary.wall_stiffness_n_per_m;
        let ratio = s.felt_stiffness_n_per_m.zip(k).map(|(f, k)| f / k);
        row(
            format!("Step {} felt / wall stiffness", s.step),
            format!(
                "0.8–1.2 (wall {} N/m)",
                k.map_or("?".into(), |k| format!("{k}"))
            ),
            "",
            ratio,
            |x| (0.8..=1.2).contains(&x),
            v,
        );
    }
    if summary.steps.iter().any(|s| s.kind == "unilateral") {
        // the ratio is of the first step of each kind (`action_reaction_improvement`)
        let unilateral_void = summary
            .steps
            .iter()
            .find(|s| s.kind == "unilateral")
            .and_then(|s| s.void_reason(safe_stop_s));
        row(
            "unilateral / bilateral action–reaction".into(),
            "≥ 5".into(),
            "×",
            summary.action_reaction_improvement,
            |x| x >= 5.0,
            bilateral_void.or(unilateral_void),
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::{BilateralStep, BilateralSummary, claims};
    use crate::metrics::VoidReason;

    fn step(step: u32, kind: &'static str, t: (f64, f64)) -> BilateralStep {
        BilateralStep {
            step,
            t_start: t.0,
            t_end: t.1,
            kind,
            free_error_rms_mm: Some(0.1),
            free_error_max_mm: Some(0.2),
            contact_error_rms_mm: Some(0.3),
            contact_error_max_mm: Some(0.4),
            contact_s: 1.0,
            peak_contact_force_n: Some(10.0),
            action_reaction_rms_n: Some(0.1),
            action_reaction_percent: Some(1.0),
            felt_stiffness_n_per_m: Some(1000.0),
            records_kept: 1.0,
            longest_hole_s: 1e-3,
            longest_hole_from_s: 0.0,
        }
    }

    fn summary(steps: Vec<BilateralStep>) -> BilateralSummary {
        BilateralSummary {
            master: "m".into(),
            slave: "s".into(),
            wall_stiffness_n_per_m: Some(1000.0),
            steps,
            action_reaction_improvement: Some(10.0),
        }
    }

    /// The paper's steps' rule holds for the bilateral system's: a step that kept too few records, or has a hole,
    /// is void and says so, and so is the ratio of the two steps; a safe stop before a step's end voids it too.
    #[test]
    fn lost_records_and_safe_stops_void_the_bilateral_claims() {
        let all = claims(
            &summary(vec![
                step(1, "bilateral", (0.0, 4.0)),
                step(2, "unilateral", (4.0, 8.0)),
            ]),
            None,
        );
        assert_eq!(all.len(), 4);
        assert!(all.iter().all(|c| c.pass && !c.void), "{all:?}");

        let mut unilateral = step(2, "unilateral", (4.0, 8.0));
        unilateral.longest_hole_s = 0.021;
        let c = claims(
            &summary(vec![step(1, "bilateral", (0.0, 4.0)), unilateral]),
            None,
        );
        assert!(c[..3].iter().all(|c| c.pass && !c.void), "{c:?}");
        assert_eq!(
            (c[3].pass, c[3].void, c[3].void_reason),
            (false, true, Some(VoidReason::RecordsLost))
        );

        let mut bilateral = step(1, "bilateral", (0.0, 4.0));
        bilateral.records_kept = 0.89;
        let c = claims(
            &summary(vec![bilateral, step(2, "unilateral", (4.0, 8.0))]),
            None,
        );
        assert!(
            c.iter()
                .all(|c| !c.pass && c.void_reason == Some(VoidReason::RecordsLost)),
            "{c:?}"
        );
        let json = serde_json::to_value(&c[0]).unwrap();
        assert_eq!(json["void_reason"], "records lost");

        // a safe stop during the unilateral step voids it (and the ratio), not the bilateral step before it
        let c = claims(
            &summary(vec![
                step(1, "bilateral", (0.0, 4.0)),
                step(2, "unilateral", (4.0, 8.0)),
            ]),
            Some(5.0),
        );
        assert!(c[..3].iter().all(|c| c.pass && !c.void), "{c:?}");
        assert_eq!(c[3].void_reason, Some(VoidReason::SafeStop));
    }
}
