//! The single-process training path ([`train_local`]) and fixed-seed evaluation ([`evaluate`]).
//!
//! `train_local` is the whole algorithm with no network: one [`Collector`] feeds one
//! [`PpoLearner`]. Tests use it, and it is the baseline the distributed path is measured against.
//!
//! Resume: with a `run_dir`, `train_local` continues from the newest good checkpoint in
//! `<run_dir>/checkpoints`. The learner's state (parameters, Adam, normalisers, shuffling RNG,
//! version, env steps) is restored exactly; the environments are not (a `VecEnv` mid-episode has no
//! saved state), so they restart with fresh seeds derived from the master seed and the version.

use crate::checkpoint::{CheckpointMeta, CheckpointStore};
use crate::collect::Collector;
use crate::config::TrainConfig;
use crate::policy::{ActBatch, Policy};
use crate::ppo::{LearnerError, PpoLearner, UpdateStats};
use crate::rollout::Rollout;
use crate::weights::PolicyWeights;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use sim::{EpisodeSummary, Scenario};
use std::collections::VecDeque;
use std::path::Path;
use std::time::Instant;

/// What [`train_local`] tells its callback after every update.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct UpdateReport {
    /// Policy version after the update (= updates applied).
    pub version: u64,
    /// Env steps so far.
    pub env_steps: u64,
    /// The update's diagnostics.
    pub stats: UpdateStats,
    /// Mean return of the last (up to) 32 finished training episodes (stochastic policy).
    pub mean_episode_return: Option<f64>,
    /// Episodes finished during this batch.
    pub episodes: usize,
    /// Collection plus update throughput of this iteration.
    pub env_steps_per_s: f64,
    /// Seconds since the run started (including time before a resume).
    pub wall_time_s: f64,
    /// Mean deterministic evaluation return, when this update was checkpointed with evaluation.
    pub eval_return: Option<f64>,
}

/// What [`train_local`] returns.
#[derive(Clone, Debug)]
pub struct TrainOutcome {
    /// Final policy.
    pub weights: PolicyWeights,
    /// Updates applied (policy version).
    pub updates: u64,
    /// Env steps consumed.
    pub env_steps: u64,
    /// Seconds of the whole run.
    pub wall_time_s: f64,
    /// Diagnostics of the last update (default if none ran).
    pub last_stats: UpdateStats,
    /// Deterministic evaluation of the final policy on `eval_episodes` fixed seeds.
    pub final_eval: Vec<EpisodeSummary>,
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

fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Trains PPO on `cfg.scenario` in this process. With `run_dir`, resumes from and writes
/// checkpoints to `<run_dir>/checkpoints`. `on_update` is called after every update.
pub fn train_local(
    cfg: &TrainConfig,
    run_dir: Option<&Path>,
    on_update: &mut dyn FnMut(&UpdateReport),
) -> Result<TrainOutcome, LearnerError> {
    cfg.validate()?;
    let started = Instant::now();
    let scenario = cfg.scenario_for_training(
        Scenario::load(&cfg.scenario).map_err(|e| LearnerError::Sim(e.to_string()))?,
    );
    let store = run_dir
        .map(|d| CheckpointStore::new(d.join("checkpoints"), cfg.keep_checkpoints))
        .transpose()?;
    let resumed = match &store {
        Some(s) => PpoLearner::load_latest(s)?,
        None => None,
    };
    let (mut learner, wall_before) = match resumed {
        Some((l, meta)) => {
            tracing::info!(
                version = l.version(),
                env_steps = l.env_steps(),
                "resuming from checkpoint"
            );
            (l, meta.wall_time_s)
        }
        None => (
            PpoLearner::new(
                cfg.resolved_ppo(),
                scenario.obs_dim(),
                scenario.act_dim(),
                cfg.seed,
            )?,
            0.0,
        ),
    };
    if learner.obs_dim() != scenario.obs_dim() || learner.act_dim() != scenario.act_dim() {
        return Err(crate::weights::WeightsError::Mismatch(format!(
            "checkpoint has obs_dim {}, act_dim {}; scenario `{}` has {}, {}",
            learner.obs_dim(),
            learner.act_dim(),
            scenario.name(),
            scenario.obs_dim(),
            scenario.act_dim()
        ))
        .into());
    }
    // Env and action-noise seeds depend on the version so that a resumed run does not replay
    // the episodes it has already seen.
    let v0 = learner.version();
    let mut collector = Collector::new(&scenario, cfg.n_envs, mix(cfg.seed ^ mix(v0)));
    let mut rng =
        ChaCha8Rng::seed_from_u64(mix(cfg.seed.wrapping_add(1) ^ mix(v0.wrapping_add(7))));
    let eval_seeds: Vec<u64> = (0..cfg.eval_episodes as u64)
        .map(|i| cfg.eval_seed + i)
        .collect();
    let seeds = vec![cfg.seed, cfg.eval_seed];
    let cfg_toml = cfg.to_toml_string();
    let wall = |started: &Instant| wall_before + started.elapsed().as_secs_f64();

    let mut rollout = Rollout::default();
    let mut recent: VecDeque<f64> = VecDeque::with_capacity(32);
    let mut last_stats = UpdateStats::default();
    let evaluate_policy = |learner: &PpoLearner| -> Result<Vec<EpisodeSummary>, LearnerError> {
        let policy = Policy::from_weights(&learner.weights())?;
        evaluate(
            &scenario,
            &mut deterministic_controller(&policy),
            &eval_seeds,
        )
        .map_err(|e| LearnerError::Sim(e.to_string()))
    };
    let mut last_saved = None;
    while learner.env_steps() < cfg.total_env_steps {
        let t0 = Instant::now();
        let policy = Policy::from_weights(&learner.weights())?;
        collector.collect(&policy, cfg.rollout_steps, &mut rng, &mut rollout)?;
        let stats = learner.update(std::slice::from_ref(&rollout))?;
        for e in &rollout.episodes {
            if recent.len() == 32 {
                recent.pop_front();
            }
            recent.push_back(e.episode_return);
        }
        let mean_episode_return =
            (!recent.is_empty()).then(|| recent.iter().sum::<f64>() / recent.len() as f64);
        let mut report = UpdateReport {
            version: learner.version(),
            env_steps: learner.env_steps(),
            stats,
            mean_episode_return,
            episodes: rollout.episodes.len(),
            env_steps_per_s: stats.samples as f64 / t0.elapsed().as_secs_f64().max(1e-9),
            wall_time_s: wall(&started),
            eval_return: None,
        };
        last_stats = stats;
        let due = cfg.checkpoint_every > 0 && learner.version() % cfg.checkpoint_every == 0;
        if let (Some(store), true) = (&store, due) {
            let eval = evaluate_policy(&learner)?;
            let score = if eval.is_empty() {
                mean_episode_return
            } else {
                Some(mean_return(&eval))
            };
            report.eval_return = score;
            let meta = CheckpointMeta::new(
                learner.env_steps(),
                seeds.clone(),
                wall(&started),
                score,
                Some(cfg_toml.clone()),
            );
            learner.save_checkpoint(store, &meta)?;
            last_saved = Some(learner.version());
        }
        on_update(&report);
    }
    let final_eval = evaluate_policy(&learner)?;
    if let Some(store) = &store
        && last_saved != Some(learner.version())
    {
        let score = if final_eval.is_empty() {
            None
        } else {
            Some(mean_return(&final_eval))
        };
        let meta = CheckpointMeta::new(
            learner.env_steps(),
            seeds,
            wall(&started),
            score,
            Some(cfg_toml),
        );
        learner.save_checkpoint(store, &meta)?;
    }
    Ok(TrainOutcome {
        weights: learner.weights(),
        updates: learner.version(),
        env_steps: learner.env_steps(),
        wall_time_s: wall(&started),
        last_stats,
        final_eval,
    })
}
