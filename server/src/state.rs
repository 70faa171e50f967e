//! The learner's shared state, as mini-redis keeps its `Db`: what every session task, the
//! trainer's batch source ([`crate::gather`]) and the run ([`crate::serve`]) hold one
//! `Arc<`[`Shared`]`>` of.
//!
//! - [`Shared`]: the run's distributed settings, the [`AssignmentTemplate`] every Join is
//!   answered from, the reject [`Counters`], the worker [`Registry`], the watch of the newest
//!   [`Published`] version, the bounded channel of [`Accepted`] batches to the trainer, the
//!   shutdown flag, the [`PolicyHistory`] batches are re-scored with, and what the streams
//!   authenticate with.
//! - [`PolicyHistory`]: the weights of the versions batches are still accepted from.
//!
//! It holds data and the two locks' accessors, no behaviour of a session: what a stream does
//! with it is [`crate::service`]'s, how batches are gathered into an update [`crate::gather`]'s.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex};

use learner::{Policy, Rollout};
use prost::bytes::Bytes;
use tokio::sync::{mpsc, watch};

use crate::auth::Credentials;
use crate::registry::Registry;
use crate::status::Counters;
use run::config::DistributedConfig;

/// A policy version as published by the trainer (watched by every session).
#[derive(Clone, Debug)]
pub struct Published {
    /// The version.
    pub version: u64,
    /// `PolicyWeights::to_bytes`, shared by all sessions without copying.
    pub weights: Bytes,
    /// Training is over: sessions send `Finished` and close.
    pub finished: bool,
}

/// A batch that passed validation, on its way to the trainer.
#[derive(Debug)]
pub struct Accepted {
    /// Sender.
    pub worker_id: u64,
    /// The sender's sequence number.
    pub sequence: u64,
    /// The experience.
    pub rollout: Rollout,
}

/// What every assignment shares.
#[derive(Clone, Debug)]
pub struct AssignmentTemplate {
    /// `Scenario::to_toml_string`.
    pub scenario_toml: String,
    /// Environments per worker (capped by the worker's `max_envs`).
    pub n_envs: usize,
    /// Steps per batch.
    pub rollout_steps: usize,
    /// Fewest environments a worker must host for its batch to fill an update's minibatches.
    pub min_envs: usize,
    /// The policy's input length (`sim::Scenario::policy_obs_dim`: of one env, or of one AV
    /// over agents).
    pub obs_dim: usize,
    /// The policy's output length (`sim::Scenario::policy_act_dim`).
    pub act_dim: usize,
    /// Batches are over agents (`sim::Scenario::is_agent_mode`).
    pub agents: bool,
    /// Master seed; worker seeds derive from it, `start_version` and the join index
    /// (`learner::stream_seeds`, as `learner train --local` seeds its collectors).
    pub seed: u64,
    /// The learner's version when this process started (0, or the version resumed at).
    pub start_version: u64,
    /// Bounds of one step's reward in the scenario (`sim::Scenario::reward_range`).
    pub reward_range: (f64, f64),
    /// The scenario's episode length in control steps.
    pub episode_steps: u32,
}

/// The weights of the versions the learner still accepts batches of (the newest
/// `max_policy_lag + 1`), built from the published bytes by the workers' own
/// [`Policy::from_bytes`], so a batch is re-scored with exactly the policy its worker ran.
#[derive(Default)]
pub struct PolicyHistory {
    keep: usize,
    versions: VecDeque<(u64, Arc<Policy>)>,
}

impl PolicyHistory {
    /// Keeps the newest `keep` versions (at least one).
    pub fn new(keep: usize) -> PolicyHistory {
        PolicyHistory {
            keep: keep.max(1),
            versions: VecDeque::new(),
        }
    }

    /// Adds (or replaces) `version`, forgetting the oldest beyond the bound.
    pub fn insert(&mut self, version: u64, policy: Arc<Policy>) {
        self.versions.retain(|(v, _)| *v != version);
        self.versions.push_back((version, policy));
        self.versions.make_contiguous().sort_by_key(|(v, _)| *v);
        while self.versions.len() > self.keep {
            self.versions.pop_front();
        }
    }

    /// The weights of `version`, if still kept.
    pub fn get(&self, version: u64) -> Option<Arc<Policy>> {
        self.versions
            .iter()
            .find(|(v, _)| *v == version)
            .map(|(_, p)| p.clone())
    }

    /// The versions kept, oldest first.
    pub fn versions(&self) -> Vec<u64> {
        self.versions.iter().map(|(v, _)| *v).collect()
    }
}

/// State shared by the sessions and the trainer.
pub struct Shared {
    /// Distributed settings.
    pub dist: DistributedConfig,
    /// Assignment parameters.
    pub template: AssignmentTemplate,
    /// Rejects by reason.
    pub counters: Arc<Counters>,
    /// Workers.
    pub registry: Mutex<Registry>,
    /// Newest version; sessions subscribe.
    pub published: watch::Sender<Published>,
    /// Accepted batches to the trainer (bounded: a slow trainer back-pressures the streams).
    pub batches: mpsc::Sender<Accepted>,
    /// Becomes true when the service shuts down.
    pub shutdown: watch::Receiver<bool>,
    /// Weights of the versions batches are still accepted from.
    pub policies: Mutex<PolicyHistory>,
    /// What the streams authenticated with (a session watches a tokens file for revocations).
    pub credentials: Credentials,
    /// Mutual TLS: every stream presented a client certificate from the client CA, and a Join's
    /// name must be one of its DNS names.
    pub client_certs: bool,
}

impl Shared {
    /// Locks the registry (a poisoned lock is still usable: the data is plain counters).
    pub fn registry(&self) -> std::sync::MutexGuard<'_, Registry> {
        self.registry.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Locks the policy history.
    pub fn policies(&self) -> std::sync::MutexGuard<'_, PolicyHistory> {
        self.policies.lock().unwrap_or_else(|p| p.into_inner())
    }
}
