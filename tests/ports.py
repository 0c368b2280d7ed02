"""Free loopback ports for tests (every test talks only to 127.0.0.1)."""

import socket


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
