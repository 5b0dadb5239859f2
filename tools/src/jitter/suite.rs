//! `rt-jitter suite`: the baseline and the system at 1, 10 and 20 kHz with each wait strategy; one JSON file and one
//! markdown table. The kernel, plan building and substitution are the divan benches' (`cargo bench -p fbc-tools`).

use super::report::{Machine, SuiteReport, SuiteRun, suite_markdown};
use super::run::run_and_compare;
use super::system::SystemSettings;
use fbc_timing::StopAfter;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Runs the suite, `duration` per configuration, into `out`; returns the markdown it wrote.
pub fn run(
    duration: Duration,
    out: &Path,
    bin_dir: Option<PathBuf>,
    pong_exe: &Path,
    stop: &'static AtomicBool,
) -> Result<String, String> {
    crate::realtime::binaries(bin_dir.as_deref())?;
    std::fs::create_dir_all(out).map_err(|e| format!("cannot create {}: {e}", out.display()))?;
    let configs: Vec<(f64, &str)> = [1_000.0, 10_000.0, 20_000.0]
        .iter()
        .flat_map(|&r| ["hybrid", "spin", "event"].map(|w| (r, w)))
        .collect();
    let mut runs = Vec::new();
    for (k, &(rate_hz, wait)) in configs.iter().enumerate() {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        eprintln!(
            "rt-jitter suite: [{}/{}] {rate_hz:.0} Hz, {wait} wait",
            k + 1,
            configs.len()
        );
        let s = SystemSettings {
            rate_hz,
            wait: wait.to_string(),
            priorities: Some(crate::realtime::priorities(
                crate::realtime::DEFAULT_PRIORITY,
            )),
            cpus: crate::realtime::default_cpus(),
            // a measurement is not cut short by a safe stop
            stop_after: StopAfter::Seconds(60.0),
            bin_dir: bin_dir.clone(),
        };
        runs.push(match run_and_compare(&s, duration, pong_exe, stop, None) {
            Ok((r, _, _)) => SuiteRun::Done(Box::new(r)),
            Err(error) => SuiteRun::Failed {
                rate_hz,
                wait: wait.to_string(),
                error,
            },
        });
    }
    let report = SuiteReport {
        machine: Machine::this(),
        duration_s: duration.as_secs_f64(),
        runs,
    };
    let json_path = out.join("suite.json");
    std::fs::write(
        &json_path,
        serde_json::to_string_pretty(&report).map_err(|e| e.to_string())? + "\n",
    )
    .map_err(|e| format!("cannot write {}: {e}", json_path.display()))?;
    let md = suite_markdown(&report);
    let md_path = out.join("suite.md");
    std::fs::write(&md_path, &md)
        .map_err(|e| format!("cannot write {}: {e}", md_path.display()))?;
    Ok(format!(
        "{md}json      {}\nmarkdown  {}\n",
        json_path.display(),
        md_path.display()
    ))
}
