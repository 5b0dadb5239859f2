//! `rt-launch`: runs the paper's experiment (or any role, plant and scenario) and writes the summary, the
//! recording and the figures.

use clap::{Parser, ValueEnum};
use fbc_tools::in_process::{RunOutput, RunSettings, run};
use fbc_tools::metrics::summarise;
use fbc_tools::scenario::Scenario;
use hal_sim::params::PlantParams;
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use supervisor::role::Role;

#[derive(Clone, Copy, ValueEnum, Debug, PartialEq, Eq)]
enum Mode {
    /// Plant, kernel and supervisor stepped in one thread: deterministic, faster than real time.
    InProcess,
}

/// Runs fbc's experiment: the default role, plant and scenario reproduce the paper's Figs. 9 and 10.
#[derive(Parser, Debug)]
#[command(name = "rt-launch", version, about, long_about = None)]
struct Cli {
    /// How the components run.
    #[arg(long, value_enum, default_value = "in-process")]
    mode: Mode,
    /// Role file (TOML). Default: the paper's role, compiled in.
    #[arg(long, value_name = "FILE")]
    role: Option<PathBuf>,
    /// Plant file (TOML). Default: SPEC §3–4's plant, compiled in.
    #[arg(long, value_name = "FILE")]
    plant: Option<PathBuf>,
    /// Scenario file (TOML). Default: the paper's experiment, compiled in.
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
    let progress = |t: f64| {
        if last.elapsed().as_secs_f64() >= 1.0 {
            last = std::time::Instant::now();
            let wall = started.elapsed().as_secs_f64();
            eprint!(
                "\rrt-launch: {t:6.2} / {duration:.2} s simulated ({:.1}× real time)   ",
                t / wall
            );
            let _ = std::io::stderr().flush();
        }
    };
    let motors = role.motors();
    let out: RunOutput = match motors {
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
    .map_err(|e| e.to_string())?;
    if started.elapsed().as_secs_f64() >= 1.0 {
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
    fbc_tools::recording::write_csv(&csv, &names, role.robot.arms, &out.records)
        .map_err(|e| format!("cannot write {}: {e}", csv.display()))?;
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
    println!(
        "minimum motor speed {:.1} rad/s; summary in {}",
        out.min_motor_speed,
        path.display()
    );
    Ok(())
}

fn plant_origin(cli: &Cli) -> String {
    cli.plant
        .as_ref()
        .map_or("plants/paper.toml (compiled in)".to_string(), |p| {
            p.display().to_string()
        })
}
