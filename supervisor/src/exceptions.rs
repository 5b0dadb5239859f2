//! Function-mode substitution (paper §III-C, procedure 1–6; docs/control.md §5): which task function a performance-limit
//! function displaces, the O(M²) Sherman–Morrison update of T⁻¹, and the record of what happened.
//!
//! Where fbc departs from the paper, and why. The paper's test (step 5) displaces the lowest-priority function
//! whose mode has t_PL · t_j ≠ 0. That is not a rank test: replacing row j of a nonsingular T by t_PL gives
//! det T′ = c_j det T with c = T⁻ᵀ t_PL, i.e. c_j = t_PL · b_j where b_j = T⁻¹ e_j is the dual basis, not t_j.
//! The two agree only for row-orthogonal T, and fT_r is far from that: at the symmetric pose, the elbow limit of
//! arm A (the paper's own flagship case) passes the dot test on the up-down mode z1 although c_z1 = 0, and the
//! substituted matrix has rank 17. The `rank-safe` rule (the default) tests |c_j| against a relative tolerance and
//! caps the condition number of T′; the `paper` rule is kept, exactly as stated, so that a regression test can show
//! the difference. Whatever the rule picks, a substitution that would leave T′ singular or too ill-conditioned is
//! refused and never published.
//!
//! "Too ill-conditioned" is measured against the plan in force as well as the cap κ_max: a substitution (and a
//! release, which is one back) is admitted when cond(T′) ≤ max(κ_max, cond(T)), the latter within 1 %
//! (`NO_WORSE`). A refusal leaves T in force, so refusing a T′ that is no worse than T keeps the conditioning
//! where it is and only loses the limit. With the hand empty the grasp pulls the arms toward the stretched pose
//! and cond(T) in force climbs past the cap (3e4 to 9e7 at the refusals of a 60-s soak); the absolute cap alone
//! refused 50 substitutions there, 43 of them with a T′ no worse than T, most of them the speed limit displacing
//! its own VC (docs/control.md §5 case (d)).

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

/// "No worse than T in force", to within 1 %. A speed limit displacing its own VC leaves the conditioning as it
/// was: equal to rounding at the nominal pose, equal to four digits at poses of a soak (4.913e4 against 4.913e4),
/// where a millionth of slack still refused it. Successive substitutions compound the slack by at most 1.01 per
/// limit in force.
const NO_WORSE: f64 = 1.01;

/// How the displaced function is chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Rule {
    /// The paper's step 5: the lowest-priority task function with t_PL · t_j ≠ 0.
    Paper,
    /// The coefficient test |c_j| ≥ ε ‖t_PL‖ ‖b_j‖ (c = T⁻ᵀ t_PL), lowest priority first, with cond(T′) ≤ κ_max.
    RankSafe,
}

impl Rule {
    pub fn name(self) -> &'static str {
        match self {
            Rule::Paper => "paper",
            Rule::RankSafe => "rank-safe",
        }
    }
}

/// The role's exception-handling policy.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Policy {
    pub rule: Rule,
    /// ε of the coefficient test.
    pub tolerance: f64,
    /// κ_max: the largest condition number a substituted T′ may have, unless the plan in force is worse already;
    /// then T′ may be as bad as T, no worse (the module's doc says why).
    pub condition_max: f64,
}

impl Default for Policy {
    fn default() -> Self {
        Policy {
            rule: Rule::RankSafe,
            tolerance: 1e-3,
            condition_max: 1e5,
        }
    }
}

/// A candidate row examined by the selection, for the record.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Choice {
    /// The row displaced.
    pub row: usize,
    /// c_j = t_PL · b_j: det T′ = c_j det T.
    pub coefficient: f64,
    /// t_PL · t_j, the paper's test.
    pub dot: f64,
    /// cond(T′): the bound ‖T′‖_F ‖T′⁻¹‖_F (≥ the 2-norm condition number) where that is within the cap, else
    /// σ_max/σ_min from an SVD of T′.
    pub condition_bound: f64,
}

/// Why no substitution was made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Refusal {
    #[error("no task function is left to displace (every row is a limit)")]
    NoCandidate,
    #[error("the paper's dot test finds no row with t_PL · t_j ≠ 0 among the task functions")]
    NoDotCandidate,
    #[error(
        "row {row} (dot {dot:.3e}) would leave T singular: c = {coefficient:.3e}, below the tolerance {threshold:.3e}"
    )]
    Singular {
        row: usize,
        dot: f64,
        coefficient: f64,
        threshold: f64,
    },
    #[error(
        "row {row} would give cond(T') ≤ {condition:.3e}, above both the cap {cap:.3e} and cond(T) = {in_force:.3e} in force"
    )]
    IllConditioned {
        row: usize,
        condition: f64,
        cap: f64,
        in_force: f64,
    },
    #[error(
        "no task function can be displaced with T' nonsingular and cond(T') ≤ max(cap {cap:.3e}, cond(T) = {in_force:.3e} in force) (closest: row {row}, c = {coefficient:.3e}, cond(T') {condition:.3e})"
    )]
    NoSafeRow {
        row: usize,
        coefficient: f64,
        /// cond(T′) of `row` if it passed the coefficient test, else NaN.
        condition: f64,
        cap: f64,
        in_force: f64,
    },
}

/// c = T⁻ᵀ t_PL, given T⁻¹ (c_j = t_PL · b_j, b_j the columns of T⁻¹... rows of T⁻ᵀ). O(M²).
pub fn coefficients(inverse: &DMatrix<f64>, t_pl: &[f64]) -> Vec<f64> {
    let m = inverse.ncols();
    (0..m)
        .map(|j| {
            let b = inverse.column(j);
            b.iter().zip(t_pl).map(|(x, y)| x * y).sum()
        })
        .collect()
}

/// T′⁻¹ for T′ = T with row `row` replaced by `t_new` (Sherman–Morrison, O(M²)), given T⁻¹ and c = T⁻ᵀ t_new:
/// b′_j = b_j / c_j, b′_k = b_k − b_j c_k / c_j. The denominator 1 + vᵀ b_j of the textbook form is exactly c_j,
/// because t_j · b_j = 1.
pub fn sherman_morrison(inverse: &DMatrix<f64>, row: usize, c: &[f64]) -> DMatrix<f64> {
    let mut out = inverse.clone();
    sherman_morrison_in_place(&mut out, row, c);
    out
}

/// [`sherman_morrison`] overwriting `inverse`.
pub fn sherman_morrison_in_place(inverse: &mut DMatrix<f64>, row: usize, c: &[f64]) {
    let m = inverse.ncols();
    let cj = c[row];
    let bj: Vec<f64> = inverse.column(row).iter().map(|x| x / cj).collect();
    for (k, &ck) in c.iter().enumerate().take(m) {
        if k == row {
            continue;
        }
        if ck == 0.0 {
            continue;
        }
        for (x, b) in inverse.column_mut(k).iter_mut().zip(&bj) {
            *x -= b * ck;
        }
    }
    inverse.column_mut(row).copy_from_slice(&bj);
}

/// a ≥ b, false if either is NaN: every test that admits a substitution fails closed.
pub fn at_least(a: f64, b: f64) -> bool {
    a >= b
}

/// The least |c_j| at which replacing row j of T by `row` is admitted as nonsingular (the rank-safe test):
/// `tolerance` · ‖row‖ · ‖b_j‖, b_j the column j of T⁻¹, so that the test does not depend on the scale of the row
/// or of T. Substitutions test the limit's row, releases the task row coming back.
pub fn coefficient_threshold(tolerance: f64, row: &[f64], inverse: &DMatrix<f64>, j: usize) -> f64 {
    tolerance * norm(row.iter().copied()) * norm(inverse.column(j).iter().copied())
}

fn norm(v: impl Iterator<Item = f64>) -> f64 {
    v.map(|x| x * x).sum::<f64>().sqrt()
}

/// cond(T′) for T′ = T with row `j` replaced by `row`, given T′⁻¹: the bound ‖T′‖_F ‖T′⁻¹‖_F (≥ κ₂) where that is
/// within `cap`, else κ₂ = σ_max/σ_min from an SVD of T′. The F-norm bound can exceed κ₂ by up to a factor M, so
/// it settles only the clear cases; the SVD runs only in the borderline ones.
pub fn condition_after(
    t: &DMatrix<f64>,
    j: usize,
    row: &[f64],
    inverse_after: &DMatrix<f64>,
    cap: f64,
) -> f64 {
    let t_norm_sq: f64 = t.iter().map(|x| x * x).sum();
    let row_sq: f64 = t.row(j).iter().map(|x| x * x).sum();
    let new_sq: f64 = row.iter().map(|x| x * x).sum();
    let bound = (t_norm_sq - row_sq + new_sq).max(0.0).sqrt() * norm(inverse_after.iter().copied());
    if at_least(cap, bound) {
        return bound;
    }
    let mut t2 = t.clone();
    t2.row_mut(j).copy_from_slice(row);
    condition(&t2)
}

/// κ₂(T) = σ_max/σ_min, by an SVD.
pub fn condition(t: &DMatrix<f64>) -> f64 {
    let d = crate::linalg::svd(t);
    d.sigma_max() / d.sigma_min()
}

/// Whether a change of T in force to a T′ of condition `after` is admitted: cond(T′) ≤ κ_max, or no worse than T
/// (to within `NO_WORSE`), with cond(T) asked of `in_force` only when the cap is exceeded. Fails closed on NaN.
pub fn admits(policy: &Policy, after: f64, in_force: impl FnOnce() -> f64) -> bool {
    at_least(policy.condition_max, after) || at_least(in_force() * NO_WORSE, after)
}

/// Chooses the row t_PL displaces and returns T′⁻¹.
///
/// `t` holds the rows of the current T (motor space), `inverse` its inverse, `candidates` the task rows that may
/// be displaced ordered from the lowest priority up (limit rows are never candidates: a limit function is never
/// displaced by a task function nor by another limit).
pub fn substitute(
    policy: &Policy,
    t: &DMatrix<f64>,
    inverse: &DMatrix<f64>,
    t_pl: &[f64],
    candidates: &[usize],
) -> Result<(Choice, DMatrix<f64>), Refusal> {
    if candidates.is_empty() {
        return Err(Refusal::NoCandidate);
    }
    let c = coefficients(inverse, t_pl);
    let dot = |j: usize| -> f64 { t.row(j).iter().zip(t_pl).map(|(a, b)| a * b).sum() };
    let t_pl_norm = norm(t_pl.iter().copied());
    let threshold = |j: usize| coefficient_threshold(policy.tolerance, t_pl, inverse, j);
    // cond(T) in force, by an SVD: wanted only when some T′ is above the cap, so computed at most once, then.
    let mut in_force: Option<f64> = None;
    let mut cond_in_force = || -> f64 { *in_force.get_or_insert_with(|| condition(t)) };

    let evaluate = |j: usize| -> (Choice, DMatrix<f64>) {
        let inv = sherman_morrison(inverse, j, &c);
        let choice = Choice {
            row: j,
            coefficient: c[j],
            dot: dot(j),
            condition_bound: condition_after(t, j, t_pl, &inv, policy.condition_max),
        };
        (choice, inv)
    };
    match policy.rule {
        Rule::Paper => {
            // "If t_PL · t_low ≠ 0" — read as nonzero beyond rounding, relative to the two rows' sizes.
            let j = candidates
                .iter()
                .copied()
                .find(|&j| {
                    let scale = t_pl_norm * norm(t.row(j).iter().copied());
                    dot(j).abs() > 1e-12 * scale
                })
                .ok_or(Refusal::NoDotCandidate)?;
            // The paper would substitute here; fbc checks what it would publish.
            if !at_least(c[j].abs(), threshold(j)) {
                return Err(Refusal::Singular {
                    row: j,
                    dot: dot(j),
                    coefficient: c[j],
                    threshold: threshold(j),
                });
            }
            let (choice, inv) = evaluate(j);
            if !admits(policy, choice.condition_bound, &mut cond_in_force) {
                return Err(Refusal::IllConditioned {
                    row: j,
                    condition: choice.condition_bound,
                    cap: policy.condition_max,
                    in_force: cond_in_force(),
                });
            }
            Ok((choice, inv))
        }
        Rule::RankSafe => {
            let mut closest: Option<(usize, f64)> = None;
            // The admissible rows above the cap, lowest priority first, in case T in force is worse still.
            let mut above_cap: Vec<(Choice, DMatrix<f64>)> = Vec::new();
            for &j in candidates {
                let ratio = c[j].abs() / threshold(j);
                if closest.is_none_or(|(_, r)| ratio > r) {
                    closest = Some((j, ratio));
                }
                if !at_least(ratio, 1.0) {
                    continue;
                }
                let (choice, inv) = evaluate(j);
                if at_least(policy.condition_max, choice.condition_bound) {
                    return Ok((choice, inv));
                }
                above_cap.push((choice, inv));
            }
            if !above_cap.is_empty() {
                let in_force = cond_in_force();
                if let Some(k) = above_cap
                    .iter()
                    .position(|(choice, _)| admits(policy, choice.condition_bound, || in_force))
                {
                    return Ok(above_cap.swap_remove(k));
                }
            }
            let (row, _) = closest.unwrap_or((candidates[0], 0.0));
            let condition = above_cap
                .iter()
                .find(|(choice, _)| choice.row == row)
                .map_or(f64::NAN, |(choice, _)| choice.condition_bound);
            Err(Refusal::NoSafeRow {
                row,
                coefficient: c[row],
                condition,
                cap: policy.condition_max,
                in_force: cond_in_force(),
            })
        }
    }
}

/// What happened to a limit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum EventKind {
    /// The limit function replaced a task function.
    #[serde(rename = "substitute")]
    Substituted,
    /// The limit was crossed but no safe substitution exists: nothing was published.
    #[serde(rename = "refuse")]
    Refused,
    /// The displaced function is back.
    #[serde(rename = "release")]
    Released,
}

/// One substitution, refusal or release, as `supervisor status` and `summary.json` (`exceptions`, docs/control.md §8) report
/// it; the telemetry carries the mask of limits in force per cycle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExceptionEvent {
    /// Simulated time \[s\] of the state that triggered it.
    pub t: f64,
    /// Tick of that state.
    pub tick: u64,
    pub kind: EventKind,
    pub limit: String,
    pub variable: String,
    /// The variable's value at the trigger.
    pub value: f64,
    /// What was compared with the bound: for a position limit, where the variable would stop under the braking its
    /// limit counts on ([`crate::limit::Limit::watched`]); for a speed limit, `value`.
    pub stopping_point: f64,
    /// The bound it was checked against.
    pub bound: f64,
    /// The task function displaced (substituted) or restored (released); the rule's pick for a refusal.
    pub displaced: Option<String>,
    pub rule: Rule,
    /// c_j of the chosen row (det T′ = c_j det T).
    pub coefficient: Option<f64>,
    /// Rank of T after the event (from the SVD that verified the update; M by construction before that). For a
    /// refusal, the rank of the plan in force, which did not change.
    pub rank_after: usize,
    /// Condition number after the event: the SVD's once verified, the ‖·‖_F bound before.
    pub cond_after: Option<f64>,
    /// The Sherman–Morrison inverse against a fresh SVD pseudo-inverse at the same pose: max |Δ| / max |T⁻¹|.
    pub update_error: Option<f64>,
    /// Plan version that carried it (0 for a refusal: nothing was published).
    pub plan_version: u64,
    /// Why a refusal was refused.
    pub reason: Option<String>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sherman_morrison_matches_a_fresh_inverse() {
        let t = DMatrix::from_row_slice(3, 3, &[1.0, 1.0, 1.0, 1.0, -1.0, 0.0, 1.0, 0.0, -1.0]);
        let inv = t.clone().try_inverse().unwrap();
        let t_pl = [0.3, -0.2, 0.9];
        let c = coefficients(&inv, &t_pl);
        for j in 0..3 {
            let mut t2 = t.clone();
            t2.row_mut(j).copy_from_slice(&t_pl);
            let fresh = t2.try_inverse().unwrap();
            let sm = sherman_morrison(&inv, j, &c);
            assert!((fresh - sm).abs().max() < 1e-12);
        }
    }
}
