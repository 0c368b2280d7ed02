"""Stopping what a test started, and only that: every process of one session (`start_new_session`).

`ray stop` would stop every Ray process on the machine, other runs' included.
"""

import os
import signal
import time
from pathlib import Path


def session_pids(sid: int) -> list[int]:
    pids = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                if os.getsid(int(p.name)) == sid:
                    pids.append(int(p.name))
            except (ProcessLookupError, PermissionError):
                pass
    return pids


def stop_session(sid: int) -> None:
    for sig, wait_s in ((signal.SIGTERM, 4), (signal.SIGKILL, 5)):
        for pid in session_pids(sid):
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + wait_s
        while session_pids(sid) and time.monotonic() < deadline:
            time.sleep(0.2)
