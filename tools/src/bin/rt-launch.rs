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
    fbc_tools::recording::write_csv(&csv, &names, role.robot.arms, &out.records)
        .map_err(|e| format!("cannot write {}: {e}", csv.display()))?;
    let mcap = cli.out.join("telemetry.mcap");
    fbc_tools::recording::write_mcap(&mcap, &names, &out.records)?;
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
    fbc_tools::figures::write_figures(&cli.out, &out.records, &spec)
}

fn plant_origin(cli: &Cli) -> String {
    cli.plant
        .as_ref()
        .map_or("plants/paper.toml (compiled in)".to_string(), |p| {
            p.display().to_string()
        })
}
