//! Calibration (docs/calibration.md) end to end, through the binaries a user runs: `rt-launch identify` on plants
//! this test generates (unlike the role's model, with noisy speed sensors and a finite encoder), the accuracy of
//! what it finds, the paper's claims on each plant with the calibrated role, `supervisor identify` fitting the
//! same recording offline, the same excitation on the real processes in lockstep, and an excitation that cannot
//! separate the masses.
//!
//! All of it runs on the simulated clock (in process, or the processes in lockstep), so nothing here depends on the
//! host's timing. The real-time identification is in the wall-clock group (`wall_clock.rs`).

mod common;

use common::Scratch;
use common::calibration::{Truth, check_accuracy, estimates, relative};
use serde_json::Value;
use std::path::Path;
use std::process::{Command, Output};

fn scratch(name: &str) -> Scratch {
    Scratch::new(&format!("fbc-id-{}-{name}", std::process::id()))
}

/// The supervisor's binary, beside the launcher's (`cargo test --workspace` builds both).
fn supervisor_bin() -> String {
    let p = Path::new(env!("CARGO_BIN_EXE_rt-launch"))
        .parent()
        .unwrap()
        .join("supervisor");
    assert!(
        p.is_file(),
        "{} is missing: run the tests with `cargo test --workspace`, which builds every binary",
        p.display()
    );
    p.to_str().unwrap().to_string()
}

fn run(bin: &str, args: &[&str]) -> Output {
    Command::new(bin).args(args).output().unwrap()
}

fn ok(bin: &str, args: &[&str]) -> String {
    let o = run(bin, args);
    assert!(
        o.status.success(),
        "{bin} {}: {}\n{}",
        args.join(" "),
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// `supervisor identify --recording RECORDING --out OUT`.
fn fit(sup: &str, recording: &Path, out: &Path) -> Output {
    run(
        sup,
        &[
            "identify",
            "--recording",
            recording.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
    )
}

fn json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// A deterministic stream in [0, 1) (SplitMix64), so the plants are the same on every run.
struct Draw(u64);

impl Draw {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }

    fn within(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next()
    }
}

/// A plant unlike the paper's nominal model, within the ranges the calibration is specified for (docs/calibration.md):
/// rotor inertia ×0.8 to ×1.35, friction ×0.6 to ×1.4, link and tip masses ×0.8 to ×1.25 (each its own factor), a
/// 2^20-count encoder and speed noise of 2 mrad/s.
fn generated_plant(draw: &mut Draw, seed: u64) -> (String, Truth) {
    let j = draw.within(0.8, 1.35);
    let f = draw.within(0.6, 1.4);
    let t = Truth {
        inertia: 2e-5 * j,
        coulomb: 2e-3 * f,
        viscous: 1e-5 * f,
        link1: 0.3 * draw.within(0.8, 1.25),
        link2: 0.2 * draw.within(0.8, 1.25),
        tip: 0.05 * draw.within(0.8, 1.25),
        yaw: 1e-3 * draw.within(0.8, 1.25),
    };
    let text = format!(
        "[robot]\nlink1_mass = {}\nlink2_mass = {}\ntip_mass = {}\nyaw_inertia = {}\n\n\
         [motors]\ninertia = {}\ncoulomb = {}\nstribeck = {}\nviscous = {}\n\n\
         [sensors]\nencoder_counts = 1048576\nspeed_noise = 0.002\nseed = {seed}\n",
        t.link1,
        t.link2,
        t.tip,
        t.yaw,
        t.inertia,
        t.coulomb,
        1.5 * t.coulomb,
        t.viscous
    );
    (text, t)
}

#[test]
fn identification_recovers_three_generated_plants_and_the_calibrated_role_meets_every_claim() {
    let launch = env!("CARGO_BIN_EXE_rt-launch");
    let dir = scratch("three");
    let mut draw = Draw(20261223);
    for k in 0..3u64 {
        let (text, truth) = generated_plant(&mut draw, 100 + k);
        let plant = dir.join(format!("plant{k}.toml"));
        std::fs::write(&plant, &text).unwrap();
        let plant = plant.to_str().unwrap();
        let out = dir.join(format!("id{k}"));
        let out_s = out.to_str().unwrap();
        ok(launch, &["identify", "--plant", plant, "--out", out_s]);
        let report = json(&out.join("identification.json"));
        check_accuracy(&report, &truth, &format!("plant {k}\n{text}"));
        assert!(out.join("fig_identification.png").is_file());

        // the paper's experiment on the same plant with the calibrated role: every claim holds
        let role = out.join("role.toml");
        let run_dir = dir.join(format!("run{k}"));
        ok(
            launch,
            &[
                "--mode",
                "in-process",
                "--plant",
                plant,
                "--role",
                role.to_str().unwrap(),
                "--check",
                "--out",
                run_dir.to_str().unwrap(),
            ],
        );
        let summary = json(&run_dir.join("summary.json"));
        let claims = summary["claims"].as_array().unwrap();
        assert!(claims.len() >= 17, "{claims:?}");
        for c in claims {
            assert_eq!(c["pass"], true, "plant {k}, calibrated: {c}");
        }
    }
}

#[test]
fn supervisor_identify_fits_the_recording_offline_to_the_same_role() {
    let launch = env!("CARGO_BIN_EXE_rt-launch");
    let sup = &supervisor_bin();
    let dir = scratch("offline");
    let online = dir.join("online");
    ok(
        launch,
        &[
            "identify",
            "--plant",
            concat!(env!("CARGO_MANIFEST_DIR"), "/../plants/mismatch-30.toml"),
            "--duration",
            "6",
            "--out",
            online.to_str().unwrap(),
        ],
    );
    let recording = online.join("identification.mcap");
    let offline = dir.join("offline");
    let first = fit(sup, &recording, &offline);
    assert!(first.status.success(), "{first:?}");
    let printed = String::from_utf8_lossy(&first.stdout);
    assert!(printed.contains("motors.inertia"), "{printed}");
    // the comments name the recording's file, the same in both; nothing else may differ
    let calibrated = std::fs::read_to_string(offline.join("role.toml")).unwrap();
    assert_eq!(
        std::fs::read_to_string(online.join("role.toml")).unwrap(),
        calibrated
    );
    // a second fit into the same folder is refused, and leaves the first one as it was
    let again = fit(sup, &recording, &offline);
    assert_eq!(again.status.code(), Some(2));
    let err = String::from_utf8_lossy(&again.stderr);
    assert!(err.contains("--overwrite"), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert_eq!(
        std::fs::read_to_string(offline.join("role.toml")).unwrap(),
        calibrated
    );
}

#[test]
fn a_recording_that_is_not_one_is_refused_in_one_line_and_writes_nothing() {
    let sup = &supervisor_bin();
    let dir = scratch("bad");
    let bad = dir.join("bad.mcap");
    std::fs::write(&bad, b"not an mcap file").unwrap();
    let out = dir.join("out");
    for recording in [bad.clone(), dir.join("missing.mcap")] {
        let o = fit(sup, &recording, &out);
        assert_eq!(o.status.code(), Some(2));
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(err.trim().lines().count(), 1, "{err}");
        assert!(err.contains(recording.to_str().unwrap()), "{err}");
        assert!(!err.contains("panicked"), "{err}");
        assert!(!out.exists(), "nothing may be written");
    }
}

#[test]
fn an_excitation_that_does_not_move_the_arms_leaves_the_masses_at_their_nominal_values() {
    // Gravity off and the tips held still: the masses act on no motor, so no data can say what they are. The
    // motors still turn (their speeds are excited), so inertia and friction are still found.
    let launch = env!("CARGO_BIN_EXE_rt-launch");
    let dir = scratch("still");
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
    let role = std::fs::read_to_string(format!("{root}/roles/paper.toml"))
        .unwrap()
        .replace("gravity = 9.81", "gravity = 0.0");
    let role_path = dir.join("role.toml");
    std::fs::write(&role_path, role).unwrap();
    let plant_path = dir.join("plant.toml");
    std::fs::write(
        &plant_path,
        "[robot]\ngravity = 0.0\nlink1_mass = 0.36\n[motors]\ninertia = 2.4e-5\n",
    )
    .unwrap();
    let out = dir.join("id");
    let printed = ok(
        launch,
        &[
            "identify",
            "--role",
            role_path.to_str().unwrap(),
            "--plant",
            plant_path.to_str().unwrap(),
            "--tip-amplitude",
            "0",
            "--azimuth-amplitude",
            "0",
            "--duration",
            "6",
            "--out",
            out.to_str().unwrap(),
        ],
    );
    assert!(printed.contains("not identifiable"), "{printed}");
    let report = json(&out.join("identification.json"));
    for e in estimates(&report) {
        match e["parameter"]["kind"].as_str().unwrap() {
            "mass" => {
                assert_eq!(e["status"], "not_identifiable", "{e}");
                assert_eq!(e["identified"], e["nominal"], "{e}");
            }
            "inertia" => {
                assert_eq!(e["status"], "identified", "{e}");
                assert!(relative(&e, 2.4e-5) <= 0.02, "{e}");
            }
            _ => {}
        }
    }
    let calibrated = std::fs::read_to_string(out.join("role.toml")).unwrap();
    assert!(
        calibrated.contains("# identified: not identifiable"),
        "{calibrated}"
    );
    assert!(calibrated.contains("link1_mass = 0.3"), "{calibrated}");
}

#[test]
fn the_processes_in_lockstep_record_and_identify_exactly_what_the_in_process_run_does() {
    let launch = env!("CARGO_BIN_EXE_rt-launch");
    let dir = scratch("lockstep");
    let plant = concat!(env!("CARGO_MANIFEST_DIR"), "/../plants/mismatch-30.toml");
    let (a, b) = (dir.join("in-process"), dir.join("lockstep"));
    let common = ["identify", "--plant", plant, "--duration", "3"];
    let mut args = common.to_vec();
    args.extend(["--out", a.to_str().unwrap()]);
    ok(launch, &args);
    let mut args = common.to_vec();
    args.extend([
        "--mode",
        "realtime",
        "--clock",
        "lockstep",
        "--out",
        b.to_str().unwrap(),
    ]);
    let printed = ok(launch, &args);
    assert!(printed.contains("none late"), "{printed}");
    let (ra, rb) = (
        json(&a.join("identification.json")),
        json(&b.join("identification.json")),
    );
    assert_eq!(ra["mode"], "in-process");
    assert_eq!(rb["mode"], "lockstep");
    // every figure of the fit, to the last bit
    assert_eq!(ra["fit"], rb["fit"]);
    assert_eq!(ra["rfob_inertia_scale"], rb["rfob_inertia_scale"]);
    let role = |d: &Path| std::fs::read_to_string(d.join("role.toml")).unwrap();
    assert_eq!(
        role(&a),
        role(&b).replace("(lockstep, ", "(in-process, "),
        "the calibrated roles differ beyond the mode their comments name"
    );
}
