//! Stage 4a: the queue's cheap, cloneable handle. Requests are admitted by a
//! semaphore counting in-flight crops (beyond it: RESOURCE_EXHAUSTED, never
//! an unbounded backlog), then each crop is enqueued with a oneshot for its
//! answer. The queue itself is owned by the batcher task.

use std::sync::Arc;

use tokio::sync::{OwnedSemaphorePermit, Semaphore, mpsc, oneshot};
use tokio::time::Instant;

use crate::backend::Inference;
use crate::error::ServerError;
use crate::preprocess::ModelInput;

/// Reply channel of one crop.
pub type Reply = oneshot::Sender<Result<Inference, ServerError>>;

/// One crop waiting for the model.
#[derive(Debug)]
pub struct Entry {
    pub input: ModelInput,
    pub enqueued: Instant,
    /// The caller's deadline, if it sent one.
    pub deadline: Option<Instant>,
    pub reply: Reply,
}

/// Admitted capacity; released when the request is answered or dropped.
#[derive(Debug)]
pub struct Admission {
    _permit: Option<OwnedSemaphorePermit>,
    crops: usize,
}

impl Drop for Admission {
    fn drop(&mut self) {
        metrics::gauge!(crate::metrics::IN_FLIGHT).decrement(self.crops as f64);
    }
}

/// Handle to the batch queue.
#[derive(Debug, Clone)]
pub struct Queue {
    tx: mpsc::UnboundedSender<Entry>,
    admission: Arc<Semaphore>,
    capacity: usize,
}

impl Queue {
    /// A queue admitting at most `capacity` crops at once; the receiver goes
    /// to the batcher. The channel is unbounded because admission bounds it.
    pub fn new(capacity: usize) -> (Self, mpsc::UnboundedReceiver<Entry>) {
        let (tx, rx) = mpsc::unbounded_channel();
        (
            Self {
                tx,
                admission: Arc::new(Semaphore::new(capacity)),
                capacity,
            },
            rx,
        )
    }

    /// Reserves room for `crops` crops or says why not.
    pub fn admit(&self, crops: usize) -> Result<Admission, ServerError> {
        if crops == 0 {
            return Ok(Admission {
                _permit: None,
                crops: 0,
            });
        }
        let n = u32::try_from(crops)
            .map_err(|_| ServerError::ResourceExhausted(format!("{crops} crops is too many")))?;
        let permit = self.admission.clone().try_acquire_many_owned(n).map_err(|_| {
            ServerError::ResourceExhausted(format!(
                "server is at its limit of {} in-flight crops ({} in flight); retry with backoff",
                self.capacity,
                self.in_flight()
            ))
        })?;
        metrics::gauge!(crate::metrics::IN_FLIGHT).increment(crops as f64);
        Ok(Admission {
            _permit: Some(permit),
            crops,
        })
    }

    /// Crops admitted and not yet answered.
    pub fn in_flight(&self) -> usize {
        self.capacity - self.admission.available_permits()
    }

    /// Puts one admitted crop in the queue.
    pub fn enqueue(
        &self,
        input: ModelInput,
        deadline: Option<Instant>,
    ) -> Result<oneshot::Receiver<Result<Inference, ServerError>>, ServerError> {
        let (reply, rx) = oneshot::channel();
        self.tx
            .send(Entry {
                input,
                enqueued: Instant::now(),
                deadline,
                reply,
            })
            .map_err(|_| ServerError::Unavailable("the batch queue is shut down".into()))?;
        Ok(rx)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn admission_is_bounded_and_released_on_drop() {
        let (q, _rx) = Queue::new(4);
        let a = q.admit(3).unwrap();
        assert_eq!(q.in_flight(), 3);
        let e = q.admit(2).unwrap_err();
        assert!(matches!(e, ServerError::ResourceExhausted(_)), "{e}");
        assert!(e.to_string().contains("limit of 4"));
        let b = q.admit(1).unwrap();
        drop(a);
        assert_eq!(q.in_flight(), 1);
        drop(b);
        assert_eq!(q.in_flight(), 0);
        assert!(q.admit(0).is_ok());
    }
}
