//! Where an update's batches come from on the distributed path: [`RemoteSource`], the
//! `learner::BatchSource` over the workers' accepted batches.
//!
//! The sessions ([`crate::service`]) validate every batch and pass the accepted ones down a
//! bounded channel; the training loop (`learner::Trainer::run`, on a blocking thread) calls
//! [`RemoteSource::gather`], which waits on that channel:
//! - **sync**: one batch of the current version from every worker that was sent it, and at
//!   least `batches_per_update` of them (so a run waits for its fleet; with exactly that many
//!   workers an update is what `learner train --local` does, a larger fleet makes a larger
//!   batch); once the first is in, at most `sync_timeout_secs` for the rest (a vanished worker
//!   cannot stall training: the update uses what arrived and says `timed_out`). A batch of any
//!   other version is stale, a second one from the same worker a duplicate (both counted).
//! - **async**: the first `batches_per_update` batches no more than `max_policy_lag` versions
//!   behind, in (worker, sequence) order whatever the arrival order.
//!
//! [`RemoteSource::publish`] keeps the weights of the versions batches are still accepted from
//! (to re-score them) and pushes the new version to every session through a watch channel.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

use learner::{Batch, BatchRecord, BatchSource, Gathered, Policy, PolicyWeights, TrainError};
use prost::bytes::Bytes;
use tokio::sync::{mpsc, watch};

use crate::config::Mode;
use crate::service::{Accepted, Published, Shared};
use crate::validate::RejectReason;

/// The distributed batch source: accepted batches in, published versions out.
pub struct RemoteSource {
    shared: Arc<Shared>,
    rx: mpsc::Receiver<Accepted>,
    stop: watch::Receiver<bool>,
    runtime: tokio::runtime::Handle,
    batches_per_update: usize,
}

impl RemoteSource {
    /// A source over the sessions' channel `rx`, run on `runtime` (gather blocks the calling
    /// thread, which must not be one of the runtime's workers); `stop` ends a gather.
    pub fn new(
        shared: Arc<Shared>,
        rx: mpsc::Receiver<Accepted>,
        stop: watch::Receiver<bool>,
        runtime: tokio::runtime::Handle,
        batches_per_update: usize,
    ) -> RemoteSource {
        RemoteSource {
            shared,
            rx,
            stop,
            runtime,
            batches_per_update: batches_per_update.max(1),
        }
    }

    /// Sync barrier: a batch of version `k` from every worker that was sent it, at least
    /// `batches_per_update`, or, once the first batch is in, whatever arrived within
    /// `sync_timeout`.
    async fn gather_sync(&mut self, k: u64) -> Option<Gathered> {
        let want = self.batches_per_update;
        let timeout = self.shared.dist.sync_timeout();
        let began = Instant::now();
        let mut got: BTreeMap<u64, Accepted> = BTreeMap::new();
        let mut first_at: Option<Instant> = None;
        let mut tick = tokio::time::interval(Duration::from_millis(100));
        loop {
            let expected = self.shared.registry().expected_for(k);
            if got.len() >= want && expected.iter().all(|id| got.contains_key(id)) {
                return Some(self.gathered(got.into_values().collect(), false, began));
            }
            if let Some(t) = first_at
                && t.elapsed() >= timeout
            {
                let missing: Vec<u64> = expected
                    .iter()
                    .filter(|id| !got.contains_key(id))
                    .copied()
                    .collect();
                tracing::warn!(
                    version = k,
                    got = got.len(),
                    batches_per_update = want,
                    ?missing,
                    "sync barrier timed out; updating with the batches that arrived"
                );
                return Some(self.gathered(got.into_values().collect(), true, began));
            }
            tokio::select! {
                _ = self.stop.wait_for(|s| *s) => return None,
                a = self.rx.recv() => {
                    let a = a?;
                    if a.rollout.policy_version != k {
                        self.shared.counters.count(RejectReason::StaleVersion);
                        tracing::debug!(worker_id = a.worker_id, version = a.rollout.policy_version, current = k, "dropping a late batch");
                    } else if let std::collections::btree_map::Entry::Vacant(slot) = got.entry(a.worker_id) {
                        first_at.get_or_insert_with(Instant::now);
                        slot.insert(a);
                    } else {
                        self.shared.counters.count(RejectReason::Duplicate);
                    }
                }
                _ = tick.tick() => {}
            }
        }
    }

    /// Async window: the first `batches_per_update` batches no more than `max_policy_lag`
    /// behind version `k`.
    async fn gather_async(&mut self, k: u64) -> Option<Gathered> {
        let want = self.batches_per_update;
        let max_lag = self.shared.dist.max_policy_lag;
        let began = Instant::now();
        let mut got: Vec<Accepted> = Vec::with_capacity(want);
        while got.len() < want {
            tokio::select! {
                _ = self.stop.wait_for(|s| *s) => return None,
                a = self.rx.recv() => {
                    let a = a?;
                    if k.saturating_sub(a.rollout.policy_version) > max_lag {
                        self.shared.counters.count(RejectReason::StaleVersion);
                    } else {
                        got.push(a);
                    }
                }
            }
        }
        // Deterministic order whatever the arrival order.
        got.sort_by_key(|a| (a.worker_id, a.sequence));
        Some(self.gathered(got, false, began))
    }

    fn gathered(&self, accepted: Vec<Accepted>, timed_out: bool, began: Instant) -> Gathered {
        let batches = accepted
            .into_iter()
            .map(|a| Batch {
                record: BatchRecord {
                    worker_id: a.worker_id,
                    sequence: a.sequence,
                    policy_version: a.rollout.policy_version,
                    env_steps: a.rollout.samples() as u64,
                },
                rollout: a.rollout,
            })
            .collect();
        Gathered {
            batches,
            timed_out,
            wait: began.elapsed(),
            live_sources: self.shared.registry().live().count(),
        }
    }
}

impl BatchSource for RemoteSource {
    fn gather(&mut self, version: u64) -> Result<Option<Gathered>, TrainError> {
        if *self.stop.borrow() {
            return Ok(None);
        }
        let runtime = self.runtime.clone();
        let gathered = match self.shared.dist.mode {
            Mode::Sync => runtime.block_on(self.gather_sync(version)),
            Mode::Async => runtime.block_on(self.gather_async(version)),
        };
        Ok(gathered)
    }

    /// Publishes `weights` unless its version is the one already out (the loop's first call).
    fn publish(&mut self, weights: &PolicyWeights) -> Result<(), TrainError> {
        if self.shared.published.borrow().version == weights.version {
            return Ok(());
        }
        let bytes = Bytes::from(weights.to_bytes());
        let policy = Arc::new(publishable(&bytes)?);
        self.shared.policies().insert(weights.version, policy);
        self.shared.published.send_replace(Published {
            version: weights.version,
            weights: bytes,
            finished: false,
        });
        Ok(())
    }

    /// Sync workers collect once per `PolicyUpdate`: send the same version again.
    fn republish(&mut self) -> Result<(), TrainError> {
        let current = self.shared.published.borrow().clone();
        self.shared.published.send_replace(current);
        Ok(())
    }
}

/// The checks a worker runs on a `PolicyUpdate` ([`Policy::from_bytes`]), on the bytes about to
/// be published; the policy is kept to re-score this version's batches.
pub fn publishable(bytes: &[u8]) -> Result<Policy, TrainError> {
    Policy::from_bytes(bytes).map_err(|e| {
        TrainError::Source(format!(
            "the weights about to be published would be refused by the workers: {e}"
        ))
    })
}
