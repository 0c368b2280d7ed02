"""A local Ray node that does not register in time (Ray allows it a fixed 30 s, which a loaded machine can
overrun): the launcher ends what it half started and starts another; when it gives up, `sesa train`'s
process ends with the error instead of hanging on the router it opened first."""

import subprocess
import sys
import textwrap

from tests.processes import stop_session

# Ray's wait for the node is real (30 s a try); only whether the node answers is faked, on chosen tries.
SCRIPT = textwrap.dedent("""
    import sys, time
    import ray, ray._private.services as services
    from common.config import load_config
    from services.run import launcher

    real_get, real_init, tries = services.get_node, ray.init, []
    failing = {1}  # which ray.init calls see a node that never registers
    cfg = load_config("tiny")

    def init(*a, **k):
        tries.append(1)
        return real_init(*a, **k)

    def get_node(*a, **k):
        if len(tries) in failing:
            raise RuntimeError("no node (faked)")
        return real_get(*a, **k)

    services.get_node, ray.init = get_node, init
    if sys.argv[1] == "replace":
        launcher.init_ray(cfg)  # the first node never registers: ended, and a second one starts
        print("started", len(tries), ray.cluster_resources()["CPU"], flush=True)
        ray.shutdown()
    else:  # give up after one try
        launcher.RAY_START_TRIES = 1
        try:
            with launcher.running(cfg):
                pass
        except Exception as e:
            print("gave up:", e, flush=True)
        raise SystemExit(3)  # the process must end here, router and half-started node and all
""")


def test_a_node_that_does_not_start_in_time_is_replaced_and_giving_up_ends_the_process():
    # both cases side by side: each waits out Ray's 30 s once
    procs = {case: subprocess.Popen([sys.executable, "-c", SCRIPT, case], stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True, start_new_session=True)
             for case in ("replace", "give up")}
    done = {}
    try:
        for case, proc in procs.items():
            done[case] = (*proc.communicate(timeout=240), proc.returncode)
    finally:
        for proc in procs.values():
            stop_session(proc.pid)
    out, err, rc = done["replace"]
    assert rc == 0, err[-3000:]
    lines = out.splitlines()  # a loaded machine may time a real node out too: then a third try starts
    assert lines[0] == "ray: the local node did not start in time (try 1 of 3); starting another"
    # a node started, with the tiny preset's CPUs: its 2 actors + 2 + a replay shard + a router
    assert lines[-1] == f"started {len(lines)} 6.0"
    out, err, rc = done["give up"]
    assert rc == 3, err[-3000:]
    assert out.startswith("gave up: The current node timed out during startup") and out.count("\n") == 1
