//! Evaluation the way the paper reports it, and side-by-side comparison of
//! several models (trained runs and the pinhole baseline) on one split:
//! the regime table as Markdown and CSV, per-sample predictions, error by
//! range bin as CSV and as a PNG plot. The figures themselves come from
//! [`crate::scoring`], the one implementation every table uses.

mod plot;

use std::collections::HashSet;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use burn::module::Module;

use crate::calibration::{self, CalibrationMetrics};
use crate::error::{Error, Result};
use crate::model::{RangeModel, device};
use crate::scoring::{self, BinMetrics, RegimeMetrics};
use crate::train::data::SampleSource;
use crate::train::predict::{predict_all, targets};

pub use plot::{NoisePoint, find_font, plot_box_noise, plot_error_by_range};

/// One model's predictions on a split, in sample order.
#[derive(Debug, Clone, PartialEq)]
pub struct Predictions {
    pub label: String,
    pub truth_ft: Vec<f32>,
    pub pred_ft: Vec<f32>,
    /// The model's `log_var` output (ft²), for uncertainty models.
    pub log_var: Option<Vec<f32>>,
    /// The validation-fitted variance multiplier, when the run has one.
    pub var_scale: Option<f64>,
}

impl Predictions {
    pub fn regimes(&self) -> Result<Vec<RegimeMetrics>> {
        Ok(scoring::evaluate(&self.truth_ft, &self.pred_ft)?)
    }

    pub fn bins(&self, bin_ft: f32) -> Result<Vec<BinMetrics>> {
        Ok(scoring::by_range_bin(
            &self.truth_ft,
            &self.pred_ft,
            bin_ft,
        )?)
    }

    /// Calibration rows: the raw variances and, when the run has a
    /// validation scale, the scaled ones; empty for range-only models.
    pub fn calibration(&self) -> Result<Vec<(String, Vec<CalibrationMetrics>)>> {
        let Some(lv) = &self.log_var else {
            return Ok(Vec::new());
        };
        let mut rows = vec![(
            format!("{} (raw σ)", self.label),
            calibration::evaluate(&self.truth_ft, &self.pred_ft, lv, 1.0)?,
        )];
        if let Some(k) = self.var_scale {
            rows.push((
                format!("{} (σ² × {k:.2} from val)", self.label),
                calibration::evaluate(&self.truth_ft, &self.pred_ft, lv, k)?,
            ));
        }
        Ok(rows)
    }

    /// `index,true_ft,pred_ft` lines, plus `sigma_ft` (validation-scaled
    /// where there is a scale) for uncertainty models.
    pub fn csv(&self) -> String {
        let mut s = String::from("index,true_ft,pred_ft");
        s.push_str(if self.log_var.is_some() {
            ",sigma_ft\n"
        } else {
            "\n"
        });
        for (i, (t, p)) in self.truth_ft.iter().zip(&self.pred_ft).enumerate() {
            let _ = write!(s, "{i},{t},{p}");
            if let Some(lv) = self.log_var.as_ref().and_then(|l| l.get(i)) {
                let var = calibration::variance(*lv, self.var_scale.unwrap_or(1.0));
                let _ = write!(s, ",{:.3}", var.sqrt());
            }
            s.push('\n');
        }
        s
    }
}

/// Runs `model` in eval mode over `split`.
pub fn predict_split(
    label: &str,
    model: &RangeModel,
    split: &dyn SampleSource,
    batch_size: usize,
) -> Result<Predictions> {
    let eval = model.valid();
    let (pred_ft, log_var) = predict_all(&eval, split, batch_size, &device())?;
    Ok(Predictions {
        label: label.to_owned(),
        pred_ft,
        log_var,
        var_scale: None,
        truth_ft: targets(split)?,
    })
}

/// Evaluates `model` on `split`, writing `predictions.csv` into `out_dir`;
/// returns the regime figures.
pub fn evaluate(
    model: &RangeModel,
    split: &dyn SampleSource,
    batch_size: usize,
    out_dir: &Path,
) -> Result<Vec<RegimeMetrics>> {
    let p = predict_split("model", model, split, batch_size)?;
    write(out_dir, "predictions.csv", &p.csv())?;
    p.regimes()
}

/// What [`write_report`] wrote.
#[derive(Debug, Clone)]
pub struct Report {
    pub markdown: String,
    pub files: Vec<PathBuf>,
}

/// The regime rows, calibration rows and the Markdown of a comparison.
struct Tables {
    rows: Vec<(String, Vec<RegimeMetrics>)>,
    calibration: Vec<(String, Vec<CalibrationMetrics>)>,
    /// Title and regime table.
    results: String,
    /// Title and calibration table, when any model predicts its uncertainty.
    calibration_md: Option<String>,
}

fn tables(title: &str, models: &[Predictions]) -> Result<Tables> {
    if models.is_empty() {
        return Err(Error::Argument("nothing to compare".into()));
    }
    let rows = models
        .iter()
        .map(|m| Ok((m.label.clone(), m.regimes()?)))
        .collect::<Result<Vec<_>>>()?;
    let mut cal = Vec::new();
    for m in models {
        cal.extend(m.calibration()?);
    }
    let calibration_md = (!cal.is_empty()).then(|| {
        format!(
            "{title}: calibration of the predicted σ (a calibrated Gaussian puts 68.3 % \
             within ±1σ and 95.4 % within ±2σ)\n\n{}",
            calibration::markdown(&cal)
        )
    });
    Ok(Tables {
        results: format!("{title}\n\n{}", scoring::markdown(&rows)),
        rows,
        calibration: cal,
        calibration_md,
    })
}

/// What [`write_report`] prints, without writing anything: the title and
/// regime table, then the calibration table for uncertainty models.
pub fn report_markdown(title: &str, models: &[Predictions]) -> Result<String> {
    let t = tables(title, models)?;
    Ok(match t.calibration_md {
        Some(cal) => format!("{}\n{cal}", t.results),
        None => t.results,
    })
}

/// Writes the comparison of `models` into `out_dir`: `results.md` (title +
/// regime table), `results.csv`, `error-by-range.csv`,
/// `error-by-range.png` (drawn with `font`), `predictions-<label>.csv`
/// (numbered where two labels make the same file name) and, when any model
/// predicts its uncertainty, `calibration.md` and `calibration.csv`.
pub fn write_report(
    title: &str,
    models: &[Predictions],
    bin_ft: f32,
    font: &Path,
    out_dir: &Path,
) -> Result<Report> {
    let t = tables(title, models)?;
    let bins = models
        .iter()
        .map(|m| Ok((m.label.clone(), m.bins(bin_ft)?)))
        .collect::<Result<Vec<_>>>()?;
    let mut markdown = t.results.clone();
    let mut files = vec![
        write(out_dir, "results.md", &t.results)?,
        write(out_dir, "results.csv", &scoring::csv(&t.rows))?,
    ];
    if let Some(table) = &t.calibration_md {
        files.push(write(out_dir, "calibration.md", table)?);
        files.push(write(
            out_dir,
            "calibration.csv",
            &calibration::csv(&t.calibration),
        )?);
        markdown = format!("{markdown}\n{table}");
    }
    let mut s = String::from("model,lo_ft,hi_ft,count,mae_ft,rmse_ft\n");
    for (label, bs) in &bins {
        for b in bs {
            let _ = writeln!(
                s,
                "{label},{},{},{},{:.4},{:.4}",
                b.lo_ft, b.hi_ft, b.count, b.mae_ft, b.rmse_ft
            );
        }
    }
    files.push(write(out_dir, "error-by-range.csv", &s)?);
    let png = out_dir.join("error-by-range.png");
    plot_error_by_range(title, &bins, font, &png)?;
    files.push(png);
    let mut used = HashSet::new();
    for m in models {
        let base = file_safe(&m.label);
        let mut name = base.clone();
        for k in 2.. {
            if used.insert(name.clone()) {
                break;
            }
            name = format!("{base}-{k}");
        }
        let file = format!("predictions-{name}.csv");
        files.push(write(out_dir, &file, &m.csv())?);
    }
    Ok(Report { markdown, files })
}

/// Labels become file names: keep letters, digits, `-` and `_`.
fn file_safe(label: &str) -> String {
    label
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

fn write(dir: &Path, name: &str, text: &str) -> Result<PathBuf> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let path = dir.join(name);
    std::fs::write(&path, text).map_err(|e| Error::io(&path, e))?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn report_writes_table_bins_plot_and_predictions() {
        let font = find_font(None).expect("a TrueType font (fonts-dejavu-core)");
        let dir = tempfile::tempdir().unwrap();
        let truth = vec![40.0, 90.0, 150.0, 260.0, 420.0];
        let models = [
            Predictions {
                label: "pinhole".into(),
                truth_ft: truth.clone(),
                pred_ft: vec![50.0, 80.0, 170.0, 230.0, 480.0],
                log_var: None,
                var_scale: None,
            },
            Predictions {
                label: "dronedar resnet18".into(),
                truth_ft: truth,
                pred_ft: vec![42.0, 95.0, 140.0, 270.0, 400.0],
                // σ = 10 ft; errors 2, 5, 10, 10, 20.
                log_var: Some(vec![100f32.ln(); 5]),
                var_scale: Some(4.0),
            },
        ];
        let r = write_report("# t", &models, 100.0, &font, dir.path()).unwrap();
        // pinhole: errors 10, 10, 20, 30, 60 → Full MAE 26.
        assert!(r.markdown.contains("| pinhole | 26.00 |"), "{}", r.markdown);
        assert!(r.markdown.contains("| 5/4/3/2 |"), "{}", r.markdown);
        let bins = std::fs::read_to_string(dir.path().join("error-by-range.csv")).unwrap();
        assert!(bins.contains("pinhole,0,100,2,10.0000,10.0000\n"), "{bins}");
        assert!(
            bins.contains("dronedar resnet18,400,500,1,20.0000,20.0000\n"),
            "{bins}"
        );
        let png = image::open(dir.path().join("error-by-range.png")).unwrap();
        assert!(png.width() >= 800 && png.height() >= 400);
        assert!(
            dir.path()
                .join("predictions-dronedar_resnet18.csv")
                .is_file()
        );
        let cal = std::fs::read_to_string(dir.path().join("calibration.md")).unwrap();
        // Raw σ = 10: 2, 5, 10, 10 inside ±1σ; scaled σ = 20: all five.
        assert!(
            cal.contains("| dronedar resnet18 (raw σ) | Full | 5 | 80.0 % | 100.0 % |"),
            "{cal}"
        );
        assert!(
            cal.contains("(σ² × 4.00 from val) | Full | 5 | 100.0 % |"),
            "{cal}"
        );
        assert!(!cal.contains("pinhole"), "{cal}");
        let preds =
            std::fs::read_to_string(dir.path().join("predictions-dronedar_resnet18.csv")).unwrap();
        assert!(
            preds.starts_with("index,true_ft,pred_ft,sigma_ft\n0,40,42,20.000\n"),
            "{preds}"
        );
        assert!(write_report("# t", &[], 100.0, &font, dir.path()).is_err());
        // Two labels with one file name get two files.
        let twins = [models[0].clone(), models[0].clone()];
        let r = write_report("# t", &twins, 100.0, &font, dir.path()).unwrap();
        assert!(
            r.files
                .contains(&dir.path().join("predictions-pinhole.csv"))
        );
        assert!(
            r.files
                .contains(&dir.path().join("predictions-pinhole-2.csv"))
        );
        assert_eq!(report_markdown("# t", &twins).unwrap(), r.markdown);
    }
}
