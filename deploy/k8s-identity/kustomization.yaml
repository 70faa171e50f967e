# Worker identities on Kubernetes: an overlay of the base (deploy/k8s) in which every worker has
# its own token, bound to its name in the learner's tokens file, instead of the shared token
# (docs/protocol.md, "Security"). Apply with `kubectl apply -k deploy/k8s-identity` after
# replacing the placeholder tokens of worker-tokens.yaml.
#
# Both the learner's tokens file and the workers' tokens come from the Secret
# wavebreak-worker-tokens: the learner mounts only its key `tokens` (NAME SHA256 lines), each
# worker Deployment only its own key, so no pod can read another worker's token. The learner
# reads its file again every second, and a Secret volume follows an update of the Secret within
# the kubelet's sync period (about a minute): removing a worker's line and its key revokes that
# worker alone, adding both (and a Deployment like worker-1's) admits one more, without a
# restart. A worker joins under its own name (--name), so each is a Deployment of one replica
# with a fixed name; the base's scalable `worker` Deployment and its shared-token Secret are
# dropped here.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: wavebreak
labels:
  - pairs:
      app.kubernetes.io/part-of: wavebreak
    includeTemplates: true
resources:
  - ../k8s
  - worker-tokens.yaml
  - workers.yaml
patches:
  # The learner: a tokens file instead of the shared token.
  - target:
      kind: StatefulSet
      name: learner
    patch: |-
      - op: add
        path: /spec/template/spec/containers/0/args/-
        value: --tokens-file=/var/run/wavebreak/tokens/tokens
      - op: remove
        path: /spec/template/spec/containers/0/env
      - op: add
        path: /spec/template/spec/containers/0/volumeMounts/-
        value:
          name: worker-tokens
          mountPath: /var/run/wavebreak/tokens
          readOnly: true
      - op: add
        path: /spec/template/spec/volumes/-
        value:
          name: worker-tokens
          secret:
            secretName: wavebreak-worker-tokens
            items:
              - key: tokens
                path: tokens
  - patch: |-
      $patch: delete
      apiVersion: apps/v1
      kind: Deployment
      metadata:
        name: worker
  - patch: |-
      $patch: delete
      apiVersion: v1
      kind: Secret
      metadata:
        name: wavebreak-token
