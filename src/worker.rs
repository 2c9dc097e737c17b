//! Stage 5b: model workers. Each backend instance lives on its own OS
//! thread (inference is blocking, CPU-bound work that must not stall the
//! async runtime) and takes batches from the batcher's channel, assembles
//! each into input tensors it keeps from batch to batch, and runs it;
//! results go back through each crop's oneshot.

use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Instant;

use tokio::sync::mpsc;

use crate::backend::Backend;
use crate::backend::Inference;
use crate::batcher::{Batch, Policy, Tensors};
use crate::error::ServerError;

/// Starts one thread per backend; they exit when the batch channel closes.
pub fn spawn(
    backends: Vec<Box<dyn Backend>>,
    batches: mpsc::Receiver<Batch>,
    policy: Policy,
) -> Result<Vec<JoinHandle<()>>, ServerError> {
    let shared = Arc::new(Mutex::new(batches));
    backends
        .into_iter()
        .enumerate()
        .map(|(i, backend)| {
            let rx = shared.clone();
            std::thread::Builder::new()
                .name(format!("dronedar-model-{i}"))
                .spawn(move || work(backend, &rx, &policy))
                .map_err(|e| ServerError::Internal(format!("spawning model worker: {e}")))
        })
        .collect()
}

fn next(rx: &Mutex<mpsc::Receiver<Batch>>) -> Option<Batch> {
    // A poisoned lock means another worker panicked; keep serving.
    let mut guard = rx.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    guard.blocking_recv()
}

fn work(mut backend: Box<dyn Backend>, rx: &Mutex<mpsc::Receiver<Batch>>, policy: &Policy) {
    let mut tensors = Tensors::default();
    while let Some(batch) = next(rx) {
        run_batch(backend.as_mut(), batch, policy, &mut tensors);
    }
}

/// Assembles one batch into `tensors`, runs it and answers its members.
pub fn run_batch(backend: &mut dyn Backend, batch: Batch, policy: &Policy, tensors: &mut Tensors) {
    let id = batch.id;
    let t = Instant::now();
    let members = batch.assemble(policy, tensors);
    metrics::histogram!(crate::metrics::ASSEMBLY_SECONDS).record(t.elapsed().as_secs_f64());
    if members.is_empty() {
        return;
    }
    let n = members.len();
    let started = tokio::time::Instant::now();
    let t = Instant::now();
    let result = backend
        .infer(n, tensors.crops(), tensors.features())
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
            for (i, m) in members.into_iter().enumerate() {
                let queue = started.saturating_duration_since(m.enqueued);
                metrics::histogram!(crate::metrics::QUEUE_SECONDS).record(queue.as_secs_f64());
                let _ = m.reply.send(Ok(Inference {
                    range_ft: out.range_ft[i],
                    log_var: out.log_var.as_ref().map(|v| v[i]),
                    queue_us: queue.as_micros() as u64,
                    inference_us: inference.as_micros() as u64,
                    batch_id: id,
                    batch_size: n,
                }));
            }
        }
        Err(e) => {
            tracing::error!(error = %e, batch = id, "inference failed");
            for m in members {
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
    use crate::preprocess::ModelInput;
    use crate::queue::Entry;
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

    const POLICY: Policy = Policy {
        max_batch_size: 8,
        max_queue_delay: std::time::Duration::ZERO,
        input_size: 1,
        feature_len: 1,
    };

    /// A batch of `n` 1×1 crops whose features are `first`, `first + 1`, …
    fn batch(
        n: usize,
        first: f32,
    ) -> (
        Batch,
        Vec<oneshot::Receiver<Result<Inference, ServerError>>>,
    ) {
        let mut entries = Vec::new();
        let mut rxs = Vec::new();
        for i in 0..n {
            let (reply, rx) = oneshot::channel();
            entries.push(Entry {
                input: ModelInput {
                    crop: vec![0; 3],
                    features: vec![first + i as f32],
                },
                enqueued: tokio::time::Instant::now(),
                deadline: None,
                reply,
            });
            rxs.push(rx);
        }
        (Batch { id: 9, entries }, rxs)
    }

    #[test]
    fn results_go_back_to_their_own_callers() {
        let mut fake = Fake {
            fail: false,
            short: false,
        };
        let mut tensors = Tensors::default();
        // A smaller batch after a larger one, in the same tensors, reads
        // its own rows and not the rest of the earlier batch's.
        for (n, first) in [(3, 0.0), (2, 10.0)] {
            let (b, rxs) = batch(n, first);
            run_batch(&mut fake, b, &POLICY, &mut tensors);
            for (i, mut rx) in rxs.into_iter().enumerate() {
                let inf = rx.try_recv().unwrap().unwrap();
                assert_eq!(inf.range_ft, (first + i as f32) * 1000.0);
                assert_eq!((inf.batch_id, inf.batch_size), (9, n));
            }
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
            let (b, rxs) = batch(2, 0.0);
            run_batch(&mut fake, b, &POLICY, &mut Tensors::default());
            for mut rx in rxs {
                assert!(matches!(
                    rx.try_recv().unwrap(),
                    Err(ServerError::Internal(_))
                ));
            }
        }
    }
}
