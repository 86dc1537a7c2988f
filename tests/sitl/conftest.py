"""Fixtures shared by the plant's tests."""

import pytest

from protocols.link import open_link
from sitl.link_emulator import LinkParams
from sitl.radio import RadioBridge


@pytest.fixture
def bridge():
    """The plant's radio bridge on the interactive profile, on an ephemeral UDP port, no Zenoh."""
    link = open_link("udp:127.0.0.1:0", listen=True, source_system=1, source_component=51)
    b = RadioBridge(LinkParams.defaults("interactive"), link, seed=0)
    yield b
    b.close()
    link.close()
