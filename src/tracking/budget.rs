//! What track state costs: bytes per track from its ids, and the budget
//! every stream of the server draws on together.

use std::sync::atomic::{AtomicUsize, Ordering};

/// Fixed cost charged per track beside its ids: the key's two `String`
/// headers, the filter state and the hash table's slack.
pub(super) const TRACK_OVERHEAD_BYTES: usize = 128;

/// Bytes one track is charged, from the lengths of its two ids.
pub const fn track_bytes(camera_id_len: usize, track_id_len: usize) -> usize {
    camera_id_len + track_id_len + TRACK_OVERHEAD_BYTES
}

/// Track bytes held by every stream of the server together.
#[derive(Debug)]
pub struct TrackBudget {
    used: AtomicUsize,
    limit: usize,
}

impl TrackBudget {
    pub fn new(limit: usize) -> Self {
        Self {
            used: AtomicUsize::new(0),
            limit,
        }
    }

    /// Bytes currently charged.
    pub fn used(&self) -> usize {
        self.used.load(Ordering::Relaxed)
    }

    pub(super) fn try_take(&self, n: usize) -> bool {
        self.used
            .fetch_update(Ordering::AcqRel, Ordering::Acquire, |u| {
                u.checked_add(n).filter(|&v| v <= self.limit)
            })
            .is_ok()
    }

    pub(super) fn give(&self, n: usize) {
        self.used.fetch_sub(n, Ordering::AcqRel);
    }
}
