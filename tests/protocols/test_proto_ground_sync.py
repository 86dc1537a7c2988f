"""Ground-sync attachments: round trips, and every malformed one refused with a clear error."""

import pytest

from protocols.ground_sync import (FRAME, GRANT, KINDS, SyncTagError, decode_plant_tag, decode_up_tag,
                                   encode_plant_tag, encode_up_tag)


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_up_tags_round_trip(kind):
    assert decode_up_tag(encode_up_tag(kind, 123_456_789)) == (kind, 123_456_789)


def test_plant_tags_round_trip():
    assert decode_plant_tag(encode_plant_tag(7, 2**63)) == (7, 2**63)


@pytest.mark.parametrize("att", [b"", b"F" + b"\0" * 7, b"X" + b"\0" * 8, b"\0" * 10, "F00000000", None])
def test_bad_up_tags_are_refused(att):
    with pytest.raises(SyncTagError):
        decode_up_tag(att)


@pytest.mark.parametrize("att", [b"", b"\0" * 15, b"\0" * 17, 5])
def test_bad_plant_tags_are_refused(att):
    with pytest.raises(SyncTagError):
        decode_plant_tag(att)


@pytest.mark.parametrize("kind,t", [(b"Z", 0), (FRAME, -1), (GRANT, 2**64), (FRAME, 1.5), (GRANT, True)])
def test_bad_values_are_refused_when_encoding(kind, t):
    with pytest.raises(SyncTagError):
        encode_up_tag(kind, t)
