//! What `eval` prints and writes: the run summary, the regime table (and
//! calibration) per jitter level through the same writers `compare` uses,
//! the box-noise table and plot across levels, and a JSON summary.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::Serialize;

use super::output::{EvalOutput, Level, ModelInfo, Skip, SpanReport};
use crate::dataset::DropCounts;
use crate::error::{Error, Result};
use crate::eval::{self, NoisePoint, plot_box_noise};
use crate::scoring::RegimeMetrics;
use crate::train::SpanMode;

/// What [`write_eval_report`] produced.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalReport {
    /// Everything to print: summary, per-level tables, box-noise table.
    pub text: String,
    pub files: Vec<PathBuf>,
}

/// `0.05` → `±0.05`: the level as table columns and directories name it.
fn level_name(f: f64) -> String {
    format!("±{f}")
}

/// Full and 0–100 ft figures of one row at one level.
fn key_figures(p: &eval::Predictions) -> Result<(RegimeMetrics, RegimeMetrics)> {
    let r = p.regimes()?;
    match (r.first(), r.last()) {
        (Some(full), Some(near)) => Ok((*full, *near)),
        _ => Err(Error::Data("no regimes".into())),
    }
}

fn cell(v: Option<f64>) -> String {
    v.map_or_else(|| "–".to_owned(), |x| format!("{x:.2}"))
}

/// One row per model (the pinhole included), per level the full-range MAE,
/// the 0–100 ft MAE and the full-range RMSE, in feet.
pub fn box_noise_markdown(levels: &[Level]) -> Result<String> {
    let mut s = String::from("| Model |");
    for l in levels {
        let n = level_name(l.box_noise);
        let _ = write!(s, " {n} Full MAE | {n} 0-100 MAE | {n} Full RMSE |");
    }
    s.push_str("\n|---|");
    s.push_str(&"---:|".repeat(3 * levels.len()));
    s.push('\n');
    for (row, label) in labels(levels).iter().enumerate() {
        let _ = write!(s, "| {label} |");
        for l in levels {
            let Some(p) = l.predictions.get(row) else {
                continue;
            };
            let (full, near) = key_figures(p)?;
            let _ = write!(
                s,
                " {} | {} | {} |",
                cell(full.mae_ft),
                cell(near.mae_ft),
                cell(full.rmse_ft)
            );
        }
        s.push('\n');
    }
    Ok(s)
}

/// [`box_noise_markdown`] as CSV: `model`, then per level
/// `full_mae_ft@F,mae_0_100_ft@F,full_rmse_ft@F`.
pub fn box_noise_csv(levels: &[Level]) -> Result<String> {
    let mut s = String::from("model");
    for l in levels {
        let f = l.box_noise;
        let _ = write!(s, ",full_mae_ft@{f},mae_0_100_ft@{f},full_rmse_ft@{f}");
    }
    s.push('\n');
    let v = |x: Option<f64>| x.map_or_else(String::new, |x| format!("{x:.4}"));
    for (row, label) in labels(levels).iter().enumerate() {
        s.push_str(label);
        for l in levels {
            if let Some(p) = l.predictions.get(row) {
                let (full, near) = key_figures(p)?;
                let _ = write!(
                    s,
                    ",{},{},{}",
                    v(full.mae_ft),
                    v(near.mae_ft),
                    v(full.rmse_ft)
                );
            }
        }
        s.push('\n');
    }
    Ok(s)
}

fn labels(levels: &[Level]) -> Vec<String> {
    levels.first().map_or_else(Vec::new, |l| {
        l.predictions.iter().map(|p| p.label.clone()).collect()
    })
}

fn summary_text(out: &EvalOutput) -> String {
    let root = &out.root;
    let evaluated = out.frames - out.skipped.iter().filter(|s| s.line.is_none()).count();
    let mut s = format!(
        "eval: {} {} samples from {evaluated} of {} frames in {}",
        out.samples.len(),
        out.split.name(),
        out.frames,
        root.display()
    );
    if let Some(span) = out.span_m {
        let _ = write!(s, "; pinhole span {span:.4} m");
    }
    s.push('\n');
    if let Some(line) = span_line(out) {
        let _ = writeln!(s, "{line}");
    }
    if out.drops.total() > 0 {
        let d: Vec<String> = out
            .drops
            .0
            .iter()
            .map(|(r, n)| format!("{} {n}", r.name()))
            .collect();
        let _ = writeln!(s, "dropped by the reader: {}", d.join(", "));
    }
    if !out.skipped.is_empty() {
        let lost: usize = out.skipped.iter().map(|k| k.samples).sum();
        let frames = out.skipped.iter().filter(|k| k.line.is_none()).count();
        let _ = writeln!(
            s,
            "skipped (--lenient): {frames} frame(s) ({lost} sample(s)), {} line(s):",
            out.skipped.len() - frames
        );
        for k in &out.skipped {
            let _ = match k.line {
                Some(line) => writeln!(s, "  {}:{line}: {}", k.path.display(), k.reason),
                None => writeln!(
                    s,
                    "  {}: {} ({} sample(s))",
                    k.path.display(),
                    k.reason,
                    k.samples
                ),
            };
        }
    }
    s
}

/// Which span the answers used (`--span`), and how many fell back; none
/// for `--span none`, whose report is as it always was.
fn span_line(out: &EvalOutput) -> Option<String> {
    let r = &out.span;
    let (source, own) = match r.mode {
        SpanMode::None => return None,
        SpanMode::Class => (
            format!(
                "class (class table {})",
                r.class_table
                    .as_ref()
                    .map_or_else(|| "?".into(), |p| p.display().to_string())
            ),
            "their class's span",
        ),
        SpanMode::Sample => (
            "sample (each sample's true span_m)".to_owned(),
            "their own span",
        ),
    };
    let mut why = Vec::new();
    if r.no_class > 0 {
        why.push(format!("{} without airframe_class", r.no_class));
    }
    if !r.unknown_class.is_empty() {
        let names: Vec<String> = r
            .unknown_class
            .iter()
            .map(|(k, v)| format!("{k:?} {v}"))
            .collect();
        why.push(format!(
            "{} of a class not in the table: {}",
            r.unknown_class.values().sum::<usize>(),
            names.join(", ")
        ));
    }
    if r.no_span_m > 0 {
        why.push(format!("{} without span_m", r.no_span_m));
    }
    let mut s = format!(
        "span: {source}: {} samples with {own} (models rescaled from their prior, the \
         pinhole told the same), {} fell back to the prior",
        r.spanned, r.fell_back
    );
    if !why.is_empty() {
        let _ = write!(s, " ({})", why.join("; "));
    }
    if !r.unchanged.is_empty() {
        let _ = write!(
            s,
            "; declaring no span, unchanged: {}",
            r.unchanged.join(", ")
        );
    }
    Some(s)
}

#[derive(Serialize)]
struct RowSummary<'a> {
    label: &'a str,
    regimes: Vec<RegimeMetrics>,
}

#[derive(Serialize)]
struct LevelSummary<'a> {
    box_noise: f64,
    rows: Vec<RowSummary<'a>>,
}

#[derive(Serialize)]
struct Summary<'a> {
    root: &'a Path,
    split: &'static str,
    frames: usize,
    samples: usize,
    seed: u64,
    span_m: Option<f64>,
    span: &'a SpanReport,
    models: &'a [ModelInfo],
    skipped: &'a [Skip],
    drops: &'a DropCounts,
    levels: Vec<LevelSummary<'a>>,
}

/// `index,image,box_index,true_ft,x_min,y_min,width,height`: which sample
/// each `index` of the predictions files is.
fn samples_csv(out: &EvalOutput) -> String {
    let mut s = String::from("index,image,box_index,true_ft,x_min,y_min,width,height\n");
    for (i, x) in out.samples.iter().enumerate() {
        let b = x.bbox;
        let _ = writeln!(
            s,
            "{i},{},{},{},{},{},{},{}",
            x.image.display(),
            x.provenance.box_index,
            x.range_ft,
            b.x_min,
            b.y_min,
            b.width,
            b.height
        );
    }
    s
}

fn write(dir: &Path, name: &str, text: &str) -> Result<PathBuf> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let path = dir.join(name);
    std::fs::write(&path, text).map_err(|e| Error::io(&path, e))?;
    Ok(path)
}

/// Where the report goes: a directory and the plots' font.
#[derive(Debug, Clone, Copy)]
pub struct ReportFiles<'a> {
    pub dir: &'a Path,
    pub font: &'a Path,
    pub bin_ft: f32,
}

/// Renders (and, with `files`, writes) the report. One level writes the
/// `compare` set (results, calibration, error-by-range, predictions) into
/// the directory itself; several write one such set per level into
/// `box-noise-F/` and `box-noise.md/.csv/.png` beside them. `summary.json`
/// and `samples.csv` always go to the top.
pub fn write_eval_report(out: &EvalOutput, files: Option<ReportFiles<'_>>) -> Result<EvalReport> {
    let (root, seed) = (out.root.as_path(), out.seed);
    let mut text = summary_text(out);
    let mut written = Vec::new();
    let several = out.levels.len() > 1;
    for l in &out.levels {
        let mut title = format!(
            "ONNX evaluation, {} split of {}",
            out.split.name(),
            root.display()
        );
        if several || l.box_noise > 0.0 {
            let _ = write!(title, ", box jitter {}", level_name(l.box_noise));
        }
        let markdown = match files {
            Some(f) => {
                let dir = if several {
                    f.dir.join(format!("box-noise-{}", l.box_noise))
                } else {
                    f.dir.to_owned()
                };
                let r = eval::write_report(&title, &l.predictions, f.bin_ft, f.font, &dir)?;
                written.extend(r.files);
                r.markdown
            }
            None => eval::report_markdown(&title, &l.predictions)?,
        };
        let _ = write!(text, "\n{markdown}");
    }
    if several {
        let table = format!(
            "Box jitter (each edge ± F × box size, seed {seed}): MAE and RMSE in ft\n\n{}",
            box_noise_markdown(&out.levels)?
        );
        let _ = write!(text, "\n{table}");
        if let Some(f) = files {
            written.push(write(f.dir, "box-noise.md", &table)?);
            written.push(write(f.dir, "box-noise.csv", &box_noise_csv(&out.levels)?)?);
            let series = labels(&out.levels)
                .into_iter()
                .enumerate()
                .map(|(row, label)| {
                    let points = out
                        .levels
                        .iter()
                        .filter_map(|l| l.predictions.get(row).map(|p| (l.box_noise, p)))
                        .map(|(x, p)| {
                            let (full, near) = key_figures(p)?;
                            Ok(NoisePoint {
                                box_noise: x,
                                full_mae_ft: full.mae_ft.unwrap_or(0.0),
                                mae_0_100_ft: near.mae_ft,
                            })
                        })
                        .collect::<Result<Vec<_>>>()?;
                    Ok((label, points))
                })
                .collect::<Result<Vec<_>>>()?;
            let png = f.dir.join("box-noise.png");
            let title = format!(
                "MAE vs box jitter, {} split of {}",
                out.split.name(),
                root.display()
            );
            plot_box_noise(&title, &series, f.font, &png)?;
            written.push(png);
        }
    }
    if let Some(f) = files {
        let levels = out
            .levels
            .iter()
            .map(|l| {
                let rows = l
                    .predictions
                    .iter()
                    .map(|p| {
                        Ok(RowSummary {
                            label: &p.label,
                            regimes: p.regimes()?,
                        })
                    })
                    .collect::<Result<Vec<_>>>()?;
                Ok(LevelSummary {
                    box_noise: l.box_noise,
                    rows,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let summary = Summary {
            root,
            split: out.split.name(),
            frames: out.frames,
            samples: out.samples.len(),
            seed,
            span_m: out.span_m,
            span: &out.span,
            models: &out.models,
            skipped: &out.skipped,
            drops: &out.drops,
            levels,
        };
        let json =
            serde_json::to_string_pretty(&summary).map_err(|e| Error::Data(e.to_string()))?;
        written.push(write(f.dir, "summary.json", &json)?);
        written.push(write(f.dir, "samples.csv", &samples_csv(out))?);
    }
    Ok(EvalReport {
        text,
        files: written,
    })
}
