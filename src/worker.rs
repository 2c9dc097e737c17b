//! Stage 5b: model workers. Each backend instance lives on its own OS
//! thread (inference is blocking, CPU-bound work that must not stall the
//! async runtime) and takes batches from the batcher's channel; results go
//! back through each crop's oneshot.

use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Instant;

use tokio::sync::mpsc;

use crate::backend::Backend;
use crate::batcher::Batch;
use crate::error::ServerError;
use crate::queue::Inference;

/// Starts one thread per backend; they exit when the batch channel closes.
pub fn spawn(
    backends: Vec<Box<dyn Backend>>,
    batches: mpsc::Receiver<Batch>,
) -> Result<Vec<JoinHandle<()>>, ServerError> {
    let shared = Arc::new(Mutex::new(batches));
    backends
        .into_iter()
        .enumerate()
        .map(|(i, backend)| {
            let rx = shared.clone();
            std::thread::Builder::new()
                .name(format!("dronedar-model-{i}"))
                .spawn(move || work(backend, &rx))
                .map_err(|e| ServerError::Internal(format!("spawning model worker: {e}")))
        })
        .collect()
}

fn next(rx: &Mutex<mpsc::Receiver<Batch>>) -> Option<Batch> {
    // A poisoned lock means another worker panicked; keep serving.
    let mut guard = rx.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    guard.blocking_recv()
}

fn work(mut backend: Box<dyn Backend>, rx: &Mutex<mpsc::Receiver<Batch>>) {
    while let Some(batch) = next(rx) {
        run_batch(backend.as_mut(), batch);
    }
}

/// Runs one batch and answers its members.
pub fn run_batch(backend: &mut dyn Backend, batch: Batch) {
    let n = batch.len();
    let started = tokio::time::Instant::now();
    let t = Instant::now();
    let result = backend
        .infer(n, &batch.crops, &batch.features)
        .and_then(|out| {
            let lv_ok = out.log_var.as_ref().is_none_or(|v| v.len() == n);
            if out.range_ft.len() == n && lv_ok {
                Ok(out)
            } else {
                Err(ServerError::Internal(format!(
                    "backend returned {} ranges for a batch of {n}",
                    out.range_ft.len()
                )))
            }
        });
    let inference = t.elapsed();
    metrics::histogram!(crate::metrics::BATCH_SIZE).record(n as f64);
    metrics::histogram!(crate::metrics::INFERENCE_SECONDS).record(inference.as_secs_f64());
    metrics::counter!(crate::metrics::CROPS).increment(n as u64);
    match result {
        Ok(out) => {
            for (i, m) in batch.members.into_iter().enumerate() {
                let queue = started.saturating_duration_since(m.enqueued);
                metrics::histogram!(crate::metrics::QUEUE_SECONDS).record(queue.as_secs_f64());
                let _ = m.reply.send(Ok(Inference {
                    range_ft: out.range_ft[i],
                    log_var: out.log_var.as_ref().map(|v| v[i]),
                    queue_us: queue.as_micros() as u64,
                    inference_us: inference.as_micros() as u64,
                    batch_id: batch.id,
                    batch_size: n,
                }));
            }
        }
        Err(e) => {
            tracing::error!(error = %e, batch = batch.id, "inference failed");
            for m in batch.members {
                let _ = m
                    .reply
                    .send(Err(ServerError::Internal(format!("inference failed: {e}"))));
            }
        }
    }
}
