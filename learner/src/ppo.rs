//! [`PpoLearner`]: the PPO update (CleanRL's `ppo_continuous_action.py`, read top to bottom).
//!
//! One call to [`PpoLearner::update`] takes one or more rollouts (from one local collector or from
//! many workers), and:
//! 1. validates them (they may come from the network);
//! 2. optionally scales rewards by the running std of the discounted return;
//! 3. computes GAE per rollout (a plain backward loop, [`crate::rollout::compute_gae`]);
//! 4. sets the learning rate (linear annealing over env steps);
//! 5. runs `update_epochs` epochs of `n_minibatches` shuffled minibatches: forward, clipped
//!    surrogate + value loss - entropy bonus, backward, global grad-norm clip, Adam;
//!    optionally stops early when an epoch's mean approximate KL exceeds `target_kl`;
//! 6. merges the rollouts' observation statistics into the normaliser and bumps the version.
//!
//! The minibatch step is `crate::step` (private): candle's `matmul` for the products and host
//! loops for the rest, the same arithmetic as the candle graph of [`crate::model`] and its
//! backward, bit for bit, at about a third of its cost (docs/benchmarks.md, "PPO update on two
//! cores (issue 25)").
//!
//! Threads: the whole update runs inside a dedicated rayon pool of `PpoConfig::threads` threads
//! (default 1), which also confines candle's kernels regardless of `RAYON_NUM_THREADS`. With 2 or
//! more, the critic's half of every minibatch runs on a second thread beside the actor's half
//! (`partner::Runner`); the numbers are the same, bit for bit, for any thread count (tested).
//! That is about 1.3x faster when the second core is free, and slower when it is not (the two
//! halves meet every ~300 us), hence the default.

use crate::agent_gae::{AgentSteps, compute_agent_gae};
use crate::config::{ConfigError, PpoConfig};
use crate::model::{ActorCritic, LossCoefs};
use crate::normalize::RunningMeanStd;
use crate::optim::{Adam, AdamStep, clip_scale};
use crate::partner;
use crate::rollout::{Rollout, RolloutError, compute_gae};
use crate::step::{Minibatch, Part};
use crate::weights::{PolicyArch, PolicyWeights, WeightsError};
use candle_core::{DType, Device};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::sync::Arc;

/// Anything that can go wrong while learning.
#[derive(Debug, thiserror::Error)]
pub enum LearnerError {
    /// A configuration value is out of range.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A rollout is malformed.
    #[error("rollout {index}: {source}")]
    Rollout {
        /// Position of the rollout in the batch.
        index: usize,
        /// What is wrong.
        source: RolloutError,
    },
    /// `update` was called with no samples, or with fewer than two per minibatch.
    #[error("update needs at least {needed} samples (2 per minibatch), got {got}")]
    TooFewSamples {
        /// Samples given.
        got: usize,
        /// Samples needed.
        needed: usize,
    },
    /// A candle operation failed (a bug, or out of memory).
    #[error("tensor operation failed: {0}")]
    Candle(#[from] candle_core::Error),
    /// The loss or the gradients became NaN or infinite.
    #[error("non-finite {what} at epoch {epoch}, minibatch {minibatch}")]
    NonFinite {
        /// "loss" or "gradient norm".
        what: &'static str,
        /// Epoch index.
        epoch: usize,
        /// Minibatch index.
        minibatch: usize,
    },
    /// Weights do not fit.
    #[error(transparent)]
    Weights(#[from] WeightsError),
    /// The merged observation statistics are not those of observations in `sim::OBS_RANGE`.
    #[error("merged observation statistics refused: {0}")]
    ObsStats(String),
    /// The updated weights fail the checks every worker runs on a `PolicyUpdate`.
    #[error("the updated weights would be refused by the workers: {0}")]
    Unpublishable(WeightsError),
    /// The rayon pool could not be built.
    #[error("cannot build a {threads}-thread pool: {message}")]
    ThreadPool {
        /// Threads requested.
        threads: usize,
        /// rayon's message.
        message: String,
    },
}

/// Diagnostics of one update: means over the minibatches that ran.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct UpdateStats {
    /// Clipped surrogate loss.
    pub policy_loss: f64,
    /// Value loss (0.5 mean squared error, clipped if configured).
    pub value_loss: f64,
    /// Policy entropy (nats, summed over AVs).
    pub entropy: f64,
    /// Approximate KL(old || new), estimator `mean((r - 1) - ln r)`.
    pub approx_kl: f64,
    /// Fraction of samples with `|r - 1| > clip_coef`.
    pub clip_frac: f64,
    /// `1 - Var(R - V_old) / Var(R)` over the whole batch (NaN when the returns are constant).
    pub explained_variance: f64,
    /// Global gradient norm before clipping.
    pub grad_norm: f64,
    /// Learning rate used in this update.
    pub learning_rate: f64,
    /// Samples (env steps) in the update.
    pub samples: usize,
    /// Epochs run (fewer than `update_epochs` after a target-KL stop).
    pub epochs_run: usize,
    /// Policy version after the update.
    pub version: u64,
    /// Standard deviation of the action noise after the update (mean over AVs).
    pub action_std: f64,
}

/// PPO learner: parameters, optimiser and normalisers; knows nothing of where rollouts come from.
pub struct PpoLearner {
    pub(crate) cfg: PpoConfig,
    pub(crate) arch: PolicyArch,
    pub(crate) seed: u64,
    device: Device,
    model: ActorCritic,
    /// Host copy of every parameter, the master copy Adam updates (param_specs order).
    pub(crate) params: Vec<Vec<f32>>,
    /// Gradient buffers, same shapes as `params`, reused every minibatch.
    grads: Vec<Vec<f32>>,
    pub(crate) adam: Adam,
    pub(crate) obs_rms: RunningMeanStd,
    /// Running statistics of the discounted return (dimension 1), for reward scaling.
    pub(crate) ret_rms: RunningMeanStd,
    pub(crate) version: u64,
    /// Env steps consumed by updates so far (drives learning-rate annealing).
    pub(crate) env_steps: u64,
    /// Minibatch shuffling; saved in checkpoints so that a resume is exact.
    pub(crate) rng: ChaCha8Rng,
    pool: Arc<rayon::ThreadPool>,
}

impl PpoLearner {
    /// A fresh learner: orthogonal init from `seed`, zero Adam moments, empty normalisers.
    pub fn new(
        cfg: PpoConfig,
        obs_dim: usize,
        act_dim: usize,
        seed: u64,
    ) -> Result<Self, LearnerError> {
        cfg.validate()?;
        let mut init_rng = ChaCha8Rng::seed_from_u64(seed);
        let weights = PolicyWeights::init(&cfg, obs_dim, act_dim, &mut init_rng);
        // A separate stream for shuffling, so that changing the architecture does not change it.
        let rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_5eed_5eed_5eed);
        Self::from_parts(cfg, seed, weights, None, RunningMeanStd::new(1), 0, rng)
    }

    pub(crate) fn from_parts(
        cfg: PpoConfig,
        seed: u64,
        weights: PolicyWeights,
        adam: Option<Adam>,
        ret_rms: RunningMeanStd,
        env_steps: u64,
        rng: ChaCha8Rng,
    ) -> Result<Self, LearnerError> {
        cfg.validate()?;
        let arch = weights.arch.clone();
        let want = PolicyArch::from_config(&cfg, arch.obs_dim, arch.act_dim);
        if want != arch {
            return Err(WeightsError::Mismatch(format!(
                "weights have {arch:?}, the config describes {want:?}"
            ))
            .into());
        }
        let device = Device::Cpu;
        let model = ActorCritic::new(&arch, &weights.params, DType::F32, &device)?;
        let sizes: Vec<usize> = weights.params.iter().map(|p| p.len()).collect();
        let adam =
            adam.unwrap_or_else(|| Adam::new(&sizes, cfg.adam_beta1, cfg.adam_beta2, cfg.adam_eps));
        if adam.m.iter().map(|m| m.len()).ne(sizes.iter().copied())
            || adam.v.iter().map(|v| v.len()).ne(sizes.iter().copied())
        {
            return Err(WeightsError::Mismatch(
                "optimizer moments do not match the parameters".into(),
            )
            .into());
        }
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(cfg.threads)
            .thread_name(|i| format!("ppo-{i}"))
            .build()
            .map_err(|e| LearnerError::ThreadPool {
                threads: cfg.threads,
                message: e.to_string(),
            })?;
        Ok(PpoLearner {
            grads: sizes.iter().map(|&n| vec![0.0; n]).collect(),
            params: weights.params,
            obs_rms: weights.obs_rms,
            version: weights.version,
            cfg,
            arch,
            seed,
            device,
            model,
            adam,
            ret_rms,
            env_steps,
            rng,
            pool: Arc::new(pool),
        })
    }

    /// Policy version: the number of updates applied.
    pub fn version(&self) -> u64 {
        self.version
    }
    /// Env steps consumed by updates so far.
    pub fn env_steps(&self) -> u64 {
        self.env_steps
    }
    /// The configuration.
    pub fn config(&self) -> &PpoConfig {
        &self.cfg
    }
    /// Observation length of one env.
    pub fn obs_dim(&self) -> usize {
        self.arch.obs_dim
    }
    /// Action length of one env.
    pub fn act_dim(&self) -> usize {
        self.arch.act_dim
    }

    /// The current policy (what is broadcast to workers).
    pub fn weights(&self) -> PolicyWeights {
        PolicyWeights {
            version: self.version,
            arch: self.arch.clone(),
            params: self.params.clone(),
            obs_rms: self.obs_rms.clone(),
        }
    }

    /// The learning rate the next update will use.
    pub fn learning_rate(&self) -> f64 {
        if self.cfg.anneal_lr && self.cfg.anneal_env_steps > 0 {
            let frac = 1.0 - self.env_steps as f64 / self.cfg.anneal_env_steps as f64;
            self.cfg.learning_rate * frac.clamp(0.0, 1.0)
        } else {
            self.cfg.learning_rate
        }
    }

    /// One PPO update on `batches`; the version increases by one.
    ///
    /// Transactional: if it fails part-way (a non-finite loss or gradient norm in some minibatch,
    /// i.e. the optimisation diverged), or its result would not be published (the merged
    /// observation statistics fail [`RunningMeanStd::check_range`] over `sim::OBS_RANGE`, or the
    /// new weights fail [`Policy::from_bytes`](crate::Policy::from_bytes), the check every
    /// worker runs), the parameters, Adam moments, normalisers, shuffling RNG, version and env
    /// steps are restored, so the learner is exactly as before the call and its checkpoints stay
    /// consistent.
    pub fn update(&mut self, batches: &[Rollout]) -> Result<UpdateStats, LearnerError> {
        for (index, b) in batches.iter().enumerate() {
            b.validate()
                .and_then(|()| b.check_statistics())
                .map_err(|source| LearnerError::Rollout { index, source })?;
            if b.obs_dim != self.arch.obs_dim || b.act_dim != self.arch.act_dim {
                let source = RolloutError::Mismatch {
                    obs_dim: b.obs_dim,
                    act_dim: b.act_dim,
                    want_obs: self.arch.obs_dim,
                    want_act: self.arch.act_dim,
                };
                return Err(LearnerError::Rollout { index, source });
            }
        }
        let n: usize = batches.iter().map(|b| b.samples()).sum();
        let needed = 2 * self.cfg.n_minibatches;
        if n < needed {
            return Err(LearnerError::TooFewSamples { got: n, needed });
        }
        let before = (
            self.params.clone(),
            self.adam.clone(),
            self.ret_rms.clone(),
            self.rng.clone(),
            self.obs_rms.clone(),
            self.version,
            self.env_steps,
        );
        let pool = Arc::clone(&self.pool);
        let result = pool
            .install(|| self.update_in_pool(batches, n))
            .and_then(|stats| {
                // What every worker does with the PolicyUpdate these weights become.
                crate::Policy::from_bytes(&self.weights().to_bytes())
                    .map_err(LearnerError::Unpublishable)?;
                Ok(stats)
            });
        if result.is_err() {
            (
                self.params,
                self.adam,
                self.ret_rms,
                self.rng,
                self.obs_rms,
                self.version,
                self.env_steps,
            ) = before;
            self.model.set(&self.params)?;
        }
        result
    }

    fn update_in_pool(
        &mut self,
        batches: &[Rollout],
        n: usize,
    ) -> Result<UpdateStats, LearnerError> {
        // 1-2. Rewards (scaled), GAE per rollout, and the flat batch [N, ...].
        let flat = self.flat_batch(batches, n)?;
        let explained_variance = explained_variance(&flat.values, &flat.returns);

        // 3. Learning rate for this update.
        let lr = self.learning_rate();

        // 4. Epochs x minibatches.
        let (epochs_run, sums, n_mb) = self.epochs(&flat, n, lr)?;
        // The candle network follows the host parameters (it is not read during the epochs).
        self.model.set(&self.params)?;

        // 6. Normaliser (merged into a copy, kept only if it could summarise real observations)
        // and version.
        let mut obs_rms = self.obs_rms.clone();
        for b in batches {
            obs_rms.merge(&b.obs_stats);
        }
        let (lo, hi) = sim::OBS_RANGE;
        obs_rms
            .check_range(lo as f64, hi as f64)
            .map_err(LearnerError::ObsStats)?;
        self.obs_rms = obs_rms;
        self.version += 1;
        self.env_steps += n as u64;
        let ls = &self.params[self.arch.log_std_index()];
        let action_std = ls.iter().map(|l| (*l as f64).exp()).sum::<f64>() / ls.len() as f64;
        let m = n_mb.max(1) as f64;
        Ok(UpdateStats {
            policy_loss: sums[0] / m,
            value_loss: sums[1] / m,
            entropy: sums[2] / m,
            approx_kl: sums[3] / m,
            clip_frac: sums[4] / m,
            explained_variance,
            grad_norm: sums[5] / m,
            learning_rate: lr,
            samples: n,
            epochs_run,
            version: self.version,
            action_std,
        })
    }

    /// Step 4 of the update: `update_epochs` epochs of shuffled minibatches, each a forward,
    /// loss and backward (`partner::Runner::step`: the actor's half, and the critic's on a second
    /// thread when the pool has one), global grad-norm clipping and an Adam step (applied, half
    /// by half, at the start of the next minibatch's step, or after the last minibatch). Returns the epochs run, the sums
    /// over minibatches of (pg loss, value loss, entropy, approximate KL, clip fraction, grad
    /// norm) and the number of minibatches.
    fn epochs(
        &mut self,
        flat: &FlatBatch,
        n: usize,
        lr: f64,
    ) -> Result<(usize, [f64; 6], usize), LearnerError> {
        let PpoLearner {
            cfg,
            arch,
            device,
            params,
            grads,
            adam,
            rng,
            ..
        } = self;
        let (cfg, arch, device) = (&*cfg, &*arch, &*device);
        let (od, ad) = (arch.obs_dim, arch.act_dim);
        let coefs = LossCoefs {
            clip_coef: cfg.clip_coef,
            clip_vloss: cfg.clip_vloss,
            ent_coef: cfg.ent_coef,
            vf_coef: cfg.vf_coef,
            norm_adv: cfg.norm_adv,
        };
        let Adam {
            beta1,
            beta2,
            eps,
            step: adam_t,
            m,
            v,
        } = adam;
        let betas_eps = (*beta1, *beta2, *eps);
        let (mut actor, critic) = Part::split(arch, params, grads, (m, v));
        let two = rayon::current_num_threads() >= 2;
        partner::with_runner(two, arch, &coefs, critic, |runner| {
            let k = cfg.n_minibatches;
            let mut order: Vec<u32> = (0..n as u32).collect();
            let mut sums = [0.0f64; 6]; // pg, v, entropy, kl, clipfrac, grad norm
            let mut n_mb = 0usize;
            let mut epochs_run = 0;
            let mut pending = None; // the last minibatch's Adam step, not applied yet
            for epoch in 0..cfg.update_epochs {
                order.shuffle(rng);
                let (mut start, mut epoch_kl) = (0usize, 0.0f64);
                for mb in 0..k {
                    let size = n / k + usize::from(mb < n % k);
                    let batch = Arc::new(Minibatch::gather(
                        &order[start..start + size],
                        (&flat.obs, od),
                        (&flat.actions, ad),
                        &flat.logprobs,
                        &flat.advantages,
                        &flat.values,
                        &flat.returns,
                        device,
                    )?);
                    start += size;
                    let prev = pending.take();
                    let out = runner.step(arch, &coefs, &batch, &mut actor, prev.as_ref())?;
                    if !out.total.is_finite() {
                        return Err(LearnerError::NonFinite {
                            what: "loss",
                            epoch,
                            minibatch: mb,
                        });
                    }
                    let grad_norm = runner.grad_norm(&actor);
                    if !grad_norm.is_finite() {
                        return Err(LearnerError::NonFinite {
                            what: "gradient norm",
                            epoch,
                            minibatch: mb,
                        });
                    }
                    // Applied by the next step (or below, after the last).
                    *adam_t += 1;
                    let clip = clip_scale(grad_norm, cfg.max_grad_norm);
                    pending = Some(AdamStep::new(betas_eps, *adam_t, lr, clip));

                    // Diagnostics (CleanRL's): approx_kl = mean((r - 1) - ln r), clip fraction.
                    let (mut kl, clipped) = kl_and_clipped(&out.actor.log_ratio, cfg.clip_coef);
                    kl /= size as f64;
                    epoch_kl += kl;
                    sums[0] += out.actor.pg_loss as f64;
                    sums[1] += out.v_loss as f64;
                    sums[2] += out.actor.entropy as f64;
                    sums[3] += kl;
                    sums[4] += clipped as f64 / size as f64;
                    sums[5] += grad_norm;
                    n_mb += 1;
                }
                epochs_run = epoch + 1;
                if let Some(target) = cfg.target_kl
                    && epoch_kl / k as f64 > target
                {
                    break;
                }
            }
            if let Some(s) = pending {
                runner.finish(&mut actor, &s);
            }
            Ok((epochs_run, sums, n_mb))
        })
    }

    /// Steps 1-2 of the update: the rewards (scaled), GAE per rollout, and the batches laid end
    /// to end ([`FlatBatch`], `n` samples).
    fn flat_batch(&mut self, batches: &[Rollout], n: usize) -> Result<FlatBatch, LearnerError> {
        let (od, ad) = (self.arch.obs_dim, self.arch.act_dim);
        let (gamma, gae_lambda) = (self.cfg.gamma, self.cfg.gae_lambda);
        let mut b_obs = Vec::with_capacity(n * od); // [N, obs_dim]
        let mut b_actions = Vec::with_capacity(n * ad); // [N, act_dim]
        let mut b_logprobs = Vec::with_capacity(n); // [N]
        let mut b_values = Vec::with_capacity(n); // [N]
        let mut b_advantages = vec![0.0f32; n]; // [N]
        let mut b_returns = vec![0.0f32; n]; // [N]
        let mut offset = 0;
        for (index, b) in batches.iter().enumerate() {
            let rewards = self.scale_rewards(b);
            let m = b.samples();
            let (adv, ret) = (
                &mut b_advantages[offset..offset + m],
                &mut b_returns[offset..offset + m],
            );
            if b.is_agents() {
                // Each AV's lifetime is its own trajectory (crate::agent_gae).
                let keys: Vec<u64> = (0..m).map(|i| b.agent_key(i)).collect();
                let steps = AgentSteps {
                    keys: &keys,
                    values: &b.values,
                    terminated: &b.terminated,
                    truncated: &b.truncated,
                    bootstrap: &b.truncation_values,
                };
                compute_agent_gae(&steps, &rewards, gamma, gae_lambda, adv, ret).map_err(|e| {
                    LearnerError::Rollout {
                        index,
                        source: RolloutError::Lifetime {
                            field: "agent_ids",
                            detail: e.to_string(),
                        },
                    }
                })?;
            } else {
                compute_gae(b, &rewards, gamma, gae_lambda, adv, ret);
            }
            // What the networks saw: a rollout stores its observations before the clip.
            let clip = self.arch.obs_clip;
            b_obs.extend(b.obs.iter().map(|z| z.clamp(-clip, clip)));
            b_actions.extend_from_slice(&b.actions);
            b_logprobs.extend_from_slice(&b.logprobs);
            b_values.extend_from_slice(&b.values);
            offset += m;
        }
        Ok(FlatBatch {
            obs: b_obs,
            actions: b_actions,
            logprobs: b_logprobs,
            values: b_values,
            advantages: b_advantages,
            returns: b_returns,
        })
    }

    /// Rewards as the update sees them, one per sample.
    ///
    /// With `normalize_rewards`, CleanRL's `NormalizeReward`: a discounted return
    /// `G_t = gamma G_{t-1} (1 - ended_{t-1}) + r_t` runs forward through the rollout per env, its
    /// running variance is updated, and every reward is divided by `sqrt(var + 1e-8)` and clipped.
    /// Over agents the return runs per agent along its lifetime (reset at its exit and at the
    /// time limit), and an agent's first agent-step in the rollout starts it at 0.
    /// Unlike the gym wrapper, `G` starts at 0 at the beginning of each rollout (rollouts from
    /// different workers have no common past); with rollouts of ~100+ steps this hardly matters.
    fn scale_rewards(&mut self, b: &Rollout) -> Vec<f32> {
        if !self.cfg.normalize_rewards {
            return b.rewards.clone();
        }
        let gamma = self.cfg.gamma as f32;
        let returns = if b.is_agents() {
            // The same running return per agent, along its lifetime (samples are time-major).
            let mut g: HashMap<u64, f32> = HashMap::new();
            let mut returns = vec![0.0f32; b.samples()];
            for (i, ret) in returns.iter_mut().enumerate() {
                let key = b.agent_key(i);
                let gi = gamma * g.get(&key).copied().unwrap_or(0.0) + b.rewards[i];
                *ret = gi;
                if b.terminated[i] || b.truncated[i] {
                    g.remove(&key);
                } else {
                    g.insert(key, gi);
                }
            }
            returns
        } else {
            let (t_len, n_envs) = (b.n_steps, b.n_envs);
            let mut g = vec![0.0f32; n_envs]; // [envs]
            let mut returns = vec![0.0f32; t_len * n_envs]; // [steps, envs]
            for t in 0..t_len {
                for (e, g) in g.iter_mut().enumerate() {
                    let i = t * n_envs + e;
                    *g = gamma * *g + b.rewards[i];
                    returns[i] = *g;
                    if b.terminated[i] || b.truncated[i] {
                        *g = 0.0;
                    }
                }
            }
            returns
        };
        self.ret_rms.update(&returns);
        let scale = 1.0 / (self.ret_rms.var[0] + 1e-8).sqrt();
        let clip = self.cfg.reward_clip;
        b.rewards
            .iter()
            .map(|&r| ((r as f64 * scale).clamp(-clip, clip)) as f32)
            .collect()
    }

    /// Scale the learner currently applies to rewards (1 without reward normalisation).
    pub fn reward_scale(&self) -> f64 {
        if self.cfg.normalize_rewards {
            1.0 / (self.ret_rms.var[0] + 1e-8).sqrt()
        } else {
            1.0
        }
    }
}

/// CleanRL's diagnostics of one minibatch from its log probability ratios `ln r`: the sum of
/// `(r - 1) - ln r` (the approximate KL times the minibatch size) and how many samples have
/// `|r - 1| > clip_coef`.
fn kl_and_clipped(log_ratio: &[f32], clip_coef: f64) -> (f64, usize) {
    let (mut kl, mut clipped) = (0.0f64, 0usize);
    for &lr_i in log_ratio {
        let r = (lr_i as f64).exp();
        kl += (r - 1.0) - lr_i as f64;
        clipped += usize::from((r - 1.0).abs() > clip_coef);
    }
    (kl, clipped)
}

/// One update's batches laid end to end, `N` samples: what the epochs draw minibatches from.
struct FlatBatch {
    /// `[N, obs_dim]`, clipped as the networks saw them.
    obs: Vec<f32>,
    /// `[N, act_dim]`.
    actions: Vec<f32>,
    /// `[N]`, the behaviour policy's.
    logprobs: Vec<f32>,
    /// `[N]`, the critic's at collection.
    values: Vec<f32>,
    /// `[N]`, GAE.
    advantages: Vec<f32>,
    /// `[N]`, the value targets (advantages + values).
    returns: Vec<f32>,
}

/// `1 - Var(y - y_pred) / Var(y)` (population variances), NaN when `Var(y) = 0`.
pub fn explained_variance(y_pred: &[f32], y: &[f32]) -> f64 {
    let n = y.len() as f64;
    let mean = |it: &mut dyn Iterator<Item = f64>| it.sum::<f64>() / n;
    let my = mean(&mut y.iter().map(|&v| v as f64));
    let var_y = mean(&mut y.iter().map(|&v| (v as f64 - my).powi(2)));
    let md = mean(&mut y.iter().zip(y_pred).map(|(&a, &b)| a as f64 - b as f64));
    let var_d = mean(
        &mut y
            .iter()
            .zip(y_pred)
            .map(|(&a, &b)| (a as f64 - b as f64 - md).powi(2)),
    );
    if var_y == 0.0 {
        f64::NAN
    } else {
        1.0 - var_d / var_y
    }
}
