//! The factored plan (docs/plans.md) against the dense one: the same cycle on the same states to 1e-12, with and
//! without substitutions, its certificate against an SVD of T, and the intake's refusal of broken layers.

#![allow(clippy::needless_range_loop)] // element-wise comparisons read clearer indexed

use fbc_contract::{
    CERTIFICATE_BOUND, CERTIFICATE_EXACT, MotorState, PLAN_DENSE, PLAN_FACTORED, Plan, PlanError,
    Telemetry, TorqueCommand,
};
use fbc_kernel::{ObserverState, cycle};
use nalgebra::DMatrix;
use supervisor::plan::{FormChoice, PlanBuilder, PlanRequest, References, Substitution};
use supervisor::role::{Role, paper_pattern_toml};

const TS: f64 = 1e-4;

fn builder(arms: usize, form: FormChoice) -> PlanBuilder {
    let role = if arms == 3 {
        Role::load(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../roles/paper.toml"
        )))
        .unwrap()
    } else {
        Role::from_toml(&paper_pattern_toml(arms), "paper role").unwrap()
    };
    PlanBuilder::new(role, TS).unwrap().with_form(form)
}

/// A pose off the nominal one: every joint moved, the sums wound far (they turn without end).
fn pose(b: &PlanBuilder) -> Vec<f64> {
    let mut theta = b.role().machine.nominal_motor_angles();
    for (k, t) in theta.iter_mut().enumerate() {
        *t += 0.4 * ((k as f64) * 1.7).sin() + 300.0 * (k % 2) as f64;
    }
    theta
}

fn references(b: &PlanBuilder, step: u32, theta: &[f64]) -> References {
    let s = b.role().step(step).unwrap();
    let x = b.function_coordinates(s, theta);
    let mut r = References::latch(s, &x, &vec![0.0; theta.len()]);
    for (i, x) in r.x_ref.iter_mut().enumerate() {
        *x += 1e-3 * ((i as f64) * 0.3).cos();
    }
    for (i, f) in r.f_ref.iter_mut().enumerate() {
        *f = 0.5 * ((i as f64) * 0.9).sin();
    }
    r
}

fn build<const M: usize>(
    b: &PlanBuilder,
    step: u32,
    theta: &[f64],
    subs: &[Substitution],
) -> Result<Box<Plan<M>>, String> {
    let refs = references(b, step, theta);
    let mut plan = Plan::<M>::boxed_zeroed();
    let req = PlanRequest {
        step,
        theta0: theta,
        references: &refs,
        version: 1,
        linearised_tick: 0,
        built_ns: 0,
        substitutions: subs,
    };
    b.build(&req, &mut plan).map_err(|e| e.to_string())?;
    plan.validate().map_err(|e| e.to_string())?;
    Ok(plan)
}

/// |A| |x|, row by row, for a dense plan matrix: the size of the terms a product sums, which its rounding (and
/// any other way of forming it) scales with.
fn terms<const M: usize>(a: &fbc_contract::ColMajor<M>, x: &[f64; M]) -> [f64; M] {
    let mut y = [0.0; M];
    for (j, col) in a.cols.iter().enumerate() {
        for i in 0..M {
            y[i] += (col[i] * x[j]).abs();
        }
    }
    y
}

/// Runs both plans over the same 40 states near θ0, each cycle from the same observer state (the dense run's), and
/// compares every vector the cycle writes to 1e-12 of the largest of the terms that form it (the dense plan's
/// products': |T| |θ|, |F| |τ̂_reac|, |K| |u|, and the laws' terms): both forms round what they sum, and the dense
/// K from the SVD is itself exact only to about cond(T) · ε of its size.
fn same_cycles<const M: usize>(dense: &Plan<M>, factored: &Plan<M>, theta0: &[f64]) {
    assert_eq!(dense.header.form, PLAN_DENSE);
    assert_eq!(factored.header.form, PLAN_FACTORED);
    let mut od = ObserverState::<M>::new();
    let (mut cd, mut cf) = (TorqueCommand::<M>::zeroed(), TorqueCommand::<M>::zeroed());
    let (mut td, mut tf) = (
        Box::new(Telemetry::<M>::zeroed()),
        Box::new(Telemetry::<M>::zeroed()),
    );
    let mut worst = 0.0f64;
    for tick in 0..40u64 {
        let mut s = MotorState::<M>::zeroed();
        s.tick = tick;
        for j in 0..M {
            let k = (j as f64) + tick as f64 * 0.37;
            s.theta[j] = theta0[j] + 1e-3 * (k * 0.7).sin();
            s.omega[j] = 50.0 * (k * 0.3).cos();
        }
        let mut of = od;
        cycle(&s, dense, &mut od, &mut cd, &mut td);
        cycle(&s, factored, &mut of, &mut cf, &mut tf);
        assert_eq!(td.status, tf.status, "tick {tick}");
        let f = &dense.functions;
        let mut x_scale = terms(&dense.jacobian, &s.theta);
        for (x, &b) in x_scale.iter_mut().zip(&dense.x_f_intercept) {
            *x += b.abs();
        }
        let law_scale: [f64; M] = std::array::from_fn(|i| {
            f.u_bias[i].abs()
                + (f.kp[i] * td.x_f[i]).abs()
                + (f.kv[i] * td.v_f[i]).abs()
                + (f.kf[i] * td.f_f[i]).abs()
        });
        let mut tau_scale = terms(&dense.gain, &td.u_f);
        for (x, &d) in tau_scale.iter_mut().zip(td.tau_dis.iter()) {
            *x += d.abs();
        }
        for (name, a, b, scale) in [
            ("x_f", &td.x_f, &tf.x_f, x_scale),
            ("v_f", &td.v_f, &tf.v_f, terms(&dense.jacobian, &s.omega)),
            (
                "f_f",
                &td.f_f,
                &tf.f_f,
                terms(&dense.force_map, &td.tau_reac),
            ),
            ("u_f", &td.u_f, &tf.u_f, law_scale),
            ("tau", &td.tau, &tf.tau, tau_scale),
            (
                "tau_reac",
                &td.tau_reac,
                &tf.tau_reac,
                td.tau_reac.0.map(f64::abs),
            ),
        ] {
            let size = scale.iter().fold(1e-300f64, |m, &v| m.max(v));
            for i in 0..M {
                let e = (a[i] - b[i]).abs() / size;
                worst = worst.max(e);
                assert!(
                    e <= 1e-12,
                    "tick {tick}: {name}[{i}] dense {} factored {} (relative to its terms {e:.2e})",
                    a[i],
                    b[i]
                );
            }
        }
    }
    eprintln!("M = {M}: largest difference, relative to the terms, {worst:.2e}");
}

#[test]
fn the_factored_cycle_is_the_dense_cycle_for_3_and_12_arms() {
    let (d, f) = (
        builder(3, FormChoice::Dense),
        builder(3, FormChoice::Factored),
    );
    let theta = pose(&d);
    for step in 1..=4 {
        let dense = build::<18>(&d, step, &theta, &[]).unwrap();
        let factored = build::<18>(&f, step, &theta, &[]).unwrap();
        same_cycles(&dense, &factored, &theta);
    }
    let (d, f) = (
        builder(12, FormChoice::Dense),
        builder(12, FormChoice::Factored),
    );
    let theta = pose(&d);
    let dense = build::<72>(&d, 2, &theta, &[]).unwrap();
    let factored = build::<72>(&f, 2, &theta, &[]).unwrap();
    same_cycles(&dense, &factored, &theta);
}

/// rt-core's plan intake copies only a plan's own form into its slots (`Plan::assign_active`), so a slot keeps
/// the other form's fields of whatever plan it held before. Plans of both forms in turns through the three slots:
/// each one the loop takes validates, and its cycle is the offered plan's to the bit.
#[test]
fn the_intake_hands_over_either_form_over_the_other() {
    use rt_core::plan_intake::PlanSlots;
    const M: usize = 72;
    let theta = pose(&builder(12, FormChoice::Dense));
    let plans = [FormChoice::Dense, FormChoice::Factored]
        .map(|f| build::<M>(&builder(12, f), 2, &theta, &[]).unwrap());
    let mut slots = PlanSlots::<M>::new();
    let (mut writer, mut reader) = slots.split();
    let mut s = MotorState::<M>::zeroed();
    for (j, t) in s.theta.iter_mut().enumerate() {
        *t = theta[j] + 1e-3 * (j as f64).sin();
    }
    for version in 1..=12u64 {
        let mut offered = plans[(version % 4 / 2) as usize].clone();
        offered.header.version = version;
        offered.seal();
        writer.offer(&offered).unwrap();
        assert!(reader.take_newest());
        let taken = reader.plan();
        assert_eq!(taken.validate(), Ok(()), "version {version}");
        assert_eq!(taken.header.form, offered.header.form);
        let run = |p: &Plan<M>| {
            let (mut o, mut c) = (ObserverState::<M>::new(), TorqueCommand::<M>::zeroed());
            let mut t = Box::new(Telemetry::<M>::zeroed());
            cycle(&s, p, &mut o, &mut c, &mut t);
            (c.tau.0, t.x_f.0, t.f_f.0)
        };
        let (a, b) = (run(taken), run(&offered));
        assert!(
            a.0.iter().chain(&a.1).chain(&a.2).map(|v| v.to_bits()).eq(b
                .0
                .iter()
                .chain(&b.1)
                .chain(&b.2)
                .map(|v| v.to_bits())),
            "version {version}: the plan taken runs as the plan offered"
        );
    }
}

/// Substitutions of every kind of limit in the paper's role (joint, motor speed, tip height), one and three at
/// a time, each row one the dense build accepts.
#[test]
fn the_factored_cycle_is_the_dense_cycle_with_substitutions() {
    let (d, f) = (
        builder(3, FormChoice::Dense),
        builder(3, FormChoice::Factored),
    );
    let theta = pose(&d);
    let limits = d.role().limits.len();
    assert!(limits >= 5);
    let mut tried = 0;
    let mut kinds = [false; 5];
    let mut sets: Vec<Vec<Substitution>> = Vec::new();
    for l in 0..limits {
        for row in [17, 9, 4, 1, 7] {
            sets.push(vec![Substitution {
                row,
                limit: l,
                side: 1.0,
            }]);
        }
    }
    sets.push(
        [(0, 16), (3, 10), (4, 2)]
            .map(|(limit, row)| Substitution {
                row,
                limit,
                side: 1.0,
            })
            .to_vec(),
    );
    for subs in &sets {
        let Ok(dense) = build::<18>(&d, 2, &theta, subs) else {
            continue;
        };
        let factored = build::<18>(&f, 2, &theta, subs).unwrap();
        assert_eq!(factored.layers.corrections as usize, subs.len());
        same_cycles(&dense, &factored, &theta);
        tried += 1;
        for s in subs {
            kinds[s.limit.min(4)] = true;
        }
    }
    // a joint (elbow-A…C), the motor speed (speed-A5) and the tip height (tip-A-height)
    assert!(
        tried >= 6 && kinds[0] && kinds[3] && kinds[4],
        "{tried} sets accepted, limits {kinds:?}"
    );
}

/// σ_min from the layers is at most T's, σ_max at least T's, and the condition at least T's, with and without
/// substitutions; the dense plan's certificate is T's own.
#[test]
fn the_factored_certificate_bounds_the_singular_values_of_t() {
    let (d, f) = (
        builder(3, FormChoice::Dense),
        builder(3, FormChoice::Factored),
    );
    let theta = pose(&d);
    let one = |limit: usize, row: usize| Substitution {
        row,
        limit,
        side: 1.0,
    };
    let mut checked = 0;
    for subs in [
        vec![],
        vec![one(0, 4)],
        vec![one(0, 1)],
        vec![one(3, 9)],
        vec![one(0, 16), one(3, 10), one(4, 2)],
        vec![one(4, 1), one(0, 4)],
    ] {
        let Ok(dense) = build::<18>(&d, 2, &theta, &subs) else {
            continue;
        };
        checked += 1;
        let factored = build::<18>(&f, 2, &theta, &subs).unwrap();
        assert_eq!(dense.header.certificate, CERTIFICATE_EXACT);
        assert_eq!(factored.header.certificate, CERTIFICATE_BOUND);
        let t = DMatrix::from_fn(18, 18, |i, j| dense.jacobian.get(i, j));
        let sv = t.singular_values();
        let (smax, smin) = (sv.max(), sv.min());
        let c = &factored.certificate;
        assert_eq!(c.rank, 18);
        assert!(
            c.sigma_min <= smin * (1.0 + 1e-12),
            "{} > {smin}",
            c.sigma_min
        );
        assert!(
            c.sigma_max >= smax * (1.0 - 1e-12),
            "{} < {smax}",
            c.sigma_max
        );
        assert!(c.condition >= smax / smin * (1.0 - 1e-12));
        assert!((dense.certificate.sigma_min - smin).abs() <= 1e-12 * smax);
        eprintln!(
            "{} substitutions: condition {:.3e}, bound {:.3e}",
            subs.len(),
            smax / smin,
            c.condition
        );
    }
    assert!(checked >= 3, "only {checked} sets were accepted");
}

/// The paper's role for 48 arms: plans factored and valid; the bound against an SVD at 288.
#[test]
fn the_288_motor_plan_is_factored_and_certified() {
    let f = builder(48, FormChoice::Auto);
    let theta = pose(&f);
    let plan = build::<288>(&f, 1, &theta, &[]).unwrap();
    assert_eq!(plan.header.form, PLAN_FACTORED);
    let d = builder(48, FormChoice::Dense);
    let dense = build::<288>(&d, 1, &theta, &[]).unwrap();
    let t = DMatrix::from_fn(288, 288, |i, j| dense.jacobian.get(i, j));
    let sv = t.singular_values();
    assert!(plan.certificate.sigma_min <= sv.min() * (1.0 + 1e-12));
    assert!(plan.certificate.sigma_max >= sv.max() * (1.0 - 1e-12));
    same_cycles(&dense, &plan, &theta);
}

/// A factored plan's layers are checked like the rest of it: an index out of range, an L entry on the wrong side
/// of the diagonal, a broken order, too many corrections and a NaN in a block are each refused.
#[test]
fn broken_layers_are_refused() {
    let f = builder(3, FormChoice::Factored);
    let theta = pose(&f);
    let good = build::<18>(&f, 2, &theta, &[]).unwrap();
    let check = |edit: &dyn Fn(&mut Plan<18>)| -> PlanError {
        let mut p = good.clone();
        edit(&mut p);
        p.seal();
        p.validate().unwrap_err()
    };
    assert!(matches!(
        check(&|p| p.layers.functions.col[0][0] = 18),
        PlanError::Layers {
            field: "functions",
            ..
        }
    ));
    if good.layers.lower.entries() > 0 {
        // an L entry on the diagonal
        let r = good.layers.lower.row[0][0];
        assert!(matches!(
            check(&|p| p.layers.lower.col[0][0] = r),
            PlanError::Layers { field: "lower", .. }
        ));
    }
    if good.layers.upper.entries() > 1 {
        // U's rows out of their descending order
        assert!(matches!(
            check(&|p| {
                let u = &mut p.layers.upper;
                u.row.as_flattened_mut().swap(0, 1);
                u.col.as_flattened_mut().swap(0, 1);
                u.row[0][0] = 0;
                u.col[0][0] = 1;
            }),
            PlanError::Layers { field: "upper", .. }
        ));
    }
    assert!(matches!(
        check(&|p| p.layers.forces.entries = 10_000),
        PlanError::Layers {
            field: "forces",
            ..
        }
    ));
    assert!(matches!(
        check(&|p| p.layers.row_order[1] = p.layers.row_order[0]),
        PlanError::Layers {
            field: "row_order",
            ..
        }
    ));
    assert!(matches!(
        check(&|p| p.layers.corrections = 9),
        PlanError::Layers {
            field: "corrections",
            ..
        }
    ));
    assert!(matches!(
        check(&|p| p.layers.arm_gain[4].0[2] = f64::NAN),
        PlanError::NotFinite {
            field: "arm_gain",
            ..
        }
    ));
    assert!(matches!(
        check(&|p| p.layers.arm_force[4].0[7] = 1.0),
        PlanError::Layers {
            field: "arm_force",
            ..
        }
    ));
    // a wrong value that keeps the structure is what the K-against-T probe is for
    assert!(matches!(
        check(&|p| p.layers.inv_pivot[3] *= 1.01),
        PlanError::InconsistentGain { .. }
    ));
    // the dense matrices of a factored plan are not its plan: garbage there changes nothing
    let mut p = good.clone();
    p.jacobian.set(0, 0, f64::NAN);
    p.seal();
    assert_eq!(p.validate(), Ok(()));
    assert_eq!(p.header.checksum, good.header.checksum);
}

/// The soft loop's factored substitution (the plan in force updated in place, docs/plans.md) gives the plan a
/// fresh dense build of the same substitution gives, cycle for cycle; its condition estimate is within 1 % of
/// an SVD's and not above it.
#[test]
fn an_in_place_substitution_is_the_built_plan() {
    use supervisor::exceptions::Policy;
    use supervisor::plan::{Operator, PlanBlocks, condition_estimate, exact_condition};
    let (d, f) = (
        builder(3, FormChoice::Dense),
        builder(3, FormChoice::Factored),
    );
    let theta = pose(&d);
    let step = d.role().step(2).unwrap();
    let in_force = build::<18>(&f, 2, &theta, &[]).unwrap();
    let mut candidates: Vec<usize> = (0..18).collect();
    candidates.sort_by_key(|&j| std::cmp::Reverse(step.functions[j].priority));
    let mut checked = 0;
    for limit in 0..d.role().limits.len() {
        let mut out = Plan::<18>::boxed_zeroed();
        let Ok((row, _, report)) = f.substitute_factored(
            &in_force,
            limit,
            1.0,
            &candidates,
            &Policy::default(),
            &[],
            None,
            &mut out,
        ) else {
            continue;
        };
        out.validate().unwrap();
        let subs = [Substitution {
            row,
            limit,
            side: 1.0,
        }];
        let dense = build::<18>(&d, 2, &theta, &subs).unwrap();
        same_cycles(&dense, &out, &theta);
        let exact = exact_condition(&dense);
        assert!(
            report.condition >= exact * (1.0 - 1e-12),
            "bound {} < {exact}",
            report.condition
        );
        let blocks = PlanBlocks::of(&out);
        let layers = f.step_layers(2).unwrap();
        let estimate =
            condition_estimate(&Operator::of(&out, &layers.functions, &layers.lu, &blocks));
        assert!(
            estimate <= exact * (1.0 + 1e-9) && estimate >= 0.99 * exact,
            "limit {limit}: estimate {estimate:.4e}, SVD {exact:.4e}"
        );
        checked += 1;
    }
    assert!(checked >= 3, "{checked} limits substituted");
}

/// The factored substitution displaces the row the dense form's rank-safe rule displaces (`exceptions::substitute`
/// over T and T⁻¹), for every limit of the paper's role at 18 motors and for an elbow limit at 288, where the
/// step's column norms of A⁻¹ turn most rows down without a solve (docs/plans.md): a bound above the true
/// threshold would turn down the row the dense rule takes.
#[test]
fn a_factored_substitution_displaces_the_dense_rules_row() {
    fn agree<const M: usize>(d: &PlanBuilder, f: &PlanBuilder) -> usize {
        use supervisor::exceptions::{Policy, substitute};
        let theta = pose(d);
        let step = d.role().step(2).unwrap();
        let refs = references(d, 2, &theta);
        let req = PlanRequest {
            step: 2,
            theta0: &theta,
            references: &refs,
            version: 1,
            linearised_tick: 0,
            built_ns: 0,
            substitutions: &[],
        };
        let mut dense = Plan::<M>::boxed_zeroed();
        let (_, products) = d.build_with_products(&req, &mut dense).unwrap();
        let mut factored = Plan::<M>::boxed_zeroed();
        let (_, f_products) = f.build_with_products(&req, &mut factored).unwrap();
        assert_eq!(factored.header.form, PLAN_FACTORED);
        let t = DMatrix::from_fn(M, M, |i, j| dense.jacobian.get(i, j));
        let mut candidates: Vec<usize> = (0..M).collect();
        candidates.sort_by_key(|&j| std::cmp::Reverse(step.functions[j].priority));
        let policy = Policy::default();
        let mut compared = 0;
        for (limit, l) in d.role().limits.iter().enumerate() {
            let t_pl = l.variable.mode(&d.role().machine, &dense.theta0);
            let dense_row = substitute(&policy, &t, &products.inverse, &t_pl, &candidates)
                .ok()
                .map(|(choice, _)| choice.row);
            let mut out = Plan::<M>::boxed_zeroed();
            let factored_row = f
                .substitute_factored(
                    &factored,
                    limit,
                    1.0,
                    &candidates,
                    &policy,
                    &[],
                    f_products.block_sigma,
                    &mut out,
                )
                .ok()
                .map(|(row, _, _)| row);
            assert_eq!(factored_row, dense_row, "M = {M}, limit {}", l.name);
            compared += usize::from(dense_row.is_some());
        }
        compared
    }
    let (d, f) = (
        builder(3, FormChoice::Dense),
        builder(3, FormChoice::Factored),
    );
    assert!(agree::<18>(&d, &f) >= 3);
    let mut toml = paper_pattern_toml(48);
    toml.push_str(
        "[[limit]]\nname = \"elbow-A\"\nvariable = \"q(A,3)\"\nmax = -0.6\nhysteresis = 0.02\n",
    );
    let role = Role::from_toml(&toml, "48 arms with an elbow limit").unwrap();
    let (d, f) = (
        PlanBuilder::new(role.clone(), TS)
            .unwrap()
            .with_form(FormChoice::Dense),
        PlanBuilder::new(role, TS)
            .unwrap()
            .with_form(FormChoice::Factored),
    );
    assert_eq!(agree::<288>(&d, &f), 1);
}
