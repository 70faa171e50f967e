//! Where an update's batches come from on the distributed path: [`RemoteSource`], the
//! `learner::BatchSource` over the workers' accepted batches.
//!
//! The sessions ([`crate::service`]) validate every batch and pass the accepted ones down a
//! bounded channel; the training loop (`learner::Trainer::run`, on a blocking thread) calls
//! [`RemoteSource::gather`], which waits on that channel:
//! - **sync**: one batch of the current version from every worker that was sent it, and at
//!   least `batches_per_update` of them (so a run waits for its fleet; with exactly that many
//!   workers an update is what `learner train --local` does, a larger fleet makes a larger
//!   batch, a smaller one is sent the version again and collects more batches of it); once a
//!   round's first batch is in, at most `sync_timeout_secs` for the rest (a vanished worker
//!   cannot stall training: the update uses what arrived and says `timed_out`). A batch of any
//!   other version is stale, one more than the worker was asked for a duplicate (both counted).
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

use crate::state::{Accepted, Published, Shared};
use crate::validate::RejectReason;
use run::config::Mode;

/// The distributed batch source: accepted batches in, published versions out.
pub struct RemoteSource {
    shared: Arc<Shared>,
    rx: mpsc::Receiver<Accepted>,
    stop: watch::Receiver<bool>,
    runtime: tokio::runtime::Handle,
    batches_per_update: usize,
    /// Sync mode: the version being gathered and how many of its batches each worker has
    /// delivered (across gathers: an update that failed asks for the same version again).
    delivered: (u64, BTreeMap<u64, u32>),
    /// Whether an update has been gathered: from then on a fleet smaller than the batch is
    /// asked for more at once (before, the workers may still be joining).
    assembled: bool,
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
            delivered: (u64::MAX, BTreeMap::new()),
            assembled: false,
        }
    }

    /// Sync barrier: one batch of version `k` per time it was sent to each live worker, and
    /// at least `batches_per_update` of them. When every worker has answered, every live worker
    /// has been sent `k`, and there are still fewer (a fleet smaller than the run's batch, say
    /// after a worker died), the version goes out again and each live worker collects another
    /// batch of it: the update is as large
    /// as the run file says, however few workers are left. Before the first update that happens
    /// only after `sync_timeout` (the fleet may still be joining). Once a round's first batch
    /// is in (or it was asked for), at most `sync_timeout` for the rest.
    async fn gather_sync(&mut self, k: u64) -> Option<Gathered> {
        let want = self.batches_per_update;
        let timeout = self.shared.dist.sync_timeout();
        let began = Instant::now();
        if self.delivered.0 != k {
            self.delivered = (k, BTreeMap::new());
        }
        let mut got: Vec<Accepted> = Vec::new();
        // When the current round's clock started: its first batch, or the request for it.
        let mut round_at: Option<Instant> = None;
        // After asking again: the workers asked and how often each had been sent `k` before,
        // until the sessions have sent it (no new round is started before).
        let mut asked: BTreeMap<u64, u32> = BTreeMap::new();
        let mut tick = tokio::time::interval(Duration::from_millis(100));
        loop {
            let (expected, pending) = {
                let registry = self.shared.registry();
                (registry.expected_for(k), registry.pending_for(k))
            };
            asked.retain(|id, before| {
                expected
                    .iter()
                    .any(|(e, times)| e == id && *times <= *before)
            });
            let delivered = &self.delivered.1;
            let answered = expected
                .iter()
                .all(|(id, times)| delivered.get(id).copied().unwrap_or(0) >= *times);
            if answered && asked.is_empty() && got.len() >= want {
                self.assembled = true;
                return Some(self.gathered(got, false, began));
            }
            // Short only when no live worker is still to be sent `k`: a session that has not
            // forwarded the new version yet (a loaded machine) would otherwise make the others
            // collect again, and the update one batch larger than the run file says.
            let short = answered
                && asked.is_empty()
                && pending == 0
                && !got.is_empty()
                && !expected.is_empty();
            let out_of_time = round_at.is_some_and(|t| t.elapsed() >= timeout);
            // Before the first update the fleet may still be joining: wait for it (up to the
            // time-out) rather than ask the first workers for more.
            if short && (self.assembled || out_of_time) {
                tracing::info!(
                    version = k,
                    got = got.len(),
                    batches_per_update = want,
                    workers = expected.len(),
                    "fewer workers than batches_per_update: asking each for another batch"
                );
                asked = expected.iter().copied().collect();
                self.assembled = true;
                self.resend();
                round_at = Some(Instant::now());
                continue;
            }
            if out_of_time {
                let missing: Vec<u64> = expected
                    .iter()
                    .filter(|(id, times)| delivered.get(id).copied().unwrap_or(0) < *times)
                    .map(|(id, _)| *id)
                    .collect();
                tracing::warn!(
                    version = k,
                    got = got.len(),
                    batches_per_update = want,
                    ?missing,
                    "sync barrier timed out; updating with the batches that arrived"
                );
                self.assembled = true;
                return Some(self.gathered(got, true, began));
            }
            tokio::select! {
                _ = self.stop.wait_for(|s| *s) => return None,
                a = self.rx.recv() => {
                    let a = a?;
                    // Read now, not from `expected`: the batch may answer a send made since.
                    let times = self
                        .shared
                        .registry()
                        .get(a.worker_id)
                        .filter(|w| w.sent_version == Some(k))
                        .map_or(1, |w| w.sent_times);
                    let n = self.delivered.1.entry(a.worker_id).or_insert(0);
                    if a.rollout.policy_version != k {
                        self.shared.counters.count(RejectReason::StaleVersion);
                        tracing::debug!(worker_id = a.worker_id, version = a.rollout.policy_version, current = k, "dropping a late batch");
                    } else if *n >= times {
                        self.shared.counters.count(RejectReason::Duplicate);
                    } else {
                        *n += 1;
                        round_at.get_or_insert_with(Instant::now);
                        got.push(a);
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
        Some(self.gathered(got, false, began))
    }

    /// Sends the published version again (sync workers collect once per `PolicyUpdate`).
    fn resend(&self) {
        let current = self.shared.published.borrow().clone();
        self.shared.published.send_replace(current);
    }

    fn gathered(&self, mut accepted: Vec<Accepted>, timed_out: bool, began: Instant) -> Gathered {
        // Deterministic order whatever the arrival order.
        accepted.sort_by_key(|a| (a.worker_id, a.sequence));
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
        self.resend();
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
