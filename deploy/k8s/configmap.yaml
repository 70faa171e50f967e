# The training configuration the learner reads (`learner train --config /etc/wavebreak/train.toml`).
# The keys are TrainConfig's (learner/src/config.rs, each documented there) plus an optional
# [distributed] table (docs/protocol.md); omitted keys take their defaults. This is the run of
# `learner train` without --config (server/default-run.toml), with a larger budget.
apiVersion: v1
kind: ConfigMap
metadata:
  name: wavebreak-train
data:
  train.toml: |
    scenario = "shockwave"
    reward_weights = [1.0, 0.0, 0.0]
    seed = 0
    n_envs = 16
    rollout_steps = 128
    total_env_steps = 4000000
    [ppo]
    learning_rate = 1e-3
    init_log_std = -0.5
