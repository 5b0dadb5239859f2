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

/// Offsets of the plan's bytes that hold values: all but the matrix columns' padding and the padding at the end
/// (`the_plan_has_no_other_padding_…` below checks that there is no other).
fn value_bytes() -> Vec<usize> {
    let stride = size_of::<Column<M>>();
    let padding = |k: usize| {
        let in_column = [
            offset_of!(Plan<M>, jacobian),
            offset_of!(Plan<M>, gain),
            offset_of!(Plan<M>, force_map),
        ]
        .into_iter()
        .any(|m| (m..m + M * stride).contains(&k) && (k - m) % stride >= 8 * M);
        in_column || k >= fields_size()
    };
    (0..size_of::<Plan<M>>()).filter(|&k| !padding(k)).collect()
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
    fn a_plan_with_any_bit_flipped_is_refused(k in 0usize..1 << 20, bit in 0u32..8) {
        let bytes = value_bytes();
        let byte = bytes[k % bytes.len()];
        let mut p = valid_plan();
        flip(&mut p, byte, bit);
        prop_assert!(p.validate().is_err(), "bit {bit} of byte {byte} flipped and accepted");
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
    header + certificate + observer + vectors + matrices + functions + motors
}

#[test]
fn the_plan_has_no_other_padding_for_the_bit_flip_property() {
    // the fields end to end, then what the plan's 32-byte alignment adds at the end
    assert_eq!(size_of::<Plan<M>>(), fields_size().next_multiple_of(32));
    assert_eq!(
        value_bytes().len(),
        fields_size() - 3 * M * (M.next_multiple_of(4) - M) * 8
    );
}
