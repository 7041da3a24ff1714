//! Cumulative error curves: for each data set and part, the fraction of test objects whose
//! Chamfer distance is below x, one curve per method (plotters on an in-memory bitmap, written
//! with the PNG writer of [`crate::render`]).

use std::path::Path;
use std::sync::OnceLock;

use plotters::prelude::*;

use super::report::CD_SCALE;
use super::{EvalError, EvalReport};
use crate::render::RgbImage;

/// Default width of the curves' picture in pixels.
pub const CURVES_WIDTH: u32 = 1200;

/// Default height of the curves' picture in pixels, for two data sets.
pub const CURVES_HEIGHT: u32 = 900;

/// Font family the plots ask for; registered from the Noto Sans bytes of `ttf-noto-sans` (OFL),
/// so no system font library is involved.
const FONT: &str = "sans-serif";

/// Curve colours by method position (wrapping), distinguishable and printable.
const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

/// Registers the embedded font once per process.
fn register_font() -> Result<(), EvalError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        plotters::style::register_font(FONT, FontStyle::Normal, ttf_noto_sans::REGULAR).is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(EvalError::Plot("the embedded font cannot be read".into()))
    }
}

/// Points of a cumulative step curve over `errors` (×1e-4): at each sorted value the fraction
/// of all `errors` (failures, `None`, included in the count) at or below it, from `(low, 0)`
/// to `(high, final fraction)`.
pub(super) fn step_curve(errors: &[Option<f64>], low: f64, high: f64) -> Vec<(f64, f64)> {
    let total = errors.len().max(1) as f64;
    let mut values: Vec<f64> = errors
        .iter()
        .flatten()
        .map(|v| v * CD_SCALE)
        .filter(|v| v.is_finite())
        .collect();
    values.sort_by(f64::total_cmp);
    let mut points = vec![(low, 0.0)];
    for (i, &v) in values.iter().enumerate() {
        let x = v.clamp(low, high);
        points.push((x, i as f64 / total));
        points.push((x, (i + 1) as f64 / total));
    }
    points.push((high, values.len() as f64 / total));
    points
}

/// The x range (×1e-4) that shows every finite value and floor with some room, on a log axis.
fn x_range(report: &EvalReport) -> (f64, f64) {
    let mut low = f64::INFINITY;
    let mut high = f64::NEG_INFINITY;
    let mut include = |v: f64| {
        if v.is_finite() && v > 0.0 {
            low = low.min(v);
            high = high.max(v);
        }
    };
    for row in &report.rows {
        for score in [row.complete, row.restoration].into_iter().flatten() {
            include(score.chamfer * CD_SCALE);
        }
        if let Some(floors) = row.floors {
            include(floors.complete * CD_SCALE);
            include(floors.restoration * CD_SCALE);
        }
    }
    if !low.is_finite() {
        return (0.1, 100.0);
    }
    // Whole decades, at least two, so the log axis has labelled ticks.
    let low = 10f64.powf(low.log10().floor());
    let high = 10f64.powf(high.log10().ceil()).max(low * 100.0);
    (low, high)
}

/// Draws the curves: one row of panels per data set, the complete shape on the left and the
/// restoration on the right, CD ×1e-4 at the table's sample count on a log axis, the mean
/// sampling floor as a dashed grey line; written to `path` as a PNG of `width`×`height`.
pub fn write_curves_png(
    report: &EvalReport,
    path: &Path,
    width: u32,
    height: u32,
) -> Result<(), EvalError> {
    register_font()?;
    if width < 200 || height < 150 || width > 1 << 14 || height > 1 << 14 {
        return Err(EvalError::InvalidConfig(format!(
            "the curves need between 200×150 and 16384² pixels, got {width}×{height}"
        )));
    }
    let mut pixels = vec![255u8; width as usize * height as usize * 3];
    draw(report, &mut pixels, width, height).map_err(EvalError::Plot)?;
    RgbImage {
        width,
        height,
        pixels,
    }
    .write_png(path)?;
    Ok(())
}

/// Height of the strip above the panels that holds the title and the shared legend.
const HEADER_HEIGHT: u32 = 76;

/// A log-axis tick: as many decimals as a value below 1 needs, none above.
fn tick_label(value: f64) -> String {
    let decimals = (-value.log10().floor()).max(0.0) as usize;
    format!("{value:.decimals$}")
}

fn draw(report: &EvalReport, pixels: &mut [u8], width: u32, height: u32) -> Result<(), String> {
    let failed = |e: &dyn std::fmt::Display| e.to_string();
    let root = BitMapBackend::with_buffer(pixels, (width, height)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| failed(&e))?;
    let (header, body) = root.split_vertically(HEADER_HEIGHT);
    let samples = report.config.table_samples;
    let legend = header
        .titled(
            &format!("Cumulative Chamfer error at {samples} points: fraction of objects below x"),
            (FONT, 22),
        )
        .map_err(|e| failed(&e))?;
    let labels = report.method_labels();
    let grey = RGBColor(128, 128, 128);
    // The legend is shared by all panels, in one row: each entry a line sample and its label.
    let entry_style = TextStyle::from((FONT, 15).into_font()).color(&BLACK);
    let mut x = 16;
    let y = 18;
    let entries = labels.iter().map(|&label| {
        let ran = report
            .config
            .datasets
            .iter()
            .any(|&d| !report.errors(d, label, false).is_empty());
        if ran {
            label.to_string()
        } else {
            format!("{label} (not run)")
        }
    });
    for (i, label) in std::iter::once("sampling floor (mean)".to_string())
        .chain(entries)
        .enumerate()
    {
        if i == 0 {
            for dash in 0..3 {
                let from = x + dash * 10;
                legend
                    .draw(&PathElement::new(
                        [(from, y), (from + 6, y)],
                        grey.stroke_width(1),
                    ))
                    .map_err(|e| failed(&e))?;
            }
        } else {
            let colour = PALETTE[(i - 1) % PALETTE.len()];
            legend
                .draw(&PathElement::new(
                    [(x, y), (x + 26, y)],
                    colour.stroke_width(3),
                ))
                .map_err(|e| failed(&e))?;
        }
        legend
            .draw(&Text::new(
                label.to_string(),
                (x + 32, y - 9),
                entry_style.clone(),
            ))
            .map_err(|e| failed(&e))?;
        let (text_width, _) = legend
            .estimate_text_size(&label, &entry_style)
            .map_err(|e| failed(&e))?;
        x += 32 + text_width as i32 + 28;
    }

    let datasets = &report.config.datasets;
    let panels = body.split_evenly((datasets.len().max(1), 2));
    let (low, high) = x_range(report);
    for (panel, (dataset, complete)) in panels
        .iter()
        .zip(datasets.iter().flat_map(|&d| [(d, true), (d, false)]))
    {
        let part = if complete {
            "complete shape"
        } else {
            "restoration"
        };
        let mut chart = ChartBuilder::on(panel)
            .caption(format!("{dataset}: {part}"), (FONT, 17))
            .margin(10)
            .margin_right(30)
            .x_label_area_size(42)
            .y_label_area_size(52)
            .build_cartesian_2d((low..high).log_scale(), 0.0f64..1.0)
            .map_err(|e| failed(&e))?;
        chart
            .configure_mesh()
            .x_desc("CD ×1e-4 (log scale)")
            .y_desc("fraction of objects")
            .x_label_formatter(&|v| tick_label(*v))
            .label_style((FONT, 13))
            .axis_desc_style((FONT, 14))
            .light_line_style(RGBColor(238, 238, 238))
            .draw()
            .map_err(|e| failed(&e))?;
        let floors = report.floors(dataset, None);
        let floor = if complete {
            floors.complete.mean
        } else {
            floors.restoration.mean
        } * CD_SCALE;
        if floor.is_finite() && floor > 0.0 {
            chart
                .draw_series(DashedLineSeries::new(
                    [(floor, 0.0), (floor, 1.0)],
                    6,
                    4,
                    grey.stroke_width(1),
                ))
                .map_err(|e| failed(&e))?;
        }
        for (i, label) in labels.iter().enumerate() {
            let errors = report.errors(dataset, label, complete);
            if errors.is_empty() {
                continue;
            }
            let colour = PALETTE[i % PALETTE.len()];
            chart
                .draw_series(LineSeries::new(
                    step_curve(&errors, low, high),
                    colour.stroke_width(2),
                ))
                .map_err(|e| failed(&e))?;
        }
    }
    root.present().map_err(|e| failed(&e))
}
