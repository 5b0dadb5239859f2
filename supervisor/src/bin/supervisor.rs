//! `supervisor`: fbc's soft process and its command line.
//!
//! `supervisor run` is the daemon; `supervisor step`, `status` and `shutdown` talk to it. `supervisor role` checks a
//! role file — every step's functions, laws, gains and priorities, and condition (9) (rank and condition number of
//! the cooperative Jacobian at the nominal pose) — and prints it as a table.

use clap::{Args, Parser, Subcommand};
use fbc_contract::{CLI_OP_SHUTDOWN, CLI_OP_STATUS, CLI_OP_STEP, CliRequest, Law};
use fbc_process::ipc::{self, DEFAULT_INSTANCE, Instance, MOTORS};
use fbc_process::platform;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;
use supervisor::daemon::{self, DaemonEvent, DaemonSettings};
use supervisor::excitation::ExcitationSettings;
use supervisor::plan::PlanBuilder;
use supervisor::role::{Role, paper_pattern_toml};

#[derive(Parser)]
#[command(name = "supervisor", version, about = "fbc's soft loop: roles, plans, exception handling", long_about = None)]
struct Cli {
    /// Instance (isolation domain) to run in or talk to.
    #[arg(long, global = true, default_value = DEFAULT_INSTANCE, value_name = "NAME")]
    instance: String,
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, clap::ValueEnum, Debug, PartialEq, Eq)]
enum ClockArg {
    Realtime,
    Lockstep,
}

/// `supervisor run --excite`: the identification's excitation, as `rt-launch identify` runs it
/// (docs/calibration.md).
#[derive(Args, Debug)]
struct ExciteArgs {
    /// Run the identification's excitation with the hand empty from the start, in a step of its own added to the
    /// role, instead of the role's steps (a machine recorded for `supervisor identify`).
    #[arg(long)]
    excite: bool,
    /// The excitation's length [s], its settling and ramps included.
    #[arg(
        long,
        default_value_t = ExcitationSettings::default().duration_s,
        value_name = "S",
        requires = "excite",
    )]
    excite_duration: f64,
    /// Amplitude of each tip's d and z motion [m].
    #[arg(
        long,
        default_value_t = ExcitationSettings::default().tip_amplitude_m,
        value_name = "M",
        requires = "excite",
    )]
    excite_tip_amplitude: f64,
    /// Amplitude of each tip's azimuth motion [rad].
    #[arg(
        long,
        default_value_t = ExcitationSettings::default().azimuth_amplitude_rad,
        value_name = "RAD",
        requires = "excite",
    )]
    excite_azimuth_amplitude: f64,
    /// Amplitude of each sum motor's speed, as a fraction of its velocity-control reference.
    #[arg(
        long,
        default_value_t = ExcitationSettings::default().speed_fraction,
        value_name = "FRACTION",
        requires = "excite"
    )]
    excite_speed_fraction: f64,
}

#[derive(Subcommand)]
enum Command {
    /// Run the daemon: a plan every --plan-period from the latest motor state, published to rt-core.
    ///
    /// Waits for hal-sim's first motor state. If an rt-core is already running (a previous supervisor died), the
    /// daemon takes over its step and continues the plan numbering above the version it runs.
    Run {
        /// Role file (TOML). Default: roles/uncalibrated.toml, compiled in.
        #[arg(long, value_name = "FILE")]
        role: Option<PathBuf>,
        /// Step to start in.
        #[arg(long, default_value_t = 1, value_name = "N")]
        step: u32,
        /// Soft-loop period [s].
        #[arg(long, default_value_t = 1e-3, value_name = "S")]
        plan_period: f64,
        /// The control rate the plans are built for [Hz]; must be hal-sim's.
        #[arg(long, default_value_t = 10_000.0, value_name = "HZ")]
        rate_hz: f64,
        /// Build plans that do not feed the disturbance observer back (the paper's ablation).
        #[arg(long)]
        no_dob: bool,
        /// The clock hal-sim runs on: realtime (a plan every --plan-period of wall-clock time), or lockstep (a plan
        /// at every --plan-period of simulated time, in step with hal-sim and rt-core).
        #[arg(long, value_enum, default_value = "realtime")]
        clock: ClockArg,
        #[command(flatten)]
        excite: ExciteArgs,
    },
    /// Switch the running daemon to step N, bumpless (references latched at the switch).
    Step {
        /// Step number, as in the role.
        step: u32,
        /// Switch at this simulated time [s] instead of at once.
        #[arg(long, value_name = "S")]
        at: Option<f64>,
    },
    /// Show the daemon's state: step, functions, plan version and age, rank and condition, counters.
    Status {
        /// Print the status as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Stop the running daemon.
    Shutdown,
    /// Check a role and print its function table with the rank and condition of each step.
    ///
    /// Without --role, the default role (roles/uncalibrated.toml, compiled in) is shown.
    Role {
        /// Role file (TOML). Default: roles/uncalibrated.toml, compiled in.
        #[arg(long, value_name = "FILE", conflicts_with = "paper_arms")]
        role: Option<PathBuf>,
        /// Show the paper's role generalised to this many arms (6 motors each) instead.
        #[arg(long, value_name = "N", value_parser = clap::value_parser!(u16).range(2..=200))]
        paper_arms: Option<u16>,
        /// Show only this step.
        #[arg(long, value_name = "N")]
        step: Option<u32>,
    },
    /// Fit a recorded excitation (an `identification.mcap` from `rt-launch identify`, or one made on the machine)
    /// and write the calibrated role (DIR/role.toml), the report (DIR/identification.json) and the figure
    /// (DIR/fig_identification.png).
    ///
    /// The recording carries the role it ran with, so the fit needs nothing else. --role names the role file to
    /// write the identified values into instead (the same machine's geometry; its laws and steps may differ).
    Identify {
        /// The recording (MCAP) to fit.
        #[arg(long, value_name = "FILE.mcap")]
        recording: PathBuf,
        /// Role file (TOML) to write the identified values into. Default: the role recorded in the file.
        #[arg(long, value_name = "FILE")]
        role: Option<PathBuf>,
        /// Output folder; created if missing.
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// Replace an earlier calibration's files in --out.
        #[arg(long)]
        overwrite: bool,
        /// The largest standard error at which a direction of parameter space counts as identified, as a
        /// fraction of the parameters' size; weaker directions keep their nominal values.
        #[arg(long, default_value_t = 0.05, value_name = "FRACTION")]
        tolerance: f64,
        /// Half-width of the centred window the regressors' angles and speeds are averaged over, in cycles:
        /// wider takes more of the speed sensors' noise out of the regressors and smooths more of the motion
        /// (docs/calibration.md, "Noise"). 0 uses the samples as they are.
        #[arg(long, default_value_t = 3, value_name = "CYCLES")]
        smoothing: usize,
        /// Leave out the cycles where a motor turns slower than this [rad/s]: near standstill, friction is not
        /// the model's Coulomb and viscous law (stiction, the Stribeck hump). 0 keeps every cycle.
        #[arg(long, default_value_t = 10.0, value_name = "RAD_PER_S")]
        min_speed: f64,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    platform::init_logging("supervisor");
    match platform::check_cpu().and_then(|()| run(cli)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            log::error!("{message}");
            ExitCode::from(2)
        }
    }
}

fn call(instance: &str, req: CliRequest) -> Result<String, String> {
    let instance = Instance::new(instance).map_err(|e| e.to_string())?;
    let node = instance
        .client_node("supervisor-cli", "supervisor")
        .map_err(|e| e.to_string())?;
    let factory = instance.supervisor_cli(&node).map_err(|e| e.to_string())?;
    let reply = ipc::call(
        &instance,
        &factory,
        "supervisor",
        req,
        Duration::from_secs(2),
    )
    .map_err(|e| e.to_string())?;
    if reply.ok == 1 {
        Ok(reply.text().to_string())
    } else {
        Err(reply.text().to_string())
    }
}

fn run(cli: Cli) -> Result<(), String> {
    match cli.command {
        Command::Run {
            role,
            step,
            plan_period,
            rate_hz,
            no_dob,
            clock,
            excite,
        } => {
            let role = match role {
                Some(path) => Role::load(&path).map_err(|e| e.to_string())?,
                None => Role::default_role(),
            };
            let (role, excitation, step) = if excite.excite {
                let settings = ExcitationSettings {
                    duration_s: excite.excite_duration,
                    tip_amplitude_m: excite.excite_tip_amplitude,
                    azimuth_amplitude_rad: excite.excite_azimuth_amplitude,
                    speed_fraction: excite.excite_speed_fraction,
                    ..Default::default()
                };
                let (with_step, ex) =
                    supervisor::excitation::Excitation::for_role(&role, &settings)
                        .map_err(|e| e.to_string())?;
                let step = ex.step_id();
                (with_step, Some(ex), step)
            } else {
                (role, None, step)
            };
            if !(rate_hz.is_finite() && (100.0..=100_000.0).contains(&rate_hz)) {
                return Err(format!("--rate-hz {rate_hz}: must be 100 to 100000"));
            }
            let builder = PlanBuilder::new(role, 1.0 / rate_hz)
                .map_err(|e| e.to_string())?
                .with_dob(!no_dob);
            let instance = Instance::new(&cli.instance).map_err(|e| e.to_string())?;
            platform::terminate_with_parent(None);
            let stop = platform::install_stop_flag();
            let settings = DaemonSettings {
                initial_step: step,
                plan_period_s: plan_period,
                rate_hz,
                lockstep: clock == ClockArg::Lockstep,
                excitation,
            };
            let on_event = |event: DaemonEvent| match event {
                DaemonEvent::WaitingForState => log::info!(
                    "instance {}: waiting for hal-sim's motor state",
                    instance.name()
                ),
                DaemonEvent::Started {
                    step,
                    first_version,
                    took_over: true,
                } => log::info!(
                    "took over a running rt-core in step {step}; plans continue from v{first_version}"
                ),
                DaemonEvent::Started { step, .. } => {
                    log::info!("step {step}: publishing plans")
                }
                DaemonEvent::Switched { step, t } => {
                    log::info!("step {step} from t = {t:.4} s")
                }
                DaemonEvent::Refused(e) => log::warn!("refused: {e}"),
                DaemonEvent::RefreshRefused(e) => {
                    log::warn!("plan refresh refused, the plan in force stays: {e}")
                }
                DaemonEvent::Waiting { tick, peer } => log::warn!(
                    "lockstep: {peer} has kept the supervisor waiting at tick {tick} for a second; is it running?"
                ),
            };
            let result = match builder.role().motors() {
                6 => daemon::run::<6>(&instance, builder, &settings, stop, on_event),
                MOTORS => daemon::run::<MOTORS>(&instance, builder, &settings, stop, on_event),
                72 => daemon::run::<72>(&instance, builder, &settings, stop, on_event),
                288 => daemon::run::<288>(&instance, builder, &settings, stop, on_event),
                n => Err(daemon::DaemonError::Settings(ipc::unsupported_motors(n))),
            };
            instance.leave();
            result.map_err(|e| e.to_string())?;
            log::info!("stopped");
            Ok(())
        }
        Command::Step { step, at } => {
            let text = call(&cli.instance, CliRequest::new(CLI_OP_STEP, step as u64, at))?;
            emit(&format!("{text}\n"))
        }
        Command::Status { json } => {
            let text = call(&cli.instance, CliRequest::new(CLI_OP_STATUS, 0, None))?;
            if json {
                return emit(&format!("{text}\n"));
            }
            let v: serde_json::Value =
                serde_json::from_str(&text).map_err(|e| format!("malformed status reply: {e}"))?;
            emit(&render_status(&v))
        }
        Command::Shutdown => {
            let text = call(&cli.instance, CliRequest::new(CLI_OP_SHUTDOWN, 0, None))?;
            emit(&format!("{text}\n"))
        }
        Command::Role {
            role,
            paper_arms,
            step,
        } => {
            let role = match (role, paper_arms) {
                (Some(path), _) => Role::load(&path).map_err(|e| e.to_string())?,
                (None, Some(n)) => Role::from_toml(
                    &paper_pattern_toml(n as usize),
                    &format!("paper role for {n} arms"),
                )
                .map_err(|e| e.to_string())?,
                (None, None) => Role::default_role(),
            };
            let steps: Vec<_> = match step {
                Some(id) => vec![role.step(id)?],
                None => role.steps.iter().collect(),
            };
            emit(&render_role(&role, &steps))
        }
        Command::Identify {
            recording,
            role,
            out,
            overwrite,
            tolerance,
            smoothing,
            min_speed,
        } => {
            if !(min_speed.is_finite() && min_speed >= 0.0) {
                return Err(format!(
                    "--min-speed {min_speed}: must be finite and ≥ 0 [rad/s]"
                ));
            }
            if !(tolerance.is_finite() && tolerance > 0.0 && tolerance < 1.0) {
                return Err(format!(
                    "--tolerance {tolerance}: must be a fraction between 0 and 1"
                ));
            }
            let written = supervisor::calibration::OUTPUTS
                .iter()
                .map(|f| out.join(f))
                .filter(|p| p.exists())
                .collect::<Vec<_>>();
            if !overwrite && let Some(first) = written.first() {
                return Err(format!(
                    "{}: an earlier calibration is there; pass --overwrite to replace it, or choose another --out",
                    first.display()
                ));
            }
            let text = match &role {
                Some(p) => Some((
                    std::fs::read_to_string(p)
                        .map_err(|e| format!("{}: cannot read: {e}", p.display()))?,
                    p.display().to_string(),
                )),
                None => None,
            };
            if smoothing > 1000 {
                return Err(format!(
                    "--smoothing {smoothing}: at most 1000 cycles (a window longer than that smooths the motion \
                     the fit explains)"
                ));
            }
            let settings = fbc_identify::FitSettings {
                tolerance,
                smoothing,
                min_speed,
                ..Default::default()
            };
            let cal = supervisor::calibration::calibrate(
                &recording,
                text.as_ref().map(|(t, o)| (t.as_str(), o.as_str())),
                &out,
                &settings,
            )?;
            let mut text = supervisor::calibration::render(&cal);
            text += &format!(
                "role      {}\nreport    {}\nfigure    {}\nnext      rt-launch --role {}\n",
                cal.role_path.display(),
                cal.report_path.display(),
                cal.figure_path.display(),
                cal.role_path.display()
            );
            emit(&text)
        }
    }
}

/// Writes to stdout; a reader that went away (`| head`) ends the output quietly instead of panicking.
fn emit(text: &str) -> Result<(), String> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|_| out.flush()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => {
            Err(format!("cannot write output: {e}"))
        }
        _ => Ok(()),
    }
}

fn render_status(v: &serde_json::Value) -> String {
    use std::fmt::Write;
    let mut out = String::new();
    let num = |x: &serde_json::Value| x.as_f64().unwrap_or(f64::NAN);
    let _ = writeln!(
        out,
        "role {} ({}), step {} of {}",
        v["role"],
        v["role_origin"].as_str().unwrap_or("?"),
        v["step"],
        v["steps"]
    );
    let p = &v["plan"];
    if !p.is_null() {
        let _ = writeln!(
            out,
            "plan v{}, age {:.2} ms, rank {}/{}, condition {:.1}, σ_min {:.3e}",
            p["version"],
            num(&p["age_ms"]),
            p["rank"],
            p["functions"],
            num(&p["condition"]),
            num(&p["sigma_min"])
        );
    }
    let s = &v["soft_loop"];
    if !s.is_null() {
        let _ = writeln!(
            out,
            "soft loop: {} plans built, {} refused, {} published, worst condition {:.1}",
            s["plans_built"],
            s["plans_refused"],
            s["published"],
            num(&s["condition_max"])
        );
    }
    let r = &v["rt_core"];
    match r.is_null() {
        true => {
            let _ = writeln!(out, "rt-core: no telemetry");
        }
        false => {
            let _ = writeln!(
                out,
                "rt-core: plan v{} in use (step {}), {} plans refused, {} heap allocations, last cycle {:.2} ms ago",
                r["plan_version"],
                r["step"],
                r["plans_refused"],
                r["heap_allocs"],
                num(&r["age_ms"])
            );
        }
    }
    let h = &v["hal_sim"];
    match h.is_null() {
        true => {
            let _ = writeln!(out, "hal-sim: no status");
        }
        false => {
            let _ = writeln!(
                out,
                "hal-sim: {}, tick {}, t = {:.3} s, {} deadline misses, {} safe stops",
                h["mode"].as_str().unwrap_or("?"),
                h["tick"],
                num(&h["time_s"]),
                h["deadline_misses"],
                h["safe_stops"]
            );
        }
    }
    if let Some(fs) = v["functions"].as_array() {
        // by priority (1 first), as the role's table and the substitution rule read them
        let mut fs: Vec<&serde_json::Value> = fs.iter().collect();
        fs.sort_by_key(|f| f["priority"].as_u64().unwrap_or(u64::MAX));
        let text = |f: &serde_json::Value, k: &str| f[k].as_str().unwrap_or("?").to_string();
        let width = |k: &str, min: usize| {
            fs.iter()
                .map(|f| text(f, k).chars().count())
                .max()
                .unwrap_or(0)
                .max(min)
        };
        let (wp, wn, wl) = (
            fs.iter()
                .map(|f| f["priority"].to_string().len())
                .max()
                .unwrap_or(0)
                .max(4),
            width("name", 8),
            width("law", 3),
        );
        let _ = writeln!(
            out,
            "  {:>wp$}  {:<wn$}  {:<wl$}  coordinate",
            "prio", "function", "law"
        );
        for f in fs {
            let by = &f["displaced_by"];
            let displaced = if by.is_null() {
                String::new()
            } else {
                format!(
                    "   ← displaced by limit {} ({} {} at {} {})",
                    by["limit"].as_str().unwrap_or("?"),
                    by["law"].as_str().unwrap_or("?"),
                    by["variable"].as_str().unwrap_or("?"),
                    by["bound"],
                    by["unit"].as_str().unwrap_or("")
                )
            };
            let _ = writeln!(
                out,
                "  {:>wp$}  {:<wn$}  {:<wl$}  {}{displaced}",
                f["priority"].to_string(),
                text(f, "name"),
                text(f, "law"),
                text(f, "coordinate")
            );
        }
        if let Some(n) = v["functions_omitted"].as_u64().filter(|&n| n > 0) {
            let _ = writeln!(
                out,
                "  … and {n} functions not displaced, left out to fit one reply (`supervisor role` lists them)"
            );
        }
    }
    let x = &v["exceptions"];
    if !x.is_null() {
        let _ = writeln!(
            out,
            "exceptions ({} rule, {} limits): {} substitutions, {} releases, {} refused; {} in force",
            x["rule"].as_str().unwrap_or("?"),
            x["limits"].as_array().map_or(0, |l| l.len()),
            s["substitutions"],
            s["releases"],
            s["refusals"],
            x["active"].as_array().map_or(0, |a| a.len())
        );
        let events = x["events"].as_array().cloned().unwrap_or_default();
        for e in &events[events.len().saturating_sub(8)..] {
            let _ = writeln!(
                out,
                "  t = {:.4} s  {:<10} {:<14} {:<6} rank {} cond {:.3e}{}",
                num(&e["t"]),
                e["kind"].as_str().unwrap_or("?"),
                e["limit"].as_str().unwrap_or("?"),
                e["displaced"].as_str().unwrap_or("-"),
                e["rank_after"],
                num(&e["cond_after"]),
                e["reason"]
                    .as_str()
                    .map_or(String::new(), |r| format!("  ({r})"))
            );
        }
    }
    out
}

/// One value if every motor has it, else the range and "per motor".
fn per_motor(values: &[f64]) -> String {
    let (lo, hi) = values
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    if lo == hi {
        format!("{lo:e}")
    } else {
        format!("{lo:e} to {hi:e} (per motor)")
    }
}

fn render_role(role: &Role, steps: &[&supervisor::Step]) -> String {
    use std::fmt::Write;
    let mut out = String::new();
    let o = &role.observer;
    let m = &role.motors;
    let _ = writeln!(
        out,
        "role \"{}\" from {}: {}, {} motors, {} steps",
        role.name,
        role.origin,
        match &role.machine {
            fbc_model::Machine::Arms(r) => format!("{} arms", r.arms),
            fbc_model::Machine::Urdf(_) => format!("robots {}", role.machine.robot_names()),
        },
        role.motors(),
        role.steps.len()
    );
    let _ = writeln!(
        out,
        "observers g_dis {} rad/s, g_f {} rad/s, force map {}; motors J_n {} kg·m², |τ| ≤ {} N·m",
        o.dob_cutoff,
        o.rfob_cutoff,
        match o.force_map {
            supervisor::role::ForceMap::Paper => "eq. (4) F_f = fT_a F_a",
            supervisor::role::ForceMap::Dual => "dual F_f = fT_a^-T F_a",
        },
        per_motor(&m.inertia),
        m.tau_max
    );
    // the form the supervisor's plans take for each step (docs/plans.md); the period only scales the observers
    let builder = supervisor::PlanBuilder::new(role.clone(), 1e-4).ok();
    for s in steps {
        let _ = writeln!(out);
        let _ = writeln!(
            out,
            "step {}{}",
            s.id,
            if s.name.is_empty() {
                String::new()
            } else {
                format!(" — {}", s.name)
            }
        );
        let c = &s.nominal;
        let _ = writeln!(
            out,
            "  condition (9): rank {} of {}, condition number {:.3e} (σ {:.3e} … {:.3e}) at the nominal pose",
            c.rank,
            role.motors(),
            c.condition,
            c.sigma_min,
            c.sigma_max
        );
        if let Some(b) = &builder {
            let form = match b.step_form(s.id) {
                Ok(_) => {
                    "factored (the paper's layers: aT_r's blocks, fT_a's sparse LU)".to_string()
                }
                Err(why) => format!("dense ({why})"),
            };
            let _ = writeln!(out, "  plans: {form}");
        }
        let width = s
            .functions
            .iter()
            .map(|f| f.coordinate_text.chars().count())
            .max()
            .unwrap_or(10)
            .max(10);
        let _ = writeln!(
            out,
            "  {:>4}  {:<8} {:<3}  {:<width$}  gains and references",
            "prio", "function", "law", "coordinate"
        );
        let mut order: Vec<_> = s.functions.iter().collect();
        order.sort_by_key(|f| f.priority);
        for f in order {
            let gains = match f.law {
                Law::RigidCoupling => format!("kp {}  kv {}", f.kp, f.kv),
                Law::SpringCoupling => match f.spring {
                    Some(k) if k != f.kp => format!(
                        "ks {k} (+{} compensation)  kv {}  kf {}",
                        f.kp - k,
                        f.kv,
                        f.kf
                    ),
                    _ => format!("ks {}  kv {}  kf {}", f.kp, f.kv, f.kf),
                },
                Law::Grasp => {
                    let g = f.grasp.unwrap_or(supervisor::role::GraspCommand {
                        force: 0.0,
                        ramp_s: 0.0,
                        tare: false,
                    });
                    format!(
                        "kv {}  kf {}  force {} N (ramp {} s){}",
                        f.kv,
                        f.kf,
                        g.force,
                        g.ramp_s,
                        if g.tare { ", tared" } else { "" }
                    )
                }
                Law::VelocityControl => format!("kv {}  ω_ref {} rad/s", f.kv, f.v_ref),
                Law::PositionLimit | Law::VelocityLimit => format!("kp {}  kv {}", f.kp, f.kv),
            };
            let reference = match (f.law, f.reference) {
                (_, Some(x)) => format!("  ref {x}"),
                (Law::RigidCoupling | Law::SpringCoupling, None) => "  ref latched".to_string(),
                _ => String::new(),
            };
            let _ = writeln!(
                out,
                "  {:>4}  {:<8} {:<3}  {:<width$}  {gains}{reference}",
                f.priority,
                f.name,
                f.law.abbreviation(),
                f.coordinate_text
            );
        }
    }
    if !role.limits.is_empty() {
        let _ = writeln!(out);
        let p = &role.policy;
        let _ = writeln!(
            out,
            "performance limits (rank above every task function, in this order): rule {}, tolerance {:e}, κ_max {:e}",
            p.rule.name(),
            p.tolerance,
            p.condition_max
        );
        for l in &role.limits {
            use supervisor::limit::Bound;
            let unit = l.variable.unit();
            let bound = match l.bound {
                Bound::Upper(x) => format!("≤ {x} {unit}"),
                Bound::Lower(x) => format!("≥ {x} {unit}"),
                Bound::Magnitude(v) => format!("|·| ≤ {v} {unit}"),
            };
            let (law, gains) = if l.variable.is_speed() {
                ("PLV", format!("kv {}", l.kv))
            } else {
                let engages = if l.braking > 0.0 {
                    format!(
                        "on its stopping point, braking {} rad/s² a motor",
                        l.braking
                    )
                } else {
                    "at the crossing".to_string()
                };
                (
                    "PLP",
                    format!("kp {}  kv {}  engages {engages}", l.kp, l.kv),
                )
            };
            let _ = writeln!(
                out,
                "  {:<14} {law}  {:<12} {bound:<18} hysteresis {} {unit}  {gains}",
                l.name, l.variable_text, l.hysteresis
            );
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::render_status;

    #[test]
    fn status_lists_functions_by_priority_in_aligned_columns() {
        let v = serde_json::json!({
            "role": "r", "role_origin": "o", "step": 1, "steps": [1],
            "functions": [
                {"name": "s9", "coordinate": "s(C,3)", "law": "VC", "priority": 18, "displaced_by": null},
                {"name": "d1", "coordinate": "d(A) + d(B) + d(C)", "law": "SC", "priority": 1,
                 "displaced_by": null},
                {"name": "th1", "coordinate": "th(A) + th(B) + th(C)", "law": "RC", "priority": 9,
                 "displaced_by": {"limit": "elbow-A", "law": "PLP", "variable": "q(A,3)", "bound": -0.6,
                                  "unit": "rad"}},
            ],
        });
        let text = render_status(&v);
        let rows: Vec<&str> = text.lines().skip_while(|l| !l.contains("prio")).collect();
        assert_eq!(rows.len(), 4, "{text}");
        let order: Vec<&str> = rows[1..]
            .iter()
            .map(|r| r.split_whitespace().nth(1).unwrap())
            .collect();
        assert_eq!(order, ["d1", "th1", "s9"], "{text}");
        let col = |r: &str, needle: &str| r.find(needle).unwrap();
        let at = col(rows[0], "coordinate");
        assert_eq!(col(rows[1], "d(A)"), at, "{text}");
        assert_eq!(col(rows[2], "th(A)"), at, "{text}");
        assert_eq!(col(rows[3], "s(C,3)"), at, "{text}");
        assert!(rows[2].contains("at -0.6 rad"), "{text}");
    }
}
