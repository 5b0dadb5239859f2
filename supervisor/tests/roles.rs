//! Role files: the shipped paper role is well-formed and full rank; bad files are refused with one line that
//! names the problem.

use fbc_contract::Law;
use supervisor::role::{PAPER_ROLE_TOML, Role, RoleError};

fn load(text: &str) -> Result<Role, RoleError> {
    Role::from_toml(text, "test.toml")
}

/// docs/control.md §6.1: rank 18 in Steps 1–4, condition bounded (about 1.7e3 at the nominal pose, docs/control.md §4).
#[test]
fn paper_role_has_rank_18_and_bounded_condition_in_every_step() {
    let role = Role::paper();
    assert_eq!(role.motors(), 18);
    assert_eq!(
        role.steps.iter().map(|s| s.id).collect::<Vec<_>>(),
        vec![1, 2, 3, 4]
    );
    for s in &role.steps {
        assert_eq!(s.nominal.rank, 18, "step {}", s.id);
        assert!(
            s.nominal.condition > 1.0e3 && s.nominal.condition < 3.0e3,
            "step {}: cond {}",
            s.id,
            s.nominal.condition
        );
    }
}

/// Table I: the laws and priorities of each step.
#[test]
fn paper_role_is_table_one() {
    let role = Role::paper();
    let law = |step: u32, name: &str| {
        let s = role.step(step).unwrap();
        s.functions
            .iter()
            .find(|f| f.name == name)
            .map(|f| (f.law, f.priority))
            .unwrap()
    };
    assert_eq!(law(1, "d1"), (Law::SpringCoupling, 1));
    assert_eq!(law(2, "d1"), (Law::Grasp, 1));
    assert_eq!(law(3, "z2"), (Law::SpringCoupling, 5));
    assert_eq!(law(4, "z1"), (Law::SpringCoupling, 6));
    assert_eq!(law(4, "z2"), (Law::RigidCoupling, 5));
    assert_eq!(law(1, "th1"), (Law::RigidCoupling, 9));
    assert_eq!(law(2, "s9"), (Law::VelocityControl, 18));
    let f = &role.step(1).unwrap().functions[0];
    assert_eq!((f.kp, f.kv, f.kf), (600.0, 70.0, 8.0)); // Table II, K_s = K_p by default
    let gr = role.step(2).unwrap().functions[0].grasp.unwrap();
    assert_eq!((gr.force, gr.ramp_s), (9.0, 0.2));
    assert_eq!(role.step(2).unwrap().functions[9].v_ref, 200.0);
}

#[test]
fn missing_step_is_named_with_the_existing_ones() {
    let e = Role::paper().step(7).unwrap_err();
    assert_eq!(e, "role \"paper\" has no step 7 (it has 1, 2, 3, 4)");
}

/// The paper's rule after eq. (9): dependent functions are refused, naming the step and the functions.
#[test]
fn dependent_functions_refused_naming_step_and_functions() {
    // th3 := 2 th(A) − 2 th(B) = 2 · th2 in Steps 1 and 2: two parallel rows.
    let text = PAPER_ROLE_TOML.replacen(
        "{ name = \"th3\", coordinate = \"th(A) - th(C)\",",
        "{ name = \"th3\", coordinate = \"2*th(A) - 2*th(B)\",",
        2,
    );
    let e = load(&text).unwrap_err();
    match &e {
        RoleError::Dependent {
            step,
            rank,
            functions,
            ..
        } => {
            assert_eq!((*step, *rank), (1, 17));
            assert_eq!(functions, &vec!["th2".to_string(), "th3".to_string()]);
        }
        other => panic!("expected Dependent, got {other:?}"),
    }
    let msg = e.to_string();
    assert!(
        msg.contains("step 1") && msg.contains("th2, th3") && !msg.contains('\n'),
        "{msg}"
    );
}

#[test]
fn three_way_dependence_names_all_three() {
    // d3 := 2 d(A) + d(C) = d1 + d2: three rows that combine to zero, none parallel to another.
    let text = PAPER_ROLE_TOML.replacen(
        "{ name = \"d3\",  coordinate = \"d(A) - d(C)\",",
        "{ name = \"d3\",  coordinate = \"2*d(A) + d(C)\",",
        1,
    );
    match load(&text).unwrap_err() {
        RoleError::Dependent {
            step: 1,
            rank: 17,
            functions,
            ..
        } => assert_eq!(functions, vec!["d1", "d2", "d3"]),
        other => panic!("expected Dependent in step 1, got {other:?}"),
    }
}

#[test]
fn unknown_key_refused_with_line_and_key() {
    let text = PAPER_ROLE_TOML.replacen("[observer]", "[observer]\nfrobnicate = 3", 1);
    let msg = load(&text).unwrap_err().to_string();
    assert!(msg.starts_with("test.toml:"), "{msg}");
    assert!(msg.contains("frobnicate"), "{msg}");
    assert!(!msg.contains('\n'), "{msg}");
    let text = PAPER_ROLE_TOML.replacen(
        "law = \"SC\", priority = 1 }",
        "law = \"SC\", priority = 1, gain = 2 }",
        1,
    );
    let msg = load(&text).unwrap_err().to_string();
    assert!(msg.contains("gain"), "{msg}");
}

#[test]
fn bad_values_refused() {
    let cases = [
        (
            PAPER_ROLE_TOML.replacen("inertia = 2e-5", "inertia = -2e-5", 1),
            "motors.inertia",
        ),
        (
            PAPER_ROLE_TOML.replacen("kp = 600.0", "kp = nan", 1),
            "gains.kp",
        ),
        (
            PAPER_ROLE_TOML.replacen("dob_cutoff = 30.0", "dob_cutoff = inf", 1),
            "observer.dob_cutoff",
        ),
        (
            PAPER_ROLE_TOML.replacen(
                "law = \"RC\", priority = 2 }",
                "law = \"RC\", priority = 3 }",
                1,
            ),
            "priority 3 used twice",
        ),
        (
            PAPER_ROLE_TOML.replacen(
                "law = \"RC\", priority = 2 }",
                "law = \"RC\", priority = 2, force = 3.0 }",
                1,
            ),
            "`force` does not apply to law RC",
        ),
        (
            PAPER_ROLE_TOML.replacen(
                "law = \"RC\", priority = 2 }",
                "law = \"RC\", priority = 2, kv = -1.0 }",
                1,
            ),
            "`kv` = -1 must be finite and >= 0",
        ),
        (
            PAPER_ROLE_TOML.replacen("\"d(A) - d(B)\"", "\"d(A) - d(Q)\"", 1),
            "no arm \"Q\"",
        ),
        (
            PAPER_ROLE_TOML.replacen(
                "law = \"RC\", priority = 2 }",
                "law = \"PD\", priority = 2 }",
                1,
            ),
            "PD",
        ),
        (
            PAPER_ROLE_TOML.replacen("arms = 3", "arms = 4", 1),
            "has 18 functions; a square cooperative Jacobian needs exactly 24",
        ),
        (
            PAPER_ROLE_TOML.replacen(
                "nominal_joints = [0.0, 0.45102681179626236, -0.9020536235925247]",
                "nominal_joints = [0.0, 0.0, 0.0]",
                1,
            ),
            "singular",
        ),
        (
            PAPER_ROLE_TOML.replacen("step = 2", "step = 1", 1),
            "step 1 is defined twice",
        ),
        (
            PAPER_ROLE_TOML.replacen("priority = 1 }", "priority = \"high\" }", 1),
            "invalid type",
        ),
        ("name = \"x\"".to_string(), "no [[step]]"),
        ("this is not toml".to_string(), "test.toml:1:"),
    ];
    for (text, needle) in cases {
        let e = load(&text).expect_err(needle);
        let msg = e.to_string();
        assert!(msg.contains(needle), "expected {needle:?} in: {msg}");
        assert!(!msg.contains('\n'), "one line: {msg}");
    }
}

#[test]
fn shipped_file_equals_compiled_in_copy() {
    let on_disk =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../roles/paper.toml"))
            .unwrap();
    assert_eq!(on_disk, PAPER_ROLE_TOML);
    assert_eq!(
        Role::load(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../roles/paper.toml"
        )))
        .unwrap()
        .steps,
        Role::paper().steps
    );
}

/// The generalised paper role states Table I for three arms, with the paper's step names and gains (the Step 3
/// compensation included), and builds rank-M roles for 12 and 48 arms, whose z2 has no compensation.
#[test]
fn paper_pattern_scales_to_many_arms() {
    use supervisor::role::paper_pattern_toml;
    let three = load(&paper_pattern_toml(3)).unwrap();
    let paper = Role::paper();
    assert_eq!(three.steps.len(), paper.steps.len());
    for (a, b) in three.steps.iter().zip(&paper.steps) {
        assert_eq!(a.function_matrix, b.function_matrix, "step {}", a.id);
        assert_eq!(a.name, b.name, "step {}", a.id);
        let strip = |s: &supervisor::role::Step| {
            s.functions
                .iter()
                .map(|f| {
                    (
                        f.name.clone(),
                        f.law,
                        f.priority,
                        f.kp,
                        f.spring,
                        f.kv,
                        f.kf,
                    )
                })
                .collect::<Vec<_>>()
        };
        assert_eq!(strip(a), strip(b), "step {}", a.id);
    }
    for arms in [12, 48] {
        let role = load(&paper_pattern_toml(arms)).unwrap();
        assert_eq!(role.motors(), 6 * arms);
        for s in &role.steps {
            assert_eq!(s.nominal.rank, 6 * arms, "{arms} arms, step {}", s.id);
            for f in s.functions.iter().filter(|f| f.spring.is_some()) {
                assert_eq!(
                    Some(f.kp),
                    f.spring,
                    "{arms} arms, step {}, {}",
                    s.id,
                    f.name
                );
            }
        }
    }
}
