import pytest

from common.config import TransportConfig
from common.transport import open_session
from common.transport import free_port


@pytest.fixture
def zenoh_router():
    """A Zenoh router on a free loopback port; yields the TransportConfig clients use to reach it."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(TransportConfig(mode="router", listen=[ep]))
    yield TransportConfig(mode="client", connect=[ep])
    router.close()
