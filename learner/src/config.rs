//! Hyper-parameters: [`PpoConfig`] (the update) and [`TrainConfig`] (a whole run).
//!
//! Both are plain serde structs read from TOML with `deny_unknown_fields`, so a misspelt key is an
//! error rather than a silently ignored default. Defaults are CleanRL's `ppo_continuous_action.py`
//! adapted to the shockwave scenario: a low-dimensional joint action in [0, 1], a short episode,
//! dense rewards of order 0.1-1 per step.

use serde::{Deserialize, Serialize};
use std::path::Path;

/// A configuration value out of range, or a file that does not parse.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// A field has a value outside its domain.
    #[error("{origin}: field `{field}` = {value}: expected {expected}")]
    Invalid {
        /// The file (or "PpoConfig"/"TrainConfig" when built in code).
        origin: String,
        /// Dotted field name, e.g. `ppo.clip_coef`.
        field: String,
        /// The offending value, as written.
        value: String,
        /// What would have been accepted.
        expected: String,
    },
    /// The TOML text does not parse (unknown field, wrong type, syntax).
    #[error("{origin}: {message}")]
    Parse {
        /// The file the text came from.
        origin: String,
        /// The parser's message (names line, column and key).
        message: String,
    },
    /// The file cannot be read.
    #[error("{origin}: cannot read: {source}")]
    Io {
        /// The path.
        origin: String,
        /// The underlying error.
        source: std::io::Error,
    },
}

/// Activation function of the hidden layers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Activation {
    /// Hyperbolic tangent (CleanRL's choice for continuous control).
    #[default]
    Tanh,
    /// Rectified linear unit.
    Relu,
}

impl Activation {
    /// The name used in TOML and in the weights' metadata.
    pub fn as_str(self) -> &'static str {
        match self {
            Activation::Tanh => "tanh",
            Activation::Relu => "relu",
        }
    }

    /// Parses the name written by [`Activation::as_str`].
    pub fn parse(s: &str) -> Option<Activation> {
        match s {
            "tanh" => Some(Activation::Tanh),
            "relu" => Some(Activation::Relu),
            _ => None,
        }
    }
}

/// PPO hyper-parameters (network shape, optimiser, loss). One line of doc per field.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PpoConfig {
    /// Hidden layer widths of the actor MLP.
    pub actor_hidden: Vec<usize>,
    /// Hidden layer widths of the critic MLP.
    pub critic_hidden: Vec<usize>,
    /// Activation of every hidden layer.
    pub activation: Activation,
    /// Initial mean of every AV's desired speed (fraction of V_max), set through the head's bias.
    pub init_action_mean: f32,
    /// Initial state-independent log standard deviation of the Gaussian.
    pub init_log_std: f32,
    /// Adam learning rate at the start of training.
    pub learning_rate: f64,
    /// Decay the learning rate linearly to 0 over `anneal_env_steps`.
    pub anneal_lr: bool,
    /// Env steps over which the learning rate decays (0: TrainConfig.total_env_steps; no decay without a TrainConfig).
    pub anneal_env_steps: u64,
    /// Adam epsilon (CleanRL: 1e-5, not PyTorch's 1e-8).
    pub adam_eps: f64,
    /// Adam first-moment decay.
    pub adam_beta1: f64,
    /// Adam second-moment decay.
    pub adam_beta2: f64,
    /// Discount factor.
    pub gamma: f64,
    /// GAE lambda.
    pub gae_lambda: f64,
    /// Passes over each batch.
    pub update_epochs: usize,
    /// Minibatches per epoch (minibatch size = batch size / this).
    pub n_minibatches: usize,
    /// Normalise advantages to zero mean, unit variance within each minibatch.
    pub norm_adv: bool,
    /// Surrogate clipping coefficient epsilon.
    pub clip_coef: f64,
    /// Clip the value loss around the old values with `clip_coef` as well.
    pub clip_vloss: bool,
    /// Weight of the entropy bonus.
    pub ent_coef: f64,
    /// Weight of the value loss.
    pub vf_coef: f64,
    /// Global gradient-norm clipping threshold.
    pub max_grad_norm: f64,
    /// Stop the epochs early once the approximate KL of an epoch exceeds this (absent: never).
    pub target_kl: Option<f64>,
    /// Scale rewards by the running standard deviation of the discounted return.
    pub normalize_rewards: bool,
    /// Clip scaled rewards to [-reward_clip, reward_clip].
    pub reward_clip: f64,
    /// Clip normalised observations to [-obs_clip, obs_clip].
    pub obs_clip: f64,
    /// Threads of the rayon pool the update runs in. With 2 or more, each minibatch's critic half
    /// runs on a second thread beside the actor half: the same numbers, bit for bit, ~1.3x faster
    /// on a machine with a free core, slower on a loaded one (the halves meet every minibatch).
    /// 1, the default, is the robust choice on a shared machine (docs/benchmarks.md, issue 25).
    pub threads: usize,
}

impl Default for PpoConfig {
    fn default() -> Self {
        PpoConfig {
            actor_hidden: vec![64, 64],
            critic_hidden: vec![64, 64],
            activation: Activation::Tanh,
            init_action_mean: 0.75,
            init_log_std: -1.0,
            learning_rate: 3e-4,
            anneal_lr: true,
            anneal_env_steps: 0,
            adam_eps: 1e-5,
            adam_beta1: 0.9,
            adam_beta2: 0.999,
            gamma: 0.99,
            gae_lambda: 0.95,
            update_epochs: 10,
            n_minibatches: 32,
            norm_adv: true,
            clip_coef: 0.2,
            clip_vloss: true,
            ent_coef: 0.0,
            vf_coef: 0.5,
            max_grad_norm: 0.5,
            target_kl: None,
            normalize_rewards: true,
            reward_clip: 10.0,
            obs_clip: 10.0,
            threads: 1,
        }
    }
}

fn invalid(
    origin: &str,
    field: &str,
    value: impl std::fmt::Display,
    expected: &str,
) -> ConfigError {
    ConfigError::Invalid {
        origin: origin.to_string(),
        field: field.to_string(),
        value: value.to_string(),
        expected: expected.to_string(),
    }
}

fn check_f(origin: &str, field: &str, v: f64, ok: bool, expected: &str) -> Result<(), ConfigError> {
    if v.is_finite() && ok {
        Ok(())
    } else {
        Err(invalid(origin, field, v, expected))
    }
}

impl PpoConfig {
    /// Checks every field; the error names the field, its value and what was expected.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.validate_in("PpoConfig", "")
    }

    fn validate_in(&self, origin: &str, prefix: &str) -> Result<(), ConfigError> {
        let f = |name: &str| format!("{prefix}{name}");
        for (name, hidden) in [
            ("actor_hidden", &self.actor_hidden),
            ("critic_hidden", &self.critic_hidden),
        ] {
            if hidden.is_empty() || hidden.len() > 8 || hidden.iter().any(|&h| h == 0 || h > 4096) {
                return Err(invalid(
                    origin,
                    &f(name),
                    format!("{hidden:?}"),
                    "1 to 8 widths, each in 1..=4096",
                ));
            }
        }
        let m = self.init_action_mean as f64;
        check_f(
            origin,
            &f("init_action_mean"),
            m,
            (0.0..=1.0).contains(&m),
            "a speed fraction in [0, 1]",
        )?;
        let s = self.init_log_std as f64;
        check_f(
            origin,
            &f("init_log_std"),
            s,
            (-10.0..=2.0).contains(&s),
            "a log std in [-10, 2]",
        )?;
        check_f(
            origin,
            &f("learning_rate"),
            self.learning_rate,
            self.learning_rate > 0.0 && self.learning_rate < 1.0,
            "a rate in (0, 1)",
        )?;
        check_f(
            origin,
            &f("adam_eps"),
            self.adam_eps,
            self.adam_eps > 0.0,
            "a positive epsilon",
        )?;
        for (name, v) in [
            ("adam_beta1", self.adam_beta1),
            ("adam_beta2", self.adam_beta2),
        ] {
            check_f(
                origin,
                &f(name),
                v,
                (0.0..1.0).contains(&v),
                "a decay in [0, 1)",
            )?;
        }
        check_f(
            origin,
            &f("gamma"),
            self.gamma,
            (0.0..=1.0).contains(&self.gamma),
            "a discount in [0, 1]",
        )?;
        check_f(
            origin,
            &f("gae_lambda"),
            self.gae_lambda,
            (0.0..=1.0).contains(&self.gae_lambda),
            "a lambda in [0, 1]",
        )?;
        if self.update_epochs == 0 || self.update_epochs > 1000 {
            return Err(invalid(
                origin,
                &f("update_epochs"),
                self.update_epochs,
                "1..=1000 epochs",
            ));
        }
        if self.n_minibatches == 0 || self.n_minibatches > 65536 {
            return Err(invalid(
                origin,
                &f("n_minibatches"),
                self.n_minibatches,
                "1..=65536 minibatches",
            ));
        }
        check_f(
            origin,
            &f("clip_coef"),
            self.clip_coef,
            self.clip_coef > 0.0 && self.clip_coef < 1.0,
            "a clip coefficient in (0, 1)",
        )?;
        check_f(
            origin,
            &f("ent_coef"),
            self.ent_coef,
            self.ent_coef >= 0.0,
            "a non-negative weight",
        )?;
        check_f(
            origin,
            &f("vf_coef"),
            self.vf_coef,
            self.vf_coef >= 0.0,
            "a non-negative weight",
        )?;
        check_f(
            origin,
            &f("max_grad_norm"),
            self.max_grad_norm,
            self.max_grad_norm > 0.0,
            "a positive norm",
        )?;
        if let Some(kl) = self.target_kl {
            check_f(
                origin,
                &f("target_kl"),
                kl,
                kl > 0.0,
                "a positive KL (or leave it out)",
            )?;
        }
        check_f(
            origin,
            &f("reward_clip"),
            self.reward_clip,
            self.reward_clip > 0.0,
            "a positive bound",
        )?;
        check_f(
            origin,
            &f("obs_clip"),
            self.obs_clip,
            self.obs_clip > 0.0,
            "a positive bound",
        )?;
        if self.threads == 0 || self.threads > 256 {
            return Err(invalid(
                origin,
                &f("threads"),
                self.threads,
                "1..=256 threads",
            ));
        }
        Ok(())
    }

    /// Parses TOML text (unknown fields are errors) and validates it.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<PpoConfig, ConfigError> {
        let cfg: PpoConfig = toml::from_str(text).map_err(|e| ConfigError::Parse {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        cfg.validate_in(origin, "")?;
        Ok(cfg)
    }
}

/// A whole single-process or distributed training run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Built-in scenario name (`sim::Scenario::builtin_names`) or path to a scenario TOML.
    pub scenario: String,
    /// Reward weights [w1, w2, w3] of r = w1 min-flux + w2 ego-speed - w3 TV(speed) that replace
    /// the scenario's `[control] reward_weights` (None: the scenario's own). Lets one scenario be
    /// trained for another objective without copying its file; see [`TrainConfig::scenario_for_training`].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reward_weights: Option<[f64; 3]>,
    /// The deviation term w3 multiplies, `"std"` (standard deviation of speed across vehicles)
    /// or `"tv"` (total variation), replacing the scenario's `[control] deviation` (None: the
    /// scenario's own, default "std").
    #[serde(skip_serializing_if = "Option::is_none")]
    pub deviation: Option<sim::Deviation>,
    /// Weight of the delay term, replacing the scenario's `[control] delay_weight`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub delay_weight: Option<f64>,
    /// Weight of the fuel term, replacing the scenario's `[control] fuel_weight`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fuel_weight: Option<f64>,
    /// Each agent's reward on a scenario observed per AV (`[control] reward`: `"global"`, the
    /// road's step reward for every AV, or `"local"`, the same terms over the AV's own window),
    /// replacing the scenario's (None: the scenario's own; `for_control` makes a road-observed
    /// scenario's agents global). Ignored on a scenario with the road observation; `"local"`
    /// with a fuel weight is refused.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub agent_reward: Option<sim::AgentReward>,
    /// Master seed: network init, minibatch order, env seeds and action noise derive from it.
    pub seed: u64,
    /// Environments per collector (per worker in the distributed path).
    pub n_envs: usize,
    /// Control steps per environment in one batch.
    pub rollout_steps: usize,
    /// Batches of `n_envs x rollout_steps` samples in one update. `learner train --local` runs
    /// this many collectors side by side, seeded as that many workers would be; the learner
    /// service updates on this many batches no more than `max_policy_lag` behind (async), or on
    /// one batch of the current version from every worker that was sent it, at least this many
    /// (sync: the run waits for its fleet; fewer only when the barrier times out). With this
    /// many workers both paths train alike.
    pub batches_per_update: usize,
    /// Stop after this many env steps (summed over environments).
    pub total_env_steps: u64,
    /// PPO hyper-parameters.
    pub ppo: PpoConfig,
    /// Write a checkpoint every this many updates (0: only at the end).
    pub checkpoint_every: u64,
    /// Checkpoints kept besides the best one.
    pub keep_checkpoints: usize,
    /// Deterministic evaluation episodes run at each checkpoint (0: none).
    pub eval_episodes: usize,
    /// First evaluation seed; episode i uses eval_seed + i, the same at every checkpoint.
    pub eval_seed: u64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            scenario: "shockwave".to_string(),
            reward_weights: None,
            deviation: None,
            delay_weight: None,
            fuel_weight: None,
            agent_reward: None,
            seed: 1,
            n_envs: 16,
            rollout_steps: 128,
            batches_per_update: 1,
            total_env_steps: 200_000,
            ppo: PpoConfig::default(),
            checkpoint_every: 10,
            keep_checkpoints: 3,
            eval_episodes: 4,
            eval_seed: 1_000_000,
        }
    }
}

impl TrainConfig {
    /// Checks every field, including `ppo.*`.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.validate_in("TrainConfig")
    }

    fn validate_in(&self, origin: &str) -> Result<(), ConfigError> {
        if self.scenario.trim().is_empty() {
            return Err(invalid(
                origin,
                "scenario",
                "\"\"",
                "a built-in scenario name or a path",
            ));
        }
        if self.n_envs == 0 || self.n_envs > 65536 {
            return Err(invalid(
                origin,
                "n_envs",
                self.n_envs,
                "1..=65536 environments",
            ));
        }
        if self.rollout_steps == 0 || self.rollout_steps > 1_000_000 {
            return Err(invalid(
                origin,
                "rollout_steps",
                self.rollout_steps,
                "1..=1000000 steps",
            ));
        }
        if self.batches_per_update == 0 || self.batches_per_update > 4096 {
            return Err(invalid(
                origin,
                "batches_per_update",
                self.batches_per_update,
                "1..=4096 batches",
            ));
        }
        if self.total_env_steps == 0 {
            return Err(invalid(
                origin,
                "total_env_steps",
                self.total_env_steps,
                "a positive number of env steps",
            ));
        }
        let batch = self.n_envs * self.rollout_steps;
        if batch < self.ppo.n_minibatches {
            return Err(invalid(
                origin,
                "ppo.n_minibatches",
                self.ppo.n_minibatches,
                &format!("at most n_envs * rollout_steps = {batch}"),
            ));
        }
        if self.keep_checkpoints == 0 {
            return Err(invalid(origin, "keep_checkpoints", 0, "at least 1"));
        }
        if let Some(w) = self.reward_weights
            && (w.iter().any(|x| !x.is_finite()) || w.iter().all(|&x| x == 0.0))
        {
            return Err(invalid(
                origin,
                "reward_weights",
                format!("{w:?}"),
                "three finite weights, not all zero",
            ));
        }
        for (field, w) in [
            ("delay_weight", self.delay_weight),
            ("fuel_weight", self.fuel_weight),
        ] {
            if let Some(w) = w
                && !w.is_finite()
            {
                return Err(invalid(origin, field, w, "a finite weight"));
            }
        }
        if self.agent_reward == Some(sim::AgentReward::Local)
            && self.fuel_weight.is_some_and(|w| w != 0.0)
        {
            return Err(invalid(
                origin,
                "agent_reward",
                "\"local\"",
                "\"global\" with a fuel_weight (the local reward has no fuel term)",
            ));
        }
        self.ppo.validate_in(origin, "ppo.")
    }

    /// Parses TOML text (unknown fields are errors) and validates it.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<TrainConfig, ConfigError> {
        let cfg: TrainConfig = toml::from_str(text).map_err(|e| ConfigError::Parse {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        cfg.validate_in(origin)?;
        Ok(cfg)
    }

    /// Reads and validates a TOML file.
    pub fn load(path: &Path) -> Result<TrainConfig, ConfigError> {
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            origin: origin.clone(),
            source,
        })?;
        Self::from_toml_str(&text, &origin)
    }

    /// Serialises to TOML (round-trips through [`TrainConfig::from_toml_str`]).
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }

    /// The scenario this run trains on: `scenario` with `reward_weights` (and the other reward
    /// fields) applied when set, observed per AV when AVs arrive with the traffic on a
    /// road-observed scenario (`sim::Scenario::for_control`: one policy shared by every AV).
    /// Every training path (in-process, the learner service and what it sends to workers) uses
    /// this.
    pub fn scenario_for_training(&self, loaded: sim::Scenario) -> sim::Scenario {
        let mut spec = loaded.reward();
        if let Some(w) = self.reward_weights {
            spec.weights = w;
        }
        if let Some(d) = self.deviation {
            spec.deviation = d;
        }
        if let Some(w) = self.delay_weight {
            spec.delay = w;
        }
        if let Some(w) = self.fuel_weight {
            spec.fuel = w;
        }
        let scenario = if spec == loaded.reward() {
            loaded
        } else {
            loaded.with_reward(&spec)
        };
        // A road where AVs arrive with the traffic is trained per AV, one shared policy.
        let scenario = scenario.for_control();
        match self.agent_reward {
            Some(kind) if kind != scenario.agent_reward() => scenario.with_agent_reward(kind),
            _ => scenario,
        }
    }

    /// Writes the whole reward `spec` into this configuration's reward fields, so that the
    /// configuration alone says what the run trained on (`deviation` included, which scenario
    /// files may leave to its default). [`TrainConfig::scenario_for_training`] then applies it
    /// unchanged.
    pub fn pin_reward(&mut self, spec: &sim::RewardSpec) {
        self.reward_weights = Some(spec.weights);
        self.deviation = Some(spec.deviation);
        self.delay_weight = (spec.delay != 0.0).then_some(spec.delay);
        self.fuel_weight = (spec.fuel != 0.0).then_some(spec.fuel);
    }

    /// The PPO configuration the learner must be built with: `anneal_env_steps` = 0 resolved to
    /// `total_env_steps`. The server and [`crate::train_local_with`] both use this.
    pub fn resolved_ppo(&self) -> PpoConfig {
        let mut ppo = self.ppo.clone();
        if ppo.anneal_env_steps == 0 {
            ppo.anneal_env_steps = self.total_env_steps;
        }
        ppo
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_round_trip_through_toml() {
        let cfg = TrainConfig::default();
        cfg.validate().unwrap();
        let text = cfg.to_toml_string();
        let back = TrainConfig::from_toml_str(&text, "t.toml").unwrap();
        assert_eq!(back, cfg);
    }

    #[test]
    fn reward_weights_override_the_scenario_and_are_checked() {
        let cfg =
            TrainConfig::from_toml_str("reward_weights = [1.0, 0.0, 0.0]\n", "run.toml").unwrap();
        assert_eq!(cfg.reward_weights, Some([1.0, 0.0, 0.0]));
        let back = TrainConfig::from_toml_str(&cfg.to_toml_string(), "t.toml").unwrap();
        assert_eq!(back, cfg);
        let sc = sim::Scenario::load("shockwave").unwrap();
        assert_eq!(sc.reward_weights(), [0.2, 0.3, 0.5]);
        assert_eq!(
            cfg.scenario_for_training(sc.clone()).reward_weights(),
            [1.0, 0.0, 0.0]
        );
        assert_eq!(
            TrainConfig::default()
                .scenario_for_training(sc.clone())
                .reward_weights(),
            [0.2, 0.3, 0.5]
        );
        let tv = TrainConfig::from_toml_str(
            "deviation = \"tv\"\ndelay_weight = 0.5\nfuel_weight = 0.25\n",
            "run.toml",
        )
        .unwrap();
        let back = TrainConfig::from_toml_str(&tv.to_toml_string(), "t.toml").unwrap();
        assert_eq!(back, tv);
        let r = tv.scenario_for_training(sc.clone()).reward();
        assert_eq!(r.deviation, sim::Deviation::Tv);
        assert_eq!((r.weights, r.delay, r.fuel), ([0.2, 0.3, 0.5], 0.5, 0.25));
        assert_eq!(sc.reward().deviation, sim::Deviation::Std);
        // Pinned, the configuration states the whole reward, and applies it unchanged.
        let mut pinned = TrainConfig::default();
        pinned.pin_reward(&sc.reward());
        assert!(pinned.to_toml_string().contains("deviation = \"std\""));
        assert_eq!(
            pinned.scenario_for_training(sc.clone()).reward(),
            sc.reward()
        );
        let e = TrainConfig::from_toml_str("deviation = \"var\"\n", "run.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("run.toml") && e.contains("deviation"), "{e}");
        for bad in ["[0.0, 0.0, 0.0]", "[1.0, nan, 0.0]"] {
            let e = TrainConfig::from_toml_str(&format!("reward_weights = {bad}\n"), "run.toml")
                .unwrap_err()
                .to_string();
            assert!(
                e.contains("run.toml") && e.contains("reward_weights"),
                "{e}"
            );
        }
    }

    #[test]
    fn errors_name_field_value_and_expectation() {
        let err = TrainConfig::from_toml_str("[ppo]\nclip_coef = 1.5\n", "run.toml").unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("run.toml") && msg.contains("ppo.clip_coef") && msg.contains("1.5"),
            "{msg}"
        );
        assert!(msg.contains("expected"), "{msg}");
        let err = TrainConfig::from_toml_str("n_env = 3\n", "run.toml").unwrap_err();
        assert!(err.to_string().contains("n_env"), "{err}");
        let cfg = PpoConfig {
            actor_hidden: vec![],
            ..PpoConfig::default()
        };
        assert!(
            cfg.validate()
                .unwrap_err()
                .to_string()
                .contains("actor_hidden")
        );
    }
}
