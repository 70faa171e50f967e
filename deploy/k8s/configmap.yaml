# The training configuration the learner reads (`learner train --config /etc/wavebreak/train.toml`).
# The keys are TrainConfig's (learner/src/config.rs, each documented there) plus an optional
# [distributed] table (docs/protocol.md); omitted keys take their defaults. This is the run of
# `learner train` without --config (server/default-run.toml, which says why each value) with a
# larger budget: only total_env_steps differs. tests/tests/deploy_k8s.rs loads this text with the
# learner's own loader (server::config::RunConfig) and compares it with that file.
apiVersion: v1
kind: ConfigMap
metadata:
  name: wavebreak-train
data:
  train.toml: |
    scenario = "ring-stopgo"
    reward_weights = [0.0, 0.5, 0.5]
    seed = 1
    n_envs = 16
    rollout_steps = 64
    batches_per_update = 2
    total_env_steps = 2_000_000
    checkpoint_every = 10
    keep_checkpoints = 3
    eval_episodes = 8
    [ppo]
    learning_rate = 3e-4
    gamma = 0.95
    n_minibatches = 16
    init_action_mean = 0.57
    init_log_std = -2.0
