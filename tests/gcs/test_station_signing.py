"""The station's signing as the vehicle judges it: every connection and every repeat signed,
two stations on one stream both accepted (no stack: a UDP socket plays the bridge)."""

from __future__ import annotations

from gcs.station import Station
from protocols.link import open_link
from protocols.mavlink import dialect
from protocols.signing import UplinkVerifier, Verdict

d = dialect()
KEY = bytes(range(32))


def test_two_stations_on_one_stream_and_every_command_repeat_pass_the_vehicle_window(monkeypatch):
    """``sailplane up``'s station and a ``sailplane run --connect`` one are both system 255,
    component 190, link id 0: the vehicle must accept both, interleaved, and each repeat of a
    command (re-signed, new timestamp), never taking a genuine frame for a replay. The wall
    clock ticks (10 µs) once a frame: two processes' frames further apart than that (a tight
    loop in one process sends two inside one tick, and the second is rightly a replay)."""
    import itertools

    from protocols import signing

    ticks = itertools.count(signing._wall_timestamp())
    monkeypatch.setattr(signing, "_wall_timestamp", lambda: next(ticks))
    bridge = open_link("udp:127.0.0.1:0", listen=True, source_system=1, source_component=1)
    first, second = (Station("tcp/127.0.0.1:9", signing_key=KEY) for _ in range(2))
    try:
        first._signing.timestamp -= 5_000_000  # started 50 s earlier, little sent since
        for s in (first, second):
            s.use_bridge_port(int(bridge.local_port or 0))
        hb = d.MAVLink_heartbeat_message(d.MAV_TYPE_GCS, d.MAV_AUTOPILOT_INVALID, 0, 0, d.MAV_STATE_ACTIVE, 3)
        n = 200  # more than the window (64): a lagging stream would fall out of it
        for i in range(n):
            assert (first if i % 2 else second)._send(hb)
        rec = second.send_command("MAV_CMD_SAILPLANE_SET_MODE", [2])
        for _ in range(3):
            second.resend(rec)
        frames = []
        while len(frames) < n + 4:
            got = bridge.recv(2.0)
            assert got, f"only {len(frames)} of {n + 4} frames arrived"
            frames += [m.get_msgbuf() for m in got]
        verifier = UplinkVerifier(KEY)
        assert [verifier.check(f) for f in frames] == [Verdict.OK] * (n + 4)
        assert len({bytes(f[-12:-6]) for f in frames[-4:]}) == 4  # each repeat has its own timestamp
    finally:
        first.close()
        second.close()
        bridge.close()
