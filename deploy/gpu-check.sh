#!/usr/bin/env bash
# On a CUDA machine: learner updates/s at the paper's size and batch 256, fp32 vs bf16 vs torch.compile'd,
# and depth server frames/s, each with the card's name, as one JSON line on stdout (progress on stderr).
#   deploy/gpu-check.sh [key=value ...]      e.g. deploy/gpu-check.sh > gpu-check.json
# Without a CUDA device it measures nothing and exits 2, saying so. Runs `sesa bench gpu --preset paper`.
set -euo pipefail
cd "$(dirname "$0")/.."
python=${PYTHON:-$( [ -x .venv/bin/python ] && echo .venv/bin/python || echo python3 )}
exec "$python" -m services.cli bench gpu --preset paper "$@"
