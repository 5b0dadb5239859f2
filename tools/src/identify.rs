//! `rt-launch identify` (docs/calibration.md): the excitation run with the hand empty and recorded cycle by
//! cycle, then fitted and the calibrated role written, by the same code `supervisor identify` runs on a
//! recording made anywhere.

use crate::in_process::{Hooks, RunOutput, RunSettings, run_with};
use crate::realtime::{Notice, RealtimeSettings, Sources};
use crate::scenario::Scenario;
use fbc_contract::{HAL_RUNNING, HalStatus, Telemetry};
use fbc_identify::recording::{FLAG_COMMAND_LATE, FLAG_STOPPED};
use fbc_identify::recording::{Header, Writer};
use fbc_process::ipc::MOTORS;
use hal_sim::params::PlantParams;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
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
        push_robots: Vec::new(),
        inserts: Vec::new(),
        hands: Vec::new(),
        hand_robots: Vec::new(),
        walls: Vec::new(),
        wall_robots: Vec::new(),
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

/// The recording's flags for hal-sim's status of a tick: the torque applied over the period before it was not the
/// answer to the tick before (rt-core late, hal-sim held the last torque), or the drives were not running. The
/// fit restarts its replay of the observer at such a sample (fbc_identify::fit).
pub fn flags(h: &HalStatus<MOTORS>) -> u64 {
    let mut f = 0;
    if h.mode != HAL_RUNNING {
        f |= FLAG_STOPPED;
    }
    if h.tick > 0 && h.command_tick + 1 != h.tick {
        f |= FLAG_COMMAND_LATE;
    }
    f
}

/// What a real-time recording counted.
#[derive(Debug, Default, Clone, Copy)]
pub struct RealtimeCounts {
    pub samples: u64,
    pub late: u64,
    pub stopped: u64,
}

/// Runs the excitation of `role` (whose file reads `role_text`) on the real processes — hal-sim, rt-core and a
/// supervisor that runs the excitation itself (`supervisor run --excite`) — and records every tick both reported
/// into `dir/identification.mcap`, each flagged as [`flags`] says. `settings.excitation` is set here.
#[allow(clippy::too_many_arguments)]
pub fn record_realtime(
    role: &Role,
    role_text: &str,
    sources: &Sources,
    plant_origin: &str,
    excitation: &ExcitationSettings,
    settings: &RealtimeSettings,
    dir: &Path,
    stop: &AtomicBool,
    progress: impl FnMut(f64),
    notice: impl FnMut(Notice),
) -> Result<(PathBuf, RunOutput, RealtimeCounts), String> {
    let (with_step, ex) = Excitation::for_role(role, excitation).map_err(|e| e.to_string())?;
    let scenario = scenario(&ex);
    let mode = settings.clock.name();
    let path = dir.join(RECORDING);
    let mut writer = Writer::create(
        &path,
        &header(role, role_text, &ex, settings.rate_hz, mode, plant_origin),
    )
    .map_err(|e| e.to_string())?;
    let mut counts = RealtimeCounts::default();
    let mut sink = |h: &HalStatus<MOTORS>, tel: &Telemetry<MOTORS>| {
        let f = flags(h);
        counts.samples += 1;
        counts.late += (f & FLAG_COMMAND_LATE != 0) as u64;
        counts.stopped += (f & FLAG_STOPPED != 0) as u64;
        writer
            .push(h.tick, f, &h.theta[..], &h.omega[..], &tel.tau_dis[..])
            .map_err(|e| e.to_string())
    };
    let settings = RealtimeSettings {
        excitation: Some(excitation.clone()),
        ..settings.clone()
    };
    let out = crate::realtime::run_with(
        &with_step,
        sources,
        &scenario,
        &settings,
        scenario.duration,
        stop,
        progress,
        notice,
        Some(&mut sink),
    )?;
    writer.finish().map_err(|e| e.to_string())?;
    Ok((path, out, counts))
}

#[cfg(test)]
mod tests {
    use super::*;
    use fbc_contract::{HAL_SAFE_STOP, HAL_WAITING};

    fn status(tick: u64, command_tick: u64, mode: u64) -> HalStatus<MOTORS> {
        HalStatus {
            tick,
            command_tick,
            mode,
            ..HalStatus::zeroed()
        }
    }

    #[test]
    fn a_sample_is_flagged_when_its_period_ran_on_another_command_or_stopped() {
        // on time: the torque over (k−1, k] answered the state of k − 1
        assert_eq!(flags(&status(10, 9, HAL_RUNNING)), 0);
        assert_eq!(flags(&status(0, 0, HAL_RUNNING)), 0);
        // rt-core late: hal-sim held the torque that answered k − 2
        assert_eq!(flags(&status(10, 8, HAL_RUNNING)), FLAG_COMMAND_LATE);
        assert_eq!(flags(&status(10, 9, HAL_SAFE_STOP)), FLAG_STOPPED);
        assert_eq!(
            flags(&status(10, 3, HAL_WAITING)),
            FLAG_STOPPED | FLAG_COMMAND_LATE
        );
    }
}
