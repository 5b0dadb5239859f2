//! The calibrated role: the input role's text with the identified values written over the nominal ones, each
//! commented with where it came from. Everything else in the file, comments included, is kept as it was.

use crate::IdentifyError;
use crate::fit::{Identification, Status};
use crate::model::{MASSES, Parameter};

/// Marks the comment lines this module writes, so that a role calibrated again does not pile them up.
const MARK: &str = "# identified:";

/// The fraction of the identified J that the RFOB removes after a calibration: below the true J by the
/// identification's accuracy (2 %, docs/calibration.md) and three standard errors of the worst motor, so that the
/// force laws stay on the stable side (J_f < J) of the RFOB's inertia error.
pub fn stable_rfob_scale(ident: &Identification) -> f64 {
    const ACCURACY: f64 = 0.02;
    let worst = ident
        .parameters
        .iter()
        .filter(|e| matches!(e.parameter, Parameter::Inertia { .. }))
        .map(|e| {
            if e.status == Status::Identified && e.identified > 0.0 {
                3.0 * e.std_error / e.identified
            } else {
                // an inertia the excitation did not pin down keeps the uncalibrated margin
                f64::INFINITY
            }
        })
        .fold(0.0, f64::max);
    if worst.is_finite() {
        1.0 - ACCURACY - worst
    } else {
        f64::NAN
    }
}

/// `text` (a role file) with the identified motor parameters, masses and the RFOB's inertia scale, each
/// commented. `provenance` says where the values came from (it goes into every comment). A parameter that is not
/// identifiable keeps its line, with a comment that says so. `rfob_scale` NaN keeps the role's.
pub fn calibrated_role(
    text: &str,
    ident: &Identification,
    rfob_scale: f64,
    provenance: &str,
    arms: usize,
) -> Result<String, IdentifyError> {
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let motors = ident.motors;
    for (key, pick) in [
        ("inertia", 0usize),
        ("coulomb", 1usize),
        ("viscous", 2usize),
    ] {
        let estimates: Vec<_> = (0..motors)
            .map(|motor| {
                let p = match pick {
                    0 => Parameter::Inertia { motor },
                    1 => Parameter::Coulomb { motor },
                    _ => Parameter::Viscous { motor },
                };
                ident
                    .estimate(p)
                    .ok_or_else(|| IdentifyError::RoleFile(format!("no estimate of {}", p.name())))
            })
            .collect::<Result<_, _>>()?;
        let unit = estimates[0].unit;
        let any_identified = estimates
            .iter()
            .any(|e| e.status != Status::NotIdentifiable);
        if !any_identified {
            set_comment(
                &mut lines,
                "motors",
                key,
                &format!("{MARK} not identifiable from {provenance}; the nominal value is kept"),
            );
            continue;
        }
        let nominal: Vec<f64> = estimates.iter().map(|e| e.nominal).collect();
        let (lo, hi) = span(&nominal);
        let was = if lo == hi {
            format!("{lo:e}")
        } else {
            format!("{lo:e} to {hi:e}")
        };
        let worst_rel = estimates
            .iter()
            .map(|e| e.std_error / e.identified.abs().max(f64::MIN_POSITIVE))
            .fold(0.0, f64::max);
        let mut new = vec![format!(
            "{MARK} {key} per motor [{unit}] from {provenance}; nominal {was}; standard errors at most {:.2} %",
            100.0 * worst_rel
        )];
        new.push(format!("{key} = ["));
        for arm in 0..arms.max(1) {
            let per = motors / arms.max(1);
            let row: Vec<String> = estimates[arm * per..(arm + 1) * per]
                .iter()
                .map(|e| format!("{:.6e}", e.identified))
                .collect();
            new.push(format!("    {},  # arm {}", row.join(", "), arm_name(arm)));
        }
        new.push("]".to_string());
        set_key(&mut lines, "motors", key, new);
    }
    for mass in MASSES {
        let Some(e) = ident.estimate(Parameter::Mass { mass }) else {
            continue;
        };
        match e.status {
            Status::NotIdentifiable => set_comment(
                &mut lines,
                "robot",
                mass.key(),
                &format!("{MARK} not identifiable from {provenance}; the nominal value is kept"),
            ),
            Status::Identified | Status::InCombination => {
                let how = if e.status == Status::Identified {
                    format!("± {:.3e}", e.std_error)
                } else {
                    format!(
                        "only in combination with {}: the nominal value moved least to match it",
                        e.combined_with.join(", ")
                    )
                };
                set_key(
                    &mut lines,
                    "robot",
                    mass.key(),
                    vec![
                        format!(
                            "{MARK} from {provenance}, nominal {:e} {}; {how}",
                            e.nominal, e.unit
                        ),
                        format!("{} = {:.6e}", mass.key(), e.identified),
                    ],
                );
            }
        }
    }
    if rfob_scale.is_finite() {
        set_key(
            &mut lines,
            "observer",
            "rfob_inertia_scale",
            vec![
                format!(
                    "{MARK} below the identified J by its accuracy and three standard errors (docs/calibration.md)"
                ),
                format!("rfob_inertia_scale = {rfob_scale:.4}"),
            ],
        );
    }
    let mut out = lines.join("\n");
    out.push('\n');
    Ok(out)
}

fn arm_name(i: usize) -> String {
    fbc_model::ArmName(i).to_string()
}

fn span(v: &[f64]) -> (f64, f64) {
    v.iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        })
}

/// The line range of section `[name]`'s body: from after its header to before the next header, or None.
fn section(lines: &[String], name: &str) -> Option<(usize, usize)> {
    let header = format!("[{name}]");
    let start = lines.iter().position(|l| {
        let t = l.trim_start();
        t.starts_with(&header) && !t.starts_with("[[")
    })?;
    let mut depth = 0i32;
    let mut end = lines.len();
    for (i, l) in lines.iter().enumerate().skip(start + 1) {
        let code = l.split('#').next().unwrap_or("");
        if depth == 0 && code.trim_start().starts_with('[') {
            end = i;
            break;
        }
        depth += brackets(code);
    }
    Some((start + 1, end))
}

/// '[' minus ']' in a line's code.
fn brackets(code: &str) -> i32 {
    code.chars()
        .map(|c| match c {
            '[' => 1,
            ']' => -1,
            _ => 0,
        })
        .sum()
}

/// Where `key = …` is in a section: its first and last line (a multi-line array spans several), and the first
/// line of the comments this module wrote above it.
fn find_key(lines: &[String], body: (usize, usize), key: &str) -> Option<(usize, usize, usize)> {
    let mut i = body.0;
    while i < body.1 {
        let code = lines[i].split('#').next().unwrap_or("");
        let is_key = code
            .trim_start()
            .strip_prefix(key)
            .is_some_and(|rest| rest.trim_start().starts_with('='));
        if is_key {
            let mut depth = brackets(code);
            let mut end = i;
            while depth > 0 && end + 1 < lines.len() {
                end += 1;
                depth += brackets(lines[end].split('#').next().unwrap_or(""));
            }
            let mut first = i;
            while first > body.0 && lines[first - 1].trim_start().starts_with(MARK) {
                first -= 1;
            }
            return Some((first, i, end));
        }
        i += 1;
    }
    None
}

/// Replaces `key`'s lines in `[section]` (or adds them, and the section) with `new`.
fn set_key(lines: &mut Vec<String>, section_name: &str, key: &str, new: Vec<String>) {
    match section(lines, section_name) {
        Some(body) => match find_key(lines, body, key) {
            Some((first, _, end)) => {
                lines.splice(first..=end, new);
            }
            None => {
                lines.splice(body.0..body.0, new);
            }
        },
        None => {
            // before the first array of tables, so that the new table does not land inside one
            let at = lines
                .iter()
                .position(|l| l.trim_start().starts_with("[["))
                .unwrap_or(lines.len());
            let mut block = vec![format!("[{section_name}]")];
            block.extend(new);
            block.push(String::new());
            lines.splice(at..at, block);
        }
    }
}

/// Puts a comment above `key` in `[section]`, where the key is written; a key left to its default gets none.
fn set_comment(lines: &mut Vec<String>, section_name: &str, key: &str, comment: &str) {
    let Some(body) = section(lines, section_name) else {
        return;
    };
    if let Some((first, line, _)) = find_key(lines, body, key) {
        lines.splice(first..line, [comment.to_string()]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_replaced_added_and_multi_line_arrays_spanned() {
        let text = "name = \"x\"\n[motors]\ninertia = 2e-5   # J\ntau_max = 0.1\n\n[robot]\narms = 3\n\n[[step]]\nstep = 1\n";
        let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
        set_key(
            &mut lines,
            "motors",
            "inertia",
            vec![
                format!("{MARK} a"),
                "inertia = [".into(),
                "  1, 2,".into(),
                "]".into(),
            ],
        );
        set_key(&mut lines, "motors", "coulomb", vec!["coulomb = 3".into()]);
        set_key(
            &mut lines,
            "observer",
            "rfob_inertia_scale",
            vec!["rfob_inertia_scale = 0.9".into()],
        );
        // again: the marked comment and the whole array go
        set_key(
            &mut lines,
            "motors",
            "inertia",
            vec![format!("{MARK} b"), "inertia = [4, 5]".into()],
        );
        let out = lines.join("\n");
        assert_eq!(
            out,
            "name = \"x\"\n[motors]\ncoulomb = 3\n# identified: b\ninertia = [4, 5]\ntau_max = 0.1\n\n[robot]\narms = 3\n\n[observer]\nrfob_inertia_scale = 0.9\n\n[[step]]\nstep = 1"
        );
        let parsed: Result<toml::Table, _> = out.parse();
        assert!(parsed.is_ok(), "{parsed:?}");
    }
}
