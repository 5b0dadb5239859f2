//! PNG figures in the manner of the paper's Figs. 9 and 10: position and force responses of the d modes and the
//! z modes over the steps, step boundaries marked, axes labelled with units; and the grasp force.
//!
//! Every figure carries a subtitle with the run's mode and settings. The time after a safe stop is shaded and
//! marked void: the drives were stopped, so what the curves show there is not the controller's. Curves that lie
//! on top of each other (d2 and d3 move alike in Step 1, z2 and z3 in Steps 1, 2 and 4) stay visible: every second
//! curve is dashed and drawn last, so where it lies on a solid one both colours show.
//!
//! Text is drawn with the DejaVu Sans font shipped in `assets/` (its licence beside it), so the figures need no
//! system fonts.

use crate::in_process::Record;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};
use std::path::{Path, PathBuf};

static FONT: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");

const COLOURS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(23, 190, 207),
];

fn err(e: impl std::fmt::Display) -> String {
    e.to_string()
}

/// One curve: a label and its points.
struct Curve {
    label: String,
    points: Vec<(f64, f64)>,
}

fn range(curves: &[Curve]) -> (f64, f64) {
    let (lo, hi) = curves
        .iter()
        .flat_map(|c| c.points.iter().map(|p| p.1))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), y| {
            (a.min(y), b.max(y))
        });
    if !(lo.is_finite() && hi.is_finite()) {
        return (-1.0, 1.0);
    }
    let pad = ((hi - lo) * 0.08).max(1e-9);
    (lo - pad, hi + pad)
}

/// Whether curve `k` of a panel is dashed: every second one, drawn after the solid ones.
fn dashed(k: usize) -> bool {
    k % 2 == 1
}

/// Shades the void part of a panel, from the safe stop on.
fn shade_void<DB: DrawingBackend>(
    chart: &mut ChartContext<'_, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    void_from: Option<f64>,
    t_end: f64,
    lo: f64,
    hi: f64,
) -> Result<(), String> {
    let Some(t0) = void_from.filter(|&t| t < t_end) else {
        return Ok(());
    };
    chart
        .draw_series(std::iter::once(Rectangle::new(
            [(t0, lo), (t_end, hi)],
            BLACK.mix(0.12).filled(),
        )))
        .map_err(|e| e.to_string())?;
    chart
        .draw_series(std::iter::once(Text::new(
            format!("safe stop at {t0:.3} s: void"),
            (t0 + 0.004 * t_end, lo + 0.06 * (hi - lo)),
            ("sans-serif", 14).into_font().color(&RED),
        )))
        .map_err(|e| e.to_string())?;
    Ok(())
}

/// Writes the subtitle across the top of `root` and returns the area below it.
fn with_subtitle<'a>(
    root: &DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>,
    subtitle: &str,
) -> Result<DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>, String> {
    let (top, rest) = root.split_vertically(26);
    top.draw(&Text::new(
        subtitle.to_string(),
        (12, 6),
        ("sans-serif", 15).into_font().color(&BLACK.mix(0.7)),
    ))
    .map_err(err)?;
    Ok(rest)
}

/// What a panel marks besides its curves: the step boundaries, the void part after a safe stop, and stretches to
/// shade (a contact).
#[derive(Clone, Copy)]
struct Marks<'a> {
    boundaries: &'a [(f64, u32)],
    void_from: Option<f64>,
    shaded: &'a [(f64, f64)],
}

fn panel(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    title: &str,
    y_label: &str,
    t_end: f64,
    curves: &[Curve],
    marks: &Marks,
) -> Result<(), String> {
    let Marks {
        boundaries,
        void_from,
        shaded,
    } = *marks;
    let (lo, hi) = range(curves);
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(80)
        .build_cartesian_2d(0f64..t_end, lo..hi)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("time [s]")
        .y_desc(y_label)
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 15))
        .light_line_style(WHITE.mix(0.0))
        .draw()
        .map_err(err)?;
    for &(t, step) in boundaries {
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(t, lo), (t, hi)],
                BLACK.mix(0.35),
            )))
            .map_err(err)?;
        chart
            .draw_series(std::iter::once(Text::new(
                format!("Step {step}"),
                (t + 0.05 * t_end / 13.0, hi),
                ("sans-serif", 14),
            )))
            .map_err(err)?;
    }
    for &(a, b) in shaded {
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(a, lo), (b, hi)],
                RGBColor(255, 127, 14).mix(0.15).filled(),
            )))
            .map_err(err)?;
    }
    shade_void(&mut chart, void_from, t_end, lo, hi)?;
    let order = (0..curves.len())
        .filter(|&k| !dashed(k))
        .chain((0..curves.len()).filter(|&k| dashed(k)));
    for k in order {
        let c = &curves[k];
        let colour = COLOURS[k % COLOURS.len()];
        let style = colour.stroke_width(if dashed(k) { 2 } else { 3 });
        // a curve given in pieces (the grip command, drawn only while GR is in force) is one series per piece
        for (i, piece) in c.points.split(|p| p.1.is_nan()).enumerate() {
            let points = piece.iter().copied();
            let series = if dashed(k) {
                chart.draw_series(DashedLineSeries::new(points, 10, 6, style))
            } else {
                chart.draw_series(LineSeries::new(points, style))
            }
            .map_err(err)?;
            if i == 0 {
                series.label(c.label.clone()).legend(move |(x, y)| {
                    let end = if dashed(k) { x + 8 } else { x + 20 };
                    PathElement::new(vec![(x, y), (end, y)], style)
                });
            }
        }
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .label_font(("sans-serif", 14))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.5))
        .draw()
        .map_err(err)?;
    Ok(())
}

/// What to draw: the function names of the d modes, the z modes, the grasping function, the step boundaries, the
/// subtitle and the void part.
pub struct FigureSpec<'a> {
    pub names: &'a [String],
    pub d_modes: &'a [usize],
    pub z_modes: &'a [usize],
    pub grasp: Option<usize>,
    /// The grip command (t, F) while GR is in force; a NaN force separates the stretches it is in force.
    pub grasp_command: Vec<(f64, f64)>,
    pub boundaries: Vec<(f64, u32)>,
    /// The run's mode and settings, across the top of every figure.
    pub subtitle: String,
    /// From here on the drives were in their safe stop \[s\].
    pub void_from: Option<f64>,
}

fn series(records: &[Record], f: impl Fn(&Record) -> f64) -> Vec<(f64, f64)> {
    records.iter().map(|r| (r.t, f(r))).collect()
}

/// Writes `fig_d_modes.png`, `fig_z_modes.png` and `fig_grasp_force.png` into `dir`; returns their paths.
pub fn write_figures(
    dir: &Path,
    records: &[Record],
    spec: &FigureSpec,
) -> Result<Vec<PathBuf>, String> {
    // registering twice (a second run in one process) is harmless; a bad font is a build defect
    let _ = register_font("sans-serif", FontStyle::Normal, FONT);
    let Some(first) = records.first() else {
        return Ok(Vec::new());
    };
    let t_end = records.last().map_or(1.0, |r| r.t).max(1e-3);
    let mut written = Vec::new();
    for (file, title, modes) in [
        (
            "fig_d_modes.png",
            "d modes (distance from the centre axis)",
            spec.d_modes,
        ),
        ("fig_z_modes.png", "z modes (height)", spec.z_modes),
    ] {
        if modes.is_empty() {
            continue;
        }
        let path = dir.join(file);
        {
            let root = BitMapBackend::new(&path, (1400, 1026)).into_drawing_area();
            root.fill(&WHITE).map_err(err)?;
            let body = with_subtitle(&root, &spec.subtitle)?;
            let (top, bottom) = body.split_vertically(500);
            let position: Vec<Curve> = modes
                .iter()
                .map(|&k| Curve {
                    label: spec.names[k].clone(),
                    points: series(records, |r| (r.x_f[k] - first.x_f[k]) * 1e3),
                })
                .collect();
            panel(
                &top,
                &format!("Position responses, {title}"),
                "change of mode position [mm]",
                t_end,
                &position,
                &Marks {
                    boundaries: &spec.boundaries,
                    void_from: spec.void_from,
                    shaded: &[],
                },
            )?;
            let force: Vec<Curve> = modes
                .iter()
                .map(|&k| Curve {
                    label: format!("{} (RFOB)", spec.names[k]),
                    points: series(records, |r| r.f_f[k]),
                })
                .collect();
            panel(
                &bottom,
                &format!("Force responses, {title}"),
                "mode force [N]",
                t_end,
                &force,
                &Marks {
                    boundaries: &spec.boundaries,
                    void_from: spec.void_from,
                    shaded: &[],
                },
            )?;
            root.present().map_err(err)?;
        }
        written.push(path);
    }
    let path = dir.join("fig_grasp_force.png");
    {
        let root = BitMapBackend::new(&path, (1400, 626)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let body = with_subtitle(&root, &spec.subtitle)?;
        let mut curves = vec![Curve {
            label: "plant: Σ normal force".into(),
            points: series(records, |r| r.normal.iter().sum()),
        }];
        if let Some(g) = spec.grasp {
            curves.push(Curve {
                label: format!("RFOB: {}", spec.names[g]),
                points: series(records, |r| r.f_f[g]),
            });
            if !spec.grasp_command.is_empty() {
                curves.push(Curve {
                    label: "command (while GR is in force)".into(),
                    points: spec.grasp_command.clone(),
                });
            }
        }
        panel(
            &body,
            "Grasp force",
            "force [N]",
            t_end,
            &curves,
            &Marks {
                boundaries: &spec.boundaries,
                void_from: spec.void_from,
                shaded: &[],
            },
        )?;
        root.present().map_err(err)?;
    }
    written.push(path);
    Ok(written)
}

/// Writes `fig_bilateral.png` into `dir` for a run of two URDF robots, master then slave ([`crate::bilateral`]):
/// their tips' positions along x, along y and z, and the operator's force on the master with the negated wall force
/// on the slave along the wall's normal, the contact shaded. The slave's positions are taken from its start, so
/// that perfect tracking draws one curve on the other.
pub fn write_bilateral_figure(
    dir: &Path,
    records: &[Record],
    names: [&str; 2],
    boundaries: &[(f64, u32)],
    subtitle: &str,
    void_from: Option<f64>,
) -> Result<PathBuf, String> {
    let _ = register_font("sans-serif", FontStyle::Normal, FONT);
    let path = dir.join("fig_bilateral.png");
    let t_end = records.last().map_or(1.0, |r| r.t).max(1e-3);
    let at = |v: &[[f64; 3]], i: usize| v.get(i).copied().unwrap_or([0.0; 3]);
    let start = |i: usize| {
        records
            .first()
            .map_or([0.0; 3], |r| at(&r.tips.position, i))
    };
    let (m0, s0) = (start(0), start(1));
    let norm = |f: [f64; 3]| (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt();
    // the wall's normal: the direction of the first contact force on the slave (a wall only pushes along it)
    let normal = records
        .iter()
        .map(|r| at(&r.tips.contact, 1))
        .find(|f| norm(*f) > crate::bilateral::CONTACT_N)
        .map_or([1.0, 0.0, 0.0], |f| f.map(|x| x / norm(f)));
    let along = |f: [f64; 3]| f[0] * normal[0] + f[1] * normal[1] + f[2] * normal[2];
    let mut shaded = Vec::new();
    let mut from: Option<f64> = None;
    for r in records {
        let touching = norm(at(&r.tips.contact, 1)) > crate::bilateral::CONTACT_N;
        match (touching, from) {
            (true, None) => from = Some(r.t),
            (false, Some(a)) => {
                shaded.push((a, r.t));
                from = None;
            }
            _ => {}
        }
    }
    if let Some(a) = from {
        shaded.push((a, t_end));
    }
    let tip = |i: usize, k: usize, origin: [f64; 3]| {
        records
            .iter()
            .map(|r| (r.t, (at(&r.tips.position, i)[k] - origin[k]) * 1e3))
            .collect::<Vec<_>>()
    };
    {
        let root = BitMapBackend::new(&path, (1400, 1426)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let body = with_subtitle(&root, subtitle)?;
        let (top, rest) = body.split_vertically(466);
        let (middle, bottom) = rest.split_vertically(466);
        let (m, s) = (names[0], names[1]);
        let marks = Marks {
            boundaries,
            void_from,
            shaded: &shaded,
        };
        panel(
            &top,
            "Tip positions along x (contact shaded)",
            "change of position [mm]",
            t_end,
            &[
                Curve {
                    label: format!("x({m})"),
                    points: tip(0, 0, m0),
                },
                Curve {
                    label: format!("x({s})"),
                    points: tip(1, 0, s0),
                },
            ],
            &marks,
        )?;
        panel(
            &middle,
            "Tip positions along y and z",
            "change of position [mm]",
            t_end,
            &[
                Curve {
                    label: format!("y({m})"),
                    points: tip(0, 1, m0),
                },
                Curve {
                    label: format!("y({s})"),
                    points: tip(1, 1, s0),
                },
                Curve {
                    label: format!("z({m})"),
                    points: tip(0, 2, m0),
                },
                Curve {
                    label: format!("z({s})"),
                    points: tip(1, 2, s0),
                },
            ],
            &marks,
        )?;
        panel(
            &bottom,
            "Forces along the wall's normal: the operator's on the master, and the wall's on the slave negated",
            "force [N]",
            t_end,
            &[
                Curve {
                    label: format!("f_{m} (operator on {m})"),
                    points: records
                        .iter()
                        .map(|r| (r.t, along(at(&r.tips.operator, 0))))
                        .collect(),
                },
                Curve {
                    label: format!("−f_{s} (wall on {s}, negated)"),
                    points: records
                        .iter()
                        .map(|r| (r.t, -along(at(&r.tips.contact, 1))))
                        .collect(),
                },
            ],
            &marks,
        )?;
        root.present().map_err(err)?;
    }
    Ok(path)
}

/// A limit as the limit figure draws it.
pub struct LimitPlot {
    pub name: String,
    pub variable: String,
    /// The unit the values are drawn in, and the factor from the variable's own unit to it.
    pub unit: &'static str,
    pub scale: f64,
    /// The bound(s): one for a position limit, ±v for a speed limit.
    pub bounds: Vec<f64>,
}

/// Writes `fig_limits.png`: per limit, its variable against its bound, the intervals its function was substituted
/// in shaded, substitutions (orange), releases (green) and refusals (black) marked with the function displaced.
pub fn write_limit_figure(
    dir: &Path,
    records: &[Record],
    limits: &[LimitPlot],
    events: &[supervisor::exceptions::ExceptionEvent],
    spec: &FigureSpec,
) -> Result<Option<PathBuf>, String> {
    let boundaries = &spec.boundaries;
    use supervisor::exceptions::EventKind;
    let _ = register_font("sans-serif", FontStyle::Normal, FONT);
    if limits.is_empty() || records.is_empty() {
        return Ok(None);
    }
    let t_end = records.last().map_or(1.0, |r| r.t).max(1e-3);
    let path = dir.join("fig_limits.png");
    {
        let height = 260 * limits.len() as u32 + 46;
        let root = BitMapBackend::new(&path, (1400, height)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let body = with_subtitle(&root, &spec.subtitle)?;
        let panels = body.split_evenly((limits.len(), 1));
        for (l, (area, lim)) in panels.iter().zip(limits).enumerate() {
            let points: Vec<(f64, f64)> = records
                .iter()
                .filter_map(|r| r.limits.get(l).map(|v| (r.t, v * lim.scale)))
                .collect();
            let mut curves = vec![Curve {
                label: lim.variable.clone(),
                points,
            }];
            for &b in &lim.bounds {
                curves.push(Curve {
                    label: format!("bound {:.4}", b * lim.scale),
                    points: vec![(0.0, b * lim.scale), (t_end, b * lim.scale)],
                });
            }
            let (lo, hi) = range(&curves);
            let mut chart = ChartBuilder::on(area)
                .caption(
                    format!("Limit \"{}\": {}", lim.name, lim.variable),
                    ("sans-serif", 18),
                )
                .margin(8)
                .x_label_area_size(32)
                .y_label_area_size(80)
                .build_cartesian_2d(0f64..t_end, lo..hi)
                .map_err(err)?;
            chart
                .configure_mesh()
                .x_desc("time [s]")
                .y_desc(lim.unit)
                .label_style(("sans-serif", 13))
                .axis_desc_style(("sans-serif", 14))
                .light_line_style(WHITE.mix(0.0))
                .draw()
                .map_err(err)?;
            // the intervals the limit function was in force
            let mut start: Option<f64> = None;
            let mut spans = Vec::new();
            for r in records {
                let on = r.active_limits & (1u64 << l) != 0;
                match (on, start) {
                    (true, None) => start = Some(r.t),
                    (false, Some(s)) => {
                        spans.push((s, r.t));
                        start = None;
                    }
                    _ => {}
                }
            }
            if let Some(s) = start {
                spans.push((s, t_end));
            }
            chart
                .draw_series(spans.iter().map(|&(a, b)| {
                    Rectangle::new([(a, lo), (b, hi)], COLOURS[4].mix(0.15).filled())
                }))
                .map_err(err)?;
            shade_void(&mut chart, spec.void_from, t_end, lo, hi)?;
            for &(t, step) in boundaries {
                chart
                    .draw_series(std::iter::once(PathElement::new(
                        vec![(t, lo), (t, hi)],
                        BLACK.mix(0.25),
                    )))
                    .map_err(err)?;
                chart
                    .draw_series(std::iter::once(Text::new(
                        format!("Step {step}"),
                        (t + 0.004 * t_end, hi),
                        ("sans-serif", 13),
                    )))
                    .map_err(err)?;
            }
            for (k, c) in curves.iter().enumerate() {
                let colour = if k == 0 { COLOURS[0] } else { COLOURS[1] };
                let width = if k == 0 { 2 } else { 1 };
                chart
                    .draw_series(LineSeries::new(
                        c.points.iter().copied(),
                        colour.stroke_width(width),
                    ))
                    .map_err(err)?
                    .label(c.label.clone())
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
                    });
            }
            for e in events.iter().filter(|e| e.limit == lim.name) {
                let (colour, tag) = match e.kind {
                    EventKind::Substituted => (COLOURS[4], "↓"),
                    EventKind::Released => (COLOURS[2], "↑"),
                    EventKind::Refused => (BLACK, "refused"),
                };
                chart
                    .draw_series(std::iter::once(PathElement::new(
                        vec![(e.t, lo), (e.t, hi)],
                        colour.stroke_width(2),
                    )))
                    .map_err(err)?;
                let text = format!("{tag} {}", e.displaced.as_deref().unwrap_or(""));
                let y = match e.kind {
                    EventKind::Substituted => lo + 0.85 * (hi - lo),
                    _ => lo + 0.12 * (hi - lo),
                };
                chart
                    .draw_series(std::iter::once(Text::new(
                        text,
                        (e.t + 0.004 * t_end, y),
                        ("sans-serif", 13).into_font().color(&colour),
                    )))
                    .map_err(err)?;
            }
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::LowerRight)
                .label_font(("sans-serif", 13))
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK.mix(0.5))
                .draw()
                .map_err(err)?;
        }
        root.present().map_err(err)?;
    }
    Ok(Some(path))
}

/// One panel of [`write_histogram`]: a measured distribution (bars) and its baseline (a step line over them).
pub struct HistogramPanel<'a> {
    pub title: String,
    pub measured: (String, &'a crate::jitter::Histogram),
    pub baseline: Option<(String, &'a crate::jitter::Histogram)>,
}

/// Writes a histogram PNG, one panel per figure: 1-µs bins, counts on a log axis, the measured distribution as
/// bars and the machine's baseline overlaid as a line.
pub fn write_histogram(path: &Path, panels: &[HistogramPanel]) -> Result<(), String> {
    let _ = register_font("sans-serif", FontStyle::Normal, FONT);
    if panels.is_empty() {
        return Ok(());
    }
    let root = BitMapBackend::new(path, (1400, 420 * panels.len() as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let areas = root.split_evenly((panels.len(), 1));
    for (area, p) in areas.iter().zip(panels) {
        let hists: Vec<&crate::jitter::Histogram> = std::iter::once(p.measured.1)
            .chain(p.baseline.as_ref().map(|b| b.1))
            .collect();
        let last = hists
            .iter()
            .filter_map(|h| h.counts.iter().rposition(|&c| c > 0))
            .max()
            .unwrap_or(9)
            .max(9)
            + 1;
        let top = hists
            .iter()
            .flat_map(|h| h.counts.iter().copied())
            .max()
            .unwrap_or(1)
            .max(1) as f64;
        let mut chart = ChartBuilder::on(area)
            .caption(&p.title, ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(80)
            .build_cartesian_2d(0f64..last as f64, (0.8f64..top * 2.0).log_scale())
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("latency [µs], 1-µs bins")
            .y_desc("count (log)")
            .label_style(("sans-serif", 13))
            .axis_desc_style(("sans-serif", 14))
            .light_line_style(WHITE.mix(0.0))
            .draw()
            .map_err(err)?;
        let beyond = |h: &crate::jitter::Histogram| {
            if h.overflow > 0 {
                format!(" ({} beyond {} µs)", h.overflow, h.counts.len())
            } else {
                String::new()
            }
        };
        let (label, h) = &p.measured;
        let blue = COLOURS[0];
        chart
            .draw_series(
                h.counts
                    .iter()
                    .take(last)
                    .enumerate()
                    .filter(|(_, c)| **c > 0)
                    .map(|(i, &c)| {
                        Rectangle::new(
                            [(i as f64, 0.8), (i as f64 + h.bin_us, c as f64)],
                            blue.mix(0.6).filled(),
                        )
                    }),
            )
            .map_err(err)?
            .label(format!("{label}{}", beyond(h)))
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 20, y + 5)], blue.filled()));
        if let Some((label, b)) = &p.baseline {
            let red = COLOURS[1];
            // a step outline: each bin's count held across the bin, empty bins at the floor
            let mut pts = Vec::with_capacity(2 * last);
            for (i, &c) in b.counts.iter().take(last).enumerate() {
                let y = (c as f64).max(0.8);
                pts.push((i as f64, y));
                pts.push((i as f64 + b.bin_us, y));
            }
            chart
                .draw_series(LineSeries::new(pts, red.stroke_width(2)))
                .map_err(err)?
                .label(format!("{label}{}", beyond(b)))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], red.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .label_font(("sans-serif", 13))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.5))
            .draw()
            .map_err(err)?;
    }
    root.present().map_err(err)?;
    Ok(())
}
