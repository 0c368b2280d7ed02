# `docker compose up`: a training run of the default preset, every service in a container of
# its own, all from one image (deploy/Dockerfile). Each service runs the same
# `python -m services.<name>` entry point the tests run; its config is the preset
# deploy/configs/compose.yaml (the default run + the router, volumes and metrics port below).
# Host ports bind to 127.0.0.1 only: Grafana http://127.0.0.1:3000, Prometheus :9090.
# `docker compose down` stops it cleanly (SIGTERM: learner checkpoint, replay snapshot);
# `docker compose up` again resumes from the volumes.
name: sesa

x-project: &project
  build:
    context: .
    dockerfile: deploy/Dockerfile
  image: sesa-sac:0.1.0
  restart: on-failure
  stop_grace_period: 2m        # time for the final checkpoint / snapshot

x-after-router: &after-router
  zenoh:
    condition: service_healthy

# A service is healthy once its /metrics answers (it is built and on the router by then).
x-healthcheck: &metrics-up
  test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:9400/metrics', timeout=5)"]
  interval: 10s
  timeout: 6s
  retries: 30
  start_period: 30s

services:
  zenoh:
    # The official router, the version of our eclipse-zenoh Python pin; explicit listener,
    # multicast and gossip scouting off (as every session of ours). REST only on the
    # container's loopback, for the health check.
    image: eclipse/zenoh:1.10.2
    command: ["-l", "tcp/0.0.0.0:7447", "--no-multicast-scouting", "--cfg", "scouting/gossip/enabled:false",
              "--rest-http-port", "127.0.0.1:8000"]
    restart: on-failure
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:8000/@/*/router"]
      interval: 5s
      timeout: 3s
      retries: 12

  collect-expert:
    # One-shot: the 200 expert episodes that seed the replay (reused when already there).
    <<: *project
    command: ["sesa", "collect-expert", "--preset", "compose"]
    restart: "no"
    volumes:
      - expert-data:/data

  replay:
    <<: *project
    command: ["python", "-m", "services.replay", "--preset", "compose"]
    depends_on:
      <<: *after-router
      collect-expert:
        condition: service_completed_successfully
    volumes:
      - expert-data:/data:ro
      - snapshots:/snapshots
    healthcheck: *metrics-up

  depth:
    <<: *project
    command: ["python", "-m", "services.depth", "--preset", "compose"]
    depends_on: *after-router
    healthcheck: *metrics-up

  learner:
    <<: *project
    command: ["python", "-m", "services.learner", "--preset", "compose"]
    depends_on:
      <<: *after-router
      replay:
        condition: service_healthy
    volumes:
      - checkpoints:/checkpoints
      - runs:/runs  # learner.csv and the TensorBoard event files (tb/learner)
    healthcheck: *metrics-up

  actor-0: &actor
    <<: *project
    command: ["python", "-m", "services.actor", "--index", "0", "--preset", "compose"]
    depends_on:
      <<: *after-router
      replay:
        condition: service_healthy
      depth:
        condition: service_healthy
    volumes:
      - runs:/runs
    healthcheck: *metrics-up

  actor-1:
    <<: *actor
    command: ["python", "-m", "services.actor", "--index", "1", "--preset", "compose"]

  evaluator:
    <<: *actor
    command: ["python", "-m", "services.actor", "--role", "eval", "--preset", "compose"]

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
