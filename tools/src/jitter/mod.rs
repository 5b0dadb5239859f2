//! `rt-jitter`'s measurements: how close the hard loop comes to what the machine allows, in the spirit of
//! `cyclictest` but for this system. One module a subcommand; every distribution in constant memory; every report a
//! serde struct.
//!
//! - [`stats`]: [`Recorder`] (an HdrHistogram of durations), [`Stats`], the 1-µs [`Histogram`] of the figure.
//! - [`baseline`]: the machine's limits — a bare `clock_nanosleep(TIMER_ABSTIME)` loop, a bare iceoryx2 ping-pong
//!   of the system's own message types between two processes.
//! - [`attach`]: a running system, from its own CLOCK_MONOTONIC stamps, and which side used up the period in each
//!   deadline miss.
//! - [`system`]: a system launched for a measurement.
//! - [`run`]: the baseline and the system side by side, with their ratios.
//! - [`suite`]: every rate and wait strategy, one table.
//! - [`soak`]: a long run under a repeating task, and its verdict.
//! - [`report`]: the reports' types, and how they are printed.

pub mod attach;
pub mod baseline;
pub mod report;
pub mod run;
pub mod soak;
pub mod stats;
pub mod suite;
pub mod system;

pub use attach::{AttachData, MissCauses, MissClassifier, Progress};
pub use stats::{Histogram, Recorder, Stats};

use crate::figures::HistogramPanel;
use baseline::Baseline;
use std::path::Path;

/// Writes `report` as JSON to `json` and the histogram figure of `system` (against `base`) to `histogram`, where
/// asked for; returns the lines that say where.
pub fn write_outputs(
    json: Option<&Path>,
    histogram: Option<&Path>,
    report: &impl serde::Serialize,
    system: Option<&AttachData>,
    base: Option<&Baseline>,
) -> Result<Vec<String>, String> {
    let mut said = Vec::new();
    if let Some(path) = json {
        let text = serde_json::to_string_pretty(report).map_err(|e| e.to_string())? + "\n";
        std::fs::write(path, text).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
        said.push(format!("json      {}", path.display()));
    }
    if let Some(path) = histogram {
        /// A panel's histograms, owned until the figure borrows them.
        struct Owned {
            title: &'static str,
            measured: (&'static str, Histogram),
            baseline: Option<(&'static str, Histogram)>,
        }
        let h = |r: &Recorder| r.histogram(1000);
        let mut owned = Vec::new();
        // each figure against its baseline, or the baseline alone when there is no system
        let pairs = [
            (
                system.map(|d| h(&d.wake_late)),
                base.map(|b| h(&b.timer)),
                "hal-sim wake-up lateness against its absolute deadlines",
                "hal-sim",
                "bare clock_nanosleep loop: wake-up lateness",
                "timer loop",
                "baseline: bare clock_nanosleep loop",
            ),
            (
                system.map(|d| h(&d.response)),
                base.map(|b| h(&b.ping_pong)),
                "rt-core response: state published → command published",
                "rt-core",
                "bare iceoryx2 ping-pong: published → answer published",
                "ping-pong",
                "baseline: bare iceoryx2 ping-pong",
            ),
        ];
        for (measured, baseline, title, label, base_title, base_label, base_legend) in pairs {
            match (measured, baseline) {
                (Some(m), b) => owned.push(Owned {
                    title,
                    measured: (label, m),
                    baseline: b.map(|b| (base_legend, b)),
                }),
                (None, Some(b)) => owned.push(Owned {
                    title: base_title,
                    measured: (base_label, b),
                    baseline: None,
                }),
                (None, None) => {}
            }
        }
        if let Some(d) = system {
            owned.push(Owned {
                title: "end to end: hal-sim wake-up → command published",
                measured: ("end to end", h(&d.end_to_end)),
                baseline: None,
            });
        }
        let panels: Vec<HistogramPanel> = owned
            .iter()
            .map(|o| HistogramPanel {
                title: o.title.to_string(),
                measured: (o.measured.0.to_string(), &o.measured.1),
                baseline: o.baseline.as_ref().map(|(l, b)| (l.to_string(), b)),
            })
            .collect();
        crate::figures::write_histogram(path, &panels)?;
        said.push(format!("histogram {}", path.display()));
    }
    Ok(said)
}
