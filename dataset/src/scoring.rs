//! Range-error metrics per distance regime, as the paper reports them: MAE
//! and RMSE in feet over the full set and over truths within 300, 200 and
//! 100 ft. Every evaluation (pinhole baseline, trained models) goes
//! through here so their tables are comparable.

use std::fmt::Write as _;

use serde::Serialize;

use crate::error::{Error, Result};

/// A distance regime: samples whose *true* range is at most `max_ft`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Regime {
    pub name: &'static str,
    pub max_ft: Option<f32>,
}

impl Regime {
    pub fn contains(&self, truth_ft: f32) -> bool {
        self.max_ft.is_none_or(|m| truth_ft <= m)
    }
}

/// The paper's regimes, widest first.
pub const REGIMES: [Regime; 4] = [
    Regime {
        name: "Full",
        max_ft: None,
    },
    Regime {
        name: "0-300",
        max_ft: Some(300.0),
    },
    Regime {
        name: "0-200",
        max_ft: Some(200.0),
    },
    Regime {
        name: "0-100",
        max_ft: Some(100.0),
    },
];

/// Errors over one regime; `None` where the regime holds no sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RegimeMetrics {
    pub regime: &'static str,
    pub count: usize,
    pub mae_ft: Option<f64>,
    pub rmse_ft: Option<f64>,
}

/// MAE and RMSE per [`REGIMES`] entry. Sums run in f64 so 100k samples do
/// not lose precision; a non-finite prediction is an error, not a silent inf.
pub fn evaluate(truth_ft: &[f32], pred_ft: &[f32]) -> Result<Vec<RegimeMetrics>> {
    if truth_ft.len() != pred_ft.len() {
        return Err(Error::Evaluation(format!(
            "{} truths but {} predictions",
            truth_ft.len(),
            pred_ft.len()
        )));
    }
    if let Some(i) = pred_ft.iter().position(|p| !p.is_finite()) {
        return Err(Error::Evaluation(format!(
            "prediction {i} is {}",
            pred_ft[i]
        )));
    }
    Ok(REGIMES
        .iter()
        .map(|r| {
            let (mut n, mut abs, mut sq) = (0usize, 0f64, 0f64);
            for (&t, &p) in truth_ft.iter().zip(pred_ft) {
                if r.contains(t) {
                    let e = f64::from(p) - f64::from(t);
                    n += 1;
                    abs += e.abs();
                    sq += e * e;
                }
            }
            let mean = |s: f64| (n > 0).then(|| s / n as f64);
            RegimeMetrics {
                regime: r.name,
                count: n,
                mae_ft: mean(abs),
                rmse_ft: mean(sq).map(f64::sqrt),
            }
        })
        .collect())
}

/// Errors over true ranges in `[lo_ft, hi_ft)`, for error-vs-range plots.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BinMetrics {
    pub lo_ft: f32,
    pub hi_ft: f32,
    pub count: usize,
    pub mae_ft: f64,
    pub rmse_ft: f64,
}

/// MAE and RMSE in bins of `bin_ft` by true range, from 0 up to the largest
/// truth; empty bins are left out (a line over them would be invented).
pub fn by_range_bin(truth_ft: &[f32], pred_ft: &[f32], bin_ft: f32) -> Result<Vec<BinMetrics>> {
    if !(bin_ft.is_finite() && bin_ft > 0.0) {
        return Err(Error::Evaluation(format!(
            "bin width must be a positive number of feet, not {bin_ft}"
        )));
    }
    // Validates lengths and finiteness the same way as the regimes.
    evaluate(truth_ft, pred_ft)?;
    let mut sums: std::collections::BTreeMap<u32, (usize, f64, f64)> = Default::default();
    for (&t, &p) in truth_ft.iter().zip(pred_ft) {
        // Truths are finite (checked by the reader); `as` saturates anyway.
        let bin = (t.max(0.0) / bin_ft) as u32;
        let e = f64::from(p) - f64::from(t);
        let s = sums.entry(bin).or_default();
        s.0 += 1;
        s.1 += e.abs();
        s.2 += e * e;
    }
    Ok(sums
        .into_iter()
        .map(|(bin, (n, abs, sq))| BinMetrics {
            lo_ft: bin as f32 * bin_ft,
            hi_ft: (bin + 1) as f32 * bin_ft,
            count: n,
            mae_ft: abs / n as f64,
            rmse_ft: (sq / n as f64).sqrt(),
        })
        .collect())
}

fn cell(v: Option<f64>) -> String {
    v.map_or_else(|| "–".to_owned(), |x| format!("{x:.2}"))
}

/// The paper's table shape: one row per model, MAE and RMSE (ft) per regime,
/// then the sample count per regime.
pub fn markdown(rows: &[(String, Vec<RegimeMetrics>)]) -> String {
    let mut s = String::from("| Model |");
    for r in REGIMES {
        let _ = write!(s, " {} MAE | {} RMSE |", r.name, r.name);
    }
    s.push_str(" n |\n|---|");
    s.push_str(&"---:|".repeat(2 * REGIMES.len() + 1));
    s.push('\n');
    for (model, regs) in rows {
        let _ = write!(s, "| {model} |");
        for r in regs {
            let _ = write!(s, " {} | {} |", cell(r.mae_ft), cell(r.rmse_ft));
        }
        let n: Vec<String> = regs.iter().map(|r| r.count.to_string()).collect();
        let _ = writeln!(s, " {} |", n.join("/"));
    }
    s
}

/// The same figures as CSV: `model,regime,count,mae_ft,rmse_ft`.
pub fn csv(rows: &[(String, Vec<RegimeMetrics>)]) -> String {
    let mut s = String::from("model,regime,count,mae_ft,rmse_ft\n");
    let f = |v: Option<f64>| v.map_or_else(String::new, |v| format!("{v:.4}"));
    for (model, regs) in rows {
        for r in regs {
            let _ = writeln!(
                s,
                "{model},{},{},{},{}",
                r.regime,
                r.count,
                f(r.mae_ft),
                f(r.rmse_ft)
            );
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_computed_regimes() {
        // Truths 50, 150, 250, 400; errors +10, −20, +30, −40.
        let truth = [50.0, 150.0, 250.0, 400.0];
        let pred = [60.0, 130.0, 280.0, 360.0];
        let m = evaluate(&truth, &pred).unwrap();
        assert_eq!(m.iter().map(|r| r.count).collect::<Vec<_>>(), [4, 3, 2, 1]);
        // Full: MAE (10+20+30+40)/4 = 25; RMSE √((100+400+900+1600)/4) = √750.
        assert_eq!(m[0].mae_ft, Some(25.0));
        assert!((m[0].rmse_ft.unwrap() - 750f64.sqrt()).abs() < 1e-9);
        // 0–300: MAE 20, RMSE √(1400/3).
        assert_eq!(m[1].mae_ft, Some(20.0));
        assert!((m[1].rmse_ft.unwrap() - (1400f64 / 3.0).sqrt()).abs() < 1e-9);
        // 0–200: MAE 15, RMSE √250.
        assert_eq!(m[2].mae_ft, Some(15.0));
        assert!((m[2].rmse_ft.unwrap() - 250f64.sqrt()).abs() < 1e-9);
        // 0–100: the single +10 error.
        assert_eq!((m[3].mae_ft, m[3].rmse_ft), (Some(10.0), Some(10.0)));
    }

    #[test]
    fn empty_regime_has_no_metrics_and_bounds_are_inclusive() {
        let m = evaluate(&[300.0, 500.0], &[290.0, 520.0]).unwrap();
        assert_eq!(m[1].count, 1, "300 ft belongs to 0–300");
        assert_eq!(m[1].mae_ft, Some(10.0));
        assert_eq!((m[2].count, m[2].mae_ft, m[2].rmse_ft), (0, None, None));
        assert_eq!((m[3].count, m[3].mae_ft), (0, None));
        let table = markdown(&[("x".into(), m.clone())]);
        assert!(
            table.starts_with("| Model | Full MAE | Full RMSE | 0-300 MAE"),
            "{table}"
        );
        assert!(
            table.contains("| x | 15.00 | 15.81 | 10.00 | 10.00 | – | – | – | – | 2/1/0/0 |"),
            "{table}"
        );
        let c = csv(&[("x".into(), m)]);
        assert!(c.contains("x,0-100,0,,\n"), "{c}");
        assert!(c.contains("x,0-300,1,10.0000,10.0000\n"), "{c}");
        assert!(
            evaluate(&[], &[])
                .unwrap()
                .iter()
                .all(|r| r.count == 0 && r.mae_ft.is_none())
        );
    }

    #[test]
    fn range_bins_by_hand() {
        // Bins of 100 ft: [0,100) holds 50 (+10) and 99 (−1); [200,300)
        // holds 250 (+30); [100,200) is empty and left out.
        let b = by_range_bin(&[50.0, 99.0, 250.0], &[60.0, 98.0, 280.0], 100.0).unwrap();
        assert_eq!(b.len(), 2);
        assert_eq!((b[0].lo_ft, b[0].hi_ft, b[0].count), (0.0, 100.0, 2));
        assert!((b[0].mae_ft - 5.5).abs() < 1e-9);
        assert!((b[0].rmse_ft - 50.5f64.sqrt()).abs() < 1e-9);
        assert_eq!((b[1].lo_ft, b[1].count, b[1].mae_ft), (200.0, 1, 30.0));
        assert!(by_range_bin(&[1.0], &[1.0], 0.0).is_err());
        assert!(by_range_bin(&[1.0], &[f32::NAN], 10.0).is_err());
    }

    #[test]
    fn mismatched_or_non_finite_inputs_are_errors() {
        assert!(evaluate(&[1.0], &[]).is_err());
        assert!(evaluate(&[1.0], &[f32::NAN]).is_err());
    }
}
