//! Stage 4b: the batcher, one task that owns the queue. It forms batches
//! with Triton's dynamic-batching semantics: take up to `max_batch_size`
//! crops; when the batch is not full, wait at most `max_queue_delay` after
//! its oldest crop arrived for more (0 = send whatever is there). Crops of
//! one request may span batches and crops of many requests share one.
//! Crops whose caller went away or whose deadline passed are dropped here,
//! before inference. The batch-to-model channel holds one batch, so the next
//! batch is formed while the model runs the current one; the batch after
//! that is only formed when the model takes the waiting one, from everything
//! that arrived meanwhile.
//!
//! A batch leaves here as its queued u8 crops. The model worker that takes
//! it assembles the tensors ([`Batch::assemble`]) into buffers it keeps from
//! batch to batch: a lone crop then goes from this task straight to the
//! model thread, with no trip through the blocking pool in between, and its
//! rows land in memory that is already mapped. Each crop is normalised
//! straight into its row, the only f32 write it gets.
//!
//! The `[batching]` section (largest batch, queue delay, crops in flight)
//! and its checks live here too.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use dronedar_core::crop::{crop_len, normalize_into};
use serde::Deserialize;
use tokio::sync::mpsc;
use tokio::time::{Instant, sleep_until};

use crate::error::ServerError;
use crate::queue::{Entry, Reply};

/// Dynamic batching (Triton's semantics).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct BatchingConfig {
    /// Largest batch sent to the model.
    pub max_batch_size: usize,
    /// How long a non-full batch waits for more crops, µs. 0 (the
    /// default): a free model takes whatever is queued at once, and while
    /// it runs the crops that arrive form the next batch (continuous
    /// batching), so a lone crop never waits on an idle model.
    pub max_queue_delay_us: u64,
    /// Crops admitted at once across all requests; beyond it RESOURCE_EXHAUSTED.
    pub max_in_flight_crops: usize,
}

impl Default for BatchingConfig {
    fn default() -> Self {
        Self {
            max_batch_size: 16,
            max_queue_delay_us: 0,
            max_in_flight_crops: 512,
        }
    }
}

impl BatchingConfig {
    /// Checks values that parse but cannot work, naming the key. That a
    /// full request fits `max_in_flight_crops` depends on `[limits]` and is
    /// checked by the config.
    pub fn check(&self) -> Result<(), ServerError> {
        if self.max_batch_size == 0 || self.max_batch_size > 1024 {
            return Err(ServerError::config(
                "batching.max_batch_size",
                "must be within 1..=1024",
            ));
        }
        if self.max_queue_delay_us > 1_000_000 {
            return Err(ServerError::config(
                "batching.max_queue_delay_us",
                "must be ≤ 1 s (1000000)",
            ));
        }
        Ok(())
    }

    pub fn max_queue_delay(&self) -> Duration {
        Duration::from_micros(self.max_queue_delay_us)
    }
}

/// How batches are formed.
#[derive(Debug, Clone, Copy)]
pub struct Policy {
    pub max_batch_size: usize,
    pub max_queue_delay: Duration,
    /// Side of the model's square crop.
    pub input_size: u32,
    pub feature_len: usize,
}

impl Policy {
    /// f32 values of one batch row's crop.
    pub fn crop_len(&self) -> usize {
        crop_len(self.input_size)
    }
}

/// One crop's place in a batch.
#[derive(Debug)]
pub struct Member {
    pub reply: Reply,
    pub enqueued: Instant,
}

/// A batch formed for the model: its crops, in batch order.
#[derive(Debug)]
pub struct Batch {
    pub id: u64,
    pub entries: Vec<Entry>,
}

// Only tests ask a batch its size; the worker takes its entries.
#[cfg(test)]
impl Batch {
    pub fn len(&self) -> usize {
        self.entries.len()
    }
}

/// A model worker's input tensors, kept from batch to batch. After
/// [`Batch::assemble`], rows `0..members.len()` hold the batch: `crops`
/// `crop_len()` values per row, `features` `feature_len` per row. Beyond
/// them the buffers hold whatever an earlier, larger batch left.
#[derive(Debug, Default)]
pub struct Tensors {
    crops: Vec<f32>,
    features: Vec<f32>,
    rows: usize,
    per_crop: usize,
    per_features: usize,
}

impl Tensors {
    /// Rows of the last assembled batch.
    #[cfg(test)]
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Its crop values, `rows · 3 · S · S`.
    pub fn crops(&self) -> &[f32] {
        &self.crops[..self.rows * self.per_crop]
    }

    /// Its box features, `rows · F`.
    pub fn features(&self) -> &[f32] {
        &self.features[..self.rows * self.per_features]
    }
}

/// Counters of crops dropped before inference.
#[derive(Debug, Default)]
pub struct Drops {
    pub cancelled: AtomicU64,
    pub expired: AtomicU64,
}

/// Runs until the queue's senders are all gone, then returns (after
/// handing every batch it formed to the model).
pub async fn run(
    mut queue: mpsc::UnboundedReceiver<Entry>,
    model: mpsc::Sender<Batch>,
    policy: Policy,
    drops: Arc<Drops>,
) {
    let mut next_id = 0u64;
    loop {
        // A batch is formed only once the model can take it: while it runs
        // one batch and the next already waits in the channel, crops keep
        // queueing, so a saturated server runs full batches instead of
        // whatever had arrived when the last one left (Triton's batcher
        // likewise waits for a free model instance).
        let Ok(permit) = model.reserve().await else {
            // The model workers are gone (shutdown after a fatal error).
            return;
        };
        let Some(first) = queue.recv().await else {
            return;
        };
        let mut entries = Vec::with_capacity(policy.max_batch_size);
        let until = first.enqueued + policy.max_queue_delay;
        entries.push(first);
        let mut open = true;
        while entries.len() < policy.max_batch_size && open {
            match queue.try_recv() {
                Ok(e) => {
                    entries.push(e);
                    continue;
                }
                Err(mpsc::error::TryRecvError::Disconnected) => break,
                Err(mpsc::error::TryRecvError::Empty) => {}
            }
            if policy.max_queue_delay.is_zero() || Instant::now() >= until {
                break;
            }
            tokio::select! {
                e = queue.recv() => match e {
                    Some(e) => entries.push(e),
                    None => open = false,
                },
                _ = sleep_until(until) => break,
            }
        }
        let now = Instant::now();
        entries.retain_mut(|e| live(e, now, &drops));
        if entries.is_empty() {
            continue;
        }
        let id = next_id;
        next_id += 1;
        permit.send(Batch { id, entries });
    }
}

/// Keeps an entry whose caller still waits and whose deadline has not
/// passed; answers or counts the others.
fn live(e: &mut Entry, now: Instant, drops: &Drops) -> bool {
    if e.reply.is_closed() {
        drops.cancelled.fetch_add(1, Ordering::Relaxed);
        metrics::counter!(crate::metrics::DROPPED, "reason" => "cancelled").increment(1);
        return false;
    }
    if e.deadline.is_some_and(|d| d <= now) {
        drops.expired.fetch_add(1, Ordering::Relaxed);
        metrics::counter!(crate::metrics::DROPPED, "reason" => "deadline").increment(1);
        let (tx, _) = tokio::sync::oneshot::channel();
        let reply = std::mem::replace(&mut e.reply, tx);
        let _ = reply.send(Err(ServerError::DeadlineExceeded));
        return false;
    }
    true
}

impl Batch {
    /// Builds the batch tensors into `into`: crop rows normalised in place,
    /// features after them, in entry order; returns the rows' members. A
    /// sample of the wrong shape (a bug, never client input: preprocessing
    /// sized it from the same contract) is answered with an internal error
    /// and left out; the rest of the batch goes on.
    pub fn assemble(self, policy: &Policy, into: &mut Tensors) -> Vec<Member> {
        let (per, per_features) = (policy.crop_len(), policy.feature_len);
        let n = self.entries.len();
        // Grown to the largest batch seen, never shrunk or cleared: every
        // row used is written below, so stale values past it are never read.
        if into.crops.len() < n * per {
            into.crops.resize(n * per, 0.0);
        }
        if into.features.len() < n * per_features {
            into.features.resize(n * per_features, 0.0);
        }
        into.per_crop = per;
        into.per_features = per_features;
        let mut members = Vec::with_capacity(n);
        for e in self.entries {
            let row = members.len();
            let slot = &mut into.crops[row * per..(row + 1) * per];
            let shaped = if e.input.features.len() == per_features {
                normalize_into(&e.input.crop, policy.input_size, slot).map_err(|e| e.to_string())
            } else {
                Err(format!(
                    "{} box features, the model takes {per_features}",
                    e.input.features.len(),
                ))
            };
            if let Err(why) = shaped {
                tracing::error!(batch = self.id, %why, "malformed sample left out of its batch");
                let _ = e.reply.send(Err(ServerError::Internal(format!(
                    "malformed sample: {why}"
                ))));
                continue;
            }
            into.features[row * per_features..(row + 1) * per_features]
                .copy_from_slice(&e.input.features);
            members.push(Member {
                reply: e.reply,
                enqueued: e.enqueued,
            });
        }
        into.rows = members.len();
        members
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::Inference;
    use crate::preprocess::ModelInput;
    use crate::queue::Queue;
    use tokio::sync::oneshot;

    type Rx = oneshot::Receiver<Result<Inference, ServerError>>;

    /// A 1×1 crop whose three bytes and one feature are `v`.
    fn input(v: f32) -> ModelInput {
        ModelInput {
            crop: vec![v as u8; 3],
            features: vec![v],
        }
    }

    /// What `input(v)` normalises to.
    fn row(v: f32) -> Vec<f32> {
        let mut out = vec![0.0; 3];
        normalize_into(&[v as u8; 3], 1, &mut out).unwrap();
        out
    }

    fn policy(max_batch_size: usize, delay_ms: u64) -> Policy {
        Policy {
            max_batch_size,
            max_queue_delay: Duration::from_millis(delay_ms),
            input_size: 1,
            feature_len: 1,
        }
    }

    fn start(max_batch_size: usize, delay_ms: u64) -> (Queue, mpsc::Receiver<Batch>, Arc<Drops>) {
        let (queue, rx) = Queue::new(1024);
        let (tx, batches) = mpsc::channel(1);
        let drops = Arc::new(Drops::default());
        tokio::spawn(run(rx, tx, policy(max_batch_size, delay_ms), drops.clone()));
        (queue, batches, drops)
    }

    /// The box features of a formed batch, in batch order.
    fn features(b: &Batch) -> Vec<f32> {
        b.entries
            .iter()
            .flat_map(|e| e.input.features.iter().copied())
            .collect()
    }

    fn push(q: &Queue, v: f32) -> Rx {
        q.enqueue(input(v), None).unwrap()
    }

    #[tokio::test(start_paused = true)]
    async fn full_batch_goes_without_waiting() {
        let (q, mut batches, _) = start(3, 1000);
        let _r: Vec<Rx> = (0..3).map(|i| push(&q, i as f32)).collect();
        let t = Instant::now();
        let b = batches.recv().await.unwrap();
        assert_eq!(b.len(), 3);
        assert_eq!(
            t.elapsed(),
            Duration::ZERO,
            "a full batch must not wait for the delay"
        );
        assert_eq!(features(&b), vec![0.0, 1.0, 2.0]);
        let mut t = Tensors::default();
        assert_eq!(b.assemble(&policy(3, 1000), &mut t).len(), 3);
        assert_eq!(t.crops(), [row(0.0), row(1.0), row(2.0)].concat());
        assert_eq!(t.features(), [0.0, 1.0, 2.0]);
    }

    #[tokio::test(start_paused = true)]
    async fn partial_batch_waits_exactly_the_delay_for_more() {
        let (q, mut batches, _) = start(8, 10);
        let t = Instant::now();
        let _a = push(&q, 1.0);
        // A second crop arriving within the window joins the same batch.
        tokio::time::sleep(Duration::from_millis(4)).await;
        let _b = push(&q, 2.0);
        let batch = batches.recv().await.unwrap();
        assert_eq!(batch.len(), 2);
        assert_eq!(
            t.elapsed(),
            Duration::from_millis(10),
            "delay counts from the oldest crop"
        );
        // One arriving after the window starts a new batch.
        tokio::time::sleep(Duration::from_millis(1)).await;
        let _c = push(&q, 3.0);
        let batch = batches.recv().await.unwrap();
        assert_eq!(batch.len(), 1);
        assert_eq!(batch.id, 1);
    }

    #[tokio::test(start_paused = true)]
    async fn zero_delay_is_greedy() {
        let (q, mut batches, _) = start(8, 0);
        let _a = push(&q, 1.0);
        let t = Instant::now();
        let b = batches.recv().await.unwrap();
        assert_eq!(b.len(), 1);
        assert_eq!(t.elapsed(), Duration::ZERO);
    }

    #[tokio::test(start_paused = true)]
    async fn large_backlog_splits_into_full_batches() {
        let (q, mut batches, _) = start(4, 5);
        let _r: Vec<Rx> = (0..10).map(|i| push(&q, i as f32)).collect();
        let sizes = [
            batches.recv().await.unwrap().len(),
            batches.recv().await.unwrap().len(),
            batches.recv().await.unwrap().len(),
        ];
        assert_eq!(sizes, [4, 4, 2]);
    }

    #[tokio::test(start_paused = true)]
    async fn cancelled_and_expired_crops_are_dropped_before_the_model() {
        let (q, mut batches, drops) = start(8, 10);
        let gone = push(&q, 1.0);
        drop(gone); // caller went away
        let soon = Instant::now() + Duration::from_millis(5);
        let expired = q.enqueue(input(2.0), Some(soon)).unwrap();
        let _kept = push(&q, 3.0);
        let b = batches.recv().await.unwrap();
        assert_eq!(b.len(), 1);
        assert_eq!(features(&b), vec![3.0]);
        assert_eq!(drops.cancelled.load(Ordering::Relaxed), 1);
        assert_eq!(drops.expired.load(Ordering::Relaxed), 1);
        assert!(matches!(
            expired.await,
            Ok(Err(ServerError::DeadlineExceeded))
        ));
    }

    #[test]
    fn malformed_sample_is_answered_and_left_out() {
        let policy = Policy {
            max_batch_size: 4,
            max_queue_delay: Duration::ZERO,
            input_size: 1,
            feature_len: 1,
        };
        let (q, mut rx) = Queue::new(8);
        let _a = q.enqueue(input(5.0), None).unwrap();
        let short_crop = ModelInput {
            crop: vec![1; 2],
            features: vec![1.0],
        };
        let mut bad_crop = q.enqueue(short_crop, None).unwrap();
        let wide_features = ModelInput {
            crop: vec![1; 3],
            features: vec![1.0, 2.0],
        };
        let mut bad_features = q.enqueue(wide_features, None).unwrap();
        let _b = q.enqueue(input(7.0), None).unwrap();
        let entries: Vec<Entry> = (0..4).map(|_| rx.try_recv().unwrap()).collect();
        // Tensors left by a larger batch: the new rows replace what they cover.
        let mut t = Tensors {
            crops: vec![9.0; 5 * 3],
            features: vec![9.0; 5],
            ..Tensors::default()
        };
        let members = Batch { id: 9, entries }.assemble(&policy, &mut t);
        assert_eq!((members.len(), t.rows()), (2, 2));
        assert_eq!(t.crops(), [row(5.0), row(7.0)].concat());
        assert_eq!(t.features(), [5.0, 7.0]);
        for rx in [&mut bad_crop, &mut bad_features] {
            assert!(matches!(rx.try_recv(), Ok(Err(ServerError::Internal(_)))));
        }
    }

    #[tokio::test(start_paused = true)]
    async fn next_batch_is_prefetched_while_the_model_is_busy() {
        let (q, mut batches, _) = start(2, 0);
        let _r: Vec<Rx> = (0..6).map(|i| push(&q, i as f32)).collect();
        tokio::time::sleep(Duration::from_millis(50)).await;
        // The model has not asked yet, and a batch is ready for it.
        let first = batches
            .try_recv()
            .expect("a batch formed ahead of the model");
        // While the model runs it, the next one is formed and waits.
        tokio::time::sleep(Duration::from_millis(50)).await;
        let second = batches
            .try_recv()
            .expect("the next batch formed while the model is busy");
        assert_eq!((first.id, second.id), (0, 1));
    }

    #[tokio::test(start_paused = true)]
    async fn crops_that_arrive_while_the_model_is_busy_form_full_batches() {
        let (q, mut batches, _) = start(4, 0);
        let _a: Vec<Rx> = (0..2).map(|i| push(&q, i as f32)).collect();
        // [0, 1] is formed at once (the model can take it) and waits.
        tokio::time::sleep(Duration::from_millis(10)).await;
        // The model is busy: one crop, then three more, arrive.
        let _b = push(&q, 2.0);
        tokio::time::sleep(Duration::from_millis(10)).await;
        let _c: Vec<Rx> = (3..6).map(|i| push(&q, i as f32)).collect();
        tokio::time::sleep(Duration::from_millis(10)).await;
        assert_eq!(features(&batches.recv().await.unwrap()), [0.0, 1.0]);
        // Not [2] and then [3, 4, 5]: one full batch.
        assert_eq!(
            features(&batches.recv().await.unwrap()),
            [2.0, 3.0, 4.0, 5.0]
        );
    }
}
