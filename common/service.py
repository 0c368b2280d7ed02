"""What every `python -m services.<name>` entry point shares: args, config, stop signal."""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import logging
import signal
import sys
import threading

from common.config import Config, ConfigError, load_config


def service_parser(name: str) -> argparse.ArgumentParser:
    """`--preset` and `section.key=value` overrides; an entry point may add its own flags."""
    p = argparse.ArgumentParser(prog=f"python -m services.{name}",
                                description=f"the {name} service (see `sesa config help` for options)")
    p.add_argument("--preset", default="default", help="preset name under deploy/configs/ or a .yaml path")
    p.add_argument("overrides", nargs="*", metavar="section.key=value", help="config overrides")
    return p


def service_config(name: str, args: argparse.Namespace) -> Config:
    try:
        return load_config(args.preset, args.overrides)
    except ConfigError as e:
        print(f"{name}: config error: {e}", file=sys.stderr)
        raise SystemExit(2) from None


def parse_service_args(name: str, argv: list[str] | None = None) -> Config:
    return service_config(name, service_parser(name).parse_args(argv))


def stop_on_signals() -> threading.Event:
    """An event set by SIGTERM or SIGINT, so a service can snapshot/checkpoint before it exits."""
    stop = threading.Event()

    def handler(signum, frame):
        logging.getLogger("sesa").info("signal %d: stopping", signum)
        stop.set()

    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, handler)
    return stop


@contextlib.contextmanager
def signals_to(handler, signals=(signal.SIGINT, signal.SIGTERM)):
    """`handler` takes `signals` inside the block (main thread only: elsewhere Python delivers none, so
    nothing is installed), and the previous handlers are put back after it."""
    if threading.current_thread() is not threading.main_thread():
        yield handler
        return
    previous = {sig: signal.signal(sig, handler) for sig in signals}
    try:
        yield handler
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def tune_allocator() -> None:
    """Keep freed multi-MB buffers in the heap instead of returning them to the OS.

    Why: batches and frame chunks are several MB; glibc's default mmaps each one afresh and
    page-faults it in, which measured ~3x slower per sample query on this machine.
    """
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:  # not glibc: nothing to tune
        return
    m_trim_threshold, m_mmap_threshold = -1, -3
    libc.mallopt(m_mmap_threshold, 256 << 20)
    libc.mallopt(m_trim_threshold, 1 << 30)


def setup_logging(name: str) -> logging.Logger:
    logging.basicConfig(level=logging.INFO, format=f"%(asctime)s {name} %(levelname)s %(message)s")
    return logging.getLogger(f"sesa.{name}")
