# wavebreak with worker identities: every worker has its own token, bound to its name in the
# learner's tokens file, instead of one shared token (docs/protocol.md, "Security": what this
# protects against and what it does not). Make the credentials first, outside the repository's
# history (deploy/identity/ is git-ignored):
#
#   mkdir -p deploy/identity && cd deploy/identity
#   for w in worker-1 worker-2; do
#     head -c 32 /dev/urandom | base64 | tr -d '/+=\n' > $w.token
#     echo "$w $(sha256sum < $w.token | cut -d' ' -f1)" >> tokens
#   done
#   chmod 644 tokens *.token      # the containers run as user 65532
#   cd ../.. && docker-compose -f deploy/compose.identity.yaml up
#
# The learner reads deploy/identity/tokens again every second: delete a worker's line to revoke
# that worker alone (its stream ends, it exits with code 2 and is not restarted), add a line to
# admit one more. Replace a file by renaming a new one over it (a half-written file is refused
# and the credentials in force stay). The directory, not the file, is mounted, so that a renamed
# file is seen inside the container.
version: "2.4"

x-worker: &worker
  image: ${WAVEBREAK_IMAGE:-wavebreak:latest}
  entrypoint: ["/usr/local/bin/worker"]
  environment:
    RUST_LOG: ${RUST_LOG:-info}
  depends_on:
    learner:
      condition: service_healthy
  # A revoked or refused worker exits 2: it stays down. A crash (1) or a lost learner restarts it.
  restart: on-failure

services:
  learner:
    image: ${WAVEBREAK_IMAGE:-wavebreak:latest}
    command:
      - train
      - --listen=0.0.0.0:50051
      - --dashboard=0.0.0.0:8080
      - --local-workers=0
      - --run-dir=/runs/compose-identity
      - --resume
      - --log-format=json
      - --tokens-file=/etc/wavebreak/identity/tokens
    environment:
      RUST_LOG: ${RUST_LOG:-info}
    ports:
      - "127.0.0.1:${WAVEBREAK_GRPC_PORT:-50051}:50051"
      - "127.0.0.1:${WAVEBREAK_DASHBOARD_PORT:-8080}:8080"
    volumes:
      - runs:/runs
      - ./identity:/etc/wavebreak/identity:ro
    healthcheck:
      test: ["CMD", "/usr/local/bin/learner", "health", "--connect", "http://127.0.0.1:50051"]
      interval: 2s
      timeout: 2s
      retries: 30
      start_period: 2s
    restart: on-failure

  # One service per worker: each has its own name and token (a scaled service would share one).
  worker-1:
    <<: *worker
    command: ["--connect", "http://learner:50051", "--envs", "${WAVEBREAK_WORKER_ENVS:-16}",
              "--name", "worker-1", "--token-file", "/run/wavebreak/token"]
    volumes:
      - ./identity/worker-1.token:/run/wavebreak/token:ro

  worker-2:
    <<: *worker
    command: ["--connect", "http://learner:50051", "--envs", "${WAVEBREAK_WORKER_ENVS:-16}",
              "--name", "worker-2", "--token-file", "/run/wavebreak/token"]
    volumes:
      - ./identity/worker-2.token:/run/wavebreak/token:ro

volumes:
  runs:
