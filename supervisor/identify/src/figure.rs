//! `fig_identification.png`: per motor, the disturbance observer's estimate against what the identified model
//! predicts of it, with the residual's RMS in the panel's title. Arms are columns, their six motors rows.

use crate::fit::Identification;
use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};
use std::path::Path;

static FONT: &[u8] = include_bytes!("../../../assets/DejaVuSans.ttf");

fn err(e: impl std::fmt::Display) -> String {
    e.to_string()
}

/// Draws the figure; `subtitle` says what was fitted.
pub fn write(
    path: &Path,
    ident: &Identification,
    arms: usize,
    subtitle: &str,
) -> Result<(), String> {
    let _ = register_font("sans-serif", FontStyle::Normal, FONT);
    let tr = &ident.trace;
    if tr.t.is_empty() || arms == 0 {
        return Err("nothing to draw: the fit kept no rows".into());
    }
    let per = ident.motors / arms;
    let (w, h) = (520 * arms as u32, 230 * per as u32 + 60);
    let root = BitMapBackend::new(path, (w, h)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let (top, body) = root.split_vertically(56);
    top.draw(&Text::new(
        "Disturbance observer: measured (blue) and predicted by the identified model (orange, dashed)".to_string(),
        (12, 6),
        ("sans-serif", 20).into_font(),
    ))
    .map_err(err)?;
    top.draw(&Text::new(
        subtitle.to_string(),
        (12, 32),
        ("sans-serif", 15).into_font().color(&BLACK.mix(0.7)),
    ))
    .map_err(err)?;
    let panels = body.split_evenly((per, arms));
    let t0 = tr.t.first().copied().unwrap_or(0.0);
    let t1 = tr.t.last().copied().unwrap_or(1.0).max(t0 + 1e-3);
    let blue = RGBColor(31, 119, 180);
    let orange = RGBColor(255, 127, 14);
    for (k, area) in panels.iter().enumerate() {
        // split_evenly fills row by row: row = motor within the arm, column = arm
        let (row, col) = (k / arms, k % arms);
        let motor = col * per + row;
        let (meas, pred) = (&tr.measured[motor], &tr.predicted[motor]);
        let (lo, hi) = meas
            .iter()
            .chain(pred.iter())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &y| {
                (a.min(y), b.max(y))
            });
        let pad = ((hi - lo) * 0.08).max(1e-9);
        let (lo, hi) = (lo - pad, hi + pad);
        let mut chart = ChartBuilder::on(area)
            .caption(
                format!(
                    "{}{}: residual RMS {:.2e} N·m",
                    fbc_model::ArmName(col),
                    row + 1,
                    ident.residual_rms_per_motor[motor]
                ),
                ("sans-serif", 15),
            )
            .margin(6)
            .x_label_area_size(26)
            .y_label_area_size(64)
            .build_cartesian_2d(t0..t1, lo..hi)
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("time [s]")
            .y_desc("τ̂_dis [N·m]")
            .label_style(("sans-serif", 11))
            .axis_desc_style(("sans-serif", 12))
            .light_line_style(WHITE.mix(0.0))
            .draw()
            .map_err(err)?;
        chart
            .draw_series(LineSeries::new(
                tr.t.iter().copied().zip(meas.iter().copied()),
                blue.stroke_width(2),
            ))
            .map_err(err)?;
        chart
            .draw_series(DashedLineSeries::new(
                tr.t.iter().copied().zip(pred.iter().copied()),
                8,
                5,
                orange.stroke_width(2),
            ))
            .map_err(err)?;
    }
    root.present().map_err(err)?;
    Ok(())
}
