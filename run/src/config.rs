//! The run file: the training run ([`TrainConfig`], the same on both paths) plus the
//! distributed settings of a `[distributed]` table (read by the service; `--local` takes
//! `max_updates` and `max_failed_updates` from it too).
//!
//! A `--config` file is a `TrainConfig` TOML that may carry one extra `[distributed]` table:
//!
//! ```toml
//! scenario = "shockwave"
//! n_envs = 8
//! [distributed]
//! mode = "sync"
//! sync_timeout_secs = 30.0
//! ```

use std::path::{Path, PathBuf};
use std::time::Duration;

use learner::TrainConfig;
use serde::{Deserialize, Serialize};

/// The default `max_message_bytes`: the protocol's limit, `proto::DEFAULT_MAX_MESSAGE_BYTES`
/// (64 MiB; this crate knows nothing of the wire, a test of the service checks the two agree).
pub const DEFAULT_MAX_MESSAGE_BYTES: usize = 64 * 1024 * 1024;

/// How the learner turns batches into updates.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Synchronous on-policy PPO: every worker collects one batch with version k, the learner
    /// updates once, publishes k+1. A batch of any other version is stale.
    #[default]
    Sync,
    /// Asynchronous: workers collect back to back; the learner updates whenever it holds
    /// `batches_per_update` batches no older than `max_policy_lag` versions.
    Async,
}

impl Mode {
    /// The names `--mode` and the run file accept.
    pub const NAMES: [&'static str; 2] = ["sync", "async"];

    /// The name of the mode (`sync`, `async`), as the run file spells it.
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Sync => "sync",
            Mode::Async => "async",
        }
    }
}

impl std::fmt::Display for Mode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Mode {
    type Err = String;

    fn from_str(s: &str) -> Result<Mode, String> {
        match s {
            "sync" => Ok(Mode::Sync),
            "async" => Ok(Mode::Async),
            _ => Err(format!("`{s}`: expected sync or async")),
        }
    }
}

/// The `[distributed]` table: settings that only the networked path has.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DistributedConfig {
    /// Synchronous (default) or asynchronous collection.
    pub mode: Mode,
    /// Async mode: a batch collected with version v is used while `current - v <= max_policy_lag`.
    /// Sync mode ignores it (lag 0).
    pub max_policy_lag: u64,
    /// Sync mode: once the first batch of version k is in, wait at most this long for the other
    /// workers before updating with what arrived; a vanished worker cannot stall training.
    pub sync_timeout_secs: f64,
    /// Replaced by the top-level `batches_per_update` (refused with a message saying so).
    #[serde(skip_serializing)]
    pub async_batches: Option<u64>,
    /// Replaced by the top-level `batches_per_update` (refused with a message saying so).
    #[serde(skip_serializing)]
    pub min_workers: Option<u64>,
    /// Interval of worker heartbeats, announced in the assignment.
    pub heartbeat_secs: u32,
    /// A worker silent for this long (no batch, no heartbeat) is dropped from the registry.
    pub worker_timeout_secs: f64,
    /// Largest encoded gRPC message accepted or sent, bytes (both directions).
    pub max_message_bytes: usize,
    /// Stop after this many updates even if `total_env_steps` is not reached (0: no limit).
    pub max_updates: u64,
    /// Refuse joins beyond this many live workers.
    pub max_workers: usize,
    /// Stop with an error after this many PPO updates in a row failed (each failed update drops
    /// its batches, keeps the version and is counted as `update_failed`).
    pub max_failed_updates: u32,
    /// Quarantine a worker after this many of its messages in a row were rejected (0: never).
    pub quarantine_after: u32,
    /// How long a quarantined worker's name is refused, seconds.
    pub quarantine_secs: f64,
}

impl Default for DistributedConfig {
    fn default() -> Self {
        DistributedConfig {
            mode: Mode::Sync,
            max_policy_lag: 2,
            async_batches: None,
            sync_timeout_secs: 30.0,
            min_workers: None,
            heartbeat_secs: 5,
            worker_timeout_secs: 30.0,
            max_message_bytes: DEFAULT_MAX_MESSAGE_BYTES,
            max_updates: 0,
            max_workers: 256,
            max_failed_updates: 5,
            quarantine_after: 3,
            quarantine_secs: 60.0,
        }
    }
}

/// A configuration value that is out of range, or a file that does not parse.
#[derive(Debug, thiserror::Error)]
pub enum ConfigFileError {
    /// Reading the file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The TOML does not parse, or a `[distributed]` field is wrong.
    #[error("{origin}: {message}")]
    Invalid {
        /// File name (or "defaults").
        origin: String,
        /// What is wrong and what was expected.
        message: String,
    },
    /// A TrainConfig field is wrong.
    #[error(transparent)]
    Train(#[from] learner::ConfigError),
}

impl DistributedConfig {
    /// Checks ranges; the error names the field, the value and what was expected.
    pub fn validate(&self, origin: &str) -> Result<(), ConfigFileError> {
        let bad = |field: &str, value: String, expected: &str| ConfigFileError::Invalid {
            origin: origin.to_string(),
            message: format!("distributed.{field} = {value}: expected {expected}"),
        };
        if !(self.sync_timeout_secs.is_finite() && self.sync_timeout_secs > 0.0) {
            return Err(bad(
                "sync_timeout_secs",
                self.sync_timeout_secs.to_string(),
                "a positive number of seconds",
            ));
        }
        if !(self.worker_timeout_secs.is_finite() && self.worker_timeout_secs > 0.0) {
            return Err(bad(
                "worker_timeout_secs",
                self.worker_timeout_secs.to_string(),
                "a positive number of seconds",
            ));
        }
        if self.heartbeat_secs == 0 || f64::from(self.heartbeat_secs) >= self.worker_timeout_secs {
            return Err(bad(
                "heartbeat_secs",
                self.heartbeat_secs.to_string(),
                "at least 1 and below worker_timeout_secs",
            ));
        }
        if self.max_message_bytes < 64 * 1024 {
            return Err(bad(
                "max_message_bytes",
                self.max_message_bytes.to_string(),
                "at least 65536",
            ));
        }
        for (field, value) in [
            ("async_batches", self.async_batches),
            ("min_workers", self.min_workers),
        ] {
            if let Some(v) = value {
                return Err(bad(
                    field,
                    v.to_string(),
                    &format!(
                        "no such setting any more: the batches of one update are the top-level \
                         `batches_per_update` (both modes, and --local); write batches_per_update = {v} \
                         above the [distributed] table"
                    ),
                ));
            }
        }
        if self.max_workers == 0 {
            return Err(bad("max_workers", "0".into(), "at least 1"));
        }
        if self.max_failed_updates == 0 {
            return Err(bad("max_failed_updates", "0".into(), "at least 1"));
        }
        if !(self.quarantine_secs.is_finite() && self.quarantine_secs >= 0.0) {
            return Err(bad(
                "quarantine_secs",
                self.quarantine_secs.to_string(),
                "a non-negative number of seconds",
            ));
        }
        Ok(())
    }

    /// How long a quarantined worker is refused.
    pub fn quarantine(&self) -> Duration {
        Duration::from_secs_f64(self.quarantine_secs)
    }

    /// The sync barrier's timeout.
    pub fn sync_timeout(&self) -> Duration {
        Duration::from_secs_f64(self.sync_timeout_secs)
    }

    /// How long a silent worker stays registered.
    pub fn worker_timeout(&self) -> Duration {
        Duration::from_secs_f64(self.worker_timeout_secs)
    }

    /// The largest policy lag accepted in the current mode.
    pub fn effective_max_lag(&self) -> u64 {
        match self.mode {
            Mode::Sync => 0,
            Mode::Async => self.max_policy_lag,
        }
    }
}

/// The text of `server/default-run.toml`, the run of `learner train` with no `--config`.
pub const DEFAULT_RUN: &str = include_str!("../../server/default-run.toml");

/// A training run file: TrainConfig fields at the top level plus an optional `[distributed]`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RunConfig {
    /// The training run (same meaning as for `--local`).
    pub train: TrainConfig,
    /// The networked path's settings.
    pub distributed: DistributedConfig,
}

impl RunConfig {
    /// Parses the text of a run file (see the module docs); `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<RunConfig, ConfigFileError> {
        let mut table: toml::Table =
            toml::from_str(text).map_err(|e| ConfigFileError::Invalid {
                origin: origin.to_string(),
                message: e.to_string(),
            })?;
        let distributed = match table.remove("distributed") {
            None => DistributedConfig::default(),
            Some(value) => {
                value
                    .try_into()
                    .map_err(|e: toml::de::Error| ConfigFileError::Invalid {
                        origin: origin.to_string(),
                        message: format!("[distributed]: {e}"),
                    })?
            }
        };
        let rest = toml::to_string(&table).map_err(|e| ConfigFileError::Invalid {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        let train = TrainConfig::from_toml_str(&rest, origin)?;
        distributed.validate(origin)?;
        Ok(RunConfig { train, distributed })
    }

    /// The run `learner train` does without `--config`: `server/default-run.toml`, compiled in
    /// (shockwave, objective min flux, 1.5 M env steps; the file says why).
    pub fn default_run() -> RunConfig {
        Self::from_toml_str(DEFAULT_RUN, "server/default-run.toml")
            .expect("the shipped default run file is valid (tested)")
    }

    /// Reads a run file.
    pub fn load(path: &Path) -> Result<RunConfig, ConfigFileError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigFileError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// Serialises back to the run-file format (written to the run directory as config.toml).
    pub fn to_toml_string(&self) -> String {
        let mut text = self.train.to_toml_string();
        if let Ok(dist) = toml::to_string(&self.distributed) {
            text.push_str("\n[distributed]\n");
            text.push_str(&dist);
        }
        text
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_run_file_is_valid_and_says_what_it_trains() {
        let cfg = RunConfig::default_run();
        assert_eq!(cfg.train.scenario, "ring-stopgo");
        assert_eq!(cfg.train.reward_weights, Some([0.0, 0.5, 0.5]));
        assert_eq!(cfg.distributed, DistributedConfig::default());
        cfg.train.validate().unwrap();
    }

    /// The other run files shipped beside the default one load and validate.
    #[test]
    fn the_shipped_run_files_are_valid() {
        let lwr = RunConfig::from_toml_str(
            include_str!("../../server/lwr-min-flux.toml"),
            "server/lwr-min-flux.toml",
        )
        .unwrap();
        assert_eq!(lwr.train.scenario, "shockwave");
        assert_eq!(lwr.train.reward_weights, Some([1.0, 0.0, 0.0]));
        lwr.train.validate().unwrap();
        let paper = RunConfig::from_toml_str(
            include_str!("../../server/paper-ring-stopgo.toml"),
            "server/paper-ring-stopgo.toml",
        )
        .unwrap();
        // The same samples per update as the default run (batches x n_envs x rollout_steps).
        let default = RunConfig::default_run();
        let batch = |t: &TrainConfig| t.batches_per_update * t.n_envs * t.rollout_steps;
        assert_eq!(default.train.batches_per_update, 2);
        assert_eq!(batch(&paper.train), batch(&default.train));
        assert_eq!(paper.train.ppo, default.train.ppo);
        paper.train.validate().unwrap();
    }

    #[test]
    fn distributed_table_is_split_off() {
        let cfg = RunConfig::from_toml_str(
            "n_envs = 3\n[distributed]\nmode = \"async\"\nmax_policy_lag = 4\n",
            "t.toml",
        )
        .unwrap();
        assert_eq!(cfg.train.n_envs, 3);
        assert_eq!(cfg.distributed.mode, Mode::Async);
        assert_eq!(cfg.distributed.max_policy_lag, 4);
    }

    #[test]
    fn unknown_distributed_field_is_an_error() {
        let err = RunConfig::from_toml_str("[distributed]\nmood = 1\n", "t.toml").unwrap_err();
        assert!(err.to_string().contains("mood"), "{err}");
    }

    #[test]
    fn round_trips() {
        let cfg = RunConfig::default();
        let back = RunConfig::from_toml_str(&cfg.to_toml_string(), "x").unwrap();
        assert_eq!(back, cfg);
    }
}
