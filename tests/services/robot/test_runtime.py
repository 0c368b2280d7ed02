"""`sesa robot`'s runtime against a robot made of publishers, over real Zenoh (a router on 127.0.0.1):
it drives on fresh frames, stops with zero Twists when the camera goes quiet and drives again when it
returns, and counts and drops malformed messages while driving goes on."""

import contextlib
import dataclasses
import queue
import threading
import time

import numpy as np
import pytest

from common.config import TransportConfig, load_config
from common.transport import free_port, open_session
from services.robot import ros
from services.robot.runtime import RobotRuntime

CFG = load_config("default")
SIZE = CFG.sim.image_size
ROOM = (np.random.default_rng(1).random((SIZE, SIZE, 3)) * 255).astype(np.uint8)  # any camera frame


@contextlib.contextmanager
def rig():
    """A router, the runtime on one client session, and the robot's side on another: (runtime, robot
    publishers by topic, the Twists and statuses it hears as (time, value))."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    client = TransportConfig(mode="client", connect=[ep])
    cfg = dataclasses.replace(CFG, transport=client)
    r = cfg.robot
    twists, statuses = queue.Queue(), queue.Queue()
    with open_session(TransportConfig(mode="router", listen=[ep])), open_session(client) as a, \
            open_session(client) as b:
        runtime = RobotRuntime(cfg, a)
        pubs = {t: b.declare_publisher(ros.key(r, getattr(r, f"{t}_topic"), typ)) for t, typ in
                (("camera", ros.IMAGE), ("odom", ros.ODOMETRY), ("goal", ros.POSE_STAMPED))}
        subs = [b.declare_subscriber(ros.key(r, r.cmd_vel_topic, ros.TWIST),
                                     lambda s: twists.put((time.monotonic(), ros.twist(s.payload.to_bytes())))),
                b.declare_subscriber(ros.key(r, r.status_topic, ros.STRING),
                                     lambda s: statuses.put((time.monotonic(), ros.string(s.payload.to_bytes()))))]
        stop = threading.Event()
        loop = threading.Thread(target=runtime.run, args=(stop,), daemon=True)
        loop.start()
        time.sleep(0.5)
        try:
            yield runtime, pubs, twists, statuses
        finally:
            stop.set()
            loop.join(10)
            runtime.close()
            for s in subs:
                s.undeclare()


def feed(pubs, seconds: float, t0: float, camera: bool = True, extra=None) -> float:
    """The robot standing at the origin facing the goal, at the control rate: odometry, then a frame.
    Returns when the last frame was sent."""
    period, last = CFG.sim.control_period_s, None
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        stamp = time.monotonic() - t0
        pubs["odom"].put(ros.odometry_msg(ros.Odom(0.0, 0.0, 0.0, 0.0, 0.0, stamp)))
        if camera:
            pubs["camera"].put(ros.image_msg(ROOM, stamp))
            last = time.monotonic()
        if extra is not None:
            extra()
        time.sleep(period)
    return last


def drain(q) -> list:
    out = []
    while not q.empty():
        out.append(q.get())
    return out


def test_a_camera_that_stops_stops_the_robot_and_driving_resumes_when_it_returns():
    with rig() as (runtime, pubs, twists, statuses):
        t0 = time.monotonic()
        pubs["goal"].put(ros.goal_msg(3.0, 0.0, 0.0))
        last_frame = feed(pubs, 1.5, t0)
        driving = drain(twists)
        assert len(driving) >= 8 and any(v != 0.0 or w != 0.0 for _, (v, w) in driving)  # it decides, 10 a second
        assert runtime.stats()["decisions"] >= 8
        feed(pubs, 1.5, t0, camera=False)  # odometry goes on, the camera does not
        quiet = drain(twists)
        zero = [t for t, twist in quiet if twist == (0.0, 0.0)]
        moving = [t for t, twist in quiet if twist != (0.0, 0.0)]
        assert zero, "no zero Twist while the camera was quiet"
        # stale after robot.stale_s (0.5 s); the rest is the control period and scheduling on a loaded machine
        assert CFG.robot.stale_s - 0.05 <= zero[0] - last_frame <= CFG.robot.stale_s + 0.5, zero[0] - last_frame
        assert all(t < zero[0] for t in moving)  # no decision after the stop
        assert len(zero) >= 5  # a zero Twist every control period while stopped
        assert "stopped:camera" in [s for _, s in drain(statuses)]
        feed(pubs, 1.0, t0)  # the camera is back
        back = drain(twists)
        assert any(twist != (0.0, 0.0) for _, twist in back) and runtime.state == "driving"


def test_malformed_messages_are_counted_and_dropped_while_it_drives():
    T = ros.TYPESTORE.types
    header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id="c")
    bad = {"camera": [b"\x00\x01\x00\x00not an image", ros.image_msg(ROOM, 0.0).replace(b"rgb8", b"rgba"),
                      ros.encode(T[ros.IMAGE](header=header, height=SIZE, width=SIZE, encoding="rgb8", is_bigendian=0,
                                              step=3 * SIZE, data=np.zeros(10, np.uint8)), ros.IMAGE)],
           "odom": [b"garbage"], "goal": [b"\x00"]}
    sent = iter([(t, m) for t, ms in bad.items() for m in ms] * 4)

    def one_bad():
        t, m = next(sent, (None, None))
        if t is not None:
            pubs["camera" if t == "camera" else t].put(m)

    with rig() as (runtime, pubs, twists, statuses):
        t0 = time.monotonic()
        pubs["goal"].put(ros.goal_msg(3.0, 0.0, 0.0))
        feed(pubs, 3.0, t0, extra=one_bad)
        stats = runtime.stats()
        assert stats["dropped"] == 4 * sum(map(len, bad.values()))
        assert stats["decisions"] >= 20  # driving went on between them
        text = runtime.metrics.expose().decode()
        for topic, reason in (("camera", "cdr"), ("camera", "encoding"), ("camera", "size"), ("odometry", "cdr"),
                              ("goal", "cdr")):
            line = next(ln for ln in text.splitlines() if ln.startswith("sesa_robot_dropped_messages_total{")
                        and f'topic="{topic}"' in ln and f'reason="{reason}"' in ln)
            assert float(line.rsplit(" ", 1)[1]) >= 4, line
        assert runtime.state == "driving"


def test_the_goal_reached_stops_it_until_a_new_goal():
    with rig() as (runtime, pubs, twists, statuses):
        t0 = time.monotonic()
        pubs["goal"].put(ros.goal_msg(0.05, 0.0, 0.0))  # within sim.goal_radius_m of where it stands
        feed(pubs, 1.0, t0)
        assert {twist for _, twist in drain(twists)} == {(0.0, 0.0)} and runtime.state == "reached"
        assert "reached" in [s for _, s in drain(statuses)]
        pubs["goal"].put(ros.goal_msg(3.0, 0.0, 0.0))
        feed(pubs, 1.0, t0)
        assert any(twist != (0.0, 0.0) for _, twist in drain(twists))


def test_it_refuses_to_drive_without_the_depth_model():
    with pytest.raises(Exception, match="depth_source=model"):
        RobotRuntime(dataclasses.replace(CFG, sim=dataclasses.replace(CFG.sim, depth_source="oracle")), None)
