"""A service's health on Zenoh: its stats queryable, and the question `sesa health NAME` asks it.

Healthy means the service answers through the router, not only that its /metrics page is up: a
service serves /metrics before its Zenoh endpoints exist, and keeps serving it when cut off from the
router. Each service declares `Keys.stats(name)` last, once everything it serves is declared
(names: `replay`, `depth`, `learner`, `actor-<i>`, `evaluator`, `router`).
"""

from __future__ import annotations

import logging
from typing import Callable

import zenoh

from common.config import TransportConfig
from common.transport import Keys, close_session, open_session, request
from common.wire import STATS, WireError, decode, encode

log = logging.getLogger("sesa.health")


def declare_stats(session: zenoh.Session, keys: Keys, name: str, stats: Callable[[], dict]) -> zenoh.Queryable:
    """Answer `Keys.stats(name)` with the numbers of `stats()` (other values, e.g. names, are left out).
    Keep the returned queryable referenced; undeclare it before closing the session."""

    def on_query(query) -> None:
        values = {k: v for k, v in stats().items() if isinstance(v, (int, float))}
        query.reply(query.key_expr, encode(STATS, {"service": name, "values": values}))

    return session.declare_queryable(keys.stats(name), on_query)


def ask_stats(transport: TransportConfig, keys: Keys, name: str, timeout_s: float) -> dict | None:
    """The stats of service `name` through the router of `transport`, or None when it did not answer
    within `timeout_s` (router unreachable, service not up yet or cut off, or an unreadable answer)."""
    try:
        session = open_session(transport)
    except zenoh.ZError as e:  # a client session that reaches no router fails to open
        log.info("no router at %s: %s", transport.connect, e)
        return None
    try:
        raw = request(session, keys.stats(name), None, timeout_s)
        if raw is None:
            return None
        try:
            return decode(STATS, raw)["values"]
        except WireError as e:
            log.info("%s answered with an unreadable message: %s", name, e)
            return None
    finally:
        close_session(session)
