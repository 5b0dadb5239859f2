//! `rt-launch identify` (docs/calibration.md): the excitation run with the hand empty and recorded cycle by
//! cycle, then fitted and the calibrated role written, by the same code `supervisor identify` runs on a
//! recording made anywhere.

use crate::in_process::{Hooks, RunOutput, RunSettings, run_with};
use crate::scenario::Scenario;
use fbc_identify::recording::{Header, Writer};
use hal_sim::params::PlantParams;
use std::path::{Path, PathBuf};
use supervisor::excitation::{Excitation, ExcitationSettings};
use supervisor::role::Role;

/// The recording's file name in the run folder.
pub const RECORDING: &str = "identification.mcap";

/// The scenario an excitation runs as: its step from the start, nothing inserted, nobody pushing.
pub fn scenario(ex: &Excitation) -> Scenario {
    let sum_speed = ex
        .step
        .functions
        .iter()
        .find(|f| f.law == fbc_contract::Law::VelocityControl)
        .map_or(0.0, |f| f.v_ref);
    Scenario {
        origin: "the identification's excitation".into(),
        duration: ex.settings.duration_s,
        initial_step: ex.step_id(),
        sum_speed,
        settle: 0.0,
        steps: Vec::new(),
        pushes: Vec::new(),
        inserts: Vec::new(),
    }
}

/// What the recording's header says about the run, before it starts.
pub fn header(
    role: &Role,
    role_text: &str,
    ex: &Excitation,
    rate_hz: f64,
    mode: &str,
    plant: &str,
) -> Header {
    Header::new(
        role.motors(),
        1.0 / rate_hz,
        role_text.to_string(),
        role.origin.clone(),
        mode.to_string(),
        plant.to_string(),
        ex.describe(),
    )
}

/// Runs the excitation of `role` (whose file reads `role_text`) on `plant` in process and records it into
/// `dir/identification.mcap`.
#[allow(clippy::too_many_arguments)]
pub fn record_in_process<const M: usize>(
    role: &Role,
    role_text: &str,
    plant: PlantParams,
    plant_origin: &str,
    excitation: &ExcitationSettings,
    settings: &RunSettings,
    dir: &Path,
    progress: impl FnMut(f64),
) -> Result<(PathBuf, RunOutput), String> {
    let (with_step, ex) = Excitation::for_role(role, excitation).map_err(|e| e.to_string())?;
    let scenario = scenario(&ex);
    let path = dir.join(RECORDING);
    let mut writer = Writer::create(
        &path,
        &header(
            role,
            role_text,
            &ex,
            settings.rate_hz,
            "in-process",
            plant_origin,
        ),
    )
    .map_err(|e| e.to_string())?;
    let mut sink = |state: &fbc_contract::MotorState<M>, tel: &fbc_contract::Telemetry<M>| {
        writer
            .push(
                state.tick,
                0,
                &state.theta[..],
                &state.omega[..],
                &tel.tau_dis[..],
            )
            .map_err(|e| e.to_string())
    };
    let hooks = Hooks {
        excitation: Some(ex),
        on_cycle: Some(&mut sink),
    };
    let out = run_with::<M>(
        with_step,
        plant,
        &scenario,
        settings,
        scenario.duration,
        progress,
        hooks,
    )
    .map_err(|e| e.to_string())?;
    writer.finish().map_err(|e| e.to_string())?;
    Ok((path, out))
}
