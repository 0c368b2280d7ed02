#!/usr/bin/env bash
# docs/protocol/v1.md after `make study STUDY=protocol-v1`: (1) the pick on validation, (2) the test split, once,
# every seed, both suites, paired with the controller, (3) the robustness rows on the picked seed. Each output
# (JSON, CSV) lands here beside this script with the command that made it.
set -euo pipefail
cd "$(dirname "$0")/../.."
P=docs/protocol/v1.md OUT=studies/protocol-v1 SESA=.venv/bin/sesa
ckpt() { ls runs/studies/protocol-v1/default-s"$1"/learner/ckpt-*.sesa | tail -1; }
# Resumable: an evaluation whose JSON is there is done and never driven again; one that was started (its .cmd
# is there) but did not finish is driven again whole (the protocol's rule for a machine failure), and that is
# written to restarts.log to be reported. The JSON appears only when its evaluation finished.
drive() {  # NAME ARGS...: one evaluation, its JSON and the command that made it
    local name=$1; shift
    [ -s "$OUT/$name.json" ] && return 0
    [ -e "$OUT/$name.cmd" ] && echo "$(date -u +%FT%TZ) $name: the previous attempt did not finish; driven again whole" \
        >> "$OUT/restarts.log"
    echo "sesa eval $*" > "$OUT/$name.cmd"
    $SESA eval "$@" --out "$OUT/$name.csv" | tail -1 > "$OUT/$name.json.part"
    mv "$OUT/$name.json.part" "$OUT/$name.json"
}
pool() {  # NAME FILES...: the criterion over the seeds' paired files (nothing driven)
    local name=$1; shift
    echo "sesa eval --pooled $*" > "$OUT/$name.cmd"
    $SESA eval --pooled "$@" > "$OUT/$name.json"
}

for s in 0 1 2 3 4; do
    drive "validation-s$s" --split validation --suite standard --episodes 400 --checkpoint "$(ckpt "$s")"
done
# the median validation success, ties by fewer collisions, then the lower seed (common.stats.median_seed)
picked=$(.venv/bin/python - "$OUT" <<'PY'
import json, sys
from common.stats import median_seed
runs = {s: json.load(open(f"{sys.argv[1]}/validation-s{s}.json")) for s in range(5)}
print(median_seed({s: (r["success_rate"], r["collision_rate"]) for s, r in runs.items()}))
PY
)
echo "$picked" > "$OUT/picked-seed.txt"

for s in 0 1 2 3 4; do
    drive "test-standard-s$s" --split test --protocol "$P" --suite standard --episodes 1000 --checkpoint "$(ckpt "$s")" --against reactive
    drive "test-hard-s$s" --split test --protocol "$P" --suite hard --episodes 400 --checkpoint "$(ckpt "$s")" --against reactive
done
for suite in standard hard; do
    pool "test-$suite-pooled" "$OUT"/test-"$suite"-s{0,1,2,3,4}.csv
done
for shift in "odom2 sim.odom_noise_dist=0.02 sim.odom_noise_heading=0.06" "gain06 sim.camera_gain=0.6" \
             "gain16 sim.camera_gain=1.6" "latency1 sim.camera_latency_steps=1" "unseen sim.textures=unseen"; do
    set -- $shift
    name=$1; shift
    drive "robust-$name" --split test --protocol "$P" --suite standard --episodes 400 --checkpoint "$(ckpt "$picked")" --against reactive "$@"
done
