//! The real-time run mode: hal-sim, supervisor and rt-core as child processes over iceoryx2 under a fresh instance,
//! the scenario played into them, the run recorded from their telemetry and hal-sim's ground truth.
//!
//! On either of hal-sim's clocks ([`LaunchClock`]): `realtime`, the product, where hal-sim keeps wall-clock
//! deadlines and the fault contract applies; or `lockstep`, where the three step together and the run is the
//! in-process runner's, byte for byte (`fbc_timing::lockstep`). In lockstep the launcher's recorder publishes how
//! far it has read (`fbc/recorder_mark`) and hal-sim stays within a window of it, so that no record is lost.
//!
//! The scenario's pushes and insertions go to hal-sim, and its step changes to the supervisor, as requests
//! scheduled at their simulated times before the brakes come off, so they take effect at the same ticks as in the
//! in-process runner (a step change within one plan period of its time). Records pair rt-core's telemetry of tick
//! k with hal-sim's status of tick k, through the same [`make_record`] as in-process.
//!
//! Every child is asked to stop (a request, then SIGTERM, then SIGKILL after a grace period), and told by the
//! kernel to die with the launcher (`PR_SET_PDEATHSIG`). The instance's shared memory is removed at the end and
//! checked: what is left is reported.

use crate::in_process::{Record, RunOutput, make_record};
use crate::scenario::{Profile, Scenario};
use fbc_contract::{
    CLI_OP_SHUTDOWN, CLI_OP_STATUS, CLI_OP_STEP, CliRequest, HAL_OP_HAND, HAL_OP_INSERT,
    HAL_OP_PUSH, HAL_OP_SHUTDOWN, HAL_OP_WALL, HAL_RUNNING, HAL_SAFE_STOP, HAL_WAITING, HalRequest,
    HalStatus, RecorderMark, Telemetry,
};
use fbc_process::ipc::{self, Instance, MOTORS};
use fbc_timing::StopAfter;
use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use supervisor::plan::PlanBuilder;
use supervisor::role::Role;

/// hal-sim's clock in a launched system.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LaunchClock {
    /// Wall-clock deadlines, the fault contract, real-time scheduling where granted.
    Realtime,
    /// The three processes in lockstep, at `pace` times real time (`None`: as fast as they go), at normal
    /// scheduling (they take turns on the CPUs).
    Lockstep { pace: Option<f64> },
}

impl LaunchClock {
    /// `realtime` or `lockstep`: also the run's mode in `summary.json`.
    pub fn name(&self) -> &'static str {
        match self {
            LaunchClock::Realtime => "realtime",
            LaunchClock::Lockstep { .. } => "lockstep",
        }
    }
}

/// Where hal-sim and rt-core run by default: both on the last CPU, the launcher and the supervisor kept off it
/// ([`run_with`]); `None` on a machine of one CPU (nothing is pinned there).
///
/// hal-sim is the machine's stand-in, and sharing rt-core's CPU puts the two in one clock domain. A hypervisor that
/// takes that CPU stops the simulated world with its controller, and hal-sim reports a simulator stall, not a missed
/// command. On the 2-vCPU VMs of 2026-12-23 the host took a vCPU for 100–400 ms at a time whenever both were busy
/// (docs/faults.md); with the pair on a CPU each both were, a steal of either looked to hal-sim like a dead
/// controller, and the main job safe-stopped in 4 of 4 runs. Sharing the CPU, it completed in 5 of 5
/// (docs/timing.md). The cost is a context switch in rt-core's response (about 6 µs instead of 1.5 µs at 10 kHz);
/// `--cpus H,R` puts them apart to measure rt-core's own timing.
pub fn default_cpus() -> Option<(usize, usize)> {
    let n = std::thread::available_parallelism().map_or(1, |n| n.get());
    (n >= 2).then_some((n - 1, n - 1))
}

/// rt-core's SCHED_FIFO priority where `--priority` does not say (rt-launch, rt-jitter and the suite alike).
pub const DEFAULT_PRIORITY: i32 = 80;

/// (hal-sim's, rt-core's) FIFO priorities for rt-core at `rt_core`: hal-sim's clock 5 above, so that the machine's
/// stand-in keeps its time when the two share a CPU.
pub fn priorities(rt_core: i32) -> (i32, i32) {
    (rt_core + 5, rt_core)
}

/// How the processes are started.
#[derive(Debug, Clone)]
pub struct RealtimeSettings {
    pub rate_hz: f64,
    pub plan_period_s: f64,
    pub dob: bool,
    /// Record every this many ticks.
    pub record_every: u64,
    /// rt-core's wait strategy (`spin`, `hybrid`, `event`; [`default_wait`] where the user did not say).
    pub wait: String,
    /// hal-sim's fault contract.
    pub stop_after: StopAfter,
    pub clock: LaunchClock,
    /// SCHED_FIFO priorities of hal-sim's clock and rt-core's loop; `None`: normal scheduling.
    pub priorities: Option<(i32, i32)>,
    /// CPUs for hal-sim and rt-core.
    pub cpus: Option<(usize, usize)>,
    /// At SCHED_FIFO, let the CPUs idle in their deep states instead of holding them polling
    /// (`--let-cpus-idle` of hal-sim and rt-core; docs/timing.md, "Idle states").
    pub let_cpus_idle: bool,
    /// Where the hal-sim, supervisor and rt-core binaries are; default: beside the running executable.
    pub bin_dir: Option<PathBuf>,
    /// Where the children's logs go.
    pub log_dir: PathBuf,
    /// Instance name; default: a fresh one.
    pub instance: Option<String>,
    /// Leave the system running with no scenario until `stop`; nothing is recorded.
    pub interactive: bool,
    /// The supervisor runs the identification's excitation (`supervisor run --excite`) on the role of
    /// [`Sources::role`]; the role given to [`run`] must be the one `Excitation::for_role` returns with it.
    pub excitation: Option<supervisor::excitation::ExcitationSettings>,
}

impl Default for RealtimeSettings {
    fn default() -> Self {
        RealtimeSettings {
            rate_hz: 10_000.0,
            plan_period_s: 1e-3,
            dob: true,
            record_every: 10,
            wait: "hybrid".into(),
            stop_after: StopAfter::Default,
            clock: LaunchClock::Realtime,
            priorities: None,
            cpus: None,
            let_cpus_idle: false,
            bin_dir: None,
            log_dir: PathBuf::from("out/logs"),
            instance: None,
            interactive: false,
            excitation: None,
        }
    }
}

/// The files the children load; `None` is the compiled-in default.
#[derive(Debug, Clone, Default)]
pub struct Sources {
    pub role: Option<PathBuf>,
    pub plant: Option<PathBuf>,
}

/// One child process.
struct Proc {
    name: &'static str,
    child: Child,
    log: PathBuf,
}

impl Proc {
    fn tail(&self) -> String {
        let text = std::fs::read_to_string(&self.log).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        lines[lines.len().saturating_sub(6)..].join("\n    ")
    }

    fn signal(&self, sig: libc::c_int) {
        // SAFETY: kill with the pid of our own child, which we have not reaped yet.
        unsafe { libc::kill(self.child.id() as libc::pid_t, sig) };
    }
}

/// The system's processes, stopped and reaped on drop whatever happened.
struct System {
    instance: Instance,
    procs: Vec<Proc>,
}

impl System {
    fn spawn(
        &mut self,
        name: &'static str,
        bin: &Path,
        args: &[String],
        log_dir: &Path,
    ) -> Result<(), String> {
        let log = log_dir.join(format!("{name}.log"));
        let file = std::fs::File::create(&log)
            .map_err(|e| format!("cannot create {}: {e}", log.display()))?;
        let parent = std::process::id();
        let mut cmd = Command::new(bin);
        cmd.args(args)
            .stdin(Stdio::null())
            .stdout(file.try_clone().map_err(|e| e.to_string())?)
            .stderr(file);
        // The child dies with us even if we are killed with SIGKILL.
        // SAFETY: prctl and getppid are async-signal-safe, as pre_exec requires.
        unsafe {
            use std::os::unix::process::CommandExt;
            cmd.pre_exec(move || {
                // Its own process group: a Ctrl-C at the terminal reaches the launcher only, which stops the
                // children in order.
                libc::setpgid(0, 0);
                libc::prctl(
                    libc::PR_SET_PDEATHSIG,
                    libc::SIGTERM as libc::c_ulong,
                    0,
                    0,
                    0,
                );
                if libc::getppid() as u32 != parent {
                    libc::_exit(1);
                }
                Ok(())
            });
        }
        let child = cmd
            .spawn()
            .map_err(|e| format!("cannot start {}: {e}", bin.display()))?;
        self.procs.push(Proc { name, child, log });
        Ok(())
    }

    /// The first child that exited, with its status and the end of its log.
    fn dead_child(&mut self) -> Option<String> {
        for p in &mut self.procs {
            if let Ok(Some(status)) = p.child.try_wait() {
                return Some(format!(
                    "{} exited ({status}); its log ({}) ends:\n    {}",
                    p.name,
                    p.log.display(),
                    p.tail()
                ));
            }
        }
        None
    }

    /// The end of every child's log, for an error that cannot name one.
    fn tails(&self) -> String {
        self.procs
            .iter()
            .map(|p| format!("{} ({}):\n    {}", p.name, p.log.display(), p.tail()))
            .collect::<Vec<_>>()
            .join("\n    ")
    }

    /// Asks every process to stop, waits, and kills what is left after `grace`.
    fn stop(&mut self, grace: Duration) {
        if let Ok(node) = self.instance.node("rt-launch-stop") {
            if let Ok(f) = self.instance.supervisor_cli(&node) {
                let _ = ipc::call(
                    &self.instance,
                    &f,
                    "supervisor",
                    CliRequest::new(CLI_OP_SHUTDOWN, 0, None),
                    Duration::from_millis(300),
                );
            }
            if let Ok(f) = self.instance.hal_control(&node) {
                let _ = ipc::call(
                    &self.instance,
                    &f,
                    "hal-sim",
                    HalRequest::new(HAL_OP_SHUTDOWN),
                    Duration::from_millis(300),
                );
            }
        }
        for p in &self.procs {
            p.signal(libc::SIGTERM);
        }
        let started = Instant::now();
        for p in &mut self.procs {
            loop {
                match p.child.try_wait() {
                    Ok(Some(_)) | Err(_) => break,
                    Ok(None) if started.elapsed() > grace => {
                        let _ = p.child.kill();
                        let _ = p.child.wait();
                        break;
                    }
                    Ok(None) => std::thread::sleep(Duration::from_millis(5)),
                }
            }
        }
        self.procs.clear();
    }
}

impl Drop for System {
    fn drop(&mut self) {
        if !self.procs.is_empty() {
            self.stop(Duration::from_secs(2));
        }
        self.instance.remove_dead_nodes();
    }
}

/// Where the process binaries are: `dir`, or beside the running executable.
pub fn binaries(dir: Option<&Path>) -> Result<[PathBuf; 3], String> {
    let dir = match dir {
        Some(d) => d.to_path_buf(),
        None => std::env::current_exe()
            .map_err(|e| format!("cannot locate the running executable: {e}"))?
            .parent()
            .map(Path::to_path_buf)
            .ok_or("the running executable has no folder")?,
    };
    let bins = ["hal-sim", "supervisor", "rt-core"].map(|n| dir.join(n));
    if let Some(missing) = bins.iter().find(|b| !b.is_file()) {
        return Err(format!(
            "{} not found: build the process binaries first (`cargo build --release --workspace`), or pass \
             --bin-dir, or use --mode in-process",
            missing.display()
        ));
    }
    Ok(bins)
}

/// A fresh instance name for one run.
pub fn fresh_instance_name() -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    format!("run-{}-{:08x}", std::process::id(), nanos)
}

/// What the real-time run saw of its processes, for the summary and the console.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct RealtimeReport {
    pub instance: String,
    pub wait: String,
    /// Where hal-sim and rt-core ran ([`placement_text`]).
    pub placement: String,
    pub deadline_misses: u64,
    pub safe_stops: u64,
    /// Simulated time of the first safe stop, as the status records seen around it tell \[s\].
    pub first_safe_stop_s: Option<f64>,
    /// The fault contract: the time without a fresh command that stops the drives \[ms\].
    pub stop_after_ms: f64,
    /// The same in control periods.
    pub stop_after_periods: u64,
    /// The simulator's own stalls (hal-sim woke more than half a period late): the simulated world stood still
    /// for each; not deadline misses.
    pub simulator_stalls: u64,
    /// Their total length \[ms\].
    pub simulator_stalled_ms: f64,
    /// Times hal-sim held its clock for rt-core (`HalStatus::holds`): the world waited for an answer rt-core had
    /// had less than half a period for, hal-sim's own step having taken the rest. Neither misses nor stalls, but
    /// the world runs slower than real time by their total.
    pub controller_holds: u64,
    /// Their total \[ms\].
    pub controller_held_ms: f64,
    /// The most deadline misses in any window of [`BURST_WINDOW_S`] of simulated time: a host stall during a
    /// transient shows here even when the run's share of misses is small.
    pub worst_burst_misses: u64,
    /// Simulated time at which that window starts \[s\].
    pub worst_burst_from_s: Option<f64>,
    /// The most the host (the hypervisor) took of one CPU within 250 ms during the run, from the kernel's steal
    /// time \[ms\]: a theft longer than the contract stops the drives whatever fbc does.
    pub host_steal_max_ms: f64,
    pub hal_wake_late_p50_us: f64,
    pub hal_wake_late_p99_us: f64,
    /// State published → command published, from the processes' own stamps.
    pub response_p50_us: f64,
    pub response_p99_us: f64,
    pub response_max_us: f64,
    pub compute_p50_us: f64,
    pub plans_refused_by_rt_core: u64,
    pub rt_core_heap_allocs: u64,
    /// hal-sim's statuses the recorder never received (gaps in their ticks): the records of those ticks are
    /// lost whatever the telemetry.
    pub statuses_lost: u64,
    /// Ticks whose status came and whose telemetry did not.
    pub ticks_without_telemetry: u64,
    pub leftover_files: Vec<String>,
    pub stopped_by_user: bool,
}

/// What a lockstep run saw of its processes. It has no deadline figures: hal-sim waited for every command, so
/// nothing could miss, and timing is measured in real time (`rt-jitter`).
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct LockstepReport {
    pub instance: String,
    /// Real-time factor held to; `null`: as fast as the processes went.
    pub pace: Option<f64>,
    /// Why there are no deadline figures.
    pub deadline_figures: &'static str,
    pub plans_refused_by_rt_core: u64,
    pub rt_core_heap_allocs: u64,
    pub leftover_files: Vec<String>,
    pub stopped_by_user: bool,
}

/// [`LockstepReport::deadline_figures`].
pub const NO_DEADLINE_FIGURES: &str = "none: in lockstep hal-sim waits for every command, so nothing can miss; \
     deadlines are measured in realtime mode (rt-launch --clock realtime, rt-jitter)";

/// Something the launcher tells its user about while a run goes on.
#[derive(Debug, Clone, PartialEq)]
pub enum Notice {
    /// hal-sim's drives went to their safe stop at simulated time `t_s`.
    SafeStop { t_s: f64 },
    /// They resumed.
    Resumed { t_s: f64 },
}

/// Length of the window in which [`RealtimeReport::worst_burst_misses`] counts misses \[s\].
pub const BURST_WINDOW_S: f64 = 0.1;

/// The densest [`BURST_WINDOW_S`] of deadline misses, from hal-sim's running miss counter. The counter is
/// cumulative, so status records an observer did not see cost nothing but resolution.
#[derive(Debug, Default)]
pub struct MissBursts {
    /// (simulated time, misses so far) of the records inside the current window, oldest first.
    window: VecDeque<(f64, u64)>,
    worst: u64,
    worst_from_s: Option<f64>,
}

impl MissBursts {
    /// The most misses in any window so far.
    pub fn worst(&self) -> u64 {
        self.worst
    }

    /// Simulated time at which that window starts, if any miss was seen \[s\].
    pub fn worst_from_s(&self) -> Option<f64> {
        self.worst_from_s
    }

    /// Takes one status record's simulated time and hal-sim's miss counter.
    pub fn observe(&mut self, time_s: f64, misses: u64) {
        while self
            .window
            .front()
            .is_some_and(|&(t, _)| t < time_s - BURST_WINDOW_S + 1e-9)
        {
            self.window.pop_front();
        }
        self.window.push_back((time_s, misses));
        let &(from, before) = self.window.front().unwrap_or(&(time_s, misses));
        let burst = misses.saturating_sub(before);
        if burst > self.worst {
            self.worst = burst;
            self.worst_from_s = Some(from);
        }
    }
}

fn percentile(sorted: &[u64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i] as f64 / 1e3
}

/// The command lines of hal-sim, rt-core and the supervisor for a run of `settings`.
/// The URDF robots' tip forces as hal-sim reported them (none for the paper's arms); make_record adds where the
/// tips are.
fn tips_of<const M: usize>(role: &Role, h: &HalStatus<M>) -> crate::in_process::Tips {
    if role.machine.urdf().is_none() {
        return crate::in_process::Tips::default();
    }
    let n = role.machine.robots().min(M / 3);
    let three = |v: &[f64; M], i: usize| [v[3 * i], v[3 * i + 1], v[3 * i + 2]];
    crate::in_process::Tips {
        position: Vec::new(),
        operator: (0..n).map(|i| three(&h.tip_operator, i)).collect(),
        contact: (0..n).map(|i| three(&h.tip_contact, i)).collect(),
    }
}

fn child_args(
    name: &str,
    sources: &Sources,
    scenario: &Scenario,
    settings: &RealtimeSettings,
    motors: usize,
) -> [Vec<String>; 3] {
    let rate = settings.rate_hz.to_string();
    let inst = ["--instance".to_string(), name.to_string()];
    let mut hal: Vec<String> = inst.to_vec();
    hal.extend(
        [
            "run",
            "--rate-hz",
            &rate,
            "--sum-speed",
            &scenario.sum_speed.to_string(),
            "--allow-degraded",
        ]
        .map(String::from),
    );
    hal.extend(settings.stop_after.to_args());
    if let Some(p) = &sources.plant {
        hal.extend(["--plant".into(), p.display().to_string()]);
    }
    let mut rt: Vec<String> = inst.to_vec();
    rt.extend(
        [
            "--wait",
            &settings.wait,
            "--rate-hz",
            &rate,
            "--allow-degraded",
            "--stats-every",
            "1",
            "--motors",
            &motors.to_string(),
        ]
        .map(String::from),
    );
    let mut sup: Vec<String> = inst.to_vec();
    sup.extend(
        [
            "run",
            "--step",
            &scenario.initial_step.to_string(),
            "--plan-period",
            &settings.plan_period_s.to_string(),
            "--rate-hz",
            &rate,
        ]
        .map(String::from),
    );
    if let Some(p) = &sources.role {
        sup.extend(["--role".into(), p.display().to_string()]);
    }
    if !settings.dob {
        sup.push("--no-dob".into());
    }
    if let Some(ex) = &settings.excitation {
        sup.push("--excite".into());
        for (k, v) in [
            ("--excite-duration", ex.duration_s),
            ("--excite-tip-amplitude", ex.tip_amplitude_m),
            ("--excite-azimuth-amplitude", ex.azimuth_amplitude_rad),
            ("--excite-speed-fraction", ex.speed_fraction),
        ] {
            sup.extend([k.to_string(), v.to_string()]);
        }
    }
    match settings.clock {
        LaunchClock::Realtime => {
            if let Some((hp, rp)) = settings.priorities {
                hal.extend(["--priority".into(), hp.to_string(), "--mlock".into()]);
                rt.extend(["--priority".into(), rp.to_string()]);
                if settings.let_cpus_idle {
                    hal.push("--let-cpus-idle".into());
                    rt.push("--let-cpus-idle".into());
                }
            }
            if let Some((hc, rc)) = settings.cpus {
                let (h, r) = placement_args(hc, rc, settings.priorities, &settings.wait);
                hal.extend(h);
                rt.extend(r);
            }
        }
        // Normal scheduling, unpinned: the processes take turns and yield to each other while they wait; at
        // SCHED_FIFO a yield would not let a lower-priority peer run.
        LaunchClock::Lockstep { pace } => {
            hal.extend(["--clock", "lockstep"].map(String::from));
            if !settings.interactive {
                hal.push("--wait-for-recorder".into());
            }
            if let Some(r) = pace {
                hal.extend(["--pace".into(), r.to_string()]);
            }
            rt.extend(["--clock", "lockstep"].map(String::from));
            sup.extend(["--clock", "lockstep"].map(String::from));
        }
    }
    [hal, rt, sup]
}

/// hal-sim's and rt-core's arguments for a placement on CPUs `hal` and `rt`, the loops at SCHED_FIFO `priorities`
/// (hal-sim's, rt-core's) if any, rt-core waiting by `wait`. On one CPU:
/// - rt-core runs without its dry run: hal-sim's step would run between the dry run and the state;
/// - with event wait, hal-sim steps the plant ahead (`hal-sim run --step-ahead-at`), waiting for the command just
///   below rt-core's priority. That needs an rt-core that blocks between states: a spinning one would starve the
///   wait, and a hybrid one spins from shortly before each state.
///
/// docs/timing.md, "Where hal-sim and rt-core run" and "The plant steps ahead".
pub fn placement_args(
    hal: usize,
    rt: usize,
    priorities: Option<(i32, i32)>,
    wait: &str,
) -> (Vec<String>, Vec<String>) {
    let mut h = vec!["--cpu".to_string(), hal.to_string()];
    let mut r = vec!["--cpu".to_string(), rt.to_string()];
    if hal == rt {
        r.push("--no-dry-run".into());
        if let Some((hp, rp)) = priorities
            && wait == "event"
            && rp > 1
            && rp < hp
        {
            h.extend(["--step-ahead-at".to_string(), (rp - 1).to_string()]);
        }
    }
    (h, r)
}

/// How rt-core waits for each state where `--wait` does not say: `event` where it shares hal-sim's CPU at
/// SCHED_FIFO, so that hal-sim can step the plant ahead below it ([`placement_args`]), `hybrid` otherwise.
///
/// On hal-sim's CPU the plant's step sat between the tick and the state, taken out of rt-core's period: at 48 arms
/// 21–35 µs of it. Stepped ahead, it runs after rt-core's answer. docs/timing.md, "The plant steps ahead", has the
/// runs.
pub fn default_wait(cpus: Option<(usize, usize)>, priorities: Option<(i32, i32)>) -> &'static str {
    match (cpus, priorities) {
        (Some((h, r)), Some(_)) if h == r => "event",
        _ => "hybrid",
    }
}

/// Where hal-sim and rt-core run, in words, for the console and `summary.json`: their CPUs and priorities, or that
/// nothing was pinned (a launcher restricted to one CPU, as by `taskset -c 0`, runs every process there).
pub fn placement_text(cpus: Option<(usize, usize)>, priorities: Option<(i32, i32)>) -> String {
    let place = match cpus {
        Some((h, r)) if h == r => format!("hal-sim and rt-core on CPU {h}"),
        Some((h, r)) => format!("hal-sim on CPU {h}, rt-core on CPU {r}"),
        None => {
            let n = std::thread::available_parallelism().map_or(1, |n| n.get());
            format!(
                "unpinned, {n} CPU{} available to the launcher",
                if n == 1 { "" } else { "s" }
            )
        }
    };
    match priorities {
        Some((h, r)) => format!("{place}, SCHED_FIFO {h}/{r}"),
        None => format!("{place}, normal scheduling"),
    }
}

/// hal-sim's statuses that never reached the recorder, counted from the gaps in their ticks: hal-sim publishes one
/// every tick. A tick lower than the last (a restarted hal-sim counts from 0 again) starts over.
#[derive(Debug, Default)]
struct StatusGaps {
    last: Option<u64>,
    lost: u64,
}

impl StatusGaps {
    fn observe(&mut self, tick: u64) {
        if let Some(last) = self.last
            && tick > last + 1
        {
            self.lost += tick - last - 1;
        }
        self.last = Some(tick);
    }
}

/// Where the launcher and the supervisor run, as a tail for [`placement_text`]: off the real-time CPUs when that
/// left them any, or why not. Empty where nothing is pinned.
fn soft_placement_text(
    cpus: Option<(usize, usize)>,
    avoided: &Result<Option<fbc_process::platform::CpusAvoided>, String>,
) -> String {
    match (cpus, avoided) {
        (None, _) => String::new(),
        (Some(_), Ok(Some(a))) => match a.left() {
            [c] => format!("; launcher and supervisor on CPU {c}"),
            left => format!(
                "; launcher and supervisor on CPUs {}",
                left.iter()
                    .map(|c| c.to_string())
                    .collect::<Vec<_>>()
                    .join(",")
            ),
        },
        (Some(_), Ok(None)) => {
            "; launcher and supervisor not moved (no other CPU, or off these already)".into()
        }
        (Some(_), Err(e)) => format!("; launcher and supervisor unpinned ({e})"),
    }
}

/// How long a lockstep run may make no progress before the launcher gives up on it (a dead process is reported
/// at once; this is for one that hangs).
const LOCKSTEP_STALL: Duration = Duration::from_secs(5);

/// Runs `scenario` for `duration` simulated seconds on the real processes. `progress(t)` is called about every
/// 0.1 s of simulated time and `notice` when the drives stop or resume; `stop` (Ctrl-C) ends the run early with
/// what was recorded so far.
#[allow(clippy::too_many_arguments)]
pub fn run(
    role: &Role,
    sources: &Sources,
    scenario: &Scenario,
    settings: &RealtimeSettings,
    duration: f64,
    stop: &AtomicBool,
    progress: impl FnMut(f64),
    notice: impl FnMut(Notice),
) -> Result<RunOutput, String> {
    match role.motors() {
        6 => run_with::<6>(
            role, sources, scenario, settings, duration, stop, progress, notice, None,
        ),
        MOTORS => run_with::<MOTORS>(
            role, sources, scenario, settings, duration, stop, progress, notice, None,
        ),
        72 => run_with::<72>(
            role, sources, scenario, settings, duration, stop, progress, notice, None,
        ),
        288 => run_with::<288>(
            role, sources, scenario, settings, duration, stop, progress, notice, None,
        ),
        n => Err(ipc::unsupported_motors(n)),
    }
}

/// A look at every tick of a run: hal-sim's status of tick k (the measured state, and whether the torque it
/// applied over the period before was the answer to tick k − 1) with rt-core's telemetry of the same tick. An error
/// ends the run.
pub type CycleHook<'a, const M: usize> =
    &'a mut dyn FnMut(&HalStatus<M>, &Telemetry<M>) -> Result<(), String>;

/// [`run`], calling `on_cycle` for every tick of the scenario that both hal-sim and rt-core reported, in order.
#[allow(clippy::too_many_arguments)]
pub fn run_with<const M: usize>(
    role: &Role,
    sources: &Sources,
    scenario: &Scenario,
    settings: &RealtimeSettings,
    duration: f64,
    stop: &AtomicBool,
    mut progress: impl FnMut(f64),
    mut notice: impl FnMut(Notice),
    mut on_cycle: Option<CycleHook<'_, M>>,
) -> Result<RunOutput, String> {
    let started = Instant::now();
    if role.motors() != M || !ipc::MOTOR_COUNTS.contains(&M) {
        return Err(ipc::unsupported_motors(role.motors()));
    }
    if !(duration.is_finite() && duration > 0.0) {
        return Err(format!("duration {duration} s: must be finite and > 0"));
    }
    if !(settings.rate_hz.is_finite() && (100.0..=100_000.0).contains(&settings.rate_hz)) {
        return Err(format!(
            "rate {} Hz: must be 100 to 100000",
            settings.rate_hz
        ));
    }
    let ts = 1.0 / settings.rate_hz;
    let period_ns = fbc_timing::period_ns(settings.rate_hz);
    fbc_timing::PlanCadence::new(settings.plan_period_s, ts).map_err(|e| e.to_string())?;
    let contract = settings
        .stop_after
        .contract(period_ns)
        .map_err(|e| e.to_string())?;
    if let LaunchClock::Lockstep { pace } = settings.clock {
        fbc_timing::Pace::new(pace, period_ns, 0).map_err(|e| e.to_string())?;
    }
    let lockstep = matches!(settings.clock, LaunchClock::Lockstep { .. });
    let mut bound = scenario.clone();
    bound.check_against(role).map_err(|e| e.to_string())?;
    let scenario = &bound;
    let [hal_bin, sup_bin, rt_bin] = binaries(settings.bin_dir.as_deref())?;
    std::fs::create_dir_all(&settings.log_dir)
        .map_err(|e| format!("cannot create {}: {e}", settings.log_dir.display()))?;
    let name = settings
        .instance
        .clone()
        .unwrap_or_else(fresh_instance_name);
    let instance = Instance::new(&name).map_err(|e| e.to_string())?;
    let builder =
        PlanBuilder::new(role.clone(), 1.0 / settings.rate_hz).map_err(|e| e.to_string())?;

    let mut sys = System {
        instance: instance.clone(),
        procs: Vec::new(),
    };
    let [hal_args, rt_args, sup_args] = child_args(&name, sources, scenario, settings, M);

    // The soft side keeps off the real-time CPU: this loop, whose recorder drains 10 000 records a second from
    // buffers of 0.1 s at 48 arms, and the supervisor, which inherits the set. Left to the scheduler, the loop
    // ran on hal-sim's and rt-core's CPU 1 in 322 of 383 samples of one 48-arm run, with the few per cent of it
    // the two leave, and the recorder lost holes of up to 0.8 s. hal-sim and rt-core pin themselves.
    let soft_cpus = match (settings.clock, settings.cpus) {
        (LaunchClock::Realtime, Some((h, r))) => fbc_process::platform::avoid_cpus(&[h, r]),
        _ => Ok(None),
    };
    let soft_place = soft_placement_text(settings.cpus, &soft_cpus);
    // The launcher's own ports exist before the children, so no record is lost at the start.
    let node = instance.node("rt-launch").map_err(|e| e.to_string())?;
    let tel_sub = instance
        .telemetry::<M>(&node)
        .map_err(|e| e.to_string())?
        .subscriber_builder()
        .buffer_size(ipc::record_buffer::<Telemetry<M>>())
        .create()
        .map_err(|e| instance.port_error("telemetry subscriber", e).to_string())?;
    let hal_sub = instance
        .hal_status::<M>(&node)
        .map_err(|e| e.to_string())?
        .subscriber_builder()
        .buffer_size(ipc::record_buffer::<HalStatus<M>>())
        .create()
        .map_err(|e| instance.port_error("hal-status subscriber", e).to_string())?;
    let mark_pub = match lockstep && !settings.interactive {
        true => Some(
            instance
                .recorder_mark(&node)
                .map_err(|e| e.to_string())?
                .publisher_builder()
                .create()
                .map_err(|e| {
                    instance
                        .port_error("recorder-mark publisher", e)
                        .to_string()
                })?,
        ),
        false => None,
    };
    let hal_ctl = instance.hal_control(&node).map_err(|e| e.to_string())?;
    let sup_ctl = instance.supervisor_cli(&node).map_err(|e| e.to_string())?;

    sys.spawn("hal-sim", &hal_bin, &hal_args, &settings.log_dir)?;
    sys.spawn("supervisor", &sup_bin, &sup_args, &settings.log_dir)?;

    // The scenario, scheduled before rt-core starts and so before the brakes come off.
    let startup = Duration::from_secs(20);
    let request_hal = |req: HalRequest| -> Result<(), String> {
        let reply =
            ipc::call(&instance, &hal_ctl, "hal-sim", req, startup).map_err(|e| e.to_string())?;
        if reply.ok == 1 {
            Ok(())
        } else {
            Err(format!("hal-sim refused the scenario: {}", reply.text()))
        }
    };
    let (pushes, inserts, steps) = if settings.interactive {
        (&[][..], &[][..], &[][..])
    } else {
        (
            &scenario.pushes[..],
            &scenario.inserts[..],
            &scenario.steps[..],
        )
    };
    for p in pushes {
        request_hal(HalRequest {
            arm: p.arm as u64,
            scheduled: 1,
            profile: match p.profile {
                Profile::RaisedCosine => 0,
                Profile::Constant => 1,
            },
            at_s: p.start,
            duration_s: p.duration,
            peak: p.peak,
            direction: p.direction,
            ..HalRequest::new(HAL_OP_PUSH)
        })
        .map_err(|e| with_dead(&mut sys, e))?;
    }
    let hands = if settings.interactive {
        &[][..]
    } else {
        &scenario.hands[..]
    };
    // the scenario's walls stand from the start, interactive or not: they are the world's
    for &(w, robot) in &scenario.walls {
        request_hal(HalRequest {
            arm: robot.map_or(u64::MAX, |r| r as u64),
            position: w.point.into(),
            direction: w.normal.into_inner().into(),
            stiffness: w.stiffness,
            damping: w.damping,
            ..HalRequest::new(HAL_OP_WALL)
        })
        .map_err(|e| with_dead(&mut sys, e))?;
    }
    for h in hands {
        for &(t, position) in &h.path {
            request_hal(HalRequest {
                arm: h.robot as u64,
                scheduled: 1,
                at_s: t,
                position,
                stiffness: h.stiffness,
                damping: h.damping,
                ..HalRequest::new(HAL_OP_HAND)
            })
            .map_err(|e| with_dead(&mut sys, e))?;
        }
    }
    for i in inserts {
        request_hal(HalRequest {
            scheduled: 1,
            at_s: i.t,
            release_s: i.release_s,
            ..HalRequest::new(HAL_OP_INSERT)
        })
        .map_err(|e| with_dead(&mut sys, e))?;
    }
    for s in steps {
        let reply = ipc::call(
            &instance,
            &sup_ctl,
            "supervisor",
            CliRequest::new(CLI_OP_STEP, s.step as u64, Some(s.t)),
            startup,
        )
        .map_err(|e| with_dead(&mut sys, e.to_string()))?;
        if reply.ok != 1 {
            return Err(format!(
                "the supervisor refused the scenario: {}",
                reply.text()
            ));
        }
    }
    sys.spawn("rt-core", &rt_bin, &rt_args, &settings.log_dir)?;

    let ticks_total = if settings.interactive {
        0
    } else {
        (duration * settings.rate_hz).round() as u64
    };
    // Interactive runs are open-ended: they keep counters, not samples.
    let keep = !settings.interactive;
    let mut records: Vec<Record> =
        Vec::with_capacity((ticks_total / settings.record_every.max(1)) as usize + 1);
    let mut pending: VecDeque<HalStatus<M>> = VecDeque::new();
    let mut tels: VecDeque<Telemetry<M>> = VecDeque::new();
    let steal = fbc_process::procinfo::StealWatch::start();
    let mut report = RealtimeReport {
        instance: name.clone(),
        wait: settings.wait.clone(),
        placement: format!(
            "{}{soft_place}",
            placement_text(settings.cpus, settings.priorities)
        ),
        stop_after_ms: contract.stop_after_ns() as f64 / 1e6,
        stop_after_periods: contract.periods(period_ns),
        ..RealtimeReport::default()
    };
    let samples = if keep && !lockstep {
        ticks_total as usize + 1
    } else {
        0
    };
    let mut wake_late: Vec<u64> = Vec::with_capacity(samples);
    let mut response: Vec<u64> = Vec::with_capacity(samples);
    let mut compute: Vec<u64> = Vec::with_capacity(samples);
    let mut hal_publish: VecDeque<(u64, u64)> = VecDeque::new();
    let mut min_speed = f64::INFINITY;
    let mut bursts = MissBursts::default();
    let mut latency = crate::metrics::LimitLatency::new(role);
    let mut last_hal: Option<HalStatus<M>> = None;
    let mut last_mode = HAL_WAITING;
    let mut last_tel_tick = 0u64;
    let mut status_gaps = StatusGaps::default();
    // every tick before this one is paired (lockstep: all of them; real time: those that came)
    let mut paired_up_to = 0u64;
    let mut last_progress = 0.0;
    // hal-sim's first status after its world moved (publication stamp, simulated time): the run's real-time
    // factor is taken on hal-sim's clock, not on when this loop read the statuses
    let mut moved: Option<(u64, f64)> = None;
    let mut last_activity = Instant::now();
    let record_every = settings.record_every.max(1);
    // lockstep runs as fast as it goes: poll often enough that hal-sim rarely waits for the recorder's window
    let poll = if lockstep {
        Duration::from_micros(200)
    } else {
        Duration::from_millis(1)
    };
    loop {
        std::thread::sleep(poll);
        let mut got = false;
        while let Ok(Some(h)) = hal_sub.receive() {
            let h = *h;
            got = true;
            if h.mode != HAL_WAITING {
                status_gaps.observe(h.tick);
                report.statuses_lost = status_gaps.lost;
                if keep && !lockstep {
                    wake_late.push(h.wake_ns.saturating_sub(h.deadline_ns));
                    hal_publish.push_back((h.tick, h.stamp_ns));
                }
                bursts.observe(h.time_s, h.misses);
                if h.mode == HAL_RUNNING
                    && h.tick < ticks_total
                    && crate::metrics::counts_for_min_speed(h.time_s)
                {
                    min_speed = h.omega.iter().fold(min_speed, |m, w| m.min(w.abs()));
                }
                if keep {
                    pending.push_back(h);
                }
            }
            if h.mode != last_mode {
                match h.mode {
                    HAL_SAFE_STOP => notice(Notice::SafeStop { t_s: h.time_s }),
                    HAL_RUNNING if last_mode == HAL_SAFE_STOP => {
                        notice(Notice::Resumed { t_s: h.time_s })
                    }
                    _ => {}
                }
                last_mode = h.mode;
            }
            if h.time_s > 0.0 && moved.is_none() {
                moved = Some((h.stamp_ns, h.time_s));
            }
            last_hal = Some(h);
        }
        while let Ok(Some(t)) = tel_sub.receive() {
            let t = *t;
            last_tel_tick = t.tick;
            report.plans_refused_by_rt_core = t.plans_refused;
            report.rt_core_heap_allocs = t.heap_allocs;
            if keep && !lockstep {
                compute.push(t.compute_ns);
                while hal_publish.front().is_some_and(|&(k, _)| k < t.tick) {
                    hal_publish.pop_front();
                }
                if let Some(&(k, stamp)) = hal_publish.front()
                    && k == t.tick
                {
                    response.push(t.command_stamp_ns.saturating_sub(stamp));
                }
            }
            if keep {
                tels.push_back(t);
            }
        }
        // Pair the telemetry of tick k with hal-sim's status of tick k.
        while let (Some(h), Some(t)) = (pending.front(), tels.front()) {
            if h.tick < t.tick {
                pending.pop_front();
                report.ticks_without_telemetry += 1;
            } else if t.tick < h.tick {
                tels.pop_front();
            } else {
                let t_s = h.time_s;
                if h.tick < ticks_total {
                    if let Some(f) = on_cycle.as_mut() {
                        f(h, t)?;
                    }
                    latency.observe(h.tick, &h.theta, &h.omega, t.active_limits);
                    if h.tick % record_every == 0 {
                        let normal = h.normal[..role.machine.robots()].to_vec();
                        records.push(make_record(
                            &builder,
                            t.step as u32,
                            &h.theta,
                            &h.omega,
                            t,
                            &t.tau,
                            normal,
                            tips_of(role, h),
                            scenario,
                            t_s,
                        ));
                    }
                }
                paired_up_to = h.tick + 1;
                pending.pop_front();
                tels.pop_front();
            }
        }
        if let Some(mark) = &mark_pub
            && let Ok(s) = mark.loan_uninit()
        {
            let _ = s
                .write_payload(RecorderMark {
                    read_up_to: paired_up_to,
                    last_tick: ticks_total.saturating_sub(1),
                })
                .send();
        }
        if got {
            last_activity = Instant::now();
        }
        let t_now = last_hal.map_or(0.0, |h| h.time_s);
        if t_now - last_progress >= 0.1 {
            last_progress = t_now;
            progress(t_now);
        }
        if let Some(h) = last_hal {
            report.deadline_misses = h.misses;
            if h.safe_stops > 0 && report.first_safe_stop_s.is_none() {
                report.first_safe_stop_s = Some(h.time_s);
            }
            report.safe_stops = h.safe_stops;
            report.simulator_stalls = h.stalls;
            report.simulator_stalled_ms = h.stalled_ns as f64 / 1e6;
            report.controller_holds = h.holds;
            report.controller_held_ms = h.held_ns as f64 / 1e6;
        }
        let done = if lockstep {
            paired_up_to >= ticks_total
        } else {
            t_now >= duration && last_tel_tick + 1 >= ticks_total
        };
        if !settings.interactive && done {
            break;
        }
        if stop.load(Ordering::Relaxed) {
            report.stopped_by_user = true;
            break;
        }
        if let Some(dead) = sys.dead_child() {
            return Err(format!("the run stopped at t = {t_now:.3} s: {dead}"));
        }
        let silent = last_activity.elapsed();
        if lockstep && silent > LOCKSTEP_STALL && !settings.interactive {
            return Err(format!(
                "lockstep: no progress for {} s at t = {t_now:.4} s (tick {}); the processes' logs are in {}:\n    {}",
                LOCKSTEP_STALL.as_secs(),
                last_hal.map_or(0, |h| h.tick),
                settings.log_dir.display(),
                sys.tails()
            ));
        }
        if silent > startup && !(lockstep && settings.interactive) {
            return Err(format!(
                "no status from hal-sim for {} s (logs in {})",
                startup.as_secs(),
                settings.log_dir.display()
            ));
        }
    }
    // Final counters from the supervisor before everything stops.
    let sup_status = ipc::call(
        &instance,
        &sup_ctl,
        "supervisor",
        CliRequest::new(CLI_OP_STATUS, 0, None),
        Duration::from_secs(2),
    )
    .ok()
    .and_then(|r| serde_json::from_str::<serde_json::Value>(r.text()).ok());
    drop((tel_sub, hal_sub, hal_ctl, sup_ctl, mark_pub));
    sys.stop(Duration::from_secs(3));
    drop(node);
    instance.remove_dead_nodes();
    instance.remove_management_segment();
    report.leftover_files = instance
        .leftover_files()
        .iter()
        .map(|p| p.display().to_string())
        .collect();
    report.worst_burst_misses = bursts.worst();
    report.worst_burst_from_s = bursts.worst_from_s();
    for v in [&mut wake_late, &mut response, &mut compute] {
        v.sort_unstable();
    }
    report.hal_wake_late_p50_us = percentile(&wake_late, 0.5);
    report.hal_wake_late_p99_us = percentile(&wake_late, 0.99);
    report.response_p50_us = percentile(&response, 0.5);
    report.response_p99_us = percentile(&response, 0.99);
    report.response_max_us = response.last().map_or(0.0, |&v| v as f64 / 1e3);
    report.compute_p50_us = percentile(&compute, 0.5);

    let soft = sup_status.as_ref().map(|s| &s["soft_loop"]);
    let num = |k: &str| soft.and_then(|s| s[k].as_f64());
    let plans = supervisor::soft_loop::SoftLoopStats {
        plans_built: num("plans_built").unwrap_or(0.0) as u64,
        plans_refused: num("plans_refused").unwrap_or(0.0) as u64,
        rank_min: num("rank_min").unwrap_or(0.0) as u32,
        condition_min: num("condition_min").unwrap_or(f64::NAN),
        condition_max: num("condition_max").unwrap_or(f64::NAN),
        substitutions: num("substitutions").unwrap_or(0.0) as u64,
        refusals: num("refusals").unwrap_or(0.0) as u64,
        releases: num("releases").unwrap_or(0.0) as u64,
    };
    // the supervisor keeps its newest 64 events in its status; the counters above count them all
    let exceptions = sup_status
        .as_ref()
        .and_then(|s| s["exceptions"]["events"].as_array().cloned())
        .unwrap_or_default()
        .into_iter()
        .filter_map(|e| serde_json::from_value(e).ok())
        .collect();
    report.host_steal_max_ms = steal.finish();
    let (mode, deadline_misses, realtime, lockstep_report, ticks) = match settings.clock {
        LaunchClock::Realtime => (
            "realtime",
            Some(report.deadline_misses),
            serde_json::to_value(&report).ok(),
            None,
            last_hal.map_or(0, |h| h.tick),
        ),
        LaunchClock::Lockstep { pace } => (
            "lockstep",
            None,
            None,
            serde_json::to_value(LockstepReport {
                instance: name.clone(),
                pace,
                deadline_figures: NO_DEADLINE_FIGURES,
                plans_refused_by_rt_core: report.plans_refused_by_rt_core,
                rt_core_heap_allocs: report.rt_core_heap_allocs,
                leftover_files: report.leftover_files.clone(),
                stopped_by_user: report.stopped_by_user,
            })
            .ok(),
            paired_up_to.min(ticks_total),
        ),
    };
    let plan_build_us = soft.and_then(|s| serde_json::from_value(s["plan_build_us"].clone()).ok());
    let cycle_compute_us = (!lockstep).then(|| {
        supervisor::soft_loop::Quantiles::of(
            &compute.iter().map(|&n| n as f64 / 1e3).collect::<Vec<_>>(),
        )
    });
    let plan_forms = sup_status
        .as_ref()
        .and_then(|s| s["plan"]["form"].as_str())
        .map(|f| vec![f.to_string()])
        .unwrap_or_default();
    Ok(RunOutput {
        plan_build_us,
        cycle_compute_us: cycle_compute_us.flatten(),
        plan_forms,
        exceptions,
        limit_latency_ticks: latency.latencies,
        mode: mode.into(),
        deadline_misses,
        realtime,
        lockstep: lockstep_report,
        safe_stop_s: report.first_safe_stop_s,
        records,
        ticks,
        plans,
        min_motor_speed: min_speed,
        // from hal-sim's first tick (the time before the first status seen counted as simulated) to its last
        running_s: match (moved, last_hal) {
            (Some((stamp, t)), Some(h)) => h.stamp_ns.saturating_sub(stamp) as f64 / 1e9 + t,
            _ => 0.0,
        },
        wall_s: started.elapsed().as_secs_f64(),
    })
}

fn with_dead(sys: &mut System, error: String) -> String {
    match sys.dead_child() {
        Some(dead) => format!("{error}; {dead}"),
        None => error,
    }
}

#[cfg(test)]
mod tests {
    use super::{MissBursts, StatusGaps, default_wait, placement_args, placement_text};

    #[test]
    fn on_one_cpu_hal_sim_steps_ahead_below_a_blocking_rt_core() {
        let fifo = Some((85, 80));
        let (h, r) = placement_args(1, 1, fifo, "event");
        assert_eq!(h, ["--cpu", "1", "--step-ahead-at", "79"]);
        assert_eq!(r, ["--cpu", "1", "--no-dry-run"]);
        // a spinning rt-core never leaves the CPU to a wait below it, and a hybrid one spins before each state
        assert_eq!(placement_args(1, 1, fifo, "spin").0, ["--cpu", "1"]);
        assert_eq!(placement_args(1, 1, fifo, "hybrid").0, ["--cpu", "1"]);
        // apart, or without SCHED_FIFO, nothing to hand over
        assert_eq!(
            placement_args(0, 1, fifo, "hybrid"),
            (
                vec!["--cpu".to_string(), "0".into()],
                vec!["--cpu".to_string(), "1".into()]
            )
        );
        assert_eq!(placement_args(1, 1, None, "event").0, ["--cpu", "1"]);
    }

    #[test]
    fn rt_core_waits_on_events_by_default_only_on_hal_sim_s_cpu_at_fifo() {
        let fifo = Some((85, 80));
        assert_eq!(default_wait(Some((1, 1)), fifo), "event");
        assert_eq!(default_wait(Some((0, 1)), fifo), "hybrid");
        assert_eq!(default_wait(Some((1, 1)), None), "hybrid");
        assert_eq!(default_wait(None, fifo), "hybrid");
    }

    #[test]
    fn the_placement_says_where_the_loops_ran() {
        assert_eq!(
            placement_text(Some((1, 1)), Some((85, 80))),
            "hal-sim and rt-core on CPU 1, SCHED_FIFO 85/80"
        );
        assert_eq!(
            placement_text(Some((0, 1)), None),
            "hal-sim on CPU 0, rt-core on CPU 1, normal scheduling"
        );
        let n = std::thread::available_parallelism().map_or(1, |n| n.get());
        assert!(
            placement_text(None, Some((85, 80))).starts_with(&format!("unpinned, {n} CPU")),
            "nothing pinned: says how many CPUs the launcher had"
        );
    }

    #[test]
    fn the_densest_window_of_misses_is_found_with_its_start() {
        let mut b = MissBursts::default();
        // 1 kHz records: one miss at 0.05 s, then 30 misses from 1.000 to 1.029 s, then 5 more spread over 2 s.
        let mut misses = 0;
        for k in 0..4000u64 {
            let t = k as f64 * 1e-3;
            if k == 50 || (1000..1030).contains(&k) || (k >= 2000 && k % 400 == 0) {
                misses += 1;
            }
            b.observe(t, misses);
        }
        assert_eq!(b.worst, 30);
        let from = b.worst_from_s.unwrap();
        assert!((0.929..1.0).contains(&from), "{from}");
    }

    #[test]
    fn statuses_lost_are_the_gaps_in_their_ticks() {
        let mut g = StatusGaps::default();
        for k in [5, 6, 7, 10, 11, 30] {
            g.observe(k);
        }
        assert_eq!(g.lost, 2 + 18);
        // a restarted hal-sim: no gap counted back to 0, then its own gaps
        for k in [0, 1, 3] {
            g.observe(k);
        }
        assert_eq!(g.lost, 21);
    }

    #[test]
    fn a_run_without_misses_has_no_burst() {
        let mut b = MissBursts::default();
        for k in 0..500u64 {
            b.observe(k as f64 * 1e-3, 0);
        }
        assert_eq!((b.worst, b.worst_from_s), (0, None));
    }
}
