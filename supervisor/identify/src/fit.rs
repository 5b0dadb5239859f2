//! The fit (docs/calibration.md, "The fit"): the DOB's filter replayed over the regressors, a least-squares
//! problem solved by QR as the rows stream past, and an SVD that decides what the excitation pinned down.
//!
//! **Replaying the filter.** The kernel's DOB is d_n = d_{n−1} + α (e_n − d_{n−1}). With the regressors φ_n
//! filtered by the same recursion from zero at cycle n0, r_n = r_{n−1} + α (φ_n − r_{n−1}), linearity gives exactly
//!
//!   d_n − (1 − α)^{n−n0} d_{n0} = θ · r_n
//!
//! for every n after n0. So the estimate needs no warm-up and no approximation, and a cycle where the equation
//! does not hold (a late command, a stop, a lost record) only restarts the replay there: d at that cycle becomes
//! the new d_{n0}.
//!
//! **Noise in the regressors.** The observer forms e_n = τ_{n−1} − J_n a_n from the measured speeds, so its
//! estimate carries the speed sensors' noise, differenced. Regressors built from the same samples would carry the
//! same noise, and a least-squares fit whose regressors are noisy is biased toward zero (errors in variables). So
//! the regressors are built from angles and speeds averaged over a centred window (±`smoothing` cycles), and
//! what the observer's own use of the noisy acceleration adds, J_n (a_smoothed − a_measured) filtered like the
//! rest, is known and taken out of the measured side. The equation stays exact up to the window's smoothing of
//! the true motion, which at the excitation's frequencies is of order (2π f · window)² / 6, below 1e-4.
//!
//! **Units.** The unknowns are δ_p = (p − p_nominal) / scale_p, so that every direction of the parameter space is
//! measured in fractions of the parameters' own size. A direction whose standard error exceeds the tolerance
//! (5 % of that size by default) is not identified: the solution keeps no component along it (truncated SVD), so
//! a parameter that only such directions move stays at its nominal value, and one that they move in part is
//! reported as identified only in combination with the others.
//!
//! **Standard errors** come from the spread of the scores A_bᵀe over contiguous blocks of the recording (a
//! cluster-robust sandwich, (AᵀA)⁺ Σ_b A_bᵀe_b e_bᵀA_b (AᵀA)⁺): the filtered rows are far from independent, and
//! blocks much longer than the observer's time constant carry their correlation inside them. Sensor noise also
//! sits in the regressors (the accelerations are differences of measured speeds), which biases the weak
//! directions a little; docs/calibration.md gives the figures.

use crate::IdentifyError;
use crate::model::{Layout, MASSES, NominalModel, PER_MOTOR, Parameter, Regressors, nominal_part};
use crate::recording::{FLAG_COMMAND_LATE, FLAG_STOPPED, Samples};
use faer::Mat;
use serde::Serialize;

/// How the fit runs.
#[derive(Debug, Clone, PartialEq)]
pub struct FitSettings {
    /// A row every this many cycles: the filtered regressors move at g_dis, far below the cycle rate.
    pub decimate: usize,
    /// The largest standard error, in fractions of the parameters' scale, at which a direction counts as
    /// identified.
    pub tolerance: f64,
    /// Rows gathered before each QR update.
    pub chunk_rows: usize,
    /// A point of the figure's traces every this many cycles.
    pub trace_every: usize,
    /// Contiguous blocks the recording is cut into for the standard errors (each must be much longer than the
    /// observer's time constant 1/g_dis).
    pub blocks: usize,
    /// Half-width, in cycles, of the centred window the regressors' angles and speeds are averaged over (see
    /// "Noise in the regressors" above); 0 uses the samples as they are.
    pub smoothing: usize,
    /// Cycles where a motor turns slower than this [rad/s] are left out (the replay restarts after them): near
    /// standstill friction is not the model's Coulomb and viscous law (stiction, the Stribeck hump).
    pub min_speed: f64,
}

impl Default for FitSettings {
    fn default() -> Self {
        FitSettings {
            decimate: 10,
            tolerance: 0.05,
            chunk_rows: 4096,
            trace_every: 50,
            blocks: 32,
            smoothing: 3,
            // 5× the simulated plant's Stribeck speed; the default excitation passes below it as its motors spin up
            // and at a few moments later (about 7 % of its cycles, docs/calibration.md)
            min_speed: 10.0,
        }
    }
}

/// Whether the excitation pinned a parameter down.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    /// Its value is the fit's.
    Identified,
    /// The excitation moved it only together with others (`combined_with`): the fit fixes their combination,
    /// and its value is the nominal one moved least to match it.
    InCombination,
    /// The excitation did not move it: its value is the nominal one.
    NotIdentifiable,
}

/// One parameter's result.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Estimate {
    pub name: String,
    pub parameter: Parameter,
    pub unit: &'static str,
    pub nominal: f64,
    pub identified: f64,
    /// One standard error of `identified` (0 where not identifiable).
    pub std_error: f64,
    pub status: Status,
    /// For `InCombination`: the parameters it is tied to.
    pub combined_with: Vec<String>,
}

/// A linear combination of parameters that the fit reports on its own, with its standard error.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Combination {
    pub name: String,
    pub meaning: String,
    pub unit: &'static str,
    pub nominal: f64,
    pub identified: f64,
    pub std_error: f64,
    pub identifiable: bool,
}

/// A direction of parameter space the excitation did not pin down.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Unidentified {
    /// Standard error along it, in fractions of the parameters' scale.
    pub std_error: f64,
    /// The parameters it moves, with their weights (squares of the direction's components, summing to 1),
    /// largest first, those above 1 %.
    pub parameters: Vec<(String, f64)>,
}

/// Per motor: the observer's estimate and the model's prediction of it, for the figure.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Trace {
    pub t: Vec<f64>,
    pub measured: Vec<Vec<f64>>,
    pub predicted: Vec<Vec<f64>>,
}

/// What a fit found.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Identification {
    pub motors: usize,
    pub cycles: usize,
    pub duration_s: f64,
    /// Rows of the least-squares problem.
    pub rows: usize,
    /// Where the replay restarted (late commands, stops, lost cycles, the end of a slow stretch), the start
    /// included.
    pub restarts: usize,
    /// Cycles left out because a motor turned slower than `min_speed` [rad/s] ([`FitSettings::min_speed`]).
    pub slow_cycles: usize,
    pub min_speed: f64,
    /// Of the fitted rows: RMS of the observer's estimate, and of what the model leaves of it [N·m].
    pub observer_rms: f64,
    pub residual_rms: f64,
    pub residual_rms_per_motor: Vec<f64>,
    /// σ_max / σ_min of the excitation over all parameters (in their scales), and over the identified directions.
    pub condition: f64,
    pub condition_identified: f64,
    pub directions: usize,
    pub directions_identified: usize,
    /// Contiguous blocks of rows whose scores give the standard errors.
    pub blocks: usize,
    pub tolerance: f64,
    pub parameters: Vec<Estimate>,
    /// What gravity depends on: the fit reports these even where the single masses are not identifiable.
    pub combinations: Vec<Combination>,
    pub unidentified: Vec<Unidentified>,
    #[serde(skip)]
    pub trace: Trace,
}

impl Identification {
    pub fn estimate(&self, p: Parameter) -> Option<&Estimate> {
        self.parameters.iter().find(|e| e.parameter == p)
    }
}

/// Per-motor state of the replayed filter.
struct Replay {
    alpha: f64,
    local: Vec<[f64; PER_MOTOR]>,
    masses: Vec<[f64; 4]>,
    /// The filtered J_n (a_smoothed − a_measured): what the observer's own use of the noisy acceleration adds.
    correction: Vec<f64>,
    start: Vec<f64>,
    decay: f64,
}

/// One row of the problem before scaling: the motor, its filtered regressors, the measured estimate and the part
/// the restart's initial condition explains.
struct Row<'a> {
    sample: usize,
    motor: usize,
    local: &'a [f64; PER_MOTOR],
    masses: &'a [f64; 4],
    measured: f64,
    /// The part of `measured` the model does not fit: the restart's initial condition and the correction.
    known: f64,
}

/// The samples' angles and speeds averaged over a centred window that stays inside the run of consecutive ticks,
/// so that it never reaches across a gap and stays zero-phase (the window shrinks symmetrically at the ends).
struct Smoother<'a> {
    samples: &'a Samples,
    half: usize,
    /// Per sample: the first and one past the last index of its run of consecutive ticks.
    runs: Vec<(usize, usize)>,
}

impl<'a> Smoother<'a> {
    fn new(samples: &'a Samples, half: usize) -> Self {
        let len = samples.len();
        let mut runs = vec![(0, 0); len];
        let mut start = 0;
        for i in 0..=len {
            if i == len || (i > 0 && samples.ticks[i] != samples.ticks[i - 1] + 1) {
                for r in runs.iter_mut().take(i).skip(start) {
                    *r = (start, i);
                }
                start = i;
            }
        }
        Smoother {
            samples,
            half,
            runs,
        }
    }

    fn at(&self, i: usize, theta: &mut [f64], omega: &mut [f64]) {
        let (lo, hi) = self.runs[i];
        let k = self.half.min(i - lo).min(hi - 1 - i);
        theta.fill(0.0);
        omega.fill(0.0);
        for j in i - k..=i + k {
            for (t, x) in theta.iter_mut().zip(self.samples.theta(j)) {
                *t += x;
            }
            for (w, x) in omega.iter_mut().zip(self.samples.omega(j)) {
                *w += x;
            }
        }
        let inv = 1.0 / (2 * k + 1) as f64;
        theta.iter_mut().for_each(|t| *t *= inv);
        omega.iter_mut().for_each(|w| *w *= inv);
    }
}

/// Replays the DOB's filter over `samples`, calling `row` every `decimate` cycles for every motor. Returns the
/// number of restarts and of the cycles left out as slow.
fn replay(
    n: &NominalModel,
    samples: &Samples,
    settings: &FitSettings,
    mut row: impl FnMut(Row<'_>),
) -> (usize, usize) {
    let decimate = settings.decimate.max(1);
    let smoothing = settings.smoothing;
    let slow = |i: usize| {
        samples
            .omega(i)
            .iter()
            .any(|w| w.abs() < settings.min_speed)
    };
    let m = n.motors();
    let ts = n.sample_period_s;
    let smoother = Smoother::new(samples, smoothing);
    let (mut th0, mut w0, mut th1, mut w1) =
        (vec![0.0; m], vec![0.0; m], vec![0.0; m], vec![0.0; m]);
    let mut r = Replay {
        alpha: n.dob_alpha(),
        local: vec![[0.0; PER_MOTOR]; m],
        masses: vec![[0.0; 4]; m],
        correction: vec![0.0; m],
        start: vec![0.0; m],
        decay: 1.0,
    };
    let mut phi = Regressors::zeros(m);
    let (mut restarts, mut slow_cycles) = (0, 0);
    let mut was_slow = false;
    for i in 0..samples.len() {
        let is_slow = slow(i);
        slow_cycles += is_slow as usize;
        let broken = i == 0
            || samples.ticks[i] != samples.ticks[i - 1] + 1
            || samples.flags[i] & (FLAG_COMMAND_LATE | FLAG_STOPPED) != 0
            || samples.flags[i - 1] & FLAG_STOPPED != 0
            || is_slow
            || was_slow;
        if broken {
            // a slow stretch counts once, where the replay starts again after it
            restarts += !is_slow as usize;
            was_slow = is_slow;
            r.local.iter_mut().for_each(|v| *v = [0.0; PER_MOTOR]);
            r.masses.iter_mut().for_each(|v| *v = [0.0; 4]);
            r.correction.fill(0.0);
            r.start.copy_from_slice(samples.tau_dis(i));
            r.decay = 1.0;
            smoother.at(i, &mut th1, &mut w1);
            continue;
        }
        std::mem::swap(&mut th0, &mut th1);
        std::mem::swap(&mut w0, &mut w1);
        smoother.at(i, &mut th1, &mut w1);
        crate::model::regressors(n, &th0, &w0, &th1, &w1, ts, &mut phi);
        let a = r.alpha;
        let (wm0, wm1) = (samples.omega(i - 1), samples.omega(i));
        for k in 0..m {
            let da = ((w1[k] - w0[k]) - (wm1[k] - wm0[k])) / ts;
            r.correction[k] += a * (n.inertia[k] * da - r.correction[k]);
            for (f, x) in r.local[k].iter_mut().zip(&phi.local[k]) {
                *f += a * (x - *f);
            }
            for (f, x) in r.masses[k].iter_mut().zip(&phi.masses[k]) {
                *f += a * (x - *f);
            }
        }
        r.decay *= 1.0 - a;
        if samples.ticks[i].is_multiple_of(decimate as u64) {
            let d = samples.tau_dis(i);
            for (k, &measured) in d.iter().enumerate() {
                row(Row {
                    sample: i,
                    motor: k,
                    local: &r.local[k],
                    masses: &r.masses[k],
                    measured,
                    known: r.decay * r.start[k] + r.correction[k],
                });
            }
        }
    }
    (restarts, slow_cycles)
}

/// The row's entries in the scaled unknowns: (column, value) for the motor's three and the four masses, and the
/// right-hand side with the nominal part and the initial condition taken out.
fn scaled(
    row: &Row<'_>,
    layout: &Layout,
    offsets: &[f64],
    scales: &[f64],
) -> ([(usize, f64); PER_MOTOR + 4], f64) {
    let mut cols = [(0, 0.0); PER_MOTOR + 4];
    let mut rhs = row.measured - row.known;
    for (c, (col, x)) in cols.iter_mut().zip(row.local).enumerate() {
        let j = PER_MOTOR * row.motor + c;
        *col = (j, x * scales[j]);
        rhs -= x * offsets[j];
    }
    for p in 0..4 {
        let j = layout.masses_at() + p;
        cols[PER_MOTOR + p] = (j, row.masses[p] * scales[j]);
        rhs -= row.masses[p] * offsets[j];
    }
    (cols, rhs)
}

/// Streams rows into the R factor of [A | b].
struct StreamingQr {
    width: usize,
    r: Mat<f64>,
    chunk: Mat<f64>,
    filled: usize,
    rows: usize,
}

impl StreamingQr {
    fn new(unknowns: usize, chunk_rows: usize) -> Self {
        let width = unknowns + 1;
        StreamingQr {
            width,
            r: Mat::zeros(width, width),
            chunk: Mat::zeros(width + chunk_rows, width),
            filled: 0,
            rows: 0,
        }
    }

    fn push(&mut self, cols: &[(usize, f64)], rhs: f64) {
        let i = self.width + self.filled;
        for j in 0..self.width {
            self.chunk[(i, j)] = 0.0;
        }
        for &(j, v) in cols {
            self.chunk[(i, j)] = v;
        }
        self.chunk[(i, self.width - 1)] = rhs;
        self.filled += 1;
        self.rows += 1;
        if self.width + self.filled == self.chunk.nrows() {
            self.flush();
        }
    }

    fn flush(&mut self) {
        if self.filled == 0 {
            return;
        }
        let w = self.width;
        for i in 0..w {
            for j in 0..w {
                self.chunk[(i, j)] = self.r[(i, j)];
            }
        }
        let used = self.chunk.as_ref().subrows(0, w + self.filled);
        let qr = used.qr();
        let r = qr.thin_R();
        for i in 0..w {
            for j in 0..w {
                self.r[(i, j)] = if j >= i { r[(i, j)] } else { 0.0 };
            }
        }
        self.filled = 0;
    }
}

/// The variance of a linear combination of the scaled unknowns, given as its coefficient per unknown.
type VarianceOf<'a> = dyn Fn(&dyn Fn(usize) -> f64) -> f64 + 'a;

/// Fits the model's parameters to a recording.
pub fn identify(
    n: &NominalModel,
    samples: &Samples,
    settings: &FitSettings,
) -> Result<Identification, IdentifyError> {
    let m = n.motors();
    if samples.motors != m {
        return Err(IdentifyError::Mismatch(format!(
            "the recording has {} motors and the role {m}",
            samples.motors
        )));
    }
    let layout = Layout { motors: m };
    let p = layout.len();
    let (offsets, scales) = nominal_part(n, &layout);
    let decimate = settings.decimate.max(1);

    // Pass 1: the R factor of the scaled problem.
    let mut qr = StreamingQr::new(p, settings.chunk_rows.max(64));
    let mut sum_measured = 0.0;
    let (restarts, slow_cycles) = replay(n, samples, settings, |row| {
        let (cols, rhs) = scaled(&row, &layout, &offsets, &scales);
        qr.push(&cols, rhs);
        sum_measured += row.measured * row.measured;
    });
    qr.flush();
    let rows = qr.rows;
    if rows < 2 * p {
        return Err(IdentifyError::TooShort {
            rows,
            needed: 2 * p,
        });
    }
    let r = qr.r.as_ref().submatrix(0, 0, p, p).to_owned();
    let z: Vec<f64> = (0..p).map(|i| qr.r[(i, p)]).collect();

    let svd = r.svd().map_err(|_| {
        IdentifyError::Numerics("the SVD of the excitation's R factor did not converge".into())
    })?;
    let sigma: Vec<f64> = (0..p).map(|k| svd.S()[k]).collect();
    let (u, v) = (svd.U(), svd.V());
    let uz: Vec<f64> = (0..p)
        .map(|k| (0..p).map(|i| u[(i, k)] * z[i]).sum())
        .collect();
    let numerical = sigma[0] * f64::EPSILON * p as f64;
    let solve = |keep: &[bool]| -> Vec<f64> {
        let mut delta = vec![0.0; p];
        for k in 0..p {
            if keep[k] {
                let c = uz[k] / sigma[k];
                for (j, d) in delta.iter_mut().enumerate() {
                    *d += v[(j, k)] * c;
                }
            }
        }
        delta
    };

    // Pass 2: the scores A_bᵀ e of contiguous blocks of rows, at the solution that keeps every numerically present
    // direction. Their spread gives the covariance of the estimate without assuming the residuals independent: the
    // observer's filter makes neighbouring rows share their noise over about 1/g_dis, far shorter than a block.
    let provisional: Vec<bool> = sigma.iter().map(|&s| s > numerical).collect();
    let delta0 = solve(&provisional);
    let blocks = settings.blocks.max(2);
    let block_len = samples.len().div_ceil(blocks).max(1);
    let mut scores = vec![vec![0.0; p]; blocks];
    replay(n, samples, settings, |row| {
        let (cols, rhs) = scaled(&row, &layout, &offsets, &scales);
        let e = rhs - cols.iter().map(|&(j, x)| x * delta0[j]).sum::<f64>();
        let g = &mut scores[(row.sample / block_len).min(blocks - 1)];
        for &(j, x) in &cols {
            g[j] += x * e;
        }
    });
    // W = Vᵀ G V, G = B/(B−1) Σ_b g_b g_bᵀ: the scores' covariance in the SVD's basis. The component c_k = u_kᵀz/σ_k
    // of the solution along v_k then has covariance W_kl / (σ_k² σ_l²).
    let projected: Vec<Vec<f64>> = scores
        .iter()
        .map(|g| {
            (0..p)
                .map(|k| (0..p).map(|j| v[(j, k)] * g[j]).sum())
                .collect()
        })
        .collect();
    let small_sample = blocks as f64 / (blocks as f64 - 1.0);
    let w = |k: usize, l: usize| -> f64 {
        small_sample * projected.iter().map(|g| g[k] * g[l]).sum::<f64>()
    };
    let mut cov = vec![vec![0.0; p]; p];
    for k in 0..p {
        for l in k..p {
            if provisional[k] && provisional[l] {
                let c = w(k, l) / (sigma[k] * sigma[k] * sigma[l] * sigma[l]);
                cov[k][l] = c;
                cov[l][k] = c;
            }
        }
    }
    // Which directions the excitation pins down: those whose standard error is within the tolerance.
    let direction_error: Vec<f64> = (0..p)
        .map(|k| {
            if provisional[k] {
                cov[k][k].sqrt()
            } else {
                f64::INFINITY
            }
        })
        .collect();
    let keep: Vec<bool> = (0..p)
        .map(|k| provisional[k] && direction_error[k] <= settings.tolerance)
        .collect();
    let kept = keep.iter().filter(|&&k| k).count();
    let delta = solve(&keep);
    // The variance of a linear combination a·δ over the kept directions.
    let variance_of = |a: &dyn Fn(usize) -> f64| -> f64 {
        let along: Vec<f64> = (0..p)
            .map(|k| (0..p).map(|j| a(j) * v[(j, k)]).sum())
            .collect();
        let mut var = 0.0;
        for k in (0..p).filter(|&k| keep[k]) {
            for l in (0..p).filter(|&l| keep[l]) {
                var += along[k] * along[l] * cov[k][l];
            }
        }
        var.max(0.0)
    };
    // Per parameter: value, standard error, and how much of it lies in what was not identified.
    let mut parameters = Vec::with_capacity(p);
    let dropped: Vec<usize> = (0..p).filter(|&k| !keep[k]).collect();
    for (j, param) in layout.parameters().enumerate() {
        let loading: f64 = dropped.iter().map(|&k| v[(j, k)].powi(2)).sum();
        let variance = variance_of(&|i| if i == j { 1.0 } else { 0.0 });
        let nominal = param.nominal(n);
        let (status, identified, std_error) = if loading < 1e-3 {
            (
                Status::Identified,
                nominal + scales[j] * delta[j],
                scales[j] * variance.sqrt(),
            )
        } else if loading > 1.0 - 1e-3 {
            (Status::NotIdentifiable, nominal, 0.0)
        } else {
            (
                Status::InCombination,
                nominal + scales[j] * delta[j],
                scales[j] * variance.sqrt(),
            )
        };
        let combined_with = if status == Status::InCombination {
            let mut with: Vec<String> = Vec::new();
            for &k in &dropped {
                if v[(j, k)].powi(2) < 0.01 {
                    continue;
                }
                for (o, other) in layout.parameters().enumerate() {
                    if o != j && v[(o, k)].powi(2) >= 0.01 && !with.contains(&other.name()) {
                        with.push(other.name());
                    }
                }
            }
            with
        } else {
            Vec::new()
        };
        parameters.push(Estimate {
            name: param.name(),
            parameter: param,
            unit: param.unit(),
            nominal,
            identified,
            std_error,
            status,
            combined_with,
        });
    }

    let unidentified = dropped
        .iter()
        .map(|&k| {
            let mut ps: Vec<(String, f64)> = layout
                .parameters()
                .enumerate()
                .map(|(j, par)| (par.name(), v[(j, k)].powi(2)))
                .filter(|(_, w)| *w >= 0.01)
                .collect();
            ps.sort_by(|a, b| b.1.total_cmp(&a.1));
            Unidentified {
                std_error: direction_error[k],
                parameters: ps,
            }
        })
        .collect();

    let combinations = gravity_combinations(n, &layout, &scales, &delta, &keep, v, &variance_of);

    // Pass 3: residuals per motor and the traces, at the final solution.
    let mut sq = vec![0.0; m];
    let mut count = vec![0usize; m];
    let mut trace = Trace {
        t: Vec::new(),
        measured: vec![Vec::new(); m],
        predicted: vec![Vec::new(); m],
    };
    let every = settings.trace_every.max(decimate) as u64 / decimate as u64 * decimate as u64;
    replay(n, samples, settings, |row| {
        let (cols, rhs) = scaled(&row, &layout, &offsets, &scales);
        let fitted = cols.iter().map(|&(j, x)| x * delta[j]).sum::<f64>();
        let e = rhs - fitted;
        sq[row.motor] += e * e;
        count[row.motor] += 1;
        if samples.ticks[row.sample].is_multiple_of(every.max(1)) {
            if row.motor == 0 {
                trace
                    .t
                    .push(samples.ticks[row.sample] as f64 * n.sample_period_s);
            }
            trace.measured[row.motor].push(row.measured);
            trace.predicted[row.motor].push(row.measured - e);
        }
    });
    let per_motor: Vec<f64> = sq
        .iter()
        .zip(&count)
        .map(|(s, &c)| (s / c.max(1) as f64).sqrt())
        .collect();
    let total = sq.iter().sum::<f64>() / count.iter().sum::<usize>().max(1) as f64;
    let kept_sigma: Vec<f64> = (0..p).filter(|&k| keep[k]).map(|k| sigma[k]).collect();
    Ok(Identification {
        motors: m,
        cycles: samples.len(),
        duration_s: samples.len() as f64 * n.sample_period_s,
        rows,
        restarts,
        slow_cycles,
        min_speed: settings.min_speed,
        observer_rms: (sum_measured / rows as f64).sqrt(),
        residual_rms: total.sqrt(),
        residual_rms_per_motor: per_motor,
        condition: sigma[0] / sigma[p - 1],
        condition_identified: kept_sigma.first().copied().unwrap_or(0.0)
            / kept_sigma.last().copied().unwrap_or(f64::INFINITY),
        directions: p,
        directions_identified: kept,
        blocks,
        tolerance: settings.tolerance,
        parameters,
        combinations,
        unidentified,
        trace,
    })
}

/// The two mass combinations arm gravity depends on (docs/control.md §3): the shoulder carries
/// L1 (m1/2 + m2 + m_t) cos q2 + L2 (m2/2 + m_t) cos(q2 + q3), the elbow the second term alone.
fn gravity_combinations(
    n: &NominalModel,
    layout: &Layout,
    scales: &[f64],
    delta: &[f64],
    keep: &[bool],
    v: faer::MatRef<'_, f64>,
    variance_of: &VarianceOf<'_>,
) -> Vec<Combination> {
    let at = layout.masses_at();
    let defs = [
        (
            "upper_arm_mass",
            "link1_mass/2 + link2_mass + tip_mass: what the shoulder's gravity torque sees through L1",
            [0.5, 1.0, 1.0, 0.0],
        ),
        (
            "forearm_mass",
            "link2_mass/2 + tip_mass: what both joints' gravity torques see through L2",
            [0.0, 0.5, 1.0, 0.0],
        ),
    ];
    let p = layout.len();
    defs.iter()
        .map(|(name, meaning, c)| {
            // the combination in the scaled unknowns
            let mut w = vec![0.0; p];
            for (q, &cq) in c.iter().enumerate() {
                w[at + q] = cq * scales[at + q];
            }
            let norm2: f64 = w.iter().map(|x| x * x).sum();
            let along = |k: usize| (0..p).map(|j| w[j] * v[(j, k)]).sum::<f64>();
            let lost: f64 = (0..p).filter(|&k| !keep[k]).map(|k| along(k).powi(2)).sum();
            let variance = variance_of(&|j| w[j]);
            let nominal: f64 = MASSES
                .iter()
                .zip(c)
                .map(|(mp, &cq)| cq * Parameter::Mass { mass: *mp }.nominal(n))
                .sum();
            let change: f64 = (0..p).map(|j| w[j] * delta[j]).sum();
            let identifiable = norm2 > 0.0 && lost / norm2 < 1e-3;
            Combination {
                name: name.to_string(),
                meaning: meaning.to_string(),
                unit: "kg",
                nominal,
                identified: if identifiable {
                    nominal + change
                } else {
                    nominal
                },
                std_error: if identifiable { variance.sqrt() } else { 0.0 },
                identifiable,
            }
        })
        .collect()
}
