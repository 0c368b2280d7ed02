# `docker compose up`: a training run of the default preset, every service in a container of
# its own, all from one image (deploy/Dockerfile), the Zenoh router included. Each service runs the
# same `python -m services.<name>` / `sesa ...` entry point the tests run; its config is the preset
# deploy/configs/compose.yaml (the default run + the router, volumes, metrics port and threads below).
# Host ports bind to 127.0.0.1 only: Grafana http://127.0.0.1:3000, Prometheus :9090.
# `docker compose down` stops it cleanly (SIGTERM: learner checkpoint, replay snapshot);
# `docker compose up` again resumes from the volumes.
# With an NVIDIA GPU (docs/deploy/gpu.md): the `gpu` profile's learner and depth server from the CUDA image,
# in place of the CPU ones: `docker compose --profile gpu up --scale learner=0 --scale depth=0`.
name: sesa

x-project: &project
  build:
    context: .
    dockerfile: deploy/Dockerfile
  image: sesa-sac:0.1.0
  platform: linux/amd64        # pybullet 3.2.7 has no aarch64 wheel: emulated on arm64 hosts, not compiled
  init: true                   # an init as PID 1 forwards SIGTERM: `down` stops each service at once, cleanly
  restart: on-failure
  stop_grace_period: 2m        # time for the final checkpoint / snapshot
  cpus: 1                      # one core a service (the learner takes more); torch and BLAS threads to match
  environment:
    OMP_NUM_THREADS: "1"

# The gpu profile's services: the CUDA image (deploy/Dockerfile, TORCH_VARIANT) and one NVIDIA GPU reserved
# (the NVIDIA Container Toolkit on the host). Card 0 for both by default: they share it (SESA_*_GPU to split).
x-cuda-image: &cuda-image
  context: .
  dockerfile: deploy/Dockerfile
  args:
    TORCH_VARIANT: cu128

x-after-router: &after-router
  zenoh:
    condition: service_healthy

# Healthy = the service answers its stats query through the router (`sesa health NAME`, common/health.py):
# not before its Zenoh endpoints are declared, and not while it is cut off from the router.
x-health: &health
  interval: 10s
  timeout: 10s
  retries: 30
  start_period: 30s

services:
  zenoh:
    # The run's Zenoh router: `sesa router`, the router `sesa train` embeds, from the same settings
    # (common/transport.py: block-don't-drop with a 120 s link timeout, scouting off, TLS/auth/ACL when
    # configured), listening on train.router_listen of the compose preset; no host port.
    <<: *project
    command: ["sesa", "router", "--preset", "compose"]
    healthcheck:
      <<: *health
      test: ["CMD", "sesa", "health", "router", "--preset", "compose"]

  collect-expert:
    # One-shot: the 200 expert episodes that seed the replay (reused when already there).
    <<: *project
    command: ["sesa", "collect-expert", "--preset", "compose"]
    restart: "no"
    volumes:
      - expert-data:/data

  # The replay's replay.shards (2, deploy/configs/compose.yaml) shards, one service each: every K-th expert
  # episode, its own snapshots and log under /snapshots/shard-<i>; the learner draws from both as one table.
  replay-0: &replay
    <<: *project
    command: ["python", "-m", "services.replay", "--preset", "compose", "replay.shard=0"]
    depends_on:
      <<: *after-router
      collect-expert:
        condition: service_completed_successfully
    volumes:
      - expert-data:/data:ro
      - snapshots:/snapshots
    healthcheck:
      <<: *health
      test: ["CMD", "sesa", "health", "replay-0", "--preset", "compose"]

  replay-1:
    <<: *replay
    command: ["python", "-m", "services.replay", "--preset", "compose", "replay.shard=1"]
    healthcheck:
      <<: *health
      test: ["CMD", "sesa", "health", "replay-1", "--preset", "compose"]

  depth: &depth
    <<: *project
    command: ["python", "-m", "services.depth", "--preset", "compose"]
    depends_on: *after-router
    healthcheck:
      <<: *health
      test: ["CMD", "sesa", "health", "depth", "--preset", "compose"]

  learner: &learner
    <<: *project
    command: ["python", "-m", "services.learner", "--preset", "compose"]
    depends_on:
      <<: *after-router
      replay-0:
        condition: service_healthy
      replay-1:
        condition: service_healthy
    volumes:
      - checkpoints:/checkpoints
      - runs:/runs  # learner.csv and the TensorBoard event files (tb/learner)
    cpus: 4                    # = learner.threads of deploy/configs/compose.yaml
    environment:
      OMP_NUM_THREADS: "4"
    healthcheck:
      <<: *health
      test: ["CMD", "sesa", "health", "learner", "--preset", "compose"]

  learner-gpu:
    <<: *learner
    profiles: [gpu]
    build: *cuda-image
    image: sesa-sac:0.1.0-cuda
    command: ["python", "-m", "services.learner", "--preset", "compose", "learner.device=cuda"]
    networks:
      default:
        aliases: [learner]     # where Prometheus scrapes the learner (deploy/prometheus/compose.yml)
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              device_ids: ["${SESA_LEARNER_GPU:-0}"]
              capabilities: [gpu]

  depth-gpu:
    <<: *depth
    profiles: [gpu]
    build: *cuda-image
    image: sesa-sac:0.1.0-cuda
    command: ["python", "-m", "services.depth", "--preset", "compose", "depth.device=cuda"]
    networks:
      default:
        aliases: [depth]
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              device_ids: ["${SESA_DEPTH_GPU:-0}"]
              capabilities: [gpu]

  actor-0: &actor
    <<: *project
    command: ["python", "-m", "services.actor", "--index", "0", "--preset", "compose"]
    depends_on:
      <<: *after-router
      replay-0:
        condition: service_healthy
      replay-1:
        condition: service_healthy
      depth:
        condition: service_healthy
      depth-gpu:               # the gpu profile's, in its place (absent without the profile)
        condition: service_healthy
        required: false
    volumes:
      - runs:/runs
    healthcheck:
      <<: *health
      test: ["CMD", "sesa", "health", "actor-0", "--preset", "compose"]

  actor-1:
    <<: *actor
    command: ["python", "-m", "services.actor", "--index", "1", "--preset", "compose"]
    healthcheck:
      <<: *health
      test: ["CMD", "sesa", "health", "actor-1", "--preset", "compose"]

  evaluator:
    <<: *actor
    command: ["python", "-m", "services.actor", "--role", "eval", "--preset", "compose"]
    healthcheck:
      <<: *health
      test: ["CMD", "sesa", "health", "evaluator", "--preset", "compose"]

  prometheus:
    image: prom/prometheus:v2.42.0     # the version the tests run (Debian bookworm's prometheus)
    command: ["--config.file=/etc/prometheus/prometheus.yml", "--storage.tsdb.path=/prometheus",
              "--web.listen-address=0.0.0.0:9090"]
    volumes:
      - ./deploy/prometheus/compose.yml:/etc/prometheus/prometheus.yml:ro
      - prometheus-data:/prometheus
    ports:
      - "127.0.0.1:9090:9090"
    restart: on-failure
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:9090/-/healthy"]
      interval: 10s
      timeout: 3s
      retries: 12

  grafana:
    image: grafana/grafana:10.4.2
    environment:
      GF_AUTH_ANONYMOUS_ENABLED: "true"          # local only: the port binds to 127.0.0.1
      GF_AUTH_ANONYMOUS_ORG_ROLE: Viewer
      GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH: /var/lib/grafana/dashboards/sesa.json
    volumes:
      - ./deploy/grafana/provisioning:/etc/grafana/provisioning:ro
      - ./deploy/grafana/dashboards:/var/lib/grafana/dashboards:ro
      - grafana-data:/var/lib/grafana
    ports:
      - "127.0.0.1:3000:3000"
    depends_on:
      prometheus:
        condition: service_healthy
    restart: on-failure
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:3000/api/health"]
      interval: 10s
      timeout: 3s
      retries: 12

volumes:
  expert-data:
  snapshots:
  checkpoints:
  runs:
  prometheus-data:
  grafana-data:
