"""The radio/down frame batch (protocols.zenoh_net): the plant's several-frames-per-sample format."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocols.mavlink import new_mav
from protocols.zenoh_net import (FRAME_BATCH_MAX_BYTES, decode_frame_batch, encode_frame_batch,
                                 is_frame_batch)


def _frames(n: int) -> list[bytes]:
    mav = new_mav(1, 1)
    return [bytes(mav.attitude_encode(i, 0.1, -0.2, 0.3, 0.0, 0.0, 0.0).pack(mav)) for i in range(n)]


def test_round_trip_keeps_frames_and_order_and_a_bare_frame_is_not_a_batch():
    fs = _frames(5)
    (batch,) = encode_frame_batch(fs)
    assert is_frame_batch(batch) and not any(is_frame_batch(f) for f in fs)
    assert decode_frame_batch(batch) == (fs, None)
    assert encode_frame_batch([]) == []


def test_large_deliveries_split_into_batches_under_the_limit_in_order():
    fs = _frames(4000)  # 40-byte frames: ~168 KB
    batches = encode_frame_batch(fs)
    assert len(batches) > 1 and all(len(b) <= FRAME_BATCH_MAX_BYTES for b in batches)
    out = [f for b in batches for f in decode_frame_batch(b)[0]]
    assert out == fs


@pytest.mark.parametrize("into_last", [True, False])
def test_a_truncated_batch_keeps_the_whole_frames_before_the_defect(into_last):
    fs = _frames(3)
    (batch,) = encode_frame_batch(fs)
    cut = 1 if into_last else len(fs[2]) + 2 + 1  # into the last frame, or into the one before
    frames, defect = decode_frame_batch(batch[:-cut])
    assert defect is not None and "overruns" in str(defect)
    assert frames == (fs[:2] if into_last else fs[:1])
    frames, defect = decode_frame_batch(batch[:-(len(fs[2]) + 1)])  # half a length field left
    assert frames == fs[:2] and "truncated length" in str(defect)


def test_unknown_version_and_garbage_are_defects_with_no_frames():
    (batch,) = encode_frame_batch(_frames(2))
    frames, defect = decode_frame_batch(batch[:3] + b"\x02" + batch[4:])
    assert frames == [] and "version 2" in str(defect)
    assert decode_frame_batch(b"SPB")[1] is not None
    assert decode_frame_batch(b"SPB\x01")[1] is not None  # empty
    assert decode_frame_batch(b"SPB\x01\x00\x00")[1] is not None  # a zero-length frame
    with pytest.raises(ValueError):
        encode_frame_batch([b""])


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_any_bytes_after_the_header_decode_to_whole_frames_or_a_defect_never_an_exception(body):
    frames, defect = decode_frame_batch(b"SPB\x01" + body)
    assert sum(len(f) + 2 for f in frames) <= len(body)
    assert defect is not None or (frames and sum(len(f) + 2 for f in frames) == len(body))
