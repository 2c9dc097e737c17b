//! Evaluation the way the paper reports it: MAE and RMSE in feet over the
//! full split and the 0–300, 0–200 and 0–100 ft regimes (by true range),
//! as a Markdown table and CSV, plus a per-sample predictions CSV.

use std::fmt::Write as _;
use std::path::Path;

use burn::module::Module;

use crate::model::{RangeModel, device};
use crate::train::data::SampleSource;
use crate::train::error::{Error, Result};
use crate::train::predict::{mae_rmse, predict, targets};

/// The paper's regimes: name and upper bound of the true range (inclusive).
pub const REGIMES: [(&str, Option<f32>); 4] = [
    ("Full", None),
    ("0-300 ft", Some(300.0)),
    ("0-200 ft", Some(200.0)),
    ("0-100 ft", Some(100.0)),
];

/// One regime's figures; `mae`/`rmse` are `None` when it has no samples.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RegimeRow {
    pub regime: &'static str,
    pub samples: usize,
    pub mae_ft: Option<f64>,
    pub rmse_ft: Option<f64>,
}

/// MAE/RMSE per regime of `pred` against `truth`.
pub fn regimes(pred: &[f32], truth: &[f32]) -> Vec<RegimeRow> {
    REGIMES
        .iter()
        .map(|&(regime, max)| {
            let (p, t): (Vec<f32>, Vec<f32>) = pred
                .iter()
                .zip(truth)
                .filter(|(_, t)| max.is_none_or(|m| **t <= m))
                .map(|(&p, &t)| (p, t))
                .unzip();
            let m = mae_rmse(&p, &t);
            RegimeRow {
                regime,
                samples: t.len(),
                mae_ft: m.map(|m| m.0),
                rmse_ft: m.map(|m| m.1),
            }
        })
        .collect()
}

fn cell(v: Option<f64>) -> String {
    v.map_or_else(|| "–".to_owned(), |v| format!("{v:.2}"))
}

/// A Markdown table with one row per model: `| Model | Full MAE | Full RMSE | … |`.
pub fn markdown(rows: &[(String, Vec<RegimeRow>)]) -> String {
    let mut s = String::from("| Model |");
    for (name, _) in REGIMES {
        let _ = write!(s, " {name} MAE | {name} RMSE |");
    }
    s.push_str("\n|---|");
    s.push_str(&"---:|".repeat(2 * REGIMES.len()));
    s.push('\n');
    for (model, regs) in rows {
        let _ = write!(s, "| {model} |");
        for r in regs {
            let _ = write!(s, " {} | {} |", cell(r.mae_ft), cell(r.rmse_ft));
        }
        s.push('\n');
    }
    s
}

/// The same figures as CSV: `model,regime,samples,mae_ft,rmse_ft`.
pub fn csv(rows: &[(String, Vec<RegimeRow>)]) -> String {
    let mut s = String::from("model,regime,samples,mae_ft,rmse_ft\n");
    for (model, regs) in rows {
        for r in regs {
            let f = |v: Option<f64>| v.map_or_else(String::new, |v| format!("{v:.4}"));
            let _ = writeln!(
                s,
                "{model},{},{},{},{}",
                r.regime,
                r.samples,
                f(r.mae_ft),
                f(r.rmse_ft)
            );
        }
    }
    s
}

/// Evaluates `model` on `split`, writing `predictions.csv` (index,
/// true and predicted range) into `out_dir`; returns the regime rows.
pub fn evaluate(
    model: &RangeModel,
    split: &dyn SampleSource,
    batch_size: usize,
    out_dir: &Path,
) -> Result<Vec<RegimeRow>> {
    let eval = model.valid();
    let pred = predict(&eval, split, batch_size, &device())?;
    let truth = targets(split)?;
    let mut s = String::from("index,true_ft,pred_ft\n");
    for (i, (t, p)) in truth.iter().zip(&pred).enumerate() {
        let _ = writeln!(s, "{i},{t},{p}");
    }
    std::fs::create_dir_all(out_dir).map_err(Error::io(out_dir))?;
    let path = out_dir.join("predictions.csv");
    std::fs::write(&path, s).map_err(Error::io(path))?;
    Ok(regimes(&pred, &truth))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn regimes_by_hand_including_an_empty_one() {
        // Truths 150, 250, 400 with errors +10, −20, +40.
        let truth = [150.0, 250.0, 400.0];
        let pred = [160.0, 230.0, 440.0];
        let rows = regimes(&pred, &truth);
        let get = |i: usize| rows[i].clone();
        assert_eq!(get(0).samples, 3);
        assert!((get(0).mae_ft.unwrap() - 70.0 / 3.0).abs() < 1e-9);
        assert!((get(0).rmse_ft.unwrap() - (2100.0f64 / 3.0).sqrt()).abs() < 1e-9);
        assert_eq!(get(1).samples, 2);
        assert!((get(1).mae_ft.unwrap() - 15.0).abs() < 1e-9);
        assert!((get(1).rmse_ft.unwrap() - 250.0f64.sqrt()).abs() < 1e-9);
        assert_eq!(get(2).samples, 1);
        assert_eq!(get(2).mae_ft, Some(10.0));
        assert_eq!(get(3).samples, 0);
        assert_eq!(get(3).mae_ft, None);

        let md = markdown(&[("DroneDAR".into(), rows.clone())]);
        assert!(
            md.starts_with("| Model | Full MAE | Full RMSE | 0-300 ft MAE"),
            "{md}"
        );
        assert!(
            md.contains("| DroneDAR | 23.33 | 26.46 | 15.00 | 15.81 | 10.00 | 10.00 | – | – |"),
            "{md}"
        );
        let c = csv(&[("DroneDAR".into(), rows)]);
        assert!(c.contains("DroneDAR,0-100 ft,0,,\n"), "{c}");
        assert!(c.contains("DroneDAR,0-200 ft,1,10.0000,10.0000\n"), "{c}");
    }
}
