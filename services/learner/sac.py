"""The SAC / SESA-SAC learner step: `update(state, batch) -> (state, metrics, priorities)`.

One update reads top to bottom as the paper: the soft target (Eq. 2) under no_grad, the
IS-weighted critic loss (Eq. 3), the actor loss on detached features (Eq. 1), the temperature
loss, then the optimizer steps and the Polyak updates of the target critic (and of the policy
average, learner.policy_ema_decay). As in Acme's SAC, every loss is computed from the same
parameters theta_k and the steps are applied together:
one forward of the encoder on s_t serves both critic and actor, and a bad batch is refused
as a whole (no half-applied update).

`state` is mutated in place and returned, so a service can hold one object and call
`update` in a loop; `export_policy` is the cheap copy the weight broadcast needs.

On a GPU an update reads back from the device once: whether to step (losses and gradients finite) and
the priorities, in one copy; its diagnostics stay device tensors (`UpdateMetrics`) until a logging step
reads them.
"""

from __future__ import annotations

import contextlib
import functools
import time
from collections import defaultdict
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Iterator, NamedTuple

import numpy as np
import torch

from common import spec as S
from common.config import LearnerConfig
from common.networks import ActorHead, Encoder, Networks, QHead, make_networks, policy_params, tanh_gaussian
from common.runtime import Runtime, cpu_bf16_is_fast  # noqa: F401  (re-exported for callers)
from common.runtime import resolve_runtime as _resolve_runtime
from services.learner import losses as L
from services.learner.feed import BATCH_FLOAT_FIELDS, Batch, assemble, host_tensor


# ---- where and how torch runs (common.runtime, shared with the depth server) -----------------

def resolve_runtime(cfg: LearnerConfig) -> Runtime:
    return _resolve_runtime(cfg.device, cfg.precision, cfg.memory_format, what="learner")


# ---- the state the update carries -----------------------------------------------------------

@dataclass
class LearnerState:
    cfg: LearnerConfig
    runtime: Runtime
    nets: Networks
    critic_opt: torch.optim.Optimizer
    actor_opt: torch.optim.Optimizer
    alpha_opt: torch.optim.Optimizer | None  # None: fixed alpha
    log_alpha: torch.Tensor
    target_entropy: float
    generator: torch.Generator  # the policy noise; checkpointed, so a resumed run draws the same
    step: int = 0               # updates applied
    skipped: int = 0            # updates refused (non-finite loss or gradient)

    @property
    def alpha(self) -> float:
        return float(self.log_alpha.detach().exp())


def make_learner_state(spec: S.Spec, cfg: LearnerConfig, seed: int = 0,
                       runtime: Runtime | None = None) -> LearnerState:
    rt = runtime or resolve_runtime(cfg)
    with torch.random.fork_rng(devices=[]):  # seeded init without touching the caller's RNG
        torch.manual_seed(seed)
        nets = make_networks(spec, cfg)
    nets = nets.to(rt.device).set_memory_format(rt.memory_format)
    if cfg.compile:
        compile_networks(nets)
    autotune = cfg.autotune_alpha
    log_alpha = torch.tensor(float(np.log(cfg.alpha_init)), device=rt.device, requires_grad=autotune)
    adam = dict(lr=cfg.lr, **adam_options(rt.device))
    return LearnerState(
        cfg=cfg, runtime=rt, nets=nets,
        critic_opt=torch.optim.Adam(nets.critic_parameters(), **adam),
        actor_opt=torch.optim.Adam(nets.actor_parameters(), **adam),
        alpha_opt=torch.optim.Adam([log_alpha], **adam) if autotune else None,
        log_alpha=log_alpha,
        target_entropy=-float(spec[S.ACTION].shape[0]),  # -|A|, the usual SAC heuristic
        generator=torch.Generator(device=rt.device).manual_seed(seed + 1),
    )


def adam_options(device: torch.device) -> dict:
    """Adam's implementation flags for `device`: fused (one kernel per step of a group) on CUDA; on CPU foreach, as
    always, so a CPU run's numbers stay what they were (torch's CPU fused Adam rounds differently)."""
    return {"fused": True, "foreach": None} if torch.device(device).type == "cuda" else {"fused": None, "foreach": True}


def compile_networks(nets: Networks) -> None:
    """learner.compile: torch.compile each encoder and head in place (nn.Module.compile), so the parameter
    names, and with them checkpoints and the exported policy, stay those of the plain modules."""
    for m in nets.modules():
        if isinstance(m, (Encoder, ActorHead, QHead)):
            m.compile()


def export_policy(state: LearnerState, average: bool = False) -> dict[str, np.ndarray]:
    """The policy's weights (with `average`, the moving average's) as the `params` map of a wire `weights`
    message (a copy)."""
    return policy_params(state.nets.policy_average if average else state.nets.policy)


# ---- batches --------------------------------------------------------------------------------

def batch_from_wire(fields: dict, device: torch.device | str = "cpu", expert_rows: int | None = None) -> Batch:
    """Decoded `batch` message fields (numpy) -> tensors on `device`, in the caller's thread (the learner service
    stages them in its prefetch thread instead: services/learner/feed.py).

    With `expert_rows` E (the replay's expert region: keys [0, E)), "expert" marks those items
    (1.0) for the behaviour-cloning term; without it the batch has no "expert" and no item is cloned.

    The wire carries K+1 frames per item (s and s' share K-1): they are dequantized once and
    s = frames[:, :K], s' = frames[:, 1:] are views.
    """
    names = (*BATCH_FLOAT_FIELDS, "frames", "done")
    tensors = {name: host_tensor(fields[name], pin=False).to(device) for name in names}
    key = np.array(fields["key"])
    tensors["key"] = torch.from_numpy(key).to(device)
    return assemble(tensors, key, expert_rows)


# ---- timing ---------------------------------------------------------------------------------

MAX_PENDING_STAGES = 3000  # CUDA stage timings held before a read is forced: one sync per ~1,000 updates at most


@dataclass
class StageTimer:
    """Seconds per named stage, summed over calls (TorchRL-style `timer("stage")`); `read()` takes them.

    On CPU, wall seconds as each stage ends. On CUDA a stage's bounds are CUDA events recorded on the
    stream, which costs no host sync; `read()` waits for the last one (one sync) and adds up what each
    pair spanned, so a learner that reads on its logging steps only syncs there.
    """
    device: torch.device | None = None
    seconds: dict[str, float] = field(default_factory=lambda: defaultdict(float))
    pending: list = field(default_factory=list)  # (stage, start event, end event), not read yet

    def __post_init__(self):
        self.events = self.device is not None and torch.device(self.device).type == "cuda"

    @staticmethod
    def _event():
        return torch.cuda.Event(enable_timing=True)

    @contextlib.contextmanager
    def __call__(self, stage: str) -> Iterator[None]:
        if self.events:
            start = self._event()
            start.record()
            try:
                yield
            finally:
                end = self._event()
                end.record()
                self.pending.append((stage, start, end))
            if len(self.pending) >= MAX_PENDING_STAGES:
                self._collect()
            return
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[stage] += time.perf_counter() - t0

    def _collect(self) -> None:
        if self.pending:
            self.pending[-1][2].synchronize()  # events complete in stream order: the last one covers all
            for stage, start, end in self.pending:
                self.seconds[stage] += start.elapsed_time(end) / 1e3  # ms -> s
            self.pending.clear()

    def read(self) -> dict[str, float]:
        """The seconds per stage since the last read (then cleared); on CUDA, one sync."""
        self._collect()
        out = dict(self.seconds)
        self.seconds.clear()
        return out


def _no_timer(stage: str) -> contextlib.AbstractContextManager:
    return contextlib.nullcontext()


# ---- the update -----------------------------------------------------------------------------

class Losses(NamedTuple):
    critic: torch.Tensor
    actor: torch.Tensor
    alpha: torch.Tensor
    td_abs: torch.Tensor  # (B,) new priorities
    logp: torch.Tensor    # (B,) log pi(a|s_t), detached
    q: torch.Tensor       # (B,) Q1(s_t, a_t), detached
    target: torch.Tensor  # (B,) y of Eq. 2 (detached by soft_q_target)
    bc: torch.Tensor      # the behaviour-cloning term before its weight (0 with bc_weight 0)
    bc_share: torch.Tensor  # share of the batch it cloned
    barrier: torch.Tensor   # the barrier term before its weight (0 with barrier_weight 0)
    barrier_share: torch.Tensor  # share of the batch inside the barrier's margin


def compute_losses(state: LearnerState, b: Batch) -> Losses:
    """Eq. 2, 3, 1 and the temperature loss, all from the current parameters."""
    nets, cfg = state.nets, state.cfg
    alpha = state.log_alpha.detach().exp()
    zero = torch.zeros((), device=alpha.device)
    with state.runtime.autocast():
        # Eq. 2: the target uses the online policy for a' and the target critic (own encoder copy)
        with torch.no_grad():
            next_a, next_logp = nets.policy.sample(b["next_stack"], b["next_pos"], state.generator)
            next_q1, next_q2 = nets.critic_target(b["next_stack"], b["next_pos"], next_a)
        target = L.soft_q_target(b["reward"], b["done"], next_q1.float(), next_q2.float(),
                                 next_logp, alpha, cfg.gamma)

        # Eq. 3: the only loss that trains the critic's encoder (in sesa, THE encoder)
        feat = nets.critic.encoder(b[S.STACK])
        q1, q2 = nets.critic.heads(feat, b["pos"], b["action"])
        loss_q, td_abs = L.critic_loss(q1.float(), q2.float(), target, b["weight"])

        # Eq. 1: in sesa the actor reads detached shared features, so the actor loss cannot pull
        # the encoder toward what flatters the current Q (the SAC-AE/DrQ rule the paper adopts)
        feat_pi = feat.detach() if nets.shared_encoder else nets.policy.encoder(b[S.STACK])
        mean, log_std = nets.policy.head(feat_pi, b["pos"])
        noise = torch.randn(mean.shape, generator=state.generator, device=mean.device)
        a_pi, logp = tanh_gaussian(mean, log_std, noise)
        q1_pi, q2_pi = nets.critic.heads(feat.detach(), b["pos"], a_pi)
        loss_pi = L.actor_loss(q1_pi.float(), q2_pi.float(), logp, alpha)
        q_pi = torch.min(q1_pi, q2_pi).float().detach()
        # both terms below are in units of the batch's mean |Q| (TD3+BC's normalisation): a weight means the
        # same at any reward scale
        loss_bc, bc_share = zero, zero
        if cfg.bc_weight > 0 and "expert" in b:
            # on the stored action of expert items, i.e. the expert's; Q(s, a_E) from the critic pass above
            q_e = torch.min(q1, q2).float().detach() if cfg.bc_q_filter else None
            loss_bc, bc_share = L.bc_loss(torch.tanh(mean.float()), b["action"], b["expert"], q_e, q_pi)
            loss_pi = loss_pi + cfg.bc_weight * q_pi.abs().mean() * loss_bc
        loss_bar, bar_share = zero, zero
        if cfg.barrier_weight > 0:
            # on the mean action, the one evaluations drive; the gaps are P_t's scan memory, after its first
            # ENV_VECTOR_DIM
            loss_bar, bar_share = L.barrier_loss(torch.tanh(mean.float()), b["pos"][:, S.ENV_VECTOR_DIM:].float(),
                                                 cfg.barrier_margin_m, cfg.barrier_horizon_s,
                                                 min_speed_mps=cfg.barrier_min_speed_mps)
            loss_pi = loss_pi + cfg.barrier_weight * q_pi.abs().mean() * loss_bar

    if state.alpha_opt is not None:
        loss_alpha = L.temperature_loss(state.log_alpha, logp.detach(), state.target_entropy)
    else:
        loss_alpha = zero
    return Losses(loss_q, loss_pi, loss_alpha, td_abs, logp.detach(), q1.detach().float(), target,
                  loss_bc.detach(), bc_share, loss_bar.detach(), bar_share)


def _grads(loss: torch.Tensor, params: list[torch.Tensor]) -> tuple[list[torch.Tensor], torch.Tensor]:
    # autograd.grad, not backward: each loss reaches only its own parameters (the actor loss
    # passes through the critic heads, whose gradients from it must not exist)
    grads = list(torch.autograd.grad(loss, params))
    return grads, torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads)))


def update(state: LearnerState, batch: Batch,
           timer=_no_timer) -> tuple[LearnerState, "UpdateMetrics", np.ndarray | None]:
    """One SAC step. Returns (state, metrics, priorities); priorities (float64 |TD|, aligned with
    batch["key"]) is None when the step was refused, and then no weight or optimizer moved."""
    cfg, nets = state.cfg, state.nets
    with timer("forward"):
        out = compute_losses(state, batch)
    groups = [(state.critic_opt, nets.critic_parameters(), out.critic),
              (state.actor_opt, nets.actor_parameters(), out.actor)]
    if state.alpha_opt is not None:
        groups.append((state.alpha_opt, [state.log_alpha], out.alpha))

    with timer("backward"):
        grads = [_grads(loss, params) for _, params, loss in groups]
    norms = torch.stack([n for _, n in grads])
    # the update's one host sync, before any step: a NaN reward must never reach Adam's moments, and the
    # finiteness of losses and gradients comes back in the same copy as the priorities
    ok = torch.stack([torch.isfinite(torch.stack([out.critic, out.actor, out.alpha])).all(),
                      torch.isfinite(norms).all()])
    finite_losses, finite_grads, *priorities = torch.cat([ok.double(), out.td_abs.double()]).tolist()
    if not finite_losses:
        return _refuse(state, out, "loss")
    if not finite_grads:
        return _refuse(state, out, "grad")

    with timer("step"):
        for (opt, params, _), (g, norm) in zip(groups, grads):
            for p, gp in zip(params, g):
                p.grad = gp
            if cfg.max_grad_norm > 0:
                torch.nn.utils.clip_grads_with_norm_(params, cfg.max_grad_norm, norm, foreach=True)
            opt.step()
            opt.zero_grad(set_to_none=True)
        # after the critic step, so the target trails the weights just learned
        L.polyak_update(list(nets.critic_target.parameters()), nets.critic_parameters(), cfg.tau)
        if nets.policy_average is not None:  # of every policy weight, the critic-trained shared encoder's too
            L.polyak_update(list(nets.policy_average.parameters()), list(nets.policy.parameters()),
                            L.average_weight(cfg.policy_ema_decay, state.step))
    state.step += 1
    return state, _metrics(state, out, norms, refused=False), np.array(priorities, dtype=np.float64)


def _refuse(state: LearnerState, out: Losses, why: str) -> tuple[LearnerState, UpdateMetrics, None]:
    state.skipped += 1
    nan = torch.full((len(GRAD_NETWORKS),), float("nan"), device=out.q.device)
    return state, _metrics(state, out, nan, refused=True, why=why), None


# ---- diagnostics ----------------------------------------------------------------------------

GRAD_NETWORKS = ("critic", "actor", "alpha")  # the optimizer groups of `update`, in order
TD_QUANTILES = {"p50": 0.5, "p90": 0.9, "p99": 0.99}  # of |TD| over a batch: the tail shows outliers
METRIC_NAMES = ("loss_critic", "loss_actor", "loss_alpha", "loss_bc", "bc_share", "loss_barrier", "barrier_share",
                "alpha", "entropy", "q_mean", "q_max", "target_q_mean",
                "td_abs_mean", *(f"td_abs_{q}" for q in TD_QUANTILES), *(f"grad_norm_{n}" for n in GRAD_NETWORKS))


@functools.cache
def _quantile_points(device: torch.device) -> torch.Tensor:
    # made once per device: a tensor built from a list each update would be a blocking host->device copy
    return torch.tensor(list(TD_QUANTILES.values()), device=device)


def td_quantiles(td_abs: torch.Tensor) -> torch.Tensor:
    """The TD_QUANTILES of |TD| over the batch, in their order (linear interpolation, numpy's default)."""
    return torch.quantile(td_abs.float(), _quantile_points(td_abs.device))


class UpdateMetrics(Mapping):
    """An update's diagnostics as a read-only map: METRIC_NAMES in one device tensor (`vector`), read back in
    one copy when first asked for, and the host's counters (step, refusals), which cost nothing."""

    def __init__(self, vector: torch.Tensor, host: dict[str, float]):
        self.vector, self.host = vector, host
        self._read: dict[str, float] | None = None

    def __getitem__(self, key: str) -> float:
        if key in self.host:
            return self.host[key]
        if self._read is None:
            self._read = dict(zip(METRIC_NAMES, self.vector.tolist()))
        return self._read[key]

    def __iter__(self) -> Iterator[str]:
        return iter((*METRIC_NAMES, *self.host))

    def __len__(self) -> int:
        return len(METRIC_NAMES) + len(self.host)


def _metrics(state: LearnerState, out: Losses, norms: torch.Tensor, refused: bool, why: str = "") -> UpdateMetrics:
    """Every diagnostic from tensors the update already has (no extra forward), kept on the device.

    `norms` are the global gradient norms before any clipping, one per optimizer group; with a
    fixed alpha there is no third group and grad_norm_alpha is NaN (no such network).
    """
    norms = torch.cat([norms, norms.new_full((len(GRAD_NETWORKS) - len(norms),), float("nan"))])
    head = torch.stack([out.critic.detach(), out.actor.detach(), out.alpha.detach(), out.bc, out.bc_share,
                        out.barrier, out.barrier_share,
                        state.log_alpha.detach().exp(),
                        -out.logp.mean(), out.q.mean(), out.q.max(), out.target.float().mean(),
                        out.td_abs.mean()]).float()
    values = torch.cat([head, td_quantiles(out.td_abs), norms.float()])
    return UpdateMetrics(values, {"step": float(state.step), "skipped_total": float(state.skipped),
                                  "refused": float(refused), "refused_loss": float(why == "loss"),
                                  "refused_grad": float(why == "grad")})
