"""MAVLink 2 message signing for the deep-space command uplink: keys, signing, checking.

The ground signs every frame it sends (:func:`sign_outgoing`: pymavlink's own signing on a
``MAVLink`` object); the vehicle checks the signature of each ``SAILPLANE_COMMAND`` with
:func:`signature_ok`. The signature is the MAVLink 2 one (the first 48 bits of
``SHA-256(secret_key + header + payload + CRC + link_id + timestamp)``, 13 bytes at the end
of the frame), so any MAVLink 2 tool can produce it.

What differs from MAVLink's own acceptance rules, and why: MAVLink rejects a signed frame
whose timestamp is more than a minute older than the newest it has seen, and any frame
whose timestamp does not increase per stream. Across a light time of 3–22 minutes, with an
orbiter that stores and forwards and a station that repeats a command until the vehicle's
status for it comes back, both rules would reject the genuine uplink. Replay protection is
instead the command's sequence number, which is inside the signed payload: the vehicle
executes each seq once, so a replayed frame is a duplicate, and a forged or altered one
fails the signature. Unsigned or badly signed commands never reach the command queue (they
could otherwise burn a seq the station has not used yet); they are counted.

Keys are 32 bytes, kept in a file as 64 hex digits (whitespace ignored) or as the raw 32
bytes (:func:`load_key`); ``python -m protocols --new-key FILE`` writes a new random one.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
import time
from pathlib import Path
from typing import Any

from protocols.framing import frame_length, is_signed

__all__ = ["KEY_BYTES", "SigningError", "load_key", "new_key_file", "sign_outgoing", "signature_ok"]

KEY_BYTES = 32
_EPOCH_2015 = 1420070400  # MAVLink signing timestamps count 10 us from 2015-01-01


class SigningError(ValueError):
    """A key that cannot be used (missing file, wrong length, not hex)."""


def load_key(path: str | os.PathLike) -> bytes:
    """The 32-byte secret key in ``path`` (64 hex digits, or exactly 32 raw bytes)."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise SigningError(f"signing key {p}: {exc.strerror or exc}") from None
    text = data.decode("ascii", "replace").strip()
    if len(text) == 2 * KEY_BYTES and all(c in "0123456789abcdefABCDEF" for c in text):
        return bytes.fromhex(text)
    if len(data) == KEY_BYTES:
        return data
    raise SigningError(f"signing key {p}: need {2 * KEY_BYTES} hex digits or {KEY_BYTES} raw bytes, "
                       f"got {len(data)} bytes")


def new_key_file(path: str | os.PathLike) -> bytes:
    """Write a new random key to ``path`` as hex (mode 0600); returns the key."""
    key = secrets.token_bytes(KEY_BYTES)
    fd = os.open(os.fspath(path), os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(key.hex() + "\n")
    return key


def sign_outgoing(mav: Any, key: bytes, link_id: int = 0) -> None:
    """Make ``mav`` (a pymavlink ``MAVLink``) sign every frame it packs with ``key``.

    What it receives is not checked here (the station accepts the vehicle's frames signed
    or not); timestamps start at the wall clock, as MAVLink asks, and increase per frame.
    """
    if len(key) != KEY_BYTES:
        raise SigningError(f"a signing key has {KEY_BYTES} bytes, got {len(key)}")
    if not 0 <= link_id <= 255:
        raise SigningError(f"link_id must be 0..255, got {link_id}")
    s = mav.signing
    s.secret_key = bytes(key)
    s.sign_outgoing = True
    s.link_id = link_id
    s.allow_unsigned_callback = lambda _mav, _msg_id: True
    s.timestamp = max(int(s.timestamp or 0), int((max(time.time(), _EPOCH_2015) - _EPOCH_2015) * 100_000))


def signature_ok(frame: bytes | bytearray | memoryview, key: bytes) -> bool:
    """True if ``frame`` (one whole MAVLink 2 frame) carries a valid signature for ``key``.

    Unsigned frames, MAVLink 1 frames and truncated frames are False.
    """
    buf = bytes(frame)
    if not is_signed(buf) or len(buf) != frame_length(buf):
        return False
    # the 13-byte signature: link_id (1 byte), timestamp (6), then the 6 digest bytes checked here
    digest = hashlib.sha256(key + buf[:-6]).digest()[:6]
    return hmac.compare_digest(digest, buf[-6:])
