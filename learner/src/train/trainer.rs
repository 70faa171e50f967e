//! The loop itself: [`Trainer::run`] over a [`BatchSource`], what it reports to an [`Observer`]
//! ([`UpdateReport`], [`FailedUpdate`]), its [`Limits`] and its failure policy (a failed update
//! drops its batches, keeps the version and asks the source for new ones; `max_failed_updates`
//! in a row stop the run with a checkpoint of the last good version).

use super::episodes::EpisodeMeans;
use super::eval::{evaluate_policy, mean_return};
use crate::checkpoint::{CheckpointError, CheckpointMeta, CheckpointStore};
use crate::collect::CollectError;
use crate::config::TrainConfig;
use crate::policy::Policy;
use crate::ppo::{LearnerError, PpoLearner, UpdateStats};
use crate::rollout::Rollout;
use crate::weights::{PolicyWeights, WeightsError};
use serde::{Deserialize, Serialize};
use sim::{EpisodeSummary, Scenario};
use std::collections::VecDeque;
use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Anything that stops the training loop.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// The PPO learner refused its configuration, or an update failed in a way that is not the
    /// batches' fault.
    #[error(transparent)]
    Learner(#[from] LearnerError),
    /// Saving or loading a checkpoint failed.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// In-process collection failed.
    #[error(transparent)]
    Collect(#[from] CollectError),
    /// The simulator refused something (scenario, evaluation).
    #[error("simulator: {0}")]
    Sim(String),
    /// The checkpoint does not fit the scenario, or the weights cannot be published.
    #[error(transparent)]
    Weights(#[from] WeightsError),
    /// The batch source failed (its own words).
    #[error("{0}")]
    Source(String),
    /// The observer failed (writing the run directory, say).
    #[error("{0}")]
    Observer(String),
    /// Too many PPO updates in a row failed.
    #[error(
        "{failed} PPO updates in a row failed (max_failed_updates = {failed}); the last: {last}. \
         Their batches passed every check, so the configuration (learning rate, clipping) is the likely cause; \
         a checkpoint of the last good version was saved"
    )]
    UpdatesFailed {
        /// Failed updates in a row.
        failed: u32,
        /// The last failure.
        last: String,
    },
}

/// Where one batch came from (one line of `batches` in updates.jsonl).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BatchRecord {
    /// The worker that sent it (the collector's index + 1 in this process).
    pub worker_id: u64,
    /// The sender's sequence number of the batch.
    pub sequence: u64,
    /// The policy version that produced it.
    pub policy_version: u64,
    /// Env steps in it.
    pub env_steps: u64,
}

/// One rollout batch and where it came from.
#[derive(Clone, Debug)]
pub struct Batch {
    /// Who sent it.
    pub record: BatchRecord,
    /// The samples.
    pub rollout: Rollout,
}

/// The batches of one update, as a [`BatchSource`] gathered them.
#[derive(Clone, Debug, Default)]
pub struct Gathered {
    /// In a deterministic order (by worker id, then sequence).
    pub batches: Vec<Batch>,
    /// The source stopped waiting before it had `batches_per_update` (a vanished worker).
    pub timed_out: bool,
    /// Time spent gathering.
    pub wait: Duration,
    /// Sources (workers, collectors) alive when the batches were gathered.
    pub live_sources: usize,
}

/// Where the training loop's batches come from.
///
/// The loop calls [`publish`](BatchSource::publish) with the learner's weights before the first
/// [`gather`](BatchSource::gather) and after every successful update, and
/// [`republish`](BatchSource::republish) after an update failed (its batches were dropped).
pub trait BatchSource {
    /// Blocks until the batches of the next update are in (`batches_per_update` of them, or
    /// fewer when the source stopped waiting, said in [`Gathered::timed_out`]); `version` is the
    /// learner's current version. `Ok(None)`: stop training (a shutdown).
    fn gather(&mut self, version: u64) -> Result<Option<Gathered>, TrainError>;
    /// Makes `weights` the policy the next batches are collected with.
    fn publish(&mut self, weights: &PolicyWeights) -> Result<(), TrainError>;
    /// The last update failed and its batches were dropped: collect new ones with the same
    /// version.
    fn republish(&mut self) -> Result<(), TrainError> {
        Ok(())
    }
}

/// What the loop reports after every update (one line of updates.jsonl).
#[derive(Clone, Debug, Serialize)]
pub struct UpdateReport {
    /// Version after the update (= updates applied since the run began).
    pub version: u64,
    /// Version before the update (the one the batches were gathered for).
    pub from_version: u64,
    /// Env steps used so far (including before a resume).
    pub env_steps: u64,
    /// Updates done by this process.
    pub updates: u64,
    /// Seconds since this process started training.
    pub elapsed_secs: f64,
    /// Seconds of the whole run, including time before a resume.
    pub wall_time_s: f64,
    /// Env steps used by this process per second of `elapsed_secs`.
    pub env_steps_per_sec: f64,
    /// Seconds spent gathering this update's batches.
    pub wait_secs: f64,
    /// Seconds spent in the PPO update.
    pub update_secs: f64,
    /// The source stopped waiting before it had every batch.
    pub timed_out: bool,
    /// Sources alive at the time of the update.
    pub live_workers: usize,
    /// The batches used.
    pub batches: Vec<BatchRecord>,
    /// PPO diagnostics.
    pub stats: UpdateStats,
    /// Means of the episodes that finished in these batches (all zero when none did).
    pub episodes: EpisodeMeans,
    /// Mean return of the last (up to) 32 finished training episodes (stochastic policy), a
    /// running mean across updates; `None` before the first episode ends.
    pub mean_episode_return: Option<f64>,
    /// The checkpoint score, when this update was checkpointed.
    pub eval_return: Option<f64>,
    /// The weights this update published (for evaluations beside training; not in updates.jsonl).
    #[serde(skip)]
    pub weights: Arc<PolicyWeights>,
}

impl UpdateReport {
    /// This update's episode means, `None` when no episode finished in its batches.
    pub fn finished_episodes(&self) -> Option<&EpisodeMeans> {
        (self.episodes.episodes > 0).then_some(&self.episodes)
    }
}

/// An update that failed (the batches were dropped, the version kept).
#[derive(Clone, Debug)]
pub struct FailedUpdate {
    /// The version that was kept.
    pub version: u64,
    /// Why the update failed.
    pub error: String,
    /// The dropped batches.
    pub batches: Vec<BatchRecord>,
    /// Failed updates in a row, this one included.
    pub failed_in_a_row: u32,
    /// The limit that stops the run.
    pub max_failed_updates: u32,
}

/// What watches the loop: after every update, after a failed one, after a checkpoint.
pub trait Observer {
    /// After every successful update (and its checkpoint, when one was due).
    fn on_update(&mut self, report: &UpdateReport) -> Result<(), TrainError>;
    /// After an update failed; the loop then stops or asks for new batches.
    fn on_failed_update(&mut self, _failure: &FailedUpdate) -> Result<(), TrainError> {
        Ok(())
    }
    /// After a checkpoint was saved.
    fn on_checkpoint(&mut self, _version: u64, _path: &Path) {}
}

impl<F: FnMut(&UpdateReport)> Observer for F {
    fn on_update(&mut self, report: &UpdateReport) -> Result<(), TrainError> {
        self(report);
        Ok(())
    }
}

/// Limits of a run besides its env-step budget.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Limits {
    /// Stop after this many updates by this process (0: no limit).
    pub max_updates: u64,
    /// Stop with an error after this many failed updates in a row.
    pub max_failed_updates: u32,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_updates: 0,
            max_failed_updates: 5,
        }
    }
}

/// How a run ended.
#[derive(Clone, Debug)]
pub struct TrainOutcome {
    /// Final policy.
    pub weights: PolicyWeights,
    /// Updates applied since the run began (the policy version at the end).
    pub updates: u64,
    /// Updates done by this process (fewer after a resume).
    pub updates_here: u64,
    /// Env steps consumed (including before a resume).
    pub env_steps: u64,
    /// Seconds of the whole run, including time before a resume.
    pub wall_time_s: f64,
    /// Diagnostics of the last update (default if none ran).
    pub last_stats: UpdateStats,
    /// Deterministic evaluation of the final policy on `eval_episodes` fixed seeds.
    pub final_eval: Vec<EpisodeSummary>,
    /// The budget was spent (false: the source stopped the run, a shutdown).
    pub finished: bool,
}

/// The learner of a run, its checkpoints and its evaluation seeds: what [`Trainer::run`] drives.
pub struct Trainer {
    cfg: TrainConfig,
    scenario: Scenario,
    learner: PpoLearner,
    store: Option<CheckpointStore>,
    /// Wall time of the run before this process (from the checkpoint resumed).
    wall_before: f64,
    eval_seeds: Vec<u64>,
}

impl Trainer {
    /// A fresh learner for `cfg` on `scenario` (with the run's reward applied,
    /// [`TrainConfig::scenario_for_training`]), or, with `resume` and a store holding
    /// checkpoints, the newest one that loads. A store of unreadable checkpoints is an error
    /// naming them, never a silent fresh start; a checkpoint for other dimensions is an error.
    pub fn new(
        cfg: &TrainConfig,
        scenario: Scenario,
        store: Option<CheckpointStore>,
        resume: bool,
    ) -> Result<Trainer, TrainError> {
        cfg.validate().map_err(LearnerError::from)?;
        let scenario = cfg.scenario_for_training(scenario);
        let resumed = match (&store, resume) {
            (Some(s), true) => PpoLearner::load_resumable(s)?,
            _ => None,
        };
        let (learner, wall_before) = match resumed {
            Some(r) => {
                if !r.skipped.is_empty() {
                    let names: Vec<String> = r
                        .skipped
                        .iter()
                        .map(|(p, _)| p.display().to_string())
                        .collect();
                    tracing::warn!(checkpoint = %r.path.display(), unreadable = ?names, "the newest checkpoint does not load; resuming from the newest one that does");
                }
                tracing::info!(
                    version = r.learner.version(),
                    env_steps = r.learner.env_steps(),
                    checkpoint = %r.path.display(),
                    "resumed from checkpoint"
                );
                (r.learner, r.meta.wall_time_s)
            }
            None => {
                if resume && let Some(s) = &store {
                    tracing::warn!(dir = %s.dir().display(), "resume: no checkpoint found, starting fresh");
                }
                (
                    PpoLearner::new(
                        cfg.resolved_ppo(),
                        scenario.policy_obs_dim(),
                        scenario.policy_act_dim(),
                        cfg.seed,
                    )?,
                    0.0,
                )
            }
        };
        if learner.obs_dim() != scenario.policy_obs_dim()
            || learner.act_dim() != scenario.policy_act_dim()
        {
            return Err(WeightsError::Mismatch(format!(
                "checkpoint has obs_dim {}, act_dim {}; scenario `{}` has {}, {}",
                learner.obs_dim(),
                learner.act_dim(),
                scenario.name(),
                scenario.policy_obs_dim(),
                scenario.policy_act_dim()
            ))
            .into());
        }
        let eval_seeds = (0..cfg.eval_episodes as u64)
            .map(|i| cfg.eval_seed + i)
            .collect();
        Ok(Trainer {
            cfg: cfg.clone(),
            scenario,
            learner,
            store,
            wall_before,
            eval_seeds,
        })
    }

    /// The learner (its version and weights before the run starts).
    pub fn learner(&self) -> &PpoLearner {
        &self.learner
    }

    /// The scenario trained on.
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// Deterministic evaluation of `weights` on the run's evaluation seeds.
    fn evaluate(&self, weights: &PolicyWeights) -> Result<Vec<EpisodeSummary>, TrainError> {
        let policy = Policy::from_weights(weights)?;
        evaluate_policy(&self.scenario, &policy, &self.eval_seeds)
            .map_err(|e| TrainError::Sim(e.to_string()))
    }

    /// Saves a checkpoint scored `score`; `None` without a store.
    fn checkpoint(
        &self,
        score: Option<f64>,
        wall_time_s: f64,
        observer: &mut dyn Observer,
    ) -> Result<(), TrainError> {
        let Some(store) = &self.store else {
            return Ok(());
        };
        let meta = CheckpointMeta::new(
            self.learner.env_steps(),
            vec![self.cfg.seed, self.cfg.eval_seed],
            wall_time_s,
            score,
            Some(self.cfg.to_toml_string()),
        );
        let path = self.learner.save_checkpoint(store, &meta)?;
        tracing::info!(version = self.learner.version(), path = %path.display(), "checkpoint saved");
        observer.on_checkpoint(self.learner.version(), &path);
        Ok(())
    }

    /// Trains until `total_env_steps` (or `limits.max_updates`) is reached or the source stops
    /// the run; checkpoints every `checkpoint_every` updates and at the end.
    pub fn run(
        mut self,
        source: &mut dyn BatchSource,
        limits: Limits,
        observer: &mut dyn Observer,
    ) -> Result<TrainOutcome, TrainError> {
        let started = Instant::now();
        let wall_before = self.wall_before;
        let wall = move || wall_before + started.elapsed().as_secs_f64();
        let mut weights = self.learner.weights();
        source.publish(&weights)?;
        let mut recent: VecDeque<f64> = VecDeque::with_capacity(32);
        let mut last_stats = UpdateStats::default();
        let mut last_saved = None;
        let mut updates = 0u64;
        let mut steps_here = 0u64;
        let mut failed_in_a_row = 0u32;
        let done = |learner: &PpoLearner, updates: u64| {
            learner.env_steps() >= self.cfg.total_env_steps
                || (limits.max_updates > 0 && updates >= limits.max_updates)
        };
        let mut finished = true;
        while !done(&self.learner, updates) {
            let from_version = self.learner.version();
            let Some(gathered) = source.gather(from_version)? else {
                finished = false;
                break;
            };
            let records: Vec<BatchRecord> =
                gathered.batches.iter().map(|b| b.record.clone()).collect();
            let episodes = EpisodeMeans::of(
                gathered
                    .batches
                    .iter()
                    .flat_map(|b| b.rollout.episodes.iter()),
            );
            let rollouts: Vec<Rollout> = gathered.batches.into_iter().map(|b| b.rollout).collect();
            let t0 = Instant::now();
            let result = self.learner.update(&rollouts);
            let update_secs = t0.elapsed().as_secs_f64();
            let stats = match result {
                Ok(stats) => stats,
                Err(e) => {
                    // PpoLearner::update is transactional: the learner is still `from_version`.
                    failed_in_a_row += 1;
                    let failure = FailedUpdate {
                        version: from_version,
                        error: e.to_string(),
                        batches: records,
                        failed_in_a_row,
                        max_failed_updates: limits.max_failed_updates,
                    };
                    tracing::warn!(version = from_version, error = %e, failed_in_a_row, max_failed_updates = limits.max_failed_updates, "PPO update failed: dropped its batches, keeping the version");
                    observer.on_failed_update(&failure)?;
                    if failed_in_a_row >= limits.max_failed_updates {
                        tracing::error!(
                            version = from_version,
                            failed = failed_in_a_row,
                            "too many PPO updates in a row failed; saving a checkpoint of the last good version and stopping"
                        );
                        self.checkpoint(None, wall(), observer)?;
                        return Err(TrainError::UpdatesFailed {
                            failed: failed_in_a_row,
                            last: failure.error,
                        });
                    }
                    source.republish()?;
                    continue;
                }
            };
            failed_in_a_row = 0;
            updates += 1;
            last_stats = stats;
            steps_here += records.iter().map(|r| r.env_steps).sum::<u64>();
            weights = self.learner.weights();
            source.publish(&weights)?;
            for b in &rollouts {
                for e in &b.episodes {
                    if recent.len() == 32 {
                        recent.pop_front();
                    }
                    recent.push_back(e.episode_return);
                }
            }
            let mean_episode_return =
                (!recent.is_empty()).then(|| recent.iter().sum::<f64>() / recent.len() as f64);
            let version = self.learner.version();
            let every = self.cfg.checkpoint_every;
            let mut eval_return = None;
            if self.store.is_some() && every > 0 && version.is_multiple_of(every) {
                let eval = self.evaluate(&weights)?;
                eval_return = if eval.is_empty() {
                    mean_episode_return
                } else {
                    Some(mean_return(&eval))
                };
                self.checkpoint(eval_return, wall(), observer)?;
                last_saved = Some(version);
            }
            let elapsed = started.elapsed().as_secs_f64();
            let report = UpdateReport {
                version,
                from_version,
                env_steps: self.learner.env_steps(),
                updates,
                elapsed_secs: elapsed,
                wall_time_s: wall(),
                env_steps_per_sec: steps_here as f64 / elapsed.max(1e-9),
                wait_secs: gathered.wait.as_secs_f64(),
                update_secs,
                timed_out: gathered.timed_out,
                live_workers: gathered.live_sources,
                batches: records,
                stats,
                episodes,
                mean_episode_return,
                eval_return,
                weights: Arc::new(weights.clone()),
            };
            observer.on_update(&report)?;
        }
        let final_eval = self.evaluate(&weights)?;
        if last_saved != Some(self.learner.version()) {
            let score = if final_eval.is_empty() {
                (!recent.is_empty()).then(|| recent.iter().sum::<f64>() / recent.len() as f64)
            } else {
                Some(mean_return(&final_eval))
            };
            self.checkpoint(score, wall(), observer)?;
        }
        Ok(TrainOutcome {
            weights,
            updates: self.learner.version(),
            updates_here: updates,
            env_steps: self.learner.env_steps(),
            wall_time_s: wall(),
            last_stats,
            final_eval,
            finished,
        })
    }
}
