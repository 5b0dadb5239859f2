//! Recordings of a run: MCAP (readable in Foxglove and Rerun), and CSV (one row per recorded instant) beside it.

use crate::in_process::Record;
use std::io::{BufWriter, Write};
use std::path::Path;

/// Writes `records` as CSV: time, step, plan version, then per function its position, RFOB force and the
/// operator's force in that coordinate, then the normal force at each tip (`robots` names them) and every motor's
/// speed and torque, then the mask of limits in force and each limit's variable; for robots from URDF, last, each
/// tip's position and the operator's and the walls' force on it in the world.
pub fn write_csv(
    path: &Path,
    names: &[String],
    limit_names: &[String],
    robots: &[String],
    records: &[Record],
) -> std::io::Result<()> {
    let mut w = BufWriter::new(std::fs::File::create(path)?);
    write!(w, "t_s,step,plan_version")?;
    for n in names {
        write!(w, ",x_{n},f_{n},operator_{n},u_{n}")?;
    }
    for a in robots {
        write!(w, ",normal_{a}_n")?;
    }
    let motors = records.first().map_or(0, |r| r.omega.len());
    for m in 0..motors {
        write!(w, ",omega_{m},tau_{m}")?;
    }
    write!(w, ",active_limits")?;
    for n in limit_names {
        write!(w, ",limit_{n}")?;
    }
    let tips = records.first().map_or(0, |r| r.tips.position.len());
    for (what, unit) in [("tip", "m"), ("operator", "n"), ("contact", "n")] {
        for a in robots.iter().take(tips) {
            for axis in ["x", "y", "z"] {
                write!(w, ",{what}_{a}_{axis}_{unit}")?;
            }
        }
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
        write!(w, ",{}", r.active_limits)?;
        for v in &r.limits {
            write!(w, ",{v:.9e}")?;
        }
        for v in [&r.tips.position, &r.tips.operator, &r.tips.contact] {
            for p in v.iter().take(tips) {
                write!(w, ",{:.9e},{:.9e},{:.9e}", p[0], p[1], p[2])?;
            }
        }
        writeln!(w)?;
    }
    w.flush()
}

const FUNCTIONS_SCHEMA: &str = r#"{"type":"object","title":"fbc.Functions","properties":{
"t":{"type":"number","description":"simulated time [s]"},"step":{"type":"integer"},"plan_version":{"type":"integer"},
"position":{"type":"object","description":"function coordinates, exact kinematics [m, rad]"},
"force":{"type":"object","description":"function forces from the RFOB [N, N·m]"},
"operator":{"type":"object","description":"operator force in function coordinates [N, N·m]"},
"acceleration":{"type":"object","description":"u_f from the laws"},
"active_limits":{"type":"integer","description":"bit l: the role's limit l was substituted in"},
"limits":{"type":"object","description":"each limit's variable, exact [rad, m, rad/s]"}}}"#;

const EXCEPTION_SCHEMA: &str = r#"{"type":"object","title":"fbc.Exception","properties":{
"t":{"type":"number"},"kind":{"type":"string","description":"substitute, refuse or release"},
"limit":{"type":"string"},"displaced":{"type":["string","null"]},"rule":{"type":"string"},
"rank_after":{"type":"integer"},"cond_after":{"type":["number","null"]}}}"#;

const MOTORS_SCHEMA: &str = r#"{"type":"object","title":"fbc.Motors","properties":{
"t":{"type":"number"},"omega":{"type":"array","items":{"type":"number"},"description":"motor speeds [rad/s]"},
"tau":{"type":"array","items":{"type":"number"},"description":"motor torques [N·m]"},
"normal":{"type":"array","items":{"type":"number"},"description":"normal contact force per tip [N]"},
"tips":{"type":"object","description":"robots from URDF only: per robot its tip's position [m], the operator's and the walls' force on it [N], world frame"}}}"#;

/// Writes `records` as MCAP with JSON messages on `/fbc/functions` (per function: position, RFOB force, operator
/// force, acceleration, keyed by name; the limits in force and each limit's variable) and `/fbc/motors` (speeds,
/// torques, contact forces; for robots from URDF the tips and the forces on them), and every substitution, refusal
/// and release on `/fbc/exceptions`.
pub fn write_mcap(
    path: &Path,
    names: &[String],
    limit_names: &[String],
    records: &[Record],
    exceptions: &[supervisor::exceptions::ExceptionEvent],
) -> Result<(), String> {
    use serde_json::{Map, Value, json};
    let e = |e: mcap::McapError| format!("{}: {e}", path.display());
    let file = std::fs::File::create(path).map_err(|err| format!("{}: {err}", path.display()))?;
    let mut out = mcap::Writer::new(BufWriter::new(file)).map_err(e)?;
    let fs = out
        .add_schema("fbc.Functions", "jsonschema", FUNCTIONS_SCHEMA.as_bytes())
        .map_err(e)?;
    let ms = out
        .add_schema("fbc.Motors", "jsonschema", MOTORS_SCHEMA.as_bytes())
        .map_err(e)?;
    let none = std::collections::BTreeMap::new();
    let fc = out
        .add_channel(fs, "/fbc/functions", "json", &none)
        .map_err(e)?;
    let mc = out
        .add_channel(ms, "/fbc/motors", "json", &none)
        .map_err(e)?;
    let es = out
        .add_schema("fbc.Exception", "jsonschema", EXCEPTION_SCHEMA.as_bytes())
        .map_err(e)?;
    let ec = out
        .add_channel(es, "/fbc/exceptions", "json", &none)
        .map_err(e)?;
    for (seq, ev) in exceptions.iter().enumerate() {
        let time = (ev.t * 1e9).round() as u64;
        let header = mcap::records::MessageHeader {
            channel_id: ec,
            sequence: seq as u32,
            log_time: time,
            publish_time: time,
        };
        let msg = serde_json::to_string(ev).map_err(|err| err.to_string())?;
        out.write_to_known_channel(&header, msg.as_bytes())
            .map_err(e)?;
    }
    let by_name = |v: &[f64]| -> Value {
        Value::Object(
            names
                .iter()
                .zip(v)
                .map(|(n, &x)| (n.clone(), json!(x)))
                .collect::<Map<String, Value>>(),
        )
    };
    for (seq, r) in records.iter().enumerate() {
        let time = (r.t * 1e9).round() as u64;
        let functions = json!({
            "t": r.t, "step": r.step, "plan_version": r.plan_version,
            "position": by_name(&r.x_f), "force": by_name(&r.f_f),
            "operator": by_name(&r.operator_f), "acceleration": by_name(&r.u_f),
            "active_limits": r.active_limits,
            "limits": Value::Object(limit_names.iter().zip(&r.limits).map(|(n, &x)| (n.clone(), json!(x))).collect()),
        });
        let mut motors = json!({ "t": r.t, "omega": r.omega, "tau": r.tau, "normal": r.normal });
        if !r.tips.position.is_empty() {
            motors["tips"] = json!({
                "position": r.tips.position, "operator": r.tips.operator, "contact": r.tips.contact,
            });
        }
        for (channel, msg) in [(fc, functions), (mc, motors)] {
            let header = mcap::records::MessageHeader {
                channel_id: channel,
                sequence: seq as u32,
                log_time: time,
                publish_time: time,
            };
            out.write_to_known_channel(&header, msg.to_string().as_bytes())
                .map_err(e)?;
        }
    }
    out.finish().map_err(e)?;
    Ok(())
}
