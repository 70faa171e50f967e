# The training configuration the learner reads (`learner train --config /etc/wavebreak/train.toml`).
# Every key is documented in docs/training.md; omitted keys take their defaults.
apiVersion: v1
kind: ConfigMap
metadata:
  name: wavebreak-train
data:
  train.toml: |
    scenario = "shockwave"
    seed = 0
    total_env_steps = 2000000
