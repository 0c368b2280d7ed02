import math

import numpy as np
import pytest
import torch

from common import wire
from common.spec import dequantize_depth, make_spec, quantize_depth
from services.learner import sac
from tests.services.learner.helpers import SPEC, assert_same, make_batch, make_state, snapshot
from tests.configs import paper_learner, paper_sim

# bf16 runs where the CPU computes it natively (AVX512-BF16, AMX); the fp32 twin of each such test runs everywhere
NEEDS_BF16 = pytest.mark.skipif(not torch.cpu._is_avx512_bf16_supported(), reason="CPU has no native bf16")


def grads_of(module):
    return [p.grad for p in module.parameters()]


def test_sesa_actor_loss_leaves_the_shared_encoder_without_gradient_and_the_critic_loss_reaches_it():
    state = make_state(variant="sesa")
    enc = state.nets.critic.encoder
    assert state.nets.policy.encoder is enc
    out = sac.compute_losses(state, make_batch(0))
    out.actor.backward(retain_graph=True)
    assert all(g is None for g in grads_of(enc))
    assert all(g is not None for g in grads_of(state.nets.policy.head))
    out.critic.backward()
    assert all(g is not None and g.abs().sum() > 0 for g in grads_of(enc))  # LayerNorms, convs, CWSA, FC
    assert enc.attention.gamma.grad is not None


def test_baseline_actor_loss_trains_the_actor_encoder_only():
    state = make_state(variant="sac")
    out = sac.compute_losses(state, make_batch(0))
    out.actor.backward()
    assert all(g is not None for g in grads_of(state.nets.policy.encoder))
    assert all(g is None for g in grads_of(state.nets.critic.encoder))


def test_update_moves_the_encoder_only_through_the_critic_optimizer():
    state = make_state(variant="sesa")
    actor_ids = {id(p) for g in state.actor_opt.param_groups for p in g["params"]}
    enc_ids = {id(p) for p in state.nets.critic.encoder.parameters()}
    assert not actor_ids & enc_ids
    assert enc_ids <= {id(p) for g in state.critic_opt.param_groups for p in g["params"]}


@pytest.mark.parametrize("variant", ["sesa", "sac_norm", "sac"])
def test_target_critic_moves_by_exactly_tau(variant):
    state = make_state(variant=variant, tau=0.01)
    with torch.no_grad():  # a target that differs from the online critic, so the step is visible
        for p in state.nets.critic_target.parameters():
            p.add_(0.1)
    before = [p.clone() for p in state.nets.critic_target.parameters()]
    state, metrics, prio = sac.update(state, make_batch(0))
    assert metrics["refused"] == 0 and state.step == 1
    for t, b, o in zip(state.nets.critic_target.parameters(), before, state.nets.critic.parameters()):
        torch.testing.assert_close(t, 0.01 * o + 0.99 * b, rtol=1e-6, atol=1e-7)


def test_update_returns_priorities_and_finite_metrics():
    state = make_state()
    batch = make_batch(0)
    state, metrics, prio = sac.update(state, batch)
    assert prio.dtype == np.float64 and prio.shape == (16,) and (prio >= 0).all()
    assert all(math.isfinite(v) for v in metrics.values())
    for k in ("loss_critic", "loss_actor", "loss_alpha", "alpha", "entropy", "td_abs_mean", "skipped_total"):
        assert k in metrics
    assert metrics["td_abs_mean"] == pytest.approx(prio.mean(), rel=1e-5)


def test_is_weights_scale_the_critic_loss_inside_the_update():
    a, b = make_state(seed=3), make_state(seed=3)
    batch = make_batch(1)
    heavy = dict(batch, weight=batch["weight"] * 3.0)
    la = sac.compute_losses(a, batch).critic.item()
    lb = sac.compute_losses(b, heavy).critic.item()
    assert lb == pytest.approx(3 * la, rel=1e-5)


def test_temperature_tunes_down_from_a_high_entropy_start():
    state = make_state(alpha_init=1.0, lr=1e-2)
    for i in range(10):
        state, metrics, _ = sac.update(state, make_batch(i))
    # a fresh policy has std ~1 per dim: entropy well above -|A| = -2, so alpha must fall
    assert metrics["entropy"] > -2 and state.alpha < 1.0


def test_fixed_alpha_stays_fixed():
    state = make_state(alpha_init=0.3, autotune_alpha=False)
    assert state.alpha_opt is None
    for i in range(3):
        state, _, _ = sac.update(state, make_batch(i))
    assert state.alpha == pytest.approx(0.3)


@pytest.mark.parametrize("field", ["reward", "pos", "weight"])
def test_a_non_finite_batch_changes_no_weight_and_no_optimizer_state(field):
    state = make_state()
    for i in range(2):  # optimizer moments exist and are non-trivial
        state, _, _ = sac.update(state, make_batch(i))
    before = snapshot(state)
    bad = make_batch(5)
    bad[field] = bad[field].clone()
    bad[field].view(-1)[3] = float("nan")
    state, metrics, prio = sac.update(state, bad)
    assert prio is None and metrics["refused"] == 1 and metrics["refused_loss"] == 1
    assert state.step == 2 and state.skipped == 1 and metrics["skipped_total"] == 1
    assert_same(snapshot(state), before)
    assert all(p.grad is None for p in state.nets.parameters())
    state, metrics, prio = sac.update(state, make_batch(6))  # and the next good batch trains
    assert prio is not None and state.step == 3


def test_a_non_finite_gradient_is_refused_before_any_step():
    state = make_state()
    state, _, _ = sac.update(state, make_batch(0))
    before = snapshot(state)
    w = state.nets.critic.q2.net[2].weight
    handle = w.register_hook(lambda g: g * float("inf"))  # finite loss, poisoned gradient
    state, metrics, prio = sac.update(state, make_batch(1))
    handle.remove()
    assert prio is None and metrics["refused_grad"] == 1 and state.skipped == 1
    assert_same(snapshot(state), before)


def test_max_grad_norm_clips():
    a, b = make_state(seed=1), make_state(seed=1, max_grad_norm=1e-3, autotune_alpha=False)
    ref = [p.clone() for p in b.nets.critic.parameters()]
    _, ma, _ = sac.update(a, make_batch(0))
    b, mb, _ = sac.update(b, make_batch(0))
    assert ma["grad_norm_critic"] > 1e-3
    # Adam's first step is lr * sign-like whatever the scale, so check the clipped gradient via a
    # second moment: v = (1 - beta2) * g^2, with |g| <= max_norm overall
    v = [b.critic_opt.state[p]["exp_avg_sq"] for p in b.nets.critic.parameters()]
    total = math.sqrt(sum(float(x.sum()) for x in v) / (1 - 0.999))
    assert total == pytest.approx(1e-3, rel=1e-3)
    assert any(not torch.equal(p, r) for p, r in zip(b.nets.critic.parameters(), ref))


def wire_batch_body(n=5, seed=0, spec=SPEC):
    r = np.random.default_rng(seed)
    k, s = spec.frame_stack, spec.image_size
    return {"mass": 10.0, "items": 10, "min_mass": 1.0, "inserts": 10,
            "key": np.arange(n, dtype=np.int64), "prob": np.full(n, 0.1), "weight": np.ones(n, np.float32),
            "frames": quantize_depth(r.uniform(0, 5, (n, k + 1, s, s))),
            "pos": r.normal(size=(n, 4)).astype(np.float32),
            "action": r.uniform(-1, 1, (n, 2)).astype(np.float32), "reward": r.normal(size=n).astype(np.float32),
            "done": r.uniform(size=n) < 0.5, "next_pos": r.normal(size=(n, 4)).astype(np.float32)}


def test_batch_from_wire_dequantizes_depth_and_keeps_the_rest():
    body = wire_batch_body()
    k = SPEC.frame_stack
    schema = wire.make_schemas(SPEC)["batch"]
    fields = wire.decode(schema, wire.encode(schema, body))
    batch = sac.batch_from_wire(fields, "cpu")
    frames = dequantize_depth(body["frames"])
    np.testing.assert_array_equal(batch["stack"].numpy(), frames[:, :k])       # s = oldest K
    np.testing.assert_array_equal(batch["next_stack"].numpy(), frames[:, 1:])  # s' = newest K
    assert batch["stack"].shape == (5, k, SPEC.image_size, SPEC.image_size)
    assert batch["stack"].dtype == torch.float32 and batch["done"].dtype == torch.float32
    np.testing.assert_array_equal(batch["done"].numpy(), body["done"].astype(np.float32))
    for name in ("pos", "action", "reward", "next_pos", "weight", "key"):
        np.testing.assert_array_equal(batch[name].numpy(), body[name])
    state = make_state()
    assert sac.update(state, batch)[2].shape == (5,)


def test_runtime_resolution():
    rt = sac.resolve_runtime(paper_learner(device="cpu", precision="fp32", memory_format="contiguous"))
    assert rt.amp_dtype is None and rt.memory_format == torch.contiguous_format
    auto = sac.resolve_runtime(paper_learner(device="cpu"))
    assert auto.amp_dtype == (torch.bfloat16 if sac.cpu_bf16_is_fast() else None)
    assert auto.memory_format == torch.channels_last
    if torch.cpu._is_avx512_bf16_supported():
        rt = sac.resolve_runtime(paper_learner(device="cpu", precision="bf16"))
        assert rt.amp_dtype == torch.bfloat16 and rt.memory_format == torch.channels_last
    if not torch.cuda.is_available():
        with pytest.raises(RuntimeError, match="no CUDA"):
            sac.resolve_runtime(paper_learner(device="cuda"))


@NEEDS_BF16
@pytest.mark.parametrize("variant", ["sesa", "sac"])
def test_bf16_channels_last_update_runs_and_stays_finite(variant):
    state = make_state(variant=variant, precision="bf16", memory_format="channels_last")
    for i in range(3):
        state, metrics, prio = sac.update(state, make_batch(i))
        assert metrics["refused"] == 0 and np.isfinite(prio).all()
    assert all(p.dtype == torch.float32 for p in state.nets.parameters())  # fp32 master weights


def test_export_policy_is_the_policy_state():
    state = make_state()
    params = sac.export_policy(state)
    assert set(params) == set(state.nets.policy.state_dict())
    assert len(params) <= 512  # the wire `weights` map's limit


@pytest.mark.parametrize("choice", ["off", "on", "detect"])
def test_auto_precision_follows_the_cpu_bf16_switch(monkeypatch, choice):
    """SESA_CPU_BF16 pins what auto takes, so one machine can run the suite down either path."""
    monkeypatch.setenv("SESA_CPU_BF16", choice)
    native = torch.backends.mkldnn.is_available() and torch.cpu._is_avx512_bf16_supported()
    expect = {"off": False, "on": native, "detect": native and torch.cpu._is_amx_tile_supported()}[choice]
    auto = sac.resolve_runtime(paper_learner(device="cpu"))
    assert auto.amp_dtype == (torch.bfloat16 if expect else None)
    monkeypatch.setenv("SESA_CPU_BF16", "sometimes")
    with pytest.raises(RuntimeError, match="SESA_CPU_BF16='sometimes'"):
        sac.resolve_runtime(paper_learner(device="cpu"))


def test_batch_from_wire_marks_the_expert_region_by_key():
    schema = wire.make_schemas(SPEC)["batch"]
    body = dict(wire_batch_body(), key=np.array([0, 3, 4, 9, 2], np.int64))
    fields = wire.decode(schema, wire.encode(schema, body))
    assert "expert" not in sac.batch_from_wire(fields, "cpu")  # region unknown: nothing is cloned
    np.testing.assert_array_equal(sac.batch_from_wire(fields, "cpu", expert_rows=4)["expert"].numpy(),
                                  [1.0, 1.0, 0.0, 0.0, 1.0])


def _bc_distance(state, batch) -> float:
    with torch.no_grad():
        mean, _ = state.nets.policy.head(state.nets.policy.encoder(batch["stack"]), batch["pos"])
        return float((torch.tanh(mean) - batch["action"]).pow(2).sum(-1).mean())


@pytest.mark.parametrize("precision", ["fp32", pytest.param("bf16", marks=NEEDS_BF16)])
def test_behaviour_cloning_pulls_the_policy_toward_the_expert_actions(precision):
    """Same seed and batches, bc_weight 0 vs 20 (no Q-filter): only the cloning run closes in on a_E.
    (A fresh critic's |Q| is small, and the weight is in units of it.) Both precisions: bf16 is what
    precision=auto takes on an AMX machine."""
    batch = dict(make_batch(0), expert=torch.ones(16))
    runs = {}
    for w in (0.0, 20.0):
        state = make_state(seed=5, bc_weight=w, bc_q_filter=False, lr=3e-3, precision=precision)
        start = _bc_distance(state, batch)
        for _ in range(30):
            state, metrics, _ = sac.update(state, batch)
        runs[w] = (start, _bc_distance(state, batch), metrics)
    (s0, e0, m0), (s1, e1, m1) = runs[0.0], runs[20.0]
    assert s0 == pytest.approx(s1)  # the same start
    assert e1 < 0.6 * s1 and e1 < 0.4 * e0  # without it the policy wanders off (e0 > s0)
    assert m0["loss_bc"] == 0 and m0["bc_share"] == 0
    assert m1["bc_share"] == 1.0 and 0 < m1["loss_bc"] < s1


def test_behaviour_cloning_leaves_the_critic_update_alone():
    """The term is the actor's: with it on, the critic loss and priorities of a first update are unchanged."""
    batch = dict(make_batch(2), expert=torch.ones(16))
    a, b = make_state(seed=1), make_state(seed=1, bc_weight=2.0)
    _, ma, pa = sac.update(a, batch)
    _, mb, pb = sac.update(b, batch)
    assert ma["loss_critic"] == pytest.approx(mb["loss_critic"]) and np.array_equal(pa, pb)
    assert mb["loss_actor"] != pytest.approx(ma["loss_actor"])


@pytest.mark.parametrize("variant", ["sesa", "sac"])
def test_the_policy_average_trails_every_policy_weight_and_trains_nothing(variant):
    state = make_state(variant=variant, policy_ema_decay=0.99)
    assert make_state(variant=variant).nets.policy_average is None  # off by default: no copy kept
    avg = state.nets.policy_average
    with torch.no_grad():  # an average that differs from the policy, so the step is visible
        for p in avg.parameters():
            p.add_(0.1)
    before = [p.clone() for p in avg.parameters()]
    state.step = 1000  # past the warm-up: the weight is 1 - decay
    state, metrics, _ = sac.update(state, make_batch(0))
    assert metrics["refused"] == 0
    for a, b, o in zip(avg.parameters(), before, state.nets.policy.parameters()):
        torch.testing.assert_close(a, 0.01 * o + 0.99 * b, rtol=1e-6, atol=1e-7)  # the shared encoder's too
    assert not any(p.requires_grad for p in avg.parameters())
    optimized = {id(p) for opt in (state.critic_opt, state.actor_opt) for g in opt.param_groups for p in g["params"]}
    assert not optimized & {id(p) for p in avg.parameters()}
    params = sac.export_policy(state, average=True)
    assert params.keys() == sac.export_policy(state).keys()
    assert not np.array_equal(params["head.net.4.weight"], sac.export_policy(state)["head.net.4.weight"])


def test_a_refused_update_leaves_the_policy_average_alone():
    state = make_state(policy_ema_decay=0.9)
    before = [p.clone() for p in state.nets.policy_average.parameters()]
    batch = make_batch(0)
    batch["reward"][0] = float("nan")
    state, metrics, _ = sac.update(state, batch)
    assert metrics["refused"] == 1
    assert all(torch.equal(a, b) for a, b in zip(state.nets.policy_average.parameters(), before))


def _barrier_run(sector: int, gap_m: float, precision: str, **learner) -> tuple[torch.Tensor, dict]:
    """30 updates on one batch whose every item remembers a point `gap_m` off in `sector` of an 8-sector scan
    memory (the rest empty), seed 5: the policy's mean action (tanh) on the batch after, and the last metrics."""
    spec = make_spec(paper_sim(image_size=24, frame_stack=4, memory_bins=8))
    batch = make_batch(0, spec=spec)
    ring = torch.ones(16, 8)
    ring[:, sector] = gap_m
    batch["pos"] = torch.cat([batch["pos"][:, :4], ring], 1)
    batch["next_pos"] = batch["pos"].clone()
    state = make_state(seed=5, spec=spec, lr=3e-3, precision=precision, **learner)
    for _ in range(30):
        state, metrics, _ = sac.update(state, batch)
    with torch.no_grad():
        mean, _ = state.nets.policy.head(state.nets.policy.encoder(batch["stack"]), batch["pos"])
    return torch.tanh(mean), metrics


@pytest.mark.parametrize("precision", ["fp32", pytest.param("bf16", marks=NEEDS_BF16)])
def test_the_barrier_slows_the_policy_toward_a_point_it_remembers_ahead(precision):
    """Same seed and batches, barrier_weight 0 vs 20, with a scan memory that holds a point 3 cm ahead of every
    item: only the barrier's run learns to slow down there (its mean action's v falls), and it reports the term."""
    (a0, m0), (a1, m1) = (_barrier_run(0, 0.03, precision, barrier_weight=w) for w in (0.0, 20.0))
    v0, v1 = float(a0[:, 0].mean()), float(a1[:, 0].mean())
    assert v1 < v0 - 0.3 and v1 < -0.5  # -1 is standing still
    assert m0["loss_barrier"] == 0 and m0["barrier_share"] == 0
    assert m1["loss_barrier"] > 0 and m1["barrier_share"] > 0


@pytest.mark.parametrize("precision", ["fp32", pytest.param("bf16", marks=NEEDS_BF16)])
def test_a_barrier_minimum_speed_turns_the_policy_away_where_stopping_would_do(precision):
    """Same seed and batches, a point 8 cm off at the front right (-45 degrees) of every item: the plain barrier is
    met by slowing down, the heading left as it was; with learner.barrier_min_speed_mps the slow robot still
    intrudes, so the policy learns to turn left, away from it."""
    (a0, _), (a1, m1) = (_barrier_run(7, 0.08, precision, barrier_weight=20.0, barrier_min_speed_mps=v)
                         for v in (0.0, 0.15))
    w0, w1 = float(a0[:, 1].mean()), float(a1[:, 1].mean())
    assert abs(w0) < 0.05 and w1 > 0.2  # +1 is the fastest left turn
    assert m1["barrier_share"] > 0  # the slow arc still reaches inside the margin on some items
