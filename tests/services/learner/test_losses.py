import pytest
import torch

from services.learner import losses as L


def test_soft_q_target_is_eq2_with_the_min_of_twins_and_the_entropy_term():
    r = torch.tensor([1.0, 2.0, -1.0])
    done = torch.tensor([0.0, 1.0, 0.0])
    nq1 = torch.tensor([10.0, 5.0, 3.0])
    nq2 = torch.tensor([8.0, 7.0, 4.0])
    logp = torch.tensor([-1.0, 0.5, 2.0])
    y = L.soft_q_target(r, done, nq1, nq2, logp, torch.tensor(0.2), gamma=0.9)
    want = torch.tensor([1.0 + 0.9 * (8.0 + 0.2), 2.0, -1.0 + 0.9 * (3.0 - 0.4)])
    torch.testing.assert_close(y, want)
    assert not y.requires_grad


def test_critic_loss_is_the_is_weighted_sum_of_both_critics_squared_errors():
    q1 = torch.tensor([1.0, 2.0, 3.0], requires_grad=True)
    q2 = torch.tensor([0.0, 2.5, 5.0], requires_grad=True)
    y = torch.tensor([1.5, 2.0, 4.0])
    ones = torch.ones(3)
    loss, td = L.critic_loss(q1, q2, y, ones)
    assert loss.item() == pytest.approx(((0.25 + 0 + 1) + (2.25 + 0.25 + 1)) / 3)
    torch.testing.assert_close(td, torch.tensor([1.5, 0.5, 1.0]))  # max of the twins' |TD|

    doubled, _ = L.critic_loss(q1, q2, y, 2 * ones)
    assert doubled.item() == pytest.approx(2 * loss.item())
    w = torch.tensor([0.0, 1.0, 3.0])
    weighted, _ = L.critic_loss(q1, q2, y, w)
    assert weighted.item() == pytest.approx((0 * 2.5 + 1 * 0.25 + 3 * 2.0) / 3)
    weighted.backward()
    assert q1.grad[0] == 0 and q2.grad[0] == 0  # a zero-weight item teaches nothing
    assert q1.grad[2] == pytest.approx(3 * 2 * (3.0 - 4.0) / 3)


def test_actor_loss_is_eq1_with_the_min_of_twins():
    q1 = torch.tensor([1.0, 4.0])
    q2 = torch.tensor([2.0, 3.0])
    logp = torch.tensor([-1.0, 0.0])
    loss = L.actor_loss(q1, q2, logp, torch.tensor(0.5))
    assert loss.item() == pytest.approx(((-0.5 - 1.0) + (0.0 - 3.0)) / 2)


@pytest.mark.parametrize("entropy, direction", [(3.0, -1), (-5.0, +1)])
def test_temperature_moves_toward_the_target_entropy(entropy, direction):
    """Entropy above the target (-|A| = -2): alpha falls; below it: alpha rises."""
    log_alpha = torch.tensor(0.0, requires_grad=True)
    opt = torch.optim.Adam([log_alpha], lr=0.1)
    logp = torch.full((32,), -entropy)
    for _ in range(5):
        opt.zero_grad()
        L.temperature_loss(log_alpha, logp, target_entropy=-2.0).backward()
        opt.step()
    assert direction * log_alpha.item() > 0.4


def test_polyak_moves_targets_by_exactly_tau():
    online = [torch.randn(4, 3), torch.randn(5)]
    target = [torch.randn(4, 3), torch.randn(5)]
    before = [t.clone() for t in target]
    L.polyak_update(target, online, tau=0.005)
    for t, b, o in zip(target, before, online):
        torch.testing.assert_close(t, 0.005 * o + 0.995 * b)
    L.polyak_update(target, online, tau=1.0)
    for t, o in zip(target, online):
        torch.testing.assert_close(t, o)


def test_bc_loss_clones_expert_items_only_and_averages_over_the_whole_batch():
    mean = torch.tensor([[0.0, 0.0], [1.0, 1.0], [0.5, -0.5]], requires_grad=True)
    expert_action = torch.tensor([[1.0, 0.0], [0.0, 1.0], [0.5, 0.5]])
    is_expert = torch.tensor([1.0, 0.0, 1.0])
    loss, share = L.bc_loss(mean, expert_action, is_expert, None, torch.zeros(3))
    assert loss.item() == pytest.approx((1.0 + 0 + 1.0) / 3)
    assert share.item() == pytest.approx(2 / 3)
    loss.backward()
    assert mean.grad[1].abs().sum() == 0  # an agent item is never cloned


def test_the_q_filter_keeps_only_expert_actions_the_critic_rates_above_the_policys():
    mean = torch.zeros(3, 2)
    expert_action = torch.ones(3, 2)
    is_expert = torch.ones(3)
    q_expert = torch.tensor([5.0, 1.0, 2.0])
    q_pi = torch.tensor([4.0, 3.0, 2.0])  # a tie is not "better": the policy is kept
    loss, share = L.bc_loss(mean, expert_action, is_expert, q_expert, q_pi)
    assert share.item() == pytest.approx(1 / 3) and loss.item() == pytest.approx(2.0 / 3)


def test_the_policy_average_weight_is_one_minus_decay_after_a_warm_up():
    assert L.average_weight(0.999, 0) == pytest.approx(0.9)  # the first update nearly replaces the initial weights
    assert L.average_weight(0.999, 8) == pytest.approx(1 - 9 / 18)
    assert L.average_weight(0.999, 10**6) == pytest.approx(0.001)  # then exactly 1 - decay
    assert L.average_weight(0.9, 89) == pytest.approx(0.1) and L.average_weight(0.9, 70) > 0.1
    weights = [L.average_weight(0.999, k) for k in range(20_000)]
    assert all(a >= b for a, b in zip(weights, weights[1:]))  # the decay only ever rises
