//! The counters of rejected requests; the service copies them (and its workers and quarantine)
//! into the run's [`run::status::StatusSnapshot`], re-exported here.

use std::collections::BTreeMap;
use std::sync::Mutex;

pub use run::status::{QuarantineStatus, StatusHandle, StatusSnapshot, WorkerState, WorkerStatus};

use crate::validate::RejectReason;

/// Rejected requests and batches by reason; shared by the interceptor and the service.
#[derive(Debug, Default)]
pub struct Counters {
    rejects: Mutex<BTreeMap<&'static str, u64>>,
}

impl Counters {
    /// Counts one reject.
    pub fn count(&self, reason: RejectReason) {
        let mut map = self.rejects.lock().unwrap_or_else(|p| p.into_inner());
        *map.entry(reason.as_str()).or_default() += 1;
    }

    /// Counts one request refused for want of a valid token.
    pub fn count_unauthenticated(&self) {
        self.count(RejectReason::Unauthenticated);
    }

    /// Rejects so far, by reason (reasons never seen are absent).
    pub fn rejects(&self) -> BTreeMap<&'static str, u64> {
        self.rejects
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }
}
