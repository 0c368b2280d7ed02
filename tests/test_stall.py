import os
import subprocess
import sys
import time

import pytest

from tests.stall import ROOT, MachineWatch, unstalled

# A process with a session whose close gave up (its reliable puts to a stopped subscriber still queued) makes
# the stall measurement `isolated`; made inline, in that process, it got 179 of 300 in 132 s.
AFTER_A_CLOSE_THAT_GAVE_UP = """
import os, signal, subprocess, sys, threading, time, traceback
from common.config import TransportConfig
from common.transport import close_session, free_port, open_session, reliable_publisher
from tests.stall import HUNG_SUBSCRIBER, isolated
ep = f"tcp/127.0.0.1:{free_port()}"
router = open_session(TransportConfig(mode="router", listen=[ep]))
hung = subprocess.Popen([sys.executable, "-c", HUNG_SUBSCRIBER, ep], stdout=subprocess.PIPE, text=True)

def end(code):  # at once: what did not close would hold a normal exit, the stopped subscriber our stdout
    hung.kill()
    os._exit(code)

sys.excepthook = lambda *e: (traceback.print_exception(*e), end(4))
assert hung.stdout.readline().strip() == "ready"
time.sleep(1.0)  # its subscription reaches the router (stopped before that, it would get nothing to block on)
os.kill(hung.pid, signal.SIGSTOP)

def flood(pub):
    try:
        for _ in range(200):
            pub.put(bytes(1_000_000))
    except Exception:
        pass

for attempt in range(3):  # the close gives up nearly always, not always (timing)
    sender = open_session(TransportConfig(mode="client", connect=[ep]))
    threading.Thread(target=flood, args=(reliable_publisher(sender, "t/weights"),), daemon=True).start()
    time.sleep(3)
    if not close_session(sender):
        break
else:
    print("no close gave up in 3 attempts", flush=True)
    end(3)
hung.kill()
hung.wait()
print(isolated("stalled_subscriber_receives", block_close_s=120.0), flush=True)
end(0)
"""


def pause_this_process(seconds: float) -> None:
    """SIGSTOP this process for `seconds` from outside, as a host pausing the VM would."""
    pid = os.getpid()
    subprocess.Popen(["sh", "-c", f"kill -STOP {pid}; sleep {seconds}; kill -CONT {pid}"]).wait()


def test_the_watch_sees_a_paused_process_and_not_a_running_one():
    with MachineWatch() as quiet:
        time.sleep(0.5)
    with MachineWatch() as paused:
        pause_this_process(1.5)
    assert quiet.longest_gap_s < 1.0 <= paused.longest_gap_s, (quiet.longest_gap_s, paused.longest_gap_s)


def test_a_stalled_measurement_is_made_again_and_one_stalled_every_time_fails():
    calls = []

    def measure(pause_on: set[int]) -> int:
        calls.append(1)
        if len(calls) in pause_on:
            pause_this_process(1.5)
        return len(calls)

    assert unstalled(measure, {1}) == 2  # the paused first try does not count
    calls.clear()
    with pytest.raises(pytest.fail.Exception, match="stalled in each of 2 tries of measure"):
        unstalled(measure, {1, 2}, tries=2)


def test_a_measurement_in_a_process_of_its_own_is_untouched_by_a_close_that_gave_up():
    done = subprocess.run([sys.executable, "-c", AFTER_A_CLOSE_THAT_GAVE_UP], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0 and done.stdout.split() == ["300"], (done.stdout, done.stderr[-2000:])
