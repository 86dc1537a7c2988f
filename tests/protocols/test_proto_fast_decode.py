"""The fixed-layout decode of the HIL messages gives what pymavlink's ``decode`` gives."""

from __future__ import annotations

import math
import random

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocols.fuzz import message_frame
from protocols.mavlink import FAST_MESSAGES, FastDecoder, FrameParser, dialect, new_mav

SETTINGS = settings(max_examples=150, derandomize=True, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])
d = dialect()
CLASSES = [d.mavlink_map[getattr(d, f"MAVLINK_MSG_ID_{name}")] for name in FAST_MESSAGES]


def _same(a, b) -> bool:
    """Equal, NaN equal to NaN, lists element by element."""
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and math.isnan(a):
        return isinstance(b, float) and math.isnan(b)
    return type(a) is type(b) and a == b


def _assert_same_message(fast, ref) -> None:
    assert type(fast) is type(ref)
    for name in ref.fieldnames:
        assert _same(getattr(fast, name), getattr(ref, name)), name
    for attr in ("_signed", "_crc"):
        assert getattr(fast, attr) == getattr(ref, attr), attr
    assert bytes(fast._msgbuf) == bytes(ref._msgbuf) and bytes(fast._payload) == bytes(ref._payload)
    assert vars(fast._header) == vars(ref._header)
    assert (fast.get_seq(), fast.get_srcSystem(), fast.get_srcComponent(), fast.get_msgId()) == \
        (ref.get_seq(), ref.get_srcSystem(), ref.get_srcComponent(), ref.get_msgId())


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), which=st.sampled_from(range(len(CLASSES))),
       flavour=st.sampled_from(["valid", "nonfinite", "out_of_range"]), zeros=st.booleans())
def test_every_field_header_and_buffer_is_pymavlinks(seed, which, flavour, zeros):
    rng = random.Random(seed)
    mav = new_mav(rng.randrange(256), rng.randrange(256))
    mav.seq = rng.randrange(256)
    cls = CLASSES[which]
    # trailing zero fields: MAVLink 2 truncates the payload and the decoder pads it back
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    tail = cls.ordered_fieldnames[len(cls.ordered_fieldnames) // 2:]
    fields = {name: [0] * lengths[name] if lengths[name] else 0 for name in tail} if zeros else None
    frame = message_frame(mav, cls, rng, flavour, fields)
    ref = new_mav(1, 1).decode(bytearray(frame))
    fast = FastDecoder(new_mav(1, 1)).decode(bytearray(frame))
    assert fast is not NotImplemented
    _assert_same_message(fast, ref)


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), which=st.sampled_from(range(len(CLASSES))), bit=st.integers(0, 10**6))
def test_a_flipped_bit_is_rejected_where_pymavlink_rejects_it(seed, which, bit):
    rng = random.Random(seed)
    frame = bytearray(message_frame(new_mav(1, 1), CLASSES[which], rng))
    frame[bit // 8 % len(frame)] ^= 1 << bit % 8
    fast = FastDecoder(new_mav(1, 1)).decode(bytearray(frame))
    try:
        ref = new_mav(1, 1).decode(bytearray(frame))
    except Exception:
        ref = None
    if fast is NotImplemented:  # the flip changed the id, the version or the flags: pymavlink's frame
        return
    if ref is None or type(ref) is d.MAVLink_unknown:
        assert fast is None
    else:  # (a flip in the CRC's own bytes can still be caught only by both)
        _assert_same_message(fast, ref)


def test_other_messages_signed_frames_and_a_signing_mav_are_left_to_pymavlink():
    mav = new_mav(1, 1)
    heartbeat = bytearray(mav.heartbeat_encode(2, 0, 0, 0, 4).pack(mav))
    sensor = bytearray(message_frame(mav, CLASSES[0], random.Random(1)))
    assert FastDecoder(new_mav(2, 1)).decode(heartbeat) is NotImplemented
    signer = new_mav(1, 1)
    signer.signing.secret_key = bytes(32)
    signer.signing.sign_outgoing = True
    signed = bytearray(message_frame(signer, CLASSES[0], random.Random(1)))
    assert signed[2] & 1
    assert FastDecoder(new_mav(2, 1)).decode(signed) is NotImplemented
    keyed = new_mav(2, 1)
    keyed.signing.secret_key = bytes(32)
    assert FastDecoder(keyed).decode(sensor) is NotImplemented


@pytest.mark.parametrize("name", FAST_MESSAGES)
def test_the_parser_counts_a_corrupted_hil_frame_as_bad_and_keeps_the_next(name):
    mav = new_mav(1, 1)
    cls = d.mavlink_map[getattr(d, f"MAVLINK_MSG_ID_{name}")]
    good = message_frame(mav, cls, random.Random(2))
    bad = bytearray(message_frame(mav, cls, random.Random(3)))
    bad[-3] ^= 0xFF  # the payload's last byte: the CRC fails
    parser = FrameParser(new_mav(2, 1))
    msgs = parser.feed(bytes(bad) + good)
    assert [m.get_type() for m in msgs] == [name]
    assert parser.frames == 1 and parser.bad == 1 and parser.bad_bytes == len(bad)
    _assert_same_message(msgs[0], new_mav(2, 1).decode(bytearray(good)))
