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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::BatchOutput;
    use crate::batcher::Member;
    use tokio::sync::oneshot;

    /// range = 1000 · first feature; fails on request.
    struct Fake {
        fail: bool,
        short: bool,
    }

    impl Backend for Fake {
        fn infer(
            &mut self,
            n: usize,
            _crops: &[f32],
            features: &[f32],
        ) -> Result<BatchOutput, ServerError> {
            if self.fail {
                return Err(ServerError::Runtime("boom".into()));
            }
            let k = if self.short { n - 1 } else { n };
            Ok(BatchOutput {
                range_ft: features.iter().take(k).map(|f| f * 1000.0).collect(),
                log_var: None,
            })
        }
    }

    fn batch(
        n: usize,
    ) -> (
        Batch,
        Vec<oneshot::Receiver<Result<Inference, ServerError>>>,
    ) {
        let mut members = Vec::new();
        let mut rxs = Vec::new();
        for _ in 0..n {
            let (tx, rx) = oneshot::channel();
            members.push(Member {
                reply: tx,
                enqueued: tokio::time::Instant::now(),
            });
            rxs.push(rx);
        }
        let b = Batch {
            id: 9,
            members,
            crops: vec![0.0; n],
            features: (0..n).map(|i| i as f32).collect(),
        };
        (b, rxs)
    }

    #[test]
    fn results_go_back_to_their_own_callers() {
        let (b, rxs) = batch(3);
        run_batch(
            &mut Fake {
                fail: false,
                short: false,
            },
            b,
        );
        for (i, mut rx) in rxs.into_iter().enumerate() {
            let inf = rx.try_recv().unwrap().unwrap();
            assert_eq!(inf.range_ft, i as f32 * 1000.0);
            assert_eq!((inf.batch_id, inf.batch_size), (9, 3));
        }
    }

    #[test]
    fn backend_failures_and_short_outputs_are_errors_not_panics() {
        for fake in [
            Fake {
                fail: true,
                short: false,
            },
            Fake {
                fail: false,
                short: true,
            },
        ] {
            let mut fake = fake;
            let (b, rxs) = batch(2);
            run_batch(&mut fake, b);
            for mut rx in rxs {
                assert!(matches!(
                    rx.try_recv().unwrap(),
                    Err(ServerError::Internal(_))
                ));
            }
        }
    }
}
