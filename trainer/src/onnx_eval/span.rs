//! `eval --span`: each sample answered as the server answers a detection
//! whose span it knows. The span used is the sample's true one (`sample`)
//! or its class's from a class table (`class`, with the class's spread),
//! and a model that declares a span prior has its range and variance
//! re-expressed for it by [`dronedar_core::span::rescale`], the function
//! the server calls. A sample with no such span falls back to each model's
//! own prior (the answer unchanged but for the prior's spread, as the
//! server answers) and to the pinhole's default span, and is counted. A model that declares no span
//! (the paper head) is left as it is.

use std::collections::BTreeMap;
use std::path::PathBuf;

use dronedar_core::contract::range_variance_ft2;
use dronedar_core::span::{ClassRatios, ClassTable, SpanPrior, SpanUsed, check_span, rescale};

use super::output::SpanReport;
use crate::dataset::LabelledBox;
use crate::error::{Error, Result};
use crate::train::SpanMode;

/// Why a sample has no span of its own under the mode.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(super) enum Fallback {
    NoClass,
    UnknownClass(String),
    NoSpan,
}

/// The span each sample is answered with (`Err`: why it falls back), in
/// sample order; empty for [`SpanMode::None`], where nothing is rescaled.
/// A true span outside the plausible bounds is a label error, named.
pub(super) fn sample_spans(
    samples: &[LabelledBox],
    mode: SpanMode,
    class_table: Option<&(PathBuf, ClassTable)>,
) -> Result<Vec<std::result::Result<SpanUsed, Fallback>>> {
    match mode {
        SpanMode::None => Ok(Vec::new()),
        SpanMode::Sample => samples
            .iter()
            .map(|s| match s.span_m {
                None => Ok(Err(Fallback::NoSpan)),
                Some(m) => check_span(m)
                    .map(|span_m| Ok(SpanUsed::new(span_m, 0.0)))
                    .map_err(|e| {
                        Error::Data(format!(
                            "--span sample: {}: its span_m is unusable: {e}",
                            s.image.display()
                        ))
                    }),
            })
            .collect(),
        SpanMode::Class => {
            let table = class_table
                .map(|(_, t)| t)
                .ok_or_else(|| Error::Argument("--span class needs --class-table FILE".into()))?;
            Ok(samples
                .iter()
                .map(|s| match &s.class {
                    None => Err(Fallback::NoClass),
                    Some(name) => table
                        .by_name(name)
                        .map(|c| c.span)
                        .ok_or_else(|| Fallback::UnknownClass(name.clone())),
                })
                .collect())
        }
    }
}

/// Each sample's class where the class table names it (the class a
/// detector would send a class_id for); empty without a table, so no
/// sample has a class and no model's class ratio applies.
pub(super) fn known_classes(
    samples: &[LabelledBox],
    class_table: Option<&(PathBuf, ClassTable)>,
) -> Vec<Option<String>> {
    let Some((_, table)) = class_table else {
        return Vec::new();
    };
    samples
        .iter()
        .map(|s| {
            s.class
                .as_ref()
                .filter(|name| table.by_name(name).is_some())
                .cloned()
        })
        .collect()
}

/// The sample's span, where it has one of its own under the mode.
pub(super) fn used(
    spans: &[std::result::Result<SpanUsed, Fallback>],
    i: usize,
) -> Option<SpanUsed> {
    spans.get(i).and_then(|s| s.as_ref().ok()).copied()
}

/// A model's outputs for `indices` (sample indices, one per output row)
/// rescaled from its prior to each sample's span, and by the model's ratio
/// for the sample's class where `classes` knows it, as the server answers
/// a detection whose class_id its table names; a sample that falls back
/// (and every sample under `--span none`) is answered at the prior with no
/// ratio (the server's source MODEL), which adds the prior's spread to its
/// variance as the server does, and is left exactly as it is when that
/// spread is 0, as is every output of a model without a prior. `log_var` stays the log of the
/// (rescaled) variance in ft².
pub(super) fn rescale_outputs(
    prior: Option<SpanPrior>,
    ratios: &ClassRatios,
    spans: &[std::result::Result<SpanUsed, Fallback>],
    classes: &[Option<String>],
    indices: impl IntoIterator<Item = usize>,
    range: &mut [f32],
    mut log_var: Option<&mut [f32]>,
) {
    let Some(prior) = prior else {
        return;
    };
    for (row, i) in indices.into_iter().enumerate() {
        let ratio = classes
            .get(i)
            .and_then(Option::as_deref)
            .map_or(1.0, |c| ratios.get(c));
        let own = used(spans, i);
        if own.is_none() && prior.spread == 0.0 {
            continue;
        }
        let u = own.unwrap_or_else(|| prior.at_prior()).with_ratio(ratio);
        let lv = log_var.as_deref_mut().and_then(|l| l.get_mut(row));
        let var = lv.as_deref().and_then(|&l| range_variance_ft2(l));
        let Some(r) = range.get_mut(row) else {
            continue;
        };
        let (r2, v2) = rescale(*r, var, prior, u);
        *r = r2;
        if let (Some(lv), Some(v2)) = (lv, v2) {
            *lv = v2.ln();
        }
    }
}

/// The counts the report gives, over the evaluated samples `kept`.
pub(super) fn report(
    mode: SpanMode,
    class_table: Option<&(PathBuf, ClassTable)>,
    spans: &[std::result::Result<SpanUsed, Fallback>],
    kept: &[usize],
    unchanged: Vec<String>,
) -> SpanReport {
    let mut r = SpanReport {
        mode,
        class_table: class_table.map(|(p, _)| p.clone()),
        spanned: 0,
        fell_back: 0,
        no_class: 0,
        unknown_class: BTreeMap::new(),
        no_span_m: 0,
        unchanged: if mode.is_none() {
            Vec::new()
        } else {
            unchanged
        },
    };
    for s in kept.iter().filter_map(|&i| spans.get(i)) {
        match s {
            Ok(_) => r.spanned += 1,
            Err(f) => {
                r.fell_back += 1;
                match f {
                    Fallback::NoClass => r.no_class += 1,
                    Fallback::UnknownClass(n) => {
                        *r.unknown_class.entry(n.clone()).or_default() += 1
                    }
                    Fallback::NoSpan => r.no_span_m += 1,
                }
            }
        }
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    const PRIOR: SpanPrior = SpanPrior::new(0.5);

    #[test]
    fn a_doubled_span_doubles_the_range_and_quadruples_the_variance() {
        let one = SpanUsed::new(0.4, 0.0);
        let two = SpanUsed::new(0.8, 0.0);
        let spans = vec![Ok(one), Ok(two), Err(Fallback::NoClass)];
        let mut range = vec![100.0f32, 100.0, 100.0];
        let mut lv = vec![4.0f32, 4.0, 4.0];
        rescale_outputs(
            Some(PRIOR),
            &ClassRatios::default(),
            &spans,
            &[],
            0..3,
            &mut range,
            Some(&mut lv),
        );
        assert!(
            (f64::from(range[1] / range[0]) - 2.0).abs() < 1e-6,
            "{range:?}"
        );
        assert!((f64::from(range[0]) - 80.0).abs() < 1e-4, "{range:?}");
        assert!(
            (f64::from(lv[1] - lv[0]) - 4f64.ln()).abs() < 1e-6,
            "{lv:?}"
        );
        // The fallen-back sample is exactly as the model said.
        assert_eq!((range[2], lv[2]), (100.0, 4.0));
        // A model without a prior is left alone.
        let mut range = vec![100.0f32; 3];
        rescale_outputs(
            None,
            &ClassRatios::default(),
            &spans,
            &[],
            0..3,
            &mut range,
            None,
        );
        assert_eq!(range, vec![100.0; 3]);
    }

    #[test]
    fn an_answer_at_the_prior_carries_the_prior_spread() {
        let prior = SpanPrior {
            prior_m: 0.5,
            spread: 0.3,
        };
        let own = SpanUsed::new(1.0, 0.0);
        let spans = vec![Ok(own), Err(Fallback::NoSpan)];
        let mut range = vec![100.0f32, 100.0];
        let mut lv = vec![4.0f32, 4.0];
        rescale_outputs(
            Some(prior),
            &ClassRatios::default(),
            &spans,
            &[],
            0..2,
            &mut range,
            Some(&mut lv),
        );
        // Its own span: range × 2, variance × 4, no spread.
        assert!((f64::from(range[0]) - 200.0).abs() < 1e-3, "{range:?}");
        assert!(
            (f64::from(lv[0]) - (4.0 + 4f64.ln())).abs() < 1e-5,
            "{lv:?}"
        );
        // At the prior: the range as it was, variance + (r · 0.3)².
        assert_eq!(range[1], 100.0);
        let want = (4f64.exp() + 900.0).ln();
        assert!((f64::from(lv[1]) - want).abs() < 1e-5, "{lv:?} vs {want}");
        // --span none: every sample at the prior.
        let mut range = vec![100.0f32];
        let mut lv = vec![4.0f32];
        rescale_outputs(
            Some(prior),
            &ClassRatios::default(),
            &[],
            &[],
            0..1,
            &mut range,
            Some(&mut lv),
        );
        assert!((f64::from(lv[0]) - want).abs() < 1e-5, "{lv:?}");
    }

    #[test]
    fn a_known_class_applies_the_model_ratio_with_its_own_span_only() {
        let ratios = ClassRatios::from_json(r#"{"fixed-wing": 0.8, "quad": 1.1}"#).unwrap();
        let spans = vec![
            Ok(SpanUsed::new(1.0, 0.0)),
            Err(Fallback::NoSpan),
            Ok(SpanUsed::new(1.0, 0.0)),
        ];
        let classes = vec![Some("fixed-wing".to_owned()), Some("quad".to_owned()), None];
        let mut range = vec![100.0f32; 3];
        let mut lv = vec![4.0f32; 3];
        rescale_outputs(
            Some(PRIOR),
            &ratios,
            &spans,
            &classes,
            0..3,
            &mut range,
            Some(&mut lv),
        );
        // Its own span (×2) and its class's ratio; at the prior (a class the
        // server would not know, source MODEL), as the model said; no
        // class, the span alone.
        for (got, want) in range.iter().zip([160.0f64, 100.0, 200.0]) {
            assert!((f64::from(*got) - want).abs() < 1e-3, "{range:?}");
        }
        let want_lv = [4.0 + (1.6f64 * 1.6).ln(), 4.0, 4.0 + 4f64.ln()];
        for (got, want) in lv.iter().zip(want_lv) {
            assert!((f64::from(*got) - want).abs() < 1e-5, "{lv:?}");
        }
    }
}
