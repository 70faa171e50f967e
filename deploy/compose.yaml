# A local wavebreak cluster: one learner and N workers on a private network.
#
#   deploy/build-image.sh                                  # builds wavebreak:latest offline
#   WAVEBREAK_TOKEN=change-me docker-compose -f deploy/compose.yaml up --scale worker=4
#
# That is Compose v1 (`docker-compose`, Debian's package, what CI has); the v2 plugin takes the same
# file and arguments as `docker compose`. tests/tests/deploy_compose.rs runs this file for real.
#
# Watch it at http://127.0.0.1:8080 (the dashboard); gRPC is on 127.0.0.1:50051.
version: "2.4"

services:
  learner:
    image: ${WAVEBREAK_IMAGE:-wavebreak:latest}
    command:
      - train
      - --listen=0.0.0.0:50051
      - --dashboard=0.0.0.0:8080
      - --local-workers=0
      - --run-dir=/runs/compose
      - --resume
      - --log-format=json
    environment:
      WAVEBREAK_TOKEN: ${WAVEBREAK_TOKEN:?set WAVEBREAK_TOKEN to a shared secret}
      RUST_LOG: ${RUST_LOG:-info}
    ports:
      - "127.0.0.1:${WAVEBREAK_GRPC_PORT:-50051}:50051"
      - "127.0.0.1:${WAVEBREAK_DASHBOARD_PORT:-8080}:8080"
    volumes:
      - runs:/runs
    healthcheck:
      # The image has no shell: the learner binary probes its own gRPC health service.
      test: ["CMD", "/usr/local/bin/learner", "health", "--connect", "http://127.0.0.1:50051"]
      interval: 2s
      timeout: 2s
      retries: 30
      start_period: 2s
    # A crash restarts the learner (it resumes from its checkpoint); a run that reached its
    # budget exits 0 and stays down instead of resuming, finding itself done, and looping.
    restart: on-failure

  worker:
    image: ${WAVEBREAK_IMAGE:-wavebreak:latest}
    entrypoint: ["/usr/local/bin/worker"]
    command: ["--connect", "http://learner:50051", "--envs", "${WAVEBREAK_WORKER_ENVS:-16}"]
    environment:
      WAVEBREAK_TOKEN: ${WAVEBREAK_TOKEN:?set WAVEBREAK_TOKEN to a shared secret}
      RUST_LOG: ${RUST_LOG:-info}
    depends_on:
      learner:
        condition: service_healthy
    restart: unless-stopped

volumes:
  runs:
