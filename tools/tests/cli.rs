//! `rt-launch` as a user runs it: the outputs it promises, and one clear line for every bad argument.

mod common;
use common::Scratch;
use std::process::Command;

fn rt_launch() -> Command {
    Command::new(env!("CARGO_BIN_EXE_rt-launch"))
}

fn scratch(name: &str) -> Scratch {
    Scratch::new(&format!("fbc-cli-{}-{name}", std::process::id()))
}

#[test]
fn writes_summary_recordings_and_figures() {
    let out = scratch("run");
    let status = rt_launch()
        .args(["--mode", "in-process", "--duration", "1.5", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        status.status.success(),
        "{}",
        String::from_utf8_lossy(&status.stderr)
    );
    let stdout = String::from_utf8_lossy(&status.stdout);
    assert!(stdout.contains("summary.json"), "{stdout}");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["mode"], "in-process");
    assert_eq!(summary["ticks"], 15_000);
    assert_eq!(summary["rank_min"], 18);
    assert_eq!(summary["steps"][0]["step"], 1);
    assert!(summary["steps"][0]["ccr"].is_number());
    for f in ["fig_d_modes.png", "fig_z_modes.png", "fig_grasp_force.png"] {
        let bytes = std::fs::read(out.join(f)).unwrap();
        assert_eq!(&bytes[1..4], b"PNG", "{f}");
    }
    let csv = std::fs::read_to_string(out.join("telemetry.csv")).unwrap();
    assert!(csv.starts_with("t_s,step,plan_version,x_d1,f_d1"));
    assert_eq!(csv.lines().count(), 1 + 1500);
    // the MCAP file reads back: both topics, one message per recorded instant, JSON that parses
    let mcap = std::fs::read(out.join("telemetry.mcap")).unwrap();
    let mut topics = std::collections::BTreeMap::<String, usize>::new();
    for m in mcap::MessageStream::new(&mcap).unwrap() {
        let m = m.unwrap();
        let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        assert!(v["t"].is_number());
        *topics.entry(m.channel.topic.clone()).or_default() += 1;
    }
    assert_eq!(topics.get("/fbc/functions"), Some(&1500));
    assert_eq!(topics.get("/fbc/motors"), Some(&1500));
}

#[test]
fn bad_arguments_and_files_get_one_line_and_exit_2() {
    let dir = scratch("bad");
    let bad_plant = dir.join("plant.toml");
    std::fs::write(&bad_plant, "[motors]\ninertia = -1.0\n").unwrap();
    let bad_scenario = dir.join("scenario.toml");
    std::fs::write(
        &bad_scenario,
        "duration = 2.0\n[[step]]\nt = 1.0\nstep = 7\n",
    )
    .unwrap();
    for (args, needle) in [
        (
            vec!["--plant".to_string(), bad_plant.display().to_string()],
            "motors.inertia",
        ),
        (
            vec!["--scenario".to_string(), bad_scenario.display().to_string()],
            "has no step 7",
        ),
        (
            vec!["--role".to_string(), "/nonexistent/role.toml".to_string()],
            "cannot read",
        ),
        (vec!["--rate-hz".to_string(), "5".to_string()], "rate 5 Hz"),
        (vec!["--duration=-1".to_string()], "duration"),
    ] {
        for mode in ["in-process", "realtime"] {
            let o = rt_launch()
                .args(["--mode", mode])
                .args(&args)
                .arg("--out")
                .arg(dir.join("o"))
                .output()
                .unwrap();
            let err = String::from_utf8_lossy(&o.stderr);
            assert_eq!(o.status.code(), Some(2), "{mode} {args:?}: {err}");
            assert!(err.contains(needle), "{mode} {args:?}: {err}");
            assert_eq!(
                err.trim_end().lines().count(),
                1,
                "{mode} {args:?}: one line, got {err}"
            );
            assert!(!err.contains("panicked"), "{err}");
            // refused before anything started: no logs, no processes
            assert!(!dir.join("o").join("logs").exists(), "{mode} {args:?}");
        }
    }
    let o = rt_launch().arg("--mode").arg("warp").output().unwrap();
    assert_eq!(o.status.code(), Some(2));
}

/// `rt-jitter`: bad arguments and a missing instance get one clear line, exit 2, and start nothing.
#[test]
fn rt_jitter_refuses_bad_arguments() {
    let jitter = || Command::new(env!("CARGO_BIN_EXE_rt-jitter"));
    for (args, needle) in [
        (vec!["run"], "--duration"),
        (vec!["run", "--duration", "0"], "--duration 0: must be > 0"),
        (vec!["run", "--duration", "nan"], "must be > 0"),
        (
            vec!["run", "--duration", "1", "--rate-hz", "5"],
            "--rate-hz 5: must be 100 to 100000",
        ),
        (
            vec!["run", "--duration", "1", "--wait", "nap"],
            "invalid value 'nap'",
        ),
        (
            vec!["run", "--duration", "1", "--cpus", "7"],
            "write two CPU numbers",
        ),
        (
            vec!["run", "--duration", "1", "--cpus", "0,99"],
            "this machine has CPUs 0 to",
        ),
        (
            vec!["run", "--duration", "1", "--priority", "99"],
            "must be 1 to 94",
        ),
        (
            vec!["soak", "--duration", "1", "--step-every", "0"],
            "--step-every 0: must be 0.1 to 600 s",
        ),
        (
            vec!["soak", "--duration", "1", "--max-misses", "0"],
            "--max-misses 0: must be at least 1",
        ),
        (vec!["soak", "--duration", "0"], "must be > 0"),
        (
            vec!["baseline", "--duration", "1", "--priority", "0"],
            "priorities are 1 to 99",
        ),
        (
            vec!["baseline", "--duration", "1", "--cpu", "99"],
            "this machine has CPUs 0 to",
        ),
        (
            vec![
                "attach",
                "--instance",
                "no-such-instance-x",
                "--duration",
                "1",
            ],
            "no running hal-sim",
        ),
        (
            vec!["attach", "--instance", "bad name!", "--duration", "1"],
            "instance",
        ),
        (vec!["fly"], "unrecognized subcommand"),
    ] {
        let o = jitter().args(&args).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
    let o = jitter().arg("--help").output().unwrap();
    let help = String::from_utf8_lossy(&o.stdout);
    for sub in ["attach", "baseline", "run", "suite"] {
        assert!(help.contains(sub), "{help}");
    }
}
