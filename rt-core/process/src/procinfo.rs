//! Everything fbc reads from `/proc`, in one place, through the `procfs` crate: what a process runs with, its
//! resident memory, its children, whether it is stopped, and the kernel's real-time throttling. The reporter
//! threads, rt-jitter, the benchmarks and the tests all read it here, never from the cycle.

use procfs::process::Process;
use serde::{Deserialize, Serialize};

/// What a running process got: its most real-time thread's policy, priority and allowed CPUs, and how much of its
/// memory is locked. How `rt-jitter attach` says what the measured system actually ran with.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ProcessRealtime {
    pub pid: i32,
    /// `SCHED_FIFO`, `SCHED_RR` or `SCHED_OTHER` (or the number of another policy).
    pub policy: String,
    /// Real-time priority (0 for SCHED_OTHER).
    pub priority: u32,
    /// That thread's allowed CPUs, as `Cpus_allowed_list` writes them (`0-1,3`).
    pub cpus: String,
    /// The process's locked memory \[KiB\].
    pub locked_kib: u64,
}

/// [`ProcessRealtime`] of process `pid`; `None` if it is gone or `/proc` cannot be read.
pub fn process_realtime(pid: i32) -> Option<ProcessRealtime> {
    let process = Process::new(pid).ok()?;
    // the thread with the highest real-time priority: the loop, where the process has one
    let (priority, policy, task) = process
        .tasks()
        .ok()?
        .flatten()
        .filter_map(|t| {
            let stat = t.stat().ok()?;
            Some((stat.rt_priority.unwrap_or(0), stat.policy.unwrap_or(0), t))
        })
        .max_by_key(|(prio, _, _)| *prio)?;
    let cpus = task
        .status()
        .ok()
        .and_then(|s| s.cpus_allowed_list)
        .map(|ranges| {
            ranges
                .iter()
                .map(|&(a, b)| {
                    if a == b {
                        a.to_string()
                    } else {
                        format!("{a}-{b}")
                    }
                })
                .collect::<Vec<_>>()
                .join(",")
        })
        .unwrap_or_default();
    let locked_kib = process.status().ok().and_then(|s| s.vmlck).unwrap_or(0);
    Some(ProcessRealtime {
        pid,
        policy: match policy {
            0 => "SCHED_OTHER".into(),
            1 => "SCHED_FIFO".into(),
            2 => "SCHED_RR".into(),
            p => format!("policy {p}"),
        },
        priority,
        cpus,
        locked_kib,
    })
}

/// Resident memory of process `pid` (`None`: this process) \[bytes\].
pub fn resident_bytes(pid: Option<i32>) -> Option<u64> {
    let process = match pid {
        Some(p) => Process::new(p),
        None => Process::myself(),
    }
    .ok()?;
    process.status().ok()?.vmrss.map(|kib| kib * 1024)
}

/// User plus system CPU time of process `pid` so far \[s\].
pub fn cpu_time_s(pid: i32) -> Option<f64> {
    let stat = Process::new(pid).ok()?.stat().ok()?;
    Some((stat.utime + stat.stime) as f64 / procfs::ticks_per_second() as f64)
}

/// The children of process `parent` (all its threads') whose command name is `name`.
pub fn children_named(parent: i32, name: &str) -> Vec<i32> {
    let Ok(tasks) = Process::new(parent).and_then(|p| p.tasks()) else {
        return Vec::new();
    };
    tasks
        .flatten()
        .filter_map(|t| t.children().ok())
        .flatten()
        .filter_map(|child| {
            let pid = i32::try_from(child).ok()?;
            let comm = Process::new(pid).ok()?.stat().ok()?.comm;
            (comm == name).then_some(pid)
        })
        .collect()
}

/// Whether process `pid` is stopped (by SIGSTOP: state `T`).
pub fn is_stopped(pid: i32) -> bool {
    Process::new(pid)
        .and_then(|p| p.stat())
        .is_ok_and(|s| s.state == 'T')
}

/// `/proc/sys/kernel/sched_rt_runtime_us`: how long in every second a SCHED_FIFO thread may run (950000: it is
/// stopped 50 ms a second once it uses a whole CPU); -1 is no limit.
pub fn sched_rt_runtime_us() -> Option<i64> {
    std::fs::read_to_string("/proc/sys/kernel/sched_rt_runtime_us")
        .ok()?
        .trim()
        .parse()
        .ok()
}

/// The kernel release, as `uname -r` prints it (`/proc/sys/kernel/osrelease`).
pub fn kernel_release() -> String {
    std::fs::read_to_string("/proc/sys/kernel/osrelease")
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|_| "unknown".into())
}

/// Steal time per CPU so far, in the kernel's ticks (`/proc/stat`, USER_HZ): the time the hypervisor ran something
/// else while this CPU had work. Empty where the kernel does not say.
pub fn steal_ticks() -> Vec<u64> {
    use procfs::CurrentSI;
    procfs::KernelStats::current()
        .map(|k| k.cpu_time.iter().map(|c| c.steal.unwrap_or(0)).collect())
        .unwrap_or_default()
}

/// Watches the host's steal time on every CPU, sampled every 20 ms by a thread of its own, for as long as it
/// lives: the most the hypervisor took from any one CPU within any 250 ms. A real-time process whose CPU the host
/// takes for longer than the fault contract cannot answer in time, whatever it does; this says whether that
/// happened (docs/faults.md).
pub struct StealWatch {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<u64>>,
}

impl StealWatch {
    /// The window the watch takes the most steal over.
    pub const WINDOW: std::time::Duration = std::time::Duration::from_millis(250);

    pub fn start() -> StealWatch {
        use std::sync::atomic::Ordering;
        use std::time::{Duration, Instant};
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::Builder::new()
            .name("steal-watch".into())
            .spawn(move || {
                let mut history: std::collections::VecDeque<(Instant, Vec<u64>)> =
                    Default::default();
                let mut most = 0u64;
                while !flag.load(Ordering::Relaxed) {
                    let now = (Instant::now(), steal_ticks());
                    while history
                        .front()
                        .is_some_and(|(t, _)| now.0.duration_since(*t) > StealWatch::WINDOW)
                    {
                        history.pop_front();
                    }
                    if let Some((_, old)) = history.front() {
                        for (a, b) in now.1.iter().zip(old) {
                            most = most.max(a.saturating_sub(*b));
                        }
                    }
                    history.push_back(now);
                    std::thread::sleep(Duration::from_millis(20));
                }
                most
            })
            .ok();
        StealWatch { stop, thread }
    }

    /// Stops the watch: the most stolen from one CPU within [`StealWatch::WINDOW`] \[ms\], at the resolution of
    /// the kernel's tick (10 ms at USER_HZ 100).
    pub fn finish(mut self) -> f64 {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        let ticks = self.thread.take().map_or(0, |t| t.join().unwrap_or(0));
        ticks as f64 * 1000.0 / procfs::ticks_per_second() as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn this_process_is_read() {
        let me = std::process::id() as i32;
        let rt = process_realtime(me).expect("this process");
        assert_eq!(rt.pid, me);
        assert_eq!(rt.policy, "SCHED_OTHER");
        assert!(!rt.cpus.is_empty());
        assert!(resident_bytes(None).unwrap() > 0);
        assert!(resident_bytes(Some(me)).unwrap() > 0);
        assert!(!is_stopped(me));
        assert_ne!(kernel_release(), "unknown");
        assert!(process_realtime(i32::MAX).is_none());
    }

    #[test]
    fn a_child_is_found_by_name() {
        let mut child = std::process::Command::new("sleep")
            .arg("5")
            .spawn()
            .unwrap();
        let me = std::process::id() as i32;
        // The child has its name once it has exec'd `sleep`, which can come after `spawn` returns: until then its
        // `comm` is this test binary's.
        let t0 = std::time::Instant::now();
        let found = loop {
            let found = children_named(me, "sleep");
            if !found.is_empty() || t0.elapsed() > std::time::Duration::from_secs(2) {
                break found;
            }
            std::thread::sleep(std::time::Duration::from_millis(5));
        };
        let _ = child.kill();
        let _ = child.wait();
        assert_eq!(found, vec![child.id() as i32]);
    }
}
