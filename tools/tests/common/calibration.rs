//! What the calibration tests check of an identification (docs/calibration.md, "Accuracy").

use serde_json::Value;

/// The true values of a plant.
pub struct Truth {
    pub inertia: f64,
    pub coulomb: f64,
    pub viscous: f64,
    pub link1: f64,
    pub link2: f64,
    pub tip: f64,
    pub yaw: f64,
}

impl Truth {
    /// `plants/mismatch-30.toml`: every value of the paper's plant 30 % higher.
    pub fn mismatch_30() -> Truth {
        Truth {
            inertia: 2.6e-5,
            coulomb: 2.6e-3,
            viscous: 1.3e-5,
            link1: 0.39,
            link2: 0.26,
            tip: 0.065,
            yaw: 1.3e-3,
        }
    }
}

pub fn estimates(report: &Value) -> Vec<Value> {
    report["fit"]["parameters"].as_array().unwrap().clone()
}

pub fn relative(e: &Value, truth: f64) -> f64 {
    (e["identified"].as_f64().unwrap() - truth).abs() / truth
}

/// The accuracy on `report` (an `identification.json`): every motor's J within 2 %, Coulomb friction
/// within 10 %, viscous within 25 %; each identified mass within 5 % and at least three of the four identified (one
/// left at its nominal value exactly); both gravity combinations identified and within 5 %. Returns the worst
/// relative errors of J, F_c and B.
pub fn check_accuracy(report: &Value, truth: &Truth, label: &str) -> [f64; 3] {
    let mut worst = [0.0f64; 3];
    for e in estimates(report) {
        let (family, want) = match e["parameter"]["kind"].as_str().unwrap() {
            "inertia" => (0, truth.inertia),
            "coulomb" => (1, truth.coulomb),
            "viscous" => (2, truth.viscous),
            _ => continue,
        };
        assert_eq!(e["status"], "identified", "{label}: {e}");
        worst[family] = worst[family].max(relative(&e, want));
    }
    assert!(
        worst[0] <= 0.02 && worst[1] <= 0.10 && worst[2] <= 0.25,
        "{label}: worst relative errors J {:.4}, F_c {:.4}, B {:.4}",
        worst[0],
        worst[1],
        worst[2]
    );
    let mut identified_masses = 0;
    for e in estimates(report) {
        if e["parameter"]["kind"] != "mass" {
            continue;
        }
        let want = match e["parameter"]["mass"].as_str().unwrap() {
            "link1" => truth.link1,
            "link2" => truth.link2,
            "tip" => truth.tip,
            _ => truth.yaw,
        };
        match e["status"].as_str().unwrap() {
            "identified" => {
                identified_masses += 1;
                assert!(
                    relative(&e, want) <= 0.05,
                    "{label}: {} {} against {want}",
                    e["name"],
                    e["identified"]
                );
            }
            // left at its nominal value, never fitted to noise
            _ => assert_eq!(e["identified"], e["nominal"], "{label}: {e}"),
        }
    }
    assert!(
        identified_masses >= 3,
        "{label}: only {identified_masses} masses identified"
    );
    // what gravity depends on, always within 5 %
    for c in report["fit"]["combinations"].as_array().unwrap() {
        let want = match c["name"].as_str().unwrap() {
            "upper_arm_mass" => truth.link1 / 2.0 + truth.link2 + truth.tip,
            _ => truth.link2 / 2.0 + truth.tip,
        };
        assert_eq!(c["identifiable"], true, "{label}: {c}");
        assert!(relative(c, want) <= 0.05, "{label}: {c} against {want}");
    }
    worst
}
