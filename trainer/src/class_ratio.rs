//! One ratio per airframe class (`export --class-ratios`), fitted on the
//! training split and declared as `dronedar.class_ratios` for the server to
//! apply when a detection's class is known
//! ([`dronedar_core::span::ClassRatios`]).
//!
//! Why: an anchored model's answer is `S / θ` times its correction, and
//! what a box of a given span measures depends on the airframe's shape (a
//! multirotor is as wide as its span from any side, a wing is
//! foreshortened). One correction fitted to a mix of both, told each
//! drone's true span, read the shifted split's wings too far and its
//! multirotors too near, and the best share of it kept was none (issue 30,
//! docs/span-priors/class-centre.md). Each class's own centre is geometry:
//! its mean `ln(truth / prior)` over the training split, with `prior` the
//! model's answer without its correction, so it learns nothing of the
//! images and nothing of a test split. The ratio is that centre over the
//! overall one, `exp(m_k − m)`, because the graph already holds `m`.

use std::collections::BTreeMap;

use dronedar_core::contract::range_variance_ft2;
use dronedar_core::span::{
    ClassRatios, MAX_CLASS_RATIO, MIN_CLASS_RATIO, SpanPrior, SpanUsed, rescale,
};

use crate::error::{Error, Result};

/// Fewest training samples of a class for a ratio: below it the class's
/// mean log error is noise (σ(ln r) ≈ 0.14 about the centre on the span
/// set, so 30 samples pin the mean to ±0.03).
pub const MIN_CLASS_SAMPLES: usize = 30;

/// One class's fitted ratio.
#[derive(Debug, Clone, PartialEq)]
pub struct ClassFit {
    pub name: String,
    /// `None`: too few samples ([`MIN_CLASS_SAMPLES`]), so no ratio.
    pub ratio: Option<f64>,
    pub samples: usize,
}

/// Fits each class's ratio about `centre` (the overall mean of
/// `ln(truth / prior)`, [`crate::correction_scale::centre`]) from one
/// split's truths, the model's uncorrected answers and each sample's class
/// (samples of no class count for nothing here).
pub fn fit(
    truth_ft: &[f32],
    prior_ft: &[f32],
    classes: &[Option<String>],
    centre: f64,
) -> Result<(ClassRatios, Vec<ClassFit>)> {
    if truth_ft.len() != prior_ft.len() || classes.len() != truth_ft.len() {
        return Err(Error::Argument(format!(
            "{} truths, {} priors and {} classes",
            truth_ft.len(),
            prior_ft.len(),
            classes.len()
        )));
    }
    let mut logs: BTreeMap<&str, (f64, usize)> = BTreeMap::new();
    for ((&t, &p), class) in truth_ft.iter().zip(prior_ft).zip(classes) {
        let Some(name) = class.as_deref() else {
            continue;
        };
        if !(t.is_finite() && p.is_finite() && t > 0.0 && p > 0.0) {
            return Err(Error::Data(format!(
                "a truth of {t} ft against {p} ft of the prior (class {name:?}): not two \
                 positive finite ranges, so no class ratio can be fitted"
            )));
        }
        let e = logs.entry(name).or_default();
        e.0 += (f64::from(t) / f64::from(p)).ln();
        e.1 += 1;
    }
    let mut ratios = BTreeMap::new();
    let mut fits = Vec::new();
    for (name, (sum, n)) in logs {
        let ratio = (n >= MIN_CLASS_SAMPLES).then(|| (sum / n as f64 - centre).exp());
        if let Some(r) = ratio {
            if !(MIN_CLASS_RATIO..=MAX_CLASS_RATIO).contains(&r) {
                return Err(Error::Data(format!(
                    "class {name:?}: its ranges sit ×{r:.3} from the model's on the whole over \
                     {n} training samples, outside {MIN_CLASS_RATIO}..={MAX_CLASS_RATIO}: its \
                     labels or its spans are not those of the rest"
                )));
            }
            ratios.insert(name.to_owned(), r);
        }
        fits.push(ClassFit {
            name: name.to_owned(),
            ratio,
            samples: n,
        });
    }
    let ratios = ClassRatios::new(ratios).map_err(Error::Data)?;
    Ok((ratios, fits))
}

/// Multiplies each prediction of a sample whose class has a ratio by it
/// (the variance by its square), as the server answers a detection whose
/// class it knows: the server's arithmetic ([`rescale`]) at a span equal
/// to the prior, so that only the ratio scales.
pub fn apply(
    ratios: &ClassRatios,
    classes: &[Option<String>],
    pred_ft: &mut [f32],
    mut log_var: Option<&mut [f32]>,
) {
    let unit = SpanPrior::new(1.0);
    for (i, p) in pred_ft.iter_mut().enumerate() {
        let Some(ratio) = classes
            .get(i)
            .and_then(Option::as_deref)
            .and_then(|c| ratios.declared(c))
        else {
            continue;
        };
        let lv = log_var.as_deref_mut().and_then(|l| l.get_mut(i));
        // The contract's reading of log_var (clamped), as the server's.
        let var = lv.as_deref().and_then(|&l| range_variance_ft2(l));
        let (r, v) = rescale(*p, var, unit, SpanUsed::new(1.0, 0.0).with_ratio(ratio));
        *p = r;
        if let (Some(lv), Some(v)) = (lv, v) {
            *lv = v.ln();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(v: &[&str]) -> Vec<Option<String>> {
        v.iter()
            .map(|s| (!s.is_empty()).then(|| (*s).to_owned()))
            .collect()
    }

    #[test]
    fn each_class_gets_its_mean_log_ratio_over_the_overall_centre() {
        // 40 quads at ×1.1 of the prior, 40 wings at ×0.8, 5 tricopters,
        // 3 of no class: the centre is their overall mean.
        let mut truth = Vec::new();
        let mut class = Vec::new();
        for (name, k, n) in [("quad", 1.1f32, 40), ("wing", 0.8, 40), ("tri", 1.0, 5)] {
            for i in 0..n {
                truth.push(100.0 * k + 0.0 * i as f32);
                class.push(name);
            }
        }
        for _ in 0..3 {
            truth.push(100.0);
            class.push("");
        }
        let prior = vec![100.0f32; truth.len()];
        let centre = 0.05;
        let (r, fits) = fit(&truth, &prior, &names(&class), centre).unwrap();
        assert!((r.get("quad") - (1.1f64.ln() - centre).exp()).abs() < 1e-6);
        assert!((r.get("wing") - (0.8f64.ln() - centre).exp()).abs() < 1e-6);
        assert!(r.declared("tri").is_none(), "5 samples are too few");
        assert_eq!(
            fits.iter()
                .map(|f| (f.name.as_str(), f.ratio.is_some(), f.samples))
                .collect::<Vec<_>>(),
            [("quad", true, 40), ("tri", false, 5), ("wing", true, 40)]
        );

        let mut pred = vec![100.0f32, 100.0, 100.0];
        let mut lv = vec![2.0f32; 3];
        apply(&r, &names(&["quad", "tri", ""]), &mut pred, Some(&mut lv));
        assert!((f64::from(pred[0]) - 100.0 * r.get("quad")).abs() < 1e-3);
        assert_eq!(&pred[1..], &[100.0, 100.0]);
        assert!((f64::from(lv[0]) - (2.0 + 2.0 * r.get("quad").ln())).abs() < 1e-5);
        assert_eq!(&lv[1..], &[2.0, 2.0]);
    }

    #[test]
    fn bad_inputs_and_broken_fits_are_refused() {
        assert!(fit(&[1.0], &[1.0, 2.0], &names(&["q"]), 0.0).is_err());
        assert!(fit(&[0.0], &[1.0], &names(&["q"]), 0.0).is_err());
        let truth = vec![300.0f32; 40];
        let prior = vec![100.0f32; 40];
        let e = fit(&truth, &prior, &names(&["q"; 40]), 0.0)
            .unwrap_err()
            .to_string();
        assert!(e.contains("class \"q\"") && e.contains("0.5..=2"), "{e}");
    }
}
