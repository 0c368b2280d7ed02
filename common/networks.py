"""The networks of SESA-SAC and of the paper's two SAC baselines, built from the spec.

One module tree serves the three variants (`LearnerConfig.variant`):

- `sesa`: input LayerNorm -> 4 convs -> channel-wise self-attention (CWSA) -> FC -> output
  LayerNorm. ONE encoder, shared by the policy and the twin critics; P_t passes FC(128, ReLU).
- `sac_norm`: the baseline with input normalization (the input LayerNorm), no CWSA, no output
  LayerNorm, separate encoders for the policy and the critics, P_t concatenated raw.
- `sac`: the same baseline without any normalization.

On `sesa`, `LearnerConfig.{shared_encoder, cwsa, output_layernorm, vector_fc}` each remove one
ingredient alone (`variant_def`), for the factorial ablation; `input_scale=raw_mm` makes every
variant's encoder read depth in millimetres (`Encoder.scale_input`).

The rollout actors need only `Policy` (encoder + actor head) and `policy_params` /
`load_policy_params`, which move its weights as the name -> float32 array map of the wire
`weights` message. docs/LEARNER.md lists every interpretation of the paper made here.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, replace

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from common import spec as S
from common.config import ABLATION_SWITCHES, LearnerConfig, validate

LOG_2PI = math.log(2.0 * math.pi)
LOG_2 = math.log(2.0)


@dataclass(frozen=True)
class VariantDef:
    input_norm: bool      # LayerNorm over the stacked depth maps
    attention: bool       # CWSA after the convs
    output_norm: bool     # LayerNorm on the encoder's compressed features
    shared_encoder: bool  # one encoder for policy and critics (critic-trained)
    vector_fc: bool          # P_t through FC(vector_features, ReLU); else concatenated raw


VARIANTS = {
    "sesa": VariantDef(True, True, True, True, True),
    "sac_norm": VariantDef(True, False, False, False, False),
    "sac": VariantDef(False, False, False, False, False),
}

# each LearnerConfig switch -> the VariantDef field it turns off (ABLATION_SWITCHES order)
SWITCH_FIELDS = dict(zip(ABLATION_SWITCHES, ("shared_encoder", "attention", "output_norm", "vector_fc")))

# metres -> what the first layer reads; raw_mm is the wire/replay's uint16 millimetres as floats
INPUT_SCALES = {"metres": None, "raw_mm": 1000.0}


def variant_def(cfg: LearnerConfig) -> VariantDef:
    """The variant's ingredients with the config's ablation switches applied (sesa only: the
    config refuses a switch set false on a baseline, which has nothing to remove)."""
    validate(cfg, "learner")  # a LearnerConfig built in code has not been through load_config
    vd = VARIANTS[cfg.variant]
    off = {f: False for switch, f in SWITCH_FIELDS.items() if not getattr(cfg, switch)}
    return replace(vd, **off) if off else vd


def conv_out_size(image_size: int) -> int:
    """Side of the last conv map: 3x3 valid convs, stride 2 then 1, 1, 1 (64 -> 31, 29, 27, 25)."""
    side = (image_size - 3) // 2 + 1 - 3 * 2
    if side < 1:
        raise ValueError(f"image_size={image_size} is too small for the 4-layer encoder")
    return side


class ChannelAttention(nn.Module):
    """CWSA, read as DANet's channel attention module (Fu et al., 2019, Eq. 3-4).

    With F the (C, N) flattened feature maps: A = softmax_rows(F F^T) (C x C), out = gamma * A F + F,
    gamma a learnable scalar starting at 0 so the block begins as the identity.
    """

    def __init__(self):
        super().__init__()
        self.gamma = nn.Parameter(torch.zeros(1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, h, w = x.shape
        f = x.permute(0, 2, 3, 1).reshape(b, h * w, c)  # (B, N, C): a free view of a channels_last map
        # affinity and softmax in fp32 even under autocast: the logits sum N products, so large
        # that bf16 would round them by whole units
        with torch.autocast(x.device.type, enabled=False):
            f32 = f.float()
            attn = torch.softmax(torch.bmm(f32.transpose(1, 2), f32), dim=-1).to(f.dtype)  # (B, C, C)
        out = torch.bmm(f, attn.transpose(1, 2))  # (B, N, C): row n is sum_j A_ij F_jn
        return (self.gamma.to(out.dtype) * out + f).reshape(b, h, w, c).permute(0, 3, 1, 2)


class Encoder(nn.Module):
    """(B, K, H, W) depth stack in metres -> (B, feature_dim) features.

    Callers always pass metres (actors, evaluator, learner batches, exported policies); the input
    scale is applied here, inside the network, so every one of them feeds the same numbers.
    """

    def __init__(self, spec: S.Spec, cfg: LearnerConfig, vd: VariantDef):
        super().__init__()
        k, side = spec.frame_stack, spec.image_size
        ch = cfg.conv_channels
        self.input_norm = nn.LayerNorm((k, side, side)) if vd.input_norm else nn.Identity()
        self.convs = nn.ModuleList([nn.Conv2d(k, ch, 3, stride=2)] +
                                   [nn.Conv2d(ch, ch, 3, stride=1) for _ in range(3)])
        self.attention = ChannelAttention() if vd.attention else None
        self.fc = nn.Linear(ch * conv_out_size(side) ** 2, cfg.feature_dim)
        self.output_norm = nn.LayerNorm(cfg.feature_dim) if vd.output_norm else nn.Identity()
        self.memory_format = torch.contiguous_format
        self.input_scale = INPUT_SCALES[cfg.input_scale]

    def scale_input(self, stack: torch.Tensor) -> torch.Tensor:
        """metres -> the first layer's input; raw_mm: round(m x 1000), the stored uint16 mm exactly
        (quantize_depth's float32 product and half-even rounding), so actor and learner agree."""
        if self.input_scale is None:
            return stack
        return torch.round(stack.float() * self.input_scale)

    def forward(self, stack: torch.Tensor) -> torch.Tensor:
        x = self.input_norm(self.scale_input(stack)).contiguous(memory_format=self.memory_format)
        for conv in self.convs:
            x = F.relu(conv(x))
        if self.attention is not None:
            x = self.attention(x)
        # Flatten in (h, w, c) order whatever the layout: free for channels_last, and the FC
        # weights mean the same on an actor that runs contiguous.
        return self.output_norm(self.fc(x.permute(0, 2, 3, 1).flatten(1)))


def mlp(n_in: int, cfg: LearnerConfig, n_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(n_in, cfg.hidden_1), nn.ReLU(),
                         nn.Linear(cfg.hidden_1, cfg.hidden_2), nn.ReLU(),
                         nn.Linear(cfg.hidden_2, n_out))


def pos_net(spec: S.Spec, cfg: LearnerConfig, vd: VariantDef) -> tuple[nn.Module, int]:
    n = spec[S.VECTOR].shape[0]  # P_t = (d, theta, v_prev, w_prev), then the scan memory (sim.memory_bins)
    if vd.vector_fc:
        return nn.Sequential(nn.Linear(n, cfg.vector_features), nn.ReLU()), cfg.vector_features
    return nn.Identity(), n


class ActorHead(nn.Module):
    """features (+) pos-features -> FC(800) -> FC(600) -> (mean, log_std) of the pre-tanh Gaussian."""

    def __init__(self, spec: S.Spec, cfg: LearnerConfig, vd: VariantDef):
        super().__init__()
        self.pos, n_pos = pos_net(spec, cfg, vd)
        self.action_dim = spec[S.ACTION].shape[0]
        self.net = mlp(cfg.feature_dim + n_pos, cfg, 2 * self.action_dim)
        self.log_std_min, self.log_std_max = cfg.log_std_min, cfg.log_std_max

    def forward(self, feat: torch.Tensor, pos: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, log_std = self.net(torch.cat([feat, self.pos(pos)], dim=-1)).chunk(2, dim=-1)
        return mean, log_std.clamp(self.log_std_min, self.log_std_max)  # Table I clamp


class QHead(nn.Module):
    """features (+) pos-features (+) action -> FC(800) -> FC(600) -> Q."""

    def __init__(self, spec: S.Spec, cfg: LearnerConfig, vd: VariantDef):
        super().__init__()
        self.pos, n_pos = pos_net(spec, cfg, vd)
        self.net = mlp(cfg.feature_dim + n_pos + spec[S.ACTION].shape[0], cfg, 1)

    def forward(self, feat: torch.Tensor, pos: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([feat, self.pos(pos), action], dim=-1)).squeeze(-1)


def tanh_gaussian(mean: torch.Tensor, log_std: torch.Tensor,
                  noise: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """a = tanh(mean + std * noise) and log pi(a|s) with the tanh change-of-variables correction."""
    mean, log_std = mean.float(), log_std.float()
    u = mean + log_std.exp() * noise
    normal_logp = (-0.5 * noise.pow(2) - log_std - 0.5 * LOG_2PI).sum(-1)
    # log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)): exact and finite where tanh saturates
    correction = (2.0 * (LOG_2 - u - F.softplus(-2.0 * u))).sum(-1)
    return torch.tanh(u), normal_logp - correction


class Policy(nn.Module):
    """What a rollout actor runs: encoder + actor head. In `sesa` the encoder is the critics' too."""

    def __init__(self, encoder: Encoder, head: ActorHead):
        super().__init__()
        self.encoder, self.head = encoder, head

    def forward(self, stack: torch.Tensor, pos: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.head(self.encoder(stack), pos)

    def sample(self, stack: torch.Tensor, pos: torch.Tensor, generator: torch.Generator | None = None,
               noise: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """`noise`: the standard normal draws to use (else drawn here from `generator`)."""
        mean, log_std = self(stack, pos)
        if noise is None:
            noise = torch.randn(mean.shape, generator=generator, device=mean.device)
        return tanh_gaussian(mean, log_std, noise)

    @torch.no_grad()
    def act(self, stack: torch.Tensor, pos: torch.Tensor, deterministic: bool = False,
            generator: torch.Generator | None = None, noise: torch.Tensor | None = None) -> torch.Tensor:
        """Actions in [-1, 1]; deterministic = tanh(mean), the evaluation action."""
        if deterministic:
            return torch.tanh(self(stack, pos)[0].float())
        return self.sample(stack, pos, generator, noise)[0]


class Critic(nn.Module):
    """Twin Q heads over one encoder."""

    def __init__(self, encoder: Encoder, q1: QHead, q2: QHead):
        super().__init__()
        self.encoder, self.q1, self.q2 = encoder, q1, q2

    def heads(self, feat: torch.Tensor, pos: torch.Tensor,
              action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.q1(feat, pos, action), self.q2(feat, pos, action)

    def forward(self, stack: torch.Tensor, pos: torch.Tensor,
                action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.heads(self.encoder(stack), pos, action)


# the shares of `Networks.state_dict()` (a learner checkpoint's `nets`) that drive: the last policy, its average;
# and the critic (with its encoder, the policy's own in `sesa`), which can choose among the policy's actions
POLICY_PREFIX, AVERAGE_PREFIX, CRITIC_PREFIX = "policy.", "policy_average.", "critic."


class Networks(nn.Module):
    """policy, critic and the target critic (its own encoder copy, never trained by gradients); with
    `average`, also `policy_average`, a moving average of the policy's weights (never trained either)."""

    def __init__(self, variant: str, policy: Policy, critic: Critic, average: bool = False):
        super().__init__()
        self.variant = variant
        self.shared_encoder = policy.encoder is critic.encoder
        self.policy, self.critic = policy, critic
        self.critic_target = copy.deepcopy(critic)
        self.critic_target.requires_grad_(False)
        self.policy_average = copy.deepcopy(policy).requires_grad_(False) if average else None

    def actor_parameters(self) -> list[nn.Parameter]:
        """What the actor loss trains: in `sesa` the head only, the encoder belongs to the critic."""
        module = self.policy.head if self.shared_encoder else self.policy
        return list(module.parameters())

    def critic_parameters(self) -> list[nn.Parameter]:
        return list(self.critic.parameters())

    def set_memory_format(self, fmt: torch.memory_format) -> "Networks":
        self.to(memory_format=fmt)
        for m in self.modules():
            if isinstance(m, Encoder):
                m.memory_format = fmt
        return self


def make_policy(spec: S.Spec, cfg: LearnerConfig) -> Policy:
    """The policy alone, as a rollout actor builds it before loading broadcast weights."""
    vd = variant_def(cfg)
    return Policy(Encoder(spec, cfg, vd), ActorHead(spec, cfg, vd))


def make_networks(spec: S.Spec, cfg: LearnerConfig) -> Networks:
    vd = variant_def(cfg)
    policy = make_policy(spec, cfg)
    critic_encoder = policy.encoder if vd.shared_encoder else Encoder(spec, cfg, vd)
    critic = Critic(critic_encoder, QHead(spec, cfg, vd), QHead(spec, cfg, vd))
    return Networks(cfg.variant, policy, critic, average=cfg.policy_ema_decay > 0)


def policy_params(policy: Policy) -> dict[str, np.ndarray]:
    """name -> float32 C-order copy of every policy tensor: the `params` of a wire `weights` message."""
    return {name: t.detach().to("cpu", torch.float32).contiguous().numpy().copy()
            for name, t in policy.state_dict().items()}


@torch.no_grad()
def load_policy_params(policy: Policy, params: dict[str, np.ndarray]) -> None:
    """Inverse of `policy_params`; refuses a map whose names or shapes differ (another variant/spec)."""
    state = policy.state_dict()
    if set(params) != set(state):
        missing, extra = sorted(set(state) - set(params)), sorted(set(params) - set(state))
        raise ValueError(f"policy weights do not match this network: missing {missing[:4]}, "
                         f"unexpected {extra[:4]}")
    for name, t in state.items():
        a = np.asarray(params[name])
        if tuple(a.shape) != tuple(t.shape):
            raise ValueError(f"policy weight {name!r}: shape {a.shape}, expected {tuple(t.shape)}")
        t.copy_(torch.from_numpy(np.array(a, dtype=np.float32)))  # copy_ keeps t's device and layout
