//! Stage 3: crop and box features, through `dronedar-core`'s one
//! implementation. Runs on the blocking pool right after decoding, so
//! requests preprocess in parallel and every per-detection error (a box off
//! the frame, a bad crop) is known before anything is queued. It stops at the
//! resized u8 crop: the batcher normalises each queued crop straight into its
//! row of the batch tensor, so a crop is written as f32 exactly once and a
//! waiting crop holds a quarter of the memory.

use std::cell::RefCell;
use std::time::Instant;

use dronedar_core::sample::{CropSource, InputSpec, Preprocessor};

use crate::decode::DecodedRequest;
use crate::proto;
use crate::request::{DetectionIds, RequestMeta, Skip};

/// One model input row before normalisation: `crop` is the resized crop,
/// `S·S·3` RGB bytes (HWC), `features` the box feature vector.
#[derive(Debug, Clone)]
pub struct ModelInput {
    pub crop: Vec<u8>,
    pub features: Vec<f32>,
}

/// What happens to one detection.
#[derive(Debug)]
pub enum Slot {
    Ready(ModelInput),
    Skipped(Skip),
}

/// A request ready to enqueue.
#[derive(Debug)]
pub struct PreparedRequest {
    pub meta: RequestMeta,
    pub ids: Vec<DetectionIds>,
    pub slots: Vec<Slot>,
    pub decode_us: u64,
    pub preprocess_us: u64,
}

thread_local! {
    // One set of resampler buffers per blocking-pool thread.
    static PREPROCESSOR: RefCell<Preprocessor> = RefCell::new(Preprocessor::new());
}

/// Crops and featurises every detection that is still in the running.
pub fn request(decoded: DecodedRequest, spec: &InputSpec) -> PreparedRequest {
    let t = Instant::now();
    let mut ids = Vec::with_capacity(decoded.detections.len());
    let mut slots = Vec::with_capacity(decoded.detections.len());
    PREPROCESSOR.with_borrow_mut(|pre| {
        for d in decoded.detections {
            ids.push(DetectionIds {
                detection_id: d.detection_id,
                track_id: d.track_id,
                span: d.span,
            });
            if let Some(skip) = d.skip {
                slots.push(Slot::Skipped(skip));
                continue;
            }
            let view = match (&d.crop, &decoded.frame) {
                (Some(c), _) => c.view().map(CropSource::PreCut),
                (None, Some(f)) => f.frame_source(&d.bx, decoded.ctx.frame),
                (None, None) => Err(dronedar_core::Error::Decode(
                    "no pixels for this detection".into(),
                )),
            };
            let mut input = ModelInput {
                crop: vec![0; spec.crop_len()],
                features: vec![0.0; spec.feature_len()],
            };
            let result = view.and_then(|source| {
                pre.prepare_u8(
                    spec,
                    source,
                    &d.bx,
                    &decoded.ctx,
                    &mut input.crop,
                    &mut input.features,
                )
            });
            slots.push(match result {
                Ok(()) => Slot::Ready(input),
                Err(e) => Slot::Skipped(Skip {
                    status: match (&e, d.crop.is_some()) {
                        (_, true) => proto::DetectionStatus::InvalidCrop,
                        (dronedar_core::Error::NonFiniteBox { .. }, false) => {
                            proto::DetectionStatus::InvalidBox
                        }
                        _ => proto::DetectionStatus::DegenerateBox,
                    },
                    message: e.to_string(),
                }),
            });
        }
    });
    PreparedRequest {
        meta: decoded.meta,
        ids,
        slots,
        decode_us: decoded.decode_us,
        preprocess_us: t.elapsed().as_micros() as u64,
    }
}
