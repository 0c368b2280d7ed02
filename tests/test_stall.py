import os
import subprocess
import time

import pytest

from tests.stall import MachineWatch, isolated, unstalled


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
    assert isolated("stalled_after_a_close_that_gave_up") == 300
