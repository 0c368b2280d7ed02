# An example Ray cluster for `ray job submit` (README, "On a Ray cluster"): a head that runs the
# job's driver (with the run's Zenoh router), the replay server and the learner, and workers
# that offer the custom resource `rollout` for the rollout actors (`actor.resource=rollout`).
# Nodes run the project image (deploy/Dockerfile), so every node has the pinned packages.
#   ray up deploy/ray/cluster.yaml
#   ray job submit --address http://127.0.0.1:8265 --working-dir . \
#       --runtime-env deploy/ray/runtime_env.yaml -- python -m services.cli train --preset default \
#       actor.actors=8 actor.resource=rollout train.router_listen=tcp/HEAD_IP:7447
# (8265 reached through `ray dashboard deploy/ray/cluster.yaml`, which forwards it to 127.0.0.1.)
# With GPUs for the learner and the depth server: deploy/ray/cluster-gpu.yaml (a GPU worker node type).
cluster_name: sesa
max_workers: 2
upscaling_speed: 1.0
idle_timeout_minutes: 10

docker:
  # A local tag, built on each node (`docker build -f deploy/Dockerfile -t sesa-sac:0.1.0 .`): never pulled,
  # as an unqualified name would be looked up on Docker Hub. With a registry of yours, name it there
  # (REGISTRY/sesa-sac:0.1.0) and set pull_before_run: true. The image has rsync, which `ray up` syncs with.
  image: sesa-sac:0.1.0
  container_name: sesa
  pull_before_run: false
  run_options: ["--ulimit nofile=65536:65536"]

provider:
  type: local                    # your machines; any other Ray provider works the same
  head_ip: HEAD_IP
  worker_ips: [WORKER_IP_1, WORKER_IP_2]

auth:
  ssh_user: ubuntu

head_start_ray_commands:
  - ray stop
  - ray start --head --port=6379 --dashboard-host=127.0.0.1 --autoscaling-config=~/ray_bootstrap_config.yaml --disable-usage-stats

worker_start_ray_commands:
  - ray stop
  - >-
    ray start --address=$RAY_HEAD_IP:6379 --resources='{"rollout": 8}' --disable-usage-stats
