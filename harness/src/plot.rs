//! Figures (plotters): scatter maps of states. PNG for papers and a quick look; each file is
//! drawn to a temporary name and renamed.

use std::path::Path;

use anyhow::{Context, Result, anyhow};
use plotters::coord::ranged1d::Ranged;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

/// One group of points with its legend label and colour.
pub struct Series {
    pub label: String,
    pub color: RGBColor,
    pub points: Vec<(f32, f32)>,
}

/// Colours that stay apart in print and for common colour-vision deficiencies (Okabe–Ito's
/// eight, black last), then four more for reports of more than eight algorithms.
pub const PALETTE: [RGBColor; 12] = [
    hex(0x0072B2), hex(0xD55E00), hex(0x009E73), hex(0xCC79A7), hex(0xE69F00), hex(0x56B4E9), hex(0xF0E442), hex(0x000000),
    // Beyond Okabe-Ito's eight: Paul Tol's wine, indigo, olive and a dark grey.
    hex(0x882255), hex(0x332288), hex(0x999933), hex(0x666666),
];
pub const GREY: RGBColor = hex(0xBEBEBE);

/// A colour as its published hex code.
const fn hex(code: u32) -> RGBColor {
    RGBColor((code >> 16) as u8, (code >> 8) as u8, code as u8)
}

/// Spread points of a feature that takes few distinct values (MiniGrid's image codes), so that
/// stacked points become visible clouds: a deterministic offset of up to ±30% of the smallest gap.
/// Returns whether any axis was jittered (the caller says so in the title).
pub fn jitter_discrete(series: &mut [Series]) -> bool {
    let mut jittered = false;
    for axis in 0..2 {
        let mut values: Vec<f32> = series.iter().flat_map(|s| s.points.iter().map(move |p| if axis == 0 { p.0 } else { p.1 })).collect();
        values.sort_by(f32::total_cmp);
        values.dedup();
        if values.len() < 2 || values.len() > 12 {
            continue;
        }
        let gap = values.windows(2).map(|w| w[1] - w[0]).fold(f32::INFINITY, f32::min);
        let mut rng = crate::seed::rng(axis as u64, "plot-jitter");
        for s in series.iter_mut() {
            for p in &mut s.points {
                let offset = (rand::RngExt::random::<f32>(&mut rng) - 0.5) * 0.6 * gap;
                if axis == 0 { p.0 += offset } else { p.1 += offset }
            }
        }
        jittered = true;
    }
    jittered
}

pub fn scatter_png(path: &Path, title: &str, x_label: &str, y_label: &str, series: &[Series]) -> Result<()> {
    let all = series.iter().flat_map(|s| s.points.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (f32::INFINITY, f32::NEG_INFINITY, f32::INFINITY, f32::NEG_INFINITY);
    for (x, y) in all {
        x0 = x0.min(*x);
        x1 = x1.max(*x);
        y0 = y0.min(*y);
        y1 = y1.max(*y);
    }
    if !x0.is_finite() {
        return Err(anyhow!("nothing to plot: no points"));
    }
    let pad = |lo: f32, hi: f32| {
        let span = (hi - lo).max(1e-3) * 0.04;
        (lo - span, hi + span)
    };
    let ((x0, x1), (y0, y1)) = (pad(x0, x1), pad(y0, y1));
    staged(path, |file| {
        let root = BitMapBackend::new(file, (1000, 800)).into_drawing_area();
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, title_font(title, 1900))
            .margin(20)
            .x_label_area_size(50)
            .y_label_area_size(70)
            .build_cartesian_2d(x0..x1, y0..y1)?;
        let (x_ticks, y_ticks) = (tick_labels(f64::from(x0), f64::from(x1)), tick_labels(f64::from(y0), f64::from(y1)));
        chart
            .configure_mesh()
            .x_labels(TICKS)
            .y_labels(TICKS)
            .x_desc(x_label)
            .y_desc(y_label)
            .x_label_formatter(&|x: &f32| x_ticks(&f64::from(*x)))
            .y_label_formatter(&|y: &f32| y_ticks(&f64::from(*y)))
            .label_style(("sans-serif", 18))
            .draw()?;
        for s in series {
            let color = s.color;
            chart
                .draw_series(s.points.iter().map(|(x, y)| Circle::new((*x, *y), 2, color.mix(0.6).filled())))?
                .label(format!("{} ({})", s.label, s.points.len()))
                .legend(move |(x, y)| Circle::new((x + 10, y), 5, color.filled()));
        }
        draw_legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
        root.present()?;
        Ok(())
    })
}

/// The caption font: long titles (a highway predicate) shrink to fit about `budget` pixels.
fn title_font(title: &str, budget: u32) -> (&'static str, u32) {
    ("sans-serif", (budget / title.chars().count().max(1) as u32).clamp(13, 24))
}

fn draw_legend<'a, DB: DrawingBackend + 'a, CT: plotters::coord::CoordTranslate>(chart: &mut ChartContext<'a, DB, CT>, position: SeriesLabelPosition) -> Drawn
where
    DB::ErrorType: 'static,
{
    chart.configure_series_labels().position(position).background_style(WHITE.mix(0.85)).border_style(BLACK).label_font(("sans-serif", 18)).draw()?;
    Ok(())
}

/// Draw `target` whole or not at all: into a temporary file beside it (same extension), renamed.
fn staged(target: &Path, draw: impl FnOnce(&Path) -> Drawn) -> Result<()> {
    let dir = target.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir)?;
    let suffix = target.extension().map(|e| format!(".{}", e.to_string_lossy())).unwrap_or_default();
    let staging = tempfile::Builder::new().suffix(&suffix).tempfile_in(dir)?;
    draw(staging.path()).map_err(|e| anyhow!("drawing {}: {e}", target.display()))?;
    crate::fsio::set_readable(staging.path())?;
    staging.persist(target).map_err(|e| e.error).with_context(|| format!("writing {}", target.display()))?;
    Ok(())
}

/// A curve with an optional confidence band: (x, y, band low, band high) per point.
#[derive(Clone)]
pub struct Curve {
    pub label: String,
    pub color: RGBColor,
    /// Drawn dashed whatever its colour: a curve that often lies on another's (a learner acting
    /// by the rules, on its own learner's) lets the one beneath show through.
    pub dashed: bool,
    pub points: Vec<(f64, f64, f64, f64)>,
}

/// One series of a grouped interval chart: per group, (value, interval low, interval high).
pub struct Bars {
    pub label: String,
    pub color: RGBColor,
    pub values: Vec<Option<(f64, f64, f64)>>,
}

/// The axis range around [lo, hi] with a 5% margin. Where every value is the same (a task no
/// learner solves returns 0 everywhere) a margin of the span would be invisible and every tick
/// would read the same, so the axis gets ±1% of the value, at least ±0.5.
fn padded(lo: f64, hi: f64) -> (f64, f64) {
    let span = (hi - lo).abs();
    if span <= 1e-9 * lo.abs().max(1.0) {
        let half = (lo.abs() * 0.01).max(0.5);
        return (lo - half, hi + half);
    }
    (lo - span * 0.05, hi + span * 0.05)
}

type Drawn = std::result::Result<(), Box<dyn std::error::Error>>;

/// Labelled ticks an axis (plotters' default, set explicitly so `tick_labels` sees the same).
const TICKS: usize = 11;

/// Tick labels for the axis from `lo` to `hi`: as many decimals as the step between plotters'
/// ticks needs, so episodes read "20", not "20.0", and fractions "0.1", not "0.10"; and a tick at
/// zero reads "0.0", not "-0.0" (a step summed from a negative start lands a hair below zero).
fn tick_labels(lo: f64, hi: f64) -> impl Fn(&f64) -> String {
    let ticks = if lo < hi { RangedCoordf64::from(lo..hi).key_points(TICKS) } else { Vec::new() };
    let step = ticks.windows(2).map(|pair| pair[1] - pair[0]).fold(f64::INFINITY, f64::min);
    let whole = |decimals: i32| {
        let scaled = step * 10f64.powi(decimals);
        (scaled - scaled.round()).abs() < 1e-6 * scaled.max(1.0)
    };
    let decimals = if step.is_finite() && step > 0.0 { (0..12).find(|&d| whole(d)).unwrap_or(12) as usize } else { 1 };
    move |value| {
        let label = format!("{value:.decimals$}");
        if label.bytes().all(|b| matches!(b, b'-' | b'0' | b'.')) { label.trim_start_matches('-').to_string() } else { label }
    }
}

fn draw_curves<DB: DrawingBackend>(root: DrawingArea<DB, plotters::coord::Shift>, title: &str, x_label: &str, y_label: &str, curves: &[Curve], y_spans: Option<(f64, f64)>) -> Drawn
where
    DB::ErrorType: 'static,
{
    let all = curves.iter().flat_map(|c| c.points.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for &(x, y, lo, hi) in all {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y).min(lo);
        y1 = y1.max(y).max(hi);
    }
    if let Some((low, high)) = y_spans {
        (y0, y1) = (y0.min(low), y1.max(high));
    }
    let ((x0, x1), (y0, y1)) = (padded(x0, x1), padded(y0, y1));
    root.fill(&WHITE)?;
    // The legend gets its own column right of the plot, as in the interval charts: a suite with a
    // grid of variants has a dozen curves, whose legend inside the plot would hide them.
    let body = root.titled(title, title_font(title, 1800))?;
    let (plot_area, legend_area) = body.split_horizontally(body.dim_in_pixel().0.saturating_sub(legend_width(curves)));
    let mut chart = ChartBuilder::on(&plot_area).margin(20).x_label_area_size(50).y_label_area_size(80).build_cartesian_2d(x0..x1, y0..y1)?;
    let (x_ticks, y_ticks) = (tick_labels(x0, x1), tick_labels(y0, y1));
    chart.configure_mesh().x_labels(TICKS).y_labels(TICKS).x_desc(x_label).y_desc(y_label).x_label_formatter(&x_ticks).y_label_formatter(&y_ticks).label_style(("sans-serif", 18)).draw()?;
    for (index, curve) in curves.iter().enumerate() {
        let color = curve.color;
        if curve.points.iter().any(|p| p.2 != p.1 || p.3 != p.1) {
            let band: Vec<(f64, f64)> = curve.points.iter().map(|p| (p.0, p.3)).chain(curve.points.iter().rev().map(|p| (p.0, p.2))).collect();
            chart.draw_series(std::iter::once(Polygon::new(band, color.mix(0.18).filled())))?;
        }
        // More curves than colours: a colour's second use is dashed, in the legend too.
        let dashed = curve.dashed || curves[..index].iter().any(|c| c.color == color);
        let line = curve.points.iter().map(|p| (p.0, p.1));
        let row = 40 + 28 * index as i32;
        if dashed {
            chart.draw_series(DashedLineSeries::new(line, 10, 6, color.stroke_width(3)))?;
            legend_area.draw(&PathElement::new(vec![(4, row), (11, row)], color.stroke_width(3)))?;
            legend_area.draw(&PathElement::new(vec![(17, row), (24, row)], color.stroke_width(3)))?;
        } else {
            chart.draw_series(LineSeries::new(line, color.stroke_width(3)))?;
            legend_area.draw(&PathElement::new(vec![(4, row), (24, row)], color.stroke_width(3)))?;
        }
        legend_area.draw(&Text::new(curve.label.clone(), (32, row - 9), ("sans-serif", 18)))?;
        // Markers show where evaluations were made; dense curves (profiles) need none.
        if curve.points.len() <= 40 {
            chart.draw_series(curve.points.iter().map(|p| Circle::new((p.0, p.1), 3, color.filled())))?;
        }
    }
    root.present()?;
    Ok(())
}

/// Pixels of the legend column: the longest label at about 11 px a character, and the key.
fn legend_width(curves: &[Curve]) -> u32 {
    curves.iter().map(|c| c.label.chars().count()).max().unwrap_or(0) as u32 * 11 + 60
}

/// Grouped dot-and-whisker chart: returns have no natural zero, so bars' lengths would mislead.
fn draw_intervals<DB: DrawingBackend>(root: DrawingArea<DB, plotters::coord::Shift>, title: &str, y_label: &str, groups: &[String], series: &[Bars]) -> Drawn
where
    DB::ErrorType: 'static,
{
    let values = series.iter().flat_map(|b| b.values.iter().flatten());
    let (mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY);
    for &(v, lo, hi) in values {
        y0 = y0.min(v).min(lo);
        y1 = y1.max(v).max(hi);
    }
    let (y0, y1) = padded(y0, y1);
    let width = 1.0 / (series.len() as f64 + 1.0);
    root.fill(&WHITE)?;
    // The legend gets its own column right of the plot: inside, it would hide points or need
    // headroom that squeezes the data into part of the height.
    let body = root.titled(title, title_font(title, 1800))?;
    let longest = series.iter().map(|b| b.label.chars().count()).max().unwrap_or(0) as u32;
    let (plot_area, legend_area) = body.split_horizontally(body.dim_in_pixel().0.saturating_sub(longest * 11 + 60));
    let mut chart = ChartBuilder::on(&plot_area)
        .margin(20)
        .x_label_area_size(50)
        .y_label_area_size(80)
        .build_cartesian_2d(0.0f64..groups.len() as f64, y0..y1)?;
    let names = groups.to_vec();
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(groups.len() * 2 + 1)
        .x_label_formatter(&move |x| {
            let centre = x - 0.5;
            let index = centre.round();
            if (centre - index).abs() < 1e-6 && index >= 0.0 { names.get(index as usize).cloned().unwrap_or_default() } else { String::new() }
        })
        .y_labels(TICKS)
        .y_label_formatter(&tick_labels(y0, y1))
        .y_desc(y_label)
        .label_style(("sans-serif", 18))
        .draw()?;
    for (series_index, one) in series.iter().enumerate() {
        let color = one.color;
        let x_of = |group: usize| group as f64 + width * (series_index as f64 + 1.0);
        let drawn: Vec<(usize, (f64, f64, f64))> = one.values.iter().enumerate().filter_map(|(g, v)| v.map(|v| (g, v))).collect();
        chart.draw_series(drawn.iter().map(|&(g, (_, lo, hi))| PathElement::new(vec![(x_of(g), lo), (x_of(g), hi)], color.stroke_width(3))))?;
        // More series than colours: a colour's second use is a ring, in the legend too.
        let style = if series[..series_index].iter().any(|b| b.color == color) { color.stroke_width(3) } else { color.filled() };
        chart.draw_series(drawn.iter().map(|&(g, (v, _, _))| Circle::new((x_of(g), v), 7, style)))?;
        let row = 40 + 28 * series_index as i32;
        legend_area.draw(&Circle::new((14, row), 6, style))?;
        legend_area.draw(&Text::new(one.label.clone(), (28, row - 9), ("sans-serif", 18)))?;
    }
    root.present()?;
    Ok(())
}

/// Draw into `stem.png` and `stem.svg`, each written whole or not at all.
fn both_formats(stem: &Path, draw: impl Fn(&Path, bool) -> Drawn) -> Result<()> {
    for svg in [false, true] {
        staged(&stem.with_extension(if svg { "svg" } else { "png" }), |file| draw(file, svg))?;
    }
    Ok(())
}

const SIZE: (u32, u32) = (1000, 650);

/// Line chart with bands, the legend in a column of its own (the figure widens to hold it).
pub fn curves(stem: &Path, title: &str, x_label: &str, y_label: &str, curves: &[Curve]) -> Result<()> {
    curves_spanning(stem, title, x_label, y_label, curves, None)
}

/// Line chart of fractions (performance profiles): the y axis always spans [0, 1], so a curve
/// that stays at 0 or 1 reads as such, never on an axis of negative fractions.
pub fn fractions(stem: &Path, title: &str, x_label: &str, y_label: &str, curves: &[Curve]) -> Result<()> {
    curves_spanning(stem, title, x_label, y_label, curves, Some((0.0, 1.0)))
}

fn curves_spanning(stem: &Path, title: &str, x_label: &str, y_label: &str, curves: &[Curve], y_spans: Option<(f64, f64)>) -> Result<()> {
    if curves.iter().all(|c| c.points.is_empty()) {
        return Err(anyhow!("nothing to plot for {}", stem.display()));
    }
    let size = (SIZE.0 + legend_width(curves), SIZE.1);
    both_formats(stem, |file, svg| {
        if svg { draw_curves(SVGBackend::new(file, size).into_drawing_area(), title, x_label, y_label, curves, y_spans) } else { draw_curves(BitMapBackend::new(file, size).into_drawing_area(), title, x_label, y_label, curves, y_spans) }
    })
}

pub fn intervals(stem: &Path, title: &str, y_label: &str, groups: &[String], bars: &[Bars]) -> Result<()> {
    if bars.iter().all(|b| b.values.iter().all(Option::is_none)) {
        return Err(anyhow!("nothing to plot for {}", stem.display()));
    }
    both_formats(stem, |file, svg| {
        if svg { draw_intervals(SVGBackend::new(file, SIZE).into_drawing_area(), title, y_label, groups, bars) } else { draw_intervals(BitMapBackend::new(file, SIZE).into_drawing_area(), title, y_label, groups, bars) }
    })
}

#[cfg(test)]
mod tests {
    use super::{Curve, PALETTE, draw_curves, padded, tick_labels};
    use plotters::prelude::*;

    /// Lines drawn in one SVG chart: a solid curve is one polyline, a dashed one a polyline per dash.
    fn polylines(curves: &[Curve]) -> usize {
        let mut svg = String::new();
        draw_curves(SVGBackend::with_string(&mut svg, (800, 500)).into_drawing_area(), "t", "x", "y", curves, None).expect("drawn");
        svg.matches("<polyline").count()
    }

    #[test]
    fn a_curve_marked_dashed_is_dashed_whatever_its_colour() {
        let curve = |label: &str, color, dashed| Curve { label: label.into(), color, dashed, points: vec![(0.0, 1.0, 1.0, 1.0), (10.0, 2.0, 2.0, 2.0)] };
        let solid = polylines(&[curve("cql", PALETTE[0], false), curve("cql+DK", PALETTE[1], false)]);
        let dashed = polylines(&[curve("cql", PALETTE[0], false), curve("cql+DK", PALETTE[1], true)]);
        assert!(dashed > solid + 2, "the dashed curve is drawn in dashes: {dashed} polylines against {solid}");
    }

    #[test]
    fn a_constant_series_gets_an_axis_whose_ticks_differ() {
        assert_eq!(padded(0.0, 0.0), (-0.5, 0.5));
        assert_eq!(padded(613.7, 613.7), (613.7 - 6.137, 613.7 + 6.137));
        assert_eq!(padded(0.0, 10.0), (-0.5, 10.5));
    }

    #[test]
    fn ticks_carry_the_decimals_their_step_needs_and_zero_has_no_sign() {
        // An episode axis (-10 to 210) steps by 20: whole numbers.
        let episodes = tick_labels(-10.0, 210.0);
        assert_eq!((episodes(&20.0), episodes(&200.0)), ("20".to_string(), "200".to_string()));
        // A return axis (-1.1 to 1.1) steps by 0.2: one decimal; a tick summed to -1e-16 is 0.
        let returns = tick_labels(-1.1, 1.1);
        assert_eq!((returns(&-0.4), returns(&-1.1e-16)), ("-0.4".to_string(), "0.0".to_string()));
        // A profile's axis (-0.05 to 1.05) steps by 0.1, not 0.10.
        assert_eq!(tick_labels(-0.05, 1.05)(&0.3), "0.3");
        // A narrow axis steps by 0.005: three decimals.
        assert_eq!(tick_labels(0.0, 0.04)(&0.015), "0.015");
        assert_eq!(tick_labels(3.0, 3.0)(&3.0), "3.0");
    }
}
