//! `rt-launch`: runs the paper's experiment (or any role, plant and scenario) and writes the summary, the
//! recording and the figures.

use clap::{Parser, ValueEnum};
use fbc_tools::in_process::{RunOutput, RunSettings, run};
use fbc_tools::metrics::summarise;
use fbc_tools::realtime::{self, RealtimeSettings, Sources};
use fbc_tools::scenario::Scenario;
use hal_sim::params::PlantParams;
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use supervisor::role::Role;

#[derive(Clone, Copy, ValueEnum, Debug, PartialEq, Eq)]
enum Mode {
    /// hal-sim, supervisor and rt-core as separate processes over iceoryx2 shared memory, in real time.
    Realtime,
    /// Plant, kernel and supervisor stepped in one thread: deterministic, faster than real time.
    InProcess,
}

#[derive(Clone, Copy, ValueEnum, Debug, PartialEq, Eq)]
enum Wait {
    Spin,
    Hybrid,
    Event,
}

/// Runs fbc's experiment: the default role, plant and scenario reproduce the paper's Figs. 9 and 10.
#[derive(Parser, Debug)]
#[command(name = "rt-launch", version, about, long_about = None)]
struct Cli {
    /// How the components run.
    #[arg(long, value_enum, default_value = "realtime")]
    mode: Mode,
    /// Realtime: start the system with no scenario and leave it running until Ctrl-C, to drive it from another
    /// terminal (`supervisor step N`, `hal-sim push …`, `supervisor status`).
    #[arg(long)]
    interactive: bool,
    /// Realtime: instance name (default: a fresh one per run; `fbc` is what the CLIs talk to by default).
    #[arg(long, value_name = "NAME")]
    instance: Option<String>,
    /// Realtime: how rt-core waits for each motor state.
    #[arg(long, value_enum, default_value = "hybrid")]
    wait: Wait,
    /// Realtime: SCHED_FIFO priority of rt-core; hal-sim's clock runs 5 above it. Where FIFO is not permitted the
    /// processes run degraded and their logs say so.
    #[arg(long, default_value_t = 80, value_name = "P", value_parser = clap::value_parser!(i32).range(1..=94))]
    priority: i32,
    /// Realtime: pin hal-sim to CPU H and rt-core to CPU R. Default: the last two CPUs.
    #[arg(long, value_name = "H,R", value_delimiter = ',')]
    cpus: Option<Vec<usize>>,
    /// Realtime: run every process at normal priority, unpinned (no SCHED_FIFO, no pinning).
    #[arg(long)]
    normal_scheduling: bool,
    /// Realtime: consecutive deadline misses before hal-sim's safe stop.
    #[arg(long, default_value_t = 20, value_name = "N")]
    max_misses: u32,
    /// Realtime: folder with the hal-sim, supervisor and rt-core binaries (default: beside rt-launch).
    #[arg(long, value_name = "DIR")]
    bin_dir: Option<PathBuf>,
    /// Role file (TOML). Default: the paper's role, compiled in.
    #[arg(long, value_name = "FILE")]
    role: Option<PathBuf>,
    /// Plant file (TOML). Default: SPEC §3–4's plant, compiled in.
    #[arg(long, value_name = "FILE")]
    plant: Option<PathBuf>,
    /// Scenario file (TOML). Default: the paper's experiment, compiled in.
    #[arg(long, value_name = "FILE")]
    scenario: Option<PathBuf>,
    /// Control rate \[Hz\].
    #[arg(long, default_value_t = 10_000.0, value_name = "HZ")]
    rate_hz: f64,
    /// Soft-loop period: a new plan every this many seconds.
    #[arg(long, default_value_t = 1e-3, value_name = "S")]
    plan_period: f64,
    /// Simulated duration \[s\]. Default: the scenario's.
    #[arg(long, value_name = "S")]
    duration: Option<f64>,
    /// Output folder for summary.json, the recording and the figures.
    #[arg(long, default_value = "out", value_name = "DIR")]
    out: PathBuf,
    /// Run without feeding the disturbance observer back (the paper's ablation).
    #[arg(long)]
    no_dob: bool,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match rt_core::platform::check_cpu().and_then(|()| launch(cli)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("rt-launch: {e}");
            ExitCode::from(2)
        }
    }
}

fn launch(cli: Cli) -> Result<(), String> {
    let role = match &cli.role {
        Some(p) => Role::load(p).map_err(|e| e.to_string())?,
        None => Role::paper(),
    };
    let plant = match &cli.plant {
        Some(p) => PlantParams::load(p).map_err(|e| e.to_string())?,
        None => PlantParams::paper(),
    };
    let scenario = match &cli.scenario {
        Some(p) => Scenario::load(p).map_err(|e| e.to_string())?,
        None => Scenario::paper(),
    };
    let duration = cli.duration.unwrap_or(scenario.duration);
    let settings = RunSettings {
        rate_hz: cli.rate_hz,
        plan_period_s: cli.plan_period,
        dob: !cli.no_dob,
        ..RunSettings::default()
    };
    std::fs::create_dir_all(&cli.out)
        .map_err(|e| format!("cannot create {}: {e}", cli.out.display()))?;
    let sources = [
        role.origin.clone(),
        plant_origin(&cli),
        scenario.origin.clone(),
    ];
    let started = std::time::Instant::now();
    let mut last = started;
    // On a terminal one line is rewritten in place; into a log, a line every 2 s.
    let terminal = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let every = if terminal { 1.0 } else { 2.0 };
    let progress = |t: f64| {
        if last.elapsed().as_secs_f64() >= every {
            last = std::time::Instant::now();
            let speed = t / started.elapsed().as_secs_f64();
            let line =
                format!("rt-launch: {t:6.2} / {duration:.2} s simulated ({speed:.1}× real time)");
            if terminal {
                eprint!("\r{line}   ");
                let _ = std::io::stderr().flush();
            } else {
                eprintln!("{line}");
            }
        }
    };
    let out: RunOutput = match cli.mode {
        Mode::Realtime => {
            if let Some(c) = &cli.cpus
                && c.len() != 2
            {
                return Err(format!(
                    "--cpus takes two CPU numbers, hal-sim's and rt-core's (e.g. 0,1); got {c:?}"
                ));
            }
            let stop = rt_core::platform::install_stop_flag();
            let rt = RealtimeSettings {
                rate_hz: cli.rate_hz,
                plan_period_s: cli.plan_period,
                dob: !cli.no_dob,
                wait: format!("{:?}", cli.wait).to_lowercase(),
                max_misses: cli.max_misses,
                priorities: (!cli.normal_scheduling).then_some((cli.priority + 5, cli.priority)),
                cpus: match &cli.cpus {
                    _ if cli.normal_scheduling => None,
                    Some(c) => Some((c[0], c[1])),
                    None => {
                        let n = std::thread::available_parallelism().map_or(1, |n| n.get());
                        (n >= 2).then_some((n - 2, n - 1))
                    }
                },
                bin_dir: cli.bin_dir.clone(),
                log_dir: cli.out.join("logs"),
                instance: cli.instance.clone(),
                interactive: cli.interactive,
                ..RealtimeSettings::default()
            };
            let sources = Sources {
                role: cli.role.clone(),
                plant: cli.plant.clone(),
            };
            if cli.interactive {
                let name = rt
                    .instance
                    .clone()
                    .unwrap_or_else(realtime::fresh_instance_name);
                eprintln!(
                    "rt-launch: instance {name}: drive it from another terminal, e.g.\n  \
                     supervisor --instance {name} status\n  supervisor --instance {name} step 2\n  \
                     hal-sim --instance {name} insert-object\n  \
                     hal-sim --instance {name} push --arm A --force 5 --duration 1\n\
                     Ctrl-C stops everything; logs in {}",
                    rt.log_dir.display()
                );
                let rt = RealtimeSettings {
                    instance: Some(name),
                    ..rt
                };
                realtime::run(&role, &sources, &scenario, &rt, f64::MAX, stop, |_| {})?;
                eprintln!("rt-launch: stopped");
                return Ok(());
            }
            realtime::run(&role, &sources, &scenario, &rt, duration, stop, progress)?
        }
        Mode::InProcess => match role.motors() {
            18 => run::<18>(
                role.clone(),
                plant,
                &scenario,
                &settings,
                duration,
                progress,
            ),
            72 => run::<72>(
                role.clone(),
                plant,
                &scenario,
                &settings,
                duration,
                progress,
            ),
            288 => run::<288>(
                role.clone(),
                plant,
                &scenario,
                &settings,
                duration,
                progress,
            ),
            n => {
                return Err(format!(
                    "{n} motors: this build runs 18, 72 or 288 (3, 12 or 48 arms)"
                ));
            }
        }
        .map_err(|e| e.to_string())?,
    };
    if terminal && started.elapsed().as_secs_f64() >= 1.0 {
        eprintln!();
    }
    let summary = summarise(
        &role,
        &scenario,
        &settings,
        &out,
        duration,
        [&sources[0], &sources[1], &sources[2]],
    );
    let names: Vec<String> = role
        .step(scenario.initial_step)
        .map(|s| s.functions.iter().map(|f| f.name.clone()).collect())
        .unwrap_or_default();
    let csv = cli.out.join("telemetry.csv");
    let limit_names: Vec<String> = role.limits.iter().map(|l| l.name.clone()).collect();
    fbc_tools::recording::write_csv(&csv, &names, &limit_names, role.robot.arms, &out.records)
        .map_err(|e| format!("cannot write {}: {e}", csv.display()))?;
    let mcap = cli.out.join("telemetry.mcap");
    fbc_tools::recording::write_mcap(&mcap, &names, &limit_names, &out.records, &out.exceptions)?;
    let figures = write_figures_for(&cli, &role, &scenario, &names, &out)?;
    let path = cli.out.join("summary.json");
    let json = serde_json::to_string_pretty(&summary).map_err(|e| e.to_string())?;
    std::fs::write(&path, json + "\n")
        .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    println!(
        "{} s simulated in {:.2} s ({:.1}× real time), {} ticks, {} plans, rank ≥ {}, condition ≤ {:.3e}",
        duration,
        out.wall_s,
        duration / out.wall_s,
        out.ticks,
        out.plans.plans_built,
        out.plans.rank_min,
        out.plans.condition_max
    );
    for s in &summary.steps {
        let f = |v: Option<f64>, scale: f64, unit: &str| {
            v.map_or("—".to_string(), |x| format!("{:.3}{unit}", x * scale))
        };
        println!(
            "step {}: CCR {}  compliance {}  return {}  hold {}  grip {} (min {}, RFOB {})",
            s.step,
            f(s.ccr, 1.0, ""),
            f(s.compliance_ratio, 1.0, ""),
            f(s.return_m, 1e3, " mm"),
            f(s.hold_error_m, 1e3, " mm"),
            f(s.grasp_force_mean_n, 1.0, " N"),
            f(s.grasp_force_min_n, 1.0, " N"),
            f(s.grasp_force_rfob_mean_n, 1.0, " N"),
        );
    }
    println!("minimum motor speed {:.1} rad/s", out.min_motor_speed);
    if !role.limits.is_empty() {
        let st = &out.plans;
        let mut line = format!(
            "exceptions ({} rule): {} substitutions, {} releases, {} refused",
            role.policy.rule.name(),
            st.substitutions,
            st.releases,
            st.refusals
        );
        if let Some(l) = &summary.exception_latency {
            line += &format!(
                "; limit crossed → plan in use p50 {:.2} ms, max {:.2} ms ({:.2} soft-loop periods)",
                l.p50_s * 1e3,
                l.max_s * 1e3,
                l.max_plan_periods
            );
        }
        println!("{line}");
        for e in &out.exceptions {
            println!(
                "  t = {:.4} s  {:<10} {:<14} {:<8} rank {} cond {}{}",
                e.t,
                format!("{:?}", e.kind).to_lowercase(),
                e.limit,
                e.displaced.as_deref().unwrap_or("-"),
                e.rank_after,
                e.cond_after.map_or("-".into(), |c| format!("{c:.3e}")),
                e.reason
                    .as_deref()
                    .map_or(String::new(), |r| format!("  ({r})"))
            );
        }
    }
    if let Some(rt) = &out.realtime {
        let f = |k: &str| rt[k].as_f64().unwrap_or(f64::NAN);
        println!(
            "realtime ({} wait): {} deadline misses{}, {} safe stops, {} late wake-ups (> T/2); hal-sim wake-up \
             lateness p50 {:.1} µs p99 {:.1} µs; rt-core response p50 {:.2} µs p99 {:.2} µs max {:.1} µs; \
             {} plans refused by rt-core; {} heap allocations in rt-core's loop",
            rt["wait"].as_str().unwrap_or("?"),
            rt["deadline_misses"],
            match rt["worst_burst_from_s"].as_f64() {
                Some(from) => format!(
                    " (at most {} in {:.0} ms, from t = {from:.3} s)",
                    rt["worst_burst_misses"],
                    realtime::BURST_WINDOW_S * 1e3
                ),
                None => String::new(),
            },
            rt["safe_stops"],
            rt["late_wakeups"],
            f("hal_wake_late_p50_us"),
            f("hal_wake_late_p99_us"),
            f("response_p50_us"),
            f("response_p99_us"),
            f("response_max_us"),
            rt["plans_refused_by_rt_core"],
            rt["rt_core_heap_allocs"],
        );
        if let Some(t) = rt["first_safe_stop_s"].as_f64() {
            let n = rt["max_misses"].as_u64().unwrap_or(0);
            // 200 at 10 kHz is libfranka's 20 ms; a run that already had that many gets ten times its own.
            let more = if n < 200 { 200 } else { n * 10 };
            println!(
                "warning: hal-sim went to its safe stop at about t = {t:.3} s, after {n} consecutive deadline misses \
                 ({:.1} ms without an answer at {} Hz; {} has each process's account). The drives stayed \
                 stopped, so the metrics from then on are not the controller's. On a shared VM this is the host \
                 taking the CPUs: `--max-misses {more}` rides out stalls of up to {:.0} ms, and `--mode in-process` \
                 gives reproducible figures.",
                n as f64 / cli.rate_hz * 1e3,
                cli.rate_hz,
                cli.out.join("logs").display(),
                more as f64 / cli.rate_hz * 1e3,
            );
        }
        if let Some(left) = rt["leftover_files"].as_array().filter(|l| !l.is_empty()) {
            println!("warning: shared-memory files left behind: {left:?}");
        }
        if rt["stopped_by_user"].as_bool() == Some(true) {
            println!("stopped by the user: the outputs cover the run up to then");
        }
    }
    println!("summary   {}", path.display());
    println!(
        "recording {} (Foxglove, Rerun) and {}",
        mcap.display(),
        csv.display()
    );
    for f in figures {
        println!("figure    {}", f.display());
    }
    Ok(())
}

/// The figures' modes: the d modes, z modes and grasping function of the initial step, by their coordinates.
use fbc_tools::figures::LimitPlot;

fn write_figures_for(
    cli: &Cli,
    role: &Role,
    scenario: &Scenario,
    names: &[String],
    out: &RunOutput,
) -> Result<Vec<PathBuf>, String> {
    use rt_core::abi::Law;
    use rt_core::model::{ArmAxis, arm_coordinate_index};
    let step = role.step(scenario.initial_step)?;
    let only = |axis: ArmAxis, row: &[f64]| {
        row.iter().any(|&c| c != 0.0)
            && row.iter().enumerate().all(|(j, &c)| {
                c == 0.0 || (0..role.robot.arms).any(|a| arm_coordinate_index(a, axis) == j)
            })
    };
    let d_modes: Vec<usize> = (0..names.len())
        .filter(|&i| only(ArmAxis::D, &step.functions[i].coordinate))
        .collect();
    let z_modes: Vec<usize> = (0..names.len())
        .filter(|&i| only(ArmAxis::Z, &step.functions[i].coordinate))
        .collect();
    let grasp = role
        .steps
        .iter()
        .flat_map(|s| s.functions.iter().enumerate())
        .find(|(_, f)| f.law == Law::Grasp);
    let spec = fbc_tools::figures::FigureSpec {
        names,
        d_modes: &d_modes,
        z_modes: &z_modes,
        grasp: grasp.map(|(i, _)| i),
        grasp_command: grasp.and_then(|(_, f)| f.grasp).map_or(0.0, |g| g.force),
        boundaries: (scenario.settle > 0.0)
            .then_some((scenario.settle, scenario.initial_step))
            .into_iter()
            .chain(scenario.steps.iter().map(|s| (s.t, s.step)))
            .collect(),
    };
    let mut written = fbc_tools::figures::write_figures(&cli.out, &out.records, &spec)?;
    let limits: Vec<LimitPlot> = role
        .limits
        .iter()
        .map(|l| {
            use supervisor::limit::{Bound, LimitVariable};
            let (unit, scale) = match l.variable {
                LimitVariable::Joint { .. } => ("joint angle [rad]", 1.0),
                LimitVariable::Tip {
                    axis: ArmAxis::Theta,
                    ..
                } => ("azimuth [rad]", 1.0),
                LimitVariable::Tip { .. } => ("tip position [mm]", 1e3),
                LimitVariable::MotorSpeed { .. } => ("motor speed [rad/s]", 1.0),
            };
            let bounds = match l.bound {
                Bound::Upper(x) | Bound::Lower(x) => vec![x],
                Bound::Magnitude(v) => vec![v, -v],
            };
            LimitPlot {
                name: l.name.clone(),
                variable: l.variable_text.clone(),
                unit,
                scale,
                bounds,
            }
        })
        .collect();
    if let Some(p) = fbc_tools::figures::write_limit_figure(
        &cli.out,
        &out.records,
        &limits,
        &out.exceptions,
        &spec.boundaries,
    )? {
        written.push(p);
    }
    Ok(written)
}

fn plant_origin(cli: &Cli) -> String {
    cli.plant
        .as_ref()
        .map_or("plants/paper.toml (compiled in)".to_string(), |p| {
            p.display().to_string()
        })
}
