"""docs/SCALING.md's sizing table from the per-operation costs measured by `sesa bench scale` and
`sesa bench pipeline` (docs/bench/scale.txt, pipeline.txt). U = 250 updates/s is an assumption (no GPU measured)."""
import math

ca, cd, f, r, ci, cm = 1.2e-3, 234e-6, 1.48e-3, 9.4e-6, 35e-6, 145e-6  # s CPU: env step, depth frame, query, row, insert, msg
U, B, LEARNER_CORES = 250, 64, 2
for nodes in (1, 4, 16):
    for K in range(1, 64):
        left = 16 * nodes - LEARNER_CORES - nodes - K  # minus one router a node and K shards
        A = math.floor(left / (1 + cd / ca))
        S, D = A / ca, math.ceil(A / ca * cd)
        while A + D > left:
            A -= 1
            S, D = A / ca, math.ceil(A / ca * cd)
        shard = U * (f + B * r / K) + S / K * ci  # every shard answers every batch
        if shard < 1:
            break
    head, other = (S / nodes * 0.28 + 3 * K * U) * cm, S / nodes * 0.28 * cm
    print(f"{nodes} nodes: {A} actor cores, S {S:,.0f} env steps/s, {D} depth servers, K {K} (load {shard:.2f}), "
          f"router {head:.2f} / {other:.2f}, R {U * B / S:.2f}")
