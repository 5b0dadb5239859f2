//! The three real processes in lockstep (`rt-launch --clock lockstep`) against the in-process runner: over the same
//! iceoryx2 services they must compute exactly what `--mode in-process` computes. These tests compare exactly —
//! `telemetry.csv` byte for byte, every metric of `summary.json` — and need no retry: in lockstep nothing depends
//! on the host's timing.
//!
//! The tests run one at a time (they share two CPUs), each under its own instance, and check that nothing of it is
//! left in shared memory afterwards.

mod common;

use common::Scratch;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

fn scratch(name: &str) -> Scratch {
    Scratch::new(&format!("fbc-ls-{}-{name}", std::process::id()))
}

fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

/// `rt-launch ARGS --out OUT`, which must succeed (its output shown if not); returns the summary.
fn launch_ok(args: &[&str], out: &Path) -> serde_json::Value {
    let o = Command::new(env!("CARGO_BIN_EXE_rt-launch"))
        .args(args)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "rt-launch {}: {}\n{}",
        args.join(" "),
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    summary(out)
}

/// The keys of `summary.json` that say how a run ran rather than what it computed.
/// What differs between the two runs by how they ran, not what they computed: the timings included.
const HOW_IT_RAN: [&str; 8] = [
    "mode",
    "wall_s",
    "running_s",
    "deadline_misses",
    "lockstep",
    "realtime",
    "plan_build_us",
    "cycle_compute_us",
];

/// Runs `extra` in process and in lockstep at the default rate and checks that both computed the same: the
/// recording byte for byte, and every metric. Returns the lockstep run's summary and folder.
fn lockstep_equals_in_process(tag: &str, extra: &[&str]) -> (serde_json::Value, Scratch) {
    let dir = scratch(tag);
    let instance = format!("t{}-{tag}", std::process::id());
    let ip_dir = dir.join("ip");
    let ls_dir: PathBuf = dir.join("ls");
    let mut args = vec!["--mode", "in-process"];
    args.extend_from_slice(extra);
    let ip = launch_ok(&args, &ip_dir);
    let mut args = vec!["--clock", "lockstep", "--instance", &instance];
    args.extend_from_slice(extra);
    let ls = launch_ok(&args, &ls_dir);
    assert_eq!(ip["mode"], "in-process");
    assert_eq!(ls["mode"], "lockstep");
    // Nothing can miss in lockstep: no deadline figures, and the report says why.
    assert_eq!(ls["deadline_misses"], serde_json::Value::Null);
    assert!(ls.get("realtime").is_none(), "{ls}");
    let report = &ls["lockstep"];
    assert!(
        report["deadline_figures"]
            .as_str()
            .unwrap()
            .contains("nothing can miss"),
        "{report}"
    );
    assert_eq!(report["plans_refused_by_rt_core"], 0, "{report}");
    assert_eq!(report["rt_core_heap_allocs"], 0, "{report}");
    assert_eq!(report["leftover_files"], serde_json::json!([]), "{report}");
    let (a, b) = (ip.as_object().unwrap(), ls.as_object().unwrap());
    for (k, v) in a {
        if !HOW_IT_RAN.contains(&k.as_str()) {
            assert_eq!(Some(v), b.get(k), "summary.json: {k} differs");
        }
    }
    for k in b.keys() {
        assert!(
            a.contains_key(k) || HOW_IT_RAN.contains(&k.as_str()),
            "summary.json: {k} only in lockstep"
        );
    }
    let (x, y) = (
        std::fs::read(ip_dir.join("telemetry.csv")).unwrap(),
        std::fs::read(ls_dir.join("telemetry.csv")).unwrap(),
    );
    assert!(x.len() > 1_000_000, "{} bytes", x.len());
    if x != y {
        let (xs, ys) = (String::from_utf8_lossy(&x), String::from_utf8_lossy(&y));
        let first = xs
            .lines()
            .zip(ys.lines())
            .position(|(p, q)| p != q)
            .unwrap_or(0);
        panic!(
            "telemetry.csv differs from line {} on:\nin-process {}\nlockstep   {}",
            first + 1,
            xs.lines().nth(first).unwrap_or(""),
            ys.lines().nth(first).unwrap_or("")
        );
    }
    (ls, dir)
}

/// The paper's experiment at 10 kHz: lockstep is the in-process run, and every claim holds in both.
#[test]
fn lockstep_computes_exactly_what_the_in_process_runner_computes() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let (ls, dir) = lockstep_equals_in_process("paper", &[]);
    assert_eq!(ls["ticks"], 130_000);
    assert_eq!(ls["rank_min"], 18);
    let claims = ls["claims"].as_array().unwrap();
    assert_eq!(claims.len(), 17, "{claims:?}");
    for c in claims {
        assert_eq!(c["pass"], true, "{c}");
    }
    for f in [
        "telemetry.mcap",
        "fig_d_modes.png",
        "fig_grasp_force.png",
        "logs/rt-core.log",
    ] {
        assert!(dir.join("ls").join(f).is_file(), "{f}");
    }
}

/// The shipped limits scenario with the paper's role, which it drives through every limit (docs/results.md): the
/// supervisor daemon substitutes and releases the same limits for the same functions, at the same ticks, with the
/// same coefficients and conditions, as the in-process run, and rt-core runs the substituted plans (their limit
/// masks are in the recording, which is identical).
#[test]
fn lockstep_substitutes_and_releases_exactly_as_in_process() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let scenario = root.join("scenarios/limits.toml");
    let role = root.join("roles/paper.toml");
    let (ls, _dir) = lockstep_equals_in_process(
        "limits",
        &[
            "--scenario",
            scenario.to_str().unwrap(),
            "--role",
            role.to_str().unwrap(),
        ],
    );
    let events = ls["exceptions"].as_array().unwrap();
    assert_eq!(events.len(), 10, "{events:?}");
    for e in events {
        assert_eq!(e["rank_after"], 18, "{e}");
        assert!(e["plan_version"].as_u64().unwrap() > 0, "{e}");
    }
    assert_eq!(ls["exception_latency"]["engagements"], 5, "{ls}");
}

/// The bilateral system (two arms from URDF, 6 motors, docs/robots.md): the processes built for six motors in
/// lockstep compute its in-process run exactly, hands and wall included, and its claims hold.
#[test]
fn the_bilateral_system_in_lockstep_is_its_in_process_run() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let [role, plant, scenario] = [
        "roles/bilateral.toml",
        "plants/bilateral.toml",
        "scenarios/bilateral.toml",
    ]
    .map(|f| root.join(f).display().to_string());
    let (ls, dir) = lockstep_equals_in_process(
        "bilateral",
        &["--role", &role, "--plant", &plant, "--scenario", &scenario],
    );
    assert_eq!(ls["rank_min"], 6);
    let claims = ls["claims"].as_array().unwrap();
    assert_eq!(claims.len(), 4, "{claims:?}");
    assert!(claims.iter().all(|c| c["pass"] == true), "{claims:?}");
    assert!(dir.join("ls").join("fig_bilateral.png").is_file());
}

/// `--pace 1` holds lockstep to real time: a second of simulated time takes at least a second. (Only the lower
/// bound: a host can slow a run down, never speed it up.)
#[test]
fn lockstep_at_pace_1_takes_real_time() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = scratch("pace");
    let instance = format!("t{}-pace", std::process::id());
    let t0 = std::time::Instant::now();
    let s = launch_ok(
        &[
            "--clock",
            "lockstep",
            "--pace",
            "1",
            "--duration",
            "1.5",
            "--instance",
            &instance,
        ],
        &dir,
    );
    let wall = t0.elapsed().as_secs_f64();
    assert_eq!(s["ticks"], 15_000);
    assert_eq!(s["lockstep"]["pace"], 1.0);
    assert!(
        s["wall_s"].as_f64().unwrap() >= 1.5 && wall >= 1.5,
        "{wall} s"
    );
    // The run's own span, on hal-sim's stamps: about the paced 1.5 s, and no more than the whole run's wall time.
    // Not at least 1.5 s: the pace is held from hal-sim's start, so ticks that start-up delayed (the first command)
    // are caught up at full speed, and the span from the first tick is shorter by that delay (1.4895 s seen).
    let running = s["running_s"].as_f64().unwrap();
    assert!(
        running >= 1.4 && running <= s["wall_s"].as_f64().unwrap(),
        "running {running} s, wall {} s",
        s["wall_s"]
    );
}

/// Options that do not fit the clock are refused with one line and exit 2, and nothing starts.
#[test]
fn lockstep_options_that_do_not_fit_are_refused() {
    let dir = scratch("badopts");
    for (args, needle) in [
        (vec!["--pace", "2"], "--pace is for --clock lockstep"),
        (
            vec!["--clock", "lockstep", "--pace", "0"],
            "--pace 0: must be finite and > 0",
        ),
        (
            vec!["--clock", "lockstep", "--max-misses", "20"],
            "do not apply to --clock lockstep",
        ),
        (
            vec!["--mode", "in-process", "--clock", "lockstep"],
            "are for --mode realtime",
        ),
        (
            vec!["--stop-after", "0.02", "--max-misses", "20"],
            "cannot be used with",
        ),
        (
            vec!["--stop-after", "0"],
            "--stop-after 0 s: must be finite",
        ),
        (
            vec!["--max-misses", "0"],
            "--max-misses 0: must be at least 1",
        ),
    ] {
        let o = Command::new(env!("CARGO_BIN_EXE_rt-launch"))
            .args(&args)
            .arg("--out")
            .arg(dir.join("o"))
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
        assert!(
            !dir.join("o").exists(),
            "{args:?}: a refused run made its folder"
        );
    }
}
