"""MAVLink links over TCP, UDP and a pty serial pair; bad input handling."""

import os
import time

import pytest

from protocols.link import open_link, parse_address
from protocols.mavlink import FrameParser, dialect, new_mav

SIM, FSW = (1, 200), (1, 1)


def heartbeat(custom_mode=0):
    d = dialect()
    return d.MAVLink_heartbeat_message(d.MAV_TYPE_FIXED_WING, d.MAV_AUTOPILOT_GENERIC, 0, custom_mode, d.MAV_STATE_ACTIVE, 3)


def frame(custom_mode, mav=None):
    return bytes(heartbeat(custom_mode).pack(mav or new_mav(*SIM)))


def corrupted(custom_mode):
    b = bytearray(frame(custom_mode))
    b[12] ^= 0x5A  # a payload byte: the CRC no longer matches
    return bytes(b)


def recv_n(link, n, timeout_s=5.0):
    """Collect at least n messages (or whatever came before the deadline)."""
    out, deadline = [], time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < deadline:
        out += link.recv(0.1)
    return out


def modes(msgs):
    return [m.custom_mode for m in msgs if m.get_type() == "HEARTBEAT"]


@pytest.fixture
def tcp_pair():
    server = open_link("tcp:127.0.0.1:0", listen=True, source_system=SIM[0], source_component=SIM[1])
    client = open_link(f"tcp:127.0.0.1:{server.local_port}", listen=False, source_system=FSW[0], source_component=FSW[1])
    yield server, client
    client.close()
    server.close()


@pytest.fixture
def udp_pair():
    server = open_link("udp:127.0.0.1:0", listen=True, source_system=SIM[0], source_component=SIM[1])
    client = open_link(f"udp:127.0.0.1:{server.local_port}", listen=False, source_system=FSW[0], source_component=FSW[1])
    yield server, client
    client.close()
    server.close()


@pytest.mark.parametrize("pair", ["tcp_pair", "udp_pair"])
def test_frames_both_ways(pair, request):
    server, client = request.getfixturevalue(pair)
    assert server.local_port and client.local_port
    for i in range(3):
        client.send(heartbeat(i))
    got = recv_n(server, 3)
    assert modes(got) == [0, 1, 2]
    assert [m.get_srcComponent() for m in got] == [FSW[1]] * 3
    assert [m.get_seq() for m in got] == [0, 1, 2]
    server.mav.heartbeat_send(0, 0, 0, 77, 0)  # generated *_send methods write to the link
    server.send(heartbeat(78))
    got = recv_n(client, 2)
    assert modes(got) == [77, 78]
    assert got[0].get_srcComponent() == SIM[1]
    assert server.stats.tx_frames == 2 and server.stats.rx_frames == 3 and client.stats.rx_frames == 2
    assert server.stats.rx_bad == 0 and server.connected() and client.connected()


def test_serial_pty_both_ways():
    master, slave = os.openpty()
    path = os.ttyname(slave)
    link = open_link(f"serial:{path}:115200", listen=False, source_system=FSW[0], source_component=FSW[1])
    try:
        os.write(master, frame(5) + frame(6))
        assert modes(recv_n(link, 2)) == [5, 6]
        link.send(heartbeat(9))
        parser, got, deadline = FrameParser(new_mav(*SIM)), [], time.monotonic() + 5
        os.set_blocking(master, False)
        while not got and time.monotonic() < deadline:
            try:
                got += parser.feed(os.read(master, 4096))
            except BlockingIOError:
                time.sleep(0.01)
        assert modes(got) == [9]
        assert link.local_port is None and link.connected()
        os.close(master)
        master = None
        assert link.recv(1.0) == []  # the other side went away: no busy loop, no exception
        assert not link.connected() and link.stats.disconnects == 1
        link.send(heartbeat(10))
        assert link.stats.tx_dropped > 0
    finally:
        link.close()
        if master is not None:
            os.close(master)
        os.close(slave)


GARBAGE = [
    b"\x00\x01hello garbage\xff",
    b"\xfd\xfa\x00",  # a v2 start marker claiming a 250-byte payload
    b"\xfe\x20\x01\x02",  # a v1 start marker
    b"\xfd\x09\x07",  # v2 marker with invalid incompat flags
]


@pytest.mark.parametrize("garbage", GARBAGE)
@pytest.mark.parametrize("chunk", [None, 1, 7])
def test_parser_keeps_good_frames_around_bad_bytes(garbage, chunk):
    stream = frame(1) + garbage + frame(2) + corrupted(3) + frame(4) + garbage + frame(5)
    parser = FrameParser(new_mav(*FSW))
    out = []
    if chunk is None:
        out += parser.feed(stream)
    else:
        for i in range(0, len(stream), chunk):
            out += parser.feed(stream[i : i + chunk])
    assert modes(out) == [1, 2, 4, 5]
    assert parser.bad == 3, "garbage, CRC error, garbage"
    assert parser.frames == 4


# A plausible header (COMMAND_LONG, 33-byte payload) whose body never comes.
FALSE_START = bytes([0xFD, 33, 0, 0, 9, 1, 1, 76, 0, 0])


def test_parser_stalled_partial_frame_is_resynced():
    parser = FrameParser(new_mav(*FSW))
    assert modes(parser.feed(frame(1) + FALSE_START + frame(2))) == [1]  # in sync: waits for the body
    assert modes(parser.resync()) == [2]
    assert parser.bad == 1


def test_parser_out_of_sync_drops_false_start_without_waiting():
    parser = FrameParser(new_mav(*FSW))
    assert modes(parser.feed(b"junk" + FALSE_START + frame(2))) == [2]
    assert parser.bad == 1 and parser.pending == 0


def test_tcp_counts_garbage_and_crc_errors(tcp_pair):
    server, client = tcp_pair
    client.send_bytes(frame(1) + b"junk\x00\x01" + frame(2) + corrupted(3) + frame(4))
    assert modes(recv_n(server, 3)) == [1, 2, 4]
    assert server.stats.rx_bad == 2
    assert server.stats.rx_frames == 3


def test_tcp_quiet_after_false_start_marker_still_delivers(tcp_pair):
    server, client = tcp_pair
    client.send_bytes(frame(1) + FALSE_START + frame(2))  # then silence
    assert modes(recv_n(server, 2, timeout_s=3.0)) == [1, 2]
    assert server.stats.rx_bad == 1


def test_udp_truncated_datagram_counted(udp_pair):
    server, client = udp_pair
    client.send_bytes(frame(1)[:-3])
    client.send_bytes(frame(2))
    assert modes(recv_n(server, 1)) == [2]
    assert server.stats.rx_bad == 1


def test_tcp_server_survives_client_disconnect():
    server = open_link("tcp:127.0.0.1:0", listen=True, source_system=SIM[0], source_component=SIM[1])
    try:
        server.send(heartbeat(0))  # nobody connected: dropped, counted, no exception
        assert server.stats.tx_dropped > 0 and not server.connected()
        address = f"tcp:127.0.0.1:{server.local_port}"
        for n in (1, 2):
            client = open_link(address, listen=False, source_system=FSW[0], source_component=n)
            client.send(heartbeat(n))
            got = recv_n(server, 1)
            assert modes(got) == [n] and got[0].get_srcComponent() == n
            server.send(heartbeat(10 + n))
            assert modes(recv_n(client, 1)) == [10 + n]
            client.close()
            deadline = time.monotonic() + 5
            while server.stats.disconnects < n and time.monotonic() < deadline:
                server.recv(0.05)
            assert server.stats.disconnects == n and not server.connected()
        assert server.stats.connects == 2
    finally:
        server.close()


def test_tcp_client_sees_server_go_away(tcp_pair):
    server, client = tcp_pair
    client.send(heartbeat(1))
    assert recv_n(server, 1)
    server.close()
    deadline = time.monotonic() + 5
    while client.connected() and time.monotonic() < deadline:
        client.recv(0.05)
    assert not client.connected() and client.stats.disconnects == 1
    assert client.recv(None) == []
    client.send(heartbeat(2))
    assert client.stats.tx_dropped > 0


def test_tcp_connect_timeout():
    probe = open_link("tcp:127.0.0.1:0", listen=True, source_system=1, source_component=1)
    port = probe.local_port
    probe.close()  # nothing listens on port now
    t0 = time.monotonic()
    with pytest.raises(ConnectionError, match=f"tcp:127.0.0.1:{port}"):
        open_link(f"tcp:127.0.0.1:{port}", listen=False, source_system=1, source_component=1, connect_timeout_s=0.3)
    assert time.monotonic() - t0 < 3.0


def test_fileno_is_pollable(tcp_pair):
    import select

    server, client = tcp_pair
    assert select.select([server.fileno()], [], [], 5)[0] == [server.fileno()]  # the pending accept
    assert server.recv(0.1) == [] and server.connected()
    assert select.select([server.fileno()], [], [], 0)[0] == []
    client.send(heartbeat(3))
    assert select.select([server.fileno()], [], [], 5)[0] == [server.fileno()]
    assert modes(server.recv(1.0)) == [3]


def test_recv_timeout_returns_empty(udp_pair):
    server, _ = udp_pair
    t0 = time.monotonic()
    assert server.recv(0.1) == []
    assert 0.09 <= time.monotonic() - t0 < 1.0
    assert server.recv(0) == []


def test_lockstep_round_trips_keep_step_and_order(tcp_pair):
    """HIL_SENSOR -> HIL_ACTUATOR_CONTROLS, one frame each way per step (the rate is
    ``sailplane bench plant``'s ``transport`` figure)."""
    server, client = tcp_pair
    d = dialect()
    steps = 1000
    for k in range(steps):
        server.send(d.MAVLink_hil_sensor_message(k, 0, 0, -3.7, 0, 0, 0, 0, 0, 0, 6.1, 0, 0, 210.0, 0x1FFF))
        (sensor,) = client.recv(1.0)
        assert sensor.time_usec == k
        client.send(d.MAVLink_hil_actuator_controls_message(sensor.time_usec, [0.0] * 16, 128, 1))
        (act,) = server.recv(1.0)
        assert act.time_usec == k
    assert server.stats.rx_bad == client.stats.rx_bad == 0


@pytest.mark.parametrize(
    "address",
    ["tcp:127.0.0.1", "tcp:127.0.0.1:99999", "ftp:127.0.0.1:5", "udp::5", "serial:/dev/ttyS0:12345", "serial:dev/ttyS0:115200", "tcp:127.0.0.1:45:6"],
)
def test_malformed_address(address):
    with pytest.raises(ValueError, match="bad link address"):
        open_link(address, listen=True, source_system=1, source_component=1)


def test_parse_address_forms():
    assert parse_address("tcp:[::1]:4560").host == "::1"
    assert parse_address("serial:/dev/ttyUSB0:921600").baud == 921600
    assert parse_address("udp:127.0.0.1:14550").port == 14550


@pytest.mark.parametrize("seed", range(5))
def test_parser_fuzz_never_loses_good_frames(seed):
    import random

    rng = random.Random(seed)
    d = dialect()
    mav = new_mav(*SIM)
    stream, sent = bytearray(), []
    for k in range(300):
        if rng.random() < 0.4:
            junk = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 40)))
            if rng.random() < 0.3:
                junk = bytes([rng.choice([0xFD, 0xFE])]) + junk  # false start markers
            stream += junk
        if rng.random() < 0.2:
            stream += corrupted(1000 + k)
        msg = heartbeat(k) if rng.random() < 0.5 else d.MAVLink_soaring_status_message(k, 4, 1.0, 2.0, 0.1, 0.01, k, 0.5, 3.0, 4.0)
        stream += msg.pack(mav)
        sent.append(k)
    parser, out, i = FrameParser(new_mav(*FSW)), [], 0
    while i < len(stream):
        step = rng.randrange(1, 300)
        out += parser.feed(bytes(stream[i : i + step]))
        i += step
    out += parser.resync()
    got = [m.custom_mode if m.get_type() == "HEARTBEAT" else getattr(m, "time_usec", m.get_type()) for m in out]
    assert got == sent


def test_ids_outside_the_dialect_are_rejected():
    from pymavlink.dialects.v20 import ardupilotmega as apm

    foreign = apm.MAVLink_meminfo_message(100, 200).pack(apm.MAVLink(None, 1, 1))  # id 152, ArduPilot only
    parser = FrameParser(new_mav(*FSW))
    assert modes(parser.feed(frame(1) + foreign + frame(2))) == [1, 2]
    assert parser.bad == 1 and parser.bad_bytes == len(foreign)


@pytest.mark.parametrize("pair", ["tcp_pair", "udp_pair"])
def test_a_frame_lost_on_the_line_is_counted_as_a_gap(pair, request):
    """The receiver counts gaps in the sender's seq: 10 frames packed, the 4th never sent."""
    from protocols.framing import pack

    server, client = request.getfixturevalue(pair)
    frames = [pack(client.mav, heartbeat(k)) for k in range(10)]
    assert [f[4] for f in frames] == list(range(10))
    for k, f in enumerate(frames):
        if k != 3:
            client.send_bytes(f)
    client.send_bytes(frames[9])  # a duplicate (a transport retry), not a gap
    got = recv_n(server, 10)
    assert modes(got) == [0, 1, 2, 4, 5, 6, 7, 8, 9, 9]
    st = server.stats
    assert (st.rx_seq_gaps, st.rx_seq_lost, st.rx_seq_duplicates) == (1, 1, 1)


def test_link_send_advances_seq_mod_256(tcp_pair):
    server, client = tcp_pair
    client.mav.seq = 250
    for k in range(10):
        client.send(heartbeat(k))
    got = recv_n(server, 10)
    assert [m.get_seq() for m in got] == [250, 251, 252, 253, 254, 255, 0, 1, 2, 3]
    assert server.stats.rx_seq_gaps == 0


def test_a_new_tcp_client_takes_over_from_an_idle_one():
    """The newest connection wins: a client that connects and never sends cannot block the next."""
    import socket

    server = open_link("tcp:127.0.0.1:0", listen=True, source_system=SIM[0], source_component=SIM[1])
    idle = socket.create_connection(("127.0.0.1", server.local_port))
    try:
        deadline = time.monotonic() + 5
        while server.stats.connects < 1 and time.monotonic() < deadline:
            server.recv(0.05)
        assert server.stats.connects == 1 and server.connected()
        client = open_link(f"tcp:127.0.0.1:{server.local_port}", listen=False,
                           source_system=FSW[0], source_component=FSW[1])
        try:
            client.send(heartbeat(7))
            assert modes(recv_n(server, 1)) == [7]
            server.send(heartbeat(8))
            assert modes(recv_n(client, 1)) == [8]
            assert (server.stats.connects, server.stats.takeovers, server.stats.disconnects) == (2, 1, 1)
            idle.settimeout(5.0)
            assert idle.recv(100) == b""  # the idle client's connection was closed
        finally:
            client.close()
    finally:
        idle.close()
        server.close()


def _feed_datagram_reference(parser, data: bytes) -> list:
    """feed_datagram as it was before its one-good-frame shortcut: the general path."""
    parser._buf.clear()
    parser._synced = True
    parser._in_bad = False
    out = parser.feed(data, True)
    if parser._buf:
        parser._reject(len(parser._buf))
        parser._buf.clear()
    return out


def test_a_raw_datagram_gives_the_same_frames_and_counts_with_the_one_frame_shortcut():
    import random

    mav = new_mav(1, 1)
    good = [bytes(mav.attitude_encode(i, 0.1, -0.2, 0.3, 0.01, 0.02, 0.03).pack(mav)) for i in range(3)]
    rng = random.Random(7)
    cases = [good[0], good[0] + good[1], good[0][:-1], b"", b"\xfd", good[0] + b"\x00"]
    for _ in range(300):
        d = bytearray(rng.choice(good))
        d[rng.randrange(len(d))] ^= 1 << rng.randrange(8)  # one bit error, header or payload or CRC
        cases.append(bytes(d))
    fast, ref = FrameParser(new_mav(1, 1)), FrameParser(new_mav(1, 1))
    for d in cases:
        assert fast.feed_datagram(d, raw=True) == _feed_datagram_reference(ref, d)
        assert (fast.frames, fast.bad, fast.bad_bytes) == (ref.frames, ref.bad, ref.bad_bytes)
