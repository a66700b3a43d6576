//! Figures (plotters): scatter maps of states. PNG for papers and a quick look; each file is
//! drawn to a temporary name and renamed.

use std::path::Path;

use anyhow::{Context, Result, anyhow};
use plotters::prelude::*;

/// One group of points with its legend label and colour.
pub struct Series {
    pub label: String,
    pub color: RGBColor,
    pub points: Vec<(f32, f32)>,
}

/// Colours that stay apart in print and for common colour-vision deficiencies (Okabe–Ito).
pub const PALETTE: [RGBColor; 7] = [
    RGBColor(0, 114, 178),
    RGBColor(213, 94, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(230, 159, 0),
    RGBColor(86, 180, 233),
    RGBColor(240, 228, 66),
];
pub const GREY: RGBColor = RGBColor(190, 190, 190);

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
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir)?;
    let staging = tempfile::Builder::new().suffix(".png").tempfile_in(dir)?;
    {
        let root = BitMapBackend::new(staging.path(), (1000, 800)).into_drawing_area();
        root.fill(&WHITE)?;
        // Long titles (a highway predicate) shrink to fit the width.
        let title_size = (1900 / title.chars().count().max(1) as u32).clamp(13, 24);
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", title_size))
            .margin(20)
            .x_label_area_size(50)
            .y_label_area_size(70)
            .build_cartesian_2d(x0..x1, y0..y1)?;
        chart.configure_mesh().x_desc(x_label).y_desc(y_label).label_style(("sans-serif", 18)).draw()?;
        for s in series {
            let color = s.color;
            chart
                .draw_series(s.points.iter().map(|(x, y)| Circle::new((*x, *y), 2, color.mix(0.6).filled())))?
                .label(format!("{} ({})", s.label, s.points.len()))
                .legend(move |(x, y)| Circle::new((x + 10, y), 5, color.filled()));
        }
        chart.configure_series_labels().position(SeriesLabelPosition::UpperLeft).background_style(WHITE.mix(0.85)).border_style(BLACK).label_font(("sans-serif", 18)).draw()?;
        root.present().context("rendering the PNG")?;
    }
    staging.persist(path).map_err(|e| e.error).with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
