"""The one MAVLink framing module: lengths, splitting, signatures, packing, sequence gaps."""

import pytest

from protocols import framing
from protocols.mavlink import FrameChecker, FrameParser, dialect, new_mav
from protocols.signing import sign_outgoing

d = dialect()


def heartbeat(mav):
    return mav.heartbeat_encode(d.MAV_TYPE_FIXED_WING, d.MAV_AUTOPILOT_GENERIC, 0, 0, d.MAV_STATE_ACTIVE)


def test_frame_length_from_the_header():
    mav = new_mav(1, 1)
    frame = framing.pack(mav, heartbeat(mav))
    assert framing.frame_length(frame) == len(frame) == frame[1] + 12
    assert framing.frame_length(frame[:2]) == 0  # header incomplete
    assert framing.frame_length(b"\x00" + frame) == -1
    assert framing.frame_length(b"\x00" + frame, 1) == len(frame)
    v1 = bytes((0xFE, 9)) + bytes(15)
    assert framing.frame_length(v1) == 17


def test_signature_detection_and_length():
    mav = new_mav(255, 190)
    sign_outgoing(mav, bytes(32))
    signed = framing.pack(mav, heartbeat(mav))
    unsigned = framing.pack(new_mav(1, 1), heartbeat(mav))
    assert framing.is_signed(signed) and not framing.is_signed(unsigned)
    assert framing.frame_length(signed) == len(signed) == signed[1] + 12 + framing.SIGNATURE_LEN
    assert not framing.is_signed(b"\xfd")


def test_split_frames():
    mav = new_mav(1, 1)
    a = framing.pack(mav, heartbeat(mav))
    sig = new_mav(255, 190)
    sign_outgoing(sig, bytes(32))
    b = framing.pack(sig, heartbeat(sig))
    assert framing.split_frames(a) == [a]
    assert framing.split_frames(a + b + a) == [a, b, a]
    assert framing.split_frames(a[:-1]) is None
    assert framing.split_frames(a + b"\x00") is None
    assert framing.split_frames(b"") is None
    assert framing.split_frames(b"garbage") is None


def test_pack_advances_seq_mod_256_like_mav_send():
    mav = new_mav(1, 1)
    mav.seq = 254
    seqs = [framing.pack(mav, heartbeat(mav))[4] for _ in range(4)]
    assert seqs == [254, 255, 0, 1] and mav.seq == 2


@pytest.mark.parametrize("seq", [0, 100, 255])
def test_framer_is_pymavlink_with_seq_advanced(seq):
    mav, ref = new_mav(1, 51), new_mav(1, 51)
    mav.seq = ref.seq = seq
    cls = d.MAVLink_heartbeat_message
    framer = framing.Framer(cls)
    assert framer.usable(mav)
    for mode in (0, 5, 1 << 24):  # trailing payload zeros are trimmed, as pymavlink does
        msg = cls(d.MAV_TYPE_FIXED_WING, 0, 0, mode, d.MAV_STATE_ACTIVE, 3)
        payload = cls.unpacker.pack(*(getattr(msg, f) for f in cls.ordered_fieldnames))
        assert framer.frame(mav, payload) == framing.pack(ref, msg)
        assert mav.seq == ref.seq
    sign_outgoing(mav, bytes(32))
    assert not framer.usable(mav)


def test_sequence_tracker_counts_gaps_per_source_and_wraps():
    t = framing.SequenceTracker()
    for seq in (250, 251, 252, 255, 0, 1):  # 253, 254 lost
        t.observe(1, 1, seq)
    assert (t.gaps, t.lost, t.duplicates) == (1, 2, 0)
    t.observe(1, 1, 1)  # a repeat of the last (a transport retry): a duplicate, not 255 lost
    assert (t.gaps, t.lost, t.duplicates) == (1, 2, 1)
    t.observe(2, 1, 7)  # another source starts its own count
    t.observe(2, 1, 8)
    assert t.gaps == 1
    assert t.observe(1, 1, 5) == 3
    t.reset()
    t.observe(1, 1, 200)  # after a reset the first frame only sets the reference
    assert (t.gaps, t.lost) == (2, 5)


def test_parsed_frames_feed_the_tracker():
    mav = new_mav(1, 1)
    frames = [framing.pack(mav, heartbeat(mav)) for _ in range(6)]
    del frames[3]
    t = framing.SequenceTracker()
    t.observe_messages(FrameParser(new_mav(1, 51)).feed(b"".join(frames)))
    assert (t.gaps, t.lost) == (1, 1)
    t2 = framing.SequenceTracker()
    t2.observe_frames(FrameParser(new_mav(1, 51)).feed(b"".join(frames), raw=True))
    assert (t2.gaps, t2.lost) == (1, 1)


def _v1_frame() -> bytes:
    """A MAVLink 1 HEARTBEAT (pymavlink packs v1 when the mav's protocol is 1.0)."""
    mav = new_mav(3, 4)
    mav.WIRE_PROTOCOL_VERSION = "1.0"
    return bytes(heartbeat(mav).pack(mav, force_mavlink1=True))


def test_frame_checker_accepts_good_frames_and_every_single_bit_error_fails():
    """The bridge's downlink check: every one-bit error of a frame is rejected (CRC-16 catches
    all of them in the body, the header checks the rest), whole good frames pass."""
    c = FrameChecker()
    mav = new_mav(1, 1)
    att = framing.pack(mav, mav.attitude_encode(7, 0.1, -0.2, 0.3, 0.01, 0.02, 0.03))
    signer = new_mav(255, 190)
    sign_outgoing(signer, bytes(32))
    signed = framing.pack(signer, heartbeat(signer))
    v1 = _v1_frame()
    assert v1[0] == framing.STX_V1
    for good in (att, signed, v1):
        assert c.valid(good) and c.valid(bytearray(good))
        body_end = len(good) - (2 + framing.SIGNATURE_LEN if framing.is_signed(good) else 2)
        for i in range(body_end + 2):  # the signature is not covered (it needs the key)
            for bit in range(8):
                bad = bytearray(good)
                bad[i] ^= 1 << bit
                assert not c.valid(bytes(bad)), (i, bit)
    assert not c.valid(att[:-1]) and not c.valid(att + b"\0") and not c.valid(b"") and not c.valid(att + att)
    unknown = bytearray(att)
    unknown[7:10] = (0xFFFFFF).to_bytes(3, "little")  # not a message of the dialect: its CRC_EXTRA is unknown
    assert not c.valid(bytes(unknown))


def test_raw_parsing_returns_the_frames_decoding_accepts():
    frames = [framing.pack(m, heartbeat(m)) for m in [new_mav(1, 1)] * 3]
    bad = bytearray(frames[1])
    bad[12] ^= 0x01
    stream = b"junk" + frames[0] + bytes(bad) + frames[2] + frames[0][:5]
    decoded, raw = FrameParser(new_mav(0, 0)), FrameParser(new_mav(0, 0))
    msgs = decoded.feed(stream)
    assert raw.feed(stream, raw=True) == [bytes(m.get_msgbuf()) for m in msgs] == [frames[0], frames[2]]
    assert (raw.bad, raw.bad_bytes, raw.pending) == (decoded.bad, decoded.bad_bytes, decoded.pending)
    assert raw.feed_datagram(frames[2] + b"\x01", raw=True) == [frames[2]] and raw.pending == 0
