//! Calibration of the predicted range uncertainty: does a model that says
//! "±σ" mean it? Per range regime (the same [`REGIMES`] as the error
//! tables): the fraction of samples whose true range lies within ±1σ and
//! ±2σ of the prediction (a calibrated Gaussian gives 68.3 % and 95.4 %),
//! the mean Gaussian negative log-likelihood, and the median σ.
//!
//! A network's raw variances are usually overconfident on new data (its
//! training residuals are smaller than held-out ones), so one scalar is
//! fitted on the validation split — the variance multiplier `s` that puts
//! 68.3 % of it within ±1σ ([`variance_scale`]) — and reported beside the
//! raw figures; export folds `ln s` into the `log_var` output.

use std::fmt::Write as _;

use serde::Serialize;

use crate::error::{Error, Result};
use crate::scoring::REGIMES;

/// `log σ²` is clamped to the contract's range wherever it becomes a σ
/// (loss, evaluation, the server), so one wild output means the same σ.
pub use dronedar_core::contract::{LOG_VAR_MAX, LOG_VAR_MIN};

/// σ² in ft² of one `log_var` output, times the calibration scale (in f64:
/// NLL sums over many samples). Callers have rejected NaN.
pub fn variance(log_var: f32, scale: f64) -> f64 {
    f64::from(log_var.clamp(LOG_VAR_MIN, LOG_VAR_MAX)).exp() * scale
}

/// Fraction of a Gaussian within ±1σ, the coverage [`variance_scale`] fits.
pub const ONE_SIGMA_COVERAGE: f64 = 0.682_689_5;

/// The variance multiplier `s` that puts [`ONE_SIGMA_COVERAGE`] of the
/// samples within ±1σ: `s = q²`, `q` the nearest-rank 68.27th percentile of
/// `|r|/σ`; `None` without samples.
///
/// Why a quantile and not `mean(r²/σ²) = 1`: range errors off a model's
/// training distribution are heavy-tailed (a few samples tens of σ out),
/// and the mean of z² follows those few, so the fitted σ came out too wide
/// for everyone else (±1σ held 87 % of a shifted test split). For a
/// Gaussian both give the same `s`; the quantile keeps "±1σ" meaning what
/// a tracker reads it as when the tails are not Gaussian. Floored at 1e-6 so
/// a split predicted exactly still gives a usable scale.
pub fn variance_scale(truth_ft: &[f32], pred_ft: &[f32], log_var: &[f32]) -> Result<Option<f64>> {
    check(truth_ft, pred_ft, log_var)?;
    if truth_ft.is_empty() {
        return Ok(None);
    }
    let mut z: Vec<f64> = truth_ft
        .iter()
        .zip(pred_ft)
        .zip(log_var)
        .map(|((&t, &p), &lv)| (f64::from(p) - f64::from(t)).abs() / variance(lv, 1.0).sqrt())
        .collect();
    z.sort_by(f64::total_cmp);
    let rank = ((ONE_SIGMA_COVERAGE * z.len() as f64).ceil() as usize).clamp(1, z.len());
    let q = z[rank - 1];
    Ok(Some((q * q).max(1e-6)))
}

/// Calibration over one regime; `None` figures where it holds no sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CalibrationMetrics {
    pub regime: &'static str,
    pub count: usize,
    /// Fraction with |error| ≤ σ.
    pub within_1sigma: Option<f64>,
    /// Fraction with |error| ≤ 2σ.
    pub within_2sigma: Option<f64>,
    /// Mean of `½·ln(2πσ²) + r²/(2σ²)`, σ and r in feet (nats).
    pub nll: Option<f64>,
    pub median_sigma_ft: Option<f64>,
}

fn check(truth_ft: &[f32], pred_ft: &[f32], log_var: &[f32]) -> Result<()> {
    if truth_ft.len() != pred_ft.len() || truth_ft.len() != log_var.len() {
        return Err(Error::Argument(format!(
            "{} truths, {} predictions and {} log-variances",
            truth_ft.len(),
            pred_ft.len(),
            log_var.len()
        )));
    }
    if let Some(i) = pred_ft
        .iter()
        .zip(log_var)
        .position(|(p, lv)| !p.is_finite() || lv.is_nan())
    {
        return Err(Error::Argument(format!(
            "sample {i}: prediction {} with log-variance {}",
            pred_ft[i], log_var[i]
        )));
    }
    Ok(())
}

/// Calibration per regime with variances multiplied by `scale`.
pub fn evaluate(
    truth_ft: &[f32],
    pred_ft: &[f32],
    log_var: &[f32],
    scale: f64,
) -> Result<Vec<CalibrationMetrics>> {
    check(truth_ft, pred_ft, log_var)?;
    if !(scale.is_finite() && scale > 0.0) {
        return Err(Error::Argument(format!(
            "variance scale must be > 0, got {scale}"
        )));
    }
    Ok(REGIMES
        .iter()
        .map(|r| {
            let (mut n, mut in1, mut in2, mut nll) = (0usize, 0usize, 0usize, 0f64);
            let mut sigmas = Vec::new();
            for ((&t, &p), &lv) in truth_ft.iter().zip(pred_ft).zip(log_var) {
                if !r.contains(t) {
                    continue;
                }
                let var = variance(lv, scale);
                let sigma = var.sqrt();
                let e = (f64::from(p) - f64::from(t)).abs();
                n += 1;
                in1 += usize::from(e <= sigma);
                in2 += usize::from(e <= 2.0 * sigma);
                nll += 0.5 * (std::f64::consts::TAU * var).ln() + e * e / (2.0 * var);
                sigmas.push(sigma);
            }
            sigmas.sort_by(f64::total_cmp);
            let frac = |k: usize| (n > 0).then(|| k as f64 / n as f64);
            CalibrationMetrics {
                regime: r.name,
                count: n,
                within_1sigma: frac(in1),
                within_2sigma: frac(in2),
                nll: (n > 0).then(|| nll / n as f64),
                median_sigma_ft: sigmas.get(sigmas.len() / 2).copied(),
            }
        })
        .collect())
}

fn pct(v: Option<f64>) -> String {
    v.map_or_else(|| "–".into(), |x| format!("{:.1} %", 100.0 * x))
}

fn num(v: Option<f64>) -> String {
    v.map_or_else(|| "–".into(), |x| format!("{x:.2}"))
}

/// One table row per (label, regime): n, ±1σ, ±2σ, NLL, median σ.
pub fn markdown(rows: &[(String, Vec<CalibrationMetrics>)]) -> String {
    let mut s = String::from(
        "| Model | Regime | n | within ±1σ | within ±2σ | NLL (nats) | median σ (ft) |\n\
         |---|---|---:|---:|---:|---:|---:|\n",
    );
    for (label, ms) in rows {
        for m in ms {
            let _ = writeln!(
                s,
                "| {label} | {} | {} | {} | {} | {} | {} |",
                m.regime,
                m.count,
                pct(m.within_1sigma),
                pct(m.within_2sigma),
                num(m.nll),
                num(m.median_sigma_ft)
            );
        }
    }
    s
}

/// `model,regime,count,within_1sigma,within_2sigma,nll,median_sigma_ft`.
pub fn csv(rows: &[(String, Vec<CalibrationMetrics>)]) -> String {
    let mut s =
        String::from("model,regime,count,within_1sigma,within_2sigma,nll,median_sigma_ft\n");
    let f = |v: Option<f64>| v.map_or_else(String::new, |x| format!("{x:.6}"));
    for (label, ms) in rows {
        for m in ms {
            let _ = writeln!(
                s,
                "{label},{},{},{},{},{},{}",
                m.regime,
                m.count,
                f(m.within_1sigma),
                f(m.within_2sigma),
                f(m.nll),
                f(m.median_sigma_ft)
            );
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coverage_nll_and_scale_by_hand() {
        // σ = 10 ft everywhere (log_var = ln 100); errors 5, 15, 25, 0.
        let truth = [50.0, 150.0, 250.0, 400.0];
        let pred = [55.0, 135.0, 275.0, 400.0];
        let lv = [100f32.ln(); 4];
        let m = evaluate(&truth, &pred, &lv, 1.0).unwrap();
        assert_eq!(m[0].regime, "Full");
        assert_eq!(m[0].count, 4);
        // Within 10 ft: 5 and 0; within 20 ft: also 15.
        assert_eq!(m[0].within_1sigma, Some(0.5));
        assert_eq!(m[0].within_2sigma, Some(0.75));
        let want = (0..4)
            .map(|i| {
                let e = [5.0f64, 15.0, 25.0, 0.0][i];
                0.5 * (std::f64::consts::TAU * 100.0).ln() + e * e / 200.0
            })
            .sum::<f64>()
            / 4.0;
        assert!((m[0].nll.unwrap() - want).abs() < 1e-4, "{m:?}");
        assert!((m[0].median_sigma_ft.unwrap() - 10.0).abs() < 1e-4);
        // 0–100 holds only the first sample.
        assert_eq!((m[3].count, m[3].within_1sigma), (1, Some(1.0)));
        // |z| sorted 0, 0.5, 1.5, 2.5: the nearest-rank 68.27th percentile
        // is the third (ceil(0.683 × 4) = 3), 1.5, so s = 2.25 and ±1σ holds
        // 3 of 4; mean z² would have said 2.1875 and held only 2.
        let s = variance_scale(&truth, &pred, &lv).unwrap().unwrap();
        assert!((s - 2.25).abs() < 1e-6, "{s}");
        assert_eq!(
            evaluate(&truth, &pred, &lv, s).unwrap()[0].within_1sigma,
            Some(0.75)
        );
        // Heavy tails: 9 samples at z = 1 and one at z = 30. mean z² is
        // 90.9, whose σ would hold all ten; the quantile stays at 1.
        let t10 = [100.0f32; 10];
        let mut p10 = [110.0f32; 10];
        p10[9] = 400.0;
        let s10 = variance_scale(&t10, &p10, &[100f32.ln(); 10])
            .unwrap()
            .unwrap();
        assert!((s10 - 1.0).abs() < 1e-6, "{s10}");
        // Exact predictions: the floor, not a zero that no σ can use.
        assert_eq!(variance_scale(&[5.0], &[5.0], &[0.0]).unwrap(), Some(1e-6));
        // Scaled by 4 (σ = 20): 5, 15, 0 inside 1σ.
        let m4 = evaluate(&truth, &pred, &lv, 4.0).unwrap();
        assert_eq!(m4[0].within_1sigma, Some(0.75));
        let md = markdown(&[("m".into(), m)]);
        assert!(md.contains("| m | Full | 4 | 50.0 % | 75.0 % |"), "{md}");
    }

    #[test]
    fn bad_inputs_are_errors_and_empty_regimes_have_no_figures() {
        assert!(evaluate(&[1.0], &[1.0, 2.0], &[0.0], 1.0).is_err());
        assert!(evaluate(&[1.0], &[f32::NAN], &[0.0], 1.0).is_err());
        assert!(evaluate(&[1.0], &[1.0], &[f32::NAN], 1.0).is_err());
        assert!(evaluate(&[1.0], &[1.0], &[0.0], 0.0).is_err());
        assert_eq!(variance_scale(&[], &[], &[]).unwrap(), None);
        let m = evaluate(&[500.0], &[480.0], &[f32::INFINITY], 1.0).unwrap();
        // An infinite log-variance is clamped, not propagated.
        assert!(m[0].nll.unwrap().is_finite());
        assert_eq!((m[1].count, m[1].within_1sigma, m[1].nll), (0, None, None));
    }
}
