//! `rt-launch`: runs the paper's experiment (or any role, plant and scenario), writes the summary, the recording
//! and the figures, and ends with the paper's claims as a table.
//!
//! Exit status: 0 when the run completed (with `--check`: and every claim holds); 1 with `--check` when a claim
//! fails; 2 for bad arguments, bad files or a run that could not be carried out; 3 when the drives went to their
//! safe stop while the scenario ran, so that some steps' figures are void.

// clap shows these doc comments as `--help` verbatim, where a unit reads best in brackets ("[s]", "[Hz]"); rustdoc
// would take the brackets for links, and escaping them (`\[s\]`) shows the backslashes in `--help`.
#![allow(rustdoc::broken_intra_doc_links)]

use clap::{Args, Parser, Subcommand, ValueEnum};
use fbc_timing::StopAfter;
use fbc_tools::in_process::{RunOutput, RunSettings, run};
use fbc_tools::metrics::{Summary, summarise};
use fbc_tools::realtime::{self, LaunchClock, Notice, RealtimeSettings, Sources};
use fbc_tools::scenario::Scenario;
use hal_sim::params::PlantParams;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use supervisor::excitation::ExcitationSettings;
use supervisor::role::Role;

#[derive(Clone, Copy, ValueEnum, Debug, PartialEq, Eq)]
enum Mode {
    /// hal-sim, supervisor and rt-core as separate processes over iceoryx2 shared memory.
    Realtime,
    /// Plant, kernel and supervisor stepped in one thread: deterministic, faster than real time.
    InProcess,
}

#[derive(Clone, Copy, ValueEnum, Debug, PartialEq, Eq)]
enum ClockArg {
    /// hal-sim keeps wall-clock deadlines (the product; deadline misses and the fault contract apply).
    Realtime,
    /// The three processes step together (PX4 SITL's lockstep): the run is --mode in-process's, byte for byte,
    /// and nothing can miss.
    Lockstep,
}

#[derive(Clone, Copy, ValueEnum, Debug, PartialEq, Eq)]
enum Wait {
    Spin,
    Hybrid,
    Event,
}

/// Runs fbc's experiment: the default plant and scenario are the paper's, and the default role is the paper's
/// functions with the margins of an uncalibrated machine (roles/paper.toml is the paper's exact Tables I and II).
///
/// The run ends with the paper's claims as a table (target, value, ✓/✗), also in summary.json. Exit status: 0 when
/// the run completed (with --check: and every claim holds), 1 with --check when a claim fails, 2 for bad
/// arguments or files, 3 when the drives went to their safe stop during the scenario (the figures from then on
/// are void).
#[derive(Parser, Debug)]
#[command(
    name = "rt-launch",
    version,
    about,
    long_about,
    args_conflicts_with_subcommands = true
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    /// How the components run.
    #[arg(long, value_enum, default_value = "realtime")]
    mode: Mode,
    /// Realtime mode: hal-sim's clock. lockstep computes exactly what --mode in-process computes, over the same
    /// processes and shared memory.
    #[arg(long, value_enum, default_value = "realtime")]
    clock: ClockArg,
    /// Lockstep: run at R× real time (1: real time). Default: as fast as the processes go.
    #[arg(long, value_name = "R")]
    pace: Option<f64>,
    /// Realtime: start the system with no scenario and leave it running until Ctrl-C, to drive it from another
    /// terminal (the commands to do so are printed).
    #[arg(long)]
    interactive: bool,
    /// Realtime: instance name (default: a fresh one per run; `fbc` is what the CLIs talk to by default).
    #[arg(long, value_name = "NAME")]
    instance: Option<String>,
    /// Realtime: how rt-core waits for each motor state. Default: event where rt-core shares hal-sim's CPU at
    /// SCHED_FIFO (the default placement), so that hal-sim steps the plant as soon as the command comes, below
    /// rt-core, instead of between the tick and the state; hybrid otherwise (docs/timing.md, "The plant steps
    /// ahead").
    #[arg(long, value_enum)]
    wait: Option<Wait>,
    /// Realtime: SCHED_FIFO priority of rt-core; hal-sim's clock runs 5 above it. Where FIFO is not permitted the
    /// processes run degraded and their logs say so.
    #[arg(long, default_value_t = realtime::DEFAULT_PRIORITY, value_name = "P", value_parser = clap::value_parser!(i32).range(1..=94))]
    priority: i32,
    /// Realtime: pin hal-sim to CPU H and rt-core to CPU R (H = R shares one). Default: both on the last CPU, so a
    /// host that takes it stops the simulated world with its controller (docs/timing.md).
    #[arg(long, value_name = "H,R", value_delimiter = ',')]
    cpus: Option<Vec<usize>>,
    /// Realtime: run every process at normal priority, unpinned (no SCHED_FIFO, no pinning).
    #[arg(long)]
    normal_scheduling: bool,
    /// Realtime: let the CPUs idle in their deep states. By default hal-sim and rt-core ask the kernel to keep
    /// them polling while they run (/dev/cpu_dma_latency 0, as cyclictest does), which wakes their timers some
    /// 15 µs sooner on a VM and keeps idle CPUs busy (docs/timing.md, "Idle states").
    #[arg(long)]
    let_cpus_idle: bool,
    /// Realtime: the fault contract, hal-sim's safe stop after this long without a fresh command [s]. Default
    /// 0.02 (20 ms, libfranka's), at any rate.
    #[arg(long, value_name = "S", conflicts_with = "max_misses")]
    stop_after: Option<f64>,
    /// Realtime: the fault contract as N control periods without a fresh command (instead of --stop-after).
    #[arg(long, value_name = "N")]
    max_misses: Option<u32>,
    /// Realtime: folder with the hal-sim, supervisor and rt-core binaries (default: beside rt-launch).
    #[arg(long, value_name = "DIR")]
    bin_dir: Option<PathBuf>,
    /// Role file (TOML). Default: roles/uncalibrated.toml, compiled in (the paper's role with margins for a
    /// machine not yet calibrated; roles/paper.toml is the paper's own values).
    #[arg(long, value_name = "FILE")]
    role: Option<PathBuf>,
    /// Plant file (TOML). Default: the paper's plant (plants/paper.toml), compiled in.
    #[arg(long, value_name = "FILE")]
    plant: Option<PathBuf>,
    /// The paper's experiment for N arms (3, 12 or 48: 6N motors): the paper's role generalised to N arms
    /// (as `supervisor role --paper-arms N`), the paper's plant with N arms integrated by Dormand–Prince 5(4)
    /// instead of five RK4 steps a period (docs/timing.md, "The simulated plant"), and the paper's scenario
    /// (docs/plans.md). In real time and lockstep the role and plant are written to the run's folder; run them
    /// again, changed, with --role and --plant.
    #[arg(long, value_name = "N", conflicts_with_all = ["role", "plant"])]
    arms: Option<u16>,
    /// Scenario file (TOML). Default: the paper's experiment (scenarios/paper.toml), compiled in.
    #[arg(long, value_name = "FILE")]
    scenario: Option<PathBuf>,
    /// Control rate [Hz].
    #[arg(long, default_value_t = 10_000.0, value_name = "HZ")]
    rate_hz: f64,
    /// Soft-loop period: a new plan every this many seconds.
    #[arg(long, default_value_t = 1e-3, value_name = "S")]
    plan_period: f64,
    /// Simulated duration [s]. Default: the scenario's.
    #[arg(long, value_name = "S")]
    duration: Option<f64>,
    /// Output folder for summary.json, the recording, the figures and the logs. Default: a new folder per run
    /// under out/ (out/latest points to the newest).
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Replace an earlier run's outputs in --out.
    #[arg(long)]
    overwrite: bool,
    /// Exit with status 1 when any of the paper's claims fails.
    #[arg(long)]
    check: bool,
    /// Run without feeding the disturbance observer back (the paper's ablation).
    #[arg(long)]
    no_dob: bool,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Calibrate the controller from the machine: run an excitation with the hand empty, fit the motors'
    /// inertia and friction and the arms' masses to the disturbance observers' estimates, and write the
    /// calibrated role (DIR/role.toml), the report (DIR/identification.json), the figure
    /// (DIR/fig_identification.png) and the recording (DIR/identification.mcap, which `supervisor identify`
    /// fits again anywhere). Then run the experiment with `rt-launch --role DIR/role.toml`.
    Identify(IdentifyArgs),
}

#[derive(Args, Debug)]
struct IdentifyArgs {
    /// How the components run (in-process: under a minute for the 18-motor machine; realtime: the three
    /// processes, a supervisor running the excitation, every tick recorded with whether its command came late).
    #[arg(long, value_enum, default_value = "in-process")]
    mode: Mode,
    /// Realtime mode: hal-sim's clock (lockstep records exactly what --mode in-process records).
    #[arg(long, value_enum, default_value = "realtime")]
    clock: ClockArg,
    /// Lockstep: run at R× real time. Default: as fast as the processes go.
    #[arg(long, value_name = "R")]
    pace: Option<f64>,
    /// Role file (TOML) to calibrate. Default: roles/uncalibrated.toml, compiled in.
    #[arg(long, value_name = "FILE")]
    role: Option<PathBuf>,
    /// Plant file (TOML): the simulated machine. Default: the paper's plant, compiled in.
    #[arg(long, value_name = "FILE")]
    plant: Option<PathBuf>,
    /// Length of the excitation [s], the settling and the window's ramps included.
    #[arg(long, default_value_t = ExcitationSettings::default().duration_s, value_name = "S")]
    duration: f64,
    /// Amplitude of each tip's d and z motion [m] (reduced, if need be, to stay inside the role's limits).
    #[arg(long, default_value_t = ExcitationSettings::default().tip_amplitude_m, value_name = "M")]
    tip_amplitude: f64,
    /// Amplitude of each tip's azimuth motion [rad] (reduced likewise).
    #[arg(
        long,
        default_value_t = ExcitationSettings::default().azimuth_amplitude_rad,
        value_name = "RAD",
    )]
    azimuth_amplitude: f64,
    /// Amplitude of each sum motor's speed, as a fraction of its velocity-control reference.
    #[arg(
        long,
        default_value_t = ExcitationSettings::default().speed_fraction,
        value_name = "FRACTION",
    )]
    speed_fraction: f64,
    /// Control rate [Hz].
    #[arg(long, default_value_t = 10_000.0, value_name = "HZ")]
    rate_hz: f64,
    /// Output folder. Default: a new folder under out/ (out/latest points to the newest).
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Replace an earlier run's outputs in --out.
    #[arg(long)]
    overwrite: bool,
}

/// How a run that completed ended.
enum Ending {
    Completed,
    ClaimsFailed,
    SafeStop,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match fbc_process::platform::check_cpu().and_then(|()| launch(cli)) {
        Ok(Ending::Completed) => ExitCode::SUCCESS,
        Ok(Ending::ClaimsFailed) => ExitCode::from(1),
        Ok(Ending::SafeStop) => ExitCode::from(3),
        Err(e) => {
            eprintln!("rt-launch: {e}");
            ExitCode::from(2)
        }
    }
}

/// `path` as the user would type it from here: relative to the working folder when it is below it.
fn shown(path: &Path) -> String {
    std::env::current_dir()
        .ok()
        .and_then(|cwd| path.strip_prefix(&cwd).ok().map(Path::to_path_buf))
        .unwrap_or_else(|| path.to_path_buf())
        .display()
        .to_string()
}

/// `rt-launch identify`.
fn identify(a: &IdentifyArgs) -> Result<Ending, String> {
    let (role, role_text) = match &a.role {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .map_err(|e| format!("{}: cannot read: {e}", p.display()))?;
            (Role::load(p).map_err(|e| e.to_string())?, text)
        }
        None => (
            Role::default_role(),
            supervisor::role::DEFAULT_ROLE_TOML.to_string(),
        ),
    };
    let plant = match &a.plant {
        Some(p) => PlantParams::load(p).map_err(|e| e.to_string())?,
        None => PlantParams::paper(),
    };
    let plant_origin = a
        .plant
        .as_ref()
        .map_or("plants/paper.toml (compiled in)".to_string(), |p| {
            p.display().to_string()
        });
    if a.mode == Mode::InProcess && (a.clock != ClockArg::Realtime || a.pace.is_some()) {
        return Err("--clock and --pace are for --mode realtime".into());
    }
    if a.pace.is_some() && a.clock != ClockArg::Lockstep {
        return Err("--pace is for --clock lockstep".into());
    }
    for (name, v, hi) in [
        ("--tip-amplitude", a.tip_amplitude, 0.1),
        ("--azimuth-amplitude", a.azimuth_amplitude, 1.0),
        ("--speed-fraction", a.speed_fraction, 0.9),
    ] {
        if !(v.is_finite() && (0.0..=hi).contains(&v)) {
            return Err(format!("{name} {v}: must be 0 to {hi}"));
        }
    }
    let excitation = ExcitationSettings {
        duration_s: a.duration,
        tip_amplitude_m: a.tip_amplitude,
        azimuth_amplitude_rad: a.azimuth_amplitude,
        speed_fraction: a.speed_fraction,
        ..Default::default()
    };
    // checked before anything is created
    supervisor::excitation::Excitation::for_role(&role, &excitation).map_err(|e| e.to_string())?;
    let settings = RunSettings {
        rate_hz: a.rate_hz,
        ..RunSettings::default()
    };
    if !(a.rate_hz.is_finite() && (100.0..=100_000.0).contains(&a.rate_hz)) {
        return Err(format!("rate {} Hz: must be 100 to 100000", a.rate_hz));
    }
    let dir = fbc_tools::outputs::run_folder(
        Path::new("out"),
        a.out.as_deref(),
        a.overwrite,
        "identify",
    )?;
    let started = std::time::Instant::now();
    let mut last = started;
    let progress = |t: f64| {
        if last.elapsed().as_secs_f64() >= 2.0 {
            last = std::time::Instant::now();
            eprintln!(
                "rt-launch identify: {t:5.1} / {:.1} s of excitation",
                a.duration
            );
        }
    };
    let mut stopped_at = None;
    let (recording, run) = match (a.mode, role.motors()) {
        (Mode::InProcess, 18) => fbc_tools::identify::record_in_process::<18>(
            &role,
            &role_text,
            plant,
            &plant_origin,
            &excitation,
            &settings,
            &dir,
            progress,
        )?,
        (Mode::Realtime, fbc_process::ipc::MOTORS) => {
            let rt = RealtimeSettings {
                rate_hz: a.rate_hz,
                clock: match a.clock {
                    ClockArg::Realtime => LaunchClock::Realtime,
                    ClockArg::Lockstep => LaunchClock::Lockstep { pace: a.pace },
                },
                priorities: Some(realtime::priorities(realtime::DEFAULT_PRIORITY)),
                cpus: realtime::default_cpus(),
                log_dir: dir.join("logs"),
                ..RealtimeSettings::default()
            };
            let sources = Sources {
                role: a.role.clone(),
                plant: a.plant.clone(),
            };
            let stop = fbc_process::platform::install_stop_flag();
            let (path, run, counts) = fbc_tools::identify::record_realtime(
                &role,
                &role_text,
                &sources,
                &plant_origin,
                &excitation,
                &rt,
                &dir,
                stop,
                progress,
                |n| {
                    if let Notice::SafeStop { t_s } = n
                        && stopped_at.is_none()
                    {
                        stopped_at = Some(t_s);
                        eprintln!(
                            "rt-launch identify: SAFE STOP at t = {t_s:.3} s: hal-sim had no fresh command for \
                             {}; the samples from then on are left out of the fit",
                            stop_after_text(&rt.stop_after, rt.rate_hz)
                        );
                    }
                },
            )?;
            if stop.load(std::sync::atomic::Ordering::Relaxed) {
                return Err("stopped (Ctrl-C) before the excitation ended: nothing fitted".into());
            }
            match &run.realtime {
                Some(r) => println!(
                    "real time: {} samples recorded, {} after a late command, {} with the drives stopped; {} \
                     deadline misses, {} simulator stalls, the host took up to {} ms of one CPU",
                    counts.samples,
                    counts.late,
                    counts.stopped,
                    r["deadline_misses"],
                    r["simulator_stalls"],
                    r["host_steal_max_ms"]
                ),
                None => println!(
                    "lockstep: {} samples recorded, none late (nothing can miss in lockstep)",
                    counts.samples
                ),
            }
            (path, run)
        }
        (Mode::Realtime, n) => {
            return Err(format!(
                "{n} motors: the real-time processes are built for {} (use --mode in-process)",
                fbc_process::ipc::MOTORS
            ));
        }
        (_, n) => return Err(format!("{n} motors: identify runs the 18-motor machine")),
    };
    println!(
        "excitation: {:.1} s simulated in {:.1} s, {} plans, {} limit substitutions; recording {}",
        a.duration,
        run.wall_s,
        run.plans.plans_built,
        run.plans.substitutions,
        shown(&recording)
    );
    let origin = a
        .role
        .as_ref()
        .map_or("roles/uncalibrated.toml (compiled in)".to_string(), |p| {
            p.display().to_string()
        });
    let cal = supervisor::calibration::calibrate(
        &recording,
        Some((&role_text, &origin)),
        &dir,
        &fbc_identify::FitSettings::default(),
    )?;
    print!("{}", supervisor::calibration::render(&cal));
    println!("role      {}", shown(&cal.role_path));
    println!("report    {}", shown(&cal.report_path));
    println!("figure    {}", shown(&cal.figure_path));
    println!(
        "next      rt-launch --role {}{}",
        shown(&cal.role_path),
        a.plant
            .as_ref()
            .map_or(String::new(), |p| format!(" --plant {}", p.display()))
    );
    eprintln!(
        "rt-launch identify: done in {:.1} s",
        started.elapsed().as_secs_f64()
    );
    if let Some(t) = stopped_at {
        eprintln!(
            "warning: the drives went to their safe stop at t = {t:.3} s of the excitation; the fit used what came \
             before (the report's samples and standard errors say how much). Run it again, or with --clock lockstep"
        );
        return Ok(Ending::SafeStop);
    }
    Ok(Ending::Completed)
}

/// `--arms N`: the paper's role for N arms and the paper's plant with N arms.
fn paper_for_arms(n: usize) -> Result<(Role, PlantParams), String> {
    if ![3, 12, 48].contains(&n) {
        return Err(format!(
            "--arms {n}: fbc is built for 3, 12 and 48 arms (18, 72 and 288 motors)"
        ));
    }
    let role = Role::from_toml(
        &supervisor::role::paper_pattern_toml(n),
        &format!("the paper's role for {n} arms"),
    )
    .map_err(|e| e.to_string())?;
    let plant = PlantParams::from_toml(
        &hal_sim::params::paper_toml_for_arms(n),
        &format!("plants/paper.toml with {n} arms"),
    )
    .map_err(|e| e.to_string())?;
    Ok((role, plant))
}

fn launch(cli: Cli) -> Result<Ending, String> {
    if let Some(Command::Identify(a)) = &cli.command {
        return identify(a);
    }
    let (role, plant) = match cli.arms {
        Some(n) => paper_for_arms(n as usize)?,
        None => (
            match &cli.role {
                Some(p) => Role::load(p).map_err(|e| e.to_string())?,
                None => Role::default_role(),
            },
            match &cli.plant {
                Some(p) => PlantParams::load(p).map_err(|e| e.to_string())?,
                None => PlantParams::paper(),
            },
        ),
    };
    let mut scenario = match &cli.scenario {
        Some(p) => Scenario::load(p).map_err(|e| e.to_string())?,
        // nothing of a scenario is played interactively but its first step; the paper's is for the paper's arms
        None if cli.interactive && role.machine.arms().is_none() => Scenario::from_toml(
            &format!(
                "duration = 86400.0\ninitial_step = {}\n",
                role.steps.first().map_or(1, |s| s.id)
            ),
            "(interactive: no scenario)",
        )
        .map_err(|e| e.to_string())?,
        None => Scenario::paper(),
    };
    let walls: Vec<(nalgebra::Vector3<f64>, f64)> = plant
        .walls
        .iter()
        .chain(&scenario.walls)
        .map(|(w, _)| (w.normal.into_inner(), w.stiffness))
        .collect();
    let stop_after =
        StopAfter::from_options(cli.stop_after, cli.max_misses).map_err(|e| e.to_string())?;
    let lockstep = cli.clock == ClockArg::Lockstep;
    if cli.mode == Mode::InProcess {
        if lockstep || cli.interactive {
            return Err(
                "--clock lockstep and --interactive are for --mode realtime (the processes); --mode in-process \
                 has no clock to choose"
                    .into(),
            );
        }
        if cli.stop_after.is_some() || cli.max_misses.is_some() {
            return Err(
                "--stop-after and --max-misses set hal-sim's fault contract: they are for --mode realtime".into(),
            );
        }
    }
    if cli.pace.is_some() && !lockstep {
        return Err("--pace is for --clock lockstep".into());
    }
    if lockstep && (cli.stop_after.is_some() || cli.max_misses.is_some()) {
        return Err(
            "--stop-after and --max-misses do not apply to --clock lockstep: nothing can miss there".into(),
        );
    }
    let duration = cli.duration.unwrap_or(scenario.duration);
    // Everything a run checks, checked before anything is created: a refused run leaves no folder behind.
    if !(cli.rate_hz.is_finite() && (100.0..=100_000.0).contains(&cli.rate_hz)) {
        return Err(format!("rate {} Hz: must be 100 to 100000", cli.rate_hz));
    }
    if !(duration.is_finite() && duration > 0.0) {
        return Err(format!("duration {duration} s: must be finite and > 0"));
    }
    let period_ns = fbc_timing::period_ns(cli.rate_hz);
    fbc_timing::PlanCadence::new(cli.plan_period, 1.0 / cli.rate_hz).map_err(|e| e.to_string())?;
    stop_after.contract(period_ns).map_err(|e| e.to_string())?;
    fbc_timing::Pace::new(cli.pace, period_ns, 0).map_err(|e| e.to_string())?;
    scenario.check_against(&role).map_err(|e| e.to_string())?;
    let settings = RunSettings {
        rate_hz: cli.rate_hz,
        plan_period_s: cli.plan_period,
        dob: !cli.no_dob,
        ..RunSettings::default()
    };
    let mode_name = match (cli.mode, cli.clock) {
        (Mode::InProcess, _) => "in-process",
        (Mode::Realtime, ClockArg::Lockstep) => "lockstep",
        (Mode::Realtime, ClockArg::Realtime) if cli.interactive => "interactive",
        (Mode::Realtime, ClockArg::Realtime) => "realtime",
    };
    let out_dir = fbc_tools::outputs::run_folder(
        Path::new("out"),
        cli.out.as_deref(),
        cli.overwrite,
        mode_name,
    )?;
    let sources = [
        role.origin.clone(),
        plant_origin(&cli, &plant),
        scenario.origin.clone(),
    ];
    let started = std::time::Instant::now();
    let mut last = started;
    // the rate is the simulated world's since it first moved, not since start-up
    let mut moving: Option<(std::time::Instant, f64)> = None;
    // On a terminal one line is rewritten in place; into a log, a line every 2 s.
    let terminal = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let every = if terminal { 1.0 } else { 2.0 };
    let progress = |t: f64| {
        if t <= 0.0 {
            return;
        }
        let (since, t0) = *moving.get_or_insert_with(|| (std::time::Instant::now(), t));
        if last.elapsed().as_secs_f64() >= every {
            last = std::time::Instant::now();
            let speed = (t - t0) / since.elapsed().as_secs_f64().max(1e-9);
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
            let stop = fbc_process::platform::install_stop_flag();
            let priorities =
                (!cli.normal_scheduling).then_some(realtime::priorities(cli.priority));
            let cpus = match &cli.cpus {
                _ if cli.normal_scheduling => None,
                Some(c) => Some((c[0], c[1])),
                None => realtime::default_cpus(),
            };
            let rt = RealtimeSettings {
                rate_hz: cli.rate_hz,
                plan_period_s: cli.plan_period,
                dob: !cli.no_dob,
                wait: match cli.wait {
                    Some(w) => format!("{w:?}").to_lowercase(),
                    None => realtime::default_wait(cpus, priorities).to_string(),
                },
                stop_after,
                clock: match cli.clock {
                    ClockArg::Realtime => LaunchClock::Realtime,
                    ClockArg::Lockstep => LaunchClock::Lockstep { pace: cli.pace },
                },
                priorities,
                let_cpus_idle: cli.let_cpus_idle,
                cpus,
                bin_dir: cli.bin_dir.clone(),
                log_dir: out_dir.join("logs"),
                instance: cli.instance.clone(),
                interactive: cli.interactive,
                ..RealtimeSettings::default()
            };
            let mut sources = Sources {
                role: cli.role.clone(),
                plant: cli.plant.clone(),
            };
            if let Some(n) = cli.arms {
                // the processes read files: the generated role and plant go into the run's folder
                let (role_file, plant_file) = (out_dir.join("role.toml"), out_dir.join("plant.toml"));
                for (path, text) in [
                    (&role_file, supervisor::role::paper_pattern_toml(n as usize)),
                    (&plant_file, hal_sim::params::paper_toml_for_arms(n as usize)),
                ] {
                    std::fs::write(path, text)
                        .map_err(|e| format!("{}: cannot write: {e}", path.display()))?;
                }
                sources = Sources {
                    role: Some(role_file),
                    plant: Some(plant_file),
                };
            }
            if cli.interactive {
                return interactive(&role, &sources, &scenario, rt, stop);
            }
            let mut stopped_at = None;
            realtime::run(
                &role,
                &sources,
                &scenario,
                &rt,
                duration,
                stop,
                progress,
                |n| {
                    if let Notice::SafeStop { t_s } = n
                        && stopped_at.is_none()
                    {
                        stopped_at = Some(t_s);
                        let line = format!(
                            "rt-launch: SAFE STOP at t = {t_s:.3} s: hal-sim had no fresh command for {}; the \
                             run goes on with the drives stopped",
                            stop_after_text(&stop_after, cli.rate_hz)
                        );
                        if terminal {
                            eprintln!("\r{line}");
                        } else {
                            eprintln!("{line}");
                        }
                    }
                },
            )?
        }
        Mode::InProcess => match role.motors() {
            6 => run::<6>(
                role.clone(),
                plant,
                &scenario,
                &settings,
                duration,
                progress,
            ),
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
                    "{n} motors: this build runs 6 (two 3-joint robots from URDF), 18, 72 or 288 (3, 12 or 48 of the paper's arms)"
                ));
            }
        }
        .map_err(|e| e.to_string())?,
    };
    if terminal && started.elapsed().as_secs_f64() >= 1.0 {
        eprintln!();
    }
    let mut summary = summarise(
        &role,
        &scenario,
        &settings,
        &out,
        duration,
        [&sources[0], &sources[1], &sources[2]],
    );
    fbc_tools::metrics::add_bilateral(&mut summary, &role, &scenario, &settings, &out, &walls);
    let names: Vec<String> = role
        .step(scenario.initial_step)
        .map(|s| s.functions.iter().map(|f| f.name.clone()).collect())
        .unwrap_or_default();
    let csv = out_dir.join("telemetry.csv");
    let limit_names: Vec<String> = role.limits.iter().map(|l| l.name.clone()).collect();
    fbc_tools::recording::write_csv(
        &csv,
        &names,
        &limit_names,
        &(0..role.machine.robots())
            .map(|i| role.machine.robot_name(i))
            .collect::<Vec<_>>(),
        &out.records,
    )
    .map_err(|e| format!("cannot write {}: {e}", csv.display()))?;
    let mcap = out_dir.join("telemetry.mcap");
    fbc_tools::recording::write_mcap(&mcap, &names, &limit_names, &out.records, &out.exceptions)?;
    let subtitle = subtitle(&cli, &summary, mode_name);
    let figures = write_figures_for(
        &out_dir, &role, &scenario, &names, &out, &summary, &subtitle,
    )?;
    let path = out_dir.join("summary.json");
    let json = serde_json::to_string_pretty(&summary).map_err(|e| e.to_string())?;
    std::fs::write(&path, json + "\n")
        .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    print_report(&cli, &role, &summary, &out, duration);
    println!("summary   {}", shown(&path));
    println!(
        "recording {} (Foxglove, Rerun) and {}",
        shown(&mcap),
        shown(&csv)
    );
    for f in figures {
        println!("figure    {}", shown(&f));
    }
    if out_dir.join("logs").is_dir() {
        println!("logs      {}", shown(&out_dir.join("logs")));
    }
    Ok(ending(&cli, &summary))
}

/// How the run ended: a safe stop during the scenario (3) before failed claims under --check (1).
fn ending(cli: &Cli, summary: &Summary) -> Ending {
    if summary.safe_stop_s.is_some() {
        let steps: Vec<String> = summary.void_steps.iter().map(|s| s.to_string()).collect();
        eprintln!(
            "rt-launch: the drives went to their safe stop at t = {:.3} s: the figures of step{} {} are void (the \
             robot was stopped, not controlled). Exit status 3.",
            summary.safe_stop_s.unwrap_or(f64::NAN),
            if steps.len() == 1 { "" } else { "s" },
            steps.join(", ")
        );
        return Ending::SafeStop;
    }
    if cli.check && !fbc_tools::claims::all_pass(&summary.claims) {
        let failed: Vec<&str> = summary
            .claims
            .iter()
            .filter(|c| !c.pass)
            .map(|c| c.name.as_str())
            .collect();
        eprintln!(
            "rt-launch: --check: {} of {} claims failed ({}). Exit status 1.",
            failed.len(),
            summary.claims.len(),
            failed.join(", ")
        );
        return Ending::ClaimsFailed;
    }
    Ending::Completed
}

/// "20 ms (200 periods at 10000 Hz)".
fn stop_after_text(stop_after: &StopAfter, rate_hz: f64) -> String {
    let period = fbc_timing::period_ns(rate_hz);
    stop_after
        .contract(period)
        .map_or_else(|e| e.to_string(), |c| c.describe(period))
}

/// The figures' subtitle: the mode and the settings that shape the run.
fn subtitle(cli: &Cli, summary: &Summary, mode: &str) -> String {
    let mut s = format!(
        "{mode}, {} Hz, plan every {} ms, DOB {}",
        cli.rate_hz,
        cli.plan_period * 1e3,
        if cli.no_dob { "off" } else { "on" }
    );
    if mode == "realtime" {
        s += &format!(
            ", {} wait, safe stop after {}",
            summary
                .realtime
                .as_ref()
                .and_then(|r| r["wait"].as_str())
                .unwrap_or("?"),
            stop_after_text(
                &StopAfter::from_options(cli.stop_after, cli.max_misses).unwrap_or_default(),
                cli.rate_hz
            )
        );
        if let Some(m) = summary.deadline_misses {
            s += &format!(", {m} misses");
        }
    }
    for (what, path) in [
        ("role", &cli.role),
        ("plant", &cli.plant),
        ("scenario", &cli.scenario),
    ] {
        if let Some(p) = path {
            s += &format!(", {what} {}", p.display());
        }
    }
    s
}

/// The interactive system: no scenario, running until Ctrl-C, the commands to drive it printed, the safe stops
/// announced.
fn interactive(
    role: &Role,
    sources: &Sources,
    scenario: &Scenario,
    rt: RealtimeSettings,
    stop: &'static std::sync::atomic::AtomicBool,
) -> Result<Ending, String> {
    let name = rt
        .instance
        .clone()
        .unwrap_or_else(realtime::fresh_instance_name);
    let [hal, sup, _] = realtime::binaries(rt.bin_dir.as_deref())?;
    let (hal, sup) = (shown(&hal), shown(&sup));
    let world = if role.machine.arms().is_some() {
        format!(
            "{hal} --instance {name} insert-object\n  {hal} --instance {name} push --arm A --force 5 --duration 1"
        )
    } else {
        format!(
            "{hal} --instance {name} push --arm 0 --force 5 --direction 1 0 0 --duration 1   # on {}'s tip, \
             world frame",
            role.machine.robot_name(0)
        )
    };
    eprintln!(
        "rt-launch: instance {name} is running in step {}, with no scenario. Drive it from another terminal:\n  \
         {sup} --instance {name} status\n  \
         {sup} --instance {name} step 2\n  \
         {world}\n  \
         {hal} --instance {name} resume        # after a safe stop\n\
         Ctrl-C stops everything; logs in {}",
        scenario.initial_step,
        shown(&rt.log_dir)
    );
    let rt = RealtimeSettings {
        instance: Some(name.clone()),
        ..rt
    };
    realtime::run(
        role,
        sources,
        scenario,
        &rt,
        f64::MAX,
        stop,
        |_| {},
        |n| match n {
            Notice::SafeStop { t_s } => eprintln!(
                "rt-launch: SAFE STOP at t = {t_s:.3} s: hal-sim had no fresh command for {}. The drives hold \
                 zero torque with damping; when rt-core answers again, resume with:\n  {hal} --instance {name} resume",
                stop_after_text(&rt.stop_after, rt.rate_hz)
            ),
            Notice::Resumed { t_s } => eprintln!("rt-launch: resumed at t = {t_s:.3} s"),
        },
    )?;
    eprintln!("rt-launch: stopped");
    Ok(Ending::Completed)
}

/// Below this real-time factor (on hal-sim's clock) a realtime run says that the world ran slow.
const SLOW_WORLD: f64 = 0.95;

/// Simulated time over the wall time it took, for the ticks the run made (a run stopped early included).
fn real_time_factor(summary: &Summary, out: &RunOutput) -> f64 {
    out.ticks as f64 / summary.rate_hz / out.running_s.max(1e-9)
}

/// The console report: the run's totals, every step's metrics, the exceptions, the timing, the claims.
fn print_report(cli: &Cli, role: &Role, summary: &Summary, out: &RunOutput, duration: f64) {
    println!(
        "{} s simulated in {:.2} s ({:.2}× real time; {:.2} s with start-up and shutdown), {} ticks, {} plans, \
         rank ≥ {}, condition ≤ {:.3e}",
        duration,
        out.running_s,
        real_time_factor(summary, out),
        out.wall_s,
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
    if role.machine.arms().is_some() {
        println!("minimum motor speed {:.1} rad/s", out.min_motor_speed);
    }
    if let Some(b) = &summary.bilateral {
        let f =
            |v: Option<f64>, unit: &str| v.map_or("—".to_string(), |x| format!("{x:.3}{unit}"));
        for s in &b.steps {
            println!(
                "step {} ({}): position error free {} RMS (max {}), in contact {} RMS; action–reaction {} RMS = {} \
                 of the {} peak; felt stiffness {} (wall {})",
                s.step,
                s.kind,
                f(s.free_error_rms_mm, " mm"),
                f(s.free_error_max_mm, " mm"),
                f(s.contact_error_rms_mm, " mm"),
                f(s.action_reaction_rms_n, " N"),
                f(s.action_reaction_percent, " %"),
                f(s.peak_contact_force_n, " N"),
                f(s.felt_stiffness_n_per_m, " N/m"),
                f(b.wall_stiffness_n_per_m, " N/m"),
            );
        }
    }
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
            "realtime ({} wait; {}): {} deadline misses{}, {} safe stops (contract: {} ms without a fresh command); \
             {} simulator stalls ({:.1} ms: hal-sim itself late, the world stood still, not misses); {} holds \
             for rt-core ({:.1} ms: the world waited for answers rt-core had had less than half a period for); hal-sim \
             wake-up lateness p50 {:.1} µs p99 {:.1} µs; rt-core response p50 {:.2} µs p99 {:.2} µs max {:.1} µs; \
             {} plans refused by rt-core; {} heap allocations in rt-core's loop",
            rt["wait"].as_str().unwrap_or("?"),
            rt["placement"].as_str().unwrap_or("?"),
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
            f("stop_after_ms"),
            rt["simulator_stalls"],
            f("simulator_stalled_ms"),
            rt["controller_holds"],
            f("controller_held_ms"),
            f("hal_wake_late_p50_us"),
            f("hal_wake_late_p99_us"),
            f("response_p50_us"),
            f("response_p99_us"),
            f("response_max_us"),
            rt["plans_refused_by_rt_core"],
            rt["rt_core_heap_allocs"],
        );
        if let Some(t) = rt["first_safe_stop_s"].as_f64() {
            let (stolen, contract) = (f("host_steal_max_ms"), f("stop_after_ms"));
            let why = if stolen >= contract {
                format!(
                    "The host took up to {stolen:.0} ms of one CPU within 250 ms during the run (steal time in \
                     /proc/stat), longer than the contract: the machine, not the controller, stopped the drives."
                )
            } else {
                format!(
                    "The host's steal time shows at most {stolen:.0} ms taken from one CPU within 250 ms, less than \
                     the contract: each process's account says what held rt-core's command back."
                )
            };
            println!(
                "warning: hal-sim went to its safe stop at about t = {t:.3} s: no fresh command for {contract:.1} ms, \
                 the fault contract ({} has each process's account). The drives stayed stopped, so the figures \
                 from then on are not the controller's. {why} `--stop-after S` sets a longer contract, and \
                 `--clock lockstep` or `--mode in-process` give figures no host can disturb.",
                cli.out
                    .as_deref()
                    .map_or("the run's logs/".to_string(), |o| shown(&o.join("logs")))
            );
        }
        if let Some(left) = rt["leftover_files"].as_array().filter(|l| !l.is_empty()) {
            println!("warning: shared-memory files left behind: {left:?}");
        }
        let factor = real_time_factor(summary, out);
        if factor < SLOW_WORLD {
            let (held, stalled) = (f("controller_held_ms"), f("simulator_stalled_ms"));
            println!(
                "warning: the simulated world ran at {factor:.2}× real time on hal-sim's clock: it waited {held:.0} \
                 ms for rt-core in {} holds and stood still {stalled:.0} ms in {} stalls. {}",
                rt["controller_holds"],
                rt["simulator_stalls"],
                if held >= stalled {
                    "Most of it is holds: at a deadline rt-core had not answered and had had less than half a \
                     period, because hal-sim's own plant step took the rest of it on the CPU the two share \
                     (docs/timing.md). The controller's figures are those of a slower world."
                } else {
                    "Most of it is stalls: the host took hal-sim's CPU, and the world stood still with it \
                     (docs/faults.md)."
                }
            );
        }
        if rt["stopped_by_user"].as_bool() == Some(true) {
            println!("stopped by the user: the outputs cover the run up to then");
        }
    }
    if let Some(ls) = &out.lockstep {
        println!(
            "lockstep{}: no deadline figures ({}); {} plans refused by rt-core; {} heap allocations in rt-core's \
             loop",
            ls["pace"]
                .as_f64()
                .map_or(" (as fast as the processes go)".to_string(), |p| format!(
                    " at {p}× real time"
                )),
            realtime::NO_DEADLINE_FIGURES
                .split(';')
                .next()
                .unwrap_or_default()
                .trim_start_matches("none: "),
            ls["plans_refused_by_rt_core"],
            ls["rt_core_heap_allocs"],
        );
        if let Some(left) = ls["leftover_files"].as_array().filter(|l| !l.is_empty()) {
            println!("warning: shared-memory files left behind: {left:?}");
        }
        if ls["stopped_by_user"].as_bool() == Some(true) {
            println!("stopped by the user: the outputs cover the run up to then");
        }
    }
    let passed = summary.claims.iter().filter(|c| c.pass).count();
    let void = summary.claims.iter().filter(|c| c.void).count();
    println!(
        "{}: {passed} of {} hold{}",
        if summary.bilateral.is_some() {
            "the bilateral system's claims"
        } else {
            "the paper's claims"
        },
        summary.claims.len(),
        if void > 0 {
            format!(", {void} void (each row says why)")
        } else {
            String::new()
        }
    );
    print!("{}", fbc_tools::claims::render(&summary.claims));
    let lost = Some(fbc_tools::metrics::VoidReason::RecordsLost);
    let paper = summary.steps.iter().map(|s| {
        (
            s.step,
            s.records_kept,
            (s.longest_hole_s, s.longest_hole_from_s),
            s.void_reason(summary.safe_stop_s),
        )
    });
    let bilateral = summary.bilateral.iter().flat_map(|b| &b.steps).map(|s| {
        (
            s.step,
            s.records_kept,
            (s.longest_hole_s, s.longest_hole_from_s),
            s.void_reason(summary.safe_stop_s),
        )
    });
    let holed: Vec<String> = paper
        .chain(bilateral)
        .filter(|s| s.3 == lost)
        .map(|(step, kept, (hole, from), _)| {
            format!(
                "step {step} kept {:.0} %, its longest hole {:.0} ms from t = {from:.3} s",
                100.0 * kept,
                1e3 * hole
            )
        })
        .collect();
    if !holed.is_empty() {
        let count = |key: &str| summary.realtime.as_ref().and_then(|r| r[key].as_u64());
        let lost = match (count("statuses_lost"), count("ticks_without_telemetry")) {
            (Some(s), Some(t)) => format!(
                " (of {} ticks, {s} without hal-sim's status and {t} more without rt-core's telemetry)",
                summary.ticks
            ),
            _ => String::new(),
        };
        println!(
            "warning: the recorder lost records{lost}: {}; a step's figures need {:.0} % of its records \
             and no hole over {:.0} ms, so those rows are void (docs/timing.md, \
             \"Where hal-sim and rt-core run\").",
            holed.join(", "),
            100.0 * fbc_tools::metrics::MIN_RECORDS_KEPT,
            1e3 * fbc_tools::metrics::MAX_RECORD_HOLE_S
        );
    }
}

/// The figures' modes: the d modes, z modes and grasping function of the initial step, by their coordinates.
use fbc_tools::figures::LimitPlot;

fn write_figures_for(
    dir: &Path,
    role: &Role,
    scenario: &Scenario,
    names: &[String],
    out: &RunOutput,
    summary: &Summary,
    subtitle: &str,
) -> Result<Vec<PathBuf>, String> {
    use fbc_contract::Law;
    use fbc_model::Axis;
    let step = role.step(scenario.initial_step)?;
    let machine = &role.machine;
    let only = |axis: Axis, row: &[f64]| {
        row.iter().any(|&c| c != 0.0)
            && row.iter().enumerate().all(|(j, &c)| {
                c == 0.0
                    || (0..machine.robots()).any(|a| machine.coordinate_index(a, axis) == Some(j))
            })
    };
    let d_modes: Vec<usize> = (0..names.len())
        .filter(|&i| only(Axis::D, &step.functions[i].coordinate))
        .collect();
    let z_modes: Vec<usize> = (0..names.len())
        .filter(|&i| only(Axis::Z, &step.functions[i].coordinate))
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
        grasp_command: grasp
            .map(|(i, _)| grasp_command(role, &out.records, i))
            .unwrap_or_default(),
        boundaries: (scenario.settle > 0.0)
            .then_some((scenario.settle, scenario.initial_step))
            .into_iter()
            .chain(scenario.steps.iter().map(|s| (s.t, s.step)))
            .collect(),
        subtitle: subtitle.to_string(),
        void_from: summary.safe_stop_s,
    };
    let mut written = if machine.urdf().is_some() && machine.robots() == 2 {
        let (m, s) = (machine.robot_name(0), machine.robot_name(1));
        vec![fbc_tools::figures::write_bilateral_figure(
            dir,
            &out.records,
            [&m, &s],
            &spec.boundaries,
            subtitle,
            summary.safe_stop_s,
        )?]
    } else {
        fbc_tools::figures::write_figures(dir, &out.records, &spec)?
    };
    let limits: Vec<LimitPlot> = role
        .limits
        .iter()
        .map(|l| {
            use supervisor::limit::{Bound, LimitVariable};
            let (unit, scale) = match l.variable {
                LimitVariable::Joint { .. } => ("joint angle [rad]", 1.0),
                LimitVariable::Tip {
                    axis: fbc_model::Axis::Theta,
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
    if let Some(p) =
        fbc_tools::figures::write_limit_figure(dir, &out.records, &limits, &out.exceptions, &spec)?
    {
        written.push(p);
    }
    Ok(written)
}

/// The grip command over the run, (t, F), where the record's step has function `row` under GR; NaN between the
/// stretches. The command ramps from the start of each stretch (the soft loop's rule:
/// a GR function that stays GR across a step switch keeps its ramp).
fn grasp_command(
    role: &Role,
    records: &[fbc_tools::in_process::Record],
    row: usize,
) -> Vec<(f64, f64)> {
    use fbc_contract::Law;
    let mut pts = Vec::new();
    let mut since: Option<f64> = None;
    for r in records {
        let gr = role
            .step(r.step)
            .ok()
            .and_then(|s| s.functions.get(row))
            .filter(|f| f.law == Law::Grasp)
            .and_then(|f| f.grasp);
        match gr {
            Some(g) => {
                let t0 = *since.get_or_insert(r.t);
                pts.push((r.t, g.at(r.t - t0)));
            }
            None => {
                if since.take().is_some() {
                    pts.push((r.t, f64::NAN));
                }
            }
        }
    }
    pts
}

/// Where the plant came from and how it is integrated, for summary.json's `plant`.
fn plant_origin(cli: &Cli, plant: &PlantParams) -> String {
    let file = match (cli.arms, &cli.plant) {
        (Some(n), _) => format!("plants/paper.toml with {n} arms"),
        (None, Some(p)) => p.display().to_string(),
        (None, None) => "plants/paper.toml (compiled in)".to_string(),
    };
    format!("{file}; {}", plant.integrator)
}
