//! Evaluation: a trained policy (or any controller) against the baselines on fixed held-out
//! seeds; `learner eval`, `learner paper`, the run's summary.json and the Python package's
//! `Policy` use it.
//!
//! Held-out seeds: episode i of an evaluation starts from seed `HELD_OUT_SEED_BASE + i`
//! (`--seed` moves the base). Training never uses these: the training loop draws its
//! training episodes from SplitMix64 hashes of the master seed (`sim::episode_seed`, effectively
//! random 64-bit numbers; the chance that one of a run's ~10^5 training episodes lands in a window
//! of a few hundred consecutive seeds is ~10^-12) and evaluates its checkpoints on
//! `TrainConfig::eval_seed + i` = 1 000 000 + i, which is where checkpoint selection happens.
//! The held-out window starts at 7 000 000 000, far from both.
//!
//! Output (in `--out DIR`): `metrics.csv` (one row per controller, mean and standard deviation
//! over episodes of every metric), `metrics.md` (the same as a Markdown table, Table 1's columns
//! first), `eval.json` (what was run: checkpoint, scenario, seeds, mode, baselines, and the
//! reward every return was computed with). Returns are computed under the reward the checkpoint
//! was trained with (its TrainConfig's `reward_weights`/`deviation`/... applied to the scenario,
//! as training did) unless `--reward-weights`/`--deviation` say otherwise.
//! Standard output gets the Markdown table; progress (one unit per episode of each controller)
//! goes to standard error, a bar on a terminal and plain lines otherwise ([`crate::progress`]).

use std::path::{Path, PathBuf};

use learner::{
    ActBatch, ActMode, CheckpointError, CheckpointMeta, CheckpointStore, Policy, PolicyWeights,
    PpoLearner, TrainConfig,
};
use rand::SeedableRng;
use rand::rngs::StdRng;
use sim::Scenario;

pub mod agent_baselines;
pub mod baselines;
pub mod metrics;
pub mod report;

use crate::UsageError;
use crate::progress::Progress;
use baselines::Baseline;
pub use metrics::{ControllerEval, METRICS, Metric, mean_std};

/// First held-out evaluation seed (see the module documentation).
pub const HELD_OUT_SEED_BASE: u64 = 7_000_000_000;

/// Default number of held-out evaluation episodes.
pub const DEFAULT_EPISODES: usize = 32;

/// The held-out seeds `base, base + 1, ..., base + n - 1`.
pub fn held_out_seeds(base: u64, n: usize) -> Vec<u64> {
    (0..n as u64).map(|i| base.wrapping_add(i)).collect()
}

/// Why an evaluation could not run.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// The checkpoint path does not exist.
    #[error("checkpoint {path}: no such file or directory")]
    NotFound {
        /// The path given.
        path: PathBuf,
    },
    /// The path exists but holds no checkpoint.
    #[error(
        "checkpoint {path}: not a checkpoint (expected a ckpt-* directory with meta.json, a store of them, or a run directory with checkpoints/)"
    )]
    NotACheckpoint {
        /// The path given.
        path: PathBuf,
    },
    /// The checkpoint exists but cannot be read (corrupt, wrong format version, bad weights).
    #[error("checkpoint {path}: {source}")]
    Checkpoint {
        /// The checkpoint directory.
        path: PathBuf,
        /// What is wrong with it.
        source: CheckpointError,
    },
    /// The policy's shapes are not the scenario's.
    #[error(
        "the policy in {path} has obs_dim {policy_obs} and act_dim {policy_act}, but scenario `{scenario}` has {scenario_obs} and {scenario_act}"
    )]
    Shape {
        /// The checkpoint directory.
        path: PathBuf,
        /// Scenario name.
        scenario: String,
        /// The policy's observation length.
        policy_obs: usize,
        /// The policy's action length.
        policy_act: usize,
        /// The scenario's observation length.
        scenario_obs: usize,
        /// The scenario's action length.
        scenario_act: usize,
    },
    /// The simulator refused an action (a NaN from the policy).
    #[error("simulating {controller}: {source}")]
    Sim {
        /// The controller's name.
        controller: String,
        /// The simulator's error.
        source: sim::ActionError,
    },
}

/// Which checkpoint of a store to load.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Select {
    /// The newest checkpoint that loads (damaged ones are skipped with a warning).
    #[default]
    Latest,
    /// The checkpoint with the best evaluation return (on the training run's evaluation seeds).
    Best,
}

impl Select {
    /// The names `--select` accepts.
    pub const NAMES: [&'static str; 2] = ["latest", "best"];
}

impl std::str::FromStr for Select {
    type Err = String;

    fn from_str(s: &str) -> Result<Select, String> {
        match s {
            "latest" => Ok(Select::Latest),
            "best" => Ok(Select::Best),
            _ => Err(format!("`{s}`: expected latest or best")),
        }
    }
}

/// A policy loaded from a checkpoint directory.
pub struct LoadedPolicy {
    /// Inference-only policy.
    pub policy: Policy,
    /// Its weights.
    pub weights: PolicyWeights,
    /// The checkpoint directory it came from.
    pub checkpoint: PathBuf,
    /// The checkpoint's metadata.
    pub meta: CheckpointMeta,
}

impl LoadedPolicy {
    /// The scenario the checkpoint was trained on (from its TrainConfig), if recorded.
    pub fn train_scenario(&self) -> Option<String> {
        let text = self.meta.train_config.as_deref()?;
        TrainConfig::from_toml_str(text, "meta.json train_config")
            .ok()
            .map(|c| c.scenario)
    }
}

/// Loads the policy weights of a checkpoint through `learner`'s checkpoint API (digests verified).
///
/// `path` may be one checkpoint directory (`ckpt-*` with `meta.json`), a store of them, or a
/// training run directory holding `checkpoints/`.
pub fn load_policy(path: &Path, select: Select) -> Result<LoadedPolicy, EvalError> {
    if !path.exists() {
        return Err(EvalError::NotFound {
            path: path.to_path_buf(),
        });
    }
    let ckpt_err = |p: &Path| {
        let p = p.to_path_buf();
        move |source| EvalError::Checkpoint { path: p, source }
    };
    let (store, candidates) = if path.join("meta.json").is_file() {
        let parent = path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        let store = CheckpointStore::new(parent, 1).map_err(ckpt_err(path))?;
        (store, vec![path.to_path_buf()])
    } else {
        let dir = if path.join("checkpoints").is_dir() {
            path.join("checkpoints")
        } else {
            path.to_path_buf()
        };
        if !dir.is_dir() {
            return Err(EvalError::NotACheckpoint {
                path: path.to_path_buf(),
            });
        }
        let store = CheckpointStore::new(&dir, 1).map_err(ckpt_err(&dir))?;
        let list = match select {
            Select::Latest => store.list().map_err(ckpt_err(&dir))?,
            Select::Best => match store.best().map_err(ckpt_err(&dir))? {
                Some(best) => vec![best],
                None => store.list().map_err(ckpt_err(&dir))?,
            },
        };
        (store, list)
    };
    if candidates.is_empty() {
        return Err(EvalError::NotACheckpoint {
            path: path.to_path_buf(),
        });
    }
    let mut first_error = None;
    for ckpt in &candidates {
        match PpoLearner::load_checkpoint(&store, ckpt) {
            Ok((learner, meta)) => {
                let weights = learner.weights();
                let policy = Policy::from_weights(&weights).map_err(|e| EvalError::Checkpoint {
                    path: ckpt.clone(),
                    source: CheckpointError::Weights {
                        path: ckpt.join("weights.safetensors"),
                        source: e,
                    },
                })?;
                if first_error.is_some() {
                    tracing::warn!(checkpoint = %ckpt.display(), "using an older checkpoint: the newer ones do not load");
                }
                return Ok(LoadedPolicy {
                    policy,
                    weights,
                    checkpoint: ckpt.clone(),
                    meta,
                });
            }
            Err(e) => {
                tracing::warn!(checkpoint = %ckpt.display(), error = %e, "skipping unreadable checkpoint");
                first_error.get_or_insert(EvalError::Checkpoint {
                    path: ckpt.clone(),
                    source: e,
                });
            }
        }
    }
    Err(first_error.unwrap_or(EvalError::NotACheckpoint {
        path: path.to_path_buf(),
    }))
}

/// Checks that `policy` can drive `scenario`.
pub fn check_compatible(
    policy: &Policy,
    scenario: &Scenario,
    path: &Path,
) -> Result<(), EvalError> {
    // What a policy drives on it: one row per env, or per AV (sim::Scenario::for_control).
    let controlled = scenario.for_control();
    let (obs, act) = (controlled.policy_obs_dim(), controlled.policy_act_dim());
    if policy.obs_dim() != obs || policy.act_dim() != act {
        return Err(EvalError::Shape {
            path: path.to_path_buf(),
            scenario: scenario.name().to_string(),
            policy_obs: policy.obs_dim(),
            policy_act: policy.act_dim(),
            scenario_obs: obs,
            scenario_act: act,
        });
    }
    Ok(())
}

/// [`policy_controller`] for a scenario observed per AV: every AV present acts on its own row
/// with the one shared policy (the mean, or a sample from it), as `sim::run_agent_episode`
/// calls it. Rows the policy refuses keep the pre-filled arrival speed.
pub fn policy_agent_controller(
    policy: &Policy,
    mode: ActMode,
    seed: u64,
) -> impl FnMut(&sim::Agents<'_>, &mut [f32]) + '_ {
    let mut buf = ActBatch::new();
    let mut rng = StdRng::seed_from_u64(seed);
    move |agents, actions| {
        if policy.act(agents.obs(), mode, &mut rng, &mut buf).is_ok() {
            actions.copy_from_slice(&buf.env_actions);
        }
    }
}

/// `policy`'s episodes on `seeds` (one unit of `progress` each) as the row `name`: on a
/// scenario observed per AV every AV present acts on its own row ([`policy_agent_controller`],
/// `scenario` as [`sim::Scenario::for_control`] makes it), else one row per env
/// ([`policy_controller`], [`evaluate_controller_with_progress`]).
#[allow(clippy::too_many_arguments)]
pub fn evaluate_policy_with_progress(
    scenario: &Scenario,
    name: &str,
    description: &str,
    policy: &Policy,
    mode: ActMode,
    action_seed: u64,
    seeds: &[u64],
    progress: &Progress,
) -> Result<ControllerEval, EvalError> {
    let weights = Some(scenario.reward_weights());
    let controlled = scenario.for_control();
    if !controlled.is_agent_mode() {
        let mut controller = policy_controller(policy, mode, action_seed);
        return evaluate_controller_with_progress(
            scenario,
            name,
            description,
            weights,
            &mut controller,
            seeds,
            progress,
        );
    }
    progress.set_message(name);
    let mut controller = policy_agent_controller(policy, mode, action_seed);
    let mut episodes = Vec::with_capacity(seeds.len());
    for &seed in seeds {
        let rec = sim::run_agent_episode(&controlled, seed, &mut controller).map_err(|source| {
            EvalError::Sim {
                controller: name.to_string(),
                source,
            }
        })?;
        episodes.push(rec.summary);
        progress.inc(1);
    }
    Ok(ControllerEval {
        name: name.to_string(),
        weights,
        description: description.to_string(),
        episodes,
    })
}

/// A controller driven by `policy`: the Gaussian's mean (deterministic:
/// `learner::deterministic_controller`) or a sample from it (stochastic, noise drawn from a
/// `StdRng` seeded with `seed`). An observation the policy refuses leaves the pre-filled default
/// speeds in both modes.
pub fn policy_controller(
    policy: &Policy,
    mode: ActMode,
    seed: u64,
) -> impl FnMut(&[f32], &mut [f32]) + '_ {
    let mut deterministic = learner::deterministic_controller(policy);
    let mut buf = ActBatch::new();
    let mut rng = StdRng::seed_from_u64(seed);
    move |obs, actions| match mode {
        ActMode::Deterministic => deterministic(obs, actions),
        ActMode::Stochastic => {
            if policy.act(obs, mode, &mut rng, &mut buf).is_ok() {
                actions.copy_from_slice(&buf.env_actions);
            }
        }
    }
}

/// Runs `controller` on every seed and collects the summaries.
pub fn evaluate_controller(
    scenario: &Scenario,
    name: &str,
    description: &str,
    weights: Option<[f64; 3]>,
    controller: &mut dyn FnMut(&[f32], &mut [f32]),
    seeds: &[u64],
) -> Result<ControllerEval, EvalError> {
    evaluate_controller_with_progress(
        scenario,
        name,
        description,
        weights,
        controller,
        seeds,
        &Progress::hidden(),
    )
}

/// [`evaluate_controller`], counting one unit of `progress` per finished episode (its message
/// is the controller's name while it runs).
pub fn evaluate_controller_with_progress(
    scenario: &Scenario,
    name: &str,
    description: &str,
    weights: Option<[f64; 3]>,
    controller: &mut dyn FnMut(&[f32], &mut [f32]),
    seeds: &[u64],
    progress: &Progress,
) -> Result<ControllerEval, EvalError> {
    progress.set_message(name);
    let mut episodes = Vec::with_capacity(seeds.len());
    // One seed at a time through `learner::evaluate`: the same episodes, with progress between.
    for seed in seeds {
        let summaries = learner::evaluate(scenario, controller, std::slice::from_ref(seed))
            .map_err(|source| EvalError::Sim {
                controller: name.to_string(),
                source,
            })?;
        episodes.extend(summaries);
        progress.inc(1);
    }
    Ok(ControllerEval {
        name: name.to_string(),
        weights,
        description: description.to_string(),
        episodes,
    })
}

/// Evaluates each baseline on `seeds`.
pub fn evaluate_baselines(
    scenario: &Scenario,
    list: &[Baseline],
    seeds: &[u64],
) -> Result<Vec<ControllerEval>, EvalError> {
    evaluate_baselines_with_progress(scenario, list, seeds, &Progress::hidden())
}

/// [`evaluate_baselines`], counting one unit of `progress` per episode.
pub fn evaluate_baselines_with_progress(
    scenario: &Scenario,
    list: &[Baseline],
    seeds: &[u64],
    progress: &Progress,
) -> Result<Vec<ControllerEval>, EvalError> {
    // With AVs arriving with the traffic (or observed per AV) every AV present is driven by its
    // own copy of the baseline, in its own frame (agent_baselines).
    let agents =
        agent_baselines::per_av(scenario).then(|| agent_baselines::agent_scenario(scenario));
    list.iter()
        .map(|b| {
            progress.set_message(&b.name());
            let mut episodes = Vec::with_capacity(seeds.len());
            for &seed in seeds {
                // A fresh controller per episode: the PI baseline keeps per-episode memory.
                let summary = match &agents {
                    Some(sc) => {
                        let mut controller = b
                            .agent_controller(sc)
                            .expect("agent_scenario observes agents");
                        sim::run_agent_episode(sc, seed, &mut controller).map(|r| r.summary)
                    }
                    None => {
                        let mut controller = b.controller(scenario);
                        sim::run_episode(scenario, seed, &mut controller).map(|r| r.summary)
                    }
                }
                .map_err(|source| EvalError::Sim {
                    controller: b.name(),
                    source,
                })?;
                episodes.push(summary);
                progress.inc(1);
            }
            Ok(ControllerEval {
                name: b.name(),
                weights: None,
                description: if agents.is_some() {
                    b.describe_per_av()
                } else {
                    b.describe()
                },
                episodes,
            })
        })
        .collect()
}

/// The reward to evaluate under: `--reward-weights`/`--deviation` over the checkpoint's training
/// run's reward (its TrainConfig applied to `scenario`, as training did), over the scenario's.
/// Returns the scenario with that reward and a note of where it came from.
pub fn resolve_reward(
    scenario: Scenario,
    loaded: &LoadedPolicy,
    weights: Option<&[f64]>,
    deviation: Option<sim::Deviation>,
) -> Result<(Scenario, String), UsageError> {
    let train = loaded
        .meta
        .train_config
        .as_deref()
        .and_then(|t| TrainConfig::from_toml_str(t, "meta.json train_config").ok());
    let (scenario, source) = match train {
        Some(cfg) => (
            cfg.scenario_for_training(scenario),
            "checkpoint's training run".to_string(),
        ),
        None => (scenario, "scenario".to_string()),
    };
    apply_reward_flags(scenario, source, weights, deviation)
}

/// `--reward-weights`/`--deviation` over `scenario`'s reward (whose origin is `source`, e.g.
/// "scenario"); returns the scenario with that reward and where it came from.
pub fn apply_reward_flags(
    scenario: Scenario,
    source: String,
    weights: Option<&[f64]>,
    deviation: Option<sim::Deviation>,
) -> Result<(Scenario, String), UsageError> {
    let (mut scenario, mut source) = (scenario, source);
    let mut spec = scenario.reward();
    if let Some(w) = weights {
        let w: [f64; 3] = w.try_into().map_err(|_| {
            UsageError(format!(
                "--reward-weights {w:?}: expected three weights W1,W2,W3"
            ))
        })?;
        if w.iter().any(|x| !x.is_finite()) {
            return Err(UsageError(format!(
                "--reward-weights {w:?}: expected three finite weights"
            )));
        }
        spec.weights = w;
        source = "--reward-weights".into();
    }
    if let Some(d) = deviation {
        spec.deviation = d;
        source = if weights.is_some() {
            "--reward-weights --deviation".into()
        } else {
            format!("{source}, --deviation")
        };
    }
    if spec != scenario.reward() {
        scenario = scenario.with_reward(&spec);
    }
    Ok((scenario, source))
}

/// The scenario to evaluate on: `--scenario`, else the checkpoint's training scenario, else the
/// default benchmark.
pub fn resolve_scenario(
    requested: Option<&str>,
    loaded: &LoadedPolicy,
) -> anyhow::Result<Scenario> {
    if let Some(s) = requested {
        return Ok(crate::scenario::load(s)?);
    }
    match loaded.train_scenario() {
        Some(s) => crate::scenario::load(&s).map_err(|e| {
            UsageError(format!(
                "checkpoint {} was trained on scenario `{s}`, which cannot be loaded ({e}); pass --scenario",
                loaded.checkpoint.display()
            ))
            .into()
        }),
        None => Ok(Scenario::default()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_and_sample_std() {
        let (m, s) = mean_std(&[1.0, 2.0, 3.0]);
        assert!((m - 2.0).abs() < 1e-12 && (s - 1.0).abs() < 1e-12);
        assert_eq!(mean_std(&[4.0]), (4.0, 0.0));
    }

    #[test]
    fn held_out_seeds_are_consecutive_and_far_from_training_eval_seeds() {
        let s = held_out_seeds(HELD_OUT_SEED_BASE, 3);
        assert_eq!(
            s,
            vec![
                HELD_OUT_SEED_BASE,
                HELD_OUT_SEED_BASE + 1,
                HELD_OUT_SEED_BASE + 2
            ]
        );
        let train_eval = TrainConfig::default().eval_seed;
        assert!(HELD_OUT_SEED_BASE > train_eval + 1_000_000);
    }
}
