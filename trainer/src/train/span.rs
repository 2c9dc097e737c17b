//! Where the anchored prior's span comes from (`train --span-prior`), and
//! the class table file that `train` and `eval` read.
//!
//! The anchored head computes `ln r = ln S − size + b·tanh(z)` with a
//! correction `z` that never sees `S`, so its answer is exactly
//! proportional to `S` ([`dronedar_core::span`]). By default `S` is one
//! learned scalar. With a span prior, each training sample's anchor takes
//! its own span instead, fixed (no gradient): its class's span from the
//! class table ([`SpanMode::Class`]) or its true span ([`SpanMode::Sample`]).
//! The exported graph then assumes one declared span `M` for every target,
//! and the server's `rescale` by `S′/M` gives, for a target of span `S′`,
//! exactly what training computed for it.
//!
//! Spans here are in metres; the anchor's `S` is in feet per radian (box
//! features are angular sizes in radians and ranges are in feet), so a
//! span enters it as `ln(span_m / METRES_PER_FOOT)`.

use std::collections::BTreeMap;
use std::path::Path;

use dronedar_core::features::BoxFeatureSet;
use dronedar_core::span::{ClassEntry, ClassTable, MAX_SPAN_SPREAD, check_span};
use dronedar_core::units::METRES_PER_FOOT;
use serde::{Deserialize, Serialize};

use super::data::{BoxJitter, SampleSource, TrainingSample};
use crate::error::{Error, Result};

/// Which span each sample's answer assumes: the model's own (`none`),
/// its class's (`class`) or its true one (`sample`). `train --span-prior`
/// and `eval --span` take the same names.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SpanMode {
    #[default]
    None,
    Class,
    Sample,
}

impl SpanMode {
    pub fn name(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::Class => "class",
            Self::Sample => "sample",
        }
    }

    /// Parses a flag's value; the error names `flag`.
    pub fn from_name(name: &str, flag: &str) -> Result<Self> {
        match name {
            "none" => Ok(Self::None),
            "class" => Ok(Self::Class),
            "sample" => Ok(Self::Sample),
            other => Err(Error::Argument(format!(
                "{flag} {other:?}: expected none, class or sample"
            ))),
        }
    }

    pub fn is_none(&self) -> bool {
        *self == Self::None
    }
}

/// The class table as a server config holds it: `[classes.<class_id>]`.
pub type ClassesConfig = BTreeMap<String, ClassEntry>;

/// A TOML file's `classes` section; everything else in it (a server
/// config's `[model]`, `[cameras.*]`, …) is not this reader's business.
#[derive(Deserialize)]
struct ClassFile {
    #[serde(default)]
    classes: ClassesConfig,
}

/// Reads the `[classes.<id>]` entries (`name`, `span_m`, optional
/// `span_spread`) of the TOML file at `path` and checks them as the server
/// does; errors name `flag`, the file and the bad key.
pub fn load_class_table(path: &Path, flag: &str) -> Result<(ClassesConfig, ClassTable)> {
    let at = || format!("{flag} {}", path.display());
    let text = std::fs::read_to_string(path).map_err(Error::io_at(path))?;
    let file: ClassFile =
        toml::from_str(&text).map_err(|e| Error::Argument(format!("{}: {}", at(), e.message())))?;
    if file.classes.is_empty() {
        return Err(Error::Argument(format!(
            "{}: no [classes.<id>] entries (each with name and span_m)",
            at()
        )));
    }
    let table =
        class_table(&file.classes).map_err(|m| Error::Argument(format!("{}: {m}", at())))?;
    Ok((file.classes, table))
}

/// [`ClassTable::new`] with its error as text (the key and the reason).
pub fn class_table(entries: &ClassesConfig) -> std::result::Result<ClassTable, String> {
    ClassTable::new(entries).map_err(|e| e.to_string())
}

/// `ln S` of the anchor, S in ft per radian, for a span in metres.
pub fn log_span_ft(span_m: f64) -> f32 {
    (span_m / METRES_PER_FOOT).ln() as f32
}

/// The span in metres that an anchor's `ln S` (S in ft) stands for.
pub fn span_m_of_log(log_span_ft: f32) -> f64 {
    f64::from(log_span_ft).exp() * METRES_PER_FOOT
}

/// Why one sample has no span under a mode.
#[derive(Debug, Default)]
struct Missing {
    no_class: usize,
    unknown: BTreeMap<String, usize>,
    no_span: usize,
    bad_span: Option<(usize, String)>,
}

impl Missing {
    fn count(&self) -> usize {
        self.no_class + self.unknown.values().sum::<usize>() + self.no_span
    }
}

/// Each sample's span in metres under `mode` (`None` for
/// [`SpanMode::None`]); `table` is the class table for [`SpanMode::Class`].
/// A sample without one is an error that counts them all, saying why:
/// no class, a class the table does not have (by name), no true span.
pub fn sample_spans(
    mode: SpanMode,
    table: Option<&ClassTable>,
    source: &dyn SampleSource,
    what: &str,
) -> Result<Option<Vec<f64>>> {
    let flag = "--span-prior";
    let table = match (mode, table) {
        (SpanMode::None, _) => return Ok(None),
        (SpanMode::Class, None) => {
            return Err(Error::Config(format!(
                "{flag} class needs a class table (--class-table FILE)"
            )));
        }
        (_, t) => t,
    };
    let mut missing = Missing::default();
    let mut spans = Vec::with_capacity(source.len());
    for i in 0..source.len() {
        let span = match (mode, table) {
            (SpanMode::Class, Some(t)) => match source.class(i) {
                None => {
                    missing.no_class += 1;
                    None
                }
                Some(name) => match t.by_name(&name) {
                    Some(c) => Some(c.span.span_m),
                    None => {
                        *missing.unknown.entry(name).or_default() += 1;
                        None
                    }
                },
            },
            _ => match source.span_m(i) {
                None => {
                    missing.no_span += 1;
                    None
                }
                Some(s) => match check_span(s) {
                    Ok(s) => Some(s),
                    Err(e) => {
                        missing.bad_span.get_or_insert((i, e));
                        None
                    }
                },
            },
        };
        spans.push(span.unwrap_or(f64::NAN));
    }
    if let Some((i, e)) = missing.bad_span {
        return Err(Error::Data(format!(
            "{flag} sample: {what} sample {i}: its span_m is unusable: {e}"
        )));
    }
    if missing.count() > 0 {
        let n = source.len();
        let mut why = Vec::new();
        if missing.no_class > 0 {
            why.push(format!("{} have no airframe_class", missing.no_class));
        }
        if !missing.unknown.is_empty() {
            let names: Vec<String> = missing
                .unknown
                .iter()
                .map(|(k, v)| format!("{k:?} {v}"))
                .collect();
            why.push(format!(
                "{} have a class the class table does not name ({})",
                missing.unknown.values().sum::<usize>(),
                names.join(", ")
            ));
        }
        if missing.no_span > 0 {
            why.push(format!("{} have no span_m", missing.no_span));
        }
        return Err(Error::Data(format!(
            "{flag} {}: {} of the {n} {what} samples have no span to anchor on: {}",
            mode.name(),
            missing.count(),
            why.join("; ")
        )));
    }
    Ok(Some(spans))
}

/// The spread an answer at the prior `prior_m` carries, for a model
/// trained with `setting`: the rms of `ln(S/prior_m)` over `source`'s
/// anchor spans, each class span's own spread added (class mode), so the
/// server's `var + (r·spread)²` for an answer that assumes the prior holds
/// what the prior does not know about the target's size; capped at
/// [`MAX_SPAN_SPREAD`] (the rms and the cap are returned); `None` for
/// [`SpanMode::None`] or no samples.
pub fn prior_spread(
    setting: &SpanSetting,
    source: &dyn SampleSource,
    prior_m: f64,
) -> Result<Option<(f64, f64)>> {
    let Some(spans) = sample_spans(setting.mode, setting.table.as_ref(), source, "training")?
    else {
        return Ok(None);
    };
    if spans.is_empty() {
        return Ok(None);
    }
    let class_spread = |i: usize| -> f64 {
        match (setting.mode, &setting.table) {
            (SpanMode::Class, Some(t)) => source
                .class(i)
                .and_then(|name| t.by_name(&name).map(|c| c.span.spread))
                .unwrap_or(0.0),
            _ => 0.0,
        }
    };
    let sum: f64 = spans
        .iter()
        .enumerate()
        .map(|(i, s)| (s / prior_m).ln().powi(2) + class_spread(i).powi(2))
        .sum();
    let rms = (sum / spans.len() as f64).sqrt();
    Ok(Some((rms, rms.min(MAX_SPAN_SPREAD))))
}

/// What a span prior needs at training time: the mode and, for
/// [`SpanMode::Class`], the checked class table
/// ([`super::TrainConfig::span_setting`]).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SpanSetting {
    pub mode: SpanMode,
    pub table: Option<ClassTable>,
}

/// A source whose samples' anchors take the spans given
/// ([`SampleSource::log_span`]); everything else is `source`'s.
pub struct Spanned<'a> {
    source: &'a dyn SampleSource,
    /// `ln S` (ft) per sample; `None`: the model's own.
    log_span: Option<Vec<f32>>,
}

impl<'a> Spanned<'a> {
    /// `source` under the span prior `setting`, checked: every sample must
    /// have its span (see [`sample_spans`]); `what` names the split in the
    /// error.
    pub fn new(setting: &SpanSetting, source: &'a dyn SampleSource, what: &str) -> Result<Self> {
        if !setting.mode.is_none() && source.box_features() != BoxFeatureSet::AngularSize {
            return Err(Error::Config(format!(
                "span_prior {} needs angular_size box features, where the anchor's S is a \
                 span (ft per radian); the {what} samples have {}",
                setting.mode.name(),
                source.box_features().name()
            )));
        }
        let spans = sample_spans(setting.mode, setting.table.as_ref(), source, what)?;
        Ok(Self {
            source,
            log_span: spans.map(|s| s.into_iter().map(log_span_ft).collect()),
        })
    }

    /// The spans (m) the anchors take, when they are the samples' own.
    pub fn spans_m(&self) -> Option<Vec<f64>> {
        self.log_span
            .as_ref()
            .map(|v| v.iter().map(|&l| span_m_of_log(l)).collect())
    }
}

impl SampleSource for Spanned<'_> {
    fn len(&self) -> usize {
        self.source.len()
    }
    fn input_size(&self) -> u32 {
        self.source.input_size()
    }
    fn box_features(&self) -> BoxFeatureSet {
        self.source.box_features()
    }
    fn get(&self, index: usize) -> Result<TrainingSample> {
        self.source.get(index)
    }
    fn cache_identity(&self) -> Option<crate::cache::CacheIdentity> {
        self.source.cache_identity()
    }
    fn features(&self, index: usize) -> Result<Vec<f32>> {
        self.source.features(index)
    }
    fn box_px(&self, index: usize) -> Option<[f32; 2]> {
        self.source.box_px(index)
    }
    fn span_m(&self, index: usize) -> Option<f64> {
        self.source.span_m(index)
    }
    fn class(&self, index: usize) -> Option<String> {
        self.source.class(index)
    }
    fn log_span(&self, index: usize) -> Option<f32> {
        self.log_span.as_ref()?.get(index).copied()
    }
    fn get_jittered(
        &self,
        index: usize,
        jitter: BoxJitter,
        rng: &mut dyn rand::RngCore,
    ) -> Result<TrainingSample> {
        self.source.get_jittered(index, jitter, rng)
    }
}

/// What the training summary records of a model's span: the mode it was
/// trained with, the span its graph assumes (metres; `None` for a model
/// that declares none) and, for `class`, the class spans it was trained
/// with by name.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SpanSummary {
    pub mode: SpanMode,
    pub prior_m: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub classes: Option<BTreeMap<String, ClassSpan>>,
}

/// One class's span as training used it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ClassSpan {
    pub span_m: f64,
    pub spread: f64,
}

impl SpanSummary {
    pub fn new(setting: &SpanSetting, prior_m: Option<f64>) -> Self {
        let classes = match setting.mode {
            SpanMode::Class => setting.table.as_ref().map(|t| {
                t.iter()
                    .map(|c| {
                        (
                            c.name.clone(),
                            ClassSpan {
                                span_m: c.span.span_m,
                                spread: c.span.spread,
                            },
                        )
                    })
                    .collect()
            }),
            _ => None,
        };
        Self {
            mode: setting.mode,
            prior_m,
            classes,
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::train::data::VecSource;

    /// Samples of one box with the given classes and spans.
    pub(crate) struct Targets {
        pub inner: VecSource,
        pub classes: Vec<Option<&'static str>>,
        pub spans: Vec<Option<f64>>,
    }

    impl Targets {
        pub(crate) fn new(classes: Vec<Option<&'static str>>, spans: Vec<Option<f64>>) -> Self {
            let n = classes.len().max(spans.len());
            let sample = TrainingSample {
                crop: vec![90; 64 * 64 * 3],
                features: vec![0.02, 0.01, 0.0002, 2.0],
                range_ft: 100.0,
            };
            Self {
                inner: VecSource {
                    input_size: 64,
                    box_features: BoxFeatureSet::AngularSize,
                    samples: vec![sample; n],
                },
                classes,
                spans,
            }
        }
    }

    impl SampleSource for Targets {
        fn len(&self) -> usize {
            self.inner.len()
        }
        fn input_size(&self) -> u32 {
            self.inner.input_size
        }
        fn box_features(&self) -> BoxFeatureSet {
            self.inner.box_features
        }
        fn get(&self, index: usize) -> Result<TrainingSample> {
            self.inner.get(index)
        }
        fn span_m(&self, index: usize) -> Option<f64> {
            self.spans.get(index).copied().flatten()
        }
        fn class(&self, index: usize) -> Option<String> {
            self.classes
                .get(index)
                .copied()
                .flatten()
                .map(str::to_owned)
        }
    }

    pub(crate) fn classes() -> ClassesConfig {
        let e = |name: &str, span_m, spread| ClassEntry {
            name: name.into(),
            span_m,
            span_spread: spread,
        };
        BTreeMap::from([
            ("0".to_owned(), e("small", 0.3, Some(0.1))),
            ("1".to_owned(), e("large", 0.6, None)),
        ])
    }

    fn config(mode: SpanMode) -> SpanSetting {
        SpanSetting {
            mode,
            table: (mode == SpanMode::Class).then(|| class_table(&classes()).unwrap()),
        }
    }

    #[test]
    fn the_prior_spread_is_the_rms_log_span_about_the_prior() {
        let src = Targets::new(
            vec![Some("small"), Some("large")],
            vec![Some(0.4), Some(1.6)],
        );
        // Own spans 0.4 and 1.6 about 0.8: ln 2 either way.
        let (rms, capped) = prior_spread(&config(SpanMode::Sample), &src, 0.8)
            .unwrap()
            .unwrap();
        assert!((rms - 2f64.ln()).abs() < 1e-12 && capped == rms, "{rms}");
        // Class spans 0.3 (spread 0.1) and 0.6 (none) about 0.6.
        let (rms, _) = prior_spread(&config(SpanMode::Class), &src, 0.6)
            .unwrap()
            .unwrap();
        let want = ((0.5f64.ln().powi(2) + 0.01) / 2.0).sqrt();
        assert!((rms - want).abs() < 1e-12, "{rms} vs {want}");
        // Far from every span: the rms, and the cap the contract allows.
        let (rms, capped) = prior_spread(&config(SpanMode::Sample), &src, 0.05)
            .unwrap()
            .unwrap();
        assert!(rms > MAX_SPAN_SPREAD && capped == MAX_SPAN_SPREAD, "{rms}");
        assert_eq!(
            prior_spread(&config(SpanMode::None), &src, 0.8).unwrap(),
            None
        );
    }

    #[test]
    fn class_and_sample_spans_per_sample_and_none_leaves_the_model_its_own() {
        let src = Targets::new(
            vec![Some("small"), Some("large"), Some("large")],
            vec![Some(0.25), Some(0.5), Some(1.0)],
        );
        let by_class = Spanned::new(&config(SpanMode::Class), &src, "training").unwrap();
        let spans = by_class.spans_m().unwrap();
        for (got, want) in spans.iter().zip([0.3, 0.6, 0.6]) {
            assert!((got / want - 1.0).abs() < 1e-6, "{spans:?}");
        }
        assert!((by_class.log_span(1).unwrap() - (0.6f64 / 0.3048).ln() as f32).abs() < 1e-6);
        let own = Spanned::new(&config(SpanMode::Sample), &src, "training").unwrap();
        assert!((own.spans_m().unwrap()[2] - 1.0).abs() < 1e-6);
        let none = Spanned::new(&config(SpanMode::None), &src, "training").unwrap();
        assert_eq!((none.log_span(0), none.spans_m()), (None, None));
        // Everything else is the source's.
        assert_eq!(by_class.class(0).as_deref(), Some("small"));
        assert_eq!(by_class.span_m(2), Some(1.0));
        assert_eq!(by_class.len(), 3);
    }

    #[test]
    fn a_sample_without_its_span_is_an_error_that_counts_why() {
        let src = Targets::new(
            vec![None, Some("tri"), Some("tri"), Some("small"), Some("wing")],
            vec![Some(0.3), None, Some(0.2), Some(0.3), None],
        );
        let err = Spanned::new(&config(SpanMode::Class), &src, "training")
            .err()
            .unwrap()
            .to_string();
        assert!(
            err.contains("--span-prior class: 4 of the 5 training samples")
                && err.contains("1 have no airframe_class")
                && err.contains(
                    "3 have a class the class table does not name (\"tri\" 2, \"wing\" 1)"
                ),
            "{err}"
        );
        let err = Spanned::new(&config(SpanMode::Sample), &src, "validation")
            .err()
            .unwrap()
            .to_string();
        assert!(
            err.contains("2 of the 5 validation samples") && err.contains("2 have no span_m"),
            "{err}"
        );
        let bad = Targets::new(vec![None], vec![Some(0.0)]);
        let err = Spanned::new(&config(SpanMode::Sample), &bad, "training")
            .err()
            .unwrap()
            .to_string();
        assert!(
            err.contains("sample 0") && err.contains("0.05..=50 m"),
            "{err}"
        );
        // A span is a span only where the box features are angles.
        let mut flat = Targets::new(vec![Some("small")], vec![Some(0.3)]);
        flat.inner.box_features = BoxFeatureSet::WhAreaAspect;
        let err = Spanned::new(&config(SpanMode::Class), &flat, "training")
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("needs angular_size"), "{err}");
    }

    #[test]
    fn a_class_table_file_is_read_from_a_server_config_and_checked() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("server.toml");
        std::fs::write(
            &path,
            "[model]\npath = \"m.onnx\"\nprior_span_m = 0.4\n\n[cameras.cam0]\nhfov_deg = 50\n\n\
             [classes.0]\nname = \"quad\"\nspan_m = 0.35\nspan_spread = 0.2\n\n\
             [classes.3]\nname = \"fixed-wing\"\nspan_m = 1.2\n",
        )
        .unwrap();
        let (entries, table) = load_class_table(&path, "--class-table").unwrap();
        assert_eq!(entries.len(), 2);
        assert_eq!(table.by_name("quad").unwrap().span.spread, 0.2);
        assert_eq!(table.get(3).unwrap().span.span_m, 1.2);
        for (text, says) in [
            ("[model]\npath = \"m\"\n", "no [classes.<id>] entries"),
            (
                "[classes.q]\nname = \"quad\"\nspan_m = 0.3\n",
                "classes.q: a class id must be a whole number",
            ),
            (
                "[classes.0]\nname = \"quad\"\nspan_m = 0.3\nsize = 2\n",
                "size",
            ),
            ("[classes.0\n", "server.toml"),
        ] {
            std::fs::write(&path, text).unwrap();
            let err = load_class_table(&path, "--class-table")
                .unwrap_err()
                .to_string();
            assert!(err.contains("--class-table") && err.contains(says), "{err}");
        }
        let err = load_class_table(&dir.path().join("absent.toml"), "--class-table")
            .unwrap_err()
            .to_string();
        assert!(err.contains("absent.toml"), "{err}");
    }

    #[test]
    fn spans_and_log_spans_convert_through_feet() {
        assert!((span_m_of_log(log_span_ft(0.458)) - 0.458).abs() < 1e-6);
        // The 2.1.0 default's S = 1.50 ft per radian is 0.457 m.
        assert!((span_m_of_log(1.5f32.ln()) - 0.4572).abs() < 1e-4);
    }
}
