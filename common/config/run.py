"""The run and the processes it starts: the run's name and seed, the rollout actors, the launcher, what it asks
Ray for."""

from __future__ import annotations

from dataclasses import dataclass

from common.config.options import ConfigError, check_segment, opt


@dataclass
class RunConfig:
    name: str = opt("default", "run name; also the Zenoh key prefix sesa/<name>/...")
    dir: str = opt("runs", "parent directory for run outputs (config, logs, checkpoints)")
    seed: int = opt(0, "master seed; every component derives its own seed from it", lo=0, hi=2**31 - 1)

    def check(self) -> None:
        check_segment(self.name, "run.name")  # the run name becomes a Zenoh key segment


@dataclass
class ActorConfig:
    actors: int = opt(2, "rollout actors (Ray actors, one process each)", lo=1, hi=4096)
    envs_per_actor: int = opt(1, "environments each actor steps together (one batched policy forward)",
                              lo=1, hi=256)
    chunk_rows: int = opt(64, "rows per transitions chunk sent to the replay server", lo=1, hi=4096)
    ack_window: int = opt(16, "chunks an actor may have sent but not yet acknowledged before it waits",
                          lo=1, hi=100_000)
    ack_timeout_s: float = opt(5.0, "how long an actor waits for an acknowledgement before asking the replay "
                               "server where its sequence stands and resending what it lacks",
                               lo=0.1, hi=3600.0)
    max_restarts: int = opt(-1, "times Ray restarts a crashed rollout actor (-1 = always)", lo=-1, hi=10**6)
    resource: str = opt("", "a custom Ray resource each rollout actor needs, to place actors on the nodes "
                        "that offer it ('' = anywhere)")
    eval_every_steps: int = opt(5000, "env steps (all actors) between evaluations (paper: 5,000)", lo=1, hi=10**12)
    eval_episodes: int = opt(10, "episodes per evaluation, deterministic policy (paper: 10), a new window of the "
                             "standard suite's held-out episodes each time (common/suites.py)",
                             lo=1, hi=50_000)  # hi: a half of a suite (suites.ROTATION_START)
    final_eval_episodes: int = opt(100, "episodes of the final evaluation at the end of every run, on the "
                                   "`standard` suite (final_eval.json in the run directory)",
                                   lo=1, hi=50_000)  # hi: a half of a suite (suites.ROTATION_START)
    critic_choice: int = opt(0, "the deployed policy's action: with K > 0, the checkpoint's critic chooses the one "
                             "it rates highest among the policy's mean and K samples around it (fixed noise; "
                             "services/actor/deploy.py CriticChoice): the final evaluation, `sesa eval --checkpoint` "
                             "and `sesa export-policy` drive it, the periodic evaluations the mean (the actors hold "
                             "no critic); 0 = the mean", lo=0, hi=1024)
    collision_margin_m: float = opt(0.0, "training rollouts end an episode as a collision once the footprint is "
                                    "nearer than this to a surface (m): an inflated footprint, as a costmap "
                                    "inflates obstacles, so the policy keeps a margin for the depth model's errors; "
                                    "evaluations and expert episodes keep the true footprint (0 = off)",
                                    lo=0.0, hi=0.5)
    shield: bool = opt(False, "pass every exploration action through the reactive controller's safety layer "
                       "(reactive.*): one that would hit the camera's scan is replaced, and the executed action "
                       "is the one stored")
    depth_pipeline: int = opt(1, "groups each actor steps its envs in: one group's frames are at the depth "
                              "server while the others act and step; the policy still acts on the depth of the "
                              "frame just rendered, so the stored rows do not change (docs/DEPTH.md); 1 = every "
                              "env waits for one round trip", lo=1, hi=256)

    def check(self) -> None:
        if self.depth_pipeline > self.envs_per_actor:
            raise ConfigError(f"actor.depth_pipeline={self.depth_pipeline} groups exceeds actor.envs_per_actor="
                              f"{self.envs_per_actor}: each group needs one env at least")


@dataclass
class TrainConfig:
    total_env_steps: int = opt(0, "stop the run after this many env steps over all actors (0 = no limit)",
                               lo=0, hi=10**12)
    max_minutes: float = opt(60.0, "stop the run after this many minutes of wall time (0 = no limit)",
                             lo=0.0, hi=10**7)
    ray_address: str = opt("", "Ray cluster to join ('' = start a local node on 127.0.0.1; 'auto' under "
                           "ray job submit)")
    router_listen: str = opt("tcp/127.0.0.1:0", "where the run's Zenoh router listens (port 0 = a free port); under "
                             "Ray each node's router listens on the node's Ray address and this port (0 = a free "
                             "one each), or on every interface with host 0.0.0.0")
    router_cpus: float = opt(1.0, "CPUs Ray reserves on each node for its Zenoh router (0 = none: the router "
                             "shares the node's CPUs with the services)", lo=0.0, hi=64.0)
    poll_s: float = opt(2.0, "seconds between progress/stat polls of the launcher", lo=0.1, hi=600.0)
    service_restarts: int = opt(-1, "times Ray restarts a crashed replay, learner, depth or evaluator process "
                                "(-1 = always); each comes back from its snapshot or checkpoint", lo=-1, hi=10**6)
    placement_timeout_s: float = opt(600.0, "seconds the run's Ray actors get to start before the run fails naming "
                                     "those no node had the resources for (0 = wait as long as it takes, e.g. "
                                     "for an autoscaler)", lo=0.0, hi=86400.0)


@dataclass
class RayConfig:
    learner_gpus: float = opt(0.0, "GPUs the learner's Ray actor asks for: a fraction shares a card (0.5 with "
                              "ray.depth_gpus=0.5: both on one), above 1 a whole number; 0 = none asked for "
                              "(docs/deploy/gpu.md)", lo=0.0, hi=64.0)
    depth_gpus: float = opt(0.0, "GPUs the depth server's Ray actor asks for (as ray.learner_gpus)", lo=0.0, hi=64.0)

    def check(self) -> None:
        for name in ("learner_gpus", "depth_gpus"):
            value = getattr(self, name)
            if value > 1 and value != int(value):  # Ray's own rule: a share of one card, or whole cards
                raise ConfigError(f"ray.{name}={value}: above 1 GPU it must be a whole number (Ray shares one "
                                  "card by fractions, not several)")
