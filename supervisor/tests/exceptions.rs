//! Function-mode substitution against docs/control.md §5: the four cases of its table, the paper's flaw as a regression test,
//! Sherman–Morrison against a fresh inverse, and limits refused at load time.

use nalgebra::DMatrix;
use supervisor::exceptions::{Policy, Refusal, Rule, coefficients, sherman_morrison, substitute};
use supervisor::linalg::svd;
use supervisor::role::Role;

const M: usize = 18;

struct Case {
    role: Role,
    t: DMatrix<f64>,
    inverse: DMatrix<f64>,
    t_pl: Vec<f64>,
    /// task rows, lowest priority first
    candidates: Vec<usize>,
}

fn case(step: u32, theta: &[f64], limit: &str) -> Case {
    case_of(Role::paper(), step, theta, limit)
}

fn case_of(role: Role, step: u32, theta: &[f64], limit: &str) -> Case {
    let s = role.step(step).unwrap();
    let t = role.machine.cooperative_jacobian(&s.function_matrix, theta);
    let inverse = t.clone().try_inverse().unwrap();
    let (_, l) = role.limit(limit).unwrap();
    let t_pl = l.variable.mode(&role.machine, theta);
    let mut candidates: Vec<usize> = (0..M).collect();
    candidates.sort_by_key(|&j| std::cmp::Reverse(s.functions[j].priority));
    Case {
        role,
        t,
        inverse,
        t_pl,
        candidates,
    }
}

fn row_of(role: &Role, step: u32, name: &str) -> usize {
    role.step(step)
        .unwrap()
        .functions
        .iter()
        .position(|f| f.name == name)
        .unwrap()
}

/// Rank and condition of T with row `j` replaced by t_PL, from the SVD.
fn substituted(c: &Case, j: usize) -> (usize, f64) {
    let mut t2 = c.t.clone();
    t2.row_mut(j).copy_from_slice(&c.t_pl);
    let d = svd(&t2);
    (
        d.rank(f64::EPSILON * M as f64 * d.sigma_max()),
        d.sigma_max() / d.sigma_min(),
    )
}

fn policy(rule: Rule) -> Policy {
    Policy {
        rule,
        ..Policy::default()
    }
}

fn nominal() -> Vec<f64> {
    Role::paper().machine.nominal_motor_angles()
}

/// Case (a), the paper's flagship: the elbow limit of arm A at the symmetric pose. The dot test skips VC and θ
/// (dot = 0), then takes the up-down mode z1 (dot ≈ 0.0027), whose c is 0: rank 17. fbc refuses it; rank-safe
/// takes dA − dC and keeps rank 18.
#[test]
fn paper_rule_makes_the_elbow_limit_singular_at_the_symmetric_pose() {
    let c = case(1, &nominal(), "elbow-A");
    let z1 = row_of(&c.role, 1, "z1");
    let err = substitute(
        &policy(Rule::Paper),
        &c.t,
        &c.inverse,
        &c.t_pl,
        &c.candidates,
    )
    .unwrap_err();
    let Refusal::Singular {
        row,
        dot,
        coefficient,
        ..
    } = err
    else {
        panic!("expected a refusal for singularity, got {err}")
    };
    assert_eq!(row, z1, "the dot test picks UPDN z1");
    // fbc's q(A,3) is the virtual difference motor over 2·n_gear (= 100): the same row, scaled
    assert!((dot * 100.0 - 0.0027).abs() < 1e-4, "dot = {dot}");
    assert!(coefficient.abs() < 1e-12, "c_z1 = {coefficient}");
    let (rank, cond) = substituted(&c, z1);
    assert_eq!(
        rank, 17,
        "what the paper's rule would publish: cond {cond:.3e}"
    );
    assert!(cond > 1e14);

    let (choice, inv) = substitute(
        &policy(Rule::RankSafe),
        &c.t,
        &c.inverse,
        &c.t_pl,
        &c.candidates,
    )
    .unwrap();
    assert_eq!(
        choice.row,
        row_of(&c.role, 1, "d3"),
        "rank-safe takes dA − dC"
    );
    let (rank, cond) = substituted(&c, choice.row);
    assert_eq!(rank, 18);
    assert!(
        cond < 1e4,
        "cond {cond:.3e} (docs/control.md §5: about 2.8e3)"
    );
    assert!(
        choice.condition_bound >= cond * (1.0 - 1e-9),
        "the F-norm bound bounds"
    );
    // and the O(M²) update is the inverse of what it claims
    let mut t2 = c.t.clone();
    t2.row_mut(choice.row).copy_from_slice(&c.t_pl);
    let fresh = svd(&t2).pseudoinverse();
    assert!((&fresh - &inv).amax() / fresh.amax() < 1e-9);
}

/// Case (b): the tip height of arm A at q1_A = 0.05: the dot test in motor space takes the rolling mode θ
/// (rank 17); the coefficient test takes the up-down mode z1 with c = 1/3.
#[test]
fn tip_height_limit_case_b() {
    let role = Role::paper();
    let mut theta = nominal();
    let half = role.machine.arms().unwrap().gear_ratio * 0.05;
    theta[0] = half;
    theta[1] = -half;
    let c = case(1, &theta, "tip-A-height");
    let th1 = row_of(&c.role, 1, "th1");
    match substitute(
        &policy(Rule::Paper),
        &c.t,
        &c.inverse,
        &c.t_pl,
        &c.candidates,
    ) {
        Err(Refusal::Singular { row, .. }) => assert_eq!(row, th1, "the dot test picks ROLL θ"),
        other => panic!("expected the paper's pick to be refused, got {other:?}"),
    }
    assert_eq!(substituted(&c, th1).0, 17);
    let (choice, _) = substitute(
        &policy(Rule::RankSafe),
        &c.t,
        &c.inverse,
        &c.t_pl,
        &c.candidates,
    )
    .unwrap();
    assert_eq!(choice.row, row_of(&c.role, 1, "z1"));
    assert!(
        (choice.coefficient - 1.0 / 3.0).abs() < 1e-9,
        "c = {}",
        choice.coefficient
    );
    assert_eq!(substituted(&c, choice.row).0, 18);
}

/// Case (c): a limit on the tip distance of arm B: the motor-space dot test gives rank 17; the coefficient test
/// takes dA − dC (c = 1/3).
#[test]
fn tip_distance_limit_case_c() {
    let toml = format!(
        "{}\n[[limit]]\nname = \"tip-B-distance\"\nvariable = \"d(B)\"\nmin = 0.04\nhysteresis = 0.002\n",
        supervisor::role::PAPER_ROLE_TOML
    );
    let role = Role::from_toml(&toml, "test").unwrap();
    let c = case_of(role.clone(), 1, &nominal(), "tip-B-distance");
    match substitute(
        &policy(Rule::Paper),
        &c.t,
        &c.inverse,
        &c.t_pl,
        &c.candidates,
    ) {
        Err(Refusal::Singular { row, .. }) => {
            assert_eq!(substituted(&c, row).0, 17, "the paper's pick is singular")
        }
        other => panic!("expected the paper's pick to be refused, got {other:?}"),
    }
    let (choice, _) = substitute(
        &policy(Rule::RankSafe),
        &c.t,
        &c.inverse,
        &c.t_pl,
        &c.candidates,
    )
    .unwrap();
    assert_eq!(choice.row, row_of(&role, 1, "d3"), "dA − dC");
    assert!((choice.coefficient.abs() - 1.0 / 3.0).abs() < 1e-9);
}

/// Case (d): a speed limit on real motor A1: both rules displace its own sum motor's VC, c = 1/2.
#[test]
fn motor_speed_limit_case_d_both_rules_agree() {
    let toml = supervisor::role::PAPER_ROLE_TOML
        .replace("variable = \"omega(A,5)\"", "variable = \"omega(A,1)\"");
    let role = Role::from_toml(&toml, "test").unwrap();
    assert_eq!(
        role.limit("speed-A5").unwrap().1.variable_text,
        "omega(A,1)"
    );
    let c = case_of(role.clone(), 1, &nominal(), "speed-A5");
    for rule in [Rule::Paper, Rule::RankSafe] {
        let (choice, _) =
            substitute(&policy(rule), &c.t, &c.inverse, &c.t_pl, &c.candidates).unwrap();
        assert_eq!(choice.row, row_of(&role, 1, "s1"), "{rule:?}");
        assert!(
            (choice.coefficient - 0.5).abs() < 1e-12,
            "{rule:?}: c = {}",
            choice.coefficient
        );
    }
}

#[test]
fn sherman_morrison_equals_a_fresh_inverse_for_every_row() {
    let c = case(2, &nominal(), "speed-A5");
    let coeff = coefficients(&c.inverse, &c.t_pl);
    let mut worst = 0.0f64;
    for j in 0..M {
        if coeff[j].abs() < 1e-3 {
            continue; // that row cannot be replaced
        }
        let mut t2 = c.t.clone();
        t2.row_mut(j).copy_from_slice(&c.t_pl);
        let fresh = svd(&t2).pseudoinverse();
        let sm = sherman_morrison(&c.inverse, j, &coeff);
        worst = worst.max((&fresh - &sm).amax() / fresh.amax());
    }
    assert!(worst < 1e-9, "worst relative error {worst:.3e}");
}

#[test]
fn limits_on_missing_coordinates_or_with_bad_values_are_refused_at_load() {
    let base = supervisor::role::PAPER_ROLE_TOML;
    for (from, to, needle) in [
        (
            "variable = \"q(A,3)\"",
            "variable = \"q(D,3)\"",
            "no arm \"D\"",
        ),
        (
            "variable = \"q(A,3)\"",
            "variable = \"q(A,4)\"",
            "joint \"4\" must be 1 to 3",
        ),
        (
            "variable = \"z(A)\"",
            "variable = \"w(A)\"",
            "unknown variable",
        ),
        (
            "variable = \"omega(A,5)\"",
            "variable = \"omega(A,9)\"",
            "motor \"9\"",
        ),
        ("max = 165.0", "min = 165.0", "speed limit takes `max`"),
        (
            "max = 0.12 ",
            "min = 0.1\nmax = 0.12 ",
            "exactly one of `min` and `max`",
        ),
        ("hysteresis = 5.0", "hysteresis = -1.0", "`hysteresis` = -1"),
        (
            "hysteresis = 5.0",
            "hysteresis = 200.0",
            "below the speed bound",
        ),
        (
            "name = \"elbow-B\"",
            "name = \"elbow-A\"",
            "name used twice",
        ),
        ("rule = \"rank-safe\"", "rule = \"best\"", "unknown variant"),
        (
            "condition_max = 2e4",
            "condition_max = nan",
            "exceptions.condition_max",
        ),
        (
            "max = -0.6              # [rad]",
            "max = -0.6\nbogus = 1 #",
            "unknown field `bogus`",
        ),
        ("braking = 0.5 ", "braking = 1.5 ", "exceptions.braking"),
        ("braking = 0.5 ", "braking = nan ", "exceptions.braking"),
        (
            "max = -0.6              # [rad]",
            "max = -0.6\nbraking = -0.1 #",
            "`braking` = -0.1 must be in [0, 1]",
        ),
        (
            "hysteresis = 5.0",
            "hysteresis = 5.0\nbraking = 0.5",
            "`braking` does not apply to a speed limit",
        ),
    ] {
        assert!(base.contains(from), "{from}");
        let text = base.replacen(from, to, 1);
        let e = Role::from_toml(&text, "roles/test.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains(needle), "{to}: {e}");
        assert!(e.starts_with("roles/test.toml"), "{e}");
    }
    let role = Role::paper();
    assert_eq!(role.limits.len(), 5);
    assert_eq!(role.policy.rule, Rule::RankSafe);
}

/// The cap is relative to the plan in force as well: once cond(T) is past κ_max (the stretched pose of an empty
/// grasp), a substitution that leaves T′ no worse than T is made, and one that makes it worse is still refused.
/// At the nominal pose cond(T) = 1.72e3; a cap of 1e3 plays the part of a plan in force that is past it.
#[test]
fn a_plan_in_force_past_the_cap_admits_a_substitution_no_worse_than_itself() {
    let capped = Policy {
        condition_max: 1e3,
        ..policy(Rule::RankSafe)
    };
    let cond_t = {
        let d = svd(&case(1, &nominal(), "speed-A5").t);
        d.sigma_max() / d.sigma_min()
    };
    assert!(cond_t > 1.5e3 && cond_t < 2e3, "cond(T) = {cond_t}");

    // Speed limit on A5: its own VC s3 gives cond(T′) = cond(T) (the sum and difference blocks stay apart), every
    // other admissible row a larger one. The absolute cap alone would refuse all of them.
    let c = case(1, &nominal(), "speed-A5");
    let s3 = row_of(&c.role, 1, "s3");
    let (choice, _) = substitute(&capped, &c.t, &c.inverse, &c.t_pl, &c.candidates).unwrap();
    assert_eq!(choice.row, s3);
    let (rank, cond) = substituted(&c, s3);
    assert_eq!(rank, 18);
    assert!(
        (cond / cond_t - 1.0).abs() < 1e-9,
        "cond(T') {cond} against {cond_t}"
    );

    // The elbow limit of arm A: its admissible rows are d3, d2 (cond(T′) 2.78e3, 1.6× T: passed over) and d1
    // (1.720e3, 0.1 % over T: within the 1 % the rule allows), lowest priority first.
    let c = case(1, &nominal(), "elbow-A");
    let (d1, d2, d3) = (
        row_of(&c.role, 1, "d1"),
        row_of(&c.role, 1, "d2"),
        row_of(&c.role, 1, "d3"),
    );
    let (choice, _) = substitute(&capped, &c.t, &c.inverse, &c.t_pl, &c.candidates).unwrap();
    assert_eq!(choice.row, d1);
    assert!(choice.condition_bound > cond_t && choice.condition_bound < 1.01 * cond_t);
    // Without d1 among the candidates, both left make T′ worse than T: refused, and the refusal names both
    // figures.
    match substitute(&capped, &c.t, &c.inverse, &c.t_pl, &[d3, d2]) {
        Err(Refusal::NoSafeRow {
            condition,
            cap,
            in_force,
            ..
        }) => {
            assert_eq!(cap, 1e3);
            assert!(
                (in_force / cond_t - 1.0).abs() < 1e-9,
                "in force {in_force}"
            );
            assert!(
                condition > 1.5 * in_force,
                "closest row's cond(T') {condition}"
            );
        }
        other => panic!("expected a refusal, got {other:?}"),
    }
    // With the role's own cap the same limit goes through, as in case (a).
    assert!(
        substitute(
            &policy(Rule::RankSafe),
            &c.t,
            &c.inverse,
            &c.t_pl,
            &c.candidates
        )
        .is_ok()
    );
}
