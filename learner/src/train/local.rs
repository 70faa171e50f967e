//! The in-process [`BatchSource`]: [`LocalSource`], `batches_per_update` collectors on threads
//! of their own, and [`train_local_with`], the loop over it with checkpoints in a run directory.

use super::seeds::stream_seeds;
use super::trainer::{
    Batch, BatchRecord, BatchSource, Gathered, Limits, Observer, TrainError, TrainOutcome, Trainer,
};
use crate::checkpoint::CheckpointStore;
use crate::collect::{CollectError, Collector};
use crate::config::TrainConfig;
use crate::policy::Policy;
use crate::rollout::Rollout;
use crate::weights::PolicyWeights;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sim::Scenario;
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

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
    use crate::train::UpdateReport;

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
        let scenario = Scenario::load(&cfg.scenario).unwrap();
        let mut reports = Vec::new();
        let out = train_local_with(
            &cfg,
            scenario,
            None,
            Limits::default(),
            &mut |r: &UpdateReport| reports.push(r.clone()),
        )
        .unwrap();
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
