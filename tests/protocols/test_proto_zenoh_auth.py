"""Zenoh ground-network authentication: credentials files and real sessions that refuse peers.

The plant's side (the listener) requires credentials; an authorised ground peer exchanges
``radio/down`` and ``radio/up`` with it; a peer without credentials, one with a wrong
password and one with an unknown user receive none of the telemetry and deliver none of
their uplink. Synchronisation is by markers: the test waits until the authorised peer's
last uplink sample and the listener's last telemetry sample have arrived (per-session
order is kept by Zenoh's reliable channel), then counts what everyone else got.
"""

import os
import threading
import time

import pytest
import zenoh

from protocols.zenoh_net import (Credentials, CredentialsError, Keys, close_quietly, create_credentials,
                                 free_tcp_endpoint, load_credentials, session_config)

WALL_GUARD_S = 20.0  # an I/O guard only: every wait below ends on an event
N_SAMPLES = 20


def _write(path, text, mode=0o600):
    path.write_text(text)
    os.chmod(path, mode)
    return path


class _Collector:
    """Payloads received by one subscriber; ``wait_for(payload)`` blocks until one arrives."""

    def __init__(self) -> None:
        self.payloads: list[bytes] = []
        self._cond = threading.Condition()

    def __call__(self, sample) -> None:
        with self._cond:
            self.payloads.append(sample.payload.to_bytes())
            self._cond.notify_all()

    def wait_for(self, predicate, timeout_s: float) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: predicate(self.payloads), timeout_s)


def _until_delivered(publish, collector: _Collector, marker: bytes) -> None:
    """Publish ``marker`` until ``collector`` has it: plain pub/sub drops samples until the
    subscriber's declaration has reached the publisher, so the first ones may be lost."""
    deadline = time.monotonic() + WALL_GUARD_S
    while time.monotonic() < deadline:
        publish(marker)
        if collector.wait_for(lambda p: marker in p, 0.05):
            return
    raise AssertionError(f"{marker!r} never arrived within {WALL_GUARD_S} s")


def test_peers_without_valid_credentials_get_no_telemetry_and_deliver_no_uplink(tmp_path):
    keys = Keys("auth1")
    plant_creds = load_credentials(_write(tmp_path / "plant", "ground:s3cret-Pa55\nops:another-one\n"))
    ground_creds = load_credentials(_write(tmp_path / "ground", "ops:another-one\n"))  # its own line, accepted
    wrong = load_credentials(_write(tmp_path / "wrong", "ground:not-the-password\n"))
    unknown = load_credentials(_write(tmp_path / "unknown", "mallory:s3cret-Pa55\n"))
    endpoint = free_tcp_endpoint()
    sessions: list = []
    try:
        plant = zenoh.open(session_config(listen=[endpoint], credentials=plant_creds))
        sessions.append(plant)
        uplink = _Collector()  # what the plant's side received on radio/up
        plant.declare_subscriber(keys.radio_up, uplink)
        down_pub = plant.declare_publisher(keys.radio_down)

        outsiders = {}
        for name, creds in (("none", None), ("wrong", wrong), ("unknown", unknown)):
            # zenoh.open makes its first connection attempt before it returns: refused here
            s = zenoh.open(session_config(connect=[endpoint], credentials=creds))
            sessions.append(s)
            got = _Collector()
            s.declare_subscriber(keys.radio_down, got)
            outsiders[name] = (s, got, s.declare_publisher(keys.radio_up))

        ground = zenoh.open(session_config(connect=[endpoint], credentials=ground_creds))
        sessions.append(ground)
        telemetry = _Collector()
        ground.declare_subscriber(keys.radio_down, telemetry)
        up_pub = ground.declare_publisher(keys.radio_up)
        _until_delivered(up_pub.put, uplink, b"ground-hello")  # both ways routed
        _until_delivered(down_pub.put, telemetry, b"tlm-hello")

        # The counted phase: every one publishes after the authorised peer is known to be served.
        for i in range(N_SAMPLES):
            down_pub.put(b"tlm-%d" % i)
            up_pub.put(b"ground-%d" % i)
            for name, (_s, _got, pub) in outsiders.items():
                pub.put(b"%s-%d" % (name.encode(), i))
        for name, (_s, _got, pub) in outsiders.items():
            pub.put(name.encode() + b"-end")
        down_pub.put(b"tlm-end")
        up_pub.put(b"ground-end")
        assert telemetry.wait_for(lambda p: b"tlm-end" in p, WALL_GUARD_S)
        assert uplink.wait_for(lambda p: b"ground-end" in p, WALL_GUARD_S)

        # the authorised peer got every sample of the counted phase, in order, and so did the plant
        assert [p for p in telemetry.payloads if p.startswith(b"tlm-") and p != b"tlm-hello"] == \
            [b"tlm-%d" % i for i in range(N_SAMPLES)] + [b"tlm-end"]
        assert [p for p in uplink.payloads if p.startswith(b"ground-") and p != b"ground-hello"] == \
            [b"ground-%d" % i for i in range(N_SAMPLES)] + [b"ground-end"]
        # nothing reached the outsiders, nothing of theirs reached the plant
        for name, (s, got, _pub) in outsiders.items():
            assert got.payloads == [], name
            assert list(s.info.peers_zid()) == [], name
        assert all(p.startswith(b"ground-") for p in uplink.payloads), uplink.payloads
        assert [str(z) for z in plant.info.peers_zid()] == [str(ground.info.zid())]
    finally:
        close_quietly(*reversed(sessions))


def test_listener_without_credentials_is_unchanged(tmp_path):
    """No credentials file: any loopback peer is served, as before (the control of the test above)."""
    keys = Keys("auth2")
    endpoint = free_tcp_endpoint()
    plant = ground = None
    try:
        plant = zenoh.open(session_config(listen=[endpoint]))
        uplink = _Collector()
        plant.declare_subscriber(keys.radio_up, uplink)
        ground = zenoh.open(session_config(connect=[endpoint]))
        _until_delivered(lambda m: ground.put(keys.radio_up, m), uplink, b"hello")
    finally:
        close_quietly(ground, plant)


def test_config_carries_the_credentials(tmp_path):
    creds = load_credentials(_write(tmp_path / "c", "ground:pw1\n"))
    cfg = session_config(listen=[free_tcp_endpoint()], credentials=creds)
    assert cfg.get_json("transport/auth/usrpwd/user") == '"ground"'
    assert cfg.get_json("transport/auth/usrpwd/password") == '"pw1"'
    assert cfg.get_json("transport/auth/usrpwd/dictionary_file") == f'"{tmp_path / "c"}"'
    assert cfg.get_json("scouting/multicast/enabled") == "false"  # still loopback, no scouting
    plain = session_config(listen=[free_tcp_endpoint()])
    assert plain.get_json("transport/auth/usrpwd/dictionary_file") == "null"
    with pytest.raises(ValueError, match="Credentials"):
        session_config(credentials=str(tmp_path / "c"))  # a path is not loaded credentials


def test_load_credentials(tmp_path):
    c = load_credentials(_write(tmp_path / "c", "\nground:a.b~c+d/e=f-g_h\nops:x\n"))
    assert (c.user, c.password, c.users) == ("ground", "a.b~c+d/e=f-g_h", ("ground", "ops"))
    assert os.path.isabs(c.path)
    assert "a.b~c" not in repr(c)  # the password stays out of logs


@pytest.mark.parametrize("text, match", [
    ("", "no USER:PASSWORD"),
    ("\n\n", "no USER:PASSWORD"),
    ("# a comment\nground:pw\n", "line 1"),
    ("ground\n", "line 1"),
    ("ground:\n", "line 1"),
    (":pw\n", "line 1"),
    ("ground:pw\nops:p w\n", "line 2"),
    ("ground:p:w\n", "line 1"),
    ("ground:pw\r\n", "line 1"),
    ("ground:pw\nground:other\n", "listed twice"),
])
def test_bad_credentials_files(tmp_path, text, match):
    with pytest.raises(CredentialsError, match=match):
        load_credentials(_write(tmp_path / "c", text))


def test_credentials_file_must_be_private(tmp_path):
    path = _write(tmp_path / "c", "ground:pw\n", mode=0o644)
    with pytest.raises(CredentialsError, match="chmod 600"):
        load_credentials(path)
    with pytest.raises(CredentialsError, match="No such file"):
        load_credentials(tmp_path / "missing")


def test_create_credentials(tmp_path):
    path = tmp_path / "new" / "zenoh-credentials"
    c = create_credentials(path)
    assert isinstance(c, Credentials) and c.user == "ground" and len(c.password) >= 40
    assert os.stat(path).st_mode & 0o777 == 0o600
    assert os.stat(path.parent).st_mode & 0o777 == 0o700
    assert load_credentials(path) == c
    with pytest.raises(CredentialsError, match="already exists"):
        create_credentials(path)
    assert create_credentials(tmp_path / "other").password != c.password
    with pytest.raises(CredentialsError, match="user name"):
        create_credentials(tmp_path / "x", user="bad:user")
