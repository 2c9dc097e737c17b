//! Evaluation of exported ONNX models, as the server would run them: frames
//! decoded, cropped, resized and normalised by `dronedar-core`, box
//! features from each model's own contract, batches through onnxruntime.
//! Nothing here touches burn or the crop cache, so what it measures is the
//! shipped file, not the checkpoint it came from. The pinhole baseline is
//! scored on the same samples and the same (optionally jittered) boxes.

mod noise;
mod output;
mod predict;
mod report;
mod session;
mod span;

use std::collections::HashSet;
use std::path::PathBuf;

use dronedar_core::geometry::BoxPx;
use dronedar_core::span::ClassTable;
use indicatif::ProgressBar;

use crate::dataset::{Dataset, LabelledBox, Split};
use crate::error::{Error, Result};
use crate::eval::Predictions;
use crate::frame::frames_of;
use crate::pinhole::PinholeOptions;
use crate::train::SpanMode;

pub use noise::{BoxJitter, MAX_BOX_NOISE, check_level};
pub use output::{EvalOutput, Level, ModelInfo, Skip, SpanReport};
pub use report::{EvalReport, ReportFiles, box_noise_csv, box_noise_markdown, write_eval_report};
pub use session::{BatchOutput, OnnxModel, check, environment};

/// Crops per onnxruntime run: big enough to amortise a run's overhead,
/// small enough that a 2048² model's batch stays in the hundreds of MB.
pub const DEFAULT_BATCH: usize = 16;

/// How to evaluate.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalOptions {
    pub split: Split,
    /// Skip (and report) frames that cannot be decoded instead of failing.
    /// Malformed label and metadata lines are the reader's business: read
    /// the dataset with `ReadOptions::lenient` to skip those.
    pub lenient: bool,
    /// Score the pinhole baseline too.
    pub pinhole: bool,
    /// The pinhole's drone span; default: mean `span_m` of the train split.
    pub span_m: Option<f64>,
    /// Focal length for samples without `focal_px` metadata...
    pub focal_px: Option<f64>,
    /// ...or the horizontal field of view to derive it from the frame width.
    pub hfov_deg: Option<f64>,
    /// Box jitter levels (fractions of box size); at least one.
    pub box_noise: Vec<f64>,
    pub seed: u64,
    pub batch_size: usize,
    /// The span each sample is answered with (`--span`): each model's own
    /// prior (`none`), the sample's class's (`class`) or its true one
    /// (`sample`); see `span`.
    pub span: SpanMode,
    /// `--class-table`: the file and its checked table, for `class`.
    pub class_table: Option<(PathBuf, ClassTable)>,
}

impl EvalOptions {
    /// The pinhole's flags, checked and applied as `pinhole` and `compare`
    /// do.
    pub fn pinhole_options(&self) -> PinholeOptions {
        PinholeOptions {
            span_m: self.span_m,
            focal_px: self.focal_px,
            hfov_deg: self.hfov_deg,
        }
    }
}

impl Default for EvalOptions {
    fn default() -> Self {
        Self {
            split: Split::Test,
            lenient: false,
            pinhole: true,
            span_m: None,
            focal_px: None,
            hfov_deg: None,
            box_noise: vec![0.0],
            seed: 0,
            batch_size: DEFAULT_BATCH,
            span: SpanMode::None,
            class_table: None,
        }
    }
}

/// Table labels: each model's file stem, made unique with ` (2)`, ` (3)`…
/// so rows (and so file names) never collide, also not with `pinhole`.
pub fn labels(models: &[OnnxModel], pinhole: bool) -> Vec<String> {
    let mut used: HashSet<String> = HashSet::new();
    if pinhole {
        used.insert("pinhole".into());
    }
    models
        .iter()
        .map(|m| {
            let base = m.path.file_stem().map_or_else(
                || m.contract.name.clone(),
                |s| s.to_string_lossy().into_owned(),
            );
            let mut label = base.clone();
            let mut k = 2;
            while !used.insert(label.clone()) {
                label = format!("{base} ({k})");
                k += 1;
            }
            label
        })
        .collect()
}

/// Frames (distinct images) among `samples`, for progress bars.
pub fn frame_count(samples: &[LabelledBox]) -> usize {
    let refs: Vec<&LabelledBox> = samples.iter().collect();
    frames_of(&refs).len()
}

/// Predictions being collected for one row at one level.
struct Row {
    pred: Vec<f32>,
    log_var: Option<Vec<f32>>,
}

/// Focal length per sample (metadata first, then the flags, as the pinhole
/// command does) and the pinhole's span; refuses what would fail later for
/// want of either, before any frame is decoded.
fn prerequisites(
    models: &[OnnxModel],
    ds: &Dataset,
    samples: &[LabelledBox],
    opts: &EvalOptions,
) -> Result<(Vec<Option<f64>>, Option<f64>)> {
    let po = opts.pinhole_options();
    po.check()?;
    let focal: Vec<Option<f64>> = samples
        .iter()
        .map(|s| s.focal_px.or_else(|| po.fallback_focal_px(s.frame.width)))
        .collect();
    let no_focal = || samples.iter().zip(&focal).find(|(_, f)| f.is_none());
    let span_m = if opts.pinhole {
        let train = ds
            .split(Split::Train)
            .map(|s| &s.samples[..])
            .unwrap_or_default();
        // The shared message, and the way out that only `eval` has.
        let span = po.span_of(&ds.root, train).map_err(|e| match e {
            Error::Argument(m) => Error::Argument(format!("{m}, or --no-pinhole")),
            e => e,
        })?;
        if let Some((s, _)) = no_focal() {
            return Err(Error::Argument(format!(
                "{}: no focal_px in metadata for the pinhole row; pass --focal-px or \
                 --hfov-deg (or --no-pinhole)",
                s.image.display()
            )));
        }
        Some(span)
    } else {
        None
    };
    for m in models {
        let set = m.contract.box_features;
        if set.needs_intrinsics()
            && let Some((s, _)) = no_focal()
        {
            return Err(Error::Argument(format!(
                "{}: its {} box features need a focal length, and {} has no focal_px \
                 in metadata; pass --focal-px or --hfov-deg",
                m.path.display(),
                set.name(),
                s.image.display()
            )));
        }
    }
    Ok((focal, span_m))
}

/// Evaluates `models` (and the pinhole, per `opts`) on `opts.split` of `ds`.
/// Everything that can be checked without decoding a frame (split, span,
/// focal lengths) is checked before the first frame is read.
pub fn evaluate(
    models: &mut [OnnxModel],
    ds: &Dataset,
    opts: &EvalOptions,
    progress: Option<&ProgressBar>,
) -> Result<EvalOutput> {
    for &f in &opts.box_noise {
        check_level(f)?;
    }
    if opts.box_noise.is_empty() || opts.batch_size == 0 {
        return Err(Error::Argument(
            "need at least one --box-noise level and a batch size ≥ 1".into(),
        ));
    }
    if models.is_empty() && !opts.pinhole {
        return Err(Error::Argument(
            "nothing to evaluate: give a --model or drop --no-pinhole".into(),
        ));
    }
    let root = ds.root.display();
    let data = ds
        .split(opts.split)
        .ok_or_else(|| Error::Argument(format!("{root}: no {} split", opts.split.name())))?;
    let samples = &data.samples;
    if samples.is_empty() {
        return Err(Error::Data(format!(
            "{root}: the {} split has no usable sample",
            opts.split.name()
        )));
    }
    let (focal, span_m) = prerequisites(models, ds, samples, opts)?;
    let spans = span::sample_spans(samples, opts.span, opts.class_table.as_ref())?;
    let classes = span::known_classes(samples, opts.class_table.as_ref());
    let jitter = BoxJitter::new(samples.len(), opts.seed);
    let refs: Vec<&LabelledBox> = samples.iter().collect();
    let frames = frames_of(&refs);
    let new_rows = || -> Vec<Row> {
        let pinhole_row = span_m.map(|_| Row {
            pred: Vec::new(),
            log_var: None,
        });
        pinhole_row
            .into_iter()
            .chain(models.iter().map(|m| Row {
                pred: Vec::new(),
                log_var: m.signature.has_log_var.then(Vec::new),
            }))
            .collect()
    };
    let mut rows: Vec<Vec<Row>> = opts.box_noise.iter().map(|_| new_rows()).collect();
    let mut kept: Vec<usize> = Vec::with_capacity(samples.len());
    let mut skipped: Vec<Skip> = data
        .skipped_lines
        .iter()
        .map(|l| Skip {
            path: l.path.clone(),
            line: Some(l.line),
            reason: format!("malformed line: {}", l.reason),
            samples: 0,
        })
        .collect();
    // A few frames per thread at a time: enough to keep every core busy,
    // few enough that a chunk of 4K frames stays well under a gigabyte.
    let chunk = (2 * rayon::current_num_threads()).clamp(8, 64);
    for part in frames.chunks(chunk) {
        let batch = predict::decode(part, samples, opts.lenient, &mut skipped)?;
        for (level, level_rows) in opts.box_noise.iter().zip(&mut rows) {
            let boxes: Vec<BoxPx> = batch
                .jobs
                .iter()
                .map(|&(_, i)| jitter.apply(i, &samples[i].bbox, samples[i].frame, *level))
                .collect();
            let mut row_iter = level_rows.iter_mut();
            if let Some(span) = span_m
                && let Some(row) = row_iter.next()
            {
                for (&(_, i), bx) in batch.jobs.iter().zip(&boxes) {
                    // Told the same span as the models are, where there is one.
                    let span = span::used(&spans, i).map_or(span, |u| u.span_m);
                    row.pred
                        .push(predict::pinhole_ft(&samples[i], bx, span, focal[i])?);
                }
            }
            for (m, row) in models.iter_mut().zip(row_iter) {
                let (mut range, mut log_var) =
                    predict::model(m, &batch, &boxes, samples, &focal, opts.batch_size)?;
                span::rescale_outputs(
                    m.contract.span,
                    &m.contract.class_ratios,
                    &spans,
                    &classes,
                    batch.jobs.iter().map(|&(_, i)| i),
                    &mut range,
                    log_var.as_deref_mut(),
                );
                row.pred.extend(range);
                if let (Some(all), Some(lv)) = (row.log_var.as_mut(), log_var) {
                    all.extend(lv);
                }
            }
        }
        kept.extend(batch.jobs.iter().map(|&(_, i)| i));
        if let Some(p) = progress {
            p.inc(part.len() as u64);
        }
    }
    let model_labels = labels(models, span_m.is_some());
    let unchanged = models
        .iter()
        .zip(&model_labels)
        .filter(|(m, _)| m.contract.span.is_none())
        .map(|(_, l)| l.clone())
        .collect();
    let span_report = span::report(
        opts.span,
        opts.class_table.as_ref(),
        &spans,
        &kept,
        unchanged,
    );
    let infos = models
        .iter()
        .zip(&model_labels)
        .map(|(m, label)| ModelInfo::of(m, label))
        .collect();
    let names: Vec<String> = span_m
        .map(|_| "pinhole".to_owned())
        .into_iter()
        .chain(model_labels)
        .collect();
    let truth: Vec<f32> = kept.iter().map(|&i| samples[i].range_ft).collect();
    let levels = opts
        .box_noise
        .iter()
        .zip(rows)
        .map(|(&box_noise, level_rows)| Level {
            box_noise,
            predictions: names
                .iter()
                .zip(level_rows)
                .map(|(label, r)| Predictions {
                    label: label.clone(),
                    truth_ft: truth.clone(),
                    pred_ft: r.pred,
                    log_var: r.log_var,
                    var_scale: None,
                })
                .collect(),
        })
        .collect();
    Ok(EvalOutput {
        root: ds.root.clone(),
        split: opts.split,
        seed: opts.seed,
        models: infos,
        samples: kept.iter().map(|&i| samples[i].clone()).collect(),
        frames: frames.len(),
        skipped,
        drops: data.drops.clone(),
        span_m,
        span: span_report,
        levels,
    })
}
