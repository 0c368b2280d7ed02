"""The trained policy as a file a robot runs: `sesa export-policy`, and `sesa eval --policy` of it.

A checkpoint holds the learner's whole state (critics, targets, optimizers) and needs this code
base to read. The exported policy is the deterministic actor alone (with `--critic-choice K`, the
actor and the critic that picks among its mean and K samples, `CriticChoice`), in ONNX (for ONNX
Runtime, TensorRT, ...) or TorchScript, with a JSON card beside it (`<file>.json`) that says what
goes in and what comes out:

    inputs   stack (N, K, H, W) float32  the K most recent depth maps in metres, oldest first
             pos   (N, 4 + B) float32    P_t = (goal distance m, goal angle rad, last v m/s, last w rad/s),
                                         then B = sim.memory_bins gaps of the scan memory (the card's sim)
    outputs  action (N, 2) float32       tanh(mean) in [-1, 1]^2, the evaluation action (or the critic's choice)
             twist  (N, 2) float32       (v m/s in [0, 0.22], w rad/s in [-2.84, 2.84]): `spec.scale_action`

A robot keeps the stack as training did, in `common.framestack.FrameStack(1, K, (H, W))`
(no simulator needed to import it): `reset(0, map)` with an episode's first map, which fills all
K slots, then `push(map[None])` of each new one, and `stack` is the `stack` input; with a scan
memory, `common.sim.memory.MemoryRing(sim, reactive).reset/step` of each map and the odometry's
P_t gives the `pos` input.

`sesa eval --policy FILE` drives the simulator's evaluation episodes with the file itself, fed
through that same frame stack (`services.evaluation.episode.run_episode`), so the exported artifact, not the
checkpoint it came from, is what gets measured.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from common.config import Config, load_config, to_dict
from common.driver import Observation
from common.durable import atomic_write_bytes, sha256_file
from common.export import export_network
from common.protocol import PROJECT_ROOT, Protocol
from common.spec import ACTION, EXPORT_FORMATS, MAX_ANGULAR_RPS, MAX_LINEAR_MPS, VECTOR, STACK, Spec, make_spec
from services.policy.load import (CARD_FORMAT, CARD_VERSION, CRITIC_NOISE_SEED, MEMORY_SETTINGS, ExportedPolicy,
                                  PolicyDriver, PolicyExportError, card_path, load_deployed, load_policy, policy_file,
                                  policy_weights, read_card)
from services.policy.provenance import PROTOCOL_KEYS, flat, protocol_preset, run_config_of


def _card(cfg: Config, spec: Spec, fmt: str, checkpoint: Path, body: dict, out: Path) -> dict:
    return {"format": CARD_FORMAT, "version": CARD_VERSION, "file_format": fmt, "sha256": sha256_file(out),
            "checkpoint": str(checkpoint), "checkpoint_sha256": sha256_file(checkpoint),
            "learner_step": int(body["step"]), "weights": policy_weights(body), "variant": body["config"]["variant"],
            "inputs": {STACK: [None, spec.frame_stack, spec.image_size, spec.image_size],
                       VECTOR: [None, *spec[VECTOR].shape]},
            "outputs": {"action": [None, *spec[ACTION].shape], "twist": [None, *spec[ACTION].shape]},  # (v, w)
            "sim": {"image_size": cfg.sim.image_size, "frame_stack": cfg.sim.frame_stack,
                    "depth_max_m": cfg.sim.depth_max_m, "fov_deg": cfg.sim.fov_deg,
                    "camera_height_m": cfg.sim.camera_height_m, "control_period_s": cfg.sim.control_period_s,
                    **({k: getattr(cfg.sim, k) for k in ("memory_bins", *MEMORY_SETTINGS)} if cfg.sim.memory_bins
                       else {})},
            "twist_limits": {"v_mps": [0.0, MAX_LINEAR_MPS], "w_rps": [-MAX_ANGULAR_RPS, MAX_ANGULAR_RPS]}}


def export_policy(cfg: Config, checkpoint: str | Path, fmt: str, out: str | Path,
                  critic_samples: int | None = None, protocol: Protocol | None = None) -> dict:
    """Write the checkpoint's deterministic policy to `out` (atomically) and its card to `out`.json; with
    `critic_samples` (None: actor.critic_choice's), its critic inside, choosing the action (`CriticChoice`;
    the card's `critic_choice`). With `protocol` (the one the policy was picked under), the run's own saved
    config replaces `cfg`, and the card carries the protocol, `config_sha256` and that config
    (services/policy/provenance.py)."""
    if fmt not in EXPORT_FORMATS:
        raise PolicyExportError(f"policy format {fmt!r}: one of {EXPORT_FORMATS}")
    checkpoint, out = Path(checkpoint), Path(out)
    provenance = {}
    if protocol is not None:
        run_config = run_config_of(checkpoint)
        cfg = load_config(run_config)
        named = protocol_preset((PROJECT_ROOT / protocol.path).read_text(), protocol.path)
        config = to_dict(cfg)
        keys = flat(config)
        provenance = {"protocol": {"path": protocol.path, "commit": protocol.commit,
                                   "preset_commit": named["preset_commit"]},
                      "config_sha256": named["config_sha256"],
                      "protocol_keys": {k: keys[k] for k in PROTOCOL_KEYS}, "config": config}
    net, body = load_deployed(cfg, checkpoint, critic_samples=critic_samples)
    spec = make_spec(cfg.sim)
    example = (torch.rand(2, spec.frame_stack, spec.image_size, spec.image_size) * cfg.sim.depth_max_m,
               torch.rand(2, *spec[VECTOR].shape))
    export_network(net, example, fmt, out, [STACK, VECTOR], ["action", "twist"])
    card = _card(cfg, spec, fmt, checkpoint, body, out) | provenance
    if net.critic_samples:  # the critic's weights are the checkpoint's last: it keeps no average of them
        card["critic_choice"] = {"samples": net.critic_samples, "noise_seed": CRITIC_NOISE_SEED}
    atomic_write_bytes(card_path(out), (json.dumps(card, indent=2) + "\n").encode())
    return {"out": str(out), "card": str(card_path(out)), "bytes": out.stat().st_size, **{
        k: card[k] for k in ("file_format", "variant", "learner_step")}}


# what an ensemble's members must share: one camera, one P_t, one action space
ENSEMBLE_SHARED = ("file_format", "variant", "weights", "inputs", "outputs", "sim", "twist_limits")
MEMBER_FACTS = ("sha256", "checkpoint", "checkpoint_sha256", "learner_step")
# how an ensemble makes one action of its members' (`sesa export-policy --combine`): their mean, or the action of
# the member nearest the others (least summed L1 distance to their actions)
COMBINE = ("mean", "medoid")


def export_ensemble(files: list[str | Path], out: str | Path, combine: str = "mean") -> dict:
    """One ONNX policy from several exported ONNX policies (e.g. the same preset trained on other seeds):
    every member reads the same (stack, pos); `action` is the mean of their actions, or (`medoid`) the
    action of the member nearest the others, which is one member's decision, never a blend of two; `twist`
    is scaled from it as `DeployedPolicy` scales one. Written atomically, with a card listing the members;
    a robot runs it as it runs any policy file."""
    import onnx
    from onnx import compose, helper, numpy_helper

    names, files, out = [str(f) for f in files], [policy_file(f) for f in files], Path(out)  # names: as given
    if combine not in COMBINE:
        raise PolicyExportError(f"--combine {combine!r}: one of {', '.join(COMBINE)}")
    if len(files) < (need := 3 if combine == "medoid" else 2):  # of two, either is the medoid: no choice made
        raise PolicyExportError(f"an ensemble of {len(files)} policy file: give {need} or more for {combine}")
    cards = [read_card(f) for f in files]
    for f, card in zip(files, cards):
        if "members" in card:
            raise PolicyExportError(f"{f}: already an ensemble; give its members instead")
        if card["file_format"] != "onnx":
            raise PolicyExportError(f"{f}: a {card['file_format']} policy; an ensemble is made of ONNX ones")
        if differ := [k for k in ENSEMBLE_SHARED if card.get(k) != cards[0].get(k)]:
            raise PolicyExportError(f"{f} and {files[0]} differ in {', '.join(differ)}: not one policy's seeds")
    models = [onnx.load(str(f)) for f in files]
    if len({(m.ir_version, tuple((o.domain, o.version) for o in m.opset_import)) for m in models}) != 1:
        raise PolicyExportError(f"{', '.join(map(str, files))}: ONNX files of different IR or opset versions")
    nodes, initializers = [], []
    for i, m in enumerate(models):
        g = compose.add_prefix(m, f"m{i}/").graph  # every name of member i, inputs and outputs too, under m<i>/
        nodes += [helper.make_node("Identity", [name], [f"m{i}/{name}"]) for name in (STACK, VECTOR)]
        nodes += g.node
        initializers += g.initializer
    scale = np.array([0.5 * MAX_LINEAR_MPS, MAX_ANGULAR_RPS], np.float32)  # DeployedPolicy's (a_v + 1) v/2, a_w w
    initializers += [numpy_helper.from_array(np.array([1.0, 0.0], np.float32), "twist_offset"),
                     numpy_helper.from_array(scale, "twist_scale")]
    actions = [f"m{i}/action" for i in range(len(models))]
    nodes += _medoid(actions, initializers) if combine == "medoid" else [helper.make_node("Mean", actions, ["action"])]
    nodes += [helper.make_node("Add", ["action", "twist_offset"], ["twist_unscaled"]),
              helper.make_node("Mul", ["twist_unscaled", "twist_scale"], ["twist"])]
    graph = helper.make_graph(nodes, "sesa_policy_ensemble", list(models[0].graph.input),
                              list(models[0].graph.output), initializers)
    model = helper.make_model(graph, opset_imports=models[0].opset_import, ir_version=models[0].ir_version,
                              producer_name="sesa export-policy --ensemble")
    onnx.checker.check_model(model, full_check=True)
    atomic_write_bytes(out, model.SerializeToString())
    card = {"format": CARD_FORMAT, "version": CARD_VERSION, "file_format": "onnx", "sha256": sha256_file(out),
            "members": [{"file": n, **{k: c[k] for k in MEMBER_FACTS if k in c}} for n, c in zip(names, cards)],
            "combine": combine,
            **{k: cards[0][k] for k in ENSEMBLE_SHARED if k in cards[0]}}
    atomic_write_bytes(card_path(out), (json.dumps(card, indent=2) + "\n").encode())
    return {"out": str(out), "card": str(card_path(out)), "bytes": out.stat().st_size, "members": len(files),
            "learner_steps": [c.get("learner_step") for c in cards]}


def _medoid(actions: list[str], initializers: list) -> list:
    """ONNX nodes: `action` (N, 2) = the row of the member whose action has the least summed L1 distance to
    the others' actions (N, 2) each; ties go to the first such member."""
    from onnx import helper, numpy_helper

    const = {"ax1": [1], "ax2": [2], "ax23": [2, 3], "tile2": [1, 1, 2]}
    initializers += [numpy_helper.from_array(np.array(v, np.int64), f"medoid_{k}") for k, v in const.items()]
    n = [helper.make_node("Unsqueeze", [a, "medoid_ax1"], [f"{a}_1"]) for a in actions]  # (N, 1, 2) each
    return n + [helper.make_node("Concat", [f"{a}_1" for a in actions], ["medoid_all"], axis=1),  # (N, M, 2)
                helper.make_node("Unsqueeze", ["medoid_all", "medoid_ax2"], ["medoid_rows"]),    # (N, M, 1, 2)
                helper.make_node("Unsqueeze", ["medoid_all", "medoid_ax1"], ["medoid_cols"]),    # (N, 1, M, 2)
                helper.make_node("Sub", ["medoid_rows", "medoid_cols"], ["medoid_diff"]),        # (N, M, M, 2)
                helper.make_node("Abs", ["medoid_diff"], ["medoid_abs"]),
                helper.make_node("ReduceSum", ["medoid_abs", "medoid_ax23"], ["medoid_cost"], keepdims=0),  # (N, M)
                helper.make_node("ArgMin", ["medoid_cost"], ["medoid_pick"], axis=1, keepdims=1),  # (N, 1)
                helper.make_node("Unsqueeze", ["medoid_pick", "medoid_ax2"], ["medoid_pick3"]),   # (N, 1, 1)
                helper.make_node("Tile", ["medoid_pick3", "medoid_tile2"], ["medoid_index"]),     # (N, 1, 2)
                helper.make_node("GatherElements", ["medoid_all", "medoid_index"], ["medoid_action"], axis=1),
                helper.make_node("Squeeze", ["medoid_action", "medoid_ax1"], ["action"])]        # (N, 2)


def bench_policy(cfg: Config, checkpoint: str | Path, files: list[str | Path], seconds: float = 2.0,
                 repeats: int = 5) -> dict:
    """Batch-1 decisions/s (a robot's control loop) of the checkpoint's torch policy and of each
    exported file, one thread each, round-robin over `repeats` rounds: medians and the ratio to torch."""
    import time

    torch.set_num_threads(1)
    policy, _ = load_policy(cfg, checkpoint)
    runners = {"torch (checkpoint)": PolicyDriver(policy), **{str(f): ExportedPolicy(f, cfg) for f in files}}
    spec, r = make_spec(cfg.sim), np.random.default_rng(0)
    stack = r.uniform(0.05, cfg.sim.depth_max_m, (1, spec.frame_stack, spec.image_size, spec.image_size))
    observation = Observation({}, stack.astype(np.float32), r.uniform(-1, 1, (1, *spec[VECTOR].shape)).astype(np.float32))
    rates: dict[str, list[float]] = {k: [] for k in runners}
    for _ in range(repeats):
        for name, runner in runners.items():
            for _ in range(20):  # warm-up: first calls allocate
                runner.act(observation)
            n, t0 = 0, time.perf_counter()
            while (elapsed := time.perf_counter() - t0) < seconds:
                runner.act(observation)
                n += 1
            rates[name].append(n / elapsed)
    base = float(np.median(rates["torch (checkpoint)"]))
    return {"image_size": spec.image_size, "frame_stack": spec.frame_stack, "repeats": repeats,
            "decisions_per_s": {k: round(float(np.median(v)), 1) for k, v in rates.items()},
            "ratio_to_torch": {k: round(float(np.median(v)) / base, 3) for k, v in rates.items()}}
