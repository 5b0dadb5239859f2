//! The paper's claims as a table: each row a target, the measured value and whether it holds.
//!
//! The targets are the experiment's (docs/control.md §8 and the paper's Figs. 9 and 10): with the disturbance observer the
//! position-held modes stay put while the compliant mode moves as its spring says and comes back, the grasped
//! object holds still under a push, the grip holds its command, and velocity control keeps every motor turning.
//! A row is made for each step of the scenario that has the figure; a step whose window reaches into a safe stop
//! is *void*: the drives were stopped, so its figures are not the controller's. So is a step whose records the
//! recorder lost ([`VoidReason::RecordsLost`]): its figures would be of what was left.

use crate::metrics::{StepMetrics, Summary, VoidReason};
use serde::Serialize;
use supervisor::role::Role;

/// One claim.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Claim {
    /// What is claimed, e.g. "Step 1 CCR".
    pub name: String,
    /// The target, e.g. "≤ 0.02".
    pub target: String,
    /// The measured value, in `unit`.
    pub value: Option<f64>,
    /// The unit of `value` and `target` ("" for ratios).
    pub unit: &'static str,
    /// Whether the value meets the target; false for a void row.
    pub pass: bool,
    /// The figure is not the controller's: the step's window reached into a safe stop, or its records were lost.
    pub void: bool,
    /// Why the row is void ("safe stop", "records lost" in `summary.json`); `None` when it is not. `void` is
    /// kept beside it because `summary.json` readers already use it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub void_reason: Option<VoidReason>,
}

impl Claim {
    /// The row for `value` against its target (`holds`), the paper's claims and the bilateral system's alike: it
    /// passes only when it is not void and the value is there, finite and within the target.
    pub fn judged(
        name: String,
        target: String,
        unit: &'static str,
        value: Option<f64>,
        holds: impl Fn(f64) -> bool,
        void: Option<VoidReason>,
    ) -> Claim {
        Claim {
            name,
            target,
            value,
            unit,
            pass: void.is_none() && value.is_some_and(|v| v.is_finite() && holds(v)),
            void: void.is_some(),
            void_reason: void,
        }
    }
}

/// Whether every claim holds.
pub fn all_pass(claims: &[Claim]) -> bool {
    claims.iter().all(|c| c.pass)
}

enum Target {
    AtMost(f64),
    AtLeast(f64),
    Within(f64, f64),
}

impl Target {
    fn text(&self, unit: &str) -> String {
        let u = if unit.is_empty() {
            String::new()
        } else {
            format!(" {unit}")
        };
        match self {
            Target::AtMost(x) => format!("≤ {x}{u}"),
            Target::AtLeast(x) => format!("≥ {x}{u}"),
            Target::Within(a, b) => format!("{a}–{b}{u}"),
        }
    }

    fn holds(&self, v: f64) -> bool {
        match *self {
            Target::AtMost(x) => v <= x,
            Target::AtLeast(x) => v >= x,
            Target::Within(a, b) => (a..=b).contains(&v),
        }
    }
}

/// The claims of a run's summary. `void_from_s`: the simulated time of the first safe stop, if the drives stopped
/// while the scenario ran.
pub fn claims(role: &Role, summary: &Summary, void_from_s: Option<f64>) -> Vec<Claim> {
    let mut out = Vec::new();
    let void = |s: &StepMetrics| s.void_reason(void_from_s);
    let mut row = |name: String,
                   target: Target,
                   unit: &'static str,
                   value: Option<f64>,
                   void: Option<VoidReason>| {
        out.push(Claim::judged(
            name,
            target.text(unit),
            unit,
            value,
            |v| target.holds(v),
            void,
        ));
    };
    let step = |id: u32| summary.steps.iter().find(|s| s.step == id);
    for (id, limit) in [(1, 0.02), (3, 0.05), (4, 0.05)] {
        if let Some(s) = step(id).filter(|s| s.ccr.is_some()) {
            row(
                format!("Step {id} CCR"),
                Target::AtMost(limit),
                "",
                s.ccr,
                void(s),
            );
        }
    }
    for id in [1, 3, 4] {
        if let Some(s) = step(id).filter(|s| s.compliance_ratio.is_some()) {
            row(
                format!("Step {id} compliance ratio"),
                Target::Within(0.7, 1.3),
                "",
                s.compliance_ratio,
                void(s),
            );
        }
    }
    for id in [1, 3, 4] {
        if let Some(s) = step(id).filter(|s| s.return_m.is_some()) {
            row(
                format!("Step {id} return"),
                Target::AtMost(1.0),
                "mm",
                s.return_m.map(|m| m * 1e3),
                void(s),
            );
        }
    }
    if let Some(s) = step(2).filter(|s| s.hold_error_m.is_some()) {
        row(
            "Step 2 hold error".into(),
            Target::AtMost(0.5),
            "mm",
            s.hold_error_m.map(|m| m * 1e3),
            void(s),
        );
    }
    // the grip's target is the role's own grasp command (9 N in the paper's role)
    let command = role
        .steps
        .iter()
        .flat_map(|s| &s.functions)
        .find_map(|f| f.grasp.map(|g| g.force));
    if let Some(g) = command {
        for id in [2, 3, 4] {
            if let Some(s) = step(id).filter(|s| s.grasp_force_mean_n.is_some()) {
                row(
                    format!("Step {id} grip mean"),
                    Target::Within(round3(0.9 * g), round3(1.1 * g)),
                    "N",
                    s.grasp_force_mean_n,
                    void(s),
                );
                row(
                    format!("Step {id} grip minimum"),
                    Target::AtLeast(round3(0.5 * g)),
                    "N",
                    s.grasp_force_min_n,
                    void(s),
                );
            }
        }
    }
    // VC keeps every motor away from zero speed; 1 rad/s is well below where a motor passes through zero between
    // two samples at 10 kHz (|ω̇| would have to exceed 10⁴ rad/s², twice what the torque limit gives)
    let run_void = void_from_s
        .is_some_and(|t| t < summary.duration_s)
        .then_some(VoidReason::SafeStop);
    row(
        "every motor turning (min |ω|)".into(),
        Target::AtLeast(1.0),
        "rad/s",
        Some(summary.min_motor_speed_rad_s).filter(|v| v.is_finite()),
        run_void,
    );
    out
}

fn round3(x: f64) -> f64 {
    (x * 1e3).round() / 1e3
}

/// The claims as a console table.
pub fn render(claims: &[Claim]) -> String {
    use std::fmt::Write;
    let name_w = claims
        .iter()
        .map(|c| c.name.chars().count())
        .max()
        .unwrap_or(5)
        .max(5);
    let target_w = claims
        .iter()
        .map(|c| c.target.chars().count())
        .max()
        .unwrap_or(6)
        .max(6);
    let mut s = String::new();
    let _ = writeln!(
        s,
        "  {:<name_w$}  {:<target_w$}  {:>10}",
        "claim", "target", "value"
    );
    for c in claims {
        let value = match c.value {
            Some(v) if v.abs() >= 100.0 => format!("{v:.1}"),
            Some(v) => format!("{v:.3}"),
            None => "—".into(),
        };
        let unit = if c.unit.is_empty() {
            String::new()
        } else {
            format!(" {}", c.unit)
        };
        let mark = match (c.void_reason, c.pass) {
            (Some(why), _) => format!("void ({why})"),
            (None, true) => "✓".into(),
            (None, false) => "✗".into(),
        };
        let _ = writeln!(
            s,
            "  {:<name_w$}  {:<target_w$}  {:>10}{unit:<6}  {mark}",
            c.name, c.target, value
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::StepMetrics;

    fn step(id: u32, t0: f64, t1: f64) -> StepMetrics {
        StepMetrics {
            step: id,
            t_start: t0,
            t_end: t1,
            compliant: Vec::new(),
            delta_m: Default::default(),
            ccr: None,
            compliance_ratio: None,
            return_m: None,
            hold_error_m: None,
            grasp_force_mean_n: None,
            grasp_force_min_n: None,
            grasp_force_rfob_mean_n: None,
            operator_peak_n: None,
            records_kept: 1.0,
            longest_hole_s: 1e-3,
            longest_hole_from_s: 0.0,
        }
    }

    fn summary(steps: Vec<StepMetrics>) -> Summary {
        Summary {
            mode: "in-process".into(),
            dob: true,
            rate_hz: 1e4,
            plan_period_s: 1e-3,
            duration_s: 13.0,
            wall_s: 1.0,
            running_s: 1.0,
            ticks: 130_000,
            plan_forms: vec!["dense".into()],
            plan_build_us: None,
            cycle_compute_us: None,
            plans_built: 1,
            plans_refused: 0,
            deadline_misses: Some(0),
            rank_min: 18,
            cond_min: 1.0,
            cond_max: 1.0,
            min_motor_speed_rad_s: 52.0,
            role: String::new(),
            plant: String::new(),
            scenario: String::new(),
            steps,
            exceptions: Vec::new(),
            exception_latency: None,
            realtime: None,
            lockstep: None,
            safe_stop_s: None,
            void_steps: Vec::new(),
            claims: Vec::new(),
            bilateral: None,
        }
    }

    #[test]
    fn each_claim_holds_only_within_its_target() {
        let role = Role::paper();
        let mut s1 = step(1, 1.0, 4.0);
        (s1.ccr, s1.compliance_ratio, s1.return_m) = (Some(0.019), Some(1.31), Some(0.0009));
        let mut s2 = step(2, 4.0, 7.0);
        (s2.hold_error_m, s2.grasp_force_mean_n, s2.grasp_force_min_n) =
            (Some(0.0006), Some(8.1), Some(4.49));
        let c = claims(&role, &summary(vec![s1, s2]), None);
        let get = |n: &str| c.iter().find(|c| c.name == n).unwrap();
        assert!(get("Step 1 CCR").pass);
        assert!(
            !get("Step 1 compliance ratio").pass,
            "1.31 is outside 0.7–1.3"
        );
        assert!(get("Step 1 return").pass);
        assert_eq!(get("Step 1 return").value, Some(0.9));
        assert!(!get("Step 2 hold error").pass, "0.6 mm > 0.5 mm");
        assert!(
            get("Step 2 grip mean").pass,
            "8.1 N is the edge of 9 N ± 10 %"
        );
        assert_eq!(get("Step 2 grip mean").target, "8.1–9.9 N");
        assert!(!get("Step 2 grip minimum").pass);
        assert!(get("every motor turning (min |ω|)").pass);
        assert!(!all_pass(&c));
        // no row for a step the scenario does not have
        assert!(c.iter().all(|c| !c.name.starts_with("Step 3")));
    }

    #[test]
    fn a_safe_stop_voids_the_steps_it_reaches_into() {
        let role = Role::paper();
        let mut s1 = step(1, 1.0, 4.0);
        s1.ccr = Some(0.001);
        let mut s3 = step(3, 7.0, 10.0);
        s3.ccr = Some(0.001);
        let c = claims(&role, &summary(vec![s1, s3]), Some(5.0));
        let get = |n: &str| c.iter().find(|c| c.name == n).unwrap();
        assert!(get("Step 1 CCR").pass && !get("Step 1 CCR").void);
        assert!(get("Step 3 CCR").void && !get("Step 3 CCR").pass);
        assert!(get("every motor turning (min |ω|)").void);
        let table = render(&c);
        assert!(
            table.contains("void (safe stop)") && table.contains('✓'),
            "{table}"
        );
    }

    #[test]
    fn a_step_whose_records_were_lost_is_void_and_says_so() {
        let role = Role::paper();
        let mut s1 = step(1, 1.0, 4.0);
        (s1.ccr, s1.records_kept) = (Some(0.001), 0.89);
        let mut s2 = step(2, 4.0, 7.0);
        (s2.hold_error_m, s2.longest_hole_s) = (Some(1e-4), 0.021);
        let mut s3 = step(3, 7.0, 10.0);
        (s3.ccr, s3.records_kept, s3.longest_hole_s) = (Some(0.001), 0.9, 0.02);
        let c = claims(&role, &summary(vec![s1, s2, s3]), None);
        let get = |n: &str| c.iter().find(|c| c.name == n).unwrap();
        for name in ["Step 1 CCR", "Step 2 hold error"] {
            let row = get(name);
            assert!(
                row.void && !row.pass && row.void_reason == Some(VoidReason::RecordsLost),
                "{name}"
            );
        }
        assert!(
            get("Step 3 CCR").pass,
            "90 % kept, no hole over 20 ms: enough"
        );
        assert!(!get("every motor turning (min |ω|)").void);
        assert!(!all_pass(&c));
        let json = serde_json::to_value(get("Step 1 CCR")).unwrap();
        assert_eq!(json["void"], true);
        assert_eq!(json["void_reason"], "records lost");
        let table = render(&c);
        assert!(table.contains("void (records lost)"), "{table}");
    }
}
