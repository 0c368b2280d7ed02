"""`python -m services.depth [--preset NAME] [section.key=value ...]`: the depth server."""

import os

# The forward pass shares the cores with Zenoh's I/O threads and the batcher: OpenMP workers
# that spin at barriers would take their CPU (and a preempted worker stalls the pass). Must be
# set before torch loads libgomp.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from common.service import parse_service_args, setup_logging, stop_on_signals  # noqa: E402
from services.depth.server import serve  # noqa: E402

if __name__ == "__main__":
    cfg = parse_service_args("depth")
    setup_logging("depth")
    serve(cfg, stop_on_signals())
