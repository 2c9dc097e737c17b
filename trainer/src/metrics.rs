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
        return Err(Error::Argument(format!(
            "{} truths but {} predictions",
            truth_ft.len(),
            pred_ft.len()
        )));
    }
    if let Some(i) = pred_ft.iter().position(|p| !p.is_finite()) {
        return Err(Error::Argument(format!("prediction {i} is {}", pred_ft[i])));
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

/// A Markdown table with one column per regime.
pub fn render_table(title: &str, rows: &[(String, Vec<RegimeMetrics>)]) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "{title}");
    let names: Vec<&str> = REGIMES.iter().map(|r| r.name).collect();
    let _ = writeln!(out, "| model | metric | {} |", names.join(" | "));
    let _ = writeln!(out, "|---|---|{}", "---|".repeat(names.len()));
    let cell = |v: Option<f64>| v.map_or("–".to_owned(), |x| format!("{x:.2}"));
    for (model, m) in rows {
        let mae: Vec<String> = m.iter().map(|r| cell(r.mae_ft)).collect();
        let rmse: Vec<String> = m.iter().map(|r| cell(r.rmse_ft)).collect();
        let n: Vec<String> = m.iter().map(|r| r.count.to_string()).collect();
        let _ = writeln!(out, "| {model} | MAE ft | {} |", mae.join(" | "));
        let _ = writeln!(out, "| {model} | RMSE ft | {} |", rmse.join(" | "));
        let _ = writeln!(out, "| {model} | n | {} |", n.join(" | "));
    }
    out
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
        let table = render_table("t", &[("x".into(), m)]);
        assert!(
            table.contains("| x | MAE ft | 15.00 | 10.00 | – | – |"),
            "{table}"
        );
        assert!(
            evaluate(&[], &[])
                .unwrap()
                .iter()
                .all(|r| r.count == 0 && r.mae_ft.is_none())
        );
    }

    #[test]
    fn mismatched_or_non_finite_inputs_are_errors() {
        assert!(evaluate(&[1.0], &[]).is_err());
        assert!(evaluate(&[1.0], &[f32::NAN]).is_err());
    }
}
