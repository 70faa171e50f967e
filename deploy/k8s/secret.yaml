# The shared bearer token of learner and workers. Replace the value (or generate the Secret with
# `kubectl create secret generic wavebreak-token --from-literal=token=...`) before applying.
apiVersion: v1
kind: Secret
metadata:
  name: wavebreak-token
type: Opaque
stringData:
  token: change-me
