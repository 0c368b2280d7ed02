# docker compose preset: the default run, its services in containers of their own
# (docker-compose.yml). Paths are the compose volumes; Zenoh goes through the `zenoh` router.
extends: default
transport:
  mode: client
  connect: ["tcp/zenoh:7447"]
train:
  router_listen: tcp/0.0.0.0:7447   # the `zenoh` service (`sesa router`): on the compose network only
metrics:
  host: 0.0.0.0          # inside the container: Prometheus scrapes it over the compose network
  port: 9400             # deploy/prometheus/compose.yml scrapes <service>:9400
run:
  dir: /runs             # eval.csv, the actors' episode logs
replay:
  expert_dir: /data/expert
  snapshot_dir: /snapshots   # a folder per shard below it
  shards: 2              # the replay-0 and replay-1 services of docker-compose.yml
learner:
  checkpoint_dir: /checkpoints
  threads: 4             # = the learner container's cpus in docker-compose.yml
