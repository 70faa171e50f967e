//! The workers the learner knows: who joined, what they were sent, what they delivered, and
//! when they were last heard from. Plain data behind the service's mutex; no IO, no clocks of its
//! own (callers pass `now`), so it is tested without a network.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::time::{Duration, Instant};

use crate::status::{QuarantineStatus, WorkerState, WorkerStatus};
use crate::validate::RejectReason;

/// One worker stream.
#[derive(Clone, Debug)]
pub struct WorkerEntry {
    /// Name from the Join.
    pub name: String,
    /// Peer address.
    pub addr: Option<SocketAddr>,
    /// Assigned environments.
    pub envs: usize,
    /// 0-based order of the join over the learner's life; seeds derive from it so that the same
    /// joins in the same order get the same seeds (reproducible runs).
    pub join_index: u64,
    /// When the stream was accepted.
    pub joined: Instant,
    /// Last message of any kind.
    pub last_seen: Instant,
    /// Accepted batches.
    pub batches: u64,
    /// Accepted env steps.
    pub env_steps: u64,
    /// Newest policy version sent down the stream.
    pub sent_version: Option<u64>,
    /// How many times `sent_version` was sent: a sync worker collects one batch per
    /// `PolicyUpdate`, and the learner sends a version again to ask for another batch of it.
    pub sent_times: u32,
    /// Policy version of the newest accepted batch.
    pub delivered_version: Option<u64>,
    /// Sequence number of the newest judged batch (accepted or not).
    pub last_sequence: Option<u64>,
    /// Control steps per environment of the batches judged on this stream (accepted or not):
    /// the worker stepped its environments through all of them, so this is where its next
    /// batch starts in its episodes.
    pub steps_judged: u64,
    /// Set when the stream ended.
    pub gone_at: Option<Instant>,
}

impl WorkerEntry {
    /// Whether the stream is still open.
    pub fn is_live(&self) -> bool {
        self.gone_at.is_none()
    }
}

/// A worker name serving a quarantine.
#[derive(Clone, Debug)]
struct Quarantine {
    addr: Option<SocketAddr>,
    since: Instant,
    until: Instant,
    rejects: u32,
    last_reject: String,
}

/// All worker streams, live and recently gone.
#[derive(Debug)]
pub struct Registry {
    workers: BTreeMap<u64, WorkerEntry>,
    joins: u64,
    max_workers: usize,
    /// Refused messages in a row, by worker name (an accepted batch resets it).
    strikes: BTreeMap<String, u32>,
    quarantine: BTreeMap<String, Quarantine>,
}

/// How long a gone worker stays listed in the status.
pub const KEEP_GONE: Duration = Duration::from_secs(120);

impl Registry {
    /// An empty registry that admits at most `max_workers` live workers.
    pub fn new(max_workers: usize) -> Registry {
        Registry {
            workers: BTreeMap::new(),
            joins: 0,
            max_workers,
            strikes: BTreeMap::new(),
            quarantine: BTreeMap::new(),
        }
    }

    /// Notes one refused message from the worker named `name`; after `after` in a row (0: never)
    /// the name is quarantined for `backoff`. Returns true when this strike started a quarantine.
    ///
    /// The key is the Join's name, the only identity a peer has beyond the shared token: a
    /// quarantine is a back-off for a broken or misconfigured worker (which keeps its name), not
    /// access control; the batch checks are what keeps a hostile peer's numbers out.
    pub fn strike(
        &mut self,
        name: &str,
        addr: Option<SocketAddr>,
        why: &str,
        now: Instant,
        after: u32,
        backoff: Duration,
    ) -> bool {
        let n = self.strikes.entry(name.to_string()).or_default();
        *n += 1;
        if after == 0 || *n < after {
            return false;
        }
        let rejects = std::mem::take(n);
        self.quarantine.insert(
            name.to_string(),
            Quarantine {
                addr,
                since: now,
                until: now + backoff,
                rejects,
                last_reject: why.chars().take(200).collect(),
            },
        );
        true
    }

    /// How much longer `name` is quarantined, if it is.
    pub fn quarantined(&mut self, name: &str, now: Instant) -> Option<Duration> {
        self.quarantine.retain(|_, q| q.until > now);
        self.quarantine.get(name).map(|q| q.until - now)
    }

    /// Status rows of the quarantined names.
    pub fn quarantine_statuses(&self, now: Instant) -> Vec<QuarantineStatus> {
        self.quarantine
            .iter()
            .filter(|(_, q)| q.until > now)
            .map(|(name, q)| QuarantineStatus {
                name: name.clone(),
                addr: q.addr.map(|a| a.to_string()),
                rejects: q.rejects,
                last_reject: q.last_reject.clone(),
                since_secs: now.duration_since(q.since).as_secs_f64(),
                remaining_secs: (q.until - now).as_secs_f64(),
            })
            .collect()
    }

    /// Registers a new stream; returns its worker id (ids start at 1 and are never reused).
    pub fn join(
        &mut self,
        name: String,
        addr: Option<SocketAddr>,
        envs: usize,
        now: Instant,
    ) -> Result<(u64, &WorkerEntry), RejectReason> {
        if self.live().count() >= self.max_workers {
            return Err(RejectReason::TooManyWorkers);
        }
        let join_index = self.joins;
        self.joins += 1;
        let id = join_index + 1;
        let entry = WorkerEntry {
            name,
            addr,
            envs,
            join_index,
            joined: now,
            last_seen: now,
            batches: 0,
            env_steps: 0,
            sent_version: None,
            sent_times: 0,
            delivered_version: None,
            last_sequence: None,
            steps_judged: 0,
            gone_at: None,
        };
        self.workers.insert(id, entry);
        self.prune(now);
        Ok((id, &self.workers[&id]))
    }

    /// The entry of `id`.
    pub fn get(&self, id: u64) -> Option<&WorkerEntry> {
        self.workers.get(&id)
    }

    /// Live entries.
    pub fn live(&self) -> impl Iterator<Item = (u64, &WorkerEntry)> {
        self.workers
            .iter()
            .filter(|(_, w)| w.is_live())
            .map(|(id, w)| (*id, w))
    }

    /// Notes a message from `id`.
    pub fn seen(&mut self, id: u64, now: Instant) {
        if let Some(w) = self.workers.get_mut(&id) {
            w.last_seen = now;
        }
    }

    /// Notes that `version` was sent to `id` (once more, if it was the version sent last).
    pub fn sent(&mut self, id: u64, version: u64) {
        if let Some(w) = self.workers.get_mut(&id) {
            if w.sent_version == Some(version) {
                w.sent_times += 1;
            } else {
                w.sent_version = Some(version);
                w.sent_times = 1;
            }
        }
    }

    /// Notes a judged batch's sequence number and its `n_steps` control steps per environment.
    pub fn judged(&mut self, id: u64, sequence: u64, n_steps: usize) {
        if let Some(w) = self.workers.get_mut(&id) {
            w.last_sequence = Some(sequence);
            w.steps_judged = w.steps_judged.saturating_add(n_steps as u64);
        }
    }

    /// Notes an accepted batch.
    pub fn accepted(&mut self, id: u64, version: u64, env_steps: u64) {
        if let Some(w) = self.workers.get_mut(&id) {
            w.batches += 1;
            w.env_steps += env_steps;
            w.delivered_version = Some(version);
            self.strikes.remove(&w.name);
        }
    }

    /// Marks the stream of `id` closed.
    pub fn leave(&mut self, id: u64, now: Instant) {
        if let Some(w) = self.workers.get_mut(&id) {
            w.gone_at.get_or_insert(now);
        }
    }

    /// Live workers that were sent `version`, each with how many times it was sent (the sync
    /// barrier waits for one batch per send).
    pub fn expected_for(&self, version: u64) -> Vec<(u64, u32)> {
        self.live()
            .filter(|(_, w)| w.sent_version == Some(version))
            .map(|(id, w)| (id, w.sent_times))
            .collect()
    }

    /// Live workers whose session has not sent them `version` yet (just joined, or still
    /// forwarding the newest weights): the sync barrier does not call the fleet short while
    /// any is pending, since each is about to be sent `version` and to collect a batch of it.
    pub fn pending_for(&self, version: u64) -> usize {
        self.live()
            .filter(|(_, w)| w.sent_version != Some(version))
            .count()
    }

    /// Forgets workers gone for longer than [`KEEP_GONE`].
    pub fn prune(&mut self, now: Instant) {
        self.workers
            .retain(|_, w| w.gone_at.is_none_or(|t| now.duration_since(t) < KEEP_GONE));
    }

    /// Status rows for the dashboard.
    pub fn statuses(&self, now: Instant) -> Vec<WorkerStatus> {
        self.workers
            .iter()
            .map(|(id, w)| {
                let alive_for = w
                    .gone_at
                    .unwrap_or(now)
                    .duration_since(w.joined)
                    .as_secs_f64();
                let state = if !w.is_live() {
                    WorkerState::Gone
                } else if w.sent_version.is_some() && w.delivered_version == w.sent_version {
                    WorkerState::Waiting
                } else {
                    WorkerState::Collecting
                };
                WorkerStatus {
                    id: *id,
                    name: w.name.clone(),
                    addr: w.addr.map(|a| a.to_string()),
                    envs: w.envs,
                    batches: w.batches,
                    env_steps: w.env_steps,
                    steps_per_sec: if alive_for > 0.0 {
                        w.env_steps as f64 / alive_for
                    } else {
                        0.0
                    },
                    last_seen_secs: now.duration_since(w.last_seen).as_secs_f64(),
                    policy_version: w.sent_version,
                    state,
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_live_worker_not_yet_sent_the_version_is_pending() {
        let now = Instant::now();
        let mut reg = Registry::new(3);
        let (a, _) = reg.join("a".into(), None, 4, now).unwrap();
        let (b, _) = reg.join("b".into(), None, 4, now).unwrap();
        // Just joined: nothing sent yet.
        assert_eq!(reg.pending_for(0), 2);
        reg.sent(a, 0);
        assert_eq!(reg.pending_for(0), 1);
        reg.sent(b, 0);
        assert_eq!(reg.pending_for(0), 0);
        // A new version: pending until each session forwards it; a worker that left is not.
        reg.sent(a, 1);
        assert_eq!(reg.pending_for(1), 1);
        reg.leave(b, now);
        assert_eq!(reg.pending_for(1), 0);
    }

    #[test]
    fn joins_get_fresh_ids_and_the_barrier_tracks_versions() {
        let now = Instant::now();
        let mut reg = Registry::new(2);
        let (a, _) = reg.join("a".into(), None, 4, now).unwrap();
        let (b, _) = reg.join("b".into(), None, 4, now).unwrap();
        assert_eq!((a, b), (1, 2));
        assert_eq!(
            reg.join("c".into(), None, 4, now).unwrap_err(),
            RejectReason::TooManyWorkers
        );
        reg.sent(a, 0);
        reg.sent(b, 0);
        assert_eq!(reg.expected_for(0), vec![(1, 1), (2, 1)]);
        reg.sent(a, 0);
        assert_eq!(reg.expected_for(0), vec![(1, 2), (2, 1)]);
        reg.leave(b, now);
        assert_eq!(reg.expected_for(0), vec![(1, 2)]);
        reg.sent(a, 1);
        assert_eq!(
            (reg.expected_for(0), reg.expected_for(1)),
            (vec![], vec![(1, 1)])
        );
        reg.sent(a, 0);
        let (c, entry) = reg.join("c".into(), None, 4, now).unwrap();
        assert_eq!((c, entry.join_index), (3, 2));
        reg.accepted(a, 0, 100);
        let rows = reg.statuses(now);
        assert_eq!(rows[0].state, WorkerState::Waiting);
        assert_eq!(rows[1].state, WorkerState::Gone);
        reg.prune(now + KEEP_GONE);
        assert!(reg.get(b).is_none());
    }

    #[test]
    fn repeated_rejects_quarantine_a_name_for_the_backoff() {
        let now = Instant::now();
        let backoff = Duration::from_secs(30);
        let mut reg = Registry::new(4);
        let (a, _) = reg.join("bad".into(), None, 4, now).unwrap();
        assert!(!reg.strike("bad", None, "shape", now, 3, backoff));
        // An accepted batch in between starts the count again.
        reg.accepted(a, 0, 10);
        assert!(!reg.strike("bad", None, "shape", now, 3, backoff));
        assert!(!reg.strike("bad", None, "shape", now, 3, backoff));
        assert!(reg.quarantined("bad", now).is_none());
        assert!(reg.strike("bad", None, "inconsistent", now, 3, backoff));
        assert_eq!(reg.quarantined("bad", now), Some(backoff));
        assert!(reg.quarantined("good", now).is_none());
        let rows = reg.quarantine_statuses(now + Duration::from_secs(10));
        assert_eq!(rows.len(), 1);
        assert_eq!((rows[0].name.as_str(), rows[0].rejects), ("bad", 3));
        assert_eq!(rows[0].last_reject, "inconsistent");
        assert!((rows[0].remaining_secs - 20.0).abs() < 1e-9);
        assert!(reg.quarantined("bad", now + backoff).is_none());
        assert!(reg.quarantine_statuses(now + backoff).is_empty());
        // 0 disables the quarantine.
        for _ in 0..10 {
            assert!(!reg.strike("x", None, "shape", now, 0, backoff));
        }
    }
}
