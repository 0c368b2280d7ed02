# The Ray cluster of deploy/ray/cluster.yaml with a GPU worker node type, for a cloud provider (here AWS;
# Ray's local provider, which cluster.yaml uses for machines of your own, has a single node type): a CPU
# head (the job's driver with the run's Zenoh router, and the replay server), CPU workers offering the
# custom resource `rollout` for the rollout actors, and GPU workers where the learner and the depth server
# go when they ask for a GPU (ray.learner_gpus, ray.depth_gpus; docs/deploy/gpu.md says when to).
#   ray up deploy/ray/cluster-gpu.yaml
#   ray job submit --address http://127.0.0.1:8265 --working-dir . \
#       --runtime-env deploy/ray/runtime_env.yaml -- python -m services.cli train --preset paper \
#       actor.actors=24 actor.resource=rollout ray.learner_gpus=0.5 ray.depth_gpus=0.5 \
#       train.router_listen=tcp/HEAD_IP:7447
# Both images are in a registry of yours (REGISTRY): the CPU one on the head and CPU workers, the CUDA one
# (deploy/Dockerfile with TORCH_VARIANT=cu128) on the GPU workers, whose AMI has the NVIDIA driver and the
# NVIDIA Container Toolkit.
cluster_name: sesa-gpu
max_workers: 5
upscaling_speed: 1.0
idle_timeout_minutes: 10

docker:
  image: REGISTRY/sesa-sac:0.1.0
  container_name: sesa
  pull_before_run: true
  run_options: ["--ulimit nofile=65536:65536"]

provider:
  type: aws
  region: us-west-2
  cache_stopped_nodes: false

auth:
  ssh_user: ubuntu

available_node_types:
  head:
    node_config:
      InstanceType: m6i.2xlarge
    resources: {"CPU": 8}
  cpu_worker:                    # rollout actors: env + render, one core each
    min_workers: 0
    max_workers: 4
    node_config:
      InstanceType: c6i.4xlarge
    resources: {"CPU": 16, "rollout": 16}
  gpu_worker:                    # the learner and the depth server, sharing the card by fractions
    min_workers: 0
    max_workers: 1
    node_config:
      InstanceType: g5.2xlarge   # one NVIDIA A10G
    resources: {"CPU": 8, "GPU": 1}
    docker:
      worker_image: REGISTRY/sesa-sac:0.1.0-cuda
      worker_run_options: ["--gpus all"]

head_node_type: head

head_start_ray_commands:
  - ray stop
  - ray start --head --port=6379 --dashboard-host=127.0.0.1 --autoscaling-config=~/ray_bootstrap_config.yaml --disable-usage-stats

worker_start_ray_commands:
  - ray stop
  - ray start --address=$RAY_HEAD_IP:6379 --disable-usage-stats
