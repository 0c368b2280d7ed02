"""`python -m services.depth [--server I] [--preset NAME] [section.key=value ...]`: the depth server
(`--server I`: server I of depth.servers, answering on Keys.depth_of(I))."""

import os

# The forward pass shares the cores with Zenoh's I/O threads and the batcher: OpenMP workers
# that spin at barriers would take their CPU (and a preempted worker stalls the pass). Must be
# set before torch loads libgomp.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from common.service import service_config, service_parser, setup_logging, stop_on_signals  # noqa: E402
from services.depth.server import serve  # noqa: E402

if __name__ == "__main__":
    p = service_parser("depth")
    p.add_argument("--server", type=int, default=0, help="this server's index of depth.servers (its keys)")
    args = p.parse_args()
    cfg = service_config("depth", args)
    if not 0 <= args.server < cfg.depth.servers:
        p.error(f"--server {args.server} must be one of 0..depth.servers-1 ({cfg.depth.servers - 1})")
    setup_logging("depth" if args.server == 0 else f"depth-{args.server}")
    serve(cfg, stop_on_signals(), args.server)
