//! Which cache a run was trained on: `cache.json` in the run directory
//! (a [`CacheIdentity`]), written when the run starts, and the check that
//! `export --cache`, `compare`, `ablate` and `train --resume` make before
//! using a cache with the run.

use std::path::Path;

use crate::cache::CacheIdentity;
use crate::error::{Error, Result};

/// The file in a run directory that records its cache.
pub const CACHE_FILE: &str = "cache.json";

/// The identity of the cache `run_dir` was trained on; `None` for a run
/// trained before runs recorded it.
pub fn run_cache(run_dir: &Path) -> Result<Option<CacheIdentity>> {
    let path = run_dir.join(CACHE_FILE);
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(Error::io(&path, e)),
    };
    serde_json::from_str(&text)
        .map(Some)
        .map_err(|e| Error::Checkpoint {
            path,
            reason: e.to_string(),
        })
}

/// Writes `cache.json` of a run (atomically).
pub fn record_cache(run_dir: &Path, id: &CacheIdentity) -> Result<()> {
    let path = run_dir.join(CACHE_FILE);
    let text = serde_json::to_string_pretty(id).map_err(|e| Error::Data(e.to_string()))?;
    crate::train::atomic::write(&path, text.as_bytes())
}

/// How a command treats a cache that is not the run's.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OtherCache {
    /// Refuse it, naming both caches; `hint` ends the message (what to
    /// do instead, e.g. the flag that allows it).
    Refuse { hint: &'static str },
    /// Use it, with a warning on stderr naming both.
    Allow,
}

/// What [`check_run_cache`] found.
#[derive(Debug, Clone, PartialEq)]
pub enum CacheMatch {
    /// The run's own cache (the same samples, size and box features).
    Same,
    /// Another cache, allowed ([`OtherCache::Allow`]); the warning was printed.
    Other,
    /// A run that records no cache (trained before runs did): unchecked,
    /// said on stderr.
    Unrecorded,
}

/// Checks that `given` is the cache `run_dir` was trained on. `what` names
/// the use in messages (`export --cache`, `compare`, …).
pub fn check_run_cache(
    run_dir: &Path,
    given: &CacheIdentity,
    policy: OtherCache,
    what: &str,
) -> Result<CacheMatch> {
    let Some(own) = run_cache(run_dir)? else {
        eprintln!(
            "note: {what}: run {} records no cache (trained before runs recorded theirs), so \
             {} cannot be checked against it",
            run_dir.display(),
            given.path.display()
        );
        return Ok(CacheMatch::Unrecorded);
    };
    if own.same_data(given) {
        return Ok(CacheMatch::Same);
    }
    match policy {
        OtherCache::Refuse { hint } => Err(Error::Argument(format!(
            "{what}: {} is not the cache run {} was trained on\n  the run's: {}\n  given:     {}\n\
             {hint}",
            given.path.display(),
            run_dir.display(),
            own.describe(),
            given.describe()
        ))),
        OtherCache::Allow => {
            eprintln!(
                "WARNING: {what}: run {} is evaluated on a cache it was NOT trained on\n  \
                 the run's: {}\n  used:      {}",
                run_dir.display(),
                own.describe(),
                given.describe()
            );
            Ok(CacheMatch::Other)
        }
    }
}
