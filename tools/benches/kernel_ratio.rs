//! The kernel-cycle target as a ratio that a shared, noisy machine cannot distort: one control cycle against one
//! bare M×M mat-vec, measured in interleaved batches (a batch of mat-vecs, then a batch of cycles, one round), and
//! the median of the per-round ratios reported. Load that comes and goes slows both sides of a round alike.
//!
//! Rounds go on for a window of wall time per size (`FBC_RATIO_SECONDS`, default 2 s, and at least 301 rounds).
//! At M = 18 a round lasts about 75 µs, so 301 rounds alone took 25 ms: one run's figure was then a snapshot of the
//! host, and runs a minute apart read 4.6 and 6.3. The line also gives the spread of the rounds (p10–p90), where
//! the other tenants' load shows: on a quiet host it is narrow, and rounds under load form a second, higher mode.
//!
//! The bare mat-vec is on plain `[[f64; M]; M]` columns. At M = 18 the plan's own columns are padded to 20 values
//! (plan ABI 8, [`fbc_contract::Column`]), which makes a mat-vec on them faster too, so that line also gives the
//! ratio against a mat-vec on those.
//!
//! A second line per size times the cycle's matrix passes alone, in the same rounds: x_f and ẋ_f through T, then
//! F on ẋ_f and K on that, each pass fed by the one before, as in the cycle. It is the part of the cycle no kernel
//! can skip while it fills the telemetry record, so the line splits the ratio into the matrix arithmetic and the
//! rest (observers, laws, output, the record), and shows which of the two the host's load moves. Unlike
//! consecutive cycles, which depend on each other through the observers, consecutive runs of the passes do not;
//! fed back that way (ω + 0·τ into the next T pass) they took 0.1–0.3 mat-vecs more at M = 18.
//!
//! Run: `cargo bench -p fbc-tools --bench kernel_ratio`.

use fbc_contract::{Column, Telemetry, TorqueCommand};
use fbc_kernel::linalg::{mat_vec, mat_vec_pair};
use fbc_kernel::{ObserverState, cycle};
use fbc_tools::fixtures::{paper_builder, running_state};
use std::hint::black_box;
use std::mem::size_of;
use std::time::{Duration, Instant};

/// The target at M = 18: a cycle in at most this many bare mat-vecs.
const TARGET_AT_18: f64 = 5.0;
/// The fewest rounds per size, however short the window.
const MIN_ROUNDS: usize = 301;
/// Warm-up rounds, not counted.
const WARM_UP: usize = 10;

/// The window per size, from `FBC_RATIO_SECONDS`.
fn window() -> Result<Duration, String> {
    match std::env::var("FBC_RATIO_SECONDS") {
        Err(_) => Ok(Duration::from_secs(2)),
        Ok(v) => v
            .parse::<f64>()
            .ok()
            .and_then(|s| Duration::try_from_secs_f64(s).ok())
            .ok_or(format!(
                "FBC_RATIO_SECONDS must be a number of seconds, not {v:?}"
            )),
    }
}

fn median(v: &mut [f64]) -> f64 {
    quantile(v, 0.5)
}

/// The q-quantile of v (nearest rank; sorts v).
fn quantile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// Plain `[[f64; M]; M]` columns, as docs/design.md, "Numerics" times them, 64-byte aligned: the issue's "bare M×M
/// mat-vec". At M = 18 its columns are 144 bytes apart, so every second one starts 16 bytes off a 32-byte line.
#[repr(C, align(64))]
struct Plain<const M: usize>([[f64; M]; M]);

/// A record placed where iceoryx2 places a payload in shared memory: 8 bytes past a 64-byte boundary, as far as the
/// type's alignment lets it. rt-core's command and telemetry are loaned samples; with 8-byte-aligned types the pool
/// gave `Telemetry<18>::x_f` at 8, 24, 40 and 56 mod 64 in turn, and `TorqueCommand<18>::tau` at 16 and 40, where a
/// `Box` would give 16-byte alignment.
#[repr(C, align(64))]
struct InSharedMemory<T> {
    _header: u64,
    record: T,
}

/// Times one size and prints its line; returns the median ratio.
fn measure<const M: usize>(window: Duration) -> f64 {
    let builder = paper_builder(M / 6, 1e-4).unwrap();
    let plan = builder.build_nominal::<M>(2).unwrap();
    let state = running_state::<M>(&builder);
    let mut obs = ObserverState::<M>::new();
    let mut cmd = Box::new(InSharedMemory {
        _header: 0,
        record: TorqueCommand::<M>::zeroed(),
    });
    let mut tel = Box::new(InSharedMemory {
        _header: 0,
        record: Telemetry::<M>::zeroed(),
    });
    let plain = Box::new(Plain(plan.gain.cols.map(|c| c.0)));
    // Where M is a multiple of four the plan's columns are plain ones, and the plan's own K is the reference: a copy
    // of it would be a second matrix for the cache to hold, which at 72 and 288 motors (41 KB and 663 KB a matrix)
    // made the copy's mat-vec 1.2× slower in rounds where the cycle had just evicted it.
    let padded_columns = size_of::<Column<M>>() != 8 * M;
    let x = state.omega;
    let mut y = [0.0; M];
    let (mut x_f, mut v_f, mut f_f, mut tau) = ([0.0; M], [0.0; M], [0.0; M], [0.0; M]);
    let batch = (200_000 / (M * M)).max(4);
    let (mut ratios, mut ratios_padded, mut cycles, mut matvecs, mut padded) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut passes, mut passes_ratios, mut rest_ratios) = (Vec::new(), Vec::new(), Vec::new());
    let mut start = Instant::now();
    for round in 0.. {
        if round == WARM_UP {
            start = Instant::now();
        }
        if round >= WARM_UP + MIN_ROUNDS && start.elapsed() >= window {
            break;
        }
        let t = Instant::now();
        for _ in 0..batch {
            if padded_columns {
                mat_vec(black_box(&plain.0), black_box(&x), &mut y);
            } else {
                mat_vec(black_box(&plan.gain.cols), black_box(&x), &mut y);
            }
            black_box(&y);
        }
        let mv = t.elapsed().as_nanos() as f64 / batch as f64;
        // the plan's own columns, timed apart only where they differ from plain ones
        let pv = if padded_columns {
            let t = Instant::now();
            for _ in 0..batch {
                mat_vec(black_box(&plan.gain.cols), black_box(&x), &mut y);
                black_box(&y);
            }
            t.elapsed().as_nanos() as f64 / batch as f64
        } else {
            mv
        };
        let t = Instant::now();
        for _ in 0..batch {
            cycle(
                black_box(&state),
                black_box(&plan),
                &mut obs,
                &mut cmd.record,
                &mut tel.record,
            );
            black_box(&cmd.record);
        }
        let cy = t.elapsed().as_nanos() as f64 / batch as f64;
        // after the cycle, so that the cycle's batch follows the mat-vec's as it did before this line was added
        let t = Instant::now();
        for _ in 0..batch {
            let (p, s) = (black_box(&plan), black_box(&state));
            mat_vec_pair(
                &p.jacobian,
                &p.x_f_intercept,
                &s.theta,
                &s.omega,
                &mut x_f,
                &mut v_f,
            );
            mat_vec(&p.force_map.cols, &v_f, &mut f_f);
            mat_vec(&p.gain.cols, &f_f, &mut tau);
            black_box((&x_f, &tau));
        }
        let mp = t.elapsed().as_nanos() as f64 / batch as f64;
        if round >= WARM_UP {
            ratios.push(cy / mv);
            passes.push(mp);
            passes_ratios.push(mp / mv);
            rest_ratios.push((cy - mp) / mv);
            ratios_padded.push(cy / pv);
            cycles.push(cy);
            matvecs.push(mv);
            padded.push(pv);
        }
    }
    let padded = if padded_columns {
        format!(
            "; on the plan's padded columns the mat-vec takes {:.1} ns, cycle / that {:.2}",
            median(&mut padded),
            median(&mut ratios_padded)
        )
    } else {
        String::new()
    };
    let rounds = ratios.len();
    let secs = start.elapsed().as_secs_f64();
    let ratio = median(&mut ratios);
    println!(
        "M = {M:>3}: cycle {:>9.1} ns, bare mat-vec {:>9.1} ns, cycle / mat-vec {:.2} (median of {rounds} interleaved \
         rounds in {secs:.1} s; p10–p90 {:.2}–{:.2}){padded}",
        median(&mut cycles),
        median(&mut matvecs),
        ratio,
        quantile(&mut ratios, 0.1),
        quantile(&mut ratios, 0.9),
    );
    println!(
        "         the matrix passes alone (T pair, F, K) {:>9.1} ns, {:.2} mat-vecs (p10–p90 {:.2}–{:.2}); the rest of \
         the cycle {:.2} mat-vecs (p10–p90 {:.2}–{:.2})",
        median(&mut passes),
        median(&mut passes_ratios),
        quantile(&mut passes_ratios, 0.1),
        quantile(&mut passes_ratios, 0.9),
        median(&mut rest_ratios),
        quantile(&mut rest_ratios, 0.1),
        quantile(&mut rest_ratios, 0.9),
    );
    ratio
}

/// What the core can issue per clock, so that the ratio can be read against the machine it was measured on: the
/// clock from a chain of dependent `imul`s (3 cycles each), then 12 independent 256-bit FMAs, loads (32-byte
/// aligned, and 16 bytes off, where every second one crosses a cache line) and stores per loop iteration.
#[cfg(target_arch = "x86_64")]
mod machine {
    use std::arch::asm;
    use std::time::Instant;

    fn clock_ghz() -> f64 {
        let n = 20_000_000u64;
        let t = Instant::now();
        // SAFETY: register-only arithmetic.
        unsafe {
            asm!("mov {x}, 3", "2:", "imul {x}, {x}", "imul {x}, {x}", "imul {x}, {x}", "imul {x}, {x}",
                 "dec {n}", "jnz 2b", x = out(reg) _, n = inout(reg) n => _, options(nostack));
        }
        (4 * 3 * n) as f64 / t.elapsed().as_nanos() as f64
    }

    macro_rules! twelve {
        ($name:ident, $($ins:literal),*) => {
            fn $name(n: u64, p: *mut f64) {
                // SAFETY: p points to 512 bytes (the caller's buffer) and every access is below p + 400.
                unsafe {
                    asm!("2:", $($ins,)* "dec {n}", "jnz 2b", n = inout(reg) n => _, p = in(reg) p,
                         out("ymm0") _, out("ymm1") _, out("ymm2") _, out("ymm3") _, out("ymm4") _,
                         out("ymm5") _, out("ymm6") _, out("ymm7") _, out("ymm8") _, out("ymm9") _,
                         out("ymm10") _, out("ymm11") _, out("ymm14") _, options(nostack));
                }
            }
        };
    }
    twelve!(
        fmas,
        "# {p} unused",
        "vfmadd231pd ymm0,ymm14,ymm14",
        "vfmadd231pd ymm1,ymm14,ymm14",
        "vfmadd231pd ymm2,ymm14,ymm14",
        "vfmadd231pd ymm3,ymm14,ymm14",
        "vfmadd231pd ymm4,ymm14,ymm14",
        "vfmadd231pd ymm5,ymm14,ymm14",
        "vfmadd231pd ymm6,ymm14,ymm14",
        "vfmadd231pd ymm7,ymm14,ymm14",
        "vfmadd231pd ymm8,ymm14,ymm14",
        "vfmadd231pd ymm9,ymm14,ymm14",
        "vfmadd231pd ymm10,ymm14,ymm14",
        "vfmadd231pd ymm11,ymm14,ymm14"
    );
    twelve!(
        loads,
        "vmovupd ymm0,[{p}]",
        "vmovupd ymm1,[{p}+32]",
        "vmovupd ymm2,[{p}+64]",
        "vmovupd ymm3,[{p}+96]",
        "vmovupd ymm4,[{p}+128]",
        "vmovupd ymm5,[{p}+160]",
        "vmovupd ymm6,[{p}+192]",
        "vmovupd ymm7,[{p}+224]",
        "vmovupd ymm8,[{p}+256]",
        "vmovupd ymm9,[{p}+288]",
        "vmovupd ymm10,[{p}+320]",
        "vmovupd ymm11,[{p}+352]"
    );
    twelve!(
        loads_off,
        "vmovupd ymm0,[{p}+16]",
        "vmovupd ymm1,[{p}+48]",
        "vmovupd ymm2,[{p}+80]",
        "vmovupd ymm3,[{p}+112]",
        "vmovupd ymm4,[{p}+144]",
        "vmovupd ymm5,[{p}+176]",
        "vmovupd ymm6,[{p}+208]",
        "vmovupd ymm7,[{p}+240]",
        "vmovupd ymm8,[{p}+272]",
        "vmovupd ymm9,[{p}+304]",
        "vmovupd ymm10,[{p}+336]",
        "vmovupd ymm11,[{p}+368]"
    );
    twelve!(
        stores,
        "vmovupd [{p}],ymm0",
        "vmovupd [{p}+32],ymm1",
        "vmovupd [{p}+64],ymm2",
        "vmovupd [{p}+96],ymm3",
        "vmovupd [{p}+128],ymm4",
        "vmovupd [{p}+160],ymm5",
        "vmovupd [{p}+192],ymm6",
        "vmovupd [{p}+224],ymm7",
        "vmovupd [{p}+256],ymm8",
        "vmovupd [{p}+288],ymm9",
        "vmovupd [{p}+320],ymm10",
        "vmovupd [{p}+352],ymm11"
    );

    #[repr(align(64))]
    struct Buf([f64; 64]);

    /// Prints what the core can issue now, `when` being "before" or "after" the measurements.
    pub fn report(when: &str) {
        let mut buf = Box::new(Buf([1.0; 64]));
        let p = buf.0.as_mut_ptr();
        let n = 5_000_000u64;
        let per_clock = |f: fn(u64, *mut f64), ghz: f64| {
            let t = Instant::now();
            f(n, p);
            12.0 * n as f64 / (t.elapsed().as_nanos() as f64 * ghz)
        };
        let ghz = clock_ghz();
        println!(
            "machine {when}: {ghz:.2} GHz; per clock: {:.2} FMAs, {:.2} loads, {:.2} loads when every second one crosses a \
             cache line, {:.2} stores (256-bit)",
            per_clock(fmas, ghz),
            per_clock(loads, ghz),
            per_clock(loads_off, ghz),
            per_clock(stores, ghz)
        );
    }
}

fn main() {
    let window = match window() {
        Ok(w) => w,
        Err(e) => {
            eprintln!("kernel_ratio: {e}");
            std::process::exit(2);
        }
    };
    #[cfg(target_arch = "x86_64")]
    machine::report("before");
    let at_18 = measure::<18>(window);
    measure::<72>(window);
    measure::<288>(window);
    #[cfg(target_arch = "x86_64")]
    machine::report("after");
    // The target: a cycle in at most 5 bare mat-vecs at M = 18.
    let verdict = if at_18 <= TARGET_AT_18 {
        "met"
    } else {
        "not met"
    };
    println!("target at M = 18, cycle / mat-vec ≤ {TARGET_AT_18}: {verdict} ({at_18:.2})");
}
