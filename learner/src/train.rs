//! The single-process training path ([`train_local`]) and fixed-seed evaluation ([`evaluate`]).
//!
//! `train_local` is the whole algorithm with no network: one [`Collector`] feeds one
//! [`PpoLearner`]. Tests use it, and it is the baseline the distributed path is measured against.
//! [`train_local_with`] is the same loop whose callback also sees each update's weights (for
//! evaluations beside training, as `learner train --local` does for its dashboard).
//!
//! [`EpisodeMeans`] is the per-update summary of the finished episodes both training paths report
//! (`train_local` in [`UpdateReport::episode_means`], the server in its own update reports).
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
    /// Mean return of the last (up to) 32 finished training episodes (stochastic policy), a
    /// running mean across updates; [`UpdateReport::episode_means`] has this update's own.
    pub mean_episode_return: Option<f64>,
    /// Episodes finished during this batch.
    pub episodes: usize,
    /// Means of the episodes finished during this batch (stochastic policy); `None` when none
    /// finished. The same definition as the distributed path's per-update episode metrics.
    pub episode_means: Option<EpisodeMeans>,
    /// Collection plus update throughput of this iteration.
    pub env_steps_per_s: f64,
    /// Seconds since the run started (including time before a resume).
    pub wall_time_s: f64,
    /// Mean deterministic evaluation return, when this update was checkpointed with evaluation.
    pub eval_return: Option<f64>,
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
    /// Mean of vehicle_speed_std (vehicle-weighted standard deviation of speed).
    #[serde(default)]
    pub vehicle_speed_std: f64,
    /// Mean of travel_time (road and entrance queue, scenario units).
    #[serde(default)]
    pub travel_time: f64,
    /// Mean of delay against free flow (scenario units).
    #[serde(default)]
    pub delay: f64,
    /// Mean of vehicles_served.
    #[serde(default)]
    pub vehicles_served: f64,
    /// Mean of fuel (litres).
    #[serde(default)]
    pub fuel: f64,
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
            m.vehicle_speed_std += e.vehicle_speed_std;
            m.travel_time += e.travel_time;
            m.delay += e.delay;
            m.vehicles_served += e.vehicles_served;
            m.fuel += e.fuel;
        }
        if m.episodes > 0 {
            let n = m.episodes as f64;
            m.episode_return /= n;
            m.avg_flux /= n;
            m.min_flux /= n;
            m.ego_speed /= n;
            m.avg_speed /= n;
            m.speed_tv /= n;
            m.vehicle_speed_std /= n;
            m.travel_time /= n;
            m.delay /= n;
            m.vehicles_served /= n;
            m.fuel /= n;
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

/// Trains PPO on `cfg.scenario` in this process. With `run_dir`, resumes from and writes
/// checkpoints to `<run_dir>/checkpoints`. `on_update` is called after every update.
pub fn train_local(
    cfg: &TrainConfig,
    run_dir: Option<&Path>,
    on_update: &mut dyn FnMut(&UpdateReport),
) -> Result<TrainOutcome, LearnerError> {
    train_local_with(cfg, run_dir, &mut |r, _| on_update(r))
}

/// [`train_local`] whose callback also gets the weights the update produced (version
/// `report.version`; the next batch is collected with them). Costs nothing extra: the loop makes
/// that copy for its next collection anyway.
pub fn train_local_with(
    cfg: &TrainConfig,
    run_dir: Option<&Path>,
    on_update: &mut dyn FnMut(&UpdateReport, &PolicyWeights),
) -> Result<TrainOutcome, LearnerError> {
    cfg.validate()?;
    let started = Instant::now();
    let scenario = cfg.scenario_for_training(
        Scenario::load(&cfg.scenario).map_err(|e| LearnerError::Sim(e.to_string()))?,
    );
    let store = run_dir
        .map(|d| CheckpointStore::new(d.join("checkpoints"), cfg.keep_checkpoints))
        .transpose()?;
    // A store of unreadable checkpoints is an error (naming them), never a silent fresh start.
    let resumed = match &store {
        Some(s) => PpoLearner::load_resumable(s)?.map(|r| (r.learner, r.meta)),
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
    let mut collector = Collector::new(
        &scenario,
        cfg.n_envs,
        sim::splitmix64(cfg.seed ^ sim::splitmix64(v0)),
    );
    let mut rng = ChaCha8Rng::seed_from_u64(sim::splitmix64(
        cfg.seed.wrapping_add(1) ^ sim::splitmix64(v0.wrapping_add(7)),
    ));
    let eval_seeds: Vec<u64> = (0..cfg.eval_episodes as u64)
        .map(|i| cfg.eval_seed + i)
        .collect();
    let seeds = vec![cfg.seed, cfg.eval_seed];
    let cfg_toml = cfg.to_toml_string();
    let wall = |started: &Instant| wall_before + started.elapsed().as_secs_f64();

    let mut rollout = Rollout::default();
    let mut recent: VecDeque<f64> = VecDeque::with_capacity(32);
    let mut last_stats = UpdateStats::default();
    let evaluate_policy = |weights: &PolicyWeights| -> Result<Vec<EpisodeSummary>, LearnerError> {
        let policy = Policy::from_weights(weights)?;
        evaluate(
            &scenario,
            &mut deterministic_controller(&policy),
            &eval_seeds,
        )
        .map_err(|e| LearnerError::Sim(e.to_string()))
    };
    let mut last_saved = None;
    let mut weights = learner.weights();
    while learner.env_steps() < cfg.total_env_steps {
        let t0 = Instant::now();
        let policy = Policy::from_weights(&weights)?;
        collector.collect(&policy, cfg.rollout_steps, &mut rng, &mut rollout)?;
        let stats = learner.update(std::slice::from_ref(&rollout))?;
        weights = learner.weights();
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
            episode_means: EpisodeMeans::of_finished(&rollout.episodes),
            env_steps_per_s: stats.samples as f64 / t0.elapsed().as_secs_f64().max(1e-9),
            wall_time_s: wall(&started),
            eval_return: None,
        };
        last_stats = stats;
        let due = cfg.checkpoint_every > 0 && learner.version() % cfg.checkpoint_every == 0;
        if let (Some(store), true) = (&store, due) {
            let eval = evaluate_policy(&weights)?;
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
        on_update(&report, &weights);
    }
    let final_eval = evaluate_policy(&weights)?;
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
        weights,
        updates: learner.version(),
        env_steps: learner.env_steps(),
        wall_time_s: wall(&started),
        last_stats,
        final_eval,
    })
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
        train_local_with(&cfg, None, &mut |r, w| {
            assert_eq!(w.version, r.version, "the update's own weights");
            reports.push(r.clone());
        })
        .unwrap();
        assert_eq!(reports.len(), 3);

        let r1 = &reports[0];
        assert_eq!((r1.episodes, &r1.episode_means), (0, &None));
        assert_eq!(r1.mean_episode_return, None);

        let mut per_update = Vec::new();
        for r in &reports[1..] {
            let m = r.episode_means.as_ref().expect("episodes finished");
            assert_eq!((m.episodes, r.episodes), (2, 2), "{r:?}");
            assert!(m.min_flux > 0.0 && m.min_flux <= f_max, "{m:?}");
            assert!(m.avg_flux >= m.min_flux && m.avg_flux <= f_max, "{m:?}");
            assert!(
                m.avg_speed > 0.0 && m.avg_speed <= scenario.v_max(),
                "{m:?}"
            );
            assert!(m.speed_tv >= 0.0 && m.speed_tv.is_finite(), "{m:?}");
            // return = sum over 40 steps of w1 min_flux + w2 ego_speed - w3 vehicle_speed_std (the
            // default deviation), so its mean is 40 (w1 mean min_flux + w2 mean ego_speed - w3
            // mean vehicle_speed_std).
            let expected = 40.0 * (w1 * m.min_flux + w2 * m.ego_speed - w3 * m.vehicle_speed_std);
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
}
