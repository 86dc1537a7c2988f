"""Property tests of every parser on the ports: random bytes, truncations, bit flips, frames
with NaN/inf/out-of-range fields. Nothing raises what its contract does not say, the valid
frames are exactly the ones accepted, and every rejected byte is counted.

Bounded and deterministic (``derandomize=True``): CI sees the same examples every run.
"""

from __future__ import annotations

import dataclasses
import json
import math
import random

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocols import ground_sync, zenoh_net
from protocols.framing import frame_length, split_frames
from protocols.fuzz import ACCEPTED_KINDS, KINDS, REJECTED_KINDS, FrameFuzzer, float_fields, message_frame
from protocols.mavlink import FrameChecker, FrameParser, dialect, new_mav
from protocols.signing import KEY_BYTES, UplinkVerifier, sign_outgoing, signature_ok

SETTINGS = settings(max_examples=100, derandomize=True, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])

#: the messages each port receives (HIL, radio both ways, the bridge's uplink)
PORT_MESSAGES = ("HIL_ACTUATOR_CONTROLS", "HIL_SENSOR", "HIL_GPS", "HEARTBEAT", "ATTITUDE", "COMMAND_LONG",
                 "COMMAND_ACK", "PARAM_SET", "MISSION_ITEM_INT", "STATUSTEXT", "SYS_STATUS")


def _frames(seed: int, n: int, flavour: str = "valid") -> list[bytes]:
    fz = FrameFuzzer(PORT_MESSAGES, seed=seed)
    return [fz.frame(flavour) for _ in range(n)]


def _parser() -> FrameParser:
    return FrameParser(new_mav(0, 0))


@SETTINGS
@given(st.binary(max_size=600), st.integers(1, 64))
def test_random_bytes_in_a_stream_never_raise_and_every_byte_is_accounted(data, chunk):
    p = _parser()
    got = []
    for i in range(0, len(data), chunk):
        got += p.feed(data[i:i + chunk])
    got += p.resync()
    accepted = sum(len(m.get_msgbuf()) for m in got)
    assert accepted + p.bad_bytes + p.pending == len(data)
    assert (p.bad > 0) == (p.bad_bytes > 0)


@SETTINGS
@given(st.binary(min_size=1, max_size=600))
def test_a_random_datagram_is_rejected_and_counted(data):
    p = _parser()
    msgs = p.feed_datagram(data)
    assert sum(len(m.get_msgbuf()) for m in msgs) + p.bad_bytes == len(data)
    assert p.pending == 0
    if not msgs:
        assert p.bad == 1


@SETTINGS
@given(st.integers(0, 2**32), st.lists(st.tuples(st.booleans(), st.binary(max_size=40)), min_size=1, max_size=12),
       st.integers(1, 97))
def test_valid_frames_among_garbage_are_exactly_the_frames_accepted(seed, layout, chunk):
    """Garbage (with start-of-frame bytes in it) between valid frames, fed in arbitrary chunks."""
    frames = _frames(seed, len(layout))
    stream, garbage = bytearray(), 0
    for frame, (has_garbage, junk) in zip(frames, layout):
        if has_garbage:
            stream += junk
            garbage += len(junk)
        stream += frame
    p = _parser()
    got = []
    for i in range(0, len(stream), chunk):
        got += p.feed(bytes(stream[i:i + chunk]))
    got += p.resync()
    assert [bytes(m.get_msgbuf()) for m in got] == frames
    assert p.bad_bytes + p.pending == garbage
    assert p.frames == len(frames)


@SETTINGS
@given(st.integers(0, 2**32), st.data())
def test_a_truncated_frame_is_rejected_and_counted(seed, data):
    frame = _frames(seed, 1)[0]
    cut = data.draw(st.integers(1, len(frame) - 1))
    p = _parser()
    assert p.feed_datagram(frame[:cut]) == []
    assert (p.bad, p.bad_bytes) == (1, cut)
    # in a stream it waits (in sync) or is rejected once a good frame follows (out of sync)
    q = _parser()
    assert q.feed(frame[:cut]) == []
    after = _frames(seed + 1, 1)[0]
    got = q.feed(after) + q.resync()
    assert [bytes(m.get_msgbuf()) for m in got] == [after]
    assert q.bad_bytes == cut


@SETTINGS
@given(st.integers(0, 2**32), st.lists(st.integers(0, 10**6), min_size=1, max_size=4, unique=True))
def test_bit_flips_never_pass_as_the_original_frame(seed, bits):
    frame = bytearray(_frames(seed, 1)[0])
    flipped = bytes(frame)
    for b in bits:
        b %= len(frame) * 8
        frame[b >> 3] ^= 1 << (b & 7)
    p = _parser()
    msgs = p.feed_datagram(bytes(frame))
    if bytes(frame) != flipped:  # two flips of one bit cancel
        assert all(bytes(m.get_msgbuf()) != flipped for m in msgs)
    assert sum(len(m.get_msgbuf()) for m in msgs) + p.bad_bytes == len(frame)


@SETTINGS
@given(st.integers(0, 2**32), st.sampled_from(ACCEPTED_KINDS))
def test_frames_with_nonfinite_or_extreme_fields_decode_as_sent(seed, flavour):
    """The parser's job is the frame, not the values: NaN and inf come through as NaN and inf
    (each receiver checks its fields; tests/sitl/test_hil.py and the bench count that)."""
    frame = _frames(seed, 1, flavour)[0]
    msgs = _parser().feed_datagram(frame)
    assert [bytes(m.get_msgbuf()) for m in msgs] == [frame]
    floats = float_fields(msgs[0])
    if flavour == "nonfinite" and floats:
        assert not any(math.isfinite(v) for v in floats)


def test_the_fuzzer_makes_every_kind_and_is_deterministic():
    a = [FrameFuzzer(PORT_MESSAGES, seed=7).next() for _ in range(1)]
    fa, fb = FrameFuzzer(PORT_MESSAGES, seed=7), FrameFuzzer(PORT_MESSAGES, seed=7)
    xs, ys = [fa.next() for _ in range(600)], [fb.next() for _ in range(600)]
    assert xs == ys and a[0] == xs[0]
    assert {k for k, _ in xs} == set(KINDS)
    p = _parser()
    for kind, data in xs:
        bad0 = p.bad
        msgs = p.feed_datagram(data)
        if kind in ACCEPTED_KINDS:
            assert len(msgs) == 1 and p.bad == bad0, kind
        else:
            assert kind in REJECTED_KINDS and not msgs and p.bad == bad0 + 1, kind


@SETTINGS
@given(st.integers(0, 2**32), st.integers(1, 40))
def test_raw_mode_and_the_frame_checker_agree_with_decoding(seed, n):
    """The plant's radio socket (raw frames) and the bridge's downlink check (FrameChecker)
    accept exactly what the decoding parser accepts, datagram by datagram."""
    fz = FrameFuzzer(PORT_MESSAGES, seed=seed)
    checker = FrameChecker()
    decoded, raw = _parser(), _parser()
    for _ in range(n):
        _, data = fz.next()
        msgs = decoded.feed_datagram(data)
        frames = raw.feed_datagram(data, raw=True)
        assert [bytes(m.get_msgbuf()) for m in msgs] == [bytes(f) for f in frames]
        assert checker.valid(data) == (len(frames) == 1 and bytes(frames[0]) == data)
    assert (decoded.bad, decoded.bad_bytes) == (raw.bad, raw.bad_bytes)


@SETTINGS
@given(st.binary(max_size=400))
def test_frame_splitting_never_raises(data):
    """The bridge's downlink split (tlog) and the signature check read raw headers."""
    for i in range(min(len(data), 8)):
        assert frame_length(data, i) >= -1
    parts = split_frames(data)
    assert parts is None or b"".join(parts) == data
    assert FrameChecker().valid(data) in (True, False)
    assert signature_ok(data, bytes(KEY_BYTES)) in (True, False)


@SETTINGS
@given(st.integers(0, 2**32), st.sampled_from(KINDS))
def test_the_uplink_verifier_judges_any_datagram(seed, kind):
    key = random.Random(seed).randbytes(KEY_BYTES)
    v = UplinkVerifier(key)
    mav = new_mav(255, 190)
    sign_outgoing(mav, key)
    signed = message_frame(mav, dialect().MAVLink_command_long_message, random.Random(seed))
    assert v.check(signed).value == "ok"
    assert v.check(signed).value == "replayed"
    _, data = FrameFuzzer(PORT_MESSAGES, seed=seed).next()
    assert v.check(data).value in ("ok", "unsigned", "bad signature", "replayed")
    flipped = bytearray(signed)
    flipped[seed % len(flipped)] ^= 1 << (seed % 8)
    assert v.check(bytes(flipped)).value in ("unsigned", "bad signature")


_json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-2**70, 2**70) | st.text(max_size=8)
    | st.floats(allow_nan=True, allow_infinity=True),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=12)

_REQUEST_KEYS = ("id", "changes", "at_s", "unit", "type", "instance", "params", "resume", "status", "reason",
                 "sim_time_us", "loss", "latency_s", "rate_bps", "profile", "held")


@st.composite
def _payloads(draw):
    """Bytes for a Zenoh payload: random bytes, or JSON objects near the real ones (NaN, inf, huge ints)."""
    if draw(st.booleans()):
        return draw(st.binary(max_size=64))
    keys = st.sampled_from(_REQUEST_KEYS) | st.text(max_size=6)
    obj = draw(st.dictionaries(keys, _json_values, max_size=6))
    return json.dumps(obj).encode()  # json.dumps writes NaN/Infinity: not strict JSON


DECODERS = [zenoh_net.decode_clock, zenoh_net.decode_truth, zenoh_net.decode_link_stats,
            zenoh_net.decode_link_set, zenoh_net.decode_link_ack, zenoh_net.decode_fault_set,
            zenoh_net.decode_fault_ack, zenoh_net.decode_sim_hold, zenoh_net.decode_sim_held,
            ground_sync.decode_up_tag, ground_sync.decode_plant_tag]


@pytest.mark.parametrize("decode", DECODERS, ids=lambda f: f.__name__)
@settings(max_examples=40, derandomize=True, deadline=None)
@given(payload=_payloads())
def test_zenoh_payload_decoders_raise_only_value_error(decode, payload):
    """Every Zenoh payload and attachment decoder: a value, or ValueError (what the receivers
    catch, count and answer ``rejected``), never another exception; nothing non-finite gets in."""
    try:
        out = decode(payload)
    except ValueError:
        return
    assert not _nonfinite(out), out


def _nonfinite(obj) -> bool:
    """True if a non-finite float is anywhere in ``obj`` (dicts, sequences, dataclasses)."""
    if isinstance(obj, float):
        return not math.isfinite(obj)
    if isinstance(obj, dict):
        return any(_nonfinite(k) or _nonfinite(v) for k, v in obj.items())
    if isinstance(obj, (list, tuple)):
        return any(_nonfinite(v) for v in obj)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return any(_nonfinite(getattr(obj, f.name)) for f in dataclasses.fields(obj))
    return False


@pytest.mark.parametrize("payload", [b'{"id": Infinity}', b'{"down": {"latency_s": NaN}}', b'{"x": 1e999}'])
def test_json_payloads_are_strict(payload):
    """Found by the fuzz: link/stats took NaN, Infinity and 1e999 (as inf) from the wire."""
    with pytest.raises(ValueError, match="strict"):
        zenoh_net.decode_link_stats(payload)


@SETTINGS
@given(st.dictionaries(st.text(max_size=12) | st.sampled_from(["1:2:3", "255:190:0", "1:2", "a:b:c"]), _json_values,
                       max_size=4) | _json_values)
def test_restoring_the_replay_window_from_any_json_raises_only_value_error(state):
    """Found by the fuzz: inf, null and lists in the persisted floors raised OverflowError and
    TypeError where the contract (and the flight software's resume) says ValueError."""
    v = UplinkVerifier(bytes(KEY_BYTES))
    try:
        v.restore_state(state)
    except ValueError:
        return
    assert all(isinstance(x, int) and 0 <= x < 2**48 for x in v.export_state().values())
