//! `hal-sim`: the simulated hardware. `hal-sim run` is the plant behind an absolute-time clock; the other
//! subcommands talk to a running one (operator pushes, object insertion, leaving the safe stop).

use clap::{Parser, Subcommand, ValueEnum};
use fbc_contract::{
    HAL_OP_CLEAR_PUSHES, HAL_OP_INSERT, HAL_OP_PUSH, HAL_OP_RESUME, HAL_OP_SENSOR_FAULT,
    HAL_OP_SHUTDOWN, HAL_OP_STATUS, HalRequest, SIGNAL_ANGLE, SIGNAL_SPEED,
};
use fbc_model::ArmName;
use fbc_process::ipc::{self, DEFAULT_INSTANCE, Instance, MOTORS};
use fbc_process::platform::{self, RealtimeRequest};
use fbc_timing::StopAfter;
use hal_sim::hardware::{self, Clock, HardwareEvent, HardwareSettings};
use hal_sim::params::PlantParams;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

/// fbc's simulated hardware: 18 motors on three twin-drive arms, a cylinder to grasp, an operator who pushes.
#[derive(Parser, Debug)]
#[command(name = "hal-sim", version, about, long_about = None)]
struct Cli {
    /// Instance (isolation domain) to run in or talk to.
    #[arg(long, global = true, default_value = DEFAULT_INSTANCE, value_name = "NAME")]
    instance: String,
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, ValueEnum, Debug, PartialEq, Eq)]
enum ClockArg {
    /// Absolute wall-clock deadlines at --rate-hz, as a drive's sampling clock has them.
    Realtime,
    /// Step the plant only when the command answering the last state has come (PX4 SITL's lockstep): nothing can
    /// miss, and the run is the in-process runner's, tick for tick.
    Lockstep,
}

#[derive(Clone, Copy, ValueEnum, Debug, PartialEq, Eq)]
enum ProfileArg {
    RaisedCosine,
    Constant,
}

#[derive(Clone, Copy, ValueEnum, Debug, PartialEq, Eq)]
enum SignalArg {
    /// The motor angle θ.
    Angle,
    /// The motor speed ω.
    Speed,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run the plant at --rate-hz until stopped (Ctrl-C, `hal-sim shutdown`, or --duration).
    ///
    /// The brakes stay on (the plant frozen at tick 0) until rt-core's first command. A missing or late command is
    /// a deadline miss: the last torque is held. After --stop-after without a fresh command (20 ms by default,
    /// libfranka's contract, whatever the rate) the drives go to a safe stop (zero torque, damping) until
    /// `hal-sim resume`. A wake-up of hal-sim itself later than half a period is the simulator's stall, not a miss:
    /// the simulated world stood still, and rt-core gets its time again.
    Run {
        /// Plant file (TOML). Default: the paper's plant (plants/paper.toml), compiled in.
        #[arg(long, value_name = "FILE")]
        plant: Option<PathBuf>,
        /// Clock rate [Hz].
        #[arg(long, default_value_t = 10_000.0, value_name = "HZ")]
        rate_hz: f64,
        /// The clock: wall-clock deadlines, or lockstep with rt-core.
        #[arg(long, value_enum, default_value = "realtime")]
        clock: ClockArg,
        /// Lockstep: hold to R× real time (1: real time). Default: as fast as the processes go.
        #[arg(long, value_name = "R")]
        pace: Option<f64>,
        /// Lockstep: stay within a window of the recorder's mark (`fbc/recorder_mark`), so that a recorder
        /// (rt-launch) reads every tick.
        #[arg(long)]
        wait_for_recorder: bool,
        /// Safe stop after this long without a fresh command [s]. Default 0.02 (20 ms).
        #[arg(long, value_name = "S", conflicts_with = "max_misses")]
        stop_after: Option<f64>,
        /// Safe stop after N control periods without a fresh command (instead of --stop-after).
        #[arg(long, value_name = "N")]
        max_misses: Option<u32>,
        /// Initial speed of every sum motor [rad/s].
        #[arg(
            long,
            default_value_t = 0.0,
            value_name = "RAD_S",
            allow_negative_numbers = true
        )]
        sum_speed: f64,
        /// Safe-stop damping per motor [N·m·s/rad].
        #[arg(long, default_value_t = 0.05, value_name = "B")]
        damping: f64,
        /// Stop after this much simulated time [s].
        #[arg(long, value_name = "S")]
        duration: Option<f64>,
        /// Run the clock at SCHED_FIFO with this priority (1–99).
        #[arg(long, value_name = "P", value_parser = clap::value_parser!(i32).range(1..=99))]
        priority: Option<i32>,
        /// Pin the clock to this CPU.
        #[arg(long, value_name = "N")]
        cpu: Option<usize>,
        /// Lock memory (mlockall).
        #[arg(long)]
        mlock: bool,
        /// With --priority, let the CPUs idle in their deep states: by default the process asks the kernel to
        /// keep them polling (/dev/cpu_dma_latency 0), which wakes the clock sooner and keeps idle CPUs busy.
        #[arg(long)]
        let_cpus_idle: bool,
        /// Run even if the priority, pinning or memory lock asked for was refused.
        #[arg(long)]
        allow_degraded: bool,
        /// Realtime, with --priority: step the plant as soon as rt-core's command comes, waiting for it at
        /// SCHED_FIFO priority W (below rt-core's, on the CPU the two share), and publish the next state at its
        /// tick, so that the step is not taken out of rt-core's period (docs/timing.md, "The plant steps ahead").
        /// rt-core must block between states (--wait event): one spinning above W, as the spin and hybrid waits
        /// do, would starve hal-sim.
        /// rt-launch passes it where the two share a CPU.
        #[arg(long, value_name = "W", value_parser = clap::value_parser!(i32).range(1..=98))]
        step_ahead_at: Option<i32>,
    },
    /// Push on an arm's tip (or a URDF robot's).
    Push {
        /// Arm: A, B, C, …; or a URDF robot's index 0, 1, … in the plant's order.
        #[arg(long, value_name = "ARM")]
        arm: String,
        /// Peak force [N].
        #[arg(long, value_name = "N", allow_negative_numbers = true)]
        force: f64,
        /// Direction in the arm's (r, θ, z) frame, e.g. 0,1,0 for tangential; in the world's (x, y, z) for a URDF
        /// robot.
        #[arg(long, value_name = "R,T,Z", value_delimiter = ',', num_args = 3, allow_negative_numbers = true, default_values_t = [0.0, 1.0, 0.0])]
        direction: Vec<f64>,
        /// Duration [s].
        #[arg(long, default_value_t = 1.0, value_name = "S")]
        duration: f64,
        /// Start at this simulated time [s]; default: now.
        #[arg(long, value_name = "S")]
        at: Option<f64>,
        #[arg(long, value_enum, default_value = "raised-cosine")]
        profile: ProfileArg,
    },
    /// Drop every scheduled or active push.
    ClearPushes,
    /// Put the cylinder between the tips, held by a hand that lets go over --release.
    InsertObject {
        /// Release time [s].
        #[arg(long, default_value_t = 0.3, value_name = "S")]
        release: f64,
        /// Insert at this simulated time [s]; default: now.
        #[arg(long, value_name = "S")]
        at: Option<f64>,
    },
    /// Make one motor's sensor read a wrong value for a while (fault injection): the published state carries
    /// --value in place of the measurement; the plant and the ground truth in the status are unaffected.
    ///
    /// rt-core answers a non-finite state with zero torque and says so; e.g.
    /// `hal-sim sensor-fault --motor 4 --value nan --for 0.05`.
    SensorFault {
        /// Motor index, 0 to 17.
        #[arg(long, value_name = "N")]
        motor: u64,
        #[arg(long, value_enum, default_value = "angle")]
        signal: SignalArg,
        /// The value read instead: a number, nan, inf or -inf.
        #[arg(long, value_name = "X", allow_hyphen_values = true)]
        value: f64,
        /// How long [s of simulated time].
        #[arg(long = "for", default_value_t = 0.01, value_name = "S")]
        duration: f64,
        /// Start at this simulated time [s]; default: now.
        #[arg(long, value_name = "S")]
        at: Option<f64>,
    },
    /// Leave the safe stop (commands must be arriving again).
    Resume,
    /// Print the clock's state as JSON.
    Status,
    /// Stop a running hal-sim.
    Shutdown,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    platform::init_logging("hal-sim");
    match platform::check_cpu().and_then(|()| run(cli)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            log::error!("{message}");
            ExitCode::from(2)
        }
    }
}

fn run(cli: Cli) -> Result<(), String> {
    let instance = Instance::new(&cli.instance).map_err(|e| e.to_string())?;
    let req = match cli.command {
        Command::Run {
            plant,
            rate_hz,
            clock,
            pace,
            wait_for_recorder,
            stop_after,
            max_misses,
            sum_speed,
            damping,
            duration,
            priority,
            cpu,
            mlock,
            let_cpus_idle,
            allow_degraded,
            step_ahead_at,
        } => {
            let params = match plant {
                Some(p) => PlantParams::load(&p).map_err(|e| e.to_string())?,
                None => PlantParams::paper(),
            };
            if let Some(d) = duration
                && !(d.is_finite() && d > 0.0)
            {
                return Err(format!("--duration {d}: must be finite and > 0"));
            }
            if !sum_speed.is_finite() {
                return Err(format!("--sum-speed {sum_speed}: must be finite"));
            }
            if clock == ClockArg::Realtime && (pace.is_some() || wait_for_recorder) {
                return Err("--pace and --wait-for-recorder are for --clock lockstep".into());
            }
            if let Some(w) = step_ahead_at {
                if clock == ClockArg::Lockstep {
                    return Err("--step-ahead-at is for --clock realtime (lockstep steps when the command comes)".into());
                }
                match priority {
                    Some(p) if w < p => {}
                    Some(p) => {
                        return Err(format!(
                            "--step-ahead-at {w}: must be below hal-sim's --priority {p} (and rt-core's above it)"
                        ));
                    }
                    None => {
                        return Err(
                            "--step-ahead-at needs --priority (hal-sim at SCHED_FIFO)".into()
                        );
                    }
                }
            }
            let stop_after =
                StopAfter::from_options(stop_after, max_misses).map_err(|e| e.to_string())?;
            let integrator = params.integrator;
            platform::terminate_with_parent(None);
            let stop = platform::install_stop_flag();
            let settings = HardwareSettings {
                rate_hz,
                clock: match clock {
                    ClockArg::Realtime => Clock::Realtime,
                    ClockArg::Lockstep => Clock::Lockstep {
                        pace,
                        recorder: wait_for_recorder,
                    },
                },
                stop_after,
                sum_speed,
                damping,
                realtime: RealtimeRequest {
                    priority,
                    cpu,
                    lock_memory: mlock,
                    prefault_stack: 0,
                    hold_cpus_awake: priority.is_some() && !let_cpus_idle,
                },
                allow_degraded,
                duration,
                step_ahead: step_ahead_at,
                ..HardwareSettings::default()
            };
            let on_event = |event: HardwareEvent| match event {
                HardwareEvent::Ready {
                    grant,
                    contract,
                    period_ns,
                } => log::info!(
                    "instance {}, {rate_hz} Hz, {} clock, safe stop after {} without a fresh command; brakes \
                         on until the first command; plant integrated by {integrator}; {}",
                    instance.name(),
                    settings.clock.name(),
                    contract.describe(period_ns),
                    grant.describe()
                ),
                HardwareEvent::Engaged { tick } => {
                    log::info!("first command at tick {tick}: running")
                }
                HardwareEvent::SafeStop {
                    tick,
                    without_ns,
                    misses,
                } => log::warn!(
                    "no fresh command for {:.1} ms ({misses} periods) at tick {tick} (t = {:.4} s): SAFE STOP \
                         (zero torque, damping); `hal-sim resume` when rt-core is back",
                    without_ns as f64 / 1e6,
                    tick as f64 / rate_hz
                ),
                HardwareEvent::Stalled { tick, ns } => log::info!(
                    "hal-sim itself did not run for {:.1} ms at tick {tick} (the host took its CPU): the \
                         simulated world stood still; not a deadline miss",
                    ns as f64 / 1e6
                ),
                HardwareEvent::Waiting { tick, peer } => log::warn!(
                    "lockstep: {peer} has not answered state {tick} for a second; is it running?"
                ),
                HardwareEvent::Resumed { tick } => log::info!("resumed at tick {tick}"),
                HardwareEvent::StepAheadOff { tick, priority } => log::warn!(
                    "the kernel refused SCHED_FIFO {priority} below rt-core at tick {tick}: the plant no \
                     longer steps ahead, and rt-core's answers wait for the step at each tick"
                ),
                HardwareEvent::Request { ok: true, text } => log::info!("{text}"),
                HardwareEvent::Request { ok: false, text } => {
                    log::warn!("request refused: {text}")
                }
            };
            let motors = params.machine.motors();
            let summary = match motors {
                6 => hardware::run::<6>(&instance, params, &settings, stop, on_event),
                MOTORS => hardware::run::<MOTORS>(&instance, params, &settings, stop, on_event),
                72 => hardware::run::<72>(&instance, params, &settings, stop, on_event),
                288 => hardware::run::<288>(&instance, params, &settings, stop, on_event),
                n => {
                    instance.leave();
                    return Err(ipc::unsupported_motors(n));
                }
            };
            instance.leave();
            let summary = summary.map_err(|e| e.to_string())?;
            log::info!(
                "stopped at tick {}: {} deadline misses, {} safe stops, {} simulator stalls ({:.1} ms in all, \
                 longest {:.1} ms: the world stood still, not misses); {} holds for the controller ({:.1} ms: \
                 the world waited for an answer it had had less than half a period for); plant step mean {:.1} µs, \
                 max {:.1} µs, {} ticks stepped ahead of their tick; integrator {integrator}{}",
                summary.ticks,
                summary.misses,
                summary.safe_stops,
                summary.stalls,
                summary.stalled_ns as f64 / 1e6,
                summary.longest_stall_ns as f64 / 1e6,
                summary.holds,
                summary.held_ns as f64 / 1e6,
                summary.work_mean_ns as f64 / 1e3,
                summary.work_max_ns as f64 / 1e3,
                summary.steps_ahead,
                summary.integrator_steps.map_or(String::new(), |s| format!(
                    ": {:.2} steps a period, {} refused, {} forced at the shortest step",
                    s.accepted as f64 / summary.ticks.max(1) as f64,
                    s.rejected,
                    s.forced
                ))
            );
            return Ok(());
        }
        Command::Push {
            arm,
            force,
            direction,
            duration,
            at,
            profile,
        } => {
            let index = arm
                .parse::<usize>()
                .ok()
                .or_else(|| ArmName::parse(&arm))
                .ok_or_else(|| {
                    format!(
                        "--arm {arm:?}: an arm name, A, B, C, …, or a URDF robot's index 0, 1, … (in the order \
                         of the plant's [[robot]] entries)"
                    )
                })?;
            HalRequest {
                arm: index as u64,
                scheduled: at.is_some() as u64,
                at_s: at.unwrap_or(0.0),
                duration_s: duration,
                peak: force,
                direction: [direction[0], direction[1], direction[2]],
                profile: match profile {
                    ProfileArg::RaisedCosine => 0,
                    ProfileArg::Constant => 1,
                },
                ..HalRequest::new(HAL_OP_PUSH)
            }
        }
        Command::ClearPushes => HalRequest::new(HAL_OP_CLEAR_PUSHES),
        Command::InsertObject { release, at } => HalRequest {
            scheduled: at.is_some() as u64,
            at_s: at.unwrap_or(0.0),
            release_s: release,
            ..HalRequest::new(HAL_OP_INSERT)
        },
        Command::SensorFault {
            motor,
            signal,
            value,
            duration,
            at,
        } => HalRequest {
            motor,
            signal: match signal {
                SignalArg::Angle => SIGNAL_ANGLE,
                SignalArg::Speed => SIGNAL_SPEED,
            },
            value,
            duration_s: duration,
            scheduled: at.is_some() as u64,
            at_s: at.unwrap_or(0.0),
            ..HalRequest::new(HAL_OP_SENSOR_FAULT)
        },
        Command::Resume => HalRequest::new(HAL_OP_RESUME),
        Command::Status => HalRequest::new(HAL_OP_STATUS),
        Command::Shutdown => HalRequest::new(HAL_OP_SHUTDOWN),
    };
    let reply = send(&instance, req)?;
    println!("{}", reply);
    Ok(())
}

fn send(instance: &Instance, req: HalRequest) -> Result<String, String> {
    let node = instance
        .client_node("hal-sim-cli", "hal-sim")
        .map_err(|e| e.to_string())?;
    let factory = instance.hal_control(&node).map_err(|e| e.to_string())?;
    let reply = ipc::call(instance, &factory, "hal-sim", req, Duration::from_secs(2))
        .map_err(|e| e.to_string())?;
    if reply.ok == 1 {
        Ok(reply.text().to_string())
    } else {
        Err(reply.text().to_string())
    }
}
