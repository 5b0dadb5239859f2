//! Exception handling end to end (docs/control.md §5, §6.9), in-process with the real plant, kernel and supervisor: the shipped
//! limits scenario, the paper's rule against the rank-safe rule in the soft loop, release restoring the function set.

use fbc_contract::Law;
use fbc_tests::{M, state_with_elbow};
use fbc_tools::in_process::{Record, RunOutput, RunSettings, run};
use fbc_tools::scenario::Scenario;
use hal_sim::params::PlantParams;
use std::sync::OnceLock;
use supervisor::exceptions::{EventKind, ExceptionEvent};
use supervisor::plan::PlanBuilder;
use supervisor::role::{PAPER_ROLE_TOML, Role};
use supervisor::soft_loop::{RefreshOutcome, SoftLoop};

const LIMITS_SCENARIO: &str = include_str!("../../scenarios/limits.toml");

/// The whole of `scenario`, in-process, with the paper's role and plant.
fn run_scenario(scenario: &Scenario) -> RunOutput {
    run::<M>(
        Role::paper(),
        PlantParams::paper(),
        scenario,
        &RunSettings::default(),
        scenario.duration,
        |_| {},
    )
    .unwrap()
}

fn limits_run() -> &'static RunOutput {
    static RUN: OnceLock<RunOutput> = OnceLock::new();
    RUN.get_or_init(|| {
        run_scenario(&Scenario::from_toml(LIMITS_SCENARIO, "scenarios/limits.toml").unwrap())
    })
}

/// The limits scenario with factored plans (docs/plans.md), forced at 18 motors, where the default is dense: the
/// soft loop's factored substitutions and releases.
fn factored_limits_run() -> &'static RunOutput {
    static RUN: OnceLock<RunOutput> = OnceLock::new();
    RUN.get_or_init(|| {
        let scenario = Scenario::from_toml(LIMITS_SCENARIO, "scenarios/limits.toml").unwrap();
        let settings = RunSettings {
            form: supervisor::plan::FormChoice::Factored,
            ..RunSettings::default()
        };
        run::<M>(
            Role::paper(),
            PlantParams::paper(),
            &scenario,
            &settings,
            scenario.duration,
            |_| {},
        )
        .unwrap()
    })
}

/// The factored plans' substitutions do what the dense plans' do in the limits scenario: every elbow engages once
/// and is released once, displacing the same functions, the elbows stay at their bound, and the speed limit
/// engages; no plan is refused and every plan is factored.
#[test]
fn factored_plans_substitute_and_release_as_dense_plans_do() {
    let (dense, factored) = (limits_run(), factored_limits_run());
    assert_eq!(factored.plan_forms, vec!["factored".to_string()]);
    assert_eq!(dense.plan_forms, vec!["dense".to_string()]);
    assert_eq!(factored.plans.refusals, 0);
    assert_eq!(factored.plans.plans_refused, 0);
    let displaced = |out: &RunOutput, l: &str| -> Vec<(EventKind, Option<String>)> {
        events(out, l)
            .into_iter()
            .map(|e| (e.kind, e.displaced.clone()))
            .collect()
    };
    let mut d: Vec<_> = ["elbow-A", "elbow-B", "elbow-C"]
        .iter()
        .flat_map(|l| displaced(dense, l))
        .collect();
    let mut f: Vec<_> = ["elbow-A", "elbow-B", "elbow-C"]
        .iter()
        .flat_map(|l| displaced(factored, l))
        .collect();
    for l in ["elbow-A", "elbow-B", "elbow-C"] {
        let e = events(factored, l);
        assert_eq!(e.len(), 2, "{l}: {e:?}");
        assert_eq!(e[0].kind, EventKind::Substituted);
        assert_eq!(e[1].kind, EventKind::Released);
    }
    d.sort_by(|a, b| format!("{a:?}").cmp(&format!("{b:?}")));
    f.sort_by(|a, b| format!("{a:?}").cmp(&format!("{b:?}")));
    assert_eq!(d, f, "the same functions displaced and restored");
    let l = limit_index("elbow-A");
    let worst = factored
        .records
        .iter()
        .map(|r| r.limits[l])
        .fold(f64::NEG_INFINITY, f64::max);
    let dense_worst = dense
        .records
        .iter()
        .map(|r| r.limits[l])
        .fold(f64::NEG_INFINITY, f64::max);
    assert!(
        (worst - dense_worst).abs() < 2e-3,
        "elbow A peaks at {worst} factored, {dense_worst} dense"
    );
}

fn events<'a>(out: &'a RunOutput, limit: &str) -> Vec<&'a ExceptionEvent> {
    out.exceptions.iter().filter(|e| e.limit == limit).collect()
}

fn limit_index(name: &str) -> usize {
    Role::paper().limit(name).unwrap().0
}

fn values<'a>(out: &'a RunOutput, limit: &str, t0: f64, t1: f64) -> Vec<(f64, &'a Record)> {
    let l = limit_index(limit);
    out.records
        .iter()
        .filter(|r| r.t >= t0 && r.t < t1)
        .map(|r| (r.limits[l], r))
        .collect()
}

/// §6.9: closing the grasp in Step 1 with no object stops every elbow at its limit (small overshoot), rank 18
/// throughout, and the rank-safe rule displaces dA − dC, dA − dB and the grasping mode, in that order. Which elbow
/// takes which is a race between three arms at a symmetric pose; the order of the functions is not.
#[test]
fn closing_the_grasp_without_an_object_stops_the_elbows_at_their_limit() {
    let out = limits_run();
    assert_eq!(out.plans.rank_min, 18, "rank 18 in every plan");
    assert_eq!(out.plans.refusals, 0);
    let mut engaged: Vec<(u64, usize, String)> = ["elbow-A", "elbow-B", "elbow-C"]
        .iter()
        .map(|l| {
            let e = events(out, l);
            assert_eq!(e.len(), 2, "{l}: one substitution and one release: {e:?}");
            assert_eq!(e[0].kind, EventKind::Substituted);
            assert_eq!(e[1].kind, EventKind::Released);
            assert_eq!(e[0].rank_after, 18);
            assert!(e[0].update_error.unwrap() < 1e-9, "{:?}", e[0].update_error);
            assert!(e[0].t > 1.2 && e[0].t < 3.0, "during the push: {}", e[0].t);
            // the order they engaged in: by tick, and within a tick the order the soft loop took them
            let order = out
                .exceptions
                .iter()
                .position(|x| std::ptr::eq(x, e[0]))
                .unwrap();
            (e[0].tick, order, e[0].displaced.clone().unwrap())
        })
        .collect();
    engaged.sort();
    let displaced: Vec<&str> = engaged.iter().map(|(_, _, d)| d.as_str()).collect();
    assert_eq!(displaced, ["d3", "d2", "d1"], "{engaged:?}");
    for l in ["elbow-A", "elbow-B", "elbow-C"] {
        let q = values(out, l, 1.0, 3.3);
        let peak = q.iter().map(|v| v.0).fold(f64::NEG_INFINITY, f64::max);
        // bound −0.6 rad. The limit engages once the joint's stopping point reaches the bound, so the law brakes
        // it there: the overshoot is what the torque the other functions take costs (1.6 mrad at most here).
        assert!(peak > -0.62 && peak < -0.6 + 0.005, "{l}: peak q3 {peak}");
        // while engaged, the law holds the joint a hysteresis (0.02) inside the bound
        let e = events(out, l);
        let held: Vec<f64> = q
            .iter()
            .filter(|(_, r)| r.t > e[0].t + 0.3 && r.t < e[1].t)
            .map(|v| v.0)
            .collect();
        assert!(!held.is_empty());
        for v in held {
            assert!((v - (-0.62)).abs() < 0.004, "{l}: held at {v}");
        }
    }
}

/// A short sharp push speeds motor A5 past its 165 rad/s limit: its speed limit displaces its own sum motor's VC
/// (s3, c = 1/2, docs/control.md §5 case (d)) and holds the motor at the limit; then the VC returns.
#[test]
fn a_speed_limit_on_one_motor_engages_and_holds_its_speed() {
    let out = limits_run();
    let e = events(out, "speed-A5");
    assert_eq!(e.len(), 2, "{e:?}");
    assert_eq!(e[0].kind, EventKind::Substituted);
    assert_eq!(e[0].displaced.as_deref(), Some("s3"));
    assert!((e[0].coefficient.unwrap() - 0.5).abs() < 1e-9);
    assert_eq!(e[1].kind, EventKind::Released);
    let w = values(out, "speed-A5", 3.3, 4.0);
    let peak = w.iter().map(|v| v.0).fold(0.0f64, f64::max);
    assert!(peak > 165.0 && peak < 168.0, "peak {peak}");
    // held between the hold (160) and the bound once the law has taken over
    let held: Vec<f64> = w
        .iter()
        .filter(|(_, r)| r.t > e[0].t + 0.02 && r.t < e[1].t)
        .map(|v| v.0)
        .collect();
    assert!(held.len() >= 20, "{} samples", held.len());
    for v in &held {
        assert!((155.0..=165.0).contains(v), "held at {v}");
    }
    // and without the speed limit the same push drives the motor far past it
    let mut role = Role::paper();
    role.limits.retain(|l| l.name != "speed-A5");
    let scenario = Scenario::from_toml(LIMITS_SCENARIO, "limits").unwrap();
    let free = run::<M>(
        role,
        PlantParams::paper(),
        &scenario,
        &RunSettings::default(),
        4.0,
        |_| {},
    )
    .unwrap();
    let free_peak = free
        .records
        .iter()
        .filter(|r| r.t > 3.3)
        .map(|r| r.omega[4])
        .fold(0.0f64, f64::max);
    assert!(free_peak > 175.0, "without the limit: {free_peak}");
}

/// A push up on A's tip in Step 4 (the up-down mode spring-coupled) reaches the tip-height limit: it displaces
/// the up-down mode z1 (docs/control.md §5 case (b): c = 1/3) and holds the tip, until the push ends.
#[test]
fn a_tip_height_limit_holds_the_tip_and_releases_after_the_push() {
    let out = limits_run();
    let e = events(out, "tip-A-height");
    assert_eq!(e.len(), 2, "{e:?}");
    assert_eq!(e[0].displaced.as_deref(), Some("z1"));
    assert!((e[0].coefficient.unwrap() - 1.0 / 3.0).abs() < 1e-9);
    assert!(
        e[1].t > 6.8,
        "released after the push ends (6.8 s): {}",
        e[1].t
    );
    let z = values(out, "tip-A-height", 5.2, 8.0);
    let peak = z.iter().map(|v| v.0).fold(f64::NEG_INFINITY, f64::max);
    assert!(peak < 0.12 + 0.0005, "peak {peak}");
    // every limit was released by the end: the plan runs the original functions again
    assert_eq!(out.records.last().unwrap().active_limits, 0);
}

/// The latency target of the issue, in-process: a crossing is acted on at the next soft-loop period.
#[test]
fn a_crossing_is_acted_on_within_one_soft_loop_period_in_process() {
    let out = limits_run();
    assert_eq!(
        out.limit_latency_ticks.len(),
        5,
        "{:?}",
        out.limit_latency_ticks
    );
    for &k in &out.limit_latency_ticks {
        assert!(k <= 10, "{k} ticks");
    }
}

fn role_with_rule(rule: &str) -> Role {
    let text = PAPER_ROLE_TOML.replace("rule = \"rank-safe\"", &format!("rule = \"{rule}\""));
    Role::from_toml(&text, "test").unwrap()
}

/// A soft loop in Step 1 with `rule`, started at the nominal pose.
fn soft_loop_at_rest(rule: &str) -> SoftLoop<M> {
    SoftLoop::<M>::start(
        PlanBuilder::new(role_with_rule(rule), 1e-4).unwrap(),
        1,
        &state_with_elbow(-0.902_053_623_592_524_7),
        0.0,
    )
    .unwrap()
}

/// The paper's rule in the soft loop, at the symmetric pose (the paper's flagship case): it would displace z1,
/// which leaves fT_r with rank 17. fbc refuses that substitution and publishes nothing; the rank-safe rule
/// displaces d3 and keeps rank 18.
#[test]
fn paper_rule_substitution_is_refused_and_never_published() {
    let mut s = soft_loop_at_rest("paper");
    let version = s.plan().header.version;
    // joint 3 of arm A past its bound, everything else at the symmetric pose
    let crossed = state_with_elbow(-0.59);
    let outcome = s.refresh(&crossed, &[0.0; M], 0.01).unwrap();
    let e = s.events().last().expect("an event").clone();
    assert_eq!(e.kind, EventKind::Refused, "{e:?}");
    assert_eq!(e.displaced.as_deref(), Some("z1"), "the paper's pick");
    assert!(e.reason.unwrap().contains("singular"));
    assert_eq!(outcome, RefreshOutcome::Rebuilt, "no substitution plan");
    assert_eq!(s.plan().header.active_limits, 0);
    assert!(s.plan().header.version > version);
    assert_eq!(s.stats().refusals, 1);
    // recorded once, not every period
    s.refresh(&crossed, &[0.0; M], 0.011).unwrap();
    assert_eq!(s.stats().refusals, 1);

    let mut s = soft_loop_at_rest("rank-safe");
    assert_eq!(
        s.refresh(&crossed, &[0.0; M], 0.01).unwrap(),
        RefreshOutcome::Exception
    );
    let e = s.events().last().unwrap().clone();
    assert_eq!(
        (e.kind, e.displaced.as_deref()),
        (EventKind::Substituted, Some("d3"))
    );
    s.plan().validate().unwrap();
    assert_eq!(s.plan().certificate.rank, 18);
    assert_eq!(s.plan().functions.law[2], Law::PositionLimit as u32);
    // the next period's full SVD verifies the update and stays substituted
    s.refresh(&crossed, &[0.0; M], 0.011).unwrap();
    let e = s.events().last().unwrap();
    assert_eq!(e.rank_after, 18);
    assert!(e.update_error.unwrap() < 1e-9);
    assert_eq!(s.plan().header.active_limits, 1 << 0);
}

/// Release restores the original function set, the returning RC function latched at its current value, and a
/// step switch while a limit is in force keeps the limit in force.
#[test]
fn release_restores_the_original_function_set() {
    let start = state_with_elbow(-0.902_053_623_592_524_7);
    let role = Role::paper();
    let mut s = SoftLoop::<M>::start(
        PlanBuilder::new(role.clone(), 1e-4).unwrap(),
        1,
        &start,
        0.0,
    )
    .unwrap();
    let original: Vec<u32> = s.plan().functions.law.to_vec();
    s.refresh(&state_with_elbow(-0.59), &[0.0; M], 0.01)
        .unwrap();
    assert_eq!(s.substitutions().len(), 1);
    // a step switch while engaged: the limit is substituted into the new step's functions at once
    s.switch_step(2, &state_with_elbow(-0.59), &[0.0; M], 0.012)
        .unwrap();
    assert_eq!(s.substitutions().len(), 1);
    assert_eq!(s.plan().header.active_limits, 1);
    s.plan().validate().unwrap();
    // (switching back here would latch every reference at this pose, and the springs would then hold the arm
    // against the bound: the release test would rightly refuse to let go. Start over instead.)
    let mut s = SoftLoop::<M>::start(
        PlanBuilder::new(role.clone(), 1e-4).unwrap(),
        1,
        &start,
        0.0,
    )
    .unwrap();
    s.refresh(&state_with_elbow(-0.59), &[0.0; M], 0.01)
        .unwrap();
    assert_eq!(s.substitutions().len(), 1);
    // inside by half the hysteresis only: not yet
    let edge = state_with_elbow(-0.605);
    s.refresh(&edge, &[0.0; M], 0.02).unwrap();
    assert_eq!(s.substitutions().len(), 1, "inside by less than h/2");
    // back inside, at rest: nothing drives it toward the bound, the function returns
    let inside = state_with_elbow(-0.63);
    assert_eq!(
        s.refresh(&inside, &[0.0; M], 0.03).unwrap(),
        RefreshOutcome::Exception
    );
    assert!(s.substitutions().is_empty());
    let last = s.events().last().unwrap();
    assert_eq!(
        (last.kind, last.displaced.as_deref()),
        (EventKind::Released, Some("d3"))
    );
    assert_eq!(s.plan().functions.law.to_vec(), original);
    assert_eq!(s.plan().header.active_limits, 0);
    s.plan().validate().unwrap();
    // bumpless: d3's reference is where d3 is now
    let step = role.step(1).unwrap();
    let x = s.builder().function_coordinates(step, &inside.theta[..]);
    assert!((s.plan().functions.x_ref[2] - x[2]).abs() < 1e-12);
    // and a full rebuild agrees
    s.refresh(&inside, &[0.0; M], 0.031).unwrap();
    assert_eq!(s.plan().functions.law.to_vec(), original);
}

/// A supervisor that takes over a running rt-core (its own supervisor died) continues the plan in force: each
/// limit keeps the row it displaced, and at the handover every law gives the u_f the frozen plan gave at the same
/// state — though the new plan is linearised afresh and the dead supervisor's references are not known to it.
/// Latching the references afresh instead would drop the position errors the RC functions were correcting.
#[test]
fn a_takeover_continues_the_plan_in_force() {
    use fbc_contract::{Telemetry, TorqueCommand};
    use fbc_kernel::{ObserverState, cycle};
    let start = state_with_elbow(-0.902_053_623_592_524_7);
    let builder = PlanBuilder::new(Role::paper(), 1e-4).unwrap();
    let mut s = SoftLoop::<M>::start(builder.clone(), 1, &start, 0.0).unwrap();
    let crossed = state_with_elbow(-0.59);
    assert_eq!(
        s.refresh(&crossed, &[0.0; M], 0.01).unwrap(),
        RefreshOutcome::Exception
    );
    s.refresh(&crossed, &[0.0; M], 0.011).unwrap();
    let frozen = *s.plan();
    assert_eq!(frozen.header.active_limits, 1);
    // the robot moves on under the frozen plan: every motor off the linearisation point, and moving
    let mut moved = crossed;
    for j in 0..M {
        moved.theta[j] += 2e-3 * (j as f64 - 7.5);
        moved.omega[j] = 0.3 * (1.0 + j as f64 / M as f64);
    }
    let mut obs = ObserverState::<M>::new();
    let mut cmd = TorqueCommand::<M>::zeroed();
    let mut tel = Telemetry::<M>::zeroed();
    for _ in 0..5 {
        moved.tick += 1;
        cycle(&moved, &frozen, &mut obs, &mut cmd, &mut tel);
    }
    let before = obs;
    moved.tick += 1;
    cycle(&moved, &frozen, &mut obs, &mut cmd, &mut tel);
    assert_eq!(tel.row_limit[2], 1, "elbow-A (limit 0) holds d3's row");

    let u_with = |plan: &fbc_contract::Plan<M>| {
        let (mut o, mut c, mut t) = (
            before,
            TorqueCommand::<M>::zeroed(),
            Telemetry::<M>::zeroed(),
        );
        cycle(&moved, plan, &mut o, &mut c, &mut t);
        *t.u_f
    };
    let gap = |u: [f64; M]| {
        u.iter()
            .zip(&tel.u_f)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f64, f64::max)
    };
    let scale = tel.u_f.iter().fold(1.0f64, |m, x| m.max(x.abs()));
    let version = frozen.header.version + 1;
    let new = SoftLoop::<M>::take_over(builder.clone(), 1, &moved, &tel, 0.5, version).unwrap();
    let p = new.plan();
    p.validate().unwrap();
    assert!(p.header.version >= version);
    assert_eq!(p.functions.limit, frozen.functions.limit);
    assert_eq!(p.functions.law, frozen.functions.law);
    assert_ne!(p.theta0, frozen.theta0, "relinearised");
    let continued = gap(u_with(p));
    assert!(
        continued < 1e-9 * scale,
        "u_f at the handover moved by {continued:.3e} (scale {scale:.3e})"
    );
    // what a fresh start at the same state would have done: references latched anew
    let fresh = SoftLoop::<M>::start_at_version(builder, 1, &moved, 0.5, version).unwrap();
    let relatched = gap(u_with(fresh.plan()));
    eprintln!(
        "u_f gap at the handover: continued {continued:.2e}, relatched {relatched:.2e}, scale {scale:.2e}"
    );
    assert!(
        relatched > 1e3 * continued.max(1e-12),
        "the check can tell: {relatched:.3e}"
    );
}

/// A daemon that meets its limits all day keeps the newest events only, and its counters keep the totals.
#[test]
fn the_event_history_is_bounded_and_the_counters_are_not() {
    use supervisor::soft_loop::EVENT_HISTORY;
    let poses = fbc_tests::ElbowPoses::new();
    let mut s = poses.soft_loop();
    let mut t = 0.0;
    let rounds = EVENT_HISTORY / 2 + 100;
    for k in 0..rounds {
        poses.round(&mut s, &mut t, k);
    }
    let st = s.stats();
    assert_eq!(
        (st.substitutions, st.releases),
        (rounds as u64, rounds as u64)
    );
    assert!(s.events().len() <= EVENT_HISTORY && s.events().len() > EVENT_HISTORY / 2);
    let last = s.events().last().unwrap();
    assert_eq!(last.kind, EventKind::Released);
    assert!((last.t - t).abs() < 1e-12, "the newest are kept");
}

/// A refresh whose build fails validation leaves the plan in force as it was, bit for bit, and publishes nothing
/// new. The build at an arm 1e-8 rad from its stretched pose (condition 8.6e10; rank 18 by the SVD's threshold)
/// writes the whole plan and only then fails the gain check (‖T K − M_n‖ ≈ 1.4e-5). When refresh built into the
/// plan in force, that half-valid plan stayed there with a new version and was published (the 30-minute soak:
/// 42 of them, each refused by rt-core).
#[test]
fn a_refresh_that_fails_validation_leaves_the_plan_in_force() {
    // no limits: the refresh is a plain rebuild at the near-singular pose, not a substitution
    let mut role = Role::paper();
    role.limits.clear();
    let builder = PlanBuilder::new(role, 1e-4).unwrap();
    let mut s = SoftLoop::<M>::start(builder, 1, &state_with_elbow(-0.9), 0.0).unwrap();
    s.refresh(&state_with_elbow(-0.85), &[0.0; M], 0.001)
        .unwrap();
    let before = *s.plan();
    let refused = s.stats().plans_refused;
    let err = s
        .refresh(&state_with_elbow(-1e-8), &[0.0; M], 0.002)
        .expect_err("the build fails its validation");
    assert!(
        err.to_string().contains("gain"),
        "refused for the gain check: {err}"
    );
    assert_eq!(s.stats().plans_refused, refused + 1);
    let after = s.plan();
    assert_eq!(after.header.version, before.header.version);
    assert_eq!(after.header.checksum, before.header.checksum);
    assert_eq!(after.gain.cols, before.gain.cols);
    assert_eq!(after.jacobian.cols, before.jacobian.cols);
    after.validate().unwrap();
    // and the next good state builds again, numbered on from the plan in force
    s.refresh(&state_with_elbow(-0.85), &[0.0; M], 0.003)
        .unwrap();
    assert!(s.plan().header.version > before.header.version);
    s.plan().validate().unwrap();
}

/// A crossing that was refused is tried again every period while the variable stays past its bound, and engages
/// once the pose allows it; the refusal is recorded once. Before, one refusal left the limit unenforced for the
/// rest of the crossing. The paper's rule shows it in a few lines: at the symmetric pose its pick z1 is singular
/// (refused); with arm A's joint 2 lowered by 0.05 rad, so that its tip is below the base height, it is not.
#[test]
fn a_refused_crossing_is_tried_again_and_engages_once_the_pose_allows() {
    let mut s = soft_loop_at_rest("paper");
    let crossed = state_with_elbow(-0.59);
    s.refresh(&crossed, &[0.0; M], 0.01).unwrap();
    assert_eq!(s.events().last().unwrap().kind, EventKind::Refused);
    let mut lowered = crossed;
    let half = Role::paper().machine.arms().unwrap().gear_ratio * -0.05;
    lowered.theta[2] += half;
    lowered.theta[3] -= half;
    lowered.tick += 10;
    // Limits are handled on the plan in force, linearised at the last period's pose, so the first period at the
    // new pose tries again on the old T (still refused, not recorded again) and rebuilds there; the next engages.
    assert_eq!(
        s.refresh(&lowered, &[0.0; M], 0.011).unwrap(),
        RefreshOutcome::Rebuilt
    );
    assert_eq!(s.events().len(), 1);
    lowered.tick += 10;
    let outcome = s.refresh(&lowered, &[0.0; M], 0.012).unwrap();
    let e = s.events().last().unwrap().clone();
    assert_eq!(
        (e.kind, e.limit.as_str()),
        (EventKind::Substituted, "elbow-A"),
        "{e:?}"
    );
    assert_eq!(outcome, RefreshOutcome::Exception);
    assert_eq!(s.stats().refusals, 1);
    assert_eq!(s.stats().substitutions, 1);
    assert_eq!(s.plan().header.active_limits, 1 << 0);
    s.plan().validate().unwrap();
}

/// The soak's task in-process: Steps 1 → 4 twice with the hand empty, a sideways push on A in each Step 2, of
/// `peak` newtons. The grasp then closes on nothing and drives every elbow toward its stretched singularity
/// (q3 = 0), which the elbow limits must keep it from. Returns, per arm, how often its elbow limit engaged and the
/// highest q3.
fn empty_hand_loop(role: Role, peak: f64) -> Vec<(usize, f64)> {
    // As rt-jitter's soak does it: a step every 2 s, the push at each Step 2's start.
    let mut toml =
        String::from("duration = 16.0\ninitial_step = 1\nsum_speed = 200.0\nsettle = 0.5\n");
    for k in 1..8 {
        let (t, step) = (2 * k, 1 + k % 4);
        toml += &format!("[[step]]\nt = {t}.0\nstep = {step}\n");
        if step == 2 {
            toml += &format!(
                "[[push]]\narm = \"A\"\nstart = {t}.0\nduration = 1.0\npeak = {peak}\ndirection = [0.0, 1.0, 0.0]\n"
            );
        }
    }
    let scenario = Scenario::from_toml(&toml, "empty-hand loop").unwrap();
    let out = run::<M>(
        role,
        PlantParams::paper(),
        &scenario,
        &RunSettings::default(),
        scenario.duration,
        |_| {},
    )
    .unwrap();
    ["A", "B", "C"]
        .iter()
        .map(|arm| {
            let name = format!("elbow-{arm}");
            let l = limit_index(&name);
            let engaged = events(&out, &name)
                .iter()
                .filter(|e| e.kind == EventKind::Substituted)
                .count();
            let highest = out
                .records
                .iter()
                .map(|r| r.limits[l])
                .fold(f64::MIN, f64::max);
            (engaged, highest)
        })
        .collect()
}

/// The pushes of the empty-hand loop: its own and two within 2 % of it. Engaging at the crossing, the outcome
/// turned on rounding: a change of the push by 1 %, or of the order of one addition in the kernel (1e-17 in x_f),
/// decided whether an elbow stopped at −0.23 rad or ran on through q3 = 0.
const EMPTY_HAND_PUSHES: [f64; 3] = [1.0, 0.99, 1.02];

/// The elbow limits keep every arm off its stretched singularity in the empty-hand loop, whatever the push: they
/// engage on the joint's stopping point, so an elbow driven at the torque limit is braked in time. (Before a
/// release had to leave T no worse conditioned than the cap or the plan in force, releases at near-singular poses,
/// cond(T) up to 2.8e6, let the elbows of B and C run through q3 = 0 as well.)
#[test]
fn with_the_hand_empty_the_elbow_limits_keep_every_arm_off_its_stretched_singularity() {
    for peak in EMPTY_HAND_PUSHES {
        for (arm, (engaged, highest)) in ["A", "B", "C"]
            .iter()
            .zip(empty_hand_loop(Role::paper(), peak))
        {
            assert!(
                engaged > 0,
                "push {peak} N: elbow-{arm} never engaged: the run does not test it"
            );
            // the bound is −0.6 rad and the law holds −0.62: a stop at the limit, not near the singularity
            assert!(
                highest < -0.58,
                "push {peak} N: elbow-{arm}'s q3 reached {highest:.3} rad"
            );
        }
    }
}

/// The ablation: engaging at the crossing, as the paper does (`braking = 0`), the same loop runs an elbow through
/// its stretched singularity for at least one of the pushes (+0.30 and +0.49 rad for two of them, when written).
#[test]
fn engaging_at_the_crossing_lets_an_elbow_through_its_singularity() {
    let text = PAPER_ROLE_TOML.replacen("braking = 0.5 ", "braking = 0.0 ", 1);
    assert_ne!(text, PAPER_ROLE_TOML);
    let role = Role::from_toml(&text, "roles/paper.toml, braking = 0").unwrap();
    let highest = EMPTY_HAND_PUSHES
        .iter()
        .flat_map(|&peak| empty_hand_loop(role.clone(), peak))
        .map(|(_, q)| q)
        .fold(f64::MIN, f64::max);
    assert!(highest > 0.0, "the highest q3 was {highest:.3} rad");
}
