//! What the machine must offer for these binaries to run.

/// Refuses to run on a CPU without the instructions the build assumes (`.cargo/config.toml` targets x86-64-v3),
/// with a message instead of an illegal-instruction crash somewhere in the first cycle.
pub fn check_cpu() -> Result<(), String> {
    #[cfg(target_arch = "x86_64")]
    {
        let mut missing = Vec::new();
        if cfg!(target_feature = "avx2") && !std::arch::is_x86_feature_detected!("avx2") {
            missing.push("AVX2");
        }
        if cfg!(target_feature = "fma") && !std::arch::is_x86_feature_detected!("fma") {
            missing.push("FMA");
        }
        if !missing.is_empty() {
            return Err(format!(
                "this CPU lacks {}, which this build requires (x86-64-v3); rebuild without the target-cpu setting \
                 in .cargo/config.toml",
                missing.join(" and ")
            ));
        }
    }
    Ok(())
}

/// CLOCK_MONOTONIC now \[ns\]. Served by the vDSO: no syscall.
#[inline]
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid timespec to write; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// One 256-bit floating-point operation, for a loop that spins waiting: it keeps the vector units' upper lanes
/// powered, so that the cycle that follows runs at full speed.
///
/// On this VM's Xeon a cycle after 100 µs of spinning took 480–500 ns against 150–230 ns back to back, and as
/// long after a 70 µs sleep. With one `vmulpd` per spin iteration it took 200–240 ns; a 128-bit operation, or
/// reading the plan into the cache, did not help (`tools/benches/cold_cycle.rs`). Intel CPUs power the upper halves
/// down when no 256-bit instruction has run for a while, and run the first ones at reduced throughput until
/// they are back up; the cycle is 256-bit code throughout.
#[inline(always)]
pub fn keep_vector_units_warm() {
    // In assembly, because LLVM folds a product of two splats into a scalar multiply and a broadcast, which does
    // not count.
    #[cfg(all(target_arch = "x86_64", target_feature = "avx"))]
    // SAFETY: the build enables AVX (cfg above); the instruction reads and writes one register only.
    unsafe {
        std::arch::asm!(
            "vmulpd {0}, {0}, {0}",
            inout(ymm_reg) std::arch::x86_64::_mm256_setzero_pd() => _,
            options(nomem, nostack, preserves_flags)
        );
    }
}

/// Sleeps until the absolute CLOCK_MONOTONIC time `deadline_ns` (`clock_nanosleep`, `TIMER_ABSTIME`), so that a
/// periodic loop does not drift by its own wake-up latency. Restarts after a signal.
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; the remaining-time pointer may be null with TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if rc != libc::EINTR {
            return;
        }
    }
}

/// Sets the calling thread's SCHED_FIFO priority (1–99); whether the kernel took it. A thread already at SCHED_FIFO
/// may always lower its priority, and raise it again up to what it was granted (`RLIMIT_RTPRIO` or root).
pub fn set_fifo_priority(priority: i32) -> bool {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: `param` is a valid sched_param; pid 0 is the calling thread.
    unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) == 0 }
}

/// What a real-time process asks of the machine.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RealtimeRequest {
    /// SCHED_FIFO priority (1–99); `None` keeps the normal scheduler.
    pub priority: Option<i32>,
    /// CPU to pin the calling thread to.
    pub cpu: Option<usize>,
    /// Lock all current and future pages (`mlockall`), and prefault this much stack \[bytes\].
    pub lock_memory: bool,
    pub prefault_stack: usize,
    /// Keep the CPUs out of idle states slower to leave than polling, for as long as the process lives
    /// ([`hold_cpus_awake`]).
    pub hold_cpus_awake: bool,
}

/// What the machine granted, item by item: `Err` carries the reason.
#[derive(Debug, Clone, PartialEq)]
pub struct RealtimeGrant {
    pub priority: Option<Result<i32, String>>,
    pub cpu: Option<Result<usize, String>>,
    pub memory_locked: Option<Result<(), String>>,
    /// The CPU latency request of [`hold_cpus_awake`]; `Err` carries the reason. Not a shortfall: the loop runs
    /// without it, its timer wakes later (docs/timing.md, "Idle states").
    pub cpus_awake: Option<Result<(), String>>,
    /// Timer slack of the thread after setting it to 1 ns \[ns\].
    pub timer_slack_ns: u64,
    /// `/proc/sys/kernel/sched_rt_runtime_us` (950000: a FIFO thread is stopped 50 ms in every second once it
    /// uses the whole CPU; −1: no throttling).
    pub rt_runtime_us: Option<i64>,
    /// The kernel's release string (`uname -r`).
    pub kernel: String,
}

impl RealtimeGrant {
    /// Every requested item that was not granted, as one line each.
    pub fn shortfalls(&self) -> Vec<String> {
        let mut out = Vec::new();
        if let Some(Err(e)) = &self.priority {
            out.push(format!("SCHED_FIFO not granted: {e}"));
        }
        if let Some(Err(e)) = &self.cpu {
            out.push(format!("CPU pinning not granted: {e}"));
        }
        if let Some(Err(e)) = &self.memory_locked {
            out.push(format!("memory not locked: {e}"));
        }
        out
    }

    /// One line saying what the thread runs with.
    pub fn describe(&self) -> String {
        let prio = match &self.priority {
            Some(Ok(p)) => format!("SCHED_FIFO {p}"),
            Some(Err(_)) => "SCHED_OTHER (FIFO refused)".to_string(),
            None => "SCHED_OTHER".to_string(),
        };
        let cpu = match &self.cpu {
            Some(Ok(c)) => format!("CPU {c}"),
            Some(Err(_)) => "unpinned (refused)".to_string(),
            None => "unpinned".to_string(),
        };
        let mem = match &self.memory_locked {
            Some(Ok(())) => "memory locked",
            Some(Err(_)) => "memory NOT locked (refused)",
            None => "memory not locked",
        };
        let awake = match &self.cpus_awake {
            Some(Ok(())) => "CPUs held out of deep idle".to_string(),
            Some(Err(e)) => format!("CPUs may idle deeply ({e})"),
            None => "CPUs may idle deeply".to_string(),
        };
        let rt = self
            .rt_runtime_us
            .map_or("unknown".to_string(), |v| v.to_string());
        format!(
            "{prio}, {cpu}, {mem}, {awake}, timer slack {} ns, sched_rt_runtime_us {rt}, kernel {}",
            self.timer_slack_ns, self.kernel
        )
    }
}

/// Applies `req` to the calling thread (and, for memory, the process) and says what it got.
pub fn apply_realtime(req: &RealtimeRequest) -> RealtimeGrant {
    let memory_locked = req.lock_memory.then(|| {
        // SAFETY: plain syscall with flag arguments.
        if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0 {
            Ok(())
        } else {
            Err(std::io::Error::last_os_error().to_string())
        }
    });
    if req.prefault_stack > 0 {
        prefault_stack(req.prefault_stack);
    }
    let cpu = req.cpu.map(|c| {
        // SAFETY: `set` is a zeroed cpu_set_t, filled with CPU_SET and passed by pointer with its size.
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(c, &mut set);
            if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0 {
                Ok(c)
            } else {
                Err(std::io::Error::last_os_error().to_string())
            }
        }
    });
    let cpus_awake = req.hold_cpus_awake.then(hold_cpus_awake);
    let priority = req.priority.map(|p| {
        let param = libc::sched_param { sched_priority: p };
        // SAFETY: `param` is a valid sched_param; 0 is the calling thread.
        if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } == 0 {
            Ok(p)
        } else {
            Err(std::io::Error::last_os_error().to_string())
        }
    });
    // A normal thread's sleeps are rounded up by its timer slack (50 µs by default): half a 10-kHz period.
    // SAFETY: prctl with integer arguments.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) };
    // SAFETY: as above; PR_GET_TIMERSLACK returns the value.
    let slack = unsafe { libc::prctl(libc::PR_GET_TIMERSLACK, 0, 0, 0, 0) };
    RealtimeGrant {
        priority,
        cpu,
        memory_locked,
        cpus_awake,
        timer_slack_ns: slack.max(0) as u64,
        rt_runtime_us: crate::procinfo::sched_rt_runtime_us(),
        kernel: kernel_release(),
    }
}

/// The process's CPU latency request, open for as long as the process lives.
static CPU_LATENCY_REQUEST: std::sync::OnceLock<std::fs::File> = std::sync::OnceLock::new();

/// Asks the kernel to keep every CPU's idle in states that take no time to leave (a CPU latency QoS request of
/// 0 µs, `/dev/cpu_dma_latency`), for as long as the process lives: the kernel drops the request when the file
/// closes, which it does however the process ends. A timer that fires on a halted CPU wakes it first: on the 2-vCPU
/// KVM machines, whose guest halts are exits to the host, that is 15 µs more wake-up lateness at the median
/// (cyclictest, docs/timing.md "Idle states"). cyclictest makes the same request unless told `--laptop`. The cost
/// is that an idle CPU polls. Idempotent: the first request made stands.
pub fn hold_cpus_awake() -> Result<(), String> {
    use std::io::Write;
    if CPU_LATENCY_REQUEST.get().is_some() {
        return Ok(());
    }
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/cpu_dma_latency")
        .map_err(|e| format!("/dev/cpu_dma_latency: {e}"))?;
    // the kernel reads a binary s32 when given exactly four bytes
    f.write_all(&0i32.to_ne_bytes())
        .map_err(|e| format!("/dev/cpu_dma_latency: {e}"))?;
    let _ = CPU_LATENCY_REQUEST.set(f);
    Ok(())
}

/// One malloc arena for the whole process, to be called before any thread starts. With `mlockall(MCL_FUTURE)`,
/// glibc's per-thread arenas each reserve, and get locked for, 64 MiB: rt-core's plan-intake and reporter threads,
/// which allocate a few KiB, took its locked memory (`VmLck`) to 150 MiB; with one arena it is 19.6 MiB. The hard loop allocates nothing
/// after its first cycle (and iceoryx2's loans come from `rt_alloc`'s pool), so the one arena's lock is never
/// contended there.
pub fn single_malloc_arena() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt with an integer option and value.
    unsafe {
        libc::mallopt(libc::M_ARENA_MAX, 1);
    }
}

/// Takes `cpu` out of the calling thread's CPU set, if that leaves any: for the helper threads of a process whose
/// hard loop is pinned there.
pub fn avoid_cpu(cpu: usize) -> Result<(), String> {
    match cpu_set_without(&[cpu])? {
        Without::Unchanged | Without::Applied { .. } => Ok(()),
        Without::NoneLeft => Err(format!("CPU {cpu} is the only one it may use")),
    }
}

/// The calling thread kept off `cpus` until this is dropped, which gives the thread its CPU set back
/// ([`avoid_cpus`]).
#[derive(Debug)]
pub struct CpusAvoided {
    previous: libc::cpu_set_t,
    left: Vec<usize>,
}

impl CpusAvoided {
    /// The CPUs the thread may use now.
    pub fn left(&self) -> &[usize] {
        &self.left
    }
}

impl Drop for CpusAvoided {
    fn drop(&mut self) {
        // SAFETY: `previous` is the cpu_set_t the kernel filled for this thread, passed back with its size.
        unsafe {
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &self.previous);
        }
    }
}

/// Takes `cpus` out of the calling thread's CPU set, if that leaves any CPU, until the guard is dropped; threads
/// and processes started from the thread meanwhile inherit the smaller set. `None` if it would leave none, or
/// if the thread was already off them (its set is then unchanged).
pub fn avoid_cpus(cpus: &[usize]) -> Result<Option<CpusAvoided>, String> {
    Ok(match cpu_set_without(cpus)? {
        Without::Applied { previous, left } => Some(CpusAvoided { previous, left }),
        Without::Unchanged | Without::NoneLeft => None,
    })
}

enum Without {
    /// None of the CPUs was in the set.
    Unchanged,
    /// They would have left no CPU: the set is as it was.
    NoneLeft,
    Applied {
        previous: libc::cpu_set_t,
        left: Vec<usize>,
    },
}

fn cpu_set_without(cpus: &[usize]) -> Result<Without, String> {
    // SAFETY: `set` is a zeroed cpu_set_t filled by the kernel and passed back with its size; CPU_ISSET and
    // CPU_CLR stay within it for a CPU below CPU_SETSIZE, which the filter ensures.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return Err(std::io::Error::last_os_error().to_string());
        }
        let previous = set;
        let size = libc::CPU_SETSIZE as usize;
        let mut changed = false;
        for &c in cpus.iter().filter(|&&c| c < size) {
            if libc::CPU_ISSET(c, &set) {
                libc::CPU_CLR(c, &mut set);
                changed = true;
            }
        }
        if !changed {
            return Ok(Without::Unchanged);
        }
        if libc::CPU_COUNT(&set) == 0 {
            return Ok(Without::NoneLeft);
        }
        if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
            return Err(std::io::Error::last_os_error().to_string());
        }
        let left = (0..size).filter(|&c| libc::CPU_ISSET(c, &set)).collect();
        Ok(Without::Applied { previous, left })
    }
}

/// Touches `bytes` of stack below the caller, so that the hard loop's deepest frames are resident (and, after
/// `mlockall`, locked) before the first cycle.
#[inline(never)]
pub fn prefault_stack(bytes: usize) {
    const CHUNK: usize = 4096;
    fn touch(left: usize) {
        let mut page = [0u8; CHUNK];
        // black_box keeps the write, and the recursion, from being optimised away.
        std::hint::black_box(&mut page);
        if left > CHUNK {
            touch(left - CHUNK);
        }
        std::hint::black_box(&page);
    }
    touch(bytes);
}

pub use crate::procinfo::kernel_release;

/// Minor and major page faults of the whole process so far (`getrusage`).
pub fn page_faults() -> (u64, u64) {
    // SAFETY: `u` is a zeroed rusage that getrusage fills.
    unsafe {
        let mut u: libc::rusage = std::mem::zeroed();
        libc::getrusage(libc::RUSAGE_SELF, &mut u);
        (u.ru_minflt as u64, u.ru_majflt as u64)
    }
}

/// User plus system CPU time of the whole process so far \[s\].
pub fn cpu_time_s() -> f64 {
    // SAFETY: as in `page_faults`.
    unsafe {
        let mut u: libc::rusage = std::mem::zeroed();
        libc::getrusage(libc::RUSAGE_SELF, &mut u);
        let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
        tv(u.ru_utime) + tv(u.ru_stime)
    }
}

/// Resident set size of the process \[bytes\].
pub fn resident_bytes() -> Option<u64> {
    crate::procinfo::resident_bytes(None)
}

static STOP: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

extern "C" fn on_stop_signal(_: libc::c_int) {
    STOP.store(true, std::sync::atomic::Ordering::Relaxed);
}

/// Turns SIGINT and SIGTERM into a flag the process's loops poll, so that every process ends by the same path: it
/// drops its iceoryx2 ports and node, which removes their shared memory.
pub fn install_stop_flag() -> &'static std::sync::atomic::AtomicBool {
    for sig in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
        unsafe {
            let mut sa: libc::sigaction = std::mem::zeroed();
            sa.sa_sigaction = on_stop_signal as *const () as libc::sighandler_t;
            libc::sigemptyset(&mut sa.sa_mask);
            libc::sigaction(sig, &sa, std::ptr::null_mut());
        }
    }
    &STOP
}

/// Asks the kernel to send SIGTERM to this process when its parent dies, so that a launcher killed with
/// `kill -9` leaves no orphans driving the robot. A parent that died before the call is caught too.
pub fn terminate_with_parent(expected_parent: Option<u32>) {
    // SAFETY: prctl with integer arguments; getppid cannot fail.
    unsafe {
        libc::prctl(
            libc::PR_SET_PDEATHSIG,
            libc::SIGTERM as libc::c_ulong,
            0,
            0,
            0,
        );
        if let Some(p) = expected_parent
            && libc::getppid() as u32 != p
        {
            libc::raise(libc::SIGTERM);
        }
    }
}

/// Logging for a process binary: `<process>: <message>` lines on stderr, at `info` unless `RUST_LOG` says
/// otherwise (warnings and errors carry their level).
pub fn init_logging(process: &'static str) {
    use std::io::Write;
    let _ = env_logger::Builder::new()
        .filter_level(log::LevelFilter::Info)
        .parse_default_env()
        .format(move |buf, record| match record.level() {
            log::Level::Info => writeln!(buf, "{process}: {}", record.args()),
            level => writeln!(
                buf,
                "{process}: {}: {}",
                level.as_str().to_lowercase(),
                record.args()
            ),
        })
        .try_init();
}

pub use crate::procinfo::{ProcessRealtime, process_realtime};

#[cfg(test)]
mod tests {
    use super::*;

    /// The request stays open after the call: the kernel keeps it only while its file is open.
    #[test]
    fn the_cpu_latency_request_stays_open() {
        let open_requests = || {
            std::fs::read_dir("/proc/self/fd")
                .expect("/proc/self/fd")
                .filter_map(|e| std::fs::read_link(e.ok()?.path()).ok())
                .filter(|p| p == std::path::Path::new("/dev/cpu_dma_latency"))
                .count()
        };
        match hold_cpus_awake() {
            Ok(()) => {
                assert_eq!(open_requests(), 1);
                // a second call makes no second request
                assert_eq!(hold_cpus_awake(), Ok(()));
                assert_eq!(open_requests(), 1);
                let grant = apply_realtime(&RealtimeRequest {
                    hold_cpus_awake: true,
                    ..RealtimeRequest::default()
                });
                assert_eq!(grant.cpus_awake, Some(Ok(())));
                assert!(grant.describe().contains("CPUs held out of deep idle"));
            }
            Err(e) => {
                assert!(e.contains("/dev/cpu_dma_latency"), "{e}");
                eprintln!("SKIPPED: this machine refuses a CPU latency request ({e})");
            }
        }
    }

    fn own_cpus() -> Vec<usize> {
        // SAFETY: as in `cpu_set_without`.
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            assert_eq!(
                libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set),
                0
            );
            (0..libc::CPU_SETSIZE as usize)
                .filter(|&c| libc::CPU_ISSET(c, &set))
                .collect()
        }
    }

    /// The launcher keeps its soft side off the real-time CPUs this way (docs/timing.md, "Where hal-sim and
    /// rt-core run"): the set shrinks for the thread and what it starts, and comes back when the guard goes.
    #[test]
    fn a_thread_kept_off_cpus_passes_the_set_on_and_gets_its_own_back() {
        // its own thread: the test harness's threads keep their sets
        std::thread::spawn(|| {
            let all = own_cpus();
            if all.len() < 2 {
                eprintln!("SKIPPED: this test needs two CPUs, it may use {all:?}");
                return;
            }
            let last = *all.last().unwrap();
            let guard = avoid_cpus(&[last]).unwrap().expect("applied");
            let left: Vec<usize> = all.iter().copied().filter(|&c| c != last).collect();
            assert_eq!(guard.left(), &left[..]);
            assert_eq!(own_cpus(), left);
            // a thread started now inherits the smaller set
            assert_eq!(std::thread::spawn(own_cpus).join().unwrap(), left);
            // off them already: nothing to do, and nothing to give back
            assert!(avoid_cpus(&[last]).unwrap().is_none());
            // all of them would leave none: the set stays
            assert!(avoid_cpus(&all).unwrap().is_none());
            assert_eq!(own_cpus(), left);
            drop(guard);
            assert_eq!(own_cpus(), all);
            // the helper threads' form says why it cannot
            let only = std::thread::spawn(move || {
                let _g = avoid_cpus(&left).unwrap().expect("applied");
                avoid_cpu(last)
            });
            assert_eq!(
                only.join().unwrap(),
                Err(format!("CPU {last} is the only one it may use"))
            );
        })
        .join()
        .unwrap();
    }
}
