"""MAVLink 2 message signing of the radio uplink: keys, provisioning, signing, checking.

Public surface
--------------
:func:`load_key`, :func:`new_key_file`
    Key files: 64 hex digits, 32 raw bytes, or ``passphrase WORD`` (the key is
    ``SHA-256(WORD)``, which is how MAVProxy's ``signing key WORD`` derives its key).
:func:`default_key_path`, :func:`provision_key`
    One key per vehicle outside the repository, created on first use: ``$SAILPLANE_KEY_DIR``
    if set, else ``$XDG_CONFIG_HOME/sailplane/keys``, else ``~/.config/sailplane/keys``;
    the file is ``<vehicle id>.key`` (mode 0600, the folder 0700), written as a random
    ``passphrase`` line so that MAVProxy can sign with it. An explicit key file wins.
:func:`sign_outgoing`, :func:`refresh_timestamp`
    Make a pymavlink ``MAVLink`` sign every frame it packs; keep its timestamp at the wall
    clock (a sender that is one of several on the same stream calls it before each frame).
:func:`signature_ok`
    The signature of one whole frame is valid for a key.
:class:`UplinkVerifier`
    The vehicle's acceptance of one uplink frame: ``check(frame)`` gives ``OK``,
    ``UNSIGNED``, ``BAD_SIGNATURE`` or ``REPLAYED`` (:class:`Verdict`).

The signature is the MAVLink 2 one (the first 48 bits of
``SHA-256(secret_key + header + payload + CRC + link_id + timestamp)``, 13 bytes at the end
of the frame), so any MAVLink 2 tool can produce it.

Replay protection, and why it is not MAVLink's
----------------------------------------------
MAVLink rejects a signed frame whose timestamp is more than a minute older than the newest
it has seen, and accepts per stream (system, component, link id) only increasing
timestamps. The one-minute rule cannot hold across a light time of 3–22 minutes with an
orbiter that stores and forwards: every genuine frame arrives "old". The vehicle keeps
the per-stream rule, in a form that tolerates what the link does, and drops the minute:

- per stream ``(sysid, compid, link_id)`` the vehicle remembers the ``REPLAY_WINDOW``
  newest timestamps it accepted. A frame is accepted if its signature is valid and its
  timestamp is not one of them and is newer than the oldest of them (or the window is not
  full yet); then it joins the window and the oldest leaves. A replayed frame carries a
  timestamp already seen, or one older than the window: dropped, counted ``REPLAYED``.
- The signature covers the timestamp, so it cannot be changed without the key.
- A sender puts a new timestamp in every frame (pymavlink adds one per frame), and the
  ground station re-signs every repeat of a command (it packs the message again, so the
  repeat is a new frame with a new timestamp), so nothing genuine is a replay.
- The link emulator keeps the order of frames (``[link] reorder = false``, the default);
  with ``reorder = true`` a frame overtaken by fewer than ``REPLAY_WINDOW`` later frames of
  its stream is still accepted. The bridge forwards frames byte-identical.
- Senders that share a stream (two station processes, both system 255 component 190, link
  id 0) stay acceptable because each keeps its timestamp at the wall clock
  (:func:`refresh_timestamp`): their frames interleave in time, within the window.
- Deep-space commands are protected twice: ``SAILPLANE_COMMAND`` carries a sequence
  number inside the signed payload and the command queue executes each seq once.

Across restarts: :meth:`UplinkVerifier.export_state` gives each stream's newest accepted
timestamp and :meth:`UplinkVerifier.restore_state` makes it a floor (a frame at or below it
is a replay). The flight software keeps it in its persisted state (:mod:`flight_sw.persist`,
saved on every change it tracks and every ``APP_CKPT_S``), so only frames accepted since the
last save could be replayed once after a restart (deep-space commands not even then: their
seq history is saved before any status goes out).

``python -m protocols --new-key FILE`` writes a new random key.
"""

from __future__ import annotations

import bisect
import enum
import hashlib
import hmac
import os
import re
import secrets
import time
from collections import OrderedDict
from pathlib import Path
from typing import Any

from protocols.framing import frame_length, is_signed

__all__ = ["KEY_BYTES", "KEY_DIR_ENV", "REPLAY_WINDOW", "SigningError", "UplinkVerifier", "Verdict",
           "default_key_path", "key_dir", "load_key", "new_key_file", "provision_key", "refresh_timestamp",
           "sign_outgoing", "signature_ok"]

KEY_BYTES = 32
KEY_DIR_ENV = "SAILPLANE_KEY_DIR"  # where per-vehicle keys live (tests point it at a temp dir)
#: Accepted timestamps remembered per stream (see the module docstring).
REPLAY_WINDOW = 64
#: Streams remembered at most (least recently used forgotten); only key holders make streams.
MAX_STREAMS = 256
_EPOCH_2015 = 1420070400  # MAVLink signing timestamps count 10 us from 2015-01-01
_PASSPHRASE = "passphrase"
_VEHICLE_ID_RE = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")


class SigningError(ValueError):
    """A key that cannot be used (missing file, wrong length, not hex, readable by others)."""


def _passphrase_key(passphrase: str) -> bytes:
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def load_key(path: str | os.PathLike) -> bytes:
    """The 32-byte secret key in ``path``: 64 hex digits, exactly 32 raw bytes, or a line
    ``passphrase WORD`` (key ``SHA-256(WORD)``, MAVProxy's ``signing key WORD``)."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise SigningError(f"signing key {p}: {exc.strerror or exc}") from None
    text = data.decode("ascii", "replace").strip()
    if len(text) == 2 * KEY_BYTES and all(c in "0123456789abcdefABCDEF" for c in text):
        return bytes.fromhex(text)
    word, sep, rest = text.partition(" ")
    if word == _PASSPHRASE and sep and rest.strip() and "\n" not in rest.strip():
        return _passphrase_key(rest.strip())
    if len(data) == KEY_BYTES:
        return data
    raise SigningError(f"signing key {p}: need {2 * KEY_BYTES} hex digits, {KEY_BYTES} raw bytes or "
                       f"'passphrase WORD', got {len(data)} bytes")


def new_key_file(path: str | os.PathLike) -> bytes:
    """Write a new random key to ``path`` as hex (mode 0600); returns the key."""
    key = secrets.token_bytes(KEY_BYTES)
    fd = os.open(os.fspath(path), os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(key.hex() + "\n")
    return key


def key_dir() -> Path:
    """The folder of per-vehicle keys: ``$SAILPLANE_KEY_DIR``, else ``$XDG_CONFIG_HOME/sailplane/keys``,
    else ``~/.config/sailplane/keys``."""
    explicit = os.environ.get(KEY_DIR_ENV)
    if explicit:
        return Path(explicit)
    config = os.environ.get("XDG_CONFIG_HOME") or os.path.join(os.path.expanduser("~"), ".config")
    return Path(config) / "sailplane" / "keys"


def default_key_path(vehicle_id: str) -> Path:
    """``key_dir() / <vehicle_id>.key`` (SigningError for an id that is not a plain name)."""
    if not _VEHICLE_ID_RE.match(vehicle_id) or vehicle_id.startswith("."):
        raise SigningError(f"vehicle id {vehicle_id!r} cannot name a key file (letters, digits, _ . -)")
    return key_dir() / f"{vehicle_id}.key"


def provision_key(vehicle_id: str, path: str | os.PathLike | None = None) -> tuple[Path, bytes, bool]:
    """The vehicle's key: ``(path, key, created)``.

    With ``path`` that file is read (never created). Without, the default key of
    ``vehicle_id`` (:func:`default_key_path`) is read, or created on first use: a random
    passphrase line, mode 0600 in a folder made 0700 (exclusive create, so two launchers
    starting at once end with the same key). A default key file that others can read or
    write is refused (SigningError naming the ``chmod``).
    """
    if path is not None:
        return Path(path), load_key(path), False
    p = default_key_path(vehicle_id)
    created = False
    if not p.exists():
        try:
            p.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
            fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        except FileExistsError:
            pass  # another launcher made it a moment ago: use that one
        except OSError as exc:
            raise SigningError(f"signing key {p}: cannot create: {exc.strerror or exc}") from None
        else:
            with os.fdopen(fd, "w") as f:
                f.write(f"{_PASSPHRASE} {secrets.token_hex(KEY_BYTES)}\n")
            created = True
    try:
        mode = p.stat().st_mode
    except OSError as exc:
        raise SigningError(f"signing key {p}: {exc.strerror or exc}") from None
    if mode & 0o077:
        raise SigningError(f"signing key {p}: readable or writable by others (mode {mode & 0o777:o}): "
                           f"chmod 600 {p}")
    return p, load_key(p), created


def _wall_timestamp() -> int:
    return int((max(time.time(), _EPOCH_2015) - _EPOCH_2015) * 100_000)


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
    refresh_timestamp(mav)


def refresh_timestamp(mav: Any) -> None:
    """Move ``mav``'s signing timestamp up to the wall clock (never back).

    pymavlink adds one per frame from where it started; a sender that shares its stream
    with another (the same system, component and link id) calls this before each frame so
    that the two interleave in time and the vehicle's window accepts both. Two frames of two
    senders inside one tick of the timestamp (10 µs) carry the same stamp, and the vehicle
    rightly takes the second for a replay.
    """
    s = mav.signing
    s.timestamp = max(int(s.timestamp or 0), _wall_timestamp())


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


class Verdict(enum.Enum):
    """What :meth:`UplinkVerifier.check` says of a frame."""

    OK = "ok"
    UNSIGNED = "unsigned"  # no signature (or not MAVLink 2)
    BAD_SIGNATURE = "bad signature"  # another key, or altered
    REPLAYED = "replayed"  # valid, but its timestamp was seen or is older than the window


class UplinkVerifier:
    """The vehicle's signature and replay check of uplink frames (see the module docstring).

    ``check(frame)`` judges one whole frame; only an ``OK`` frame updates the window, so
    nothing unsigned or forged can move it. Memory: ``REPLAY_WINDOW`` timestamps per stream,
    at most ``MAX_STREAMS`` streams (least recently used forgotten).
    """

    def __init__(self, key: bytes, window: int = REPLAY_WINDOW, max_streams: int = MAX_STREAMS) -> None:
        if len(key) != KEY_BYTES:
            raise SigningError(f"a signing key has {KEY_BYTES} bytes, got {len(key)}")
        if window < 1 or max_streams < 1:
            raise ValueError("window and max_streams must be >= 1")
        self.key = bytes(key)
        self.window = int(window)
        self.max_streams = int(max_streams)
        self._streams: OrderedDict[tuple[int, int, int], list[int]] = OrderedDict()  # sorted timestamps
        self._floors: dict[tuple[int, int, int], int] = {}  # restored: at or below is a replay

    def export_state(self) -> dict[str, int]:
        """``{"sysid:compid:link_id": newest accepted timestamp}`` (JSON-ready) for a restart."""
        out = {f"{a}:{b}:{c}": v for (a, b, c), v in self._floors.items()}
        for (a, b, c), seen in self._streams.items():
            if seen:
                key = f"{a}:{b}:{c}"
                out[key] = max(out.get(key, -1), seen[-1])
        return out

    def restore_state(self, state: dict) -> None:
        """Take :meth:`export_state`'s floors (ValueError if malformed; at most ``max_streams``)."""
        floors: dict[tuple[int, int, int], int] = {}
        if not isinstance(state, dict):
            raise ValueError(f"bad signing state: a dict of floors, got {type(state).__name__}")
        for key, value in state.items():
            try:  # a persisted file: any JSON may be there (inf, null, lists): all are ValueError
                parts = tuple(int(x) for x in str(key).split(":"))
                ok = (len(parts) == 3 and all(0 <= x <= 255 for x in parts) and not isinstance(value, bool)
                      and isinstance(value, (int, float)) and value == int(value) and 0 <= int(value) < 2**48)
            except (ValueError, OverflowError):
                ok = False
            if not ok:
                raise ValueError(f"bad signing stream state {key!r}: {value!r}")
            floors[(parts[0], parts[1], parts[2])] = int(value)
        self._floors = dict(sorted(floors.items(), key=lambda kv: kv[1])[-self.max_streams:])

    def check(self, frame: bytes | bytearray | memoryview) -> Verdict:
        buf = bytes(frame)
        if not is_signed(buf) or len(buf) != frame_length(buf):
            return Verdict.UNSIGNED
        if not signature_ok(buf, self.key):
            return Verdict.BAD_SIGNATURE
        stream = (buf[5], buf[6], buf[-13])  # sysid, compid (MAVLink 2 header), link id
        stamp = int.from_bytes(buf[-12:-6], "little")
        seen = self._streams.get(stream)
        if seen is None:
            seen = self._streams[stream] = []
            if len(self._streams) > self.max_streams:
                self._streams.popitem(last=False)
        else:
            self._streams.move_to_end(stream)
        if stamp <= self._floors.get(stream, -1):
            return Verdict.REPLAYED  # accepted before the restart (or older)
        i = bisect.bisect_left(seen, stamp)
        if (i < len(seen) and seen[i] == stamp) or (len(seen) >= self.window and i == 0):
            return Verdict.REPLAYED
        seen.insert(i, stamp)
        if len(seen) > self.window:
            del seen[0]
        return Verdict.OK
