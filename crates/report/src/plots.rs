//! PNG plots of the analyses in [`crate::analytics`]:
//!
//! - [`plot_entropy_by_step`]: the paper's Fig. 3 (action entropy by decision step, success
//!   vs failure), each mean with its normal 95 % band (mean +- 1.96 standard errors of the
//!   episodes' values at that step).
//! - [`plot_reasoning_histogram`]: Fig. 4a (reasoning calls per trajectory).
//! - [`plot_mode_by_step`]: Fig. 4b (reasoning invocations per step bin, stacked by mode).
//! - [`plot_curve`]: a learning curve (e.g. held-out SR by training iteration) with its 95 %
//!   interval as a band.
//! - [`plot_hard_share`]: Table 4 as a curve (share of triggers in hard episodes by step,
//!   from step 1 on as in the paper, with Wilson 95 % error bars, the overall share with its
//!   Wilson band and the chance level as horizontal lines).
//! - [`plot_frontier`]: SR against reasoning calls per episode for every trigger family
//!   (fixed intervals, random, the prior, AdaNav at its budgets), each point with its 95 %
//!   interval, and the base as a band.
//!
//! Drawn with plotters into an in-memory RGB buffer (text in the shipped font), encoded as
//! PNG with `image` and written atomically; the same input gives the same bytes. Empty
//! input gives a plot that says "no data".

use std::path::Path;

use adanav_eval::stats::Z95;
use adanav_eval::ReasoningMode;
use image::RgbImage;
use plotters::coord::Shift;
use plotters::prelude::*;

use crate::analytics::{EntropyCurves, HardShare, ModeBin};
use crate::error::{ReportError, Result};
use crate::font::{ensure_font, FAMILY};

/// Plot size in pixels (width, height).
pub const PLOT_SIZE: (u32, u32) = (800, 500);

/// Fig. 3 plots a step only when at least this many episodes have an entropy there (later
/// steps average over a few long episodes and are noise).
pub const MIN_STEP_COUNT: usize = 5;

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;
type DrawResult = std::result::Result<(), Box<dyn std::error::Error>>;

const SUCCESS_RGB: RGBColor = RGBColor(30, 120, 200);
const FAILURE_RGB: RGBColor = RGBColor(220, 70, 40);
const NOTE_RGB: RGBColor = RGBColor(90, 90, 90);

/// Colour of a reasoning mode in the plots.
pub fn mode_color(m: ReasoningMode) -> RGBColor {
    match m {
        ReasoningMode::Description => RGBColor(30, 120, 200),
        ReasoningMode::Summary => RGBColor(50, 160, 80),
        ReasoningMode::ErrorCorrection => RGBColor(220, 70, 40),
        ReasoningMode::Generic => RGBColor(140, 140, 140),
    }
}

/// Draw with `draw` on a white `PLOT_SIZE` canvas and save it as PNG at `path`.
fn render_png(path: &Path, draw: impl FnOnce(&Area) -> DrawResult) -> Result<()> {
    ensure_font()?;
    let (w, h) = PLOT_SIZE;
    let mut buf = vec![255u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        draw(&root)
            .and_then(|()| root.present().map_err(Into::into))
            .map_err(|e| ReportError::Draw {
                path: path.to_path_buf(),
                detail: e.to_string(),
            })?;
    }
    let img = RgbImage::from_raw(w, h, buf).ok_or_else(|| ReportError::Encode {
        path: path.to_path_buf(),
        detail: "plot buffer has the wrong size".into(),
    })?;
    adanav_sim::map::save_png(path, &img).map_err(|e| ReportError::sim("writing a plot", e))
}

/// Split off a one-line note under the chart and write `note` there; returns the chart area.
fn with_note<'a>(
    root: &Area<'a>,
    note: &str,
) -> std::result::Result<Area<'a>, Box<dyn std::error::Error>> {
    let (chart, foot) = root.split_vertically(PLOT_SIZE.1 - 28);
    foot.draw_text(note, &(FAMILY, 14).into_font().color(&NOTE_RGB), (12, 6))?;
    Ok(chart)
}

/// The title and a centred "no data" message.
fn no_data(root: &Area, title: &str, why: &str) -> DrawResult {
    root.draw_text(title, &(FAMILY, 22).into_font().color(&BLACK), (20, 16))?;
    let msg = format!("no data: {why}");
    root.draw_text(
        &msg,
        &(FAMILY, 20).into_font().color(&NOTE_RGB),
        (60, PLOT_SIZE.1 as i32 / 2),
    )?;
    Ok(())
}

/// Tick label of an integer axis (steps, counts): the integer, blank between integers.
fn int_label(v: &f64) -> String {
    if (v - v.round()).abs() < 1e-9 {
        format!("{v:.0}")
    } else {
        String::new()
    }
}

/// Tick label of a log axis: 1, 2 and 5 times a power of ten, blank elsewhere (the ticks
/// between would crowd each decade).
fn log_label(v: &f64) -> String {
    if *v <= 0.0 {
        return String::new();
    }
    let decade = 10f64.powf(v.log10().floor());
    let mantissa = v / decade;
    if [1.0, 2.0, 5.0].iter().any(|m| (mantissa - m).abs() < 1e-6) {
        if *v >= 1.0 {
            format!("{v:.0}")
        } else {
            format!("{v}")
        }
    } else {
        String::new()
    }
}

/// Legend entry shape: a short line in `c`.
fn legend_line(c: RGBColor) -> impl Fn((i32, i32)) -> PathElement<(i32, i32)> {
    move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(3))
}

/// Legend entry shape: a filled box in `c`.
fn legend_box(c: RGBColor) -> impl Fn((i32, i32)) -> Rectangle<(i32, i32)> {
    move |(x, y)| Rectangle::new([(x, y - 6), (x + 14, y + 6)], c.filled())
}

/// Fig. 3: mean action entropy by decision step, one line for successful and one for failed
/// episodes, each with a shaded 95 % band: mean +- 1.96 standard errors of the episodes'
/// entropies at that step ([`StepStat::ci95`](crate::analytics::StepStat::ci95), a normal
/// interval, clipped at 0 nats). Steps with fewer than [`MIN_STEP_COUNT`] episodes are left
/// out.
pub fn plot_entropy_by_step(path: &Path, curves: &EntropyCurves) -> Result<()> {
    let title = "Action entropy by decision step (Fig. 3)";
    // (step, mean, band low, band high); a non-finite standard error gives no band.
    let keep = |s: &[crate::analytics::StepStat]| -> Vec<(f64, f64, f64, f64)> {
        s.iter()
            .filter(|s| s.count >= MIN_STEP_COUNT && s.mean.is_finite())
            .map(|s| {
                let i = s.ci95();
                let (lo, hi) = if i.lo.is_finite() && i.hi.is_finite() {
                    (i.lo.max(0.0), i.hi)
                } else {
                    (s.mean, s.mean)
                };
                (s.step as f64, s.mean, lo, hi)
            })
            .collect()
    };
    let (ok, bad) = (keep(&curves.success), keep(&curves.failure));
    render_png(path, |root| {
        if ok.is_empty() && bad.is_empty() {
            return no_data(
                root,
                title,
                &format!("no decision step has an entropy in {MIN_STEP_COUNT}+ episodes"),
            );
        }
        let fmt = |m: Option<f64>| m.map_or("n/a".to_string(), |v| format!("{v:.3}"));
        let note = format!(
            "Steps with >= {MIN_STEP_COUNT} episodes; bands: mean +- 1.96 SE. Success: {} \
             episodes, mean {} nats; failure: {} episodes, mean {} nats.",
            curves.n_success,
            fmt(curves.mean_success),
            curves.n_failure,
            fmt(curves.mean_failure)
        );
        let area = with_note(root, &note)?;
        let pts = ok.iter().chain(&bad);
        let x_max = pts.clone().map(|p| p.0).fold(0.0, f64::max) + 1.0;
        let y_max = pts.map(|p| p.3.max(p.1)).fold(0.0, f64::max).max(0.05) * 1.15;
        let mut chart = ChartBuilder::on(&area)
            .caption(title, (FAMILY, 22))
            .margin(12)
            .x_label_area_size(44)
            .y_label_area_size(60)
            .build_cartesian_2d(0f64..x_max, 0f64..y_max)?;
        chart
            .configure_mesh()
            .x_desc("decision step")
            .y_desc("mean action entropy (nats)")
            .x_label_formatter(&int_label)
            .axis_desc_style((FAMILY, 16))
            .label_style((FAMILY, 13))
            .draw()?;
        // Bands first, so both lines stay on top of both bands.
        for (pts, c) in [(&ok, SUCCESS_RGB), (&bad, FAILURE_RGB)] {
            if pts.len() < 2 {
                continue;
            }
            let band: Vec<(f64, f64)> = pts
                .iter()
                .map(|p| (p.0, p.3))
                .chain(pts.iter().rev().map(|p| (p.0, p.2)))
                .collect();
            chart.draw_series(std::iter::once(Polygon::new(band, c.mix(0.18).filled())))?;
        }
        for (pts, c, name) in [(ok, SUCCESS_RGB, "success"), (bad, FAILURE_RGB, "failure")] {
            if pts.is_empty() {
                continue;
            }
            let line: Vec<(f64, f64)> = pts.iter().map(|p| (p.0, p.1)).collect();
            chart
                .draw_series(LineSeries::new(line, c.stroke_width(2)).point_size(3))?
                .label(format!("{name} (95 % band)"))
                .legend(legend_line(c));
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font((FAMILY, 14))
            .draw()?;
        Ok(())
    })
}

/// One point of [`plot_curve`]: `y` with its interval `[lo, hi]` at `x`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CurvePoint {
    /// Abscissa (an iteration).
    pub x: f64,
    /// Value.
    pub y: f64,
    /// Lower end of its interval.
    pub lo: f64,
    /// Upper end.
    pub hi: f64,
}

/// A curve with its interval as a shaded band (e.g. held-out SR with Wilson 95 % bounds by
/// training iteration); `note` goes under the chart.
pub fn plot_curve(
    path: &Path,
    title: &str,
    x_desc: &str,
    y_desc: &str,
    points: &[CurvePoint],
    note: &str,
) -> Result<()> {
    render_png(path, |root| {
        if points.is_empty() {
            return no_data(root, title, "no points");
        }
        let area = with_note(root, note)?;
        let x_max = points.iter().map(|p| p.x).fold(0.0, f64::max) * 1.05 + 1.0;
        let y_max = points
            .iter()
            .map(|p| p.hi.max(p.y))
            .fold(0.0, f64::max)
            .max(0.05)
            * 1.15;
        let mut chart = ChartBuilder::on(&area)
            .caption(title, (FAMILY, 22))
            .margin(12)
            .x_label_area_size(44)
            .y_label_area_size(60)
            .build_cartesian_2d(0f64..x_max, 0f64..y_max)?;
        chart
            .configure_mesh()
            .x_desc(x_desc)
            .y_desc(y_desc)
            .x_label_formatter(&int_label)
            .axis_desc_style((FAMILY, 16))
            .label_style((FAMILY, 13))
            .draw()?;
        if points.len() >= 2 {
            let band: Vec<(f64, f64)> = points
                .iter()
                .map(|p| (p.x, p.hi))
                .chain(points.iter().rev().map(|p| (p.x, p.lo)))
                .collect();
            chart.draw_series(std::iter::once(Polygon::new(
                band,
                SUCCESS_RGB.mix(0.18).filled(),
            )))?;
        }
        chart.draw_series(
            LineSeries::new(
                points.iter().map(|p| (p.x, p.y)),
                SUCCESS_RGB.stroke_width(2),
            )
            .point_size(3),
        )?;
        for p in points {
            chart.draw_series(std::iter::once(PathElement::new(
                vec![(p.x, p.lo), (p.x, p.hi)],
                SUCCESS_RGB.stroke_width(1),
            )))?;
        }
        Ok(())
    })
}

/// One trigger family of [`plot_frontier`]: its operating points (x = reasoning calls per
/// episode, y = SR in %, with its interval), joined by a line when `joined`.
#[derive(Debug, Clone, PartialEq)]
pub struct FrontierSeries {
    /// Legend text (e.g. "fixed interval", "AdaNav at a budget").
    pub label: String,
    /// Its points, in the order they are joined.
    pub points: Vec<CurvePoint>,
    /// Join the points with a line (a family swept along one knob).
    pub joined: bool,
}

/// Colours of the frontier's series, in order.
const SERIES_RGB: [RGBColor; 6] = [
    RGBColor(0, 128, 128),
    RGBColor(30, 120, 200),
    RGBColor(220, 70, 40),
    RGBColor(50, 160, 80),
    RGBColor(150, 80, 170),
    RGBColor(230, 150, 30),
];

/// The SR-versus-calls frontier: each series' operating points with their 95 % intervals
/// on a log axis of reasoning calls per episode (the fixed intervals span about two
/// decades), and the base without reasoning (`base`: SR %, lower and upper bound) as a
/// horizontal line with its band. A trigger that reasons at the right moments lies above
/// the fixed intervals at the same number of calls.
pub fn plot_frontier(
    path: &Path,
    title: &str,
    series: &[FrontierSeries],
    base: Option<(f64, f64, f64)>,
    note: &str,
) -> Result<()> {
    render_png(path, |root| {
        let pts: Vec<&CurvePoint> = series
            .iter()
            .flat_map(|s| &s.points)
            .filter(|p| p.x > 0.0 && p.y.is_finite())
            .collect();
        if pts.is_empty() {
            return no_data(root, title, "no operating point with reasoning calls");
        }
        let area = with_note(root, note)?;
        let x_min = pts.iter().map(|p| p.x).fold(f64::INFINITY, f64::min) / 1.5;
        let x_max = pts.iter().map(|p| p.x).fold(0.0, f64::max) * 1.5;
        let ys = pts
            .iter()
            .flat_map(|p| [p.lo, p.hi])
            .chain(base.into_iter().flat_map(|b| [b.1, b.2]));
        let (y_lo, y_hi) = ys.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), y| {
            (a.min(y), b.max(y))
        });
        let pad = ((y_hi - y_lo) * 0.1).max(1.0);
        let mut chart = ChartBuilder::on(&area)
            .caption(title, (FAMILY, 22))
            .margin(12)
            .x_label_area_size(44)
            .y_label_area_size(60)
            .build_cartesian_2d(
                (x_min.min(0.5)..x_max.max(2.0)).log_scale(),
                (y_lo - pad).max(0.0)..(y_hi + pad).min(100.0),
            )?;
        chart
            .configure_mesh()
            .x_desc("reasoning calls per episode (log scale)")
            .y_desc("SR (%)")
            .x_label_formatter(&log_label)
            .light_line_style(WHITE)
            .axis_desc_style((FAMILY, 16))
            .label_style((FAMILY, 13))
            .draw()?;
        let (x0, x1) = (x_min.min(0.5), x_max.max(2.0));
        if let Some((y, lo, hi)) = base {
            chart.draw_series(std::iter::once(Polygon::new(
                vec![(x0, lo), (x1, lo), (x1, hi), (x0, hi)],
                NOTE_RGB.mix(0.12).filled(),
            )))?;
            chart
                .draw_series(DashedLineSeries::new(
                    vec![(x0, y), (x1, y)],
                    6,
                    4,
                    NOTE_RGB.stroke_width(2),
                ))?
                .label("base, no reasoning (95 % band)")
                .legend(legend_line(NOTE_RGB));
        }
        for (k, s) in series.iter().enumerate() {
            let c = SERIES_RGB[k % SERIES_RGB.len()];
            let own: Vec<(f64, f64)> = s
                .points
                .iter()
                .filter(|p| p.x > 0.0 && p.y.is_finite())
                .map(|p| (p.x, p.y))
                .collect();
            if own.is_empty() {
                continue;
            }
            for p in s.points.iter().filter(|p| p.x > 0.0) {
                chart.draw_series(std::iter::once(PathElement::new(
                    vec![(p.x, p.lo), (p.x, p.hi)],
                    c.stroke_width(1),
                )))?;
            }
            let drawn = if s.joined {
                chart.draw_series(LineSeries::new(own, c.stroke_width(2)).point_size(4))?
            } else {
                chart.draw_series(own.into_iter().map(|p| Circle::new(p, 5, c.filled())))?
            };
            drawn.label(s.label.clone()).legend(legend_box(c));
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font((FAMILY, 14))
            .draw()?;
        Ok(())
    })
}

/// Fig. 4a: episodes by number of reasoning calls in the trajectory (`hist` as returned by
/// [`reasoning_steps_histogram`](crate::analytics::reasoning_steps_histogram)).
pub fn plot_reasoning_histogram(path: &Path, hist: &[(u32, usize)]) -> Result<()> {
    let title = "Reasoning calls per trajectory (Fig. 4a)";
    render_png(path, |root| {
        let total: usize = hist.iter().map(|h| h.1).sum();
        if total == 0 {
            return no_data(root, title, "no episodes");
        }
        let calls: usize = hist.iter().map(|&(c, n)| c as usize * n).sum();
        let note = format!(
            "{total} episodes, {:.2} reasoning calls per episode on average.",
            calls as f64 / total as f64
        );
        let area = with_note(root, &note)?;
        let x_max = hist.iter().map(|h| h.0).max().unwrap_or(0) as f64 + 0.5;
        let y_max = hist.iter().map(|h| h.1).max().unwrap_or(0) as f64 * 1.15 + 0.5;
        let mut chart = ChartBuilder::on(&area)
            .caption(title, (FAMILY, 22))
            .margin(12)
            .x_label_area_size(44)
            .y_label_area_size(60)
            .build_cartesian_2d(-0.5f64..x_max, 0f64..y_max)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_desc("reasoning calls in the trajectory")
            .y_desc("episodes")
            .axis_desc_style((FAMILY, 16))
            .label_style((FAMILY, 13))
            // Bars sit on integers; ticks between them would name no bar.
            .x_label_formatter(&int_label)
            .y_label_formatter(&int_label)
            .draw()?;
        chart.draw_series(hist.iter().map(|&(c, n)| {
            let x = c as f64;
            Rectangle::new([(x - 0.4, 0.0), (x + 0.4, n as f64)], SUCCESS_RGB.filled())
        }))?;
        Ok(())
    })
}

/// Fig. 4b: reasoning invocations per bin of decision steps, stacked by mode.
pub fn plot_mode_by_step(path: &Path, bins: &[ModeBin]) -> Result<()> {
    let title = "Reasoning invocations by step and mode (Fig. 4b)";
    render_png(path, |root| {
        let total: usize = bins.iter().map(|b| b.total()).sum();
        if total == 0 {
            return no_data(root, title, "no reasoning invocations");
        }
        let steps: usize = bins.iter().map(|b| b.decision_steps).sum();
        let rate = adanav_eval::stats::wilson(total as u64, steps.max(total) as u64, Z95);
        let note = format!(
            "{total} invocations over {steps} decision steps ({:.1}% of steps, Wilson 95 % \
             [{:.1}, {:.1}]).",
            100.0 * rate.estimate,
            100.0 * rate.lo,
            100.0 * rate.hi
        );
        let area = with_note(root, &note)?;
        let x_max = bins.iter().map(|b| b.step_end).max().unwrap_or(1) as f64;
        let y_max = bins.iter().map(|b| b.total()).max().unwrap_or(0) as f64 * 1.15 + 0.5;
        let mut chart = ChartBuilder::on(&area)
            .caption(title, (FAMILY, 22))
            .margin(12)
            .x_label_area_size(44)
            .y_label_area_size(60)
            .build_cartesian_2d(0f64..x_max, 0f64..y_max)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_desc("decision step")
            .y_desc("reasoning invocations")
            .x_label_formatter(&int_label)
            .y_label_formatter(&int_label)
            .axis_desc_style((FAMILY, 16))
            .label_style((FAMILY, 13))
            .draw()?;
        // Each mode's bars start where the modes before it ended.
        let mut base = vec![0usize; bins.len()];
        for m in ReasoningMode::ALL {
            if bins.iter().all(|b| b.count(m) == 0) {
                continue;
            }
            let c = mode_color(m);
            let rects: Vec<Rectangle<(f64, f64)>> = bins
                .iter()
                .zip(base.iter_mut())
                .filter(|(b, _)| b.count(m) > 0)
                .map(|(b, y0)| {
                    let w = (b.step_end - b.step_start) as f64;
                    let x0 = b.step_start as f64 + 0.1 * w;
                    let y1 = *y0 + b.count(m);
                    let r =
                        Rectangle::new([(x0, *y0 as f64), (x0 + 0.8 * w, y1 as f64)], c.filled());
                    *y0 = y1;
                    r
                })
                .collect();
            chart
                .draw_series(rects)?
                .label(m.name().replace('_', " "))
                .legend(legend_box(c));
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font((FAMILY, 14))
            .draw()?;
        Ok(())
    })
}

/// A vertical error bar from `lo` to `hi` at `x` with caps `half_cap` wide (data units).
fn error_bar(x: f64, lo: f64, hi: f64, half_cap: f64, c: RGBColor) -> Vec<PathElement<(f64, f64)>> {
    let style = c.stroke_width(2);
    vec![
        PathElement::new(vec![(x, lo), (x, hi)], style),
        PathElement::new(vec![(x - half_cap, lo), (x + half_cap, lo)], style),
        PathElement::new(vec![(x - half_cap, hi), (x + half_cap, hi)], style),
    ]
}

/// Table 4 by step: the share of reasoning triggers that fall in hard episodes per step bin
/// (counted from [`HardShare::first_step`], step 1 for the paper's analysis), each with its
/// Wilson 95 % error bar ([`HardBin::ci95`](crate::analytics::HardBin::ci95)); the overall
/// share as a line with its Wilson band, and the chance level (share of the counted decision
/// steps that lie in hard episodes) as a dashed line.
pub fn plot_hard_share(path: &Path, share: &HardShare) -> Result<()> {
    let title = "Share of reasoning triggers in hard episodes (Table 4)";
    render_png(path, |root| {
        let Some(overall) = share.overall else {
            return no_data(root, title, "no reasoning triggers");
        };
        let ci = share.overall_ci95();
        let ci_text = ci.map_or(String::new(), |i| {
            format!(" [{:.1}, {:.1}]", 100.0 * i.lo, 100.0 * i.hi)
        });
        let note = format!(
            "{} of {} triggers from step {} on in hard episodes ({} of {} episodes failed by \
             the base model); bars: Wilson 95 %.",
            share.in_hard, share.triggers, share.first_step, share.hard_episodes, share.episodes
        );
        let area = with_note(root, &note)?;
        let x_max = share.by_step.iter().map(|b| b.step_end).max().unwrap_or(1) as f64;
        let mut chart = ChartBuilder::on(&area)
            .caption(title, (FAMILY, 22))
            .margin(12)
            .x_label_area_size(44)
            .y_label_area_size(60)
            .build_cartesian_2d(0f64..x_max, 0f64..1.05f64)?;
        chart
            .configure_mesh()
            .x_desc("decision step")
            .y_desc("share of triggers in hard episodes")
            .x_label_formatter(&int_label)
            .axis_desc_style((FAMILY, 16))
            .label_style((FAMILY, 13))
            .y_label_formatter(&|v| format!("{:.0}%", v * 100.0))
            .draw()?;
        if let Some(i) = ci {
            chart.draw_series(std::iter::once(Rectangle::new(
                [(0.0, i.lo), (x_max, i.hi)],
                SUCCESS_RGB.mix(0.15).filled(),
            )))?;
        }
        chart
            .draw_series(LineSeries::new(
                [(0.0, overall), (x_max, overall)],
                SUCCESS_RGB.stroke_width(2),
            ))?
            .label(format!("overall {:.1}%{ci_text}", overall * 100.0))
            .legend(legend_line(SUCCESS_RGB));
        if let Some(chance) = share.chance {
            chart
                .draw_series(DashedLineSeries::new(
                    [(0.0, chance), (x_max, chance)],
                    8,
                    6,
                    NOTE_RGB.stroke_width(2),
                ))?
                .label(format!(
                    "chance (steps in hard episodes) {:.1}%",
                    chance * 100.0
                ))
                .legend(legend_line(NOTE_RGB));
        }
        let mid = |b: &crate::analytics::HardBin| (b.step_start + b.step_end) as f64 / 2.0;
        let bars: Vec<PathElement<(f64, f64)>> = share
            .by_step
            .iter()
            .filter_map(|b| b.ci95().map(|i| (b, i)))
            .flat_map(|(b, i)| {
                let cap = 0.15 * (b.step_end - b.step_start) as f64;
                error_bar(mid(b), i.lo, i.hi, cap, FAILURE_RGB)
            })
            .collect();
        chart.draw_series(bars)?;
        let pts: Vec<(f64, f64)> = share
            .by_step
            .iter()
            .filter_map(|b| b.share.map(|s| (mid(b), s)))
            .collect();
        chart
            .draw_series(LineSeries::new(pts, FAILURE_RGB.stroke_width(2)).point_size(3))?
            .label("by step bin (Wilson 95 %)")
            .legend(legend_line(FAILURE_RGB));
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font((FAMILY, 14))
            .draw()?;
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analytics::{HardBin, StepStat};
    use std::collections::BTreeMap;

    fn decode(path: &Path) -> image::DynamicImage {
        let img = image::open(path).unwrap();
        assert_eq!((img.width(), img.height()), PLOT_SIZE);
        img
    }

    /// Pixels that are neither white nor grey-ish: plotted data.
    fn coloured(img: &image::DynamicImage, c: RGBColor) -> usize {
        img.to_rgb8()
            .pixels()
            .filter(|p| p.0 == [c.0, c.1, c.2])
            .count()
    }

    #[test]
    fn frontier_plot_draws_every_series_and_the_base_and_repeats_bytes() {
        let dir = tempfile::tempdir().unwrap();
        let pt = |x: f64, y: f64| CurvePoint {
            x,
            y,
            lo: y - 3.0,
            hi: y + 3.0,
        };
        let series = vec![
            FrontierSeries {
                label: "fixed interval".into(),
                points: vec![pt(1.0, 45.0), pt(2.0, 50.0), pt(4.0, 52.0), pt(30.0, 54.0)],
                joined: true,
            },
            FrontierSeries {
                label: "AdaNav at a budget".into(),
                points: vec![pt(1.2, 44.0), pt(2.1, 46.0)],
                joined: true,
            },
            FrontierSeries {
                label: "prior".into(),
                points: vec![pt(3.0, 43.0)],
                joined: false,
            },
        ];
        let p = dir.path().join("frontier.png");
        plot_frontier(&p, "frontier", &series, Some((42.0, 39.0, 45.0)), "note").unwrap();
        let img = decode(&p);
        for c in &SERIES_RGB[..3] {
            assert!(coloured(&img, *c) > 30, "{c:?}");
        }
        assert!(coloured(&img, NOTE_RGB) > 30);
        let again = dir.path().join("again.png");
        plot_frontier(
            &again,
            "frontier",
            &series,
            Some((42.0, 39.0, 45.0)),
            "note",
        )
        .unwrap();
        assert_eq!(std::fs::read(&again).unwrap(), std::fs::read(&p).unwrap());
        // Only points at zero calls: a plot that says so, not an error.
        let none = vec![FrontierSeries {
            label: "base".into(),
            points: vec![pt(0.0, 42.0)],
            joined: false,
        }];
        let q = dir.path().join("empty.png");
        plot_frontier(&q, "frontier", &none, None, "").unwrap();
        assert_eq!(coloured(&decode(&q), SERIES_RGB[0]), 0);
    }

    #[test]
    fn entropy_plot_draws_both_lines_and_handles_empty() {
        let dir = tempfile::tempdir().unwrap();
        let stat = |step, mean, count| StepStat {
            step,
            mean,
            count,
            std_err: 0.1,
        };
        let curves = EntropyCurves {
            success: (0..10).map(|i| stat(i, 1.0 / (i + 1) as f64, 8)).collect(),
            failure: (0..10)
                .map(|i| stat(i, 1.5, if i < 6 { 5 } else { 2 }))
                .collect(),
            mean_success: Some(0.3),
            mean_failure: Some(1.5),
            n_success: 8,
            n_failure: 5,
            skipped_steps: 0,
        };
        let p = dir.path().join("plots/entropy_by_step.png");
        plot_entropy_by_step(&p, &curves).unwrap();
        let img = decode(&p);
        assert!(coloured(&img, SUCCESS_RGB) > 100);
        assert!(coloured(&img, FAILURE_RGB) > 100);
        let again = dir.path().join("again.png");
        plot_entropy_by_step(&again, &curves).unwrap();
        assert_eq!(std::fs::read(&again).unwrap(), std::fs::read(&p).unwrap());

        // The bands: without standard errors the same curves draw no tint, with them the
        // band pixels are tints of the line colours (between the colour and white).
        let flat = EntropyCurves {
            success: curves
                .success
                .iter()
                .map(|s| StepStat {
                    std_err: f64::NAN,
                    ..*s
                })
                .collect(),
            failure: curves
                .failure
                .iter()
                .map(|s| StepStat {
                    std_err: f64::NAN,
                    ..*s
                })
                .collect(),
            ..curves.clone()
        };
        let q = dir.path().join("flat.png");
        plot_entropy_by_step(&q, &flat).unwrap();
        let (banded, flat) = (decode(&p).to_rgb8(), decode(&q).to_rgb8());
        let tint = |px: &image::Rgb<u8>, c: RGBColor| {
            px.0 != [255, 255, 255]
                && px.0 != [c.0, c.1, c.2]
                && px.0[0] >= c.0
                && px.0[1] >= c.1
                && px.0[2] >= c.2
        };
        let changed: Vec<(&image::Rgb<u8>, &image::Rgb<u8>)> = banded
            .pixels()
            .zip(flat.pixels())
            .filter(|(a, b)| a != b)
            .collect();
        let blue = changed
            .iter()
            .filter(|(a, b)| b.0 == [255, 255, 255] && tint(a, SUCCESS_RGB))
            .count();
        assert!(blue > 2000, "{blue} success band pixels");
        let red = changed
            .iter()
            .filter(|(a, b)| b.0 == [255, 255, 255] && tint(a, FAILURE_RGB))
            .count();
        assert!(red > 500, "{red} failure band pixels");

        let empty = EntropyCurves {
            success: vec![],
            failure: vec![stat(0, 1.0, 2)],
            mean_success: None,
            mean_failure: Some(1.0),
            n_success: 0,
            n_failure: 2,
            skipped_steps: 0,
        };
        plot_entropy_by_step(&p, &empty).unwrap();
        let img = decode(&p);
        assert_eq!(coloured(&img, FAILURE_RGB), 0);
        // The "no data" text is drawn.
        assert!(img.to_rgb8().pixels().any(|p| p.0 != [255, 255, 255]));
    }

    #[test]
    fn histogram_modes_and_hard_share_plots_are_valid_pngs() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("hist.png");
        plot_reasoning_histogram(&p, &[(0, 3), (1, 5), (2, 0), (3, 1)]).unwrap();
        assert!(coloured(&decode(&p), SUCCESS_RGB) > 1000);
        plot_reasoning_histogram(&p, &[]).unwrap();
        decode(&p);

        let bin = |s: usize, d: usize, e: usize| ModeBin {
            step_start: s,
            step_end: s + 5,
            counts: BTreeMap::from([
                (ReasoningMode::Description, d),
                (ReasoningMode::ErrorCorrection, e),
            ]),
            decision_steps: 50,
        };
        let p = dir.path().join("modes.png");
        plot_mode_by_step(&p, &[bin(0, 4, 1), bin(5, 2, 3), bin(10, 0, 0)]).unwrap();
        let img = decode(&p);
        assert!(coloured(&img, mode_color(ReasoningMode::Description)) > 500);
        assert!(coloured(&img, mode_color(ReasoningMode::ErrorCorrection)) > 500);
        plot_mode_by_step(&p, &[]).unwrap();
        decode(&p);

        let share = HardShare {
            overall: Some(0.7),
            triggers: 10,
            in_hard: 7,
            episodes: 6,
            hard_episodes: 3,
            chance: Some(0.5),
            by_step: vec![
                HardBin {
                    step_start: 0,
                    step_end: 5,
                    share: Some(0.6),
                    triggers: 5,
                    in_hard: 3,
                },
                HardBin {
                    step_start: 5,
                    step_end: 10,
                    share: None,
                    triggers: 0,
                    in_hard: 0,
                },
                HardBin {
                    step_start: 10,
                    step_end: 15,
                    share: Some(0.8),
                    triggers: 5,
                    in_hard: 4,
                },
            ],
            first_step: 1,
            excluded_triggers: 2,
        };
        let p = dir.path().join("hard.png");
        plot_hard_share(&p, &share).unwrap();
        let img = decode(&p);
        assert!(coloured(&img, FAILURE_RGB) > 100);
        assert!(coloured(&img, SUCCESS_RGB) > 100);
        // The Wilson bars of 3 / 5 ([23 %, 88 %]) and 4 / 5 ([38 %, 96 %]) reach far
        // beyond the points at 60 % and 80 %: the red pixels span about 0.73 of the 1.05
        // share axis (the chart is about 400 pixels high), the points alone 0.2.
        let rows: Vec<u32> = img
            .to_rgb8()
            .enumerate_pixels()
            .filter(|(_, _, px)| px.0 == [FAILURE_RGB.0, FAILURE_RGB.1, FAILURE_RGB.2])
            .map(|(_, y, _)| y)
            .collect();
        let span = rows.iter().max().unwrap() - rows.iter().min().unwrap();
        assert!(span > 220, "error bars span {span} pixels");
        let again = dir.path().join("hard_again.png");
        plot_hard_share(&again, &share).unwrap();
        assert_eq!(std::fs::read(&again).unwrap(), std::fs::read(&p).unwrap());
        let none = HardShare {
            overall: None,
            triggers: 0,
            in_hard: 0,
            by_step: vec![],
            ..share
        };
        plot_hard_share(&p, &none).unwrap();
        decode(&p);
    }
}
