//! The error-vs-range PNG: MAE and RMSE per range bin, one line per model,
//! drawn with plotters into a buffer and encoded with the `image` crate the
//! workspace already uses (plotters' own encoder would pull a second one).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};

use crate::error::{Error, Result};
use crate::scoring::BinMetrics;

const WIDTH: u32 = 1400;
const HEIGHT: u32 = 560;

/// Where Debian/Ubuntu, Fedora and Arch put DejaVu Sans.
const FONT_CANDIDATES: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu-sans-fonts/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
];

/// `explicit` if given, else the first DejaVu Sans found on the system.
pub fn find_font(explicit: Option<&Path>) -> Result<PathBuf> {
    if let Some(p) = explicit {
        return if p.is_file() {
            Ok(p.to_owned())
        } else {
            Err(Error::Argument(format!(
                "--font {}: no such file",
                p.display()
            )))
        };
    }
    FONT_CANDIDATES
        .iter()
        .map(PathBuf::from)
        .find(|p| p.is_file())
        .ok_or_else(|| {
            Error::Argument(format!(
                "no TrueType font for the plot labels (looked for {}); install \
                 fonts-dejavu-core or pass --font FILE.ttf",
                FONT_CANDIDATES.join(", ")
            ))
        })
}

/// plotters' ab_glyph backend wants `'static` font bytes in a global table;
/// register the first font once per process.
fn register(font: &Path) -> Result<()> {
    static DONE: OnceLock<std::result::Result<(), String>> = OnceLock::new();
    DONE.get_or_init(|| {
        let bytes = std::fs::read(font).map_err(|e| format!("{}: {e}", font.display()))?;
        let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
        register_font("sans-serif", FontStyle::Normal, bytes)
            .map_err(|_| format!("{}: not a usable TrueType font", font.display()))
    })
    .clone()
    .map_err(Error::Argument)
}

const COLOURS: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(23, 190, 207),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
];

/// One chart of a figure: its caption, axis titles and one line per model.
struct Panel {
    caption: String,
    x_desc: &'static str,
    y_desc: String,
    series: Vec<(String, Vec<(f64, f64)>)>,
}

/// Draws MAE (left) and RMSE (right) against the bin centre for every
/// model and writes the PNG to `out`.
pub fn plot_error_by_range(
    title: &str,
    models: &[(String, Vec<BinMetrics>)],
    font: &Path,
    out: &Path,
) -> Result<()> {
    let panel = |name: &str, pick: fn(&BinMetrics) -> f64| Panel {
        caption: format!("{name} by true range"),
        x_desc: "true range (ft), bin centre",
        y_desc: format!("{name} (ft)"),
        series: models
            .iter()
            .map(|(label, bins)| {
                let points = bins
                    .iter()
                    .map(|b| (f64::from(b.lo_ft + b.hi_ft) / 2.0, pick(b)))
                    .collect();
                (label.clone(), points)
            })
            .collect(),
    };
    let x_max = models
        .iter()
        .flat_map(|(_, b)| b.iter().map(|b| b.hi_ft))
        .fold(1.0f32, f32::max);
    let panels = [panel("MAE", |b| b.mae_ft), panel("RMSE", |b| b.rmse_ft)];
    draw(title, &panels, f64::from(x_max), font, out)
}

/// One model at one box-jitter level, as [`plot_box_noise`] draws it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoisePoint {
    pub box_noise: f64,
    pub full_mae_ft: f64,
    /// `None` when no sample lies within 100 ft (a gap in the line).
    pub mae_0_100_ft: Option<f64>,
}

/// MAE against box jitter, one line per model: over the full range (left)
/// and within 100 ft (right).
pub fn plot_box_noise(
    title: &str,
    models: &[(String, Vec<NoisePoint>)],
    font: &Path,
    out: &Path,
) -> Result<()> {
    let panel = |caption: &str, pick: fn(&NoisePoint) -> Option<f64>| Panel {
        caption: caption.to_owned(),
        x_desc: "box jitter (± fraction of box size per edge)",
        y_desc: "MAE (ft)".into(),
        series: models
            .iter()
            .map(|(label, levels)| {
                let points = levels
                    .iter()
                    .filter_map(|l| pick(l).map(|y| (l.box_noise, y)))
                    .collect();
                (label.clone(), points)
            })
            .collect(),
    };
    let x_max = models
        .iter()
        .flat_map(|(_, l)| l.iter().map(|l| l.box_noise))
        .fold(0.0f64, f64::max);
    let panels = [
        panel("MAE, full range", |l| Some(l.full_mae_ft)),
        panel("MAE, 0-100 ft", |l| l.mae_0_100_ft),
    ];
    // A little room right of the last level so its markers are not cut.
    draw(title, &panels, (x_max * 1.05).max(0.01), font, out)
}

/// Draws `panels` side by side under `title` (x from 0 to `x_max`, y from 0
/// to a tenth above the largest value) and writes the PNG to `out`.
fn draw(title: &str, panels: &[Panel], x_max: f64, font: &Path, out: &Path) -> Result<()> {
    register(font)?;
    let fail = |e: &dyn std::fmt::Display| Error::Encode {
        path: out.to_owned(),
        reason: e.to_string(),
    };
    let mut buf = vec![0u8; (WIDTH * HEIGHT * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (WIDTH, HEIGHT)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| fail(&e))?;
        let title = title.trim_start_matches('#').trim();
        let root = root
            .titled(title, ("sans-serif", 22))
            .map_err(|e| fail(&e))?;
        let areas = root.split_evenly((1, panels.len().max(1)));
        for (area, panel) in areas.iter().zip(panels) {
            let y_max = panel
                .series
                .iter()
                .flat_map(|(_, p)| p.iter().map(|p| p.1))
                .fold(1.0f64, f64::max)
                * 1.1;
            let mut chart = ChartBuilder::on(area)
                .margin(16)
                .caption(&panel.caption, ("sans-serif", 18))
                .x_label_area_size(44)
                .y_label_area_size(60)
                .build_cartesian_2d(0f64..x_max, 0f64..y_max)
                .map_err(|e| fail(&e))?;
            chart
                .configure_mesh()
                .x_desc(panel.x_desc)
                .y_desc(&panel.y_desc)
                .label_style(("sans-serif", 14))
                .draw()
                .map_err(|e| fail(&e))?;
            for (i, (label, points)) in panel.series.iter().enumerate() {
                let colour = COLOURS[i % COLOURS.len()];
                chart
                    .draw_series(LineSeries::new(points.clone(), colour.stroke_width(2)))
                    .map_err(|e| fail(&e))?
                    .label(label.as_str())
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
                    });
                chart
                    .draw_series(points.iter().map(|&p| Circle::new(p, 3, colour.filled())))
                    .map_err(|e| fail(&e))?;
            }
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperLeft)
                .label_font(("sans-serif", 14))
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .draw()
                .map_err(|e| fail(&e))?;
        }
        root.present().map_err(|e| fail(&e))?;
    }
    let img = image::RgbImage::from_raw(WIDTH, HEIGHT, buf)
        .ok_or_else(|| fail(&"plot buffer has the wrong size"))?;
    img.save(out).map_err(|e| fail(&e))
}
