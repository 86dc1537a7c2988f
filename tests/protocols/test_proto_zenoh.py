"""Zenoh configuration, key expressions and payload formats."""

import time

import pytest
import zenoh

from protocols.mavlink import dialect, new_mav
from protocols.zenoh_net import (
    DEFAULT_ZENOH_ENDPOINT,
    Keys,
    check_endpoint,
    decode_clock,
    decode_truth,
    encode_clock,
    encode_truth,
    free_tcp_endpoint,
    session_config,
)


def truth_msg(t_us=1_000_000):
    d = dialect()
    return d.MAVLink_hil_state_quaternion_message(t_us, [1.0, 0.0, 0.0, 0.0], 0.1, 0.2, 0.3, -47_000_000, 1_375_000_000, 500_000, 2000, 100, -50, 1000, 2000, 10, 0, -3711)


def test_two_loopback_sessions_exchange_clock():
    endpoint = free_tcp_endpoint()
    key = Keys("t1").sim_clock
    received = []
    with zenoh.open(session_config(listen=[endpoint])) as plant, zenoh.open(session_config(connect=[endpoint])) as ground:
        ground.declare_subscriber(key, lambda sample: received.append(decode_clock(sample.payload)))
        deadline = time.monotonic() + 10
        while not received and time.monotonic() < deadline:  # plain pub/sub drops until the peers are linked
            plant.put(key, encode_clock(123_456_789))
            time.sleep(0.02)
    assert received and set(received) == {123_456_789}


def test_config_is_peer_loopback_without_scouting():
    ep = free_tcp_endpoint()
    cfg = session_config(listen=[ep], connect=[DEFAULT_ZENOH_ENDPOINT])
    assert cfg.get_json("mode") == '"peer"'
    assert ep in cfg.get_json("listen/endpoints")
    assert DEFAULT_ZENOH_ENDPOINT in cfg.get_json("connect/endpoints")
    assert cfg.get_json("scouting/multicast/enabled") == "false"
    assert cfg.get_json("scouting/gossip/enabled") == "false"
    assert session_config().get_json("listen/endpoints") == "[]"  # never the listen-everywhere default


@pytest.mark.parametrize(
    "endpoint",
    ["tcp/0.0.0.0:7447", "tcp/192.168.1.10:7447", "tcp/[::]:7447", "tcp/example.com:7447", "udp/10.0.0.1:7447", "serial//dev/ttyUSB0", "tcp/127.0.0.1"],
)
@pytest.mark.parametrize("side", ["listen", "connect"])
def test_non_loopback_endpoints_refused(endpoint, side):
    with pytest.raises(ValueError, match="Zenoh endpoint"):
        session_config(**{side: [endpoint]})


@pytest.mark.parametrize("endpoint", ["tcp/127.0.0.1:7447", "tcp/127.0.0.2:1", "tcp/[::1]:7447", "udp/localhost:7447", "tcp/127.0.0.1:7447#iface=lo"])
def test_loopback_endpoints_accepted(endpoint):
    assert check_endpoint(endpoint) == endpoint


def test_bare_string_is_not_a_sequence():
    with pytest.raises(ValueError, match="sequence"):
        session_config(listen="tcp/127.0.0.1:7447")


def test_keys():
    k = Keys("t1")
    assert (k.radio_down, k.radio_up, k.sim_clock, k.sim_truth, k.link_stats) == (
        "sailplane/t1/radio/down",
        "sailplane/t1/radio/up",
        "sailplane/t1/sim/clock",
        "sailplane/t1/sim/truth",
        "sailplane/t1/link/stats",
    )
    assert Keys("mars-sp_2").all == "sailplane/mars-sp_2/**"


@pytest.mark.parametrize("vehicle_id", ["", "T1", "a/b", "a*", "a b", "é", 7])
def test_bad_vehicle_id(vehicle_id):
    with pytest.raises(ValueError, match="vehicle id"):
        Keys(vehicle_id)


@pytest.mark.parametrize("t_us", [0, 1, 2**40 + 3, 2**64 - 1])
def test_clock_roundtrip(t_us):
    payload = encode_clock(t_us)
    assert payload == t_us.to_bytes(8, "little")
    assert decode_clock(payload) == t_us
    assert decode_clock(zenoh.ZBytes(payload)) == t_us


@pytest.mark.parametrize("payload", [b"", b"1234567", b"123456789"])
def test_clock_bad_length(payload):
    with pytest.raises(ValueError, match="8 bytes"):
        decode_clock(payload)


@pytest.mark.parametrize("t_us", [-1, 2**64, 1.5, True])
def test_clock_bad_value(t_us):
    with pytest.raises(ValueError, match="time_usec"):
        encode_clock(t_us)


def test_truth_roundtrip():
    payload = encode_truth(truth_msg(42), new_mav(1, 200))
    msg = decode_truth(payload)
    assert msg.get_type() == "HIL_STATE_QUATERNION" and msg.time_usec == 42 and msg.lat == -47_000_000
    assert decode_truth(zenoh.ZBytes(payload)).time_usec == 42


def _bad_truth_payloads():
    d = dialect()
    mav = new_mav(1, 200)
    good = bytes(truth_msg().pack(mav))
    flipped = bytearray(good)
    flipped[20] ^= 0xFF
    heartbeat = bytes(d.MAVLink_heartbeat_message(1, 0, 0, 0, 0, 3).pack(mav))
    return {
        "empty": b"",
        "garbage": b"not a frame",
        "crc": bytes(flipped),
        "truncated": good[:-1],
        "two frames": good + good,
        "trailing junk": good + b"\x00",
        "wrong message": heartbeat,
    }


@pytest.mark.parametrize("case", ["empty", "garbage", "crc", "truncated", "two frames", "trailing junk", "wrong message"])
def test_truth_decode_errors(case):
    with pytest.raises(ValueError, match="HIL_STATE_QUATERNION"):
        decode_truth(_bad_truth_payloads()[case])


def test_encode_truth_rejects_other_messages():
    d = dialect()
    with pytest.raises(ValueError, match="HIL_STATE_QUATERNION"):
        encode_truth(d.MAVLink_heartbeat_message(1, 0, 0, 0, 0, 3), new_mav(1, 1))


def test_free_tcp_endpoint_is_loopback():
    ep = free_tcp_endpoint()
    assert ep.startswith("tcp/127.0.0.1:") and int(ep.rsplit(":", 1)[1]) > 0
    check_endpoint(ep)
