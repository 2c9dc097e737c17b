//! How much of an anchored model's image correction to keep: the scale `α`
//! on `ln r = prior + m + α·(c − m)` (`c` the network's bounded log
//! correction, `m` its centre) that minimises the validation split's MAE,
//! fitted at export (`export --correction-scale fit`) and folded into the
//! graph ([`crate::model::head::Head::scale_correction`]).
//!
//! Why: a correction learnt on one generator's airframes, skies and sensors
//! is partly that generator's. On the shifted split (airframe models,
//! backgrounds, sensors and a camera never trained on) the candidate's
//! correction, anchored on each drone's true span, scored 1.05× the pinhole
//! told the same span: what it had learnt of attitude and blur did not
//! outweigh what it had learnt of the renderer. One scalar fitted on the
//! shifted *validation* split keeps what transfers and no more. The test
//! splits never enter the fit.
//!
//! Why a centre: part of every correction is one constant, how far the
//! training set's ranges sit from its raw pinhole on the whole (a box is a
//! steady factor wider than the span it is anchored on). That part is
//! geometry, fitted on the training split ([`centre`]): shrinking it with
//! the rest made `α = 0` a pinhole biased by that factor (36.34 ft on the
//! shifted validation split against 21.04 with the whole correction), so
//! the fit could only keep everything. About the centre, `α = 0` is the
//! training split's least-squares pinhole and the fit trades towards it.
//!
//! Both ends are one evaluation each: with the correction (`α = 1`) and
//! without (the raw prior), `c = ln(r₁/r₀)` per sample, and every `α` is
//! `r₀·exp(m + α·(c − m))` in closed form, its `log σ²` that of `α = 1`
//! moved by `2(α − 1)·(c − m)` (the graph adds `2 ln r` to the network's
//! relative one).

use crate::calibration;
use crate::error::{Error, Result};
use crate::train::predict::mae_rmse;

/// The grid searched, `0, 1/STEPS, …, 1`: a resolution of 0.05 in `α` is a
/// 5 % share of a correction, well under what one validation split resolves.
pub const STEPS: usize = 20;

/// The share `alpha` of a correction kept about its `centre` (log units):
/// what an export folds into the graph.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Share {
    pub alpha: f64,
    pub centre: f64,
}

impl Share {
    /// A share given by hand or fitted, checked as [`check`] does, about a
    /// finite centre.
    pub fn new(alpha: f64, centre: f64) -> Result<Self> {
        let alpha = check(alpha)?;
        if !centre.is_finite() {
            return Err(Error::Argument(format!(
                "a correction centre of {centre}: not finite"
            )));
        }
        Ok(Self { alpha, centre })
    }
}

/// A fitted correction scale and what it did on the validation split.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fit {
    pub alpha: f64,
    /// The centre `m` it scales about (log units, [`centre`]).
    pub centre: f64,
    pub samples: usize,
    pub mae_ft: f64,
    /// The MAE with the whole correction (`α = 1`) and with none of it
    /// but the centre (`α = 0`, the training split's pinhole).
    pub mae_full_ft: f64,
    pub mae_prior_ft: f64,
    /// The σ scale ([`calibration::variance_scale`]) refitted at `alpha`,
    /// for a model with a variance output.
    pub var_scale: Option<f64>,
}

/// The centre of a correction: the mean of `ln(truth / prior)` over a
/// split's samples (the training split's, at export), so that `prior·e^m`
/// is that split's least-squares pinhole. `None` without samples.
pub fn centre(truth_ft: &[f32], prior_ft: &[f32]) -> Result<Option<f64>> {
    let logs = log_ratios(truth_ft, prior_ft, "truth")?;
    Ok((!logs.is_empty()).then(|| logs.iter().sum::<f64>() / logs.len() as f64))
}

/// `ln(a/b)` per sample, refusing anything but two positive finite ranges.
fn log_ratios(a: &[f32], b: &[f32], what: &str) -> Result<Vec<f64>> {
    if a.len() != b.len() {
        return Err(Error::Argument(format!(
            "{} {what} ranges against {} of the prior",
            a.len(),
            b.len()
        )));
    }
    a.iter()
        .zip(b)
        .map(|(&r1, &r0)| {
            if r1.is_finite() && r0.is_finite() && r1 > 0.0 && r0 > 0.0 {
                Ok((f64::from(r1) / f64::from(r0)).ln())
            } else {
                Err(Error::Data(format!(
                    "a {what} range of {r1} ft against {r0} ft of the prior: not two positive \
                     finite ranges, so no correction scale can be fitted"
                )))
            }
        })
        .collect()
}

/// Fits `α` about `centre` from one split's truths and the predictions
/// with the whole correction (`full_ft`, and its `log_var` if any) and
/// without it (`prior_ft`); `None` without samples. Ties go to the larger
/// `α` (the model as trained).
pub fn fit(
    truth_ft: &[f32],
    full_ft: &[f32],
    prior_ft: &[f32],
    log_var: Option<&[f32]>,
    centre: f64,
) -> Result<Option<Fit>> {
    let n = truth_ft.len();
    if full_ft.len() != n || prior_ft.len() != n || log_var.is_some_and(|l| l.len() != n) {
        return Err(Error::Argument(format!(
            "{n} truths, {} predictions, {} priors and {} log-variances",
            full_ft.len(),
            prior_ft.len(),
            log_var.map_or(0, <[f32]>::len)
        )));
    }
    if n == 0 {
        return Ok(None);
    }
    Share::new(1.0, centre)?;
    let correction = log_ratios(full_ft, prior_ft, "corrected")?;
    let at = |alpha: f64| -> Vec<f32> {
        prior_ft
            .iter()
            .zip(&correction)
            .map(|(&r0, &c)| (f64::from(r0) * (centre + alpha * (c - centre)).exp()) as f32)
            .collect()
    };
    // Lengths are equal and n > 0, so mae_rmse answers.
    let mae = |pred: &[f32]| mae_rmse(pred, truth_ft).map_or(f64::INFINITY, |(m, _)| m);
    let mut best = (1.0, mae(full_ft));
    for k in (0..STEPS).rev() {
        let alpha = k as f64 / STEPS as f64;
        let m = mae(&at(alpha));
        if m < best.1 {
            best = (alpha, m);
        }
    }
    let (alpha, mae_ft) = best;
    let var_scale = match log_var {
        Some(lv) => {
            let moved: Vec<f32> = lv
                .iter()
                .zip(&correction)
                .map(|(&l, &c)| (f64::from(l) + 2.0 * (alpha - 1.0) * (c - centre)) as f32)
                .collect();
            calibration::variance_scale(truth_ft, &at(alpha), &moved)?
        }
        None => None,
    };
    Ok(Some(Fit {
        alpha,
        centre,
        samples: n,
        mae_ft,
        mae_full_ft: mae(full_ft),
        mae_prior_ft: mae(&at(0.0)),
        var_scale,
    }))
}

/// A scale given by hand: finite and within `[0, 1]` (more than the whole
/// correction would be a model nobody trained).
pub fn check(alpha: f64) -> Result<f64> {
    if alpha.is_finite() && (0.0..=1.0).contains(&alpha) {
        Ok(alpha)
    } else {
        Err(Error::Argument(format!(
            "--correction-scale {alpha}: a share of the image correction, from 0 (the pinhole \
             prior alone) to 1 (the model as trained), or `fit`"
        )))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fit_finds_the_share_of_the_correction_that_is_right() {
        // The truth sits 40 % of the way from the prior to the model.
        let prior = [100.0f32, 200.0, 300.0, 400.0];
        let c = [0.5f64, -0.4, 0.3, -0.2];
        let full: Vec<f32> = prior
            .iter()
            .zip(&c)
            .map(|(&p, &c)| p * c.exp() as f32)
            .collect();
        let truth: Vec<f32> = prior
            .iter()
            .zip(&c)
            .map(|(&p, &c)| p * (0.4 * c).exp() as f32)
            .collect();
        let f = fit(&truth, &full, &prior, None, 0.0).unwrap().unwrap();
        assert!((f.alpha - 0.4).abs() < 1e-9, "{f:?}");
        assert!(
            f.mae_ft < 1e-3 && f.mae_full_ft > 10.0 && f.mae_prior_ft > 10.0,
            "{f:?}"
        );
        assert_eq!(f.var_scale, None);
        // A correction that is all right is kept whole, one that is all
        // wrong is dropped.
        assert_eq!(
            fit(&full, &full, &prior, None, 0.0).unwrap().unwrap().alpha,
            1.0
        );
        assert_eq!(
            fit(&prior, &full, &prior, None, 0.0)
                .unwrap()
                .unwrap()
                .alpha,
            0.0
        );
    }

    #[test]
    fn about_a_centre_none_of_the_correction_is_the_fitted_pinhole() {
        // Every truth is the prior × 1.5 give or take, and the model adds
        // that factor plus noise of ±0.3 in ln: about no centre the fit
        // must keep the noise to keep the factor; about the training
        // split's centre it drops the noise and keeps the factor.
        let prior = [100.0f32, 200.0, 300.0, 400.0];
        let truth: Vec<f32> = prior.iter().map(|p| p * 1.5).collect();
        let full: Vec<f32> = prior
            .iter()
            .zip([0.3f64, -0.3, 0.3, -0.3])
            .map(|(&p, n)| p * (1.5f64.ln() + n).exp() as f32)
            .collect();
        let m = centre(&truth, &prior).unwrap().unwrap();
        assert!((m - 1.5f64.ln()).abs() < 1e-6, "{m}");
        let raw = fit(&truth, &full, &prior, None, 0.0).unwrap().unwrap();
        let about = fit(&truth, &full, &prior, None, m).unwrap().unwrap();
        assert_eq!(about.alpha, 0.0);
        assert!(
            about.mae_ft < 1e-3 && about.mae_prior_ft < 1e-3,
            "{about:?}"
        );
        assert!(raw.alpha > 0.5 && raw.mae_ft > 10.0, "{raw:?}");
        assert_eq!(about.mae_full_ft, raw.mae_full_ft);
    }

    #[test]
    fn the_variance_follows_the_scaled_answer() {
        // log σ² = rel + 2 ln r: at α = 0 it is that of the prior's range.
        let prior = [100.0f32, 100.0, 100.0];
        let full = [200.0f32, 200.0, 200.0];
        let lv: Vec<f32> = full.iter().map(|r| 2.0 * (0.1 * r).ln()).collect();
        let truth = [110.0f32, 90.0, 100.0];
        let f = fit(&truth, &full, &prior, Some(&lv), 0.0).unwrap().unwrap();
        assert_eq!(f.alpha, 0.0);
        // σ = 10 ft at the prior: |r|/σ = 1, 1, 0, so s = 1.
        assert!((f.var_scale.unwrap() - 1.0).abs() < 1e-4, "{f:?}");
    }

    #[test]
    fn bad_inputs_are_refused() {
        assert!(fit(&[], &[], &[], None, 0.0).unwrap().is_none());
        assert!(fit(&[1.0], &[1.0, 2.0], &[1.0], None, 0.0).is_err());
        assert!(fit(&[1.0], &[0.0], &[1.0], None, 0.0).is_err());
        assert!(fit(&[1.0], &[1.0], &[f32::NAN], None, 0.0).is_err());
        assert!(fit(&[1.0], &[1.0], &[1.0], None, f64::NAN).is_err());
        assert!(centre(&[], &[]).unwrap().is_none());
        assert!(centre(&[1.0], &[1.0, 2.0]).is_err());
        assert!(centre(&[-1.0], &[1.0]).is_err());
        assert!(check(0.5).is_ok());
        for bad in [-0.1, 1.5, f64::NAN] {
            assert!(
                check(bad)
                    .unwrap_err()
                    .to_string()
                    .contains("--correction-scale")
            );
        }
    }
}
