//! The engine: what exists once the model is loaded and warm, the queue
//! that feeds it (stages 4–5: the batcher task and the model worker
//! threads) and what the server says about it (`GetModelInfo`). Started
//! once by the server, in the background while health says NOT_SERVING;
//! the pipeline reaches the model only through its queue.

use std::sync::Arc;

use dronedar_core::sample::InputSpec;
use tokio::sync::mpsc;

use crate::batcher::{self, Drops, Policy};
use crate::cameras::CameraTable;
use crate::config::Config;
use crate::error::ServerError;
use crate::model::{self, CheckedModel};
use crate::proto;
use crate::queue::Queue;
use crate::response::{ModelIdentity, RangeBounds};
use crate::span::Spans;
use crate::worker;

/// What exists once the model is loaded and warm.
#[derive(Debug)]
pub struct Engine {
    pub queue: Queue,
    pub spec: InputSpec,
    pub identity: ModelIdentity,
    pub info: proto::ModelInfo,
    /// Model answers accepted as ranges.
    pub bounds: RangeBounds,
    /// Which span each answer assumes.
    pub spans: Spans,
}

fn model_info(
    m: &CheckedModel,
    provider: &str,
    max_batch_size: usize,
    cameras: &CameraTable,
    spans: &Spans,
) -> proto::ModelInfo {
    let c = &m.contract;
    let mut info = proto::ModelInfo {
        name: c.name.clone(),
        version: c.version.clone(),
        architecture: c.architecture.clone(),
        input_size: c.input_size,
        box_features: c.box_features.name().into(),
        box_feature_dim: c.box_features.dim() as u32,
        output_unit: c.output_unit.name().into(),
        has_uncertainty: m.signature.has_log_var,
        execution_provider: provider.into(),
        max_batch_size: max_batch_size as u32,
        training_summary: c.training.clone().unwrap_or_default(),
        needs_focal_length: c.box_features.needs_intrinsics(),
        camera_ids: cameras.ids(),
        ..Default::default()
    };
    spans.describe(&mut info);
    info
}

impl Engine {
    /// Loads sessions and starts the batcher and model workers; the handles
    /// are the workers' threads, joined at the end of the drain.
    pub async fn start(
        config: &Config,
        checked: CheckedModel,
        cameras: &CameraTable,
        classes: &dronedar_core::span::ClassTable,
    ) -> Result<(Engine, Vec<std::thread::JoinHandle<()>>), ServerError> {
        let model_cfg = config.model.clone();
        let (loaded, checked) = tokio::task::spawn_blocking(move || {
            model::load(&model_cfg, &checked).map(|l| (l, checked))
        })
        .await
        .map_err(|e| ServerError::Internal(format!("model loading task failed: {e}")))??;
        let spec = InputSpec::from(&checked.contract);
        let (queue, entries) = Queue::new(config.batching.max_in_flight_crops);
        // Capacity 1: one formed batch waits while the model runs.
        let (batch_tx, batch_rx) = mpsc::channel(1);
        let policy = Policy {
            max_batch_size: config.batching.max_batch_size,
            max_queue_delay: config.batching.max_queue_delay(),
            input_size: spec.size,
            feature_len: spec.feature_len(),
        };
        tokio::spawn(batcher::run(
            entries,
            batch_tx,
            policy,
            Arc::new(Drops::default()),
        ));
        let workers = worker::spawn(loaded.backends, batch_rx, policy)?;
        let spans = Spans::new(
            classes.clone(),
            checked.contract.span,
            config.model.prior_span_m,
            config.model.prior_span_spread,
            checked.contract.class_ratios.clone(),
        );
        let unmatched = spans.classes_without_ratio();
        if !unmatched.is_empty() {
            tracing::warn!(
                classes = ?unmatched,
                "the model declares class ratios (dronedar.class_ratios) but none for these \
                 class table names: their answers use its overall geometry"
            );
        }
        let info = model_info(
            &checked,
            loaded.provider,
            config.batching.max_batch_size,
            cameras,
            &spans,
        );
        tracing::info!(
            model = %checked.path.display(),
            name = %info.name,
            version = %info.version,
            provider = loaded.provider,
            instances = config.model.instances,
            "model ready"
        );
        let engine = Engine {
            queue,
            spec,
            identity: ModelIdentity {
                name: info.name.clone(),
                version: info.version.clone(),
            },
            bounds: RangeBounds::new(checked.contract.training_range_ft(), &config.limits),
            info,
            spans,
        };
        Ok((engine, workers))
    }
}
