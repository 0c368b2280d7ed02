"""`python -m services.learner [--preset NAME] [section.key=value ...]`: the learner service."""

from common.service import parse_service_args, setup_logging, stop_on_signals, tune_allocator
from services.learner.service import serve

if __name__ == "__main__":
    cfg = parse_service_args("learner")
    setup_logging("learner")
    tune_allocator()
    serve(cfg, stop_on_signals())
