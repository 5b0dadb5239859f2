//! Recordings of a run: CSV (one row per recorded instant) beside the summary.

use crate::in_process::Record;
use std::io::{BufWriter, Write};
use std::path::Path;

/// Writes `records` as CSV: time, step, plan version, then per function its position, RFOB force and the
/// operator's force in that coordinate, then the normal force at each tip and every motor's speed and torque.
pub fn write_csv(
    path: &Path,
    names: &[String],
    arms: usize,
    records: &[Record],
) -> std::io::Result<()> {
    let mut w = BufWriter::new(std::fs::File::create(path)?);
    write!(w, "t_s,step,plan_version")?;
    for n in names {
        write!(w, ",x_{n},f_{n},operator_{n},u_{n}")?;
    }
    for a in 0..arms {
        write!(w, ",normal_{}_n", rt_core::model::ArmName(a))?;
    }
    let motors = records.first().map_or(0, |r| r.omega.len());
    for m in 0..motors {
        write!(w, ",omega_{m},tau_{m}")?;
    }
    writeln!(w)?;
    for r in records {
        write!(w, "{:.5},{},{}", r.t, r.step, r.plan_version)?;
        for i in 0..names.len() {
            write!(
                w,
                ",{:.9e},{:.6e},{:.6e},{:.6e}",
                r.x_f[i], r.f_f[i], r.operator_f[i], r.u_f[i]
            )?;
        }
        for n in &r.normal {
            write!(w, ",{n:.6e}")?;
        }
        for (o, t) in r.omega.iter().zip(&r.tau) {
            write!(w, ",{o:.6e},{t:.6e}")?;
        }
        writeln!(w)?;
    }
    w.flush()
}
