//! Calibration (docs/calibration.md): an excitation's recording fitted against the role it ran with, and the
//! calibrated role, the report and the figure written. `supervisor identify` and `rt-launch identify` both end
//! here.

use crate::role::Role;
use fbc_identify::fit::{FitSettings, Identification};
use fbc_identify::{NominalModel, recording};
use std::path::{Path, PathBuf};

/// The role's nominal model as the fit needs it, for a recording made at `sample_period_s`.
pub fn nominal_model(role: &Role, sample_period_s: f64) -> Result<NominalModel, String> {
    Ok(NominalModel {
        robot: role.paper_arms("calibration")?.clone(),
        masses: role.masses,
        inertia: role.motors.inertia.clone(),
        coulomb: role.motors.coulomb.clone(),
        viscous: role.motors.viscous.clone(),
        friction_epsilon: role.motors.friction_epsilon,
        dob_cutoff: role.observer.dob_cutoff,
        sample_period_s,
    })
}

/// The files a calibration writes into its folder.
pub const OUTPUTS: [&str; 3] = ["role.toml", "identification.json", "fig_identification.png"];

/// What a calibration wrote.
#[derive(Debug, Clone)]
pub struct Calibration {
    pub role_path: PathBuf,
    pub report_path: PathBuf,
    pub figure_path: PathBuf,
    pub identification: Identification,
    /// The calibrated role, validated.
    pub role: Role,
    pub rfob_inertia_scale: f64,
    pub fit_s: f64,
}

/// The report beside the calibrated role: where the data came from and what the fit found.
#[derive(serde::Serialize)]
struct Report<'a> {
    recording: String,
    mode: &'a str,
    plant: &'a str,
    recorded_role: &'a str,
    output_role: String,
    excitation: &'a serde_json::Value,
    rfob_inertia_scale: f64,
    fit: &'a Identification,
}

/// Fits `recording` and writes `DIR/role.toml` (from `role_text`, the recorded role's text when `None`),
/// `DIR/identification.json` and `DIR/fig_identification.png`. Nothing is written unless the fit succeeds and the
/// calibrated role validates.
pub fn calibrate(
    recording_path: &Path,
    role_text: Option<(&str, &str)>,
    out_dir: &Path,
    settings: &FitSettings,
) -> Result<Calibration, String> {
    let started = std::time::Instant::now();
    let (header, samples) = recording::read(recording_path).map_err(|e| e.to_string())?;
    let recorded = Role::from_toml(
        &header.role_toml,
        &format!("{} (the role recorded in it)", recording_path.display()),
    )
    .map_err(|e| e.to_string())?;
    let (text, origin) = role_text.unwrap_or((&header.role_toml, &header.role_origin));
    let base = Role::from_toml(text, origin).map_err(|e| e.to_string())?;
    if base.machine != recorded.machine {
        return Err(format!(
            "{origin}: its [robot] geometry differs from the one the recording was made with ({}): a calibration \
             only carries over to the same machine",
            header.role_origin
        ));
    }
    if header.motors != recorded.motors() {
        return Err(format!(
            "{}: the recording has {} motors and its role {}",
            recording_path.display(),
            header.motors,
            recorded.motors()
        ));
    }
    let nominal = nominal_model(&recorded, header.sample_period_s)?;
    let ident = fbc_identify::identify(&nominal, &samples, settings).map_err(|e| e.to_string())?;
    let scale = fbc_identify::role_file::stable_rfob_scale(&ident);
    let provenance = format!(
        "{} ({}, {:.1} s)",
        recording_path.file_name().map_or_else(
            || recording_path.display().to_string(),
            |f| f.to_string_lossy().into_owned()
        ),
        header.mode,
        ident.duration_s
    );
    let calibrated = fbc_identify::role_file::calibrated_role(
        text,
        &ident,
        scale,
        &provenance,
        base.machine.robots(),
    )
    .map_err(|e| e.to_string())?;
    let role_path = out_dir.join("role.toml");
    let role = Role::from_toml(&calibrated, &role_path.display().to_string()).map_err(|e| {
        format!(
            "the calibrated role does not validate, so nothing was written: {e} (the fit's values are in \
             the report below; the excitation may be too weak for them)"
        )
    })?;
    std::fs::create_dir_all(out_dir).map_err(|e| format!("{}: {e}", out_dir.display()))?;
    let report_path = out_dir.join("identification.json");
    let report = Report {
        recording: recording_path.display().to_string(),
        mode: &header.mode,
        plant: &header.plant,
        recorded_role: &header.role_origin,
        output_role: role_path.display().to_string(),
        excitation: &header.excitation,
        rfob_inertia_scale: scale,
        fit: &ident,
    };
    let json = serde_json::to_string_pretty(&report).map_err(|e| e.to_string())?;
    std::fs::write(&report_path, json + "\n")
        .map_err(|e| format!("{}: {e}", report_path.display()))?;
    std::fs::write(&role_path, &calibrated).map_err(|e| format!("{}: {e}", role_path.display()))?;
    let figure_path = out_dir.join("fig_identification.png");
    let subtitle = format!(
        "{}: {} cycles {}, plant {}; residual RMS {:.2e} N·m of {:.2e}; {} of {} directions identified",
        provenance,
        ident.cycles,
        header.mode,
        header.plant,
        ident.residual_rms,
        ident.observer_rms,
        ident.directions_identified,
        ident.directions
    );
    fbc_identify::figure::write(&figure_path, &ident, base.machine.robots(), &subtitle)?;
    Ok(Calibration {
        role_path,
        report_path,
        figure_path,
        identification: ident,
        role,
        rfob_inertia_scale: scale,
        fit_s: started.elapsed().as_secs_f64(),
    })
}

/// The calibration as text for the console: the fit's quality, each family of parameters against its nominal
/// value, what the excitation could not separate, and the files.
pub fn render(c: &Calibration) -> String {
    use fbc_identify::Status;
    use fbc_identify::model::Parameter;
    use std::fmt::Write;
    let id = &c.identification;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "fit: {} cycles ({:.1} s){}, {} rows, {} restart{}; residual RMS {:.2e} N·m of the observers' {:.2e}; \
         condition {:.2e}, {} of {} directions identified (tolerance {:.0} %)",
        id.cycles,
        id.duration_s,
        if id.slow_cycles > 0 {
            format!(
                ", {} left out with a motor slower than {} rad/s",
                id.slow_cycles, id.min_speed
            )
        } else {
            String::new()
        },
        id.rows,
        id.restarts,
        if id.restarts == 1 { "" } else { "s" },
        id.residual_rms,
        id.observer_rms,
        id.condition,
        id.directions_identified,
        id.directions,
        100.0 * id.tolerance
    );
    let _ = writeln!(
        out,
        "{:<22} {:>12} {:>27} {:>10}  status",
        "parameter", "nominal", "identified", "±1σ"
    );
    type Family = (&'static str, fn(&Parameter) -> bool);
    let families: [Family; 3] = [
        ("motors.inertia", |p| matches!(p, Parameter::Inertia { .. })),
        ("motors.coulomb", |p| matches!(p, Parameter::Coulomb { .. })),
        ("motors.viscous", |p| matches!(p, Parameter::Viscous { .. })),
    ];
    let status = |s: &Status| match s {
        Status::Identified => "identified",
        Status::InCombination => "in combination",
        Status::NotIdentifiable => "not identifiable: nominal kept",
    };
    for (name, is) in families {
        let es: Vec<_> = id.parameters.iter().filter(|e| is(&e.parameter)).collect();
        if es.is_empty() {
            continue;
        }
        let span = |f: &dyn Fn(&&fbc_identify::fit::Estimate) -> f64| {
            es.iter()
                .map(f)
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
                    (a.min(v), b.max(v))
                })
        };
        let (nlo, nhi) = span(&|e| e.nominal);
        let (lo, hi) = span(&|e| e.identified);
        let rel = es
            .iter()
            .map(|e| e.std_error / e.identified.abs().max(f64::MIN_POSITIVE))
            .fold(0.0, f64::max);
        let rank = |s: &Status| match s {
            Status::Identified => 0,
            Status::InCombination => 1,
            Status::NotIdentifiable => 2,
        };
        let worst = es
            .iter()
            .map(|e| &e.status)
            .max_by_key(|s| rank(s))
            .unwrap_or(&Status::Identified);
        let nominal = if nlo == nhi {
            format!("{nlo:.4e}")
        } else {
            format!("{nlo:.3e}…")
        };
        let _ = writeln!(
            out,
            "{:<22} {:>12} {:>27} {:>10}  {} ({} motors)",
            name,
            nominal,
            format!("{lo:.4e} … {hi:.4e}"),
            format!("≤ {:.2} %", 100.0 * rel),
            status(worst),
            es.len()
        );
    }
    for e in id
        .parameters
        .iter()
        .filter(|e| matches!(e.parameter, Parameter::Mass { .. }))
    {
        let sigma = if e.status == Status::NotIdentifiable {
            "—".to_string()
        } else {
            format!("{:.2e}", e.std_error)
        };
        let mut s = status(&e.status).to_string();
        if e.status == Status::InCombination {
            s += &format!(" with {}", e.combined_with.join(", "));
        }
        let _ = writeln!(
            out,
            "{:<22} {:>12} {:>27} {:>10}  {s}",
            e.name,
            format!("{:.4} {}", e.nominal, e.unit),
            format!("{:.4} {}", e.identified, e.unit),
            sigma
        );
    }
    for g in &id.combinations {
        let _ = writeln!(
            out,
            "{:<22} {:>12} {:>27} {:>10}  {} ({})",
            g.name,
            format!("{:.4} kg", g.nominal),
            format!("{:.4} kg", g.identified),
            if g.identifiable {
                format!("{:.2e}", g.std_error)
            } else {
                "—".into()
            },
            if g.identifiable {
                "identified"
            } else {
                "not identifiable"
            },
            g.meaning
        );
    }
    for u in &id.unidentified {
        let ps: Vec<String> = u
            .parameters
            .iter()
            .map(|(n, w)| format!("{n} {:.0} %", 100.0 * w))
            .collect();
        let _ = writeln!(
            out,
            "not identified: a direction of standard error {:.2e} (in parameter scales) along {}",
            u.std_error,
            ps.join(", ")
        );
    }
    if c.rfob_inertia_scale.is_finite() {
        let _ = writeln!(
            out,
            "observer.rfob_inertia_scale = {:.4}: the RFOB removes that much of the identified J, the stable side",
            c.rfob_inertia_scale
        );
    }
    let _ = writeln!(out, "fitted in {:.1} s", c.fit_s);
    out
}
