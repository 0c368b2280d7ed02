"""`python -m services.depth [--preset NAME] [section.key=value ...]`: the depth server."""

from common.service import parse_service_args, setup_logging, stop_on_signals
from services.depth.server import serve

if __name__ == "__main__":
    cfg = parse_service_args("depth")
    setup_logging("depth")
    serve(cfg, stop_on_signals())
