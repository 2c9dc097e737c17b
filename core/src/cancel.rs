//! A stop signal for work that runs on a blocking thread, where dropping the
//! future that waits for it stops nothing: a progressive JPEG can cost
//! seconds of CPU, and a caller whose deadline passed, or who went away,
//! gains nothing from them. The decoder polls [`Cancel::stopped`] between
//! units of work (libjpeg's progress monitor: every MCU row of every scan)
//! and gives up with [`crate::Error::Abandoned`].

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

/// Why work was given up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// The caller's deadline passed.
    DeadlinePassed,
    /// The caller cancelled or went away.
    Cancelled,
}

impl std::fmt::Display for StopReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            StopReason::DeadlinePassed => "the caller's deadline passed",
            StopReason::Cancelled => "the call was cancelled",
        })
    }
}

/// A deadline and a flag anyone holding a clone can raise. The default
/// never stops (the trainer's decodes).
#[derive(Debug, Clone, Default)]
pub struct Cancel {
    flag: Arc<AtomicBool>,
    deadline: Option<Instant>,
}

impl Cancel {
    /// Stops once `deadline` has passed, or when cancelled.
    pub fn with_deadline(deadline: Option<Instant>) -> Self {
        Self {
            flag: Arc::default(),
            deadline,
        }
    }

    /// Raises the flag: every holder's next check stops.
    pub fn cancel(&self) {
        self.flag.store(true, Ordering::Relaxed);
    }

    /// Whether to give up now, and why.
    pub fn stopped(&self) -> Option<StopReason> {
        if self.flag.load(Ordering::Relaxed) {
            return Some(StopReason::Cancelled);
        }
        match self.deadline {
            Some(d) if Instant::now() >= d => Some(StopReason::DeadlinePassed),
            _ => None,
        }
    }

    /// Cancels when dropped: held by the future that waits for the work, so
    /// a caller that goes away (its future dropped) stops the work too.
    pub fn on_drop(&self) -> CancelOnDrop {
        CancelOnDrop(self.clone())
    }
}

/// See [`Cancel::on_drop`].
#[derive(Debug)]
pub struct CancelOnDrop(Cancel);

impl Drop for CancelOnDrop {
    fn drop(&mut self) {
        self.0.cancel();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn stops_on_cancel_deadline_or_dropped_guard() {
        let never = Cancel::default();
        assert_eq!(never.stopped(), None);

        let c = Cancel::with_deadline(Some(Instant::now() + Duration::from_secs(3600)));
        assert_eq!(c.stopped(), None);
        let seen_elsewhere = c.clone();
        drop(c.on_drop());
        assert_eq!(seen_elsewhere.stopped(), Some(StopReason::Cancelled));

        let late = Cancel::with_deadline(Some(Instant::now()));
        assert_eq!(late.stopped(), Some(StopReason::DeadlinePassed));
    }
}
