# wavebreak on Kubernetes: a Kustomize base. Apply with `kubectl apply -k deploy/k8s`.
# Overlays set the image (images:), the worker replica count and the token Secret.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: wavebreak
labels:
  - pairs:
      app.kubernetes.io/part-of: wavebreak
resources:
  - namespace.yaml
  - secret.yaml
  - configmap.yaml
  - learner.yaml
  - learner-service.yaml
  - worker.yaml
images:
  - name: wavebreak
    newName: wavebreak
    newTag: latest
