"""SAC losses as pure functions of tensors, in the paper's order (Eq. 2, 3, 1), then the
temperature loss and the Polyak update. No module state, no optimizer: `sac.update` wires them.
"""

from __future__ import annotations

import math

import torch

from common.spec import MAX_ANGULAR_RPS, MAX_LINEAR_MPS, ROBOT_RADIUS_M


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


def arc_poses(action: torch.Tensor, horizon_s: float, steps: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, 2) actions in [-1, 1] (`spec.scale_action`'s scaling) -> (B, steps) x, y of the robot frame's
    poses after horizon_s * j / steps, j = 1..steps, of driving that twist: `sim.robot.integrate`'s arc from
    the origin, written with sinc so that it is smooth through w = 0."""
    v = (action[:, 0:1] + 1.0) * (0.5 * MAX_LINEAR_MPS)
    w = action[:, 1:2] * MAX_ANGULAR_RPS
    t = horizon_s * torch.arange(1, steps + 1, device=action.device, dtype=action.dtype) / steps
    u, s = w * t, v * t  # turned (rad) and driven (m) by each pose
    # x = v/w sin(u), y = v/w (1 - cos u); torch.sinc(z) is sin(pi z) / (pi z)
    return s * torch.sinc(u / math.pi), s * (u / 2) * torch.sinc(u / (2 * math.pi)) ** 2


def barrier_loss(action: torch.Tensor, gaps: torch.Tensor, margin_m: float, horizon_s: float,
                 steps: int = 8, min_speed_mps: float = 0.0) -> tuple[torch.Tensor, torch.Tensor]:
    """The shield's rule as a loss: E[sum_k (max_j relu(margin - gap_jk) / margin)^2] over the batch.

    `gaps` (B, bins) are P_t's scan memory (`common.sim.memory.ring`: per sector of bearing 2 pi k / bins, the
    gap from the footprint's disc to the nearest remembered point, the range cap where none); each becomes a
    point at its sector's centre, and gap_jk is the disc's gap to point k from pose j of the arc `action`
    commands (`arc_poses`). Zero while the arc keeps `margin_m` from every point; where the robot is nearer
    than that already, it pulls the action toward arcs that open the gap (away, or stopping). Only
    `action` gets a gradient. `min_speed_mps`: a slower action's arc is driven at that speed, its heading's
    gradient kept and its speed's dropped, so a stop facing a near point intrudes too and is turned away.
    Returns (loss, share of the batch with a point inside the margin)."""
    if min_speed_mps > 0:
        # clamp's gradient is 0 below the bound: the term turns a slow robot but neither speeds nor slows it
        v = action[:, 0:1].clamp(min=2 * min_speed_mps / MAX_LINEAR_MPS - 1)
        action = torch.cat([v, action[:, 1:]], dim=1)
    bins = gaps.shape[-1]
    bearing = 2 * math.pi * torch.arange(bins, device=gaps.device, dtype=gaps.dtype) / bins
    r = gaps.detach() + ROBOT_RADIUS_M
    px, py = (r * torch.cos(bearing))[:, None, :], (r * torch.sin(bearing))[:, None, :]  # (B, 1, bins)
    x, y = arc_poses(action, horizon_s, steps)
    # + 1e-12: the square root's gradient stays finite where a pose lands on a point
    gap = torch.sqrt((px - x[..., None]) ** 2 + (py - y[..., None]) ** 2 + 1e-12) - ROBOT_RADIUS_M
    inside = torch.relu(margin_m - gap).amax(dim=1) / margin_m  # (B, bins): each point's worst pose
    return inside.pow(2).sum(-1).mean(), (inside > 0).any(-1).to(action.dtype).mean().detach()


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
