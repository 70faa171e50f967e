//! The training loop, written once: [`Trainer::run`] turns batches from a [`BatchSource`] into
//! PPO updates, publishes each new version back to the source, checkpoints and scores, and tells
//! an [`Observer`] what happened.
//!
//! Where the batches come from is the only thing that differs between the two ways to train:
//! - [`LocalSource`] collects them in this process: `batches_per_update` collectors of `n_envs`
//!   environments each, on threads of their own, seeded exactly as the learner service seeds the
//!   workers that join it ([`stream_seeds`]), so `learner train --local` trains on the batches
//!   the default distributed run would gather;
//! - the learner service's source (`server::gather`) waits for the workers' batches (the sync
//!   barrier or the async lag window) and pushes each version to them over gRPC.
//!
//! One update uses `batches_per_update` batches of `n_envs x rollout_steps` samples on both
//! paths ([`TrainConfig::batches_per_update`]). The loop, the update, the checkpoint score (the
//! mean deterministic return on `eval_episodes` fixed seeds, or the recent training episodes'
//! mean return when `eval_episodes = 0`), the failure policy (a failed update drops its batches,
//! keeps the version and asks the source for new ones; `max_failed_updates` in a row stop the
//! run with a checkpoint of the last good version) and the [`UpdateReport`] are the same.
//!
//! [`train_local`] / [`train_local_with`] are the loop over a [`LocalSource`] with checkpoints in
//! `<run_dir>/checkpoints`; tests, benchmarks and `learner paper` use them.
//!
//! Resume: the learner's state (parameters, Adam, normalisers, shuffling RNG, version, env steps)
//! is restored exactly from the newest good checkpoint ([`Trainer::new`]); the environments are
//! not (a `VecEnv` mid-episode has no saved state), so they restart with fresh seeds derived from
//! the master seed and the version the run resumed at.

use crate::checkpoint::{CheckpointError, CheckpointMeta, CheckpointStore};
use crate::collect::{CollectError, Collector};
use crate::config::TrainConfig;
use crate::policy::{ActBatch, Policy};
use crate::ppo::{LearnerError, PpoLearner, UpdateStats};
use crate::rollout::Rollout;
use crate::weights::{PolicyWeights, WeightsError};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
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

/// Means of the episodes that finished in one update's batches (all zero for none: see
/// [`EpisodeMeans::of_finished`] for an `Option`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EpisodeMeans {
    /// Episodes averaged.
    pub episodes: usize,
    /// Mean episode return.
    pub episode_return: f64,
    /// Mean of avg_flux.
    pub avg_flux: f64,
    /// Mean of min_flux.
    pub min_flux: f64,
    /// Mean of ego_speed.
    pub ego_speed: f64,
    /// Mean of avg_speed.
    pub avg_speed: f64,
    /// Mean of speed_tv.
    pub speed_tv: f64,
    /// Mean of speed_std (the standard deviation of speed across vehicles).
    #[serde(default)]
    pub speed_std: f64,
    /// Mean of cell_speed_std (the cell-based, density-weighted standard deviation of speed).
    #[serde(default, alias = "vehicle_speed_std")]
    pub cell_speed_std: f64,
    /// Mean of travel_time (road and entrance queue, scenario units).
    #[serde(default)]
    pub travel_time: f64,
    /// Mean of delay against free flow (scenario units).
    #[serde(default)]
    pub delay: f64,
    /// Mean of vehicles_served.
    #[serde(default)]
    pub vehicles_served: f64,
    /// Mean of fuel (litres, per vehicle).
    #[serde(default)]
    pub fuel: f64,
    /// Mean of cell_fuel (litres, from the fields).
    #[serde(default)]
    pub cell_fuel: f64,
    /// Mean of spatial_speed_std (the spatial, unweighted standard deviation of speed).
    #[serde(default)]
    pub spatial_speed_std: f64,
    /// Mean of throughput (the flux through the exit).
    #[serde(default)]
    pub throughput: f64,
    /// Mean of queue_end (the entrance queue at the end of the episode).
    #[serde(default)]
    pub queue_end: f64,
    /// Mean of fuel_per_100km (litres per 100 vehicle-km, per vehicle).
    #[serde(default)]
    pub fuel_per_100km: f64,
    /// Mean of cell_fuel_per_100km (litres per 100 vehicle-km, from the fields).
    #[serde(default)]
    pub cell_fuel_per_100km: f64,
}

impl EpisodeMeans {
    /// Means of `episodes` (all zero for none).
    pub fn of<'a>(episodes: impl IntoIterator<Item = &'a EpisodeSummary>) -> EpisodeMeans {
        let mut m = EpisodeMeans::default();
        for e in episodes {
            m.episodes += 1;
            m.episode_return += e.episode_return;
            m.avg_flux += e.avg_flux;
            m.min_flux += e.min_flux;
            m.ego_speed += e.ego_speed;
            m.avg_speed += e.avg_speed;
            m.speed_tv += e.speed_tv;
            m.speed_std += e.speed_std;
            m.cell_speed_std += e.cell_speed_std;
            m.travel_time += e.travel_time;
            m.delay += e.delay;
            m.vehicles_served += e.vehicles_served;
            m.fuel += e.fuel;
            m.cell_fuel += e.cell_fuel;
            m.spatial_speed_std += e.spatial_speed_std;
            m.throughput += e.throughput;
            m.queue_end += e.queue_end;
            m.fuel_per_100km += e.fuel_per_100km;
            m.cell_fuel_per_100km += e.cell_fuel_per_100km;
        }
        if m.episodes > 0 {
            let n = m.episodes as f64;
            m.episode_return /= n;
            m.avg_flux /= n;
            m.min_flux /= n;
            m.ego_speed /= n;
            m.avg_speed /= n;
            m.speed_tv /= n;
            m.speed_std /= n;
            m.cell_speed_std /= n;
            m.travel_time /= n;
            m.delay /= n;
            m.vehicles_served /= n;
            m.fuel /= n;
            m.cell_fuel /= n;
            m.spatial_speed_std /= n;
            m.throughput /= n;
            m.queue_end /= n;
            m.fuel_per_100km /= n;
            m.cell_fuel_per_100km /= n;
        }
        m
    }

    /// Means of `episodes`, `None` for none.
    pub fn of_finished<'a>(
        episodes: impl IntoIterator<Item = &'a EpisodeSummary>,
    ) -> Option<EpisodeMeans> {
        Some(EpisodeMeans::of(episodes)).filter(|m| m.episodes > 0)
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

/// Runs every seed's episode with `controller(obs, actions)` and returns their summaries.
/// `actions` arrives pre-filled with each AV's configured speed (see `sim::run_episode`).
pub fn evaluate(
    scenario: &Scenario,
    controller: &mut dyn FnMut(&[f32], &mut [f32]),
    seeds: &[u64],
) -> Result<Vec<EpisodeSummary>, sim::ActionError> {
    seeds
        .iter()
        .map(|&s| sim::run_episode(scenario, s, controller).map(|r| r.summary))
        .collect()
}

/// Deterministic controller (action = the Gaussian's mean, clipped to [0, 1]) for [`evaluate`].
/// An observation the policy refuses (NaN) leaves the pre-filled default speeds.
pub fn deterministic_controller(policy: &Policy) -> impl FnMut(&[f32], &mut [f32]) + '_ {
    let mut buf = ActBatch::new();
    move |obs, actions| {
        if policy.mean_actions(obs, &mut buf).is_ok() {
            actions.copy_from_slice(&buf.env_actions);
        }
    }
}

/// Mean episode return of a set of summaries (NaN when empty).
pub fn mean_return(episodes: &[EpisodeSummary]) -> f64 {
    episodes.iter().map(|e| e.episode_return).sum::<f64>() / episodes.len() as f64
}

/// The environment and action-noise seeds of collection stream `index` of a run with master
/// seed `seed` that (re)started at policy version `start_version`. Stream 0 is the run's base
/// stream, `(splitmix64(seed ^ splitmix64(v)), splitmix64((seed + 1) ^ splitmix64(v + 7)))`
/// (the seeds single-process training has always used, so its results reproduce); stream
/// `i > 0` is the SplitMix64 output function of each base seed xor `i` times the generator's
/// gamma (`sim::splitmix64_mix`). The learner service gives the worker that joined i-th stream
/// i, [`LocalSource`] its i-th collector; a resumed run (a later `start_version`) does not
/// replay the episodes the run began with. Action noise is a `ChaCha8Rng` on both paths.
pub fn stream_seeds(seed: u64, start_version: u64, index: u64) -> (u64, u64) {
    let env = sim::splitmix64(seed ^ sim::splitmix64(start_version));
    let action =
        sim::splitmix64(seed.wrapping_add(1) ^ sim::splitmix64(start_version.wrapping_add(7)));
    if index == 0 {
        return (env, action);
    }
    let offspring =
        |base: u64| sim::splitmix64_mix(base ^ index.wrapping_mul(sim::SPLITMIX64_GAMMA));
    (offspring(env), offspring(action))
}

/// One in-process collector: environments, action noise, a reusable rollout.
struct Stream {
    collector: Collector,
    rng: ChaCha8Rng,
    sequence: u64,
}

/// Batches collected in this process: `batches_per_update` collectors of `n_envs` environments,
/// each on a thread of its own during a gather (as many workers would run side by side).
pub struct LocalSource {
    streams: Vec<Stream>,
    rollout_steps: usize,
    policy: Option<Arc<Policy>>,
}

impl LocalSource {
    /// The collectors of `cfg` on `scenario` for a run (re)starting at `start_version`.
    pub fn new(cfg: &TrainConfig, scenario: &Scenario, start_version: u64) -> LocalSource {
        let streams = (0..cfg.batches_per_update as u64)
            .map(|i| {
                let (env_seed, action_seed) = stream_seeds(cfg.seed, start_version, i);
                Stream {
                    collector: Collector::new(scenario, cfg.n_envs, env_seed),
                    rng: ChaCha8Rng::seed_from_u64(action_seed),
                    sequence: 0,
                }
            })
            .collect();
        LocalSource {
            streams,
            rollout_steps: cfg.rollout_steps,
            policy: None,
        }
    }
}

impl BatchSource for LocalSource {
    fn gather(&mut self, version: u64) -> Result<Option<Gathered>, TrainError> {
        let began = Instant::now();
        let policy = self
            .policy
            .clone()
            .ok_or_else(|| TrainError::Source("gather before the first publish".into()))?;
        let steps = self.rollout_steps;
        let collect = |s: &mut Stream| -> Result<Rollout, CollectError> {
            let mut rollout = Rollout::default();
            s.collector
                .collect(&policy, steps, &mut s.rng, &mut rollout)?;
            s.sequence += 1;
            Ok(rollout)
        };
        let rollouts: Vec<Result<Rollout, CollectError>> = match self.streams.as_mut_slice() {
            [one] => vec![collect(one)],
            many => std::thread::scope(|scope| {
                let handles: Vec<_> = many
                    .iter_mut()
                    .map(|s| scope.spawn(|| collect(s)))
                    .collect();
                handles
                    .into_iter()
                    .map(|h| h.join().expect("a collector thread panicked"))
                    .collect()
            }),
        };
        let mut batches = Vec::with_capacity(rollouts.len());
        for (i, (rollout, stream)) in rollouts.into_iter().zip(&self.streams).enumerate() {
            let rollout = rollout?;
            batches.push(Batch {
                record: BatchRecord {
                    worker_id: i as u64 + 1,
                    sequence: stream.sequence,
                    policy_version: version,
                    env_steps: rollout.samples() as u64,
                },
                rollout,
            });
        }
        Ok(Some(Gathered {
            live_sources: batches.len(),
            batches,
            timed_out: false,
            wait: began.elapsed(),
        }))
    }

    fn publish(&mut self, weights: &PolicyWeights) -> Result<(), TrainError> {
        self.policy = Some(Arc::new(Policy::from_weights(weights)?));
        Ok(())
    }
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
                        scenario.obs_dim(),
                        scenario.act_dim(),
                        cfg.seed,
                    )?,
                    0.0,
                )
            }
        };
        if learner.obs_dim() != scenario.obs_dim() || learner.act_dim() != scenario.act_dim() {
            return Err(WeightsError::Mismatch(format!(
                "checkpoint has obs_dim {}, act_dim {}; scenario `{}` has {}, {}",
                learner.obs_dim(),
                learner.act_dim(),
                scenario.name(),
                scenario.obs_dim(),
                scenario.act_dim()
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
        evaluate(
            &self.scenario,
            &mut deterministic_controller(&policy),
            &self.eval_seeds,
        )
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

/// Trains PPO on `cfg.scenario` (a built-in name or a scenario file) in this process. With
/// `run_dir`, resumes from and writes checkpoints to `<run_dir>/checkpoints`. `on_update` is
/// called after every update.
pub fn train_local(
    cfg: &TrainConfig,
    run_dir: Option<&Path>,
    on_update: &mut dyn FnMut(&UpdateReport),
) -> Result<TrainOutcome, TrainError> {
    let scenario = Scenario::load(&cfg.scenario).map_err(|e| TrainError::Sim(e.to_string()))?;
    train_local_with(
        cfg,
        scenario,
        run_dir,
        Limits::default(),
        &mut |r: &UpdateReport| on_update(r),
    )
}

/// The loop over a [`LocalSource`] on an already-loaded `scenario` (the caller resolves data
/// scenarios), with `limits` and any [`Observer`]. With `run_dir`, resumes from the newest good
/// checkpoint in `<run_dir>/checkpoints` and writes checkpoints there.
pub fn train_local_with(
    cfg: &TrainConfig,
    scenario: Scenario,
    run_dir: Option<&Path>,
    limits: Limits,
    observer: &mut dyn Observer,
) -> Result<TrainOutcome, TrainError> {
    let store = run_dir
        .map(|d| CheckpointStore::new(d.join("checkpoints"), cfg.keep_checkpoints))
        .transpose()?;
    let trainer = Trainer::new(cfg, scenario, store, true)?;
    let mut source = LocalSource::new(cfg, trainer.scenario(), trainer.learner().version());
    trainer.run(&mut source, limits, observer)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::PpoConfig;

    fn summary(ret: f64, min_flux: f64, avg_speed: f64, speed_tv: f64) -> EpisodeSummary {
        EpisodeSummary {
            episode_return: ret,
            length: 40,
            avg_flux: 2.0 * min_flux,
            min_flux,
            ego_speed: 0.5,
            avg_speed,
            speed_tv,
            ..EpisodeSummary::default()
        }
    }

    #[test]
    fn episode_means_average_the_finished_episodes() {
        let eps = [
            summary(1.0, 0.1, 0.4, 0.2),
            summary(3.0, 0.2, 0.6, 0.4),
            summary(-1.0, 0.15, 0.8, 0.0),
        ];
        let m = EpisodeMeans::of_finished(&eps).unwrap();
        assert_eq!(m.episodes, 3);
        let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
        assert!(close(m.episode_return, 1.0), "{m:?}");
        assert!(close(m.min_flux, 0.15), "{m:?}");
        assert!(close(m.avg_flux, 0.3), "{m:?}");
        assert!(close(m.avg_speed, 0.6), "{m:?}");
        assert!(close(m.speed_tv, 0.2), "{m:?}");
        assert!(close(m.ego_speed, 0.5), "{m:?}");
        assert_eq!(EpisodeMeans::of_finished(&[]), None);
        assert_eq!(EpisodeMeans::of(&[]), EpisodeMeans::default());
        assert_eq!(EpisodeMeans::of(&eps[..1]).episode_return, 1.0);
    }

    #[test]
    fn stream_zero_is_the_single_process_seeds_and_the_others_differ() {
        use sim::splitmix64 as sm;
        assert_eq!(stream_seeds(7, 0, 0), (sm(7 ^ sm(0)), sm(8 ^ sm(7))));
        assert_eq!(stream_seeds(7, 5, 0), (sm(7 ^ sm(5)), sm(8 ^ sm(12))));
        let mut all = std::collections::HashSet::new();
        for v in [0, 5] {
            for i in 0..4 {
                let (e, a) = stream_seeds(7, v, i);
                assert!(
                    all.insert(e) && all.insert(a),
                    "stream {i} at version {v} repeats a seed"
                );
            }
        }
    }

    /// shockwave episodes last 40 control steps; batches of 30 steps on 2 envs finish none in
    /// the first update and both envs' episodes in the second (step 40) and third (step 80).
    #[test]
    fn train_local_reports_each_updates_own_episode_means_and_its_weights() {
        let cfg = TrainConfig {
            n_envs: 2,
            rollout_steps: 30,
            total_env_steps: 3 * 2 * 30,
            ppo: PpoConfig {
                actor_hidden: vec![8],
                critic_hidden: vec![8],
                n_minibatches: 2,
                update_epochs: 1,
                ..PpoConfig::default()
            },
            ..TrainConfig::default()
        };
        let scenario = Scenario::load(&cfg.scenario).unwrap();
        assert_eq!(scenario.episode_steps(), 40);
        let f_max = 0.25 * scenario.v_max() * scenario.rho_max();
        let [w1, w2, w3] = scenario.reward_weights();
        assert_eq!(scenario.reward().deviation, sim::Deviation::Std);
        let mut reports = Vec::new();
        train_local_with(
            &cfg,
            scenario.clone(),
            None,
            Limits::default(),
            &mut |r: &UpdateReport| {
                assert_eq!(r.weights.version, r.version, "the update's own weights");
                reports.push(r.clone());
            },
        )
        .unwrap();
        assert_eq!(reports.len(), 3);

        let r1 = &reports[0];
        assert_eq!((r1.episodes.episodes, r1.finished_episodes()), (0, None));
        assert_eq!(r1.mean_episode_return, None);

        let mut per_update = Vec::new();
        for r in &reports[1..] {
            let m = r.finished_episodes().expect("episodes finished");
            assert_eq!(m.episodes, 2, "{r:?}");
            assert!(m.min_flux > 0.0 && m.min_flux <= f_max, "{m:?}");
            assert!(m.avg_flux >= m.min_flux && m.avg_flux <= f_max, "{m:?}");
            assert!(
                m.avg_speed > 0.0 && m.avg_speed <= scenario.v_max(),
                "{m:?}"
            );
            assert!(m.speed_tv >= 0.0 && m.speed_tv.is_finite(), "{m:?}");
            // return = sum over 40 steps of w1 min_flux + w2 ego_speed - w3 speed_std (the
            // default deviation), so its mean is 40 (w1 mean min_flux + w2 mean ego_speed - w3
            // mean speed_std).
            let expected = 40.0 * (w1 * m.min_flux + w2 * m.ego_speed - w3 * m.speed_std);
            assert!(
                (m.episode_return - expected).abs() < 1e-6 * expected.abs().max(1.0),
                "{m:?}: expected return {expected}"
            );
            per_update.push(m.episode_return);
        }
        // The running mean (up to 32 episodes) is the per-update mean after the first update with
        // episodes, and the mean of both updates' means (2 episodes each) after the second.
        let close = |a: f64, b: f64| (a - b).abs() < 1e-9;
        assert!(close(
            reports[1].mean_episode_return.unwrap(),
            per_update[0]
        ));
        assert!(close(
            reports[2].mean_episode_return.unwrap(),
            (per_update[0] + per_update[1]) / 2.0
        ));
    }

    /// Two collectors: each update holds one batch of each, in collector order, with their own
    /// sequence numbers, twice the samples of one.
    #[test]
    fn a_local_update_uses_batches_per_update_batches() {
        let cfg = TrainConfig {
            n_envs: 2,
            rollout_steps: 10,
            batches_per_update: 2,
            total_env_steps: 2 * 2 * 2 * 10,
            ppo: PpoConfig {
                actor_hidden: vec![8],
                critic_hidden: vec![8],
                n_minibatches: 2,
                update_epochs: 1,
                ..PpoConfig::default()
            },
            ..TrainConfig::default()
        };
        let mut reports = Vec::new();
        let out = train_local(&cfg, None, &mut |r| reports.push(r.clone())).unwrap();
        assert_eq!((out.updates, out.env_steps, out.finished), (2, 80, true));
        for (k, r) in reports.iter().enumerate() {
            assert_eq!(r.stats.samples, 40);
            let ids: Vec<(u64, u64, u64)> = r
                .batches
                .iter()
                .map(|b| (b.worker_id, b.sequence, b.policy_version))
                .collect();
            let k = k as u64;
            assert_eq!(ids, vec![(1, k + 1, k), (2, k + 1, k)]);
        }
    }
}
