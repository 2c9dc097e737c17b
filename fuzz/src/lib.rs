//! Shared by the fuzz targets: the server's request path up to the model
//! (validate → decode → crop and features), on a small model spec so each
//! input runs fast. Everything a client can send must come out as a typed
//! error or a prepared request, never a panic.

use dronedar_core::features::BoxFeatureSet;
use dronedar_core::sample::InputSpec;
use dronedar_server::proto::EstimateRequest;
use dronedar_core::span::{ClassRatios, ClassTable, SpanPrior};
use dronedar_server::{CameraTable, Limits, Slot, Spans, prepare_offline};

pub const SPEC: InputSpec = InputSpec {
    size: 32,
    box_features: BoxFeatureSet::WhAreaAspect,
};

/// The server's limits, with the pixel budget cut so the fuzzer is not
/// slowed by legitimately huge frames (the limit logic is the same).
pub fn limits() -> Limits {
    Limits {
        max_pixels: 1 << 22,
        ..Limits::default()
    }
}

/// Runs one request through every pre-model stage.
pub fn run(req: EstimateRequest) {
    let limits = limits();
    let cancel = dronedar_core::cancel::Cancel::default();
    // A model that takes a span, so span_m and class_id are chosen too.
    let spans = Spans::new(
        ClassTable::default(),
        Some(SpanPrior {
            prior_m: 0.45,
            spread: 0.3,
        }),
        None,
        None,
        ClassRatios::default(),
    );
    let cameras = CameraTable::default();
    let Ok(prepared) = prepare_offline(req, &limits, &cameras, &spans, &SPEC, &cancel) else {
        return;
    };
    for slot in &prepared.slots {
        if let Slot::Ready(s) = slot {
            assert_eq!(s.crop.len(), SPEC.crop_len());
            assert!(s.features.iter().all(|v| v.is_finite()));
        }
    }
}
