//! A system launched for a measurement (`rt-jitter run`, `soak`): hal-sim, rt-core and the supervisor under a fresh
//! instance, running with no scenario until stopped, and the settings they were started with.

use crate::realtime::{RealtimeSettings, Sources};
use fbc_process::ipc::Instance;
use fbc_timing::StopAfter;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// How to launch the system.
#[derive(Debug, Clone)]
pub struct SystemSettings {
    pub rate_hz: f64,
    /// rt-core's wait strategy.
    pub wait: String,
    /// SCHED_FIFO priorities of hal-sim and rt-core; `None`: normal scheduling.
    pub priorities: Option<(i32, i32)>,
    /// CPUs of hal-sim and rt-core.
    pub cpus: Option<(usize, usize)>,
    pub stop_after: StopAfter,
    /// Where the process binaries are; default: beside the running executable.
    pub bin_dir: Option<PathBuf>,
}

/// The running system.
pub struct Launched {
    pub instance: Instance,
    pub log_dir: PathBuf,
    runner: std::thread::JoinHandle<Result<(), String>>,
    system_stop: &'static AtomicBool,
}

impl Launched {
    /// Launches the system and waits until its three processes run, then 1 s more for their caches and observers to
    /// settle.
    pub fn start(s: &SystemSettings) -> Result<Launched, String> {
        let name = crate::realtime::fresh_instance_name();
        let log_dir = std::env::temp_dir().join(format!("{name}-logs"));
        std::fs::create_dir_all(&log_dir).map_err(|e| e.to_string())?;
        let settings = RealtimeSettings {
            rate_hz: s.rate_hz,
            wait: s.wait.clone(),
            stop_after: s.stop_after,
            priorities: s.priorities,
            cpus: s.cpus,
            bin_dir: s.bin_dir.clone(),
            log_dir: log_dir.clone(),
            instance: Some(name.clone()),
            interactive: true,
            ..RealtimeSettings::default()
        };
        let system_stop: &'static AtomicBool = Box::leak(Box::new(AtomicBool::new(false)));
        let role = supervisor::role::Role::default_role();
        let runner = std::thread::spawn(move || {
            crate::realtime::run(
                &role,
                &Sources::default(),
                &crate::scenario::Scenario::paper(),
                &settings,
                1.0,
                system_stop,
                |_| {},
                |_| {},
            )
            .map(|_| ())
        });
        let instance = Instance::new(&name).map_err(|e| e.to_string())?;
        let t0 = std::time::Instant::now();
        while !["hal-sim", "rt-core", "supervisor"]
            .iter()
            .all(|p| instance.live_nodes().iter().any(|n| n == p))
        {
            if runner.is_finished() || t0.elapsed() > Duration::from_secs(20) {
                system_stop.store(true, Ordering::Relaxed);
                let e = runner.join().ok().and_then(|r| r.err()).unwrap_or_default();
                return Err(format!(
                    "the system did not start (logs in {}): {e}",
                    log_dir.display()
                ));
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        std::thread::sleep(Duration::from_secs(1));
        Ok(Launched {
            instance,
            log_dir,
            runner,
            system_stop,
        })
    }

    /// Stops the system and waits for the launcher; its error, if it failed.
    pub fn stop(self) -> Result<(), String> {
        self.system_stop.store(true, Ordering::Relaxed);
        match self.runner.join() {
            Ok(Ok(())) => Ok(()),
            Ok(Err(e)) => Err(format!("the system failed: {e}")),
            Err(_) => Err("the launcher thread failed".into()),
        }
    }
}
