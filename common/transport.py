"""The Zenoh session factory and the key expressions of the data plane.

Safe by default: explicit endpoints only, multicast and gossip scouting off (Zenoh's
defaults scout the LAN), so nothing leaves 127.0.0.1 unless a user configures endpoints
that do. TLS (`tls/` endpoints, `transport.tls_*`), mutual TLS and user/password authentication
(`transport.auth_*`) are a config switch away, and so is a router that lets only some users publish
weights (`transport.weights_publishers`, Zenoh access control).
Every key lives under one run prefix `sesa/<run>/`, so runs never cross-talk.
"""

from __future__ import annotations

import json
import logging
import re
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import zenoh

from common.config import KEY_SEGMENT, ConfigError, TransportConfig, check_segment  # noqa: F401 (key names)

log = logging.getLogger(__name__)


def make_zenoh_config(t: TransportConfig) -> zenoh.Config:
    for ep in [*t.connect, *t.listen]:
        if not re.match(r"^(tcp|tls|quic|udp)/", ep):
            raise ConfigError(f"transport endpoint {ep!r} must be explicit, e.g. tcp/127.0.0.1:7447")
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(t.mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps(list(t.connect)))
    conf.insert_json5("listen/endpoints", json.dumps(list(t.listen)))
    # Backpressure is ours by design (a full replay inbox stalls the senders): with Zenoh's 5 s, a
    # receiver stalled longer has its link closed and loses what was queued, reliable or not.
    conf.insert_json5("transport/link/tx/queue/congestion_control/block/wait_before_close",
                      str(int(t.block_close_s * 1e6)))
    # Zenoh 1.x hands payloads over 3 KB between processes on one host through a shared-memory pool;
    # a buffer can be reclaimed before a stalled receiver reads it ("Buffer is invalidated", a debug
    # log line) and the message is dropped, reliable and blocking or not (`sesa bench stall`). So puts
    # and queries go by socket; replies keep the pool (4x the sampled batches/s of a socket), as the
    # asker waits for them with a timeout and asks again.
    conf.insert_json5("transport/shared_memory/transport_optimization/messages", '["reply"]')
    if t.tls_root_ca:  # tls/ endpoints: this CA authenticates the other side (no system roots)
        tls = {"root_ca_certificate": t.tls_root_ca, "enable_mtls": t.tls_mutual, "verify_name_on_connect": True}
        if t.tls_cert:
            tls.update(listen_certificate=t.tls_cert, listen_private_key=t.tls_key,
                       connect_certificate=t.tls_cert, connect_private_key=t.tls_key)
        conf.insert_json5("transport/link/tls", json.dumps(tls))
    usrpwd = {}
    if t.auth_user:
        usrpwd.update(user=t.auth_user, password=_password(t.auth_password_file))
    if t.auth_dictionary_file:
        if not Path(t.auth_dictionary_file).is_file():
            raise ConfigError(f"transport.auth_dictionary_file={t.auth_dictionary_file!r}: no such file")
        usrpwd["dictionary_file"] = t.auth_dictionary_file
    if usrpwd:
        conf.insert_json5("transport/auth/usrpwd", json.dumps(usrpwd))
    if t.mode == "router" and (t.weights_publishers or t.actor_publishers):
        conf.insert_json5("access_control", json.dumps(router_acl(t)))
    return conf


def router_acl(t: TransportConfig) -> dict:
    """Zenoh access control for a router: least privilege for what the learner and the actors publish.

    - `t.weights_publishers` (the learner's users) alone may publish weights and replay priorities:
      an actor's credentials can neither push a policy nor reorder the replay.
    - with `t.actor_publishers`, each of those users may publish transitions only on its own stream,
      the one named after it (`.../replay/insert/<user>`, so actor-0 runs as user `actor-0`), and
      no other session may publish transitions at all.

    Zenoh 1.x (checked with 1.10.2, tests/common/test_tls.py) decides per subject a session matches, a deny
    rule beating an allow rule within one subject, and lets a message pass if any of its subjects allows
    it. So every session (a subject without properties matches all) is denied puts and deletes on the
    guarded keys on ingress, and each owner's own subject allows its keys, which wins for that user only.
    Everything else keeps the default, allow; egress is not filtered, so subscribers still get them."""
    if not t.auth_dictionary_file:
        raise ConfigError("transport.weights_publishers / actor_publishers need transport.auth_dictionary_file")
    users = _dictionary_users(t.auth_dictionary_file)
    for option in ("weights_publishers", "actor_publishers"):
        unknown = [u for u in getattr(t, option) if u not in users]
        if unknown:
            raise ConfigError(f"transport.{option}: {', '.join(map(repr, unknown))} not in "
                              f"transport.auth_dictionary_file={t.auth_dictionary_file!r}")

    def rule(rid: str, permission: str, keys: list[str]) -> dict:
        return {"id": rid, "permission": permission, "flows": ["ingress"], "messages": ["put", "delete"],
                "key_exprs": keys}

    learner_keys = [Keys.weights_of_every_run(), Keys.priorities_of_every_run()]
    streams = {u: Keys.transitions_of_every_run(u) for u in t.actor_publishers}
    everyone = learner_keys + ([Keys.transitions_of_every_run()] if t.actor_publishers else [])
    rules = [rule("every-session-denied", "deny", everyone)]
    subjects = [{"id": "every-session"}]
    policies = [{"rules": ["every-session-denied"], "subjects": ["every-session"]}]
    if t.weights_publishers:
        rules.append(rule("learner-allowed", "allow", learner_keys))
        subjects.append({"id": "learner", "usernames": list(t.weights_publishers)})
        policies.append({"rules": ["learner-allowed"], "subjects": ["learner"]})
    # An actor's own subject allows its stream; what the subject has no rule for would pass by the
    # default, so it denies again what the actor must not publish: the learner's keys and the other
    # actors' streams (a stream no actor owns is not guarded from the actors: its rows are its own).
    for i, (user, own) in enumerate(streams.items()):
        others = [k for u, k in streams.items() if u != user]
        rules += [rule(f"actor-{i}-allowed", "allow", [own]), rule(f"actor-{i}-denied", "deny", learner_keys + others)]
        subjects.append({"id": f"actor-{i}", "usernames": [user]})
        policies.append({"rules": [f"actor-{i}-allowed", f"actor-{i}-denied"], "subjects": [f"actor-{i}"]})
    return {"enabled": True, "default_permission": "allow", "rules": rules, "subjects": subjects,
            "policies": policies}


def _dictionary_users(path: str) -> set[str]:
    """User names of a Zenoh usrpwd dictionary (lines of user:password)."""
    try:
        lines = Path(path).read_text().splitlines()
    except OSError as e:
        raise ConfigError(f"transport.auth_dictionary_file={path!r}: cannot read it ({e})") from None
    return {line.split(":", 1)[0] for line in lines if ":" in line}


def _password(path: str) -> str:
    try:
        password = Path(path).read_text().splitlines()[0].strip()
    except (OSError, IndexError) as e:
        raise ConfigError(f"transport.auth_password_file={path!r}: cannot read a password from it ({e})") from None
    if not password:
        raise ConfigError(f"transport.auth_password_file={path!r}: the first line is empty")
    return password


WEIGHTS_KEY_MIN_BYTES = 16


def weights_key(t: TransportConfig) -> bytes | None:
    """The secret weights messages are signed with (`transport.weights_key_file`), or None: unsigned."""
    if not t.weights_key_file:
        return None
    try:
        key = Path(t.weights_key_file).read_bytes().strip()
    except OSError as e:
        raise ConfigError(f"transport.weights_key_file={t.weights_key_file!r}: cannot read it ({e})") from None
    if len(key) < WEIGHTS_KEY_MIN_BYTES:
        raise ConfigError(f"transport.weights_key_file={t.weights_key_file!r}: {len(key)} bytes, a key needs "
                          f"{WEIGHTS_KEY_MIN_BYTES} or more (e.g. `openssl rand -hex 32 > FILE`)")
    return key


def open_session(t: TransportConfig) -> zenoh.Session:
    """A Zenoh session with the project's safe defaults. Close it with `close_session` when done."""
    return zenoh.open(make_zenoh_config(t))


def close_session(session: zenoh.Session) -> bool:
    """Close `session`; False, with a warning, where Zenoh gives up. A close flushes each link's queue and
    Zenoh allows it 10 s, which a peer that stopped reading (or a loaded machine) can outlast; it then raises,
    and a service closing on its way out would skip what comes after (the replay's final snapshot). The
    sockets go with the process. Until then what did not close lives on, its tasks blocked on Zenoh's
    process-wide runtime, and sessions opened after it in the same process starve (tests/test_stall.py):
    close on the way out, never to open new sessions in that process."""
    try:
        session.close()
    except zenoh.ZError as e:
        log.warning("a Zenoh session did not close in time (%s); its links go with the process", e)
        return False
    return True


def reliable_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """Reliable, blocking publisher: a slow receiver slows the sender, nothing is dropped."""
    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                     reliability=zenoh.Reliability.RELIABLE)


def latest_value_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """For a stream where only the newest message counts (the policy weights): reliable, but dropped rather
    than waiting for a full queue, at a priority of its own. A receiver that stops reading (a hung process)
    then misses some, where blocking messages fill the router's queue to it and hold the router's
    forwarding, every other flow through it included, for `block_close_s` (tests/common/test_transport.py)."""
    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.DROP,
                                     priority=zenoh.Priority.DATA_LOW, reliability=zenoh.Reliability.RELIABLE)


def in_order(callback) -> zenoh.handlers.Callback:
    """`callback` run on Zenoh's receiving thread: the samples of every subscriber declared with it reach it in
    the order they came off the wire (one link, one priority: the order they were put), and a callback that
    stalls holds up the link. By default zenoh-python gives each subscriber a thread of its own behind a queue,
    where two topics' samples can swap and a stall is absorbed. The callback must be quick."""
    return zenoh.handlers.Callback(callback, indirect=False)


# Queries block rather than drop: Zenoh's default drops a message that waits over 1 ms for a full
# queue (a lagging receiver), and each loss costs its caller a whole timeout. (Replies cannot be
# set: zenoh 1.10 ignores `Query.reply(congestion_control=...)`, deprecated.)
def request(session: zenoh.Session, key: str, payload: bytes | None, timeout_s: float) -> bytes | None:
    """One query out, blocking; the first reply's bytes, or None when none came in `timeout_s`
    (Zenoh's own "Timeout" error reply is not an answer).

    A query that no queryable takes ends at once with no reply: Zenoh routes it by what it has
    heard of, and for a moment after a responder (re)declares it may not have heard yet
    (eclipse-zenoh/zenoh#2767). Our queryables answer every query they take, so an empty end
    means nobody took it: it goes again after a short pause until `timeout_s` is spent (the
    timeout is how long to wait for an answer, whoever is up at the time).
    """
    deadline, pause = time.monotonic() + timeout_s, 0.005
    while True:
        left = deadline - time.monotonic()
        for reply in session.get(key, payload=payload, timeout=max(left, 1e-3),
                                 congestion_control=zenoh.CongestionControl.BLOCK):
            if reply.ok is not None:
                return reply.ok.payload.to_bytes()
        if deadline - time.monotonic() <= pause:
            return None
        time.sleep(pause)
        pause = min(2 * pause, 0.1)


def ask(session: zenoh.Session, key: str, payload: bytes | None, timeout_s: float) -> Callable[[], bytes | None]:
    """`request` without the wait: the query goes out now, and the call returned waits for its first reply
    (asking again, as `request` does, where nobody took it) until `timeout_s` after the send."""
    deadline = time.monotonic() + timeout_s
    replies = session.get(key, payload=payload, timeout=timeout_s, congestion_control=zenoh.CongestionControl.BLOCK)

    def first() -> bytes | None:
        for reply in replies:
            if reply.ok is not None:
                return reply.ok.payload.to_bytes()
        left = deadline - time.monotonic()
        return request(session, key, payload, left) if left > 0 else None
    return first


def free_port(host: str = "127.0.0.1") -> int:
    """A port free on `host` right now (for embedded routers, tests and benchmarks)."""
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


@dataclass(frozen=True)
class Keys:
    """Key expressions of one run; the one place their layout is written down.

    `shard`: the replay keys of one of several replay shards (replay.shards > 1) go under
    `replay/shard-<i>/`; None (one replay server) keeps them at `replay/` (`for_shard`)."""
    run: str
    shard: int | None = None
    _ROOT, _WEIGHTS = "sesa", "learner/weights"  # class attributes, not fields

    def __post_init__(self):
        check_segment(self.run, "run name")

    def for_shard(self, shard: int, shards: int) -> "Keys":
        """These keys with the replay endpoints of `shard` of `shards` (shards == 1: today's keys)."""
        if not 0 <= shard < shards:
            raise ConfigError(f"replay shard {shard} is not one of 0..{shards - 1}")
        return Keys(self.run, shard if shards > 1 else None)

    @property
    def prefix(self) -> str:
        return f"{self._ROOT}/{self.run}"

    @property
    def _replay(self) -> str:
        return f"{self.prefix}/replay" + ("" if self.shard is None else f"/shard-{self.shard}")

    @property
    def replay_service(self) -> str:
        """The replay server's name for its stats and `sesa health`: `replay`, or `replay-<i>` for a shard."""
        return "replay" if self.shard is None else f"replay-{self.shard}"

    @classmethod
    def weights_of_every_run(cls) -> str:
        """`weights` and `weights_average` of any run: the pattern the router's access control guards
        (transport.weights_publishers); `**` matches no chunk too."""
        return f"{cls._ROOT}/*/{cls._WEIGHTS}/**"

    # `replay/**/`: the one server's keys and every shard's (`**` matches no chunk too)
    @classmethod
    def priorities_of_every_run(cls) -> str:
        """`priorities` of any run and shard (guarded by transport.weights_publishers)."""
        return f"{cls._ROOT}/*/replay/**/priorities"

    @classmethod
    def transitions_of_every_run(cls, actor: str = "*") -> str:
        """`transitions(actor)` of any run and shard (guarded by transport.actor_publishers)."""
        return f"{cls._ROOT}/*/replay/**/insert/{actor}"

    def transitions(self, actor: str = "*") -> str:
        return f"{self._replay}/insert/{actor}"

    def acks(self, actor: str = "*") -> str:
        return f"{self._replay}/ack/{actor}"

    @property
    def watermark(self) -> str:
        return f"{self._replay}/watermark"

    @property
    def sample(self) -> str:
        return f"{self._replay}/sample"

    @property
    def priorities(self) -> str:
        return f"{self._replay}/priorities"

    @property
    def depth(self) -> str:
        return self.depth_of(0)

    @staticmethod
    def depth_service(server: int) -> str:
        """Depth server `server`'s name (its stats key, its Ray actor): `depth`, then `depth-1`, `depth-2`..."""
        return "depth" if server == 0 else f"depth-{server}"

    def depth_of(self, server: int) -> str:
        """Depth server `server`'s queryable (depth.servers); server 0 keeps the one-server key."""
        return f"{self.prefix}/{self.depth_service(server)}/infer"

    @property
    def weights(self) -> str:
        return f"{self.prefix}/{self._WEIGHTS}"

    @property
    def weights_average(self) -> str:
        """The moving average of the policy's weights (learner.policy_ema_decay), which the evaluator drives."""
        return f"{self.prefix}/{self._WEIGHTS}/average"

    def stats(self, service: str = "*") -> str:
        return f"{self.prefix}/stats/{service}"
