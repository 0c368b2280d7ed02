"""The SESA-SAC learner: Table I's hyperparameters, the networks' sizes, the extra losses, the runtime."""

from __future__ import annotations

from dataclasses import dataclass

from common.config.options import ConfigError, opt


# LearnerConfig's SESA-SAC ingredient switches (common/networks.py applies them, docs/LEARNER.md)
ABLATION_SWITCHES = ("shared_encoder", "cwsa", "output_layernorm", "vector_fc")


@dataclass
class LearnerConfig:
    variant: str = opt("sesa", "network/algorithm variant: SESA-SAC or the paper's two SAC baselines",
                       choices=("sesa", "sac_norm", "sac"))
    lr: float = opt(3e-4, "Adam learning rate of actor, critics and temperature (Table I)", lo=1e-7, hi=1.0)
    gamma: float = opt(0.99, "discount factor (Table I)", lo=0.0, hi=1.0)
    tau: float = opt(5e-3, "Polyak step of the target critics (Table I)", lo=0.0, hi=1.0)
    log_std_min: float = opt(-20.0, "lower clamp of the policy log-std (Table I)", lo=-100.0, hi=0.0)
    log_std_max: float = opt(2.0, "upper clamp of the policy log-std (Table I)", lo=-10.0, hi=10.0)
    batch_size: int = opt(64, "transitions per update (Table I)", lo=1, hi=65536)
    conv_channels: int = opt(16, "channels of each of the 4 encoder conv layers (paper: 32)", lo=1, hi=1024)
    feature_dim: int = opt(50, "width of the encoder's FC compression of the conv features "
                           "(paper: unstated; 50 as in SAC-AE)", lo=1, hi=4096)
    vector_features: int = opt(128, "FC(ReLU) width that P_t passes through (paper: 128; raw P_t in variant sac)",
                            lo=1, hi=4096)
    input_scale: str = opt("metres", "what the encoder's first layer reads: depth in metres (as always), or raw_mm, "
                           "the stored uint16 millimetres as floats (x1000; tests whether the paper's SAC failure "
                           "is the input scale). P_t is raw (m, rad, m/s, rad/s) either way",
                           choices=("metres", "raw_mm"))
    shared_encoder: bool = opt(True, "sesa ablation: one critic-trained encoder for actor and critics; false = "
                               "the actor has its own encoder, trained by the actor loss (as in sac)")
    cwsa: bool = opt(True, "sesa ablation: channel-wise self-attention after the convs; false = none")
    output_layernorm: bool = opt(True, "sesa ablation: LayerNorm on the encoder's features; false = none")
    vector_fc: bool = opt(True, "sesa ablation: P_t through FC(vector_features, ReLU) in each head; false = raw P_t "
                       "concatenated to the features (as in sac)")
    hidden_1: int = opt(256, "first FC(ReLU) width of the actor and critic heads (paper: 800)", lo=1, hi=8192)
    hidden_2: int = opt(256, "second FC(ReLU) width of the actor and critic heads (paper: 600)", lo=1, hi=8192)
    alpha_init: float = opt(0.1, "initial entropy temperature alpha (paper: unstated; 0.1 as in SAC-AE)",
                            lo=1e-8, hi=1e4)
    autotune_alpha: bool = opt(True, "tune alpha toward the target entropy -|A|; false keeps alpha_init fixed")
    bc_weight: float = opt(4.0, "behaviour cloning on the batch's expert items in the actor loss, in units of the "
                           "batch's mean |Q| (0 = the paper's actor loss; SACfD-style, docs/LEARNER.md)",
                           lo=0.0, hi=1e4)
    bc_q_filter: bool = opt(True, "clone an expert action only where both critics rate it above the policy's "
                            "(Nair et al. 2018's Q-filter), so the policy may outgrow the expert")
    barrier_weight: float = opt(1.0, "the shield's rule in the actor loss, in units of the batch's mean |Q|: the "
                                "policy's mean action is pulled off arcs that would bring the robot within "
                                "learner.barrier_margin_m of a point of P_t's scan memory in the next "
                                "learner.barrier_horizon_s (0 = off; needs sim.memory_bins > 0; docs/LEARNER.md)",
                                lo=0.0, hi=1e4)
    barrier_margin_m: float = opt(0.05, "the barrier's clearance beyond the robot's disc (reactive.margin_m's "
                                  "default)", lo=0.001, hi=1.0)
    barrier_horizon_s: float = opt(0.5, "seconds of the commanded arc the barrier checks (reactive.shield_horizon_s's "
                                   "default)", lo=0.05, hi=5.0)
    barrier_min_speed_mps: float = opt(0.15, "the speed the barrier drives a slower action's arc at, its heading's "
                                       "gradient kept (0 = the action's own): a stop facing a remembered point "
                                       "then intrudes and is turned away instead of satisfying the rule "
                                       "(docs/LEARNER.md)", lo=0.0, hi=1.0)
    policy_ema_decay: float = opt(0.9995, "decay of an exponential moving average of the policy's weights over "
                                  "updates, the policy that evaluations, checkpoints' exported policies and `sesa "
                                  "eval` drive (0 = off: the last weights; 0.999 averages about the last 1,000 "
                                  "updates). The rollout actors explore with the last weights either way "
                                  "(docs/LEARNER.md)", lo=0.0, hi=0.999999)
    max_grad_norm: float = opt(0.0, "clip each network's gradient to this global norm (0 = no clipping; "
                               "non-finite gradients are always refused)", lo=0.0, hi=1e6)
    device: str = opt("auto", "where the learner runs: auto = CUDA when present, else CPU",
                      choices=("auto", "cpu", "cuda"))
    precision: str = opt("auto", "autocast precision: auto = bf16 on CUDA with bf16 or on a CPU with AMX "
                         "(AVX512-BF16 alone measured slower than fp32), else fp32",
                         choices=("auto", "fp32", "bf16"))
    memory_format: str = opt("auto", "conv tensor layout: auto = channels_last on CPU and with bf16, "
                             "contiguous for CUDA fp32", choices=("auto", "contiguous", "channels_last"))
    compile: bool = opt(False, "torch.compile each encoder and head of the learner (nn.Module.compile: parameter "
                        "names, checkpoints and the exported policy unchanged); off by default: see docs/LEARNER.md "
                        "for what it measured")
    threads: int = opt(0, "torch intra-op threads of the learner (0 = as the process has it: torch's default "
                       "standalone, 1 under Ray, which sets OMP_NUM_THREADS=1); on a node of its own, its cores",
                       lo=0, hi=1024)
    checkpoint_keep: int = opt(2, "checkpoints kept on disk; older ones are deleted after a good save",
                               lo=1, hi=1000)
    checkpoint_every: int = opt(500, "updates between checkpoints (0 = only on SIGTERM and at the end)",
                                lo=0, hi=10**9)
    checkpoint_dir: str = opt("", "where checkpoints go and are resumed from ('' = <run.dir>/<run.name>/learner)")
    publish_every: int = opt(50, "updates between policy weight broadcasts", lo=1, hi=10**9)
    prefetch: int = opt(2, "sample queries kept in flight so the update rarely waits for a batch", lo=1, hi=64)
    max_updates: int = opt(0, "stop after this many updates in total (0 = run until stopped)", lo=0, hi=10**12)
    log_every: int = opt(100, "updates per logging interval: a row of <run dir>/learner.csv, a TensorBoard point "
                         "and the Prometheus learning gauges, each the interval's mean (docs/LEARNER.md)",
                         lo=1, hi=10**9)
    tensorboard: bool = opt(True, "also write the diagnostics as TensorBoard event files under <run dir>/tb/learner "
                            "(`tensorboard --logdir runs/`)")

    def check(self) -> None:
        if self.log_std_min >= self.log_std_max:
            raise ConfigError(f"learner.log_std_min={self.log_std_min} must be below "
                              f"learner.log_std_max={self.log_std_max}")
        # the switches remove one SESA-SAC ingredient each; the baselines have none to remove
        off = [n for n in ABLATION_SWITCHES if not getattr(self, n)]
        if off and self.variant != "sesa":
            raise ConfigError(f"learner.{off[0]}=false applies to variant sesa only; variant {self.variant} "
                              "has none of the SESA-SAC ingredients to remove")
