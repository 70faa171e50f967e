//! Fixtures shared by the CLI tests of `server/tests`: a shockwave in miniature, a two-update
//! training run file, and untrained 8-wide checkpoints for it.
#![allow(dead_code)] // each test binary uses a subset

use std::path::{Path, PathBuf};

use learner::{CheckpointMeta, CheckpointStore, PpoConfig, PpoLearner};

/// 20 cells, `steps` control steps of one PDE step each (interval 0.045): a shockwave in
/// miniature, named `name`.
pub fn tiny_scenario_toml(name: &str, steps: u32) -> String {
    format!(
        r#"
name = "{name}"
[road]
length = 1.0
cells = 20
boundary = "open"
[initial]
segments = [
  {{ from = 0.0, to = 0.4, rho_range = [0.6, 0.7] }},
  {{ from = 0.4, to = 0.6, rho_range = [0.85, 0.95] }},
  {{ from = 0.6, to = 1.0, rho = 0.55 }},
]
[[av]]
position_range = [0.05, 0.2]
alpha = 0.6
speed = 1.0
[time]
horizon = {horizon:.6}
cfl = 0.9
save_every = 0.045
[control]
interval = 0.045
sensors = 5
"#,
        horizon = 0.045 * f64::from(steps)
    )
}

/// Writes [`tiny_scenario_toml`] to `<dir>/<name>.toml` and returns the path.
pub fn write_tiny_scenario(dir: &Path, name: &str, steps: u32) -> PathBuf {
    let p = dir.join(format!("{name}.toml"));
    std::fs::write(&p, tiny_scenario_toml(name, steps)).unwrap();
    p
}

/// The scenario of [`tiny_scenario_toml`].
pub fn tiny_scenario(name: &str, steps: u32) -> sim::Scenario {
    sim::Scenario::from_toml_str(&tiny_scenario_toml(name, steps), &format!("{name}.toml")).unwrap()
}

/// Two updates of 20 samples with 8-wide networks.
pub const TINY_TRAIN: &str = r#"
n_envs = 2
rollout_steps = 10
total_env_steps = 40
checkpoint_every = 1
eval_episodes = 1
[ppo]
actor_hidden = [8]
critic_hidden = [8]
update_epochs = 1
n_minibatches = 2
"#;

/// Saves an untrained 8-wide policy for `sc` in `<dir>/checkpoints` and returns the
/// checkpoint's directory. `init_action_mean` is the mean head's bias (1.0: about V_max).
pub fn untrained_checkpoint(dir: &Path, sc: &sim::Scenario, init_action_mean: f32) -> PathBuf {
    let cfg = PpoConfig {
        actor_hidden: vec![8],
        critic_hidden: vec![8],
        init_action_mean,
        ..PpoConfig::default()
    };
    let learner = PpoLearner::new(cfg, sc.obs_dim(), sc.act_dim(), 7).unwrap();
    let store = CheckpointStore::new(dir.join("checkpoints"), 2).unwrap();
    learner
        .save_checkpoint(&store, &CheckpointMeta::new(0, vec![7], 0.0, None, None))
        .unwrap()
}
