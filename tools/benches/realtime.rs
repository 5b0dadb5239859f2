//! The real-time split's targets, measured in one run on one machine:
//!
//! 1. a bare iceoryx2 ping-pong between two processes at the control rate — the floor for "state published →
//!    command published";
//! 2. the system (hal-sim, supervisor, rt-core) at 10 kHz with each wait strategy: rt-core's response time from
//!    the processes' own stamps, deadline misses, hal-sim's wake-up lateness, rt-core's CPU use and resident
//!    memory at the start and the end;
//! 3. `supervisor step` latency: request sent → first cycle that runs the new step.
//!
//! `cargo build --release --workspace && cargo bench -p fbc-tools --bench realtime` (the process binaries must be
//! built). `FBC_BENCH_SECONDS` sets the length of each system run (default 10); `FBC_BENCH_WAITS` the strategies
//! (default `hybrid,spin,event`). SCHED_FIFO and pinning are requested as rt-launch does (rt-core 80 on the last
//! CPU, hal-sim 85 on the one before, the ping-pong likewise) and the figures say what was granted.

use fbc_contract::{CLI_OP_STEP, CliRequest, HalStatus, Telemetry};
use fbc_process::ipc::{self, Instance, MOTORS};
use fbc_process::platform::{self, RealtimeRequest, monotonic_ns};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

const PERIOD_NS: u64 = 100_000;

fn cpus() -> (Option<usize>, Option<usize>) {
    let n = std::thread::available_parallelism().map_or(1, |n| n.get());
    if n >= 2 {
        (Some(n - 2), Some(n - 1))
    } else {
        (None, None)
    }
}

fn pct(v: &mut [u64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_unstable();
    v[((v.len() - 1) as f64 * q).round() as usize] as f64 / 1e3
}

fn pong(instance: &str) {
    let inst = Instance::new(instance).unwrap();
    platform::apply_realtime(&RealtimeRequest {
        priority: Some(80),
        cpu: cpus().1,
        lock_memory: true,
        prefault_stack: 0,
        hold_cpus_awake: true,
    });
    fbc_tools::jitter::baseline::pong(&inst, Duration::from_secs(120), &AtomicBool::new(false))
        .unwrap();
}

/// Ping at the control rate, with rt-jitter's ping-pong (the pong in a child process); returns one-way times
/// "ping published → pong published" [ns].
fn ping_pong(n: u64) -> (fbc_tools::jitter::Recorder, String) {
    let name = format!("bench-pp-{}", std::process::id());
    let inst = Instance::new(&name).unwrap();
    let mut child = Command::new(std::env::current_exe().unwrap())
        .env("FBC_BENCH_PONG", &name)
        .spawn()
        .unwrap();
    let grant = platform::apply_realtime(&RealtimeRequest {
        priority: Some(85),
        cpu: cpus().0,
        lock_memory: true,
        prefault_stack: 0,
        hold_cpus_awake: true,
    });
    let out = fbc_tools::jitter::baseline::ping(&inst, PERIOD_NS, n, 2000, &AtomicBool::new(false))
        .unwrap();
    let _ = child.wait();
    inst.remove_dead_nodes();
    inst.remove_management_segment();
    (out, grant.describe())
}

/// The machine's own limit: a bare `clock_nanosleep(TIMER_ABSTIME)` loop at the control rate, at hal-sim's
/// priority and CPU (what cyclictest measures). Returns the wake-up lateness per tick [ns].
fn timer_baseline(n: u64) -> Vec<u64> {
    platform::apply_realtime(&RealtimeRequest {
        priority: Some(85),
        cpu: cpus().0,
        lock_memory: true,
        prefault_stack: 0,
        hold_cpus_awake: true,
    });
    let mut out = Vec::with_capacity(n as usize);
    let mut deadline = monotonic_ns() + PERIOD_NS;
    for _ in 0..n {
        platform::sleep_until_ns(deadline);
        out.push(monotonic_ns().saturating_sub(deadline));
        deadline += PERIOD_NS;
    }
    out
}

fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let release = exe.parent().unwrap().parent().unwrap().to_path_buf();
    let p = release.join(name);
    assert!(
        p.is_file(),
        "{} not found: run `cargo build --release --workspace` first",
        p.display()
    );
    p
}

fn proc_cpu_s(pid: u32) -> f64 {
    fbc_process::procinfo::cpu_time_s(pid as i32).unwrap_or(0.0)
}

fn proc_rss_kib(pid: u32) -> u64 {
    fbc_process::procinfo::resident_bytes(Some(pid as i32)).unwrap_or(0) / 1024
}

struct Kill(Vec<Child>);
impl Drop for Kill {
    fn drop(&mut self) {
        for c in &mut self.0 {
            // SAFETY: our own child.
            unsafe { libc::kill(c.id() as libc::pid_t, libc::SIGTERM) };
        }
        for c in &mut self.0 {
            let _ = c.wait();
        }
    }
}

fn system(wait: &str, seconds: f64, step_trials: usize) {
    let name = format!("bench-{wait}-{}", std::process::id());
    let inst = Instance::new(&name).unwrap();
    let (hc, rc) = cpus();
    let log = |n: &str| {
        std::fs::File::create(std::env::temp_dir().join(format!("{name}-{n}.log"))).unwrap()
    };
    let mut hal = vec![
        "--instance".to_string(),
        name.clone(),
        "run".into(),
        "--priority".into(),
        "85".into(),
        "--mlock".into(),
        "--allow-degraded".into(),
        "--max-misses".into(),
        "1000000".into(),
    ];
    let mut rt = vec![
        "--instance".to_string(),
        name.clone(),
        "--wait".into(),
        wait.into(),
        "--priority".into(),
        "80".into(),
        "--allow-degraded".into(),
        "--stats-every".into(),
        "0".into(),
    ];
    if let (Some(h), Some(r)) = (hc, rc) {
        let (h, r) = fbc_tools::realtime::placement_args(h, r, Some((85, 80)), wait);
        hal.extend(h);
        rt.extend(r);
    }
    let node = inst.node("bench").unwrap();
    let tel = inst
        .telemetry::<MOTORS>(&node)
        .unwrap()
        .subscriber_builder()
        .buffer_size(ipc::record_buffer::<Telemetry<MOTORS>>())
        .create()
        .unwrap();
    let hs = inst
        .hal_status::<MOTORS>(&node)
        .unwrap()
        .subscriber_builder()
        .buffer_size(ipc::record_buffer::<HalStatus<MOTORS>>())
        .create()
        .unwrap();
    let sup_ctl = inst.supervisor_cli(&node).unwrap();
    let spawn = |b: &str, args: &[String], l: &str| {
        Command::new(bin(b))
            .args(args)
            .stdin(Stdio::null())
            .stdout(log(l))
            .stderr(log(l))
            .spawn()
            .unwrap()
    };
    let mut kids = Kill(Vec::new());
    kids.0.push(spawn("hal-sim", &hal, "hal-sim"));
    kids.0.push(spawn(
        "supervisor",
        &["--instance".to_string(), name.clone(), "run".into()],
        "supervisor",
    ));
    kids.0.push(spawn("rt-core", &rt, "rt-core"));
    let rt_pid = kids.0[2].id();

    let drain = |tels: &mut Vec<Telemetry<MOTORS>>, hals: &mut Vec<HalStatus<MOTORS>>| {
        while let Ok(Some(t)) = tel.receive() {
            tels.push(*t);
        }
        while let Ok(Some(h)) = hs.receive() {
            hals.push(*h);
        }
    };
    // warm up: 1 s of running
    let (mut tels, mut hals) = (Vec::new(), Vec::new());
    let t0 = Instant::now();
    while hals
        .last()
        .is_none_or(|h: &HalStatus<MOTORS>| h.time_s < 1.0)
    {
        drain(&mut tels, &mut hals);
        std::thread::sleep(Duration::from_millis(1));
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "the system did not start ({name})"
        );
    }
    tels.clear();
    let misses0 = hals.last().unwrap().misses;
    hals.clear();
    let rss0 = proc_rss_kib(rt_pid);
    let cpu0 = proc_cpu_s(rt_pid);
    let w0 = Instant::now();
    while w0.elapsed().as_secs_f64() < seconds {
        drain(&mut tels, &mut hals);
        std::thread::sleep(Duration::from_millis(1));
    }
    let wall = w0.elapsed().as_secs_f64();
    let cpu = (proc_cpu_s(rt_pid) - cpu0) / wall;
    let rss1 = proc_rss_kib(rt_pid);
    let publish: std::collections::HashMap<u64, u64> =
        hals.iter().map(|h| (h.tick, h.stamp_ns)).collect();
    let mut response: Vec<u64> = tels
        .iter()
        .filter_map(|t| {
            publish
                .get(&t.tick)
                .map(|&p| t.command_stamp_ns.saturating_sub(p))
        })
        .collect();
    let mut late: Vec<u64> = hals
        .iter()
        .map(|h| h.wake_ns.saturating_sub(h.deadline_ns))
        .collect();
    let ticks = hals.len() as u64;
    let misses = hals.last().map_or(0, |h| h.misses) - misses0;
    let late_half = late.iter().filter(|&&l| l > PERIOD_NS / 2).count();
    let heap = tels.last().map_or(0, |t| t.heap_allocs);

    // Step latency: request sent (by a client that is already connected, as a CLI is once it has started) → the
    // first telemetry record of a cycle that ran the new step.
    let client = sup_ctl.client_builder().create().unwrap();
    let mut step_lat: Vec<u64> = Vec::new();
    for k in 0..step_trials {
        let target = if k % 2 == 0 { 2 } else { 1 };
        drain(&mut tels, &mut hals);
        tels.clear();
        hals.clear();
        let sent = monotonic_ns();
        let r = ipc::call_on(
            &inst,
            &client,
            "supervisor",
            CliRequest {
                op: CLI_OP_STEP,
                step: target,
                scheduled: 0,
                at_s: 0.0,
            },
            Duration::from_secs(2),
        )
        .unwrap();
        assert_eq!(r.ok, 1, "{}", r.text());
        let t0 = Instant::now();
        'wait: while t0.elapsed() < Duration::from_secs(1) {
            while let Ok(Some(t)) = tel.receive() {
                if t.step == target {
                    step_lat.push(t.received_ns.saturating_sub(sent));
                    break 'wait;
                }
            }
            std::thread::sleep(Duration::from_micros(100));
        }
        std::thread::sleep(Duration::from_millis(30));
    }
    drop(kids);
    drop((client, tel, hs, sup_ctl, node));
    std::thread::sleep(Duration::from_millis(200));
    inst.remove_dead_nodes();
    inst.remove_management_segment();
    println!(
        "system {wait:>6}: {ticks} ticks in {wall:.1} s; response p50 {:.2} µs p99 {:.2} µs max {:.1} µs; \
         hal-sim wake-up lateness p50 {:.1} µs p99 {:.1} µs, {late_half} later than T/2; {misses} misses \
         ({:.3} %); rt-core CPU {:.0} %, RSS {rss0} → {rss1} KiB, heap allocs {heap}; step change in force \
         after p50 {:.2} ms, max {:.2} ms ({} trials)",
        pct(&mut response, 0.5),
        pct(&mut response, 0.99),
        response.last().map_or(f64::NAN, |&v| v as f64 / 1e3),
        pct(&mut late, 0.5),
        pct(&mut late, 0.99),
        100.0 * misses as f64 / ticks.max(1) as f64,
        100.0 * cpu,
        pct(&mut step_lat, 0.5) / 1e3,
        step_lat.iter().max().map_or(f64::NAN, |&v| v as f64 / 1e6),
        step_lat.len(),
    );
}

fn main() {
    if let Ok(name) = std::env::var("FBC_BENCH_PONG") {
        pong(&name);
        return;
    }
    // cargo bench passes --bench; nothing else is expected.
    let seconds: f64 = std::env::var("FBC_BENCH_SECONDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10.0);
    let waits = std::env::var("FBC_BENCH_WAITS").unwrap_or_else(|_| "hybrid,spin,event".into());
    println!(
        "machine: {} CPUs, kernel {}",
        std::thread::available_parallelism().map_or(0, |n| n.get()),
        platform::kernel_release()
    );
    let n = (seconds * 1e4) as u64;
    let mut base = std::thread::spawn(move || timer_baseline(n))
        .join()
        .unwrap();
    let late_half = base.iter().filter(|&&l| l > PERIOD_NS / 2).count();
    println!(
        "timer baseline (clock_nanosleep, 10 kHz, FIFO 85): lateness p50 {:.1} µs p99 {:.1} µs p99.9 {:.1} µs \
         max {:.1} µs, {late_half} of {n} later than T/2 ({:.3} %)",
        pct(&mut base, 0.5),
        pct(&mut base, 0.99),
        pct(&mut base, 0.999),
        base.last().map_or(f64::NAN, |&v| v as f64 / 1e3),
        100.0 * late_half as f64 / n as f64
    );
    // On its own thread, so that its SCHED_FIFO and pinning do not stay with the thread that watches the system.
    let (pp, grant) = std::thread::spawn(move || ping_pong(n)).join().unwrap();
    println!(
        "ping-pong (2 processes, 10 kHz, busy-poll; {grant}): published → answer published p50 {:.2} µs \
         p99 {:.2} µs ({} samples)",
        pp.quantile_ns(0.5) as f64 / 1e3,
        pp.quantile_ns(0.99) as f64 / 1e3,
        pp.len()
    );
    for w in waits.split(',') {
        system(w.trim(), seconds, 20);
    }
}
