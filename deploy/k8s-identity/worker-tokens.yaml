# The workers' credentials. PLACEHOLDERS: replace every token (and its hash in `tokens`) before
# applying, e.g. for worker-0:
#   T=$(head -c 32 /dev/urandom | base64 | tr -d '/+=\n')
#   kubectl -n wavebreak create secret generic wavebreak-worker-tokens \
#     --from-literal=worker-0="$T" \
#     --from-literal=tokens="worker-0 $(printf %s "$T" | sha256sum | cut -d' ' -f1)" ...
# `tokens` is the learner's tokens file: one `NAME SHA256-HEX` line per worker, the SHA-256 of
# that worker's token; the other keys are the tokens, one per worker name.
apiVersion: v1
kind: Secret
metadata:
  name: wavebreak-worker-tokens
type: Opaque
stringData:
  tokens: |
    worker-0 d3cdc0221cf640541be794cc0b19eab46a070f5822a3fca826deda8948ec6625
    worker-1 7550995a937d8849724694ce87d1b069f8b8625f19db61374e4e6af99e29b394
  worker-0: change-me-worker-0
  worker-1: change-me-worker-1
