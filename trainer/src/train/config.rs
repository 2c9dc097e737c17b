//! The training configuration: a TOML file plus flags, saved into the run
//! directory (with the git revision) so a run can be reproduced and resumed.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use dronedar_core::span::{ClassTable, check_span};
use serde::{Deserialize, Serialize};

use super::augment::Photometric;
use super::data::BoxJitter;
use super::range_scale::RangeScale;
use super::span::{ClassesConfig, SpanMode};
use crate::error::{Error, Result};
use crate::model::{Arch, ModelSpec};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Loss {
    /// Huber with `huber_delta` in feet.
    Huber,
    Mse,
    /// Huber on `ln(pred / truth)` with δ = [`LOG_HUBER_DELTA`]: every range
    /// weighs by its relative error, where Huber in feet lets the far
    /// samples, with errors of tens of feet, drown the near ones.
    Log,
}

/// δ of [`Loss::Log`], in log units (≈ 10 % relative error).
pub const LOG_HUBER_DELTA: f32 = 0.1;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    pub arch: Arch,
    pub input_size: u32,
    /// `false` = the paper's `--no-gate` ablation.
    pub gate: bool,
    pub loss: Loss,
    pub huber_delta: f32,
    pub lr: f64,
    pub batch_size: usize,
    pub epochs: usize,
    pub seed: u64,
    /// torchvision-named safetensors backbone weights (`--init`).
    pub init: Option<PathBuf>,
    pub box_jitter: Option<BoxJitter>,
    /// Photometric augmentation of the training crops ([`Photometric`]).
    pub augment: Option<Photometric>,
    /// Training samples moved to longer ranges ([`RangeScale`]).
    pub range_scale: Option<RangeScale>,
    /// Train a second output, `log_var`, with a Gaussian NLL on the
    /// (detached) range residual beside the range loss.
    pub uncertainty: bool,
    /// Log-standardise the box features inside the model (not in the
    /// paper; see `model::head::BoxNorm`).
    pub box_norm: bool,
    /// The anchored head ([`crate::model::head::Anchor`]): the MLP corrects
    /// a pinhole prior fitted to the training set, within `±anchor_bound`
    /// in log range.
    pub anchored: bool,
    pub anchor_bound: f32,
    /// The anchored correction sees the box's aspect, not its size
    /// ([`crate::model::head::Head::blind_to`]).
    pub size_blind: bool,
    /// The anchored correction sees the box's size, not its shape; with
    /// `size_blind`, no box feature
    /// ([`crate::model::head::Head::blind_to`]).
    pub aspect_blind: bool,
    /// Draw a progress bar (off in tests and when stderr is not a terminal).
    pub progress: bool,
    /// Where each training sample's anchor span comes from (`--span-prior`,
    /// [`super::span`]): learned (`none`), its class's, or its own.
    /// Left out of the file when `none`, as are the two below when unset,
    /// so that the configuration (and its hash) of a run without them is
    /// what it was before they existed.
    #[serde(skip_serializing_if = "SpanMode::is_none")]
    pub span_prior: SpanMode,
    /// The span (m) the exported graph assumes for every target and
    /// declares (`--prior-span-m`); `export --prior-span-m` may give it
    /// instead. Only with a span prior.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub prior_span_m: Option<f64>,
    /// The class table trained with (`--class-table`'s `[classes.<id>]`),
    /// kept here so that a resumed run and its export need no other file.
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub classes: ClassesConfig,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            arch: Arch::Resnet18,
            input_size: 220,
            gate: true,
            loss: Loss::Huber,
            huber_delta: 1.0,
            lr: 1e-3,
            batch_size: 16,
            epochs: 10,
            seed: 0,
            init: None,
            box_jitter: None,
            augment: None,
            range_scale: None,
            uncertainty: false,
            box_norm: false,
            anchored: false,
            anchor_bound: crate::model::head::Anchor::DEFAULT_BOUND,
            size_blind: false,
            aspect_blind: false,
            progress: true,
            span_prior: SpanMode::None,
            prior_span_m: None,
            classes: BTreeMap::new(),
        }
    }
}

/// The file name of the saved configuration in a run directory.
pub const CONFIG_FILE: &str = "config.toml";

impl TrainConfig {
    pub fn from_toml(text: &str) -> Result<Self> {
        let c: Self = toml::from_str(text).map_err(|e| Error::Config(e.to_string()))?;
        c.validate()?;
        Ok(c)
    }

    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(Error::io_at(path))?;
        // The path goes inside the one "invalid configuration:" prefix.
        Self::from_toml(&text).map_err(|e| match e {
            Error::Config(m) => Error::Config(format!("{}: {m}", path.display())),
            other => other,
        })
    }

    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::Config(m));
        if self.epochs == 0 {
            return bad("epochs must be at least 1".into());
        }
        if self.batch_size == 0 {
            return bad("batch_size must be at least 1".into());
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad(format!("lr must be positive, got {}", self.lr));
        }
        if !(self.huber_delta.is_finite() && self.huber_delta > 0.0) {
            return bad(format!(
                "huber_delta must be positive, got {}",
                self.huber_delta
            ));
        }
        if !(self.anchor_bound.is_finite() && self.anchor_bound > 0.0 && self.anchor_bound <= 5.0) {
            return bad(format!(
                "anchor_bound must be in (0, 5] (log units), got {}",
                self.anchor_bound
            ));
        }
        if let Some(j) = self.box_jitter
            && !(j.center_sigma >= 0.0 && j.size_sigma >= 0.0 && j.size_sigma < 1.0)
        {
            return bad(format!("box_jitter sigmas out of range: {j:?}"));
        }
        if let Some(a) = &self.augment {
            a.validate().map_err(Error::Config)?;
        }
        if let Some(r) = &self.range_scale {
            r.validate().map_err(Error::Config)?;
        }
        self.validate_span()?;
        self.model_spec(4).validate()
    }

    fn validate_span(&self) -> Result<()> {
        let bad = |m: String| Err(Error::Config(m));
        let mode = self.span_prior.name();
        if !self.span_prior.is_none() && !self.anchored {
            return bad(format!(
                "span_prior = \"{mode}\" needs the anchored head (only its answer is \
                 proportional to a span)"
            ));
        }
        if let Some(m) = self.prior_span_m {
            if self.span_prior.is_none() {
                return bad(
                    "prior_span_m is the span a model trained with a span prior declares; \
                     without span_prior the model learns its own"
                        .into(),
                );
            }
            check_span(m).map_err(|e| Error::Config(format!("prior_span_m: {e}")))?;
        }
        match (self.span_prior, self.classes.is_empty()) {
            (SpanMode::Class, true) => bad(
                "span_prior = \"class\" needs a class table (--class-table FILE, or \
                 [classes.<id>] entries in the config)"
                    .into(),
            ),
            (SpanMode::None | SpanMode::Sample, false) => bad(format!(
                "a class table is read only with span_prior = \"class\" (span_prior is \
                 \"{mode}\")"
            )),
            _ => self.class_table().map(|_| ()),
        }
    }

    /// The span prior as training applies it: the mode and its checked
    /// class table.
    pub fn span_setting(&self) -> Result<super::span::SpanSetting> {
        Ok(super::span::SpanSetting {
            mode: self.span_prior,
            table: self.class_table()?,
        })
    }

    /// The checked class table, when the configuration has one.
    pub fn class_table(&self) -> Result<Option<ClassTable>> {
        if self.classes.is_empty() {
            return Ok(None);
        }
        super::span::class_table(&self.classes)
            .map(Some)
            .map_err(Error::Config)
    }

    pub fn model_spec(&self, box_features: usize) -> ModelSpec {
        ModelSpec {
            arch: self.arch,
            input_size: self.input_size,
            box_features,
            gate: self.gate,
            uncertainty: self.uncertainty,
            box_norm: self.box_norm,
            anchored: self.anchored,
            size_blind: self.size_blind,
            aspect_blind: self.aspect_blind,
        }
    }

    /// Writes `config.toml` into `dir`, headed by the git revision so the
    /// file says which code produced the run.
    pub fn save(&self, dir: &Path) -> Result<()> {
        let body = toml::to_string(self).map_err(|e| Error::Config(e.to_string()))?;
        let text = format!("# git revision: {}\n{body}", git_revision());
        super::atomic::write(&dir.join(CONFIG_FILE), text.as_bytes())
    }
}

/// `git rev-parse HEAD` (with `-dirty` when the tree has changes), or
/// `unknown` outside a checkout.
pub fn git_revision() -> String {
    let run = |args: &[&str]| {
        std::process::Command::new("git")
            .args(args)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_owned())
    };
    match run(&["rev-parse", "HEAD"]) {
        Some(rev) => {
            let dirty = run(&["status", "--porcelain"]).is_some_and(|s| !s.is_empty());
            if dirty { format!("{rev}-dirty") } else { rev }
        }
        None => "unknown".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toml_round_trip_and_defaults() {
        let c =
            TrainConfig::from_toml("arch = \"ranger\"\ninput_size = 64\nloss = \"mse\"\n").unwrap();
        let dir = tempfile::tempdir().unwrap();
        let bad = dir.path().join("bad.toml");
        std::fs::write(&bad, "epochs = 0\n").unwrap();
        let err = TrainConfig::load(&bad).unwrap_err().to_string();
        assert_eq!(
            err.matches("invalid configuration").count(),
            1,
            "the prefix once: {err}"
        );
        assert!(err.contains("bad.toml: epochs must be at least 1"), "{err}");
        assert_eq!(c.arch, Arch::Ranger);
        assert_eq!(c.loss, Loss::Mse);
        assert_eq!(c.lr, 1e-3);
        assert_eq!(c.huber_delta, 1.0);
        let back = TrainConfig::from_toml(&toml::to_string(&c).unwrap()).unwrap();
        assert_eq!(back, c);
    }

    #[test]
    fn a_span_prior_round_trips_and_an_old_config_has_none() {
        let c = TrainConfig {
            anchored: true,
            span_prior: SpanMode::Class,
            prior_span_m: Some(0.45),
            classes: crate::train::span::tests::classes(),
            ..TrainConfig::default()
        };
        let text = toml::to_string(&c).unwrap();
        assert!(
            text.contains("span_prior = \"class\"") && text.contains("[classes.1]"),
            "{text}"
        );
        assert_eq!(TrainConfig::from_toml(&text).unwrap(), c);
        let plain = toml::to_string(&TrainConfig::default()).unwrap();
        assert!(
            !plain.contains("span_prior") && !plain.contains("classes"),
            "{plain}"
        );
        assert_eq!(
            TrainConfig::from_toml(&plain).unwrap().span_prior,
            SpanMode::None
        );
        for (text, says) in [
            ("span_prior = \"class\"", "needs the anchored head"),
            (
                "anchored = true\nspan_prior = \"class\"",
                "needs a class table",
            ),
            ("anchored = true\nprior_span_m = 0.4", "without span_prior"),
            (
                "anchored = true\nspan_prior = \"sample\"\nprior_span_m = 80.0",
                "prior_span_m: a span must be",
            ),
            (
                "anchored = true\nspan_prior = \"sample\"\n[classes.0]\nname = \"q\"\nspan_m = 0.3",
                "read only with span_prior = \"class\"",
            ),
            (
                "anchored = true\nspan_prior = \"class\"\n[classes.0]\nname = \"q\"\nspan_m = 0.01",
                "classes.0.span_m",
            ),
            ("span_prior = \"always\"", "unknown variant"),
        ] {
            let err = TrainConfig::from_toml(text).unwrap_err().to_string();
            assert!(err.contains(says), "{text}: {err}");
        }
    }

    #[test]
    fn bad_values_are_refused_with_the_reason() {
        for (text, needle) in [
            ("input_size = 32", "below the supported minimum"),
            ("batch_size = 0", "batch_size"),
            ("epochs = 0", "epochs must be at least 1"),
            ("lr = -1.0", "lr must be positive"),
            ("colour = 3", "unknown field"),
            ("arch = \"vgg\"", "unknown variant"),
        ] {
            let err = TrainConfig::from_toml(text).unwrap_err().to_string();
            assert!(err.contains(needle), "{text}: {err}");
        }
    }
}
