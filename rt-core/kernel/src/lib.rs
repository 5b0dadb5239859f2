//! One control cycle (docs/control.md §1–2): disturbance observer and reaction-force observer per motor, function-space
//! position, velocity and force, the function laws, and the torque superposition τ = M_n fT_r⁺ u_f + τ̂_dis
//! (eq. 8) with K = M_n fT_r⁺ precomputed in the plan.
//!
//! [`cycle`] is a pure function of (motor state, plan, observer state) that writes its results in place — into
//! the torque command and the telemetry record, which in the real-time processes are loaned shared-memory samples.
//! It allocates nothing, calls no solver, and has no panic path: every loop bound is the type's `M`, and every
//! value the cycle divides by or relies on was checked once by [`Plan::validate`](fbc_contract::Plan::validate).

mod factored;
mod lanes;
pub mod linalg;

use lanes::{Lane, Pass};

use fbc_contract::{
    Column, MotorState, PLAN_FACTORED, Plan, STATUS_DOB_OFF, STATUS_SAFE_OUTPUT, STATUS_SATURATED,
    Telemetry, TorqueCommand,
};

/// The observers' memory: the only state the kernel keeps between cycles.
///
/// It is kept twice. A cycle reads the bank in force and writes the other as it goes; a cycle that produces a
/// finite torque commits by flipping the index, a safe output leaves the bank in force untouched. Copying the
/// new values over at the end instead cost four array copies per cycle (3–5 % of a cycle at M = 18).
#[derive(Clone, Copy)]
pub struct ObserverState<const M: usize> {
    banks: [ObserverBank<M>; 2],
    /// Index of the bank in force (0 or 1).
    current: usize,
    /// Tick of the last state the observers took in.
    last_tick: u64,
    primed: bool,
    /// A safe output went out since the observers last took a state in: the drives then applied zero, not
    /// `tau_prev`, so the next cycle holds the estimates instead of reading the gap as a disturbance.
    resync: bool,
}

#[derive(Clone, Copy)]
struct ObserverBank<const M: usize> {
    /// τ̂_dis per motor: the lumped disturbance estimate.
    tau_dis: Column<M>,
    /// τ̂_reac per motor: the disturbance estimate less the modelled friction and gravity, i.e. the load torque.
    tau_reac: Column<M>,
    omega_prev: Column<M>,
    tau_prev: Column<M>,
}

impl<const M: usize> ObserverBank<M> {
    const ZERO: Self = ObserverBank {
        tau_dis: Column([0.0; M]),
        tau_reac: Column([0.0; M]),
        omega_prev: Column([0.0; M]),
        tau_prev: Column([0.0; M]),
    };
}

impl<const M: usize> Default for ObserverState<M> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const M: usize> ObserverState<M> {
    /// Observers not yet started: the first cycle primes them from its state.
    pub const fn new() -> Self {
        ObserverState {
            banks: [ObserverBank::ZERO; 2],
            current: 0,
            last_tick: 0,
            primed: false,
            resync: false,
        }
    }

    /// Starts the observers from a measured state: the speeds become the previous speeds (so the first estimate
    /// sees no acceleration, rather than the jump from zero to the measured speed), with no torque applied before
    /// and the estimates at `tau_dis` (zero, or a warm start from modelled gravity and friction).
    pub fn prime(&mut self, state: &MotorState<M>, tau_dis: &[f64; M]) {
        self.banks[self.current & 1] = ObserverBank {
            tau_dis: Column(*tau_dis),
            tau_reac: Column([0.0; M]),
            omega_prev: state.omega,
            tau_prev: Column([0.0; M]),
        };
        self.last_tick = state.tick;
        self.primed = true;
        self.resync = false;
    }

    /// Whether the observers have seen a state.
    pub fn is_primed(&self) -> bool {
        self.primed
    }

    /// τ̂_dis per motor: the lumped disturbance estimate in force.
    pub fn tau_dis(&self) -> &[f64; M] {
        &self.banks[self.current & 1].tau_dis
    }

    /// τ̂_reac per motor: the load-torque estimate in force.
    pub fn tau_reac(&self) -> &[f64; M] {
        &self.banks[self.current & 1].tau_reac
    }

    /// The torque applied over the last interval, as the observers will use it at the next cycle.
    pub fn last_torque(&self) -> &[f64; M] {
        &self.banks[self.current & 1].tau_prev
    }

    /// (bank in force, bank being written).
    fn banks(&mut self) -> (&ObserverBank<M>, &mut ObserverBank<M>) {
        let [b0, b1] = &mut self.banks;
        if self.current & 1 == 0 {
            (b0, b1)
        } else {
            (b1, b0)
        }
    }
}

/// Runs one control cycle.
///
/// Per motor, with e = τ_ref[k−1] − J_n (ω\[k\] − ω[k−1]) / T_s the disturbance the last interval revealed:
/// - DOB: τ̂_dis ← τ̂_dis + α (e − τ̂_dis), α = gT_s/(1 + gT_s). This is exactly the velocity-based form of docs/control.md §1
///   (w = τ_ref + g J_n ω, backward-Euler low-pass, τ̂ = y − g J_n ω) rearranged so that it needs no
///   pseudo-derivative state; for a nominal plant driven through a zero-order hold, e is zero to rounding, so the
///   estimate is too.
/// - RFOB: the same recursion with g_f on e_f − τ_known, where e_f uses the RFOB's own nominal inertia J_f
///   (default J_n) and τ_known = F̂_c sat(ω/ε) + B̂ω + (gravity at θ0).
///
/// Then x_f = x_f0 + T(θ − θ0) (as the plan's intercept x_f0 − Tθ0 plus Tθ), ẋ_f = Tω (eq. 5), f_f = F τ̂_reac
/// (eq. 4), the laws
/// u = a_ff + K_p(x_ref − x) + K_v(v_ref − ẋ) + K_f(f − f_ref), and τ = K u + τ̂_dis (eq. 8), saturated.
///
/// A state with a non-finite entry, or a result that is not finite, gives zero torque with
/// [`STATUS_SAFE_OUTPUT`] and leaves the observers as they were. The first cycle after a safe output holds the
/// estimates (it cannot tell what the drives did over the gap, having commanded them zero there) and takes the
/// new speeds in as the previous ones, so the torque resumes from the estimates held, without a kick.
pub fn cycle<const M: usize>(
    state: &MotorState<M>,
    plan: &Plan<M>,
    obs: &mut ObserverState<M>,
    cmd: &mut TorqueCommand<M>,
    tel: &mut Telemetry<M>,
) {
    cmd.tick = state.tick;
    cmd.plan_version = plan.header.version;
    tel.tick = state.tick;
    tel.plan_version = plan.header.version;
    tel.step = plan.header.step as u64;
    tel.active_limits = plan.header.active_limits;
    tel.row_limit = plan.functions.limit;
    tel.state_stamp_ns = state.stamp_ns;

    if !obs.primed {
        // The first state primes the observers, so it must be finite itself.
        let finite = state
            .theta
            .iter()
            .chain(&state.omega)
            .fold(true, |ok, x| ok & x.is_finite());
        if !finite {
            safe_output(obs, cmd, tel);
            return;
        }
        obs.prime(state, &[0.0; M]);
    }

    // The state is not tested for finiteness here: the one test on τ at the end covers it. A NaN or ±∞ in θ_j
    // or ω_j reaches every x_f or v_f through column j of T (0·∞ and 0·NaN are NaN, so a zero entry does not
    // stop it), hence every u_f (K_p·NaN is NaN even for K_p = 0), hence every τ through K. With FMA in
    // the mat-vecs, dropping the per-element test made a cycle at M = 18 take 0.94–0.97 of its former time, in
    // interleaved A/B rounds of the two kernels in one process.
    let o = &plan.observer;
    // States that never reached the kernel (a stall, a missed tick) leave a gap of n periods, over which the drives
    // held the last torque: the speed change spans n T_s, not one. Without this, a 1-ms stall reads as a tenfold
    // disturbance and the estimate kicks the machine when the loop resumes.
    let gap = state.tick.wrapping_sub(obs.last_tick);
    let per_period = if gap > 1 && gap < 1 << 20 {
        1.0 / gap as f64
    } else {
        1.0
    };
    // With the gains at zero the recursions below pass the held estimates through unchanged.
    let (dob_alpha, rfob_alpha) = if obs.resync {
        (0.0, 0.0)
    } else {
        (o.dob_alpha, o.rfob_alpha)
    };
    // The order of the passes is the order of their dependences. Everything after the observers waits on them
    // in a chain (τ̂_reac, F τ̂_reac, the laws, K u, the output, and through τ_prev the next cycle's observers),
    // while the pass over T needs only the state: issued first, its FMAs fill the chain's stalls. Issued after
    // the observers, and F after it, the cycle took 1/0.94 of this time (`kernel_ratio`, 15 alternating runs of
    // the two binaries, median of the pairs; bit-identical results). The intermediate vectors go straight into
    // the telemetry record, which the cycle has to fill anyway.
    // One plan form per plan: the form is tested once per product, never inside a pass.
    let factored = plan.header.form == PLAN_FACTORED;
    if factored {
        factored::state_pass(plan, &state.theta, &state.omega, &mut tel.x_f, &mut tel.v_f);
    } else {
        linalg::mat_vec_pair(
            &plan.jacobian,
            &plan.x_f_intercept,
            &state.theta,
            &state.omega,
            &mut tel.x_f,
            &mut tel.v_f,
        );
    }
    let (old, new) = obs.banks();
    lanes::run::<M, _>(&mut Observers {
        state,
        plan,
        old,
        new: &mut *new,
        tel: &mut *tel,
        per_period,
        dob_alpha,
        rfob_alpha,
    });
    let (saturated, non_finite) = if factored {
        factored_force_and_laws(plan, tel);
        factored_gain_and_output(plan, cmd, tel, new)
    } else {
        force_and_laws(plan, tel);
        gain_and_output(plan, cmd, tel, new)
    };
    if non_finite {
        safe_output(obs, cmd, tel);
        return;
    }

    let status = if saturated { STATUS_SATURATED } else { 0 }
        | if o.dob_gain == 0.0 { STATUS_DOB_OFF } else { 0 };
    obs.current ^= 1;
    obs.last_tick = state.tick;
    obs.resync = false;
    cmd.status = status;
    tel.status = status;
}

/// The function state and the laws at `state` through `plan`, with the RFOB's estimate `tau_reac`: x_f, ẋ_f, f_f
/// and u_f into `tel`, by the cycle's own passes (the pass over T, then F τ̂_reac with the laws). A supervisor that
/// needs a law's value (a release test, a takeover) calls this, so that it gets the bits the cycle computes, not a
/// formula of its own that could drift from the kernel's at the last digit.
pub fn function_state_and_laws<const M: usize>(
    state: &MotorState<M>,
    plan: &Plan<M>,
    tau_reac: &[f64; M],
    tel: &mut Telemetry<M>,
) {
    tel.tau_reac = Column(*tau_reac);
    if plan.header.form == PLAN_FACTORED {
        factored::state_into(plan, &state.theta, &state.omega, tel);
        factored_force_and_laws(plan, tel);
        return;
    }
    linalg::mat_vec_pair(
        &plan.jacobian,
        &plan.x_f_intercept,
        &state.theta,
        &state.omega,
        &mut tel.x_f,
        &mut tel.v_f,
    );
    force_and_laws(plan, tel);
}

/// The function forces F τ̂_reac (eq. 4) through `plan`, in either form, with the cycle's own products.
pub fn plan_forces<const M: usize>(plan: &Plan<M>, tau_reac: &[f64; M]) -> [f64; M] {
    if plan.header.form == PLAN_FACTORED {
        return factored::forces(plan, tau_reac);
    }
    let mut f = [0.0; M];
    linalg::mat_vec(&plan.force_map.cols, tau_reac, &mut f);
    f
}

/// The function velocities T ω (eq. 5) through `plan`, in either form, with the cycle's own products.
pub fn plan_speeds<const M: usize>(plan: &Plan<M>, omega: &[f64; M]) -> [f64; M] {
    if plan.header.form == PLAN_FACTORED {
        let (mut x, mut v) = ([0.0; M], [0.0; M]);
        factored::state_pass(plan, omega, omega, &mut x, &mut v);
        return v;
    }
    let mut v = [0.0; M];
    linalg::mat_vec(&plan.jacobian.cols, omega, &mut v);
    v
}

/// f_f = F τ̂_reac (eq. 4), then the laws, which add F's two partial sums while they are still in registers.
///
/// This and [`gain_and_output`] are kept out of line on purpose. Inlined into the cycle, LLVM keeps values of the
/// other passes live across the mat-vec and spills its accumulators to the stack, a load and a store per column
/// and block: with the mat-vecs inlined the cycle took 1.09–1.18 of its time at M = 18 (interleaved A/B rounds in
/// one process), and LLVM's own inlining choice flips with small changes elsewhere in the cycle.
#[inline(never)]
fn force_and_laws<const M: usize>(plan: &Plan<M>, tel: &mut Telemetry<M>) {
    let (first, second) = linalg::mat_vec_parts(&plan.force_map.cols, &tel.tau_reac);
    lanes::run::<M, _>(&mut Laws::<M, true> {
        plan,
        first: &first,
        second: &second,
        tel,
    });
}

/// τ = K u + τ̂_dis, saturated ([`Output`]), with K's two partial sums added in the output pass, so that K u never
/// goes through memory. Out of line, as [`force_and_laws`] says. Returns (saturated, non-finite).
#[inline(never)]
fn gain_and_output<const M: usize>(
    plan: &Plan<M>,
    cmd: &mut TorqueCommand<M>,
    tel: &mut Telemetry<M>,
    new: &mut ObserverBank<M>,
) -> (bool, bool) {
    let (first, second) = linalg::mat_vec_parts(&plan.gain.cols, &tel.u_f);
    let mut out = Output::<M, true> {
        plan,
        first: &first,
        second: &second,
        cmd,
        tel,
        new,
        saturated: false,
        non_finite: false,
    };
    lanes::run::<M, _>(&mut out);
    (out.saturated, out.non_finite)
}

/// [`force_and_laws`] in the factored form: f_f = G′ (−B^{-T} τ̂_reac), then the same laws pass.
#[inline(never)]
fn factored_force_and_laws<const M: usize>(plan: &Plan<M>, tel: &mut Telemetry<M>) {
    let f = factored::forces(plan, &tel.tau_reac);
    lanes::run::<M, _>(&mut Laws::<M, false> {
        plan,
        first: &f,
        second: &f,
        tel,
    });
}

/// [`gain_and_output`] in the factored form: K u = M_n B⁻¹ A′⁻¹ u, then the same output pass.
#[inline(never)]
fn factored_gain_and_output<const M: usize>(
    plan: &Plan<M>,
    cmd: &mut TorqueCommand<M>,
    tel: &mut Telemetry<M>,
    new: &mut ObserverBank<M>,
) -> (bool, bool) {
    let ku = factored::gain(plan, &tel.u_f);
    let mut out = Output::<M, false> {
        plan,
        first: &ku,
        second: &ku,
        cmd,
        tel,
        new,
        saturated: false,
        non_finite: false,
    };
    lanes::run::<M, _>(&mut out);
    (out.saturated, out.non_finite)
}

/// Loads lanes i.. of an array.
///
/// # Safety
/// `i` plus the lanes of L must be at most M.
#[inline(always)]
unsafe fn ld<L: Lane, const M: usize>(a: &[f64; M], i: usize) -> L {
    // SAFETY: the caller keeps i + lanes ≤ M.
    unsafe { L::load(a.as_ptr().add(i)) }
}

/// Stores lanes i.. of an array.
///
/// # Safety
/// As for [`ld`].
#[inline(always)]
unsafe fn st<L: Lane, const M: usize>(v: L, a: &mut [f64; M], i: usize) {
    // SAFETY: the caller keeps i + lanes ≤ M.
    unsafe { v.store(a.as_mut_ptr().add(i)) }
}

/// Both observers (the recursions in [`cycle`]'s doc), a lane a motor. The new estimates go into the
/// telemetry record and the bank being written; they become the observers' state only if the cycle commits.
struct Observers<'a, const M: usize> {
    state: &'a MotorState<M>,
    plan: &'a Plan<M>,
    old: &'a ObserverBank<M>,
    new: &'a mut ObserverBank<M>,
    tel: &'a mut Telemetry<M>,
    per_period: f64,
    dob_alpha: f64,
    rfob_alpha: f64,
}

impl<const M: usize> Pass for Observers<'_, M> {
    #[inline(always)]
    unsafe fn at<L: Lane>(&mut self, i: usize) {
        let (s, p, old) = (self.state, self.plan, self.old);
        let mp = &p.motors;
        // SAFETY (every ld and st): the caller keeps i + lanes ≤ M, the length of every array here.
        unsafe {
            let w: L = ld(&s.omega, i);
            let dw = w.sub(ld(&old.omega_prev, i)).mul(L::splat(self.per_period));
            st(w, &mut self.new.omega_prev, i);
            let tau_prev: L = ld(&old.tau_prev, i);
            let e = ld::<L, M>(&mp.inertia_rate, i).neg_mul_add(dw, tau_prev);
            let dis_old: L = ld(&old.tau_dis, i);
            let dis = L::splat(self.dob_alpha).mul_add(e.sub(dis_old), dis_old);
            st(dis, &mut self.tel.tau_dis, i);
            st(dis, &mut self.new.tau_dis, i);
            let sign = L::splat(-1.0)
                .max(L::splat(1.0).min(w.mul(L::splat(p.observer.friction_inv_epsilon))));
            let known = ld::<L, M>(&mp.coulomb, i).mul_add(
                sign,
                ld::<L, M>(&mp.viscous, i).mul_add(w, ld(&mp.known_bias, i)),
            );
            let e_f = ld::<L, M>(&mp.rfob_inertia_rate, i).neg_mul_add(dw, tau_prev);
            let reac_old: L = ld(&old.tau_reac, i);
            let reac = L::splat(self.rfob_alpha).mul_add(e_f.sub(known).sub(reac_old), reac_old);
            st(reac, &mut self.tel.tau_reac, i);
            st(reac, &mut self.new.tau_reac, i);
        }
    }
}

/// The function laws, a lane a function: u = a_ff + K_p (x_ref − x) + K_v (v_ref − ẋ) + K_f (f − f_ref), with the
/// constant part folded into u_bias. The pass also completes f = F τ̂_reac from its partial sums and records it.
/// `SPLIT`: f comes in two partial sums (the dense form's mat-vec), or whole in `first` (the factored form's, whose
/// `second` is then not read: no array of zeros is cleared, loaded and added).
struct Laws<'a, const M: usize, const SPLIT: bool> {
    plan: &'a Plan<M>,
    /// F τ̂_reac as [`linalg::mat_vec_parts`] returns it.
    first: &'a [f64; M],
    second: &'a [f64; M],
    tel: &'a mut Telemetry<M>,
}

impl<const M: usize, const SPLIT: bool> Pass for Laws<'_, M, SPLIT> {
    #[inline(always)]
    unsafe fn at<L: Lane>(&mut self, i: usize) {
        let (f, t) = (&self.plan.functions, &mut *self.tel);
        // SAFETY: as in `Observers::at`.
        unsafe {
            let pd = ld::<L, M>(&f.kv, i).neg_mul_add(
                ld(&t.v_f, i),
                ld::<L, M>(&f.kp, i).neg_mul_add(ld(&t.x_f, i), ld(&f.u_bias, i)),
            );
            let ff = if SPLIT {
                ld::<L, M>(self.first, i).add(ld(self.second, i))
            } else {
                ld::<L, M>(self.first, i)
            };
            st(ff, &mut t.f_f, i);
            let u = ld::<L, M>(&f.kf, i).mul_add(ff, pd);
            st(u, &mut t.u_f, i);
        }
    }
}

/// τ = K u + τ̂_dis (the DOB term scaled by the ablation switch), saturated at ±τ_max, into the command, the
/// telemetry and the bank being written. `SPLIT` as for [`Laws`].
struct Output<'a, const M: usize, const SPLIT: bool> {
    plan: &'a Plan<M>,
    /// K u as [`linalg::mat_vec_parts`] returns it.
    first: &'a [f64; M],
    second: &'a [f64; M],
    cmd: &'a mut TorqueCommand<M>,
    tel: &'a mut Telemetry<M>,
    new: &'a mut ObserverBank<M>,
    saturated: bool,
    non_finite: bool,
}

impl<const M: usize, const SPLIT: bool> Pass for Output<'_, M, SPLIT> {
    #[inline(always)]
    unsafe fn at<L: Lane>(&mut self, i: usize) {
        let p = self.plan;
        // SAFETY: as in `Observers::at`.
        unsafe {
            let ku = if SPLIT {
                ld::<L, M>(self.first, i).add(ld(self.second, i))
            } else {
                ld::<L, M>(self.first, i)
            };
            let t = L::splat(p.observer.dob_gain).mul_add(ld(&self.tel.tau_dis, i), ku);
            let limit: L = ld(&p.motors.tau_max, i);
            // The limit first: a NaN t passes through both (x86 min/max), so the test below still sees it.
            let out = limit.neg().max(limit.min(t));
            self.non_finite |= t.any_non_finite();
            self.saturated |= out.any_ne(t);
            // Written where it is needed, not copied there after the test: a safe output overwrites both.
            st(out, &mut self.cmd.tau, i);
            st(out, &mut self.tel.tau, i);
            st(out, &mut self.new.tau_prev, i);
        }
    }
}

fn safe_output<const M: usize>(
    obs: &mut ObserverState<M>,
    cmd: &mut TorqueCommand<M>,
    tel: &mut Telemetry<M>,
) {
    obs.resync = obs.primed;
    *cmd.tau = [0.0; M];
    cmd.status = STATUS_SAFE_OUTPUT;
    *tel.tau = [0.0; M];
    tel.status = STATUS_SAFE_OUTPUT;
}
