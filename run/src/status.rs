//! What the learner is doing, readable at any time: a [`StatusSnapshot`] (policy version, env
//! steps, workers, rejects, the last update's PPO diagnostics), the same on both training
//! paths (in process, workers empty). The dashboard serves [`StatusHandle::snapshot`] as
//! `/api/status`; [`crate::observer::RunObserver`] writes it to `<run-dir>/status.json` after
//! every update.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

use serde::{Deserialize, Serialize};

use crate::config::Mode;

/// Lifecycle of a registered worker.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WorkerState {
    /// Joined, has weights, is expected to deliver a batch.
    Collecting,
    /// Delivered its batch for the current version (sync mode), waits for the next.
    Waiting,
    /// Stream closed or silent too long; kept for the record.
    Gone,
}

/// One worker as the dashboard shows it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WorkerStatus {
    /// Stream-scoped id (a reconnecting worker gets a new one).
    pub id: u64,
    /// The name the worker gave.
    pub name: String,
    /// Peer address, if known.
    pub addr: Option<String>,
    /// Assigned environments.
    pub envs: usize,
    /// Accepted batches.
    pub batches: u64,
    /// Accepted env steps.
    pub env_steps: u64,
    /// Accepted env steps per second since the worker joined.
    pub steps_per_sec: f64,
    /// Seconds since the last message from the worker.
    pub last_seen_secs: f64,
    /// Newest policy version sent to it.
    pub policy_version: Option<u64>,
    /// Lifecycle state.
    pub state: WorkerState,
}

/// A worker name serving a quarantine (its batches were rejected repeatedly; joins under the
/// name are refused until `remaining_secs` have passed).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct QuarantineStatus {
    /// The name the worker joined with.
    pub name: String,
    /// Peer address of the stream that earned the quarantine.
    pub addr: Option<String>,
    /// Rejects in a row that earned it.
    pub rejects: u32,
    /// The last of them.
    pub last_reject: String,
    /// Seconds since the quarantine began.
    pub since_secs: f64,
    /// Seconds until joins under the name are accepted again.
    pub remaining_secs: f64,
}

/// Means of the episodes that finished in one update's batches: the learner crate's, so that
/// `learner train --local` (`learner::UpdateReport::episode_means`) and the service compute the
/// dashboard's episode metrics the same way.
pub use learner::EpisodeMeans;

/// Everything the dashboard shows; a plain value, cloned out of the shared state.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StatusSnapshot {
    /// Newest published policy version.
    pub policy_version: u64,
    /// Env steps used for updates so far (including before a resume).
    pub env_steps: u64,
    /// PPO updates done in this process.
    pub updates: u64,
    /// Collection mode.
    pub mode: Option<Mode>,
    /// Seconds since the service started.
    pub elapsed_secs: f64,
    /// Env steps per second used for updates, over this process's life.
    pub env_steps_per_sec: f64,
    /// Batches used for updates.
    pub batches_used: u64,
    /// Env steps used for updates by this process (the rate's numerator).
    pub steps_this_process: u64,
    /// Workers, live and gone (gone ones are forgotten after a while).
    pub workers: Vec<WorkerStatus>,
    /// Rejected requests and batches by reason (`update_failed`: PPO updates dropped).
    pub rejects: BTreeMap<String, u64>,
    /// Worker names in quarantine.
    #[serde(default)]
    pub quarantined: Vec<QuarantineStatus>,
    /// Diagnostics of the newest update.
    pub last_update: Option<learner::UpdateStats>,
    /// Episode metrics of the newest update's batches.
    pub last_episodes: Option<EpisodeMeans>,
    /// Set once training is over.
    pub finished: bool,
}

/// Shared, cheaply cloned access to the current [`StatusSnapshot`].
#[derive(Clone, Debug, Default)]
pub struct StatusHandle {
    inner: Arc<Mutex<StatusSnapshot>>,
}

impl StatusHandle {
    /// A handle on an empty snapshot.
    pub fn new() -> StatusHandle {
        StatusHandle::default()
    }

    /// A copy of the current status.
    pub fn snapshot(&self) -> StatusSnapshot {
        self.inner.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }

    /// Changes the status in place.
    pub fn update(&self, f: impl FnOnce(&mut StatusSnapshot)) {
        f(&mut self.inner.lock().unwrap_or_else(|p| p.into_inner()));
    }
}
