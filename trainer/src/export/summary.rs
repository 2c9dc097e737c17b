//! The `dronedar.training` metadata: what a model was trained on and how
//! well it did, as JSON, and the export of a finished run directory.

use std::path::Path;

use dronedar_core::contract::ModelContract;
use dronedar_core::features::BoxFeatureSet;
use dronedar_core::span::{ClassRatios, SpanPrior, check_span, check_spread};
use dronedar_core::units::RangeUnit;
use serde::Serialize;

use crate::correction_scale::Share;
use crate::error::{Error, Result};
use crate::model::{RangeModel, device};
use crate::train::RunSummary;
use crate::train::checkpoint::load_weights;
use crate::train::config::{CONFIG_FILE, TrainConfig};
use crate::train::span::{SpanSummary, log_span_ft, span_m_of_log};

/// Held-out metrics to record beside the validation ones.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TestMetrics {
    pub samples: usize,
    pub mae_ft: f64,
    pub rmse_ft: f64,
}

#[derive(Serialize)]
struct Training<'a> {
    dataset: &'a str,
    train_samples: usize,
    val_samples: usize,
    test: Option<TestMetrics>,
    best_epoch: Option<usize>,
    epochs_run: usize,
    val_mae_ft: Option<f64>,
    val_rmse_ft: Option<f64>,
    /// Already folded into the `log_var` output.
    val_variance_scale: Option<f64>,
    /// The share of the image correction kept (`export --correction-scale`)
    /// and the centre (log units) it was scaled about, already folded into
    /// the graph; absent: all of it.
    #[serde(skip_serializing_if = "Option::is_none")]
    correction_scale: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    correction_centre: Option<f64>,
    config_hash: String,
    git_revision: String,
    config: &'a TrainConfig,
    /// The contract's training range (`dronedar_core::contract::TRAINING_RANGE_FT`).
    #[serde(skip_serializing_if = "Option::is_none")]
    range_ft: Option<RangeFt>,
    /// How the span entered training and the span the graph assumes.
    span_prior: SpanSummary,
}

#[derive(Serialize)]
struct RangeFt {
    min: f64,
    max: f64,
}

/// FNV-1a (64-bit) of the configuration's TOML: a stable short id of the
/// settings, without a cryptographic hash dependency; it identifies, it
/// does not protect.
pub fn config_hash(config: &TrainConfig) -> Result<String> {
    let text = toml::to_string(config).map_err(|e| Error::Config(e.to_string()))?;
    let h = text.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    });
    Ok(format!("fnv1a64:{h:016x}"))
}

/// The training summary JSON for the contract's `training` field; `span`
/// is the span the exported model declares.
pub fn training_json(
    dataset: &str,
    config: &TrainConfig,
    run: &RunSummary,
    test: Option<TestMetrics>,
    span: Option<SpanPrior>,
    correction_scale: Option<Share>,
) -> Result<String> {
    let t = Training {
        dataset,
        train_samples: run.train_samples,
        val_samples: run.val_samples,
        test,
        best_epoch: run.best_epoch,
        epochs_run: run.epochs.len(),
        val_mae_ft: run.best_val_mae,
        val_rmse_ft: run.best_val_rmse,
        val_variance_scale: run.best_val_var_scale,
        correction_scale: correction_scale.map(|c| c.alpha),
        correction_centre: correction_scale.map(|c| c.centre),
        config_hash: config_hash(config)?,
        git_revision: crate::train::config::git_revision(),
        config,
        range_ft: run
            .train_range_ft
            .filter(|(lo, hi)| *lo > 0.0 && lo <= hi)
            .map(|(min, max)| RangeFt { min, max }),
        span_prior: SpanSummary::new(&config.span_setting()?, span.map(|s| s.prior_m)),
    };
    serde_json::to_string(&t).map_err(|e| Error::Data(e.to_string()))
}

/// What an export records besides the run's own files.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExportRequest<'a> {
    pub name: &'a str,
    pub version: &'a str,
    /// Dataset description for the training summary.
    pub dataset: &'a str,
    pub test: Option<TestMetrics>,
    /// A variance scale refitted by the caller, in place of the run's.
    pub var_scale: Option<f64>,
    /// `export --prior-span-m`: the span (m) a span-prior run's graph
    /// assumes and declares, in place of the one training was given.
    pub prior_span_m: Option<f64>,
    /// The σ of ln span a span-prior run's answers at that prior carry
    /// (`dronedar.span_prior_spread`); 0 when absent.
    pub prior_span_spread: Option<f64>,
    /// The share of an anchored model's image correction to keep and the
    /// centre it is scaled about ([`crate::correction_scale`]); `None` keeps
    /// all of it.
    pub correction_scale: Option<Share>,
    /// The ratio per airframe class fitted on the training split
    /// ([`crate::class_ratio`]), declared for the server
    /// to apply when a detection's class is known; a span-prior run only.
    pub class_ratios: Option<&'a ClassRatios>,
}

/// Exports a finished run's best checkpoint as `out` (ONNX), with the
/// training summary from its `summary.json` in the metadata.
pub fn export_run(
    run_dir: &Path,
    name: &str,
    version: &str,
    dataset: &str,
    test: Option<TestMetrics>,
    var_scale: Option<f64>,
    out: &Path,
) -> Result<ModelContract> {
    let request = ExportRequest {
        name,
        version,
        dataset,
        test,
        var_scale,
        prior_span_m: None,
        prior_span_spread: None,
        correction_scale: None,
        class_ratios: None,
    };
    export_run_with(run_dir, &request, out)
}

/// The span an exported anchored model assumes and declares
/// (`dronedar.span_prior_m`), with the graph's `ln S` set to it for a run
/// trained with a span prior; `None` for a model whose answer is not a
/// span over an angle (the paper head, or box features that are frame
/// fractions, where `S` also holds the lens).
fn declared_span(
    run_dir: &Path,
    config: &TrainConfig,
    set: BoxFeatureSet,
    model: &mut RangeModel,
    (given, given_spread): (Option<f64>, Option<f64>),
) -> Result<Option<SpanPrior>> {
    let run = run_dir.display();
    if given_spread.is_some() && config.span_prior.is_none() {
        return Err(Error::Argument(format!(
            "--prior-span-spread: run {run} was not trained with --span-prior class or sample; \
             a model that learned its span holds its ignorance of size in its own σ"
        )));
    }
    let refuse = |why: String| {
        Err(Error::Argument(format!(
            "--prior-span-m {}: {why}",
            given.unwrap_or_default()
        )))
    };
    if !config.anchored || set != BoxFeatureSet::AngularSize {
        if given.is_some() {
            return refuse(format!(
                "run {run} is not an anchored model on angular_size box features, so its \
                 answer takes no span"
            ));
        }
        return Ok(None);
    }
    if config.span_prior.is_none() {
        let learned = model
            .head
            .anchor
            .as_ref()
            .and_then(|a| super::emit::values(a.log_span.val()).ok())
            .and_then(|v| v.first().copied())
            .map(span_m_of_log);
        let Some(prior_m) = learned else {
            return Err(Error::Checkpoint {
                path: run_dir.join("best.safetensors"),
                reason: "the anchored head has no log_span".into(),
            });
        };
        if given.is_some() {
            return refuse(format!(
                "run {run} learned its span (S = {prior_m:.4} m), which its model declares as \
                 it is; --prior-span-m is for runs trained with --span-prior class or sample"
            ));
        }
        return match check_span(prior_m) {
            Ok(prior_m) => Ok(Some(SpanPrior::new(prior_m))),
            Err(e) => {
                eprintln!(
                    "warning: the model declares no span: its learned S = {prior_m} m is not \
                     one ({e})"
                );
                Ok(None)
            }
        };
    }
    let Some(prior_m) = given.or(config.prior_span_m) else {
        return Err(Error::Argument(format!(
            "--prior-span-m METRES is needed: run {run} was trained with --span-prior {}, so \
             its graph must be given the span it assumes for every target (the server \
             rescales from it to a detection's own or its class's span); give a documented \
             figure for the targets it will see to export (or to train)",
            config.span_prior.name()
        )));
    };
    let prior_m = check_span(prior_m)
        .map_err(|e| Error::Argument(format!("--prior-span-m {prior_m}: {e}")))?;
    let spread = check_spread(given_spread.unwrap_or(0.0))
        .map_err(|e| Error::Argument(format!("--prior-span-spread: {e}")))?;
    model
        .head
        .set_log_span(f64::from(log_span_ft(prior_m)), &device());
    Ok(Some(SpanPrior { prior_m, spread }))
}

/// Refuses `--correction-scale` for a model with no correction to scale
/// (the paper head): said before any evaluation, by the CLI too.
pub fn check_correctable(model: &RangeModel, run_dir: &Path) -> Result<()> {
    if model.head.anchor.is_none() {
        return Err(Error::Argument(format!(
            "--correction-scale: run {} is not an anchored model, whose answer has no \
             correction to scale",
            run_dir.display()
        )));
    }
    Ok(())
}

/// [`export_run`] with every option of the request.
pub fn export_run_with(
    run_dir: &Path,
    request: &ExportRequest<'_>,
    out: &Path,
) -> Result<ModelContract> {
    let ExportRequest {
        name,
        version,
        dataset,
        test,
        var_scale,
        prior_span_m,
        prior_span_spread,
        correction_scale,
        class_ratios,
    } = *request;
    let config = TrainConfig::load(&run_dir.join(CONFIG_FILE))?;
    let run = RunSummary::load(run_dir)?;
    let set = BoxFeatureSet::from_name(&run.box_features).map_err(|e| Error::Checkpoint {
        path: run_dir.join("summary.json"),
        reason: e.to_string(),
    })?;
    let spec = config.model_spec(set.dim());
    let mut model = load_weights(spec, &run_dir.join("best.safetensors"), &device())?;
    // The validation-fitted variance scale ships inside the model, so the
    // server's σ is the calibrated one: `var_scale` (refitted by the
    // caller) if given, else the one training recorded for the best epoch.
    if let Some(scale) = var_scale
        .or(run.best_val_var_scale)
        .filter(|s| s.is_finite() && *s > 0.0)
    {
        model.head = model.head.shift_log_var(scale.ln() as f32);
    }
    if let Some(share) = correction_scale {
        check_correctable(&model, run_dir)?;
        let share = Share::new(share.alpha, share.centre)?;
        model.head =
            model
                .head
                .scale_correction(share.alpha as f32, share.centre as f32, &device());
    }
    let span = declared_span(
        run_dir,
        &config,
        set,
        &mut model,
        (prior_span_m, prior_span_spread),
    )?;
    if class_ratios.is_some_and(|r| !r.is_empty()) && span.is_none() {
        return Err(Error::Argument(format!(
            "class ratios: run {} declares no span prior, and a class ratio rescales an \
             answer proportional to its span",
            run_dir.display()
        )));
    }
    let contract = ModelContract {
        name: name.to_owned(),
        version: version.to_owned(),
        architecture: spec.architecture(),
        input_size: spec.input_size,
        box_features: set,
        output_unit: RangeUnit::Feet,
        training: Some(training_json(
            dataset,
            &config,
            &run,
            test,
            span,
            correction_scale,
        )?),
        span,
        class_ratios: class_ratios.cloned().unwrap_or_default(),
    };
    super::graph::write_onnx(&burn::module::Module::valid(&model), &contract, out)?;
    Ok(contract)
}

#[cfg(test)]
mod tests {
    use dronedar_core::onnx::{ModelProto, inspect};
    use prost::Message;

    use super::*;
    use crate::model::Arch;
    use crate::train::SpanMode;
    use crate::train::checkpoint::save_weights;

    /// A finished run directory of an untrained anchored DroneRanger with
    /// `ln S = ln 1.5` (ft), as `train` leaves one.
    fn run_dir(config: &TrainConfig) -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        let dev = device();
        let spec = config.model_spec(4);
        let mut model = RangeModel::new(spec, &dev).unwrap();
        model.head = model.head.with_prior(0.9, 1.5f64.ln(), &dev);
        save_weights(&model, &dir.path().join("best.safetensors")).unwrap();
        config.save(dir.path()).unwrap();
        let summary = RunSummary {
            run_dir: dir.path().to_owned(),
            architecture: spec.architecture(),
            train_samples: 10,
            val_samples: 2,
            epochs: Vec::new(),
            best_epoch: Some(1),
            best_val_mae: Some(10.0),
            best_val_rmse: Some(12.0),
            best_val_var_scale: None,
            box_features: BoxFeatureSet::AngularSize.name().into(),
            train_range_ft: Some((15.0, 600.0)),
        };
        std::fs::write(
            dir.path().join("summary.json"),
            serde_json::to_string(&summary).unwrap(),
        )
        .unwrap();
        dir
    }

    fn config(mode: SpanMode) -> TrainConfig {
        TrainConfig {
            arch: Arch::Ranger,
            input_size: 64,
            anchored: true,
            span_prior: mode,
            classes: if mode == SpanMode::Class {
                crate::train::span::tests::classes()
            } else {
                Default::default()
            },
            ..TrainConfig::default()
        }
    }

    fn request(prior_span_m: Option<f64>) -> ExportRequest<'static> {
        ExportRequest {
            name: "t",
            version: "1",
            dataset: "synthetic",
            test: None,
            var_scale: None,
            prior_span_m,
            prior_span_spread: None,
            correction_scale: None,
            class_ratios: None,
        }
    }

    /// One scalar initializer of an exported graph.
    fn initializer(path: &Path, name: &str) -> f32 {
        let bytes = std::fs::read(path).unwrap();
        let m = ModelProto::decode(bytes.as_slice()).unwrap();
        let t = m
            .graph
            .unwrap()
            .initializer
            .into_iter()
            .find(|t| t.name == name)
            .unwrap();
        f32::from_le_bytes(t.raw_data[..4].try_into().unwrap())
    }

    #[test]
    fn a_correction_scale_shrinks_the_graphs_bound_and_is_recorded() {
        let run = run_dir(&config(SpanMode::None));
        let whole = run.path().join("whole.onnx");
        export_run_with(run.path(), &request(None), &whole).unwrap();
        let half = run.path().join("half.onnx");
        let scaled = ExportRequest {
            correction_scale: Some(Share {
                alpha: 0.5,
                centre: 0.25,
            }),
            ..request(None)
        };
        export_run_with(run.path(), &scaled, &half).unwrap();
        let b = |p: &Path| initializer(p, "head.anchor.bound");
        assert!(b(&whole) > 0.1);
        assert!((b(&half) - 0.5 * b(&whole)).abs() < 1e-7);
        // Half the centre stays, as a constant beside ln S.
        assert!((initializer(&half, "head.anchor.shift") - 0.125).abs() < 1e-7);
        assert_eq!(exported(&half).2["correction_scale"], 0.5);
        assert_eq!(exported(&half).2["correction_centre"], 0.25);
        assert!(exported(&whole).2.get("correction_scale").is_none());
        for (alpha, centre) in [(1.5, 0.0), (-0.1, 0.0), (f64::NAN, 0.0), (0.5, f64::NAN)] {
            let e = export_run_with(
                run.path(),
                &ExportRequest {
                    correction_scale: Some(Share { alpha, centre }),
                    ..request(None)
                },
                &half,
            )
            .unwrap_err()
            .to_string();
            assert!(e.contains("correction"), "{e}");
        }
        // The paper head has no correction to scale.
        let paper = run_dir(&TrainConfig {
            anchored: false,
            ..config(SpanMode::None)
        });
        let e = export_run_with(paper.path(), &scaled, &paper.path().join("p.onnx"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("not an anchored model"), "{e}");
    }

    /// The graph's `ln S`, the declared span and the training summary.
    fn exported(path: &Path) -> (f32, Option<SpanPrior>, serde_json::Value) {
        let bytes = std::fs::read(path).unwrap();
        let (c, _) = inspect(&bytes).unwrap().contract().unwrap();
        let ls = initializer(path, "head.anchor.log_span");
        let summary = serde_json::from_str(c.training.as_deref().unwrap()).unwrap();
        (ls, c.span, summary)
    }

    #[test]
    fn a_learned_span_is_declared_as_the_graph_holds_it() {
        let run = run_dir(&config(SpanMode::None));
        let out = run.path().join("m.onnx");
        let c = export_run_with(run.path(), &request(None), &out).unwrap();
        let (ls, span, summary) = exported(&out);
        assert!((ls - 1.5f32.ln()).abs() < 1e-7);
        let prior = span.unwrap().prior_m;
        assert_eq!(c.span, span);
        assert!((prior - span_m_of_log(ls)).abs() < 1e-12, "{prior}");
        assert!((prior - 0.4572).abs() < 1e-6, "{prior}");
        assert_eq!(summary["span_prior"]["mode"], "none");
        assert_eq!(summary["span_prior"]["prior_m"], prior);
        // Only a span-prior run's declared span can be chosen.
        let err = export_run_with(run.path(), &request(Some(0.4)), &out)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("--prior-span-m 0.4") && err.contains("learned its span"),
            "{err}"
        );
    }

    #[test]
    fn a_span_prior_run_declares_the_prior_it_is_given_and_its_graph_assumes_it() {
        let run = run_dir(&config(SpanMode::Class));
        let out = run.path().join("m.onnx");
        let err = export_run_with(run.path(), &request(None), &out)
            .unwrap_err()
            .to_string();
        assert!(err.contains("--prior-span-m METRES is needed"), "{err}");
        let err = export_run_with(run.path(), &request(Some(99.0)), &out)
            .unwrap_err()
            .to_string();
        assert!(err.contains("--prior-span-m 99: a span must be"), "{err}");
        export_run_with(run.path(), &request(Some(0.45)), &out).unwrap();
        let (ls, span, summary) = exported(&out);
        assert_eq!(span, Some(SpanPrior::new(0.45)));
        assert!(
            (f64::from(ls) - (0.45 / 0.3048f64).ln()).abs() < 1e-6,
            "{ls}"
        );
        let sp = &summary["span_prior"];
        assert_eq!(
            (sp["mode"].as_str(), sp["prior_m"].as_f64()),
            (Some("class"), Some(0.45))
        );
        assert_eq!(sp["classes"]["small"]["span_m"], 0.3);
        assert_eq!(sp["classes"]["small"]["spread"], 0.1);
        assert_eq!(sp["classes"]["large"]["spread"], 0.0);
        // The prior given to train serves when export gives none.
        let mut with_prior = config(SpanMode::Sample);
        with_prior.prior_span_m = Some(0.6);
        let run = run_dir(&with_prior);
        let out = run.path().join("m.onnx");
        export_run_with(run.path(), &request(None), &out).unwrap();
        let (_, span, summary) = exported(&out);
        assert_eq!(span, Some(SpanPrior::new(0.6)));
        assert!(summary["span_prior"].get("classes").is_none());
    }

    #[test]
    fn a_paper_head_declares_no_span() {
        let run = run_dir(&TrainConfig {
            anchored: false,
            ..config(SpanMode::None)
        });
        let out = run.path().join("m.onnx");
        let c = export_run_with(run.path(), &request(None), &out).unwrap();
        assert_eq!(c.span, None);
        let bytes = std::fs::read(&out).unwrap();
        let (c, _) = inspect(&bytes).unwrap().contract().unwrap();
        assert_eq!(c.span, None);
        let summary: serde_json::Value =
            serde_json::from_str(c.training.as_deref().unwrap()).unwrap();
        assert_eq!(summary["span_prior"]["mode"], "none");
        assert!(summary["span_prior"]["prior_m"].is_null());
    }
}
