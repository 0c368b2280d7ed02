"""`python -m services.replay [--preset NAME] [section.key=value ...]`: the replay server."""

from common.service import parse_service_args, setup_logging, stop_on_signals, tune_allocator
from services.replay.server import serve

if __name__ == "__main__":
    cfg = parse_service_args("replay")
    setup_logging("replay")
    tune_allocator()
    serve(cfg, stop_on_signals())
