//! `supervisor`: fbc's soft process and its command line.
//!
//! `supervisor role` checks a role file — every step's functions, laws, gains and priorities, and condition (9)
//! (rank and condition number of the cooperative Jacobian at the nominal pose) — and prints it as a table.

use clap::{Parser, Subcommand};
use rt_core::abi::Law;
use std::path::PathBuf;
use std::process::ExitCode;
use supervisor::role::{Role, paper_pattern_toml};

#[derive(Parser)]
#[command(name = "supervisor", version, about = "fbc's soft loop: roles, plans, exception handling", long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Check a role and print its function table with the rank and condition of each step.
    ///
    /// Without --role, the paper's role (Tables I and II, compiled in) is shown.
    Role {
        /// Role file (TOML). Default: the compiled-in paper role.
        #[arg(long, value_name = "FILE", conflicts_with = "paper_arms")]
        role: Option<PathBuf>,
        /// Show the paper's role generalised to this many arms (6 motors each) instead.
        #[arg(long, value_name = "N", value_parser = clap::value_parser!(u16).range(2..=200))]
        paper_arms: Option<u16>,
        /// Show only this step.
        #[arg(long, value_name = "N")]
        step: Option<u32>,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match rt_core::platform::check_cpu().and_then(|()| run(cli)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("supervisor: {message}");
            ExitCode::from(2)
        }
    }
}

fn run(cli: Cli) -> Result<(), String> {
    match cli.command {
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
                (None, None) => Role::paper(),
            };
            let steps: Vec<_> = match step {
                Some(id) => vec![role.step(id)?],
                None => role.steps.iter().collect(),
            };
            emit(&render_role(&role, &steps))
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

fn render_role(role: &Role, steps: &[&supervisor::Step]) -> String {
    use std::fmt::Write;
    let mut out = String::new();
    let o = &role.observer;
    let m = &role.motors;
    let _ = writeln!(
        out,
        "role \"{}\" from {}: {} arms, {} motors, {} steps",
        role.name,
        role.origin,
        role.robot.arms,
        role.motors(),
        role.steps.len()
    );
    let _ = writeln!(
        out,
        "observers g_dis {} rad/s, g_f {} rad/s, force map {}; motors J_n {:e} kg·m², |τ| ≤ {} N·m",
        o.dob_cutoff,
        o.rfob_cutoff,
        match o.force_map {
            supervisor::role::ForceMap::Paper => "eq. (4) F_f = fT_a F_a",
            supervisor::role::ForceMap::Dual => "dual F_f = fT_a^-T F_a",
        },
        m.inertia,
        m.tau_max
    );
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
                    });
                    format!(
                        "kv {}  kf {}  force {} N (ramp {} s)",
                        f.kv, f.kf, g.force, g.ramp_s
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
    out
}
