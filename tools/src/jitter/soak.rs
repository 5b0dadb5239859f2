//! `rt-jitter soak`: the system for a long time under a repeating task — Steps 1, 2, 3, 4 in a loop, a push on arm A
//! in each Step 2 — measured as `attach` does, with each process's memory at the start and the end, plans refused,
//! heap allocations, safe stops and step changes refused, and a verdict taken from the typed report.

use super::attach::{AttachData, Progress, attach};
use super::report::{self, Growth, Machine, SoakCounts, SoakReport, SystemReport, Verdict};
use super::run::settings_of;
use super::system::{Launched, SystemSettings};
use fbc_contract::{CLI_OP_STATUS, CLI_OP_STEP, CliRequest, HAL_OP_PUSH, HalRequest};
use fbc_process::ipc::{self, Instance};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Most that hal-sim's and rt-core's resident memory may grow over a soak: their memory is locked and preallocated,
/// so any growth is a leak; 64 KiB leaves room for the kernel's own accounting.
pub const SOAK_RT_GROWTH: i64 = 64 << 10;
/// Most that the supervisor's may grow: it keeps the newest 4096 exception events, about 1 MiB, plus the allocator's.
pub const SOAK_SUPERVISOR_GROWTH: i64 = 4 << 20;

/// The supervisor's status, as far as the soak reads it (every field required: a renamed one is an error, not 0).
#[derive(Debug, Deserialize)]
struct Status {
    rt_core: RtCoreStatus,
    soft_loop: SoftLoopStatus,
}

#[derive(Debug, Deserialize)]
struct RtCoreStatus {
    plans_refused: u64,
    heap_allocs: u64,
}

#[derive(Debug, Deserialize)]
struct SoftLoopStatus {
    plans_built: u64,
    substitutions: u64,
    releases: u64,
    refusals: u64,
}

fn status(instance: &Instance) -> Result<Status, String> {
    let node = instance
        .node("rt-jitter-status")
        .map_err(|e| e.to_string())?;
    let factory = instance.supervisor_cli(&node).map_err(|e| e.to_string())?;
    let reply = ipc::call(
        instance,
        &factory,
        "supervisor",
        CliRequest::new(CLI_OP_STATUS, 0, None),
        Duration::from_secs(2),
    )
    .map_err(|e| e.to_string())?;
    serde_json::from_str(reply.text()).map_err(|e| format!("the supervisor's status: {e}"))
}

/// Resident memory of each live process of the instance \[bytes\], by its shortest node name (rt-core's loop and its
/// plan-intake thread are one process); not this process's own, whose figures grow with the run by design.
fn resident(instance: &Instance) -> BTreeMap<String, u64> {
    let me = std::process::id() as i32;
    let mut by_pid = BTreeMap::<i32, String>::new();
    for (name, pid) in instance.live_node_processes() {
        if let Some(pid) = pid.filter(|&p| p != me) {
            let e = by_pid.entry(pid).or_insert_with(|| name.clone());
            if name.len() < e.len() {
                *e = name;
            }
        }
    }
    by_pid
        .into_iter()
        .filter_map(|(pid, name)| Some((name, fbc_process::procinfo::resident_bytes(Some(pid))?)))
        .collect()
}

/// What the soak's task loop did.
#[derive(Default)]
struct TaskLoop {
    steps: u64,
    steps_refused: u64,
    pushes: u64,
    errors: Vec<String>,
}

/// Steps 1 → 4 in a loop, `every` apart, with a push on arm A in each Step 2, until `done`.
fn task_loop(name: &str, every: Duration, done: &AtomicBool) -> TaskLoop {
    let mut r = TaskLoop::default();
    let setup = || -> Result<_, String> {
        let instance = Instance::new(name).map_err(|e| e.to_string())?;
        let node = instance.node("rt-jitter-task").map_err(|e| e.to_string())?;
        let sup = instance.supervisor_cli(&node).map_err(|e| e.to_string())?;
        let hal = instance.hal_control(&node).map_err(|e| e.to_string())?;
        Ok((instance, node, sup, hal))
    };
    let (instance, _node, sup, hal) = match setup() {
        Ok(x) => x,
        Err(e) => {
            r.errors.push(e);
            return r;
        }
    };
    let timeout = Duration::from_secs(2);
    let mut k = 0u64;
    while !done.load(Ordering::Relaxed) {
        let step = 1 + k % 4;
        k += 1;
        match ipc::call(
            &instance,
            &sup,
            "supervisor",
            CliRequest::new(CLI_OP_STEP, step, None),
            timeout,
        ) {
            Ok(reply) if reply.ok == 1 => r.steps += 1,
            Ok(reply) => {
                r.steps_refused += 1;
                r.errors.push(format!("step {step}: {}", reply.text()));
            }
            Err(e) => r.errors.push(format!("step {step}: {e}")),
        }
        if step == 2 {
            let push = HalRequest {
                arm: 0,
                duration_s: 0.5 * every.as_secs_f64(),
                peak: 1.0,
                direction: [0.0, 1.0, 0.0],
                ..HalRequest::new(HAL_OP_PUSH)
            };
            match ipc::call(&instance, &hal, "hal-sim", push, timeout) {
                Ok(reply) if reply.ok == 1 => r.pushes += 1,
                Ok(reply) => r.errors.push(format!("push: {}", reply.text())),
                Err(e) => r.errors.push(format!("push: {e}")),
            }
        }
        let t0 = Instant::now();
        while t0.elapsed() < every && !done.load(Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(10));
        }
    }
    r.errors.truncate(20);
    r
}

/// What a soak failed on: a safe stop, a refused step, an error of the task loop, a plan refused by rt-core, a heap
/// allocation in the loop, or memory growth past the bounds above.
pub fn verdict(system: &SystemReport, soak: &SoakCounts) -> Verdict {
    let mut f = Vec::new();
    for (count, what) in [
        (system.safe_stops, "safe stops"),
        (soak.steps_refused, "step changes refused"),
        (soak.task_errors.len() as u64, "task-loop errors"),
        (soak.plans_refused_by_rt_core, "plans refused by rt-core"),
        (
            soak.rt_core_heap_allocs,
            "heap allocations in rt-core's loop",
        ),
    ] {
        if count > 0 {
            f.push(format!("{count} {what}"));
        }
    }
    for (name, g) in &soak.resident_memory {
        let bound = if name == "supervisor" {
            SOAK_SUPERVISOR_GROWTH
        } else {
            SOAK_RT_GROWTH
        };
        if g.growth_bytes > bound {
            f.push(format!(
                "{name} grew by {} KiB (at most {} KiB)",
                g.growth_bytes >> 10,
                bound >> 10
            ));
        }
    }
    Verdict {
        pass: f.is_empty(),
        failures: f,
    }
}

/// Runs the soak for `duration` with a step every `step_every`; returns its report and what was measured.
pub fn run(
    s: &SystemSettings,
    duration: Duration,
    step_every: Duration,
    stop: &'static AtomicBool,
    progress: &dyn Fn(&Progress),
) -> Result<(SoakReport, AttachData), String> {
    crate::realtime::binaries(s.bin_dir.as_deref())?;
    let mut settings = settings_of(s, duration)?;
    settings.step_every_s = Some(step_every.as_secs_f64());
    let l = Launched::start(s)?;
    let granted = report::granted(&l.instance);
    let (rss_0, status_0) = (resident(&l.instance), status(&l.instance)?);
    let done: &'static AtomicBool = Box::leak(Box::new(AtomicBool::new(false)));
    let name = l.instance.name().to_string();
    let task = std::thread::spawn(move || task_loop(&name, step_every, done));
    eprintln!(
        "rt-jitter: soak for {:.0} s ({} wait, {:.0} Hz, a step every {} s); logs in {}",
        duration.as_secs_f64(),
        s.wait,
        s.rate_hz,
        step_every.as_secs_f64(),
        l.log_dir.display()
    );
    let measured = attach(&l.instance, duration, stop, progress);
    done.store(true, Ordering::Relaxed);
    let task = task
        .join()
        .map_err(|_| "the task loop failed".to_string())?;
    let (rss_1, status_1) = (resident(&l.instance), status(&l.instance));
    l.stop()?;
    let data = measured?;
    let status_1 = status_1?;
    let soak = SoakCounts {
        steps: task.steps,
        steps_refused: task.steps_refused,
        pushes: task.pushes,
        task_errors: task.errors,
        plans_refused_by_rt_core: status_1
            .rt_core
            .plans_refused
            .saturating_sub(status_0.rt_core.plans_refused),
        rt_core_heap_allocs: status_1.rt_core.heap_allocs,
        plans_built: status_1
            .soft_loop
            .plans_built
            .saturating_sub(status_0.soft_loop.plans_built),
        substitutions: status_1
            .soft_loop
            .substitutions
            .saturating_sub(status_0.soft_loop.substitutions),
        releases: status_1
            .soft_loop
            .releases
            .saturating_sub(status_0.soft_loop.releases),
        refusals: status_1
            .soft_loop
            .refusals
            .saturating_sub(status_0.soft_loop.refusals),
        resident_memory: rss_0
            .iter()
            .map(|(name, &a)| {
                let b = rss_1.get(name).copied().unwrap_or(a);
                (
                    name.clone(),
                    Growth {
                        start_bytes: a,
                        end_bytes: b,
                        growth_bytes: b as i64 - a as i64,
                    },
                )
            })
            .collect(),
    };
    let system = SystemReport::of(&data);
    let verdict = verdict(&system, &soak);
    Ok((
        SoakReport {
            machine: Machine::this(),
            settings,
            granted,
            system,
            soak,
            verdict,
        },
        data,
    ))
}

/// Prints the soak's own figures.
pub fn print(r: &SoakReport) {
    let sk = &r.soak;
    println!(
        "soak: {} step changes ({} refused), {} pushes, {} plans built, {} refused by rt-core, {} heap allocations in \
         the loop",
        sk.steps,
        sk.steps_refused,
        sk.pushes,
        sk.plans_built,
        sk.plans_refused_by_rt_core,
        sk.rt_core_heap_allocs
    );
    println!(
        "limits: {} substitutions, {} releases, {} refused",
        sk.substitutions, sk.releases, sk.refusals
    );
    for (name, g) in &sk.resident_memory {
        println!(
            "memory {name:<10} {:.1} MiB → {:.1} MiB ({:+} KiB)",
            g.start_bytes as f64 / 1048576.0,
            g.end_bytes as f64 / 1048576.0,
            g.growth_bytes / 1024
        );
    }
    for e in &sk.task_errors {
        println!("task: {e}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn counts() -> SoakCounts {
        SoakCounts {
            steps: 60,
            steps_refused: 0,
            pushes: 15,
            task_errors: Vec::new(),
            plans_refused_by_rt_core: 0,
            rt_core_heap_allocs: 0,
            plans_built: 60_000,
            substitutions: 10,
            releases: 9,
            refusals: 0,
            resident_memory: [("rt-core", 0i64), ("supervisor", 1 << 20)]
                .into_iter()
                .map(|(n, g)| {
                    (
                        n.to_string(),
                        Growth {
                            start_bytes: 1 << 24,
                            end_bytes: ((1 << 24) + g) as u64,
                            growth_bytes: g,
                        },
                    )
                })
                .collect(),
        }
    }

    fn system() -> SystemReport {
        serde_json::from_value(serde_json::json!({
            "hal_wake_late": null, "rt_core_response": null, "rt_core_compute": null, "rt_core_receive": null,
            "rt_core_publish": null, "rt_core_plan_intake": null, "end_to_end": null, "ticks": 600000,
            "deadline_misses": 10, "worst_burst_misses": 3, "worst_burst_from_s": 1.0,
            "miss_causes": {"hal_woke_late": 0, "hal_slow_step": 0, "rt_core_slow": 0, "rt_core_no_answer": 10,
                            "unknown": 0},
            "safe_stops": 0, "simulator_stalls": 4, "simulator_stalled_ms": 2.0, "plan_swaps": 60000,
            "telemetry_gaps": 0, "rate_hz": 10000.0
        }))
        .unwrap()
    }

    #[test]
    fn a_clean_soak_passes_and_each_fault_fails_it() {
        assert_eq!(
            verdict(&system(), &counts()),
            Verdict {
                pass: true,
                failures: Vec::new()
            }
        );
        let mut s = system();
        s.safe_stops = 1;
        assert!(!verdict(&s, &counts()).pass);
        let mut c = counts();
        c.rt_core_heap_allocs = 2;
        let v = verdict(&system(), &c);
        assert_eq!(
            v.failures,
            vec!["2 heap allocations in rt-core's loop".to_string()]
        );
        let mut c = counts();
        c.resident_memory.get_mut("rt-core").unwrap().growth_bytes = 100 << 10;
        assert!(verdict(&system(), &c).failures[0].contains("rt-core grew by 100 KiB"));
    }

    #[test]
    fn a_status_without_a_figure_the_soak_needs_is_an_error_not_a_zero() {
        let good = r#"{"rt_core": {"plans_refused": 0, "heap_allocs": 0, "tick": 5},
                       "soft_loop": {"plans_built": 3, "substitutions": 0, "releases": 0, "refusals": 0}}"#;
        assert!(serde_json::from_str::<Status>(good).is_ok());
        let renamed = good.replace("heap_allocs", "heap_allocations");
        assert!(serde_json::from_str::<Status>(&renamed).is_err());
    }
}
