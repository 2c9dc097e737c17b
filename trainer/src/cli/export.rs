//! `export`: a finished run's best checkpoint as the ONNX file the server
//! loads.

use std::path::{Path, PathBuf};

use clap::Args;
use dronedar_core::span::ClassRatios;
use dronedar_trainer::cache::CropCache;
use dronedar_trainer::dataset::Split;
use dronedar_trainer::export::{ExportRequest, TestMetrics};
use dronedar_trainer::train::provenance::{self, OtherCache};
use dronedar_trainer::train::{
    CacheSource, SampleSource, Spanned, Subset, TrainConfig, checkpoint,
};
use dronedar_trainer::{Error, Result};
use dronedar_trainer::{calibration, class_ratio, correction_scale, scoring};

#[derive(Args)]
pub(crate) struct ExportArgs {
    /// A finished run directory.
    #[arg(long)]
    run: PathBuf,
    /// Output ONNX file.
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value = "dronedar")]
    name: String,
    #[arg(long, default_value = "0.1.0")]
    version: String,
    /// Dataset description stored in the model's training summary.
    #[arg(long, default_value = "synthetic")]
    dataset: String,
    /// The run's crop cache: evaluate on its test split and record the
    /// test MAE/RMSE in the model's training summary; for uncertainty
    /// models, also refit the σ scale on its validation split.
    #[arg(long)]
    cache: Option<PathBuf>,
    /// Accept a --cache that is not the one the run was trained on (another
    /// dataset's, or a re-prepared one whose samples changed); said loudly.
    #[arg(long, requires = "cache")]
    other_cache: bool,
    /// For a run trained with --span-prior class or sample: the span in
    /// metres its graph assumes for every target and declares
    /// (`dronedar.span_prior_m`), a documented figure for the targets it
    /// will see; the server rescales from it to a detection's own or its
    /// class's span. Default: the one given to train.
    #[arg(long)]
    prior_span_m: Option<f64>,
    /// For a run trained with --span-prior class or sample: the σ of ln
    /// span an answer at that prior carries (`dronedar.span_prior_spread`),
    /// which the server adds to its variance. Default, with --cache: the
    /// rms of ln(S/prior) over the run's training samples (class spreads
    /// included); without --cache, 0.
    #[arg(long)]
    prior_span_spread: Option<f64>,
    /// For an anchored run, with --cache: the share of its image correction
    /// to keep about the correction's centre on the cache's training split
    /// (its mean ln(truth/prior)), from 0 (that split's least-squares
    /// pinhole) to 1 (the model as trained, the default), or `fit`: the
    /// share that minimises the MAE of --cache's validation split (give the
    /// cache a shifted validation split, as scripts/span-model.sh does, so
    /// that what is kept is what transfers). Folded into the graph;
    /// recorded in the training summary.
    #[arg(long, value_parser = parse_correction_scale)]
    correction_scale: Option<CorrectionScale>,
    /// With --correction-scale, for a run trained with --span-prior: fit
    /// one ratio per airframe class on the cache's training split (each
    /// class's mean ln(truth/prior) over the overall one) and declare them
    /// (`dronedar.class_ratios`); the server applies a class's ratio when a
    /// detection's class_id names it in its class table. The share of the
    /// correction is then fitted, and the test figures taken, with each
    /// sample's class known. The ratios are fitted against the answer
    /// without its correction, so what the correction learnt of a class's
    /// shape would count twice at a share given by hand: use `fit`.
    #[arg(long, requires = "correction_scale")]
    class_ratios: bool,
}

/// `--correction-scale`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum CorrectionScale {
    Fit,
    Given(f64),
}

fn parse_correction_scale(s: &str) -> std::result::Result<CorrectionScale, String> {
    if s == "fit" {
        return Ok(CorrectionScale::Fit);
    }
    let v: f64 = s
        .parse()
        .map_err(|_| format!("{s:?}: a number from 0 to 1, or `fit`"))?;
    correction_scale::check(v)
        .map(CorrectionScale::Given)
        .map_err(|e| e.to_string())
}

#[derive(Args)]
pub(crate) struct DeclareSpanArgs {
    /// An anchored model exported by this project (angular_size box
    /// features), e.g. models/dronedar-anchored-2.1.0.onnx.
    #[arg(long)]
    model: PathBuf,
    /// Where to write the copy that declares its span (not --model itself).
    #[arg(long)]
    out: PathBuf,
}

/// What `--cache` gives the export: test figures for the metadata and,
/// for an uncertainty model, the variance scale refitted on the validation
/// split with the current [`calibration::variance_scale`] (a run trained
/// before that estimator changed recorded another).
struct CacheFigures {
    test: TestMetrics,
    var_scale: Option<(f64, usize)>,
    /// For a span-prior run: the rms of ln(S/prior) over its training
    /// samples, that capped to the contract's bound, and their count.
    prior_spread: Option<(f64, f64, usize)>,
    /// `--correction-scale`: the share kept and its centre.
    share: Option<correction_scale::Share>,
    /// `--correction-scale fit`: what the validation split chose.
    correction: Option<correction_scale::Fit>,
    /// `--class-ratios`: the ratios and each class's fit.
    class_ratios: Option<(ClassRatios, Vec<class_ratio::ClassFit>)>,
}

/// Each sample's class, in the source's order.
fn classes_of(source: &dyn SampleSource) -> Vec<Option<String>> {
    (0..source.len()).map(|i| source.class(i)).collect()
}

/// Full-split test figures of a run's best checkpoint, for the metadata.
fn cache_figures(
    run: &Path,
    config: &TrainConfig,
    cache: &Path,
    other_cache: bool,
    prior_m: Option<f64>,
    scale: Option<CorrectionScale>,
    with_class_ratios: bool,
) -> Result<CacheFigures> {
    let cache = CropCache::open(cache)?;
    let policy = if other_cache {
        OtherCache::Allow
    } else {
        OtherCache::Refuse {
            hint: "its test figures would be recorded as the model's: give the run's cache, \
                   or --other-cache to evaluate on this one anyway",
        }
    };
    provenance::check_run_cache(run, &cache.identity(), policy, "export --cache")?;
    if cache.input_size() != config.input_size {
        return Err(Error::Argument(format!(
            "--cache holds {}² crops but the run was trained at {}²",
            cache.input_size(),
            config.input_size
        )));
    }
    let all = CacheSource { cache: &cache };
    let test = Subset {
        source: &all,
        indices: cache.indices(Split::Test),
    };
    // A span-prior run is scored as training scored it: each sample
    // anchored on its class's (or its own) span, as the server answers a
    // detection whose class it knows.
    let test = Spanned::new(&config.span_setting()?, &test, "test")?;
    let spec = config.model_spec(cache.feature_dim());
    let dev = dronedar_trainer::model::device();
    let mut model = checkpoint::load_weights(spec, &run.join("best.safetensors"), &dev)?;
    let val = Subset {
        source: &all,
        indices: cache.indices(Split::Val),
    };
    let val = Spanned::new(&config.span_setting()?, &val, "validation")?;
    let mut ratios: Option<(ClassRatios, Vec<class_ratio::ClassFit>)> = None;
    // Validation answers as the server gives them: with each sample's
    // class ratio once there are ratios.
    let predict_val = |m: &dronedar_trainer::model::RangeModel, ratios: Option<&ClassRatios>| {
        let mut p = dronedar_trainer::eval::predict_split("val", m, &val, config.batch_size)?;
        if let Some(r) = ratios {
            class_ratio::apply(
                r,
                &classes_of(&val),
                &mut p.pred_ft,
                p.log_var.as_deref_mut(),
            );
        }
        Ok::<_, Error>(p)
    };
    // The correction's share is settled first: the test figures and the σ
    // scale are those of the model that ships.
    let mut correction = None;
    let mut share = None;
    if let Some(scale) = scale {
        dronedar_trainer::export::summary::check_correctable(&model, run)?;
        if with_class_ratios && config.span_prior.is_none() {
            return Err(Error::Argument(format!(
                "--class-ratios: run {} was trained with one span for all (no --span-prior), so \
                 its answer is not proportional to a class's span",
                run.display()
            )));
        }
        let mut raw = model.clone();
        raw.head = raw.head.scale_correction(0.0, 0.0, &dev);
        let train = Subset {
            source: &all,
            indices: cache.indices(Split::Train),
        };
        let train = Spanned::new(&config.span_setting()?, &train, "training")?;
        let on_train =
            dronedar_trainer::eval::predict_split("train", &raw, &train, config.batch_size)?;
        let centre =
            correction_scale::centre(&on_train.truth_ft, &on_train.pred_ft)?.ok_or_else(|| {
                Error::Argument(
                    "--correction-scale: the cache has no training samples to centre the \
                     correction on"
                        .into(),
                )
            })?;
        if with_class_ratios {
            let fitted = class_ratio::fit(
                &on_train.truth_ft,
                &on_train.pred_ft,
                &classes_of(&train),
                centre,
            )?;
            if fitted.0.is_empty() {
                return Err(Error::Argument(format!(
                    "--class-ratios: no class has {} training samples with an airframe_class",
                    class_ratio::MIN_CLASS_SAMPLES
                )));
            }
            ratios = Some(fitted);
        }
        let class_ratios = ratios.as_ref().map(|(r, _)| r);
        let alpha = match scale {
            CorrectionScale::Given(alpha) => alpha,
            CorrectionScale::Fit => {
                let full = predict_val(&model, class_ratios)?;
                let prior = predict_val(&raw, class_ratios)?;
                let fit = correction_scale::fit(
                    &full.truth_ft,
                    &full.pred_ft,
                    &prior.pred_ft,
                    full.log_var.as_deref(),
                    centre,
                )?
                .ok_or_else(|| {
                    Error::Argument(
                        "--correction-scale fit: the cache has no validation samples to fit it \
                         on"
                        .into(),
                    )
                })?;
                correction = Some(fit);
                fit.alpha
            }
        };
        let s = correction_scale::Share::new(alpha, centre)?;
        model.head = model
            .head
            .scale_correction(s.alpha as f32, s.centre as f32, &dev);
        share = Some(s);
    }
    let mut p = dronedar_trainer::eval::predict_split("test", &model, &test, config.batch_size)?;
    if let Some((r, _)) = &ratios {
        class_ratio::apply(
            r,
            &classes_of(&test),
            &mut p.pred_ft,
            p.log_var.as_deref_mut(),
        );
    }
    let full = p.regimes()?.into_iter().next();
    let test = match full {
        Some(scoring::RegimeMetrics {
            count,
            mae_ft: Some(mae_ft),
            rmse_ft: Some(rmse_ft),
            ..
        }) => TestMetrics {
            samples: count,
            mae_ft,
            rmse_ft,
        },
        _ => return Err(Error::Argument("the cache has no test samples".into())),
    };
    let var_scale = match (&correction, model.head.log_var.is_some()) {
        (Some(fit), _) => fit.var_scale.map(|s| (s, fit.samples)),
        (None, true) => {
            let v = predict_val(&model, ratios.as_ref().map(|(r, _)| r))?;
            match &v.log_var {
                Some(lv) => calibration::variance_scale(&v.truth_ft, &v.pred_ft, lv)?
                    .map(|s| (s, v.truth_ft.len())),
                None => None,
            }
        }
        (None, false) => None,
    };
    let prior_spread = match prior_m {
        Some(m) if !config.span_prior.is_none() => {
            let train = Subset {
                source: &all,
                indices: cache.indices(Split::Train),
            };
            dronedar_trainer::train::span::prior_spread(&config.span_setting()?, &train, m)?
                .map(|(rms, capped)| (rms, capped, train.indices.len()))
        }
        _ => None,
    };
    Ok(CacheFigures {
        test,
        var_scale,
        prior_spread,
        share,
        correction,
        class_ratios: ratios,
    })
}

pub(crate) fn run(a: &ExportArgs) -> Result<()> {
    if let (Some(scale), None) = (a.correction_scale, &a.cache) {
        let (what, fitted) = match scale {
            CorrectionScale::Fit => ("fit".to_owned(), ", and fitted on its validation split"),
            CorrectionScale::Given(x) => (x.to_string(), ""),
        };
        return Err(Error::Argument(format!(
            "--correction-scale {what} needs --cache: the correction is scaled about its \
             centre on the cache's training split{fitted}"
        )));
    }
    // An unfinished run (one stopped in epoch 1 has no best checkpoint
    // yet) is explained before --cache would look for its best.safetensors.
    dronedar_trainer::train::RunSummary::load(&a.run)?;
    // Before the test-split evaluation, which can take minutes.
    if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    let config = TrainConfig::load(&a.run.join("config.toml"))?;
    let prior_m = a.prior_span_m.or(config.prior_span_m);
    let figures = a
        .cache
        .as_deref()
        .map(|c| {
            cache_figures(
                &a.run,
                &config,
                c,
                a.other_cache,
                prior_m,
                a.correction_scale,
                a.class_ratios,
            )
        })
        .transpose()?;
    let computed = figures.as_ref().and_then(|f| f.prior_spread);
    let request = ExportRequest {
        name: &a.name,
        version: &a.version,
        dataset: &a.dataset,
        test: figures.as_ref().map(|f| f.test),
        var_scale: figures.as_ref().and_then(|f| f.var_scale.map(|(s, _)| s)),
        prior_span_m: a.prior_span_m,
        prior_span_spread: a
            .prior_span_spread
            .or(computed.map(|(_, capped, _)| capped)),
        correction_scale: figures.as_ref().and_then(|f| f.share),
        class_ratios: figures
            .as_ref()
            .and_then(|f| f.class_ratios.as_ref().map(|(r, _)| r)),
    };
    let c = dronedar_trainer::export::export_run_with(&a.run, &request, &a.out)?;
    // Said once the model is written: a closed stdout ends the process at
    // its first print.
    if let Some(f) = &figures {
        let t = f.test;
        outln!(
            "test split: {} samples, MAE {:.2} ft, RMSE {:.2} ft",
            t.samples,
            t.mae_ft,
            t.rmse_ft
        );
        if let Some(c) = &f.correction {
            outln!(
                "correction scale fitted on the validation split ({} samples): keeps {:.2} of \
                 the image correction about its centre ×{:.4} (MAE {:.2} ft; {:.2} with all of \
                 it, {:.2} with none but the centre)",
                c.samples,
                c.alpha,
                c.centre.exp(),
                c.mae_ft,
                c.mae_full_ft,
                c.mae_prior_ft
            );
        } else if let Some(s) = &f.share {
            outln!(
                "correction scale {:.2} about its centre ×{:.4} on the training split",
                s.alpha,
                s.centre.exp()
            );
        }
        if let Some((_, fits)) = &f.class_ratios {
            let each: Vec<String> = fits
                .iter()
                .map(|c| match c.ratio {
                    Some(r) => format!("{} ×{r:.4} ({})", c.name, c.samples),
                    None => format!("{} none ({}, too few)", c.name, c.samples),
                })
                .collect();
            outln!(
                "class ratios fitted on the training split (validation and test answered with \
                 each sample's class known): {}",
                each.join(", ")
            );
        }
        if let Some((s, n)) = f.var_scale {
            outln!(
                "σ scale refitted on the validation split ({n} samples, 68.3 % within ±1σ): \
                 variance × {s:.4}"
            );
        }
    }
    if let (Some((rms, capped, n)), None) = (computed, a.prior_span_spread) {
        outln!(
            "prior spread: rms ln(S/prior) over {n} training samples {rms:.4}, declared {capped:.4}"
        );
    }
    outln!(
        "wrote {} ({} {}, {}², {}{})",
        a.out.display(),
        c.name,
        c.version,
        c.input_size,
        c.architecture,
        c.span.map_or_else(String::new, |s| format!(
            "; span prior {} m (spread {}), answers proportional to it",
            s.prior_m, s.spread
        ))
    );
    Ok(())
}

/// `declare-span`: a copy of an exported anchored model whose metadata
/// declares the span its graph assumes.
pub(crate) fn declare_span(a: &DeclareSpanArgs) -> Result<()> {
    let same = match (a.model.canonicalize(), a.out.canonicalize()) {
        (Ok(m), Ok(o)) => m == o,
        _ => a.model == a.out,
    };
    if same {
        return Err(Error::Argument(format!(
            "--out {}: is --model itself; write the copy elsewhere (the original is kept)",
            a.out.display()
        )));
    }
    let bytes = std::fs::read(&a.model).map_err(|e| Error::io(&a.model, e))?;
    let d = dronedar_trainer::export::declare_span(&bytes).map_err(|reason| Error::Model {
        path: a.model.clone(),
        reason,
    })?;
    if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    std::fs::write(&a.out, &d.bytes).map_err(|e| Error::io(&a.out, e))?;
    if let Some(p) = d.previous.filter(|p| *p != d.span) {
        outln!(
            "{} declared dronedar.span_prior_m = {}, which its graph does not assume; replaced",
            a.model.display(),
            p.prior_m
        );
    }
    outln!(
        "wrote {}: dronedar.span = proportional, dronedar.span_prior_m = {} (exp(head.anchor.log_span) \
         = {:.6} ft); graph and weights unchanged",
        a.out.display(),
        d.span.prior_m,
        f64::from(d.log_span).exp()
    );
    Ok(())
}
