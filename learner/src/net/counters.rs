//! The counters the ingest path bumps for refused input, shared with the run that reports them.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

/// Counters shared between the ingest task and the runner.
#[derive(Debug, Default)]
pub struct Counters {
    /// Messages that failed to decode or validate.
    pub invalid: AtomicU64,
    /// The same, by `ProtocolError::reason` (`ingest/invalid_<reason>`).
    pub invalid_by_reason: Mutex<BTreeMap<&'static str, u64>>,
    /// Chunks dropped for policy lag (or a second chunk of one version in sync mode).
    pub stale: AtomicU64,
    /// Chunks claiming a version never published, or with spaces other than the run's.
    pub refused: AtomicU64,
    /// Episodes not of their evaluation's actor or version, or of a version never published.
    pub refused_episodes: AtomicU64,
    pub bytes_in: AtomicU64,
}

impl Counters {
    pub fn get(c: &AtomicU64) -> u64 {
        c.load(Ordering::Relaxed)
    }
    pub fn bump(c: &AtomicU64, by: u64) {
        c.fetch_add(by, Ordering::Relaxed);
    }
    /// Counts one refused message under its reason.
    pub fn bump_invalid(&self, reason: &'static str) {
        Counters::bump(&self.invalid, 1);
        *self.invalid_by_reason.lock().expect("counters lock").entry(reason).or_default() += 1;
    }
}
