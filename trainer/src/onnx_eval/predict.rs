//! One chunk of frames: decoded in parallel, then every row's predictions
//! for one jitter level: the pinhole from the box alone, each model from
//! the crop and features `dronedar-core` cuts at the (jittered) box.

use std::ops::Range;

use dronedar_core::frame::RgbImage;
use dronedar_core::geometry::BoxPx;
use dronedar_core::sample::{CropSource, InputSpec, Preprocessor};
use rayon::prelude::*;

use super::output::Skip;
use super::session::{BatchOutput, OnnxModel};
use crate::dataset::LabelledBox;
use crate::error::{Error, Result};
use crate::frame::{context, decode_frame};
use crate::pinhole::Pinhole;

/// The decoded frames of a chunk and its samples: `(frame, sample)`
/// index pairs, in sample order.
pub(super) struct Chunk {
    frames: Vec<RgbImage>,
    pub(super) jobs: Vec<(usize, usize)>,
}

/// Decodes the frames of `part` in parallel. A frame that cannot be read
/// or decoded is the error, or under `lenient` a [`Skip`] with its samples.
pub(super) fn decode(
    part: &[Range<usize>],
    samples: &[LabelledBox],
    lenient: bool,
    skipped: &mut Vec<Skip>,
) -> Result<Chunk> {
    let decoded: Vec<Result<RgbImage>> = part
        .par_iter()
        .map(|r| decode_frame(&samples[r.start].image))
        .collect();
    let mut chunk = Chunk {
        frames: Vec::new(),
        jobs: Vec::new(),
    };
    for (r, d) in part.iter().zip(decoded) {
        match d {
            Ok(img) => {
                let f = chunk.frames.len();
                chunk.frames.push(img);
                chunk.jobs.extend(r.clone().map(|i| (f, i)));
            }
            Err(e) if lenient => skipped.push(Skip {
                path: samples[r.start].image.clone(),
                line: None,
                reason: format!("cannot decode: {}", root_cause(&e)),
                samples: r.len(),
            }),
            Err(e) => return Err(e),
        }
    }
    Ok(chunk)
}

/// The core's message without the path prefix (the skip names the file).
fn root_cause(e: &Error) -> String {
    match e {
        Error::CoreAt { source, .. } => source.to_string(),
        Error::Io { source, .. } => source.to_string(),
        other => other.to_string(),
    }
}

/// The pinhole's range for sample `s` seen with box `bx`.
pub(super) fn pinhole_ft(
    s: &LabelledBox,
    bx: &BoxPx,
    span_m: f64,
    focal: Option<f64>,
) -> Result<f32> {
    let p = Pinhole {
        mean_span_m: span_m,
        focal_px: focal,
    };
    p.predict_ft(&LabelledBox {
        bbox: *bx,
        ..s.clone()
    })
}

/// `m`'s outputs for the chunk's samples at `boxes` (one per job): crops
/// and features prepared in parallel exactly as the server prepares a
/// detection, then run `batch` rows at a time.
pub(super) fn model(
    m: &mut OnnxModel,
    chunk: &Chunk,
    boxes: &[BoxPx],
    samples: &[LabelledBox],
    focal: &[Option<f64>],
    batch: usize,
) -> Result<BatchOutput> {
    let spec = InputSpec::from(&m.contract);
    let (cl, fl) = (spec.crop_len(), spec.feature_len());
    let n = chunk.jobs.len();
    let mut crops = vec![0f32; n * cl];
    let mut feats = vec![0f32; n * fl];
    crops
        .par_chunks_mut(cl)
        .zip(feats.par_chunks_mut(fl.max(1)))
        .zip(chunk.jobs.par_iter().zip(boxes))
        .try_for_each_init(Preprocessor::new, |pre, ((c, f), (&(fi, i), bx))| {
            let s = &samples[i];
            let view = CropSource::Frame(chunk.frames[fi].view());
            pre.prepare(&spec, view, bx, &context(s, focal[i]), c, f)
                .map_err(|e| Error::core(&s.image, e))
        })?;
    let mut range = Vec::with_capacity(n);
    let mut log_var = m.signature.has_log_var.then(|| Vec::with_capacity(n));
    for start in (0..n).step_by(batch.max(1)) {
        let k = batch.min(n - start);
        let (r, lv) = m.run(
            k,
            &crops[start * cl..(start + k) * cl],
            &feats[start * fl..(start + k) * fl],
        )?;
        range.extend(r);
        if let (Some(all), Some(lv)) = (log_var.as_mut(), lv) {
            all.extend(lv);
        }
    }
    Ok((range, log_var))
}
