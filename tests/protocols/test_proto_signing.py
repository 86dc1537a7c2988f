"""MAVLink 2 signing of the deep-space uplink: keys, frames signed by pymavlink, our check."""

import os
import stat

import pytest

from protocols.mavlink import FrameParser, dialect, new_mav
from protocols.signing import KEY_BYTES, SigningError, load_key, new_key_file, sign_outgoing, signature_ok

d = dialect()
KEY = bytes(range(32))


def command_frame(mav, seq: int = 7) -> bytes:
    return bytes(d.MAVLink_sailplane_command_message(1, 0, seq, 0, 0, 31101, 2, 0, 0, 0, 0, 0, 0).pack(mav))


def test_signed_frames_verify_and_anything_else_does_not():
    tx = new_mav(255, 190)
    sign_outgoing(tx, KEY, link_id=3)
    frame = command_frame(tx)
    assert frame[2] & 0x01 and signature_ok(frame, KEY)
    assert not signature_ok(frame, bytes(32))  # another key
    tampered = bytearray(frame)
    tampered[14] ^= 0x01  # a payload bit
    assert not signature_ok(tampered, KEY)
    assert not signature_ok(command_frame(new_mav(255, 190)), KEY)  # unsigned
    assert not signature_ok(frame[:-1], KEY)  # truncated
    # received through a parser without the key, the message still holds the whole frame
    (msg,) = FrameParser(new_mav(1, 1)).feed_datagram(frame)
    assert signature_ok(msg.get_msgbuf(), KEY)
    # re-signing the same command gives a later timestamp and another valid signature
    again = command_frame(tx)
    assert again[-13:-6] != frame[-13:-6] and signature_ok(again, KEY)


def test_key_files(tmp_path):
    path = tmp_path / "key"
    key = new_key_file(path)
    assert len(key) == KEY_BYTES and load_key(path) == key
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    raw = tmp_path / "raw"
    raw.write_bytes(KEY)
    assert load_key(raw) == KEY
    (tmp_path / "short").write_text("abcd\n")
    with pytest.raises(SigningError, match="64 hex digits"):
        load_key(tmp_path / "short")
    with pytest.raises(SigningError, match="missing"):
        load_key(tmp_path / "missing")
    with pytest.raises(SigningError):
        sign_outgoing(new_mav(1, 1), b"short")
