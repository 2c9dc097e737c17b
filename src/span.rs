//! The target's span: which size each answer assumes. One camera cannot
//! see size, and the deployment often knows it better than the pixels do,
//! so a detection's span is, in order: the request's `span_m`; the class
//! table's entry for its `class_id` (`[classes.<id>]`, with the class's
//! spread); the configured `[model] prior_span_m`; the model's own prior
//! (`dronedar.span_prior_m`). An answer at the prior carries the prior's
//! spread (`[model] prior_span_spread`, else the model's
//! `dronedar.span_prior_spread`, else 0) as a class answer carries its
//! class's. Validation chooses it per detection
//! ([`Spans::choose`]); the answer rescales the model's range by it
//! ([`dronedar_core::span::rescale`], exact for a model whose range is
//! proportional to the span it assumes), and by the model's class ratio
//! (`dronedar.class_ratios`) when the `class_id` is in the table, whichever
//! span was used. A model that declares no span (the paper head) answers
//! unchanged, with `SPAN_SOURCE_NONE`.

use std::collections::BTreeMap;

use dronedar_core::span::{ClassEntry, ClassRatios, ClassTable, SpanPrior, SpanUsed, check_span};

use crate::error::ServerError;
use crate::proto;
use crate::request::{Skip, SpanChoice};

/// The class table as the config holds it: `[classes.<class_id>]`.
pub type ClassesConfig = BTreeMap<String, ClassEntry>;

/// Checks the config's class table once at start-up, naming the bad key.
pub fn class_table(entries: &ClassesConfig) -> Result<ClassTable, ServerError> {
    ClassTable::new(entries).map_err(|e| match e {
        dronedar_core::Error::ClassTable { key, reason } => ServerError::Config { key, reason },
        other => ServerError::config("classes", other.to_string()),
    })
}

/// The span policy of the loaded model: its prior, the configured
/// override and the class table.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Spans {
    classes: ClassTable,
    /// The model's own prior; `None` when it takes no span.
    model: Option<SpanPrior>,
    /// `[model] prior_span_m`, checked by the config.
    configured_m: Option<f64>,
    /// `[model] prior_span_spread`, checked by the config.
    configured_spread: Option<f64>,
    /// The model's ratio per class name (`dronedar.class_ratios`).
    ratios: ClassRatios,
}

impl Spans {
    pub fn new(
        classes: ClassTable,
        model: Option<SpanPrior>,
        configured_m: Option<f64>,
        configured_spread: Option<f64>,
        ratios: ClassRatios,
    ) -> Self {
        Self {
            classes,
            model,
            configured_m,
            configured_spread,
            ratios,
        }
    }

    /// The span answers assume when neither the request nor the class
    /// table says: the configured prior, else the model's.
    pub fn prior_m(&self) -> Option<f64> {
        self.model.map(|m| self.configured_m.unwrap_or(m.prior_m))
    }

    /// The σ of ln span an answer at that prior carries: the configured
    /// spread, else the model's.
    pub fn prior_spread(&self) -> Option<f64> {
        self.model
            .map(|m| self.configured_spread.unwrap_or(m.spread))
    }

    /// The span for detection `d`, or the skip its bad `span_m` earns. A
    /// bad span is refused even by a model that would ignore it: the caller
    /// sent something wrong and should hear so.
    pub fn choose(&self, d: &proto::Detection) -> Result<SpanChoice, Skip> {
        let requested = match d.span_m {
            Some(s) => Some(check_span(f64::from(s)).map_err(|reason| Skip {
                status: proto::DetectionStatus::InvalidSpan,
                message: format!("span_m: {reason}"),
            })?),
            None => None,
        };
        let Some(model) = self.model else {
            return Ok(SpanChoice {
                message: if requested.is_some() {
                    "span_m is ignored: the model takes no span (its metadata declares no \
                     dronedar.span)"
                        .into()
                } else {
                    String::new()
                },
                ..SpanChoice::default()
            });
        };
        let prior = SpanUsed::new(
            self.configured_m.unwrap_or(model.prior_m),
            self.configured_spread.unwrap_or(model.spread),
        );
        let class = d.class_id.and_then(|id| self.classes.get(id));
        // The class's geometry applies whenever the class is known, with
        // the request's span as with the class's: it is the shape of the
        // airframe, not its size.
        let ratio = class.map_or(1.0, |c| self.ratios.get(&c.name));
        let (source, used, message) = match (requested, class) {
            (Some(span_m), _) => (
                proto::SpanSource::Request,
                SpanUsed::new(span_m, 0.0),
                String::new(),
            ),
            (None, Some(c)) => (proto::SpanSource::Class, c.span, String::new()),
            (None, None) => (
                proto::SpanSource::Model,
                prior,
                d.class_id
                    .map(|id| {
                        format!(
                            "class_id {id} is not in the server's class table ([classes.{id}]): \
                             the prior span {} m was used",
                            prior.span_m
                        )
                    })
                    .unwrap_or_default(),
            ),
        };
        let used = used.with_ratio(ratio);
        Ok(SpanChoice {
            source,
            scale: Some((model, used)),
            message,
        })
    }

    /// What `GetModelInfo` says about spans.
    pub fn describe(&self, info: &mut proto::ModelInfo) {
        info.accepts_span = self.model.is_some();
        info.model_prior_span_m = self.model.map(|m| m.prior_m as f32);
        info.prior_span_m = self.prior_m().map(|p| p as f32);
        info.prior_span_spread = self.prior_spread().map(|p| p as f32);
        info.classes = self
            .classes
            .iter()
            .map(|c| proto::ClassSpan {
                class_id: c.id,
                name: c.name.clone(),
                span_m: c.span.span_m as f32,
                span_spread: c.span.spread as f32,
                class_ratio: self
                    .model
                    .and_then(|_| self.ratios.declared(&c.name))
                    .map(|r| r as f32),
            })
            .collect();
    }

    /// The class table's names the model declares no ratio for, when it
    /// declares some: said at start-up, since a name spelt otherwise than
    /// the model's (`fixed_wing` for `fixed-wing`) silently loses its
    /// class's geometry.
    pub fn classes_without_ratio(&self) -> Vec<&str> {
        if self.model.is_none() || self.ratios.is_empty() {
            return Vec::new();
        }
        self.classes
            .iter()
            .filter(|c| self.ratios.declared(&c.name).is_none())
            .map(|c| c.name.as_str())
            .collect()
    }

    pub fn classes(&self) -> &ClassTable {
        &self.classes
    }

    pub fn model(&self) -> Option<SpanPrior> {
        self.model
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spans(model: Option<f64>, configured: Option<f64>) -> Spans {
        spans_with(model.map(SpanPrior::new), configured, None)
    }

    fn spans_with(model: Option<SpanPrior>, configured: Option<f64>, spread: Option<f64>) -> Spans {
        let table = class_table(&BTreeMap::from([
            (
                "0".to_owned(),
                ClassEntry {
                    name: "quad".into(),
                    span_m: 0.35,
                    span_spread: Some(0.2),
                },
            ),
            (
                "3".to_owned(),
                ClassEntry {
                    name: "fixed-wing".into(),
                    span_m: 1.5,
                    span_spread: None,
                },
            ),
        ]))
        .unwrap();
        Spans::new(table, model, configured, spread, ClassRatios::default())
    }

    fn det(span_m: Option<f32>, class_id: Option<u32>) -> proto::Detection {
        proto::Detection {
            span_m,
            class_id,
            ..Default::default()
        }
    }

    #[test]
    fn the_request_wins_then_the_class_then_the_configured_then_the_model_prior() {
        let s = spans(Some(0.45), None);
        let c = s.choose(&det(Some(0.8), Some(0))).unwrap();
        assert_eq!(c.source, proto::SpanSource::Request);
        assert_eq!(c.scale.unwrap().1.span_m, f64::from(0.8_f32));
        // Class 0 is a class, not "no class".
        let c = s.choose(&det(None, Some(0))).unwrap();
        assert_eq!(c.source, proto::SpanSource::Class);
        assert_eq!(c.scale.unwrap().1, SpanUsed::new(0.35, 0.2));
        let c = s.choose(&det(None, None)).unwrap();
        assert_eq!(
            (c.source, c.scale.unwrap().1.span_m),
            (proto::SpanSource::Model, 0.45)
        );
        assert!(c.message.is_empty());
        let c = spans(Some(0.45), Some(0.6))
            .choose(&det(None, None))
            .unwrap();
        let (prior, used) = c.scale.unwrap();
        assert_eq!((prior.prior_m, used.span_m), (0.45, 0.6));
        assert_eq!(spans(Some(0.45), Some(0.6)).prior_m(), Some(0.6));
    }

    #[test]
    fn an_unknown_class_falls_back_to_the_prior_and_says_so() {
        let c = spans(Some(0.45), None).choose(&det(None, Some(9))).unwrap();
        assert_eq!(c.source, proto::SpanSource::Model);
        assert!(
            c.message.contains("class_id 9") && c.message.contains("[classes.9]"),
            "{}",
            c.message
        );
        assert!(c.message.contains("0.45 m"), "{}", c.message);
    }

    #[test]
    fn bad_spans_are_skips_even_for_a_model_without_a_span() {
        for s in [spans(Some(0.45), None), spans(None, None)] {
            for bad in [0.0, -1.0, 0.01, 51.0, f32::NAN, f32::INFINITY] {
                let skip = s.choose(&det(Some(bad), None)).unwrap_err();
                assert_eq!(skip.status, proto::DetectionStatus::InvalidSpan);
                assert!(skip.message.contains("0.05..=50 m"), "{}", skip.message);
            }
        }
    }

    #[test]
    fn a_model_without_a_span_answers_none_and_says_a_span_was_ignored() {
        let s = spans(None, Some(0.6));
        assert_eq!(s.prior_m(), None);
        let c = s.choose(&det(Some(0.5), Some(0))).unwrap();
        assert_eq!((c.source, c.scale), (proto::SpanSource::None, None));
        assert!(c.message.contains("ignored"), "{}", c.message);
        assert!(s.choose(&det(None, Some(0))).unwrap().message.is_empty());
    }

    #[test]
    fn model_info_lists_the_table_and_both_priors() {
        let mut info = proto::ModelInfo::default();
        spans(Some(0.45), Some(0.5)).describe(&mut info);
        assert!(info.accepts_span);
        assert_eq!(info.model_prior_span_m, Some(0.45));
        assert_eq!(info.prior_span_m, Some(0.5));
        let ids: Vec<(u32, &str)> = info
            .classes
            .iter()
            .map(|c| (c.class_id, c.name.as_str()))
            .collect();
        assert_eq!(ids, [(0, "quad"), (3, "fixed-wing")]);
        assert_eq!(info.classes[0].span_spread, 0.2);
        assert_eq!(info.prior_span_spread, Some(0.0));
    }

    #[test]
    fn an_answer_at_the_prior_carries_the_prior_spread() {
        let model = Some(SpanPrior {
            prior_m: 0.45,
            spread: 0.3,
        });
        let at_prior = |s: &Spans, d| s.choose(&det(None, d)).unwrap().scale.unwrap().1;
        let own = spans_with(model, None, None);
        assert_eq!(at_prior(&own, None).spread, 0.3);
        assert_eq!(at_prior(&own, Some(9)).spread, 0.3, "an unknown class too");
        assert_eq!(at_prior(&own, Some(3)).spread, 0.0, "a class: its own");
        let configured = spans_with(model, Some(0.6), Some(0.1));
        assert_eq!(
            (
                at_prior(&configured, None).span_m,
                at_prior(&configured, None).spread
            ),
            (0.6, 0.1)
        );
        let request = configured.choose(&det(Some(1.0), None)).unwrap();
        assert_eq!(
            request.scale.unwrap().1.spread,
            0.0,
            "the target's own span"
        );
        let mut info = proto::ModelInfo::default();
        configured.describe(&mut info);
        assert_eq!(info.prior_span_spread, Some(0.1));
        assert_eq!(spans_with(None, None, Some(0.1)).prior_spread(), None);
    }

    #[test]
    fn a_known_class_brings_the_model_ratio_with_either_span() {
        let ratios = ClassRatios::from_json(r#"{"fixed-wing": 0.8}"#).unwrap();
        let s = Spans::new(
            spans(Some(0.45), None).classes.clone(),
            Some(SpanPrior::new(0.45)),
            None,
            None,
            ratios,
        );
        let used = |span_m, class_id| s.choose(&det(span_m, class_id)).unwrap().scale.unwrap().1;
        assert_eq!(used(None, Some(3)), SpanUsed::new(1.5, 0.0).with_ratio(0.8));
        assert_eq!(
            used(Some(2.0), Some(3)),
            SpanUsed::new(2.0, 0.0).with_ratio(0.8),
            "the request's span, the class's shape"
        );
        assert_eq!(used(None, Some(0)).ratio, 1.0, "no ratio for quad");
        assert_eq!(used(None, Some(9)).ratio, 1.0, "an unknown class");
        assert_eq!(used(Some(2.0), None).ratio, 1.0);
        assert_eq!(s.classes_without_ratio(), ["quad"]);
        assert!(spans(Some(0.45), None).classes_without_ratio().is_empty());
        let mut info = proto::ModelInfo::default();
        s.describe(&mut info);
        let r: Vec<Option<f32>> = info.classes.iter().map(|c| c.class_ratio).collect();
        assert_eq!(r, [None, Some(0.8)]);
    }
}
