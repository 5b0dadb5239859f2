//! Hostile input, generated (issue 7 item 6): the role, plant and scenario parsers and the plan validator under
//! random damage. A parser answers every damaged file with a value or with one line naming the problem, never a
//! panic; a role that loads either builds its plans or says why not. A valid plan with any one bit flipped (a
//! torn or corrupted copy) is refused, and so is one with any source field made non-finite, even resealed.

use fbc_contract::{Column, MotorState, Plan, PlanError};
use fbc_tests::M;
use fbc_tools::scenario::{DEFAULT_SCENARIO_TOML, Scenario};
use hal_sim::params::{DEFAULT_PLANT_TOML, PlantParams};
use proptest::prelude::*;
use std::mem::{offset_of, size_of};
use supervisor::plan::PlanBuilder;
use supervisor::role::{PAPER_ROLE_TOML, Role};
use supervisor::soft_loop::SoftLoop;

/// Values a careless or hostile editor puts where a number, a name or a list belongs.
const HOSTILE: &[&str] = &[
    "nan",
    "inf",
    "-inf",
    "-1.0",
    "0",
    "-0.0",
    "1e308",
    "1e-320",
    "99999999999999999999",
    "\"x\"",
    "\"\"",
    "[]",
    "[1.0, 2.0]",
    "[nan, 0.0, 0.0]",
    "{}",
    "true",
    "",
    "\"q(A,9)\"",
    "\"omega(Z,1)\"",
];

#[derive(Debug, Clone)]
enum Edit {
    /// The value of line `line` (mod the line count) becomes a hostile one.
    Value(usize, usize),
    /// The line goes.
    Delete(usize),
    /// The line twice.
    Duplicate(usize),
    /// A key nobody knows, after the line.
    UnknownKey(usize),
    /// Bytes from the file cut out at a position.
    Cut(usize, usize),
    /// A byte inserted at a position.
    Byte(usize, u8),
}

fn edit() -> impl Strategy<Value = Edit> {
    prop_oneof![
        4 => (any::<usize>(), 0..HOSTILE.len()).prop_map(|(l, v)| Edit::Value(l, v)),
        1 => any::<usize>().prop_map(Edit::Delete),
        1 => any::<usize>().prop_map(Edit::Duplicate),
        1 => any::<usize>().prop_map(Edit::UnknownKey),
        1 => (any::<usize>(), 1usize..40).prop_map(|(p, n)| Edit::Cut(p, n)),
        1 => (any::<usize>(), any::<u8>()).prop_map(|(p, b)| Edit::Byte(p, b)),
    ]
}

fn damage(text: &str, edits: &[Edit]) -> String {
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let mut bytes_edits = Vec::new();
    for e in edits {
        let n = lines.len().max(1);
        match *e {
            Edit::Value(l, v) => {
                let line = &mut lines[l % n];
                if let Some(eq) = line.find('=') {
                    let comment = line.find(" #").filter(|&c| c > eq).unwrap_or(line.len());
                    let tail = line[comment..].to_string();
                    *line = format!("{}= {}{}", &line[..eq], HOSTILE[v], tail);
                }
            }
            Edit::Delete(l) => {
                if !lines.is_empty() {
                    lines.remove(l % n);
                }
            }
            Edit::Duplicate(l) => {
                let line = lines[l % n].clone();
                lines.insert(l % n, line);
            }
            Edit::UnknownKey(l) => lines.insert(l % n + 1, "surprise = 1".to_string()),
            Edit::Cut(..) | Edit::Byte(..) => bytes_edits.push(e.clone()),
        }
    }
    let mut bytes = lines.join("\n").into_bytes();
    for e in bytes_edits {
        let n = bytes.len().max(1);
        match e {
            Edit::Cut(p, k) => {
                let p = p % n;
                let end = (p + k).min(bytes.len());
                bytes.drain(p..end);
            }
            Edit::Byte(p, b) => bytes.insert(p % (bytes.len() + 1), b),
            _ => unreachable!(),
        }
    }
    String::from_utf8_lossy(&bytes).into_owned()
}

/// `cases` per property in CI; `PROPTEST_CASES` sets more for a longer hunt. No regression files are written: a
/// failure prints its minimal input, which belongs in a named test.
fn config(cases: u32) -> ProptestConfig {
    let cases = std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(cases);
    ProptestConfig {
        cases,
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

fn one_line(e: &impl std::fmt::Display) -> Result<(), TestCaseError> {
    let text = e.to_string();
    prop_assert!(
        !text.is_empty() && !text.contains('\n'),
        "not one line: {text:?}"
    );
    Ok(())
}

proptest! {
    #![proptest_config(config(400))]

    /// A damaged role file is refused in one line, or it loads; then its plans build or are refused, in one line.
    #[test]
    fn damaged_role_files_are_refused_in_one_line(edits in prop::collection::vec(edit(), 1..4)) {
        let text = damage(PAPER_ROLE_TOML, &edits);
        match Role::from_toml(&text, "role.toml") {
            Err(e) => one_line(&e)?,
            Ok(role) => {
                let mut state = MotorState::<M>::zeroed();
                if role.machine.motors() == M {
                    state.theta.copy_from_slice(&role.machine.nominal_motor_angles());
                }
                let first = role.steps.first().map_or(1, |s| s.id);
                match PlanBuilder::new(role, 1e-4) {
                    Err(e) => one_line(&e)?,
                    Ok(b) => match SoftLoop::<M>::start(b, first, &state, 0.0) {
                        Err(e) => one_line(&e)?,
                        Ok(s) => prop_assert!(s.plan().validate().is_ok()),
                    },
                }
            }
        }
    }

    #[test]
    fn damaged_plant_files_are_refused_in_one_line(edits in prop::collection::vec(edit(), 1..4)) {
        if let Err(e) = PlantParams::from_toml(&damage(DEFAULT_PLANT_TOML, &edits), "plant.toml") {
            one_line(&e)?;
        }
    }

    #[test]
    fn damaged_scenarios_are_refused_in_one_line(edits in prop::collection::vec(edit(), 1..4)) {
        match Scenario::from_toml(&damage(DEFAULT_SCENARIO_TOML, &edits), "s.toml") {
            Err(e) => one_line(&e)?,
            Ok(mut s) => {
                if let Err(e) = s.check_against(&Role::paper()) {
                    one_line(&e)?;
                }
            }
        }
    }
}

fn valid_plan() -> Box<Plan<M>> {
    let p = fbc_tests::nominal_plan(&fbc_tests::paper_builder(), 3);
    p.validate().unwrap();
    p
}

/// The same plan in the factored form, with two substitutions, so that its corrections are in use.
fn valid_factored_plan() -> Box<Plan<M>> {
    use supervisor::plan::{FormChoice, PlanRequest, References, Substitution};
    let builder = fbc_tests::paper_builder().with_form(FormChoice::Factored);
    let b = &builder;
    let theta = b.role().machine.nominal_motor_angles();
    let step = b.role().step(2).unwrap();
    let refs = References::latch(step, &b.function_coordinates(step, &theta), &[0.0; M]);
    let mut p = Plan::<M>::boxed_zeroed();
    // the first pair of limits and rows that keeps T regular at this pose
    let pairs = (0..5)
        .flat_map(|a| (0..5).map(move |b| (a, b)))
        .filter(|(a, b)| a < b);
    let built = pairs
        .flat_map(|(a, b)| [(a, b, 16, 9), (a, b, 4, 1), (a, b, 7, 2)])
        .find(|&(a, b, r, q)| {
            let subs = [(a, r), (b, q)].map(|(limit, row)| Substitution {
                row,
                limit,
                side: 1.0,
            });
            let req = PlanRequest {
                step: 2,
                theta0: &theta,
                references: &refs,
                version: 1,
                linearised_tick: 0,
                built_ns: 0,
                substitutions: &subs,
            };
            builder.build(&req, &mut p).is_ok() && p.header.form == fbc_contract::PLAN_FACTORED
        });
    assert!(
        built.is_some(),
        "no pair of substitutions is regular at the nominal pose"
    );
    assert_eq!(p.header.form, fbc_contract::PLAN_FACTORED);
    assert_eq!(p.layers.corrections, 2);
    p.validate().unwrap();
    p
}

/// Offsets of the plan's bytes that hold values: all but the matrix columns' padding, the padding at the end
/// (`the_plan_has_no_other_padding_…` below checks that there is no other), and the other form's fields (a dense
/// plan's layers, a factored plan's matrices) with the room a factored plan's layers do not use.
fn value_bytes(p: &Plan<M>) -> Vec<usize> {
    let stride = size_of::<Column<M>>();
    let matrices = [
        offset_of!(Plan<M>, jacobian),
        offset_of!(Plan<M>, gain),
        offset_of!(Plan<M>, force_map),
    ];
    let layers = offset_of!(Plan<M>, layers);
    let layers_end = layers + size_of::<fbc_contract::Layers<M>>();
    let factored = p.header.form == fbc_contract::PLAN_FACTORED;
    let l = &p.layers;
    let k = l.corrections as usize;
    let mut unused: Vec<std::ops::Range<usize>> = Vec::new();
    if factored {
        unused.push(matrices[0]..layers);
        for base in [
            offset_of!(fbc_contract::Layers<M>, correction_rows),
            offset_of!(fbc_contract::Layers<M>, correction_cols),
        ]
        .map(|o| layers + o)
        {
            for c in 0..fbc_contract::MAX_CORRECTIONS {
                let col = base + c * stride;
                if c >= k {
                    unused.push(col..col + stride);
                } else {
                    unused.push(col + 8 * M..col + stride);
                }
            }
        }
        for (o, s) in [
            (offset_of!(fbc_contract::Layers<M>, functions), &l.functions),
            (offset_of!(fbc_contract::Layers<M>, forces), &l.forces),
            (offset_of!(fbc_contract::Layers<M>, lower), &l.lower),
            (offset_of!(fbc_contract::Layers<M>, upper), &l.upper),
        ] {
            let n = s.entries();
            let cap = fbc_contract::Sparse::<M>::CAPACITY;
            for (field, width) in [
                (offset_of!(fbc_contract::Sparse<M>, row), 4),
                (offset_of!(fbc_contract::Sparse<M>, col), 4),
                (offset_of!(fbc_contract::Sparse<M>, value), 8),
            ] {
                let at = layers + o + field;
                unused.push(at + width * n..at + width * cap);
            }
        }
    } else {
        unused.push(layers..layers_end);
    }
    let padding = |b: usize| {
        let in_column = matrices
            .into_iter()
            .any(|m| (m..m + M * stride).contains(&b) && (b - m) % stride >= 8 * M);
        in_column || b >= fields_size() || unused.iter().any(|r| r.contains(&b))
    };
    (0..size_of::<Plan<M>>()).filter(|&b| !padding(b)).collect()
}

/// Flips one bit of a value byte.
fn flip(p: &mut Plan<M>, byte: usize, bit: u32) {
    assert!(byte < size_of::<Plan<M>>());
    // SAFETY: `byte` is inside the plan and holds part of a u32, u64 or f64 (from `value_bytes`), for which every
    // bit pattern is a value; the plan is borrowed mutably for the write.
    unsafe { *(p as *mut Plan<M> as *mut u8).add(byte) ^= 1 << bit }
}

proptest! {
    #![proptest_config(config(2000))]

    /// One flipped bit anywhere, the checksum included: refused.
    #[test]
    fn a_plan_with_any_bit_flipped_is_refused(k in 0usize..1 << 20, bit in 0u32..8, factored: bool) {
        let mut p = if factored { valid_factored_plan() } else { valid_plan() };
        let bytes = value_bytes(&p);
        let byte = bytes[k % bytes.len()];
        flip(&mut p, byte, bit);
        prop_assert!(p.validate().is_err(), "bit {bit} of byte {byte} flipped and accepted (factored: {factored})");
    }

    /// Any source field non-finite and the plan resealed (a publisher's defect, not a torn copy): refused.
    #[test]
    fn a_resealed_plan_with_a_non_finite_field_is_refused(
        field in 0usize..15,
        index in 0usize..M * M,
        value in prop_oneof![Just(f64::NAN), Just(f64::INFINITY), Just(f64::NEG_INFINITY)],
    ) {
        let mut p = valid_plan();
        let i = index % M;
        match field {
            0 => p.theta0[i] = value,
            1 => p.x_f0[i] = value,
            2 => p.jacobian.set(i, index / M, value),
            3 => p.gain.set(i, index / M, value),
            4 => p.force_map.set(i, index / M, value),
            5 => p.functions.kp[i] = value,
            6 => p.functions.kv[i] = value,
            7 => p.functions.kf[i] = value,
            8 => p.functions.x_ref[i] = value,
            9 => p.functions.v_ref[i] = value,
            10 => p.functions.f_ref[i] = value,
            11 => p.motors.inertia[i] = value,
            12 => p.motors.tau_max[i] = value,
            13 => p.motors.coulomb[i] = value,
            _ => p.observer.dob_cutoff = value,
        }
        p.seal();
        let refused = matches!(p.validate(), Err(PlanError::NotFinite { .. } | PlanError::OutOfRange { .. }));
        prop_assert!(refused, "field {field}[{index}] = {value}: {:?}", p.validate());
    }
}

/// Sum of the field sizes, as declared in fbc_contract, with each matrix column padded to a multiple of four
/// values: a padding byte would be a bit flip the checksum cannot see (and need not: it carries nothing).
fn fields_size() -> usize {
    let header = 4 + 4 + 8 + 8 + 4 + 4 + 8 + 8 + 8 + 8;
    let certificate = 4 + 4 + 3 * 8;
    let observer = 8 * 8;
    let vectors = 3 * M * 8;
    let matrices = 3 * M * M.next_multiple_of(4) * 8;
    let functions = 4 * M * 4 + 8 * M * 8;
    let motors = 8 * M * 8;
    let layers = size_of::<fbc_contract::Layers<M>>();
    header + certificate + observer + vectors + matrices + layers + functions + motors
}

#[test]
fn the_plan_has_no_other_padding_for_the_bit_flip_property() {
    // the fields end to end, then what the plan's 32-byte alignment adds at the end
    assert_eq!(size_of::<Plan<M>>(), fields_size().next_multiple_of(32));
    let layers = size_of::<fbc_contract::Layers<M>>();
    assert_eq!(
        value_bytes(&valid_plan()).len(),
        fields_size() - 3 * M * (M.next_multiple_of(4) - M) * 8 - layers
    );
}
