//! The target's size: how a known span enters a model's answer.
//!
//! Range from one camera is size ÷ angular size. A model that declares a
//! span prior ([`SpanPrior`], metadata `dronedar.span`) answers as if every
//! target were `prior_m` across, and its answer is proportional to that
//! figure: the anchored head computes `ln r = ln S − ln θ + c(image)` with a
//! correction `c` that never sees `S`, and the pinhole model is `S / θ`.
//! So a span known for this target (the caller's, or its detector class's)
//! enters exactly by [`rescale`]: range × S′/S, variance × (S′/S)², plus the
//! spread of the span itself when it is only known for the class, and × the
//! model's ratio for the target's class when the class is known
//! ([`ClassRatios`]: its shape, not its size). The server and the trainer's
//! evaluation both call it, so an evaluated model is scored exactly as it is
//! served.

use std::collections::BTreeMap;

use crate::error::{Error, Result};

/// Smallest span accepted, metres: a 5 cm micro-drone.
pub const MIN_SPAN_M: f64 = 0.05;
/// Largest span accepted, metres: a 50 m airframe is larger than any
/// unmanned aircraft flying (the largest, the RQ-4, spans 40 m).
pub const MAX_SPAN_M: f64 = 50.0;
/// Largest spread accepted, σ of ln span: a factor e ≈ 2.7 either way at
/// 1σ already says the class tells nothing about size.
pub const MAX_SPAN_SPREAD: f64 = 1.0;

/// The only way a span enters today (`dronedar.span = "proportional"`).
pub const PROPORTIONAL: &str = "proportional";

/// A model whose answer is proportional to the span it assumes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpanPrior {
    /// The span every answer assumes, metres.
    pub prior_m: f64,
    /// σ of ln span of the targets an answer at the prior may be (the
    /// rms of ln(S/prior) over the spans the model was trained on), added
    /// to the variance of every answer that assumes the prior; 0 for a
    /// model whose σ already holds its ignorance of size (one trained on
    /// one span for all, which learned size from the pixels where it could).
    pub spread: f64,
}

impl SpanPrior {
    /// A prior whose answers' variance already holds the unknown size.
    pub const fn new(prior_m: f64) -> Self {
        Self {
            prior_m,
            spread: 0.0,
        }
    }

    /// The span an answer at the prior uses: the prior, with its spread.
    pub fn at_prior(&self) -> SpanUsed {
        SpanUsed::new(self.prior_m, self.spread)
    }
}

/// Checks a span in metres; the error says the bound.
pub fn check_span(span_m: f64) -> Result<f64, String> {
    if span_m.is_finite() && (MIN_SPAN_M..=MAX_SPAN_M).contains(&span_m) {
        Ok(span_m)
    } else {
        Err(format!(
            "a span must be finite and within {MIN_SPAN_M}..={MAX_SPAN_M} m (got {span_m})"
        ))
    }
}

/// Checks a spread (σ of ln span); the error says the bound.
pub fn check_spread(spread: f64) -> Result<f64, String> {
    if spread.is_finite() && (0.0..=MAX_SPAN_SPREAD).contains(&spread) {
        Ok(spread)
    } else {
        Err(format!(
            "a span spread (σ of ln span) must be finite and within 0..={MAX_SPAN_SPREAD} (got {spread})"
        ))
    }
}

/// One `[classes.<id>]` entry as written: what a detector's class says
/// about the size of what it detected.
#[derive(Debug, Clone, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct ClassEntry {
    /// The class's name (`quad`, `fixed-wing`, …); the trainer matches it
    /// to the `airframe_class` of its samples.
    pub name: String,
    /// The class's characteristic span, metres.
    pub span_m: f64,
    /// σ of ln span within the class; 0 when absent.
    #[serde(default)]
    pub span_spread: Option<f64>,
}

/// A checked class entry.
#[derive(Debug, Clone, PartialEq)]
pub struct Class {
    pub id: u32,
    pub name: String,
    pub span: SpanUsed,
}

/// The class table, keyed by the detector's class id. The server reads it
/// from its config and the trainer's evaluation from the same kind of file,
/// so a model is scored with class spans exactly as it is served with them.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ClassTable {
    classes: BTreeMap<u32, Class>,
}

fn class_error(key: &str, field: &str, reason: impl Into<String>) -> Error {
    Error::ClassTable {
        key: if field.is_empty() {
            format!("classes.{key}")
        } else {
            format!("classes.{key}.{field}")
        },
        reason: reason.into(),
    }
}

impl ClassTable {
    /// Checks every entry; the error names the key. Ids are whole numbers
    /// (YOLO-style detectors count from 0); names are unique and not empty.
    pub fn new(entries: &BTreeMap<String, ClassEntry>) -> Result<Self> {
        let mut classes = BTreeMap::new();
        for (key, e) in entries {
            let id = key.trim().parse::<u32>().map_err(|_| {
                class_error(
                    key,
                    "",
                    "a class id must be a whole number 0..=4294967295 (the detector's class_id)",
                )
            })?;
            if e.name.trim().is_empty() {
                return Err(class_error(key, "name", "must not be empty"));
            }
            if let Some(other) = classes.values().find(|c: &&Class| c.name == e.name) {
                return Err(class_error(
                    key,
                    "name",
                    format!("{:?} is also the name of classes.{}", e.name, other.id),
                ));
            }
            let span_m = check_span(e.span_m).map_err(|r| class_error(key, "span_m", r))?;
            let spread = check_spread(e.span_spread.unwrap_or(0.0))
                .map_err(|r| class_error(key, "span_spread", r))?;
            if classes
                .insert(
                    id,
                    Class {
                        id,
                        name: e.name.clone(),
                        span: SpanUsed::new(span_m, spread),
                    },
                )
                .is_some()
            {
                return Err(class_error(
                    key,
                    "",
                    format!("class id {id} is given twice"),
                ));
            }
        }
        Ok(Self { classes })
    }

    pub fn get(&self, id: u32) -> Option<&Class> {
        self.classes.get(&id)
    }

    pub fn by_name(&self, name: &str) -> Option<&Class> {
        self.classes.values().find(|c| c.name == name)
    }

    /// Every class, by id.
    pub fn iter(&self) -> impl Iterator<Item = &Class> {
        self.classes.values()
    }

    pub fn is_empty(&self) -> bool {
        self.classes.is_empty()
    }
}

/// Smallest and largest class ratio a model may declare: a class whose
/// boxes sit more than a factor 2 from the model's overall geometry is a
/// broken fit, not a shape.
pub const MIN_CLASS_RATIO: f64 = 0.5;
pub const MAX_CLASS_RATIO: f64 = 2.0;

/// A model's ratio per airframe class (metadata `dronedar.class_ratios`, a
/// JSON object of class name → ratio): how the class's ranges sit from the
/// model's answer on the whole, at the same span. A box measures what the
/// target shows the camera, and what it shows per metre of span depends on
/// its shape: a multirotor is about as wide as its span from any side, a
/// wing is foreshortened on most views. One geometry fitted to a mix of
/// both reads every wing too far and every multirotor too near; a detector
/// that names the class lets the answer use that class's geometry instead.
/// The trainer fits each ratio as `exp(m_k − m)` on its training split
/// (`m_k` the class's mean ln(truth ÷ the model's uncorrected answer), `m`
/// all samples'), so it is geometry and learns nothing of the images.
/// Ratios are by name, the names of the class table (`[classes.<id>]
/// name`), so a detector's class ids map to them through the server's
/// config, and the answer stays proportional to the span.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ClassRatios {
    ratios: BTreeMap<String, f64>,
}

impl ClassRatios {
    /// Checks every ratio; the error names the class.
    pub fn new(ratios: BTreeMap<String, f64>) -> Result<Self, String> {
        for (name, &r) in &ratios {
            if name.trim().is_empty() {
                return Err("a class name must not be empty".into());
            }
            if !(r.is_finite() && (MIN_CLASS_RATIO..=MAX_CLASS_RATIO).contains(&r)) {
                return Err(format!(
                    "class {name:?}: a ratio must be finite and within \
                     {MIN_CLASS_RATIO}..={MAX_CLASS_RATIO} (got {r})"
                ));
            }
        }
        Ok(Self { ratios })
    }

    /// Parses the metadata's JSON object.
    pub fn from_json(text: &str) -> Result<Self, String> {
        let ratios: BTreeMap<String, f64> = serde_json::from_str(text)
            .map_err(|e| format!("not a JSON object of class name to ratio: {e}"))?;
        Self::new(ratios)
    }

    /// The JSON object the metadata holds.
    pub fn to_json(&self) -> String {
        // A map of strings to finite numbers always serialises.
        serde_json::to_string(&self.ratios).unwrap_or_default()
    }

    /// The ratio declared for the class named `name`, if any.
    pub fn declared(&self, name: &str) -> Option<f64> {
        self.ratios.get(name).copied()
    }

    /// The ratio an answer for the class named `name` takes: 1 for a class
    /// it declares none for.
    pub fn get(&self, name: &str) -> f64 {
        self.declared(name).unwrap_or(1.0)
    }

    pub fn iter(&self) -> impl Iterator<Item = (&str, f64)> {
        self.ratios.iter().map(|(n, &r)| (n.as_str(), r))
    }

    pub fn is_empty(&self) -> bool {
        self.ratios.is_empty()
    }
}

/// The span one answer used.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpanUsed {
    pub span_m: f64,
    /// σ of ln span: 0 when the span is this target's own.
    pub spread: f64,
    /// The model's ratio for the target's class ([`ClassRatios`]): 1 when
    /// the class is not known or the model declares no ratio for it.
    pub ratio: f64,
}

impl SpanUsed {
    /// A span with its spread, for a target of no known class.
    pub const fn new(span_m: f64, spread: f64) -> Self {
        Self {
            span_m,
            spread,
            ratio: 1.0,
        }
    }

    /// The same span for a target of a class whose ratio is `ratio`.
    pub const fn with_ratio(self, ratio: f64) -> Self {
        Self { ratio, ..self }
    }
}

/// A model's answer (range and its variance, any one unit) re-expressed
/// for the span `used` instead of the prior it assumed.
///
/// `var′ = var·k² + r′²·spread²` with `k = ρ·S′/S` (`ρ` the class's
/// ratio, 1 for a target of no known class): the log-range variance the
/// model gives plus the log-span variance, which are independent because
/// the correction does not see the span. A missing variance stays missing:
/// the span's spread alone would understate it.
pub fn rescale(
    range: f32,
    variance: Option<f32>,
    prior: SpanPrior,
    used: SpanUsed,
) -> (f32, Option<f32>) {
    let k = used.ratio * used.span_m / prior.prior_m;
    let r = f64::from(range) * k;
    let var = variance.map(|v| (f64::from(v) * k * k + r * r * used.spread * used.spread) as f32);
    (r as f32, var)
}

#[cfg(test)]
mod tests {
    use super::*;

    const PRIOR: SpanPrior = SpanPrior::new(0.35);

    #[test]
    fn doubling_the_span_doubles_the_range_and_quadruples_the_variance() {
        for (r, v) in [(123.4_f32, 55.5_f32), (15.0, 0.01), (650.0, 9.0e4)] {
            let one = rescale(r, Some(v), PRIOR, SpanUsed::new(0.4, 0.0));
            let two = rescale(r, Some(v), PRIOR, SpanUsed::new(0.8, 0.0));
            assert!((two.0 / one.0 - 2.0).abs() < 1e-6, "{one:?} {two:?}");
            let (v1, v2) = (one.1.unwrap(), two.1.unwrap());
            assert!((v2 / v1 - 4.0).abs() < 4e-6, "{v1} {v2}");
        }
    }

    #[test]
    fn a_class_ratio_scales_the_answer_and_keeps_it_proportional_to_the_span() {
        let plain = rescale(100.0, Some(25.0), PRIOR, SpanUsed::new(0.7, 0.1));
        let fw = rescale(
            100.0,
            Some(25.0),
            PRIOR,
            SpanUsed::new(0.7, 0.1).with_ratio(0.9),
        );
        assert!((fw.0 / plain.0 - 0.9).abs() < 1e-6, "{plain:?} {fw:?}");
        assert!((fw.1.unwrap() / plain.1.unwrap() - 0.81).abs() < 1e-5);
        let doubled = rescale(
            100.0,
            Some(25.0),
            PRIOR,
            SpanUsed::new(1.4, 0.0).with_ratio(0.9),
        );
        let once = rescale(
            100.0,
            Some(25.0),
            PRIOR,
            SpanUsed::new(0.7, 0.0).with_ratio(0.9),
        );
        assert!((doubled.0 / once.0 - 2.0).abs() < 1e-6);
        assert!((doubled.1.unwrap() / once.1.unwrap() - 4.0).abs() < 4e-6);
    }

    #[test]
    fn class_ratios_are_bounded_and_round_trip_through_json() {
        let r = ClassRatios::from_json(r#"{"quad": 1.05, "fixed-wing": 0.9}"#).unwrap();
        assert_eq!(r.get("quad"), 1.05);
        assert_eq!(r.get("fixed-wing"), 0.9);
        assert_eq!(r.get("hexa-octo"), 1.0);
        assert!(r.declared("quad").is_some() && r.declared("hexa-octo").is_none());
        assert_eq!(ClassRatios::from_json(&r.to_json()).unwrap(), r);
        for (bad, says) in [
            (
                r#"{"quad": 0.4}"#,
                "class \"quad\": a ratio must be finite and within 0.5..=2",
            ),
            (r#"{"quad": 2.5}"#, "within 0.5..=2 (got 2.5)"),
            (r#"{" ": 1.0}"#, "a class name must not be empty"),
            (r#"{"quad": "x"}"#, "not a JSON object"),
            ("[1.0]", "not a JSON object"),
        ] {
            let e = ClassRatios::from_json(bad).unwrap_err();
            assert!(e.contains(says), "{bad}: {e}");
        }
    }

    #[test]
    fn the_prior_itself_changes_nothing() {
        let (r, v) = rescale(200.0, Some(100.0), PRIOR, SpanUsed::new(0.35, 0.0));
        assert_eq!((r, v), (200.0, Some(100.0)));
        assert_eq!(rescale(200.0, None, PRIOR, SpanUsed::new(0.7, 0.3)).1, None);
    }

    #[test]
    fn a_class_spread_adds_its_log_variance() {
        let (r, v) = rescale(100.0, Some(0.0), PRIOR, SpanUsed::new(0.35, 0.2));
        assert_eq!(r, 100.0);
        // σ(ln r) = 0.2 → σ(r) ≈ 0.2·r.
        assert!((v.unwrap().sqrt() - 20.0).abs() < 1e-3, "{v:?}");
    }

    fn entry(name: &str, span_m: f64, spread: Option<f64>) -> ClassEntry {
        ClassEntry {
            name: name.into(),
            span_m,
            span_spread: spread,
        }
    }

    #[test]
    fn a_class_table_is_checked_and_names_the_bad_key() {
        let good = BTreeMap::from([
            ("0".to_owned(), entry("quad", 0.35, Some(0.2))),
            ("7".to_owned(), entry("fixed-wing", 1.2, None)),
        ]);
        let t = ClassTable::new(&good).unwrap();
        assert_eq!(t.get(0).unwrap().span, SpanUsed::new(0.35, 0.2));
        assert_eq!(t.by_name("fixed-wing").unwrap().id, 7);
        assert_eq!(t.get(7).unwrap().span.spread, 0.0);
        assert!(t.get(1).is_none());
        for (key, e, says) in [
            (
                "x",
                entry("a", 0.3, None),
                "classes.x: a class id must be a whole number",
            ),
            ("-1", entry("a", 0.3, None), "classes.-1: a class id"),
            (
                "1",
                entry(" ", 0.3, None),
                "classes.1.name: must not be empty",
            ),
            (
                "1",
                entry("a", 0.0, None),
                "classes.1.span_m: a span must be finite and within 0.05..=50 m",
            ),
            ("1", entry("a", f64::NAN, None), "classes.1.span_m"),
            (
                "1",
                entry("a", 0.3, Some(2.0)),
                "classes.1.span_spread: a span spread",
            ),
            (
                "1",
                entry("quad", 0.3, None),
                "\"quad\" is also the name of classes.0",
            ),
        ] {
            let mut m = BTreeMap::from([("0".to_owned(), entry("quad", 0.35, None))]);
            m.insert(key.into(), e);
            let err = ClassTable::new(&m).unwrap_err().to_string();
            assert!(err.contains(says), "{err}");
        }
        // "01" and "1" are one id.
        let twice = BTreeMap::from([
            ("01".to_owned(), entry("a", 0.3, None)),
            ("1".to_owned(), entry("b", 0.3, None)),
        ]);
        assert!(
            ClassTable::new(&twice)
                .unwrap_err()
                .to_string()
                .contains("given twice")
        );
    }

    #[test]
    fn spans_and_spreads_are_bounded_and_the_message_says_the_bound() {
        for bad in [0.0, -1.0, 0.049, 50.01, f64::NAN, f64::INFINITY] {
            let e = check_span(bad).unwrap_err();
            assert!(e.contains("0.05..=50 m"), "{e}");
        }
        assert_eq!(check_span(0.05), Ok(0.05));
        assert_eq!(check_span(50.0), Ok(50.0));
        for bad in [-0.1, 1.01, f64::NAN] {
            assert!(check_spread(bad).unwrap_err().contains("0..=1"));
        }
        assert_eq!(check_spread(0.0), Ok(0.0));
    }
}
