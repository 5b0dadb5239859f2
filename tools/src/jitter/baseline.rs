//! The machine's own limits, measured the way the system is: a bare periodic timer loop at hal-sim's rate, priority
//! and CPU, and a bare iceoryx2 ping-pong of the system's message types between two processes.

use super::stats::Recorder;
use fbc_contract::{MotorState, TorqueCommand};
use fbc_process::ipc::{Instance, MOTORS};
use fbc_process::platform::{self, RealtimeRequest, monotonic_ns, sleep_until_ns};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// A bare periodic loop at `period_ns` on the calling thread (whose scheduling the caller has set): per tick, how
/// late `clock_nanosleep(TIMER_ABSTIME)` woke it. Runs `ticks` ticks or until `stop`.
pub fn timer_loop(period_ns: u64, ticks: u64, stop: &AtomicBool) -> Recorder {
    let mut out = Recorder::new();
    let mut deadline = monotonic_ns() + period_ns;
    for _ in 0..ticks {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        sleep_until_ns(deadline);
        out.record(monotonic_ns().saturating_sub(deadline));
        deadline += period_ns;
    }
    out
}

/// The pong side of [`ping`]: answers every state on `instance` with a command stamped when it was published,
/// busy-polling as rt-core's spin wait does, until the ping says stop (tick `u64::MAX`), `stop` is set (SIGTERM,
/// SIGINT) or `limit` has passed. Returning drops its node, so nothing of it is left in shared memory.
pub fn pong(instance: &Instance, limit: Duration, stop: &AtomicBool) -> Result<(), String> {
    let node = instance.node("pong").map_err(|e| e.to_string())?;
    let sub = instance
        .motor_state::<MOTORS>(&node)
        .map_err(|e| e.to_string())?
        .subscriber_builder()
        .create()
        .map_err(|e| format!("{e:?}"))?;
    let publ = instance
        .torque::<MOTORS>(&node)
        .map_err(|e| e.to_string())?
        .publisher_builder()
        .create()
        .map_err(|e| format!("{e:?}"))?;
    let t0 = Instant::now();
    while t0.elapsed() < limit && !stop.load(Ordering::Relaxed) {
        if let Ok(Some(s)) = sub.receive() {
            if s.tick == u64::MAX {
                return Ok(());
            }
            let mut c = TorqueCommand::<MOTORS>::zeroed();
            c.tick = s.tick;
            if let Ok(l) = publ.loan_uninit() {
                let mut l = l.write_payload(c);
                // Stamped once the payload is written, just before the send, as rt-core stamps its command. The
                // stamp travels in `status`: this is a measurement, not a command.
                l.payload_mut().status = monotonic_ns();
                let _ = l.send();
            }
        }
        std::hint::spin_loop();
    }
    Ok(())
}

/// The ping side: publishes a state every `period_ns` on `instance` (whose pong runs in another process) and records,
/// per answered tick, "state published → answer published" from the two processes' stamps. The first `warmup` ticks
/// are not counted.
pub fn ping(
    instance: &Instance,
    period_ns: u64,
    ticks: u64,
    warmup: u64,
    stop: &AtomicBool,
) -> Result<Recorder, String> {
    let node = instance.node("ping").map_err(|e| e.to_string())?;
    let publ = instance
        .motor_state::<MOTORS>(&node)
        .map_err(|e| e.to_string())?
        .publisher_builder()
        .create()
        .map_err(|e| format!("{e:?}"))?;
    let sub = instance
        .torque::<MOTORS>(&node)
        .map_err(|e| e.to_string())?
        .subscriber_builder()
        .create()
        .map_err(|e| format!("{e:?}"))?;
    // wait for the pong to connect
    let t0 = Instant::now();
    while !instance.live_nodes().iter().any(|n| n == "pong") {
        if t0.elapsed() > Duration::from_secs(5) || stop.load(Ordering::Relaxed) {
            return Err("the ping-pong partner process did not start".into());
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    std::thread::sleep(Duration::from_millis(100));
    let mut out = Recorder::new();
    // The answer carries the pong's own stamp, so the ping need not watch for it: it collects the answers after
    // its next sleep, as hal-sim collects rt-core's commands. Spinning for them instead would starve a pong that
    // shares the ping's CPU at a lower priority (rt-launch's default placement, docs/timing.md). A tick's send time
    // is kept for `SENT` ticks; an answer later than that is not counted.
    const SENT: usize = 64;
    let mut sent_at = [(0u64, 0u64); SENT];
    let collect = |out: &mut Recorder, sent_at: &[(u64, u64); SENT]| {
        while let Ok(Some(c)) = sub.receive() {
            let (tick, sent) = sent_at[c.tick as usize % SENT];
            if tick == c.tick && tick > warmup {
                out.record(c.status.saturating_sub(sent));
            }
        }
    };
    let mut deadline = monotonic_ns() + period_ns;
    for k in 1..=ticks + warmup {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        sleep_until_ns(deadline);
        deadline += period_ns;
        collect(&mut out, &sent_at);
        let mut s = MotorState::<MOTORS>::zeroed();
        s.tick = k;
        let Ok(l) = publ.loan_uninit() else { continue };
        // stamped once the payload is written, just before the send, as hal-sim stamps its state
        let l = l.write_payload(s);
        sent_at[k as usize % SENT] = (k, monotonic_ns());
        let _ = l.send();
    }
    sleep_until_ns(deadline);
    collect(&mut out, &sent_at);
    let mut s = MotorState::<MOTORS>::zeroed();
    s.tick = u64::MAX;
    if let Ok(l) = publ.loan_uninit() {
        let _ = l.write_payload(s).send();
    }
    Ok(out)
}

/// What the baseline measured.
pub struct Baseline {
    pub timer: Recorder,
    pub ping_pong: Recorder,
    pub timer_grant: String,
    pub pong_grant: String,
    pub period_ns: u64,
}

/// How to take the baseline.
pub struct BaselineSettings<'a> {
    pub period_ns: u64,
    pub duration: Duration,
    /// SCHED_FIFO priority of the timer loop and the ping (the pong runs 5 below).
    pub priority: Option<i32>,
    /// CPUs of the timer loop and the ping, and of the pong.
    pub cpus: Option<(usize, usize)>,
    /// The rt-jitter binary, whose hidden `pong` subcommand is the ping-pong's other process.
    pub pong_exe: &'a Path,
    /// Say what is measured, on stderr.
    pub progress: bool,
}

/// Runs the two baselines: the timer loop and the ping on a thread of their own at the priority on the first CPU,
/// the pong as a child process 5 below on the second.
pub fn measure(s: &BaselineSettings, stop: &'static AtomicBool) -> Result<Baseline, String> {
    let period_ns = s.period_ns;
    let ticks = (s.duration.as_secs_f64() * 1e9 / period_ns as f64) as u64;
    let req = RealtimeRequest {
        priority: s.priority,
        cpu: s.cpus.map(|c| c.0),
        lock_memory: s.priority.is_some(),
        prefault_stack: 0,
        hold_cpus_awake: s.priority.is_some(),
    };
    if s.progress {
        eprintln!(
            "rt-jitter: baseline timer loop, {:.0} Hz for {:.1} s …",
            1e9 / period_ns as f64,
            s.duration.as_secs_f64()
        );
    }
    let timer_req = req.clone();
    let (timer, timer_grant) = std::thread::spawn(move || {
        let g = platform::apply_realtime(&timer_req);
        (timer_loop(period_ns, ticks, stop), g.describe())
    })
    .join()
    .map_err(|_| "the timer loop thread failed".to_string())?;
    if stop.load(Ordering::Relaxed) {
        return Ok(Baseline {
            timer,
            ping_pong: Recorder::new(),
            timer_grant,
            pong_grant: String::new(),
            period_ns,
        });
    }
    if s.progress {
        eprintln!(
            "rt-jitter: baseline ping-pong for {:.1} s …",
            s.duration.as_secs_f64()
        );
    }
    let name = format!("jitter-pp-{}", std::process::id());
    let instance = Instance::new(&name).map_err(|e| e.to_string())?;
    let mut pong = std::process::Command::new(s.pong_exe);
    pong.args(["pong", "--instance", &name]);
    if let Some(p) = s.priority {
        pong.args(["--priority", &(p - 5).max(1).to_string()]);
    }
    if let Some((_, c)) = s.cpus {
        pong.args(["--cpu", &c.to_string()]);
    }
    let mut child = pong
        .stderr(std::process::Stdio::piped())
        .spawn()
        .map_err(|e| format!("cannot start the pong process: {e}"))?;
    let inst = instance.clone();
    let result = std::thread::spawn(move || {
        platform::apply_realtime(&req);
        ping(&inst, period_ns, ticks, 2000, stop)
    })
    .join()
    .map_err(|_| "the ping thread failed".to_string())?;
    // The ping's last state tells the pong to stop, and it then drops its node itself. Killed while it did, it left
    // its node's monitor files in /tmp/iceoryx2/nodes in about one run of six, which the dead-node removal below
    // did not clear. A pong that has not exited after two seconds (the ping failed before its last state) is
    // killed.
    let waited = Instant::now();
    while waited.elapsed() < Duration::from_secs(2) && matches!(child.try_wait(), Ok(None)) {
        std::thread::sleep(Duration::from_millis(5));
    }
    let _ = child.kill();
    let out = child.wait_with_output().ok();
    let pong_grant = out
        .map(|o| String::from_utf8_lossy(&o.stderr).trim().to_string())
        .unwrap_or_default();
    instance.remove_dead_nodes();
    instance.remove_management_segment();
    Ok(Baseline {
        timer,
        ping_pong: result?,
        timer_grant,
        pong_grant,
        period_ns,
    })
}
