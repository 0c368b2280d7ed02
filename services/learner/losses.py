"""SAC losses as pure functions of tensors, in the paper's order (Eq. 2, 3, 1), then the
temperature loss and the Polyak update. No module state, no optimizer: `sac.update` wires them.
"""

from __future__ import annotations

import torch


def soft_q_target(reward: torch.Tensor, done: torch.Tensor, next_q1: torch.Tensor, next_q2: torch.Tensor,
                  next_logp: torch.Tensor, alpha: torch.Tensor, gamma: float) -> torch.Tensor:
    """Eq. 2: y = r + gamma * (1 - done) * (min_i Q'_i(s', a') - alpha * log pi(a'|s')), a' ~ pi(.|s').

    `done` means termination only: a time-limit cut still bootstraps (the paper's Eq. 2 has no
    done term at all; without one the value of a terminal state would leak into the target).
    """
    soft_v = torch.min(next_q1, next_q2) - alpha * next_logp  # min of twins: against overestimation
    return (reward + gamma * (1.0 - done) * soft_v).detach()


def critic_loss(q1: torch.Tensor, q2: torch.Tensor, target: torch.Tensor,
                weight: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Eq. 3 for both critics, each squared TD error scaled by its importance-sampling weight.

    Returns (loss, |TD|): the new replay priority of each item is the larger of the twins' errors,
    so an item stays likely to be drawn until both critics fit it.
    """
    td1, td2 = q1 - target, q2 - target
    # IS weights undo the bias of prioritized sampling (Schaul et al. 2016); 1 under uniform replay
    loss = (weight * (td1.pow(2) + td2.pow(2))).mean()
    return loss, torch.max(td1.abs(), td2.abs()).detach()


def actor_loss(q1_pi: torch.Tensor, q2_pi: torch.Tensor, logp: torch.Tensor,
               alpha: torch.Tensor) -> torch.Tensor:
    """Eq. 1: E[alpha * log pi(a|s) - Q(s, a)], a ~ pi(.|s), with Q the min of the twin critics."""
    return (alpha * logp - torch.min(q1_pi, q2_pi)).mean()


def bc_loss(mean_action: torch.Tensor, expert_action: torch.Tensor, is_expert: torch.Tensor,
            q_expert: torch.Tensor | None, q_pi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Behaviour cloning on the expert items: E[keep * ||tanh(mu(s)) - a_E||^2] over the batch.

    keep = is_expert, and with a Q-filter (q_expert given) only where Q(s, a_E) > Q(s, a_pi): an
    expert action is cloned while the critic still rates it above the policy's own (Nair et al.
    2018), so the policy can leave the expert where it has learned better. Averaged over the whole
    batch, so the term fades as agent rows outnumber expert rows. Returns (loss, share kept).
    """
    keep = is_expert if q_expert is None else is_expert * (q_expert > q_pi).to(is_expert.dtype)
    keep = keep.detach()
    return (keep * (mean_action - expert_action).pow(2).sum(-1)).mean(), keep.mean()


def temperature_loss(log_alpha: torch.Tensor, logp: torch.Tensor, target_entropy: float) -> torch.Tensor:
    """Automatic entropy tuning (Haarnoja et al. 2018b): d/d log_alpha = -E[log pi + H_target], so
    alpha falls while the policy's entropy -E[log pi] exceeds H_target and rises below it."""
    # log_alpha, not alpha, is the variable: it keeps alpha positive and its steps scale-free
    return -(log_alpha * (logp + target_entropy).detach()).mean()


@torch.no_grad()
def polyak_update(target: list[torch.Tensor], online: list[torch.Tensor], tau: float) -> None:
    """theta' <- tau * theta + (1 - tau) * theta', in place, for every pair."""
    torch._foreach_lerp_(target, online, tau)


def average_weight(decay: float, step: int) -> float:
    """The share of the new weights in the policy average's update `step` (0-based): 1 - decay, with the
    decay ramped up from 0.1 as (1 + step) / (10 + step) while that is smaller (timm's EMA warm-up), so the
    average soon forgets the random initial weights instead of carrying them for ~1/(1 - decay) updates."""
    return 1.0 - min(decay, (1.0 + step) / (10.0 + step))
