# Prometheus under docker compose (docker-compose.yml mounts this file): static targets, one
# per compose service, on the metrics port of deploy/configs/compose.yaml.
global:
  scrape_interval: 5s
  evaluation_interval: 5s

scrape_configs:
  - job_name: sesa
    # The processes label their own series with run, service and instance (common/metrics.py); keep those.
    honor_labels: true
    static_configs:
      - targets: ["replay-0:9400"]
        labels: {run: default, service: replay, instance: default-shard-0}
      - targets: ["replay-1:9400"]
        labels: {run: default, service: replay, instance: default-shard-1}
      - targets: ["learner:9400"]
        labels: {run: default, service: learner, instance: default}
      - targets: ["depth:9400"]
        labels: {run: default, service: depth, instance: default}
      - targets: ["evaluator:9400"]
        labels: {run: default, service: evaluator, instance: default}
      - targets: ["actor-0:9400"]
        labels: {run: default, service: actor, instance: actor-0}
      - targets: ["actor-1:9400"]
        labels: {run: default, service: actor, instance: actor-1}
