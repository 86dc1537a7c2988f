"""Python bindings of the sailplane MAVLink dialect, and a resynchronising frame parser.

The dialect is ``protocols/dialect/sailplane.xml`` (it includes pymavlink's
``common.xml``). Its bindings are never written by hand: on first use
:func:`dialect` runs pymavlink's ``mavgen`` (wire protocol 2.0, Python3, XML
validation) and caches the result under

    ``$SAILPLANE_CACHE_DIR`` or ``~/.cache/sailplane/mavlink``

in a file named after the SHA-256 of the dialect XML and the pymavlink version
(:func:`dialect_hash`), so editing the XML or upgrading pymavlink regenerates it.
Several processes (pytest-xdist workers, a launcher's children) may generate at
once: each builds in its own temporary folder inside the cache folder and
atomically renames the result into place, so a reader never sees a partial file.

:func:`install_dialect` (``python -m protocols --install-dialect``) copies the bindings and
the XML into an installed pymavlink, so that its tools (``mavlogdump.py --dialect
sailplane``, ``mavutil.mavlink_connection(..., dialect="sailplane")``) decode our messages.

Importing this module sets ``MAVLINK20=1`` (if unset) so that any later
``pymavlink.mavutil`` import also speaks MAVLink 2.

:class:`FrameParser` turns a byte stream into messages. Unlike pymavlink's own
``parse_buffer`` it never loses good frames next to bad bytes: a candidate frame
that fails its length, flags or CRC check is skipped one byte at a time, so a
good frame that starts inside the rejected bytes is still found. It is what
:mod:`protocols.link` uses; it is pure (no I/O). With ``raw=True`` it returns the accepted
frames' bytes instead of decoded messages: the same header and CRC checks, no decoding (what
a process that only forwards frames needs, several times faster).

:class:`FrameChecker` is the one place the dialect's frame check is written: a header of the
dialect (known message id, payload no longer than the message's, no unknown incompat flags)
and the CRC-16/MCRF4XX with the message's CRC_EXTRA, on raw bytes, without decoding (~1 µs).
:class:`FrameParser` uses it, and so does the ground bridge on every downlink frame.

:class:`FastDecoder` is the decode of the frames every HIL step carries (``HIL_SENSOR``,
``HIL_GPS``, ``HIL_ACTUATOR_CONTROLS``; :data:`FAST_MESSAGES`): the check above, one
``struct`` unpack with the layout pymavlink generated, and the same message object
pymavlink's ``decode`` builds, in about half its time (6 µs against 11 on this machine).
Signed frames, and any frame a ``mav`` with a signing key decodes, go through pymavlink (its
signature checks and counters).
A signature, when present, is not verified here (that needs the key: the decoding ``mav``
checks it in :class:`FrameParser`'s default mode, :mod:`protocols.signing` elsewhere).
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.metadata
import importlib.util
import io
import marshal
import os
import shutil
import sys
import tempfile
import threading
from pathlib import Path
from types import ModuleType
from typing import Any

from protocols import framing
from protocols.data import dialect_xml

os.environ.setdefault("MAVLINK20", "1")

__all__ = [
    "DIALECT_NAME",
    "DIALECT_XML",
    "FAST_MESSAGES",
    "FastDecoder",
    "FrameChecker",
    "FrameParser",
    "bindings_path",
    "cache_dir",
    "dialect",
    "dialect_hash",
    "install_dialect",
    "installed_dialect_status",
    "new_mav",
]

DIALECT_NAME = "sailplane"
#: package data of protocols.dialect, found through importlib.resources (protocols.data)
DIALECT_XML = dialect_xml()

#: XML files our dialect includes (directly or not), copied from pymavlink's v20 dialects.
_INCLUDED_XML = ("development.xml", "common.xml", "standard.xml", "minimal.xml")
#: Bump when the generation recipe changes in a way that alters the output.
_RECIPE_VERSION = "1"

_lock = threading.Lock()
_module: ModuleType | None = None


def cache_dir() -> Path:
    """Folder holding generated bindings: ``$SAILPLANE_CACHE_DIR`` or ``~/.cache/sailplane/mavlink``."""
    env = os.environ.get("SAILPLANE_CACHE_DIR")
    return Path(env) if env else Path.home() / ".cache" / "sailplane" / "mavlink"


def _pymavlink_version() -> str:
    try:
        return importlib.metadata.version("pymavlink")
    except importlib.metadata.PackageNotFoundError:  # pragma: no cover - vendored copy
        import pymavlink

        return getattr(pymavlink, "__version__", "unknown")


def dialect_hash(xml_path: Path = DIALECT_XML) -> str:
    """SHA-256 (hex) of the dialect XML, the pymavlink version and the generation recipe.

    Parameters
    ----------
    xml_path : Path
        Dialect XML; the package's own by default.

    Returns
    -------
    str
        64 hex digits naming the cached bindings.
    """
    h = hashlib.sha256()
    h.update(Path(xml_path).read_bytes())
    h.update(b"\0pymavlink=" + _pymavlink_version().encode())
    h.update(b"\0recipe=" + _RECIPE_VERSION.encode())
    return h.hexdigest()


def bindings_path(xml_path: Path = DIALECT_XML) -> Path:
    """Path of the cached generated module for ``xml_path`` (it may not exist yet)."""
    return cache_dir() / f"{DIALECT_NAME}_{dialect_hash(xml_path)[:24]}.py"


def _generate(xml_path: Path, target: Path) -> None:
    """Run mavgen on ``xml_path`` in a private temp folder and rename the result to ``target``."""
    from pymavlink import dialects as _dialects
    from pymavlink.generator import mavgen

    v20 = Path(_dialects.__file__).resolve().parent / "v20"
    target.parent.mkdir(parents=True, exist_ok=True)
    build = Path(tempfile.mkdtemp(prefix=".build-", dir=target.parent))
    try:
        # mavgen resolves <include> relative to the XML's folder.
        for name in _INCLUDED_XML:
            shutil.copyfile(v20 / name, build / name)
        xml_copy = build / f"{DIALECT_NAME}.xml"
        shutil.copyfile(xml_path, xml_copy)
        out = build / f"{DIALECT_NAME}.py"
        opts = mavgen.Opts(str(out), wire_protocol="2.0", language="Python3", validate=True)
        log = io.StringIO()
        try:
            with contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
                ok = mavgen.mavgen(opts, [str(xml_copy)])
        except SystemExit:  # mavgen calls exit(1) on validation errors
            ok = False
        if not ok or not out.is_file():
            raise RuntimeError(f"mavgen failed on {xml_path}:\n{log.getvalue()}")
        os.replace(out, target)  # atomic on one filesystem: readers see all or nothing
    finally:
        shutil.rmtree(build, ignore_errors=True)


def _code(path: Path) -> Any:
    """The compiled bindings, cached beside them with marshal.

    The generated module is ~1 MB of Python; compiling it costs ~0.5 s, which every
    process would pay where bytecode caching is off (PYTHONDONTWRITEBYTECODE). The cache
    file is named by the interpreter's cache tag and sits next to the hash-named source,
    so it can never be stale.
    """
    cpath = path.with_name(f"{path.stem}.{sys.implementation.cache_tag}.marshal")
    try:
        return marshal.loads(cpath.read_bytes())
    except (OSError, ValueError, EOFError, TypeError):
        pass
    code = compile(path.read_bytes(), str(path), "exec")
    tmp = cpath.with_name(f"{cpath.name}.{os.getpid()}.tmp")
    try:
        tmp.write_bytes(marshal.dumps(code))
        os.replace(tmp, cpath)  # atomic: concurrent readers see all or nothing
    except OSError:
        tmp.unlink(missing_ok=True)
    return code


def _load(path: Path, digest: str) -> ModuleType:
    name = f"protocols._generated.{DIALECT_NAME}_{digest[:24]}"
    module = ModuleType(name)
    module.__file__ = str(path)
    sys.modules[name] = module
    try:
        exec(_code(path), module.__dict__)
    except BaseException:
        sys.modules.pop(name, None)
        raise
    return module


def dialect() -> ModuleType:
    """The generated sailplane dialect module, generating and caching it on first use.

    Returns
    -------
    module
        pymavlink-generated module: ``MAVLink`` class, ``MAVLINK_MSG_ID_*``,
        enums such as ``SAILPLANE_MODE_SOAR``, ``MAV_CMD_SAILPLANE_DYNAMIC_SOARING``,
        message classes such as ``MAVLink_soaring_status_message``.

    Raises
    ------
    RuntimeError
        If mavgen rejects the dialect XML.
    """
    global _module
    if _module is not None:
        return _module
    with _lock:
        if _module is None:
            digest = dialect_hash()
            path = bindings_path()
            if not path.is_file():
                _generate(DIALECT_XML, path)
            _module = _load(path, digest)
    return _module


#: First line of the bindings written into pymavlink: names the XML's hash (staleness check).
_INSTALLED_MARK = "# sailplane dialect installed by `python -m protocols --install-dialect`, sha256 "
#: The MAVLink 1 slot: MAVLink 1 cannot carry message ids above 255 (mavgen drops ours), and
#: mavutil imports ``dialects.v10.<name>`` first, so that slot aliases the MAVLink 2 bindings.
_V10_ALIAS = (_INSTALLED_MARK + "{digest}\n"
              '"""The sailplane dialect: an alias of the MAVLink 2 bindings (our ids do not fit MAVLink 1)."""\n'
              "from pymavlink.dialects.v20.sailplane import *  # noqa: F401,F403\n")


def _pymavlink_dir() -> Path:
    import pymavlink

    return Path(pymavlink.__file__).resolve().parent


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)  # concurrent installers: each file is whole, old or new
    finally:
        tmp.unlink(missing_ok=True)


def install_dialect(pymavlink_dir: str | os.PathLike | None = None) -> list[Path]:
    """Make the sailplane dialect visible to pymavlink's tools as ``--dialect sailplane``.

    Writes, into ``pymavlink_dir`` (default: the ``pymavlink`` package this interpreter
    imports), ``dialects/v20/sailplane.py`` (the generated bindings, exactly those
    :func:`dialect` uses, with a first comment line naming the XML's hash),
    ``dialects/v20/sailplane.xml`` (beside the ``common.xml`` it includes), the same XML
    in ``message_definitions/v1.0/`` if that folder exists, and ``dialects/v10/sailplane.py``,
    an alias of the MAVLink 2 bindings (mavutil imports the v1.0 module first; MAVLink 1
    cannot carry our message ids). Rerun it after editing the XML or upgrading pymavlink.

    Returns
    -------
    list of Path
        The files written.

    Raises
    ------
    OSError
        If the folder is not writable (install pymavlink in a virtualenv you own).
    FileNotFoundError
        If ``pymavlink_dir`` has no ``dialects/v20`` folder (not a pymavlink package).
    """
    root = Path(pymavlink_dir) if pymavlink_dir is not None else _pymavlink_dir()
    v20 = root / "dialects" / "v20"
    if not v20.is_dir():
        raise FileNotFoundError(f"{root}: no dialects/v20 folder: not a pymavlink package")
    dialect()  # generate (and check) the bindings
    digest = dialect_hash()
    xml = DIALECT_XML.read_bytes()
    bindings = (_INSTALLED_MARK + digest + "\n").encode() + bindings_path().read_bytes()
    targets = [(v20 / f"{DIALECT_NAME}.py", bindings), (v20 / f"{DIALECT_NAME}.xml", xml)]
    v10 = root / "dialects" / "v10"
    if v10.is_dir():
        targets.append((v10 / f"{DIALECT_NAME}.py", _V10_ALIAS.format(digest=digest).encode()))
    defs = root / "message_definitions" / "v1.0"
    if defs.is_dir():
        targets.append((defs / f"{DIALECT_NAME}.xml", xml))
    for path, data in targets:
        _write_atomic(path, data)
    return [path for path, _ in targets]


def installed_dialect_status(pymavlink_dir: str | os.PathLike | None = None) -> str:
    """``"installed"``, ``"stale"`` (another XML or pymavlink version) or ``"missing"``."""
    root = Path(pymavlink_dir) if pymavlink_dir is not None else _pymavlink_dir()
    try:
        with open(root / "dialects" / "v20" / f"{DIALECT_NAME}.py", encoding="utf-8") as f:
            first = f.readline().strip()
    except OSError:
        return "missing"
    return "installed" if first == (_INSTALLED_MARK + dialect_hash()).strip() else "stale"


def new_mav(source_system: int, source_component: int) -> Any:
    """A dialect ``MAVLink`` encoder/decoder with our source ids and robust parsing.

    Parameters
    ----------
    source_system, source_component : int
        MAVLink system and component ids stamped on packed frames (0..255).

    Returns
    -------
    MAVLink
        ``file`` is ``None``: pack with ``msg.pack(mav)`` or give it a ``file``
        with a ``write(bytes)`` method (as :class:`protocols.link.Link` does).
        ``robust_parsing`` is on, so its own ``parse_buffer`` yields
        ``MAVLink_bad_data`` for garbage instead of raising.
    """
    for name, value in (("source_system", source_system), ("source_component", source_component)):
        if not (isinstance(value, int) and 0 <= value <= 255):
            raise ValueError(f"{name} must be an int in 0..255, got {value!r}")
    mav = dialect().MAVLink(None, srcSystem=source_system, srcComponent=source_component)
    mav.robust_parsing = True
    return mav


def _max_payload_lengths(d: ModuleType) -> dict[int, int]:
    """Full payload length (extensions included) of every message id of the dialect."""
    cached = getattr(d, "_sailplane_max_payload", None)
    if cached is None:
        cached = {msg_id: cls.unpacker.size for msg_id, cls in d.mavlink_map.items()}
        setattr(d, "_sailplane_max_payload", cached)  # memoised on the bindings module
    return cached


def _crc_extras(d: ModuleType) -> dict[int, bytes]:
    """Message id -> its CRC_EXTRA as one byte (what a frame's CRC is continued with)."""
    cached = getattr(d, "_sailplane_crc_extra", None)
    if cached is None:
        cached = {msg_id: bytes((cls.crc_extra,)) for msg_id, cls in d.mavlink_map.items()}
        setattr(d, "_sailplane_crc_extra", cached)  # memoised on the bindings module
    return cached


_STX_V1 = framing.STX_V1
_STX_V2 = framing.STX_V2
_V1_OVERHEAD = framing.V1_OVERHEAD
_V2_OVERHEAD = framing.V2_OVERHEAD
_SIGNATURE_LEN = framing.SIGNATURE_LEN
_IFLAG_SIGNED = framing.IFLAG_SIGNED


class FrameChecker:
    """The dialect's check of raw MAVLink 1/2 frames: header and CRC, without decoding.

    :meth:`length` reads a candidate frame's header in a byte stream (0: incomplete, -1: not a
    frame of the dialect); :meth:`valid` checks one whole frame: its header (a message id of
    the dialect, a payload no longer than the message's, no unknown incompat flags, the
    length the header states) and its CRC-16/MCRF4XX (over the header after the start byte
    and the payload, continued with the message's CRC_EXTRA). The signature of a signed frame
    is not verified (that needs its key). Uses pymavlink's C CRC (``fastcrc``) when it is
    installed, its Python one otherwise. About 1 µs a frame (the bridge checks every one).
    """

    __slots__ = ("_max_len", "_table", "_mcrf4xx")

    def __init__(self) -> None:
        d = dialect()
        self._max_len = _max_payload_lengths(d)
        extras = _crc_extras(d)
        #: message id -> (longest payload, CRC_EXTRA as one byte): one lookup per frame
        self._table = {msg_id: (n, extras[msg_id]) for msg_id, n in self._max_len.items()}
        mcrf = getattr(d, "mcrf4xx", None)
        if mcrf is None:  # pragma: no cover - pymavlink without fastcrc
            x25crc = d.x25crc

            def mcrf(data: bytes | bytearray, crc: int) -> int:
                acc = x25crc()
                acc.crc = crc
                acc.accumulate(bytes(data))
                return int(acc.crc)
        self._mcrf4xx = mcrf

    def length(self, buf: bytes | bytearray, i: int, n: int) -> int:
        """Total length of the candidate frame at ``buf[i]`` (``buf[i]`` is a start byte, ``n`` the end).

        0 while its header is incomplete; -1 if the header cannot be a frame of the dialect
        (bad incompat flags, unknown id, payload too long).
        """
        if buf[i] == _STX_V2:
            if n - i < 10:
                return 0 if n - i < 3 or not buf[i + 2] & ~_IFLAG_SIGNED else -1
            flags = buf[i + 2]
            msg_id = buf[i + 7] | buf[i + 8] << 8 | buf[i + 9] << 16
            overhead = _V2_OVERHEAD + (_SIGNATURE_LEN if flags & _IFLAG_SIGNED else 0)
            if flags & ~_IFLAG_SIGNED:
                return -1
        else:
            if n - i < 6:
                return 0
            msg_id = buf[i + 5]
            overhead = _V1_OVERHEAD
        max_len = self._max_len.get(msg_id)
        if max_len is None or buf[i + 1] > max_len:
            return -1
        return buf[i + 1] + overhead

    def valid(self, frame: bytes | bytearray) -> bool:
        """True if ``frame`` is exactly one frame of the dialect with a good CRC."""
        n = len(frame)
        if n < _V1_OVERHEAD:
            return False
        if frame[0] == _STX_V2:
            flags = frame[2]
            if n < _V2_OVERHEAD or flags & ~_IFLAG_SIGNED:
                return False
            entry = self._table.get(frame[7] | frame[8] << 8 | frame[9] << 16)
            end = n - (2 + _SIGNATURE_LEN if flags else 2)  # where the CRC starts
            if entry is None or frame[1] + 10 != end:
                return False
        elif frame[0] == _STX_V1:
            entry = self._table.get(frame[5])
            end = n - 2
            if entry is None or frame[1] + 6 != end:
                return False
        else:
            return False
        if frame[1] > entry[0]:
            return False
        mcrf = self._mcrf4xx  # fastcrc 0.3 takes bytes only (not bytearray): bytes() of a bytes slice is free
        return bool(mcrf(entry[1], mcrf(bytes(frame[1:end]), 0xFFFF)) == frame[end] | frame[end + 1] << 8)


#: the messages :class:`FastDecoder` decodes itself: every HIL step's frames
FAST_MESSAGES = ("HIL_SENSOR", "HIL_GPS", "HIL_ACTUATOR_CONTROLS")


class FastDecoder:
    """Fixed-layout decode of :data:`FAST_MESSAGES` frames into pymavlink's message objects.

    :meth:`decode` returns what ``mav.decode(frame)`` returns for an unsigned MAVLink 2 frame
    of one of these messages (the fields, ``_header``, ``_msgbuf``, ``_payload``, ``_crc``,
    ``_signed``; tested against pymavlink for every field), None for a frame that fails the
    :class:`FrameChecker` check, and :data:`NotImplemented` for a frame it leaves to
    pymavlink (another message, MAVLink 1, signed, or a ``mav`` holding a signing key).
    The layouts are pymavlink's own (``unpacker``, ``orders``, ``lengths``), read once.
    """

    __slots__ = ("_mav", "_check", "_layouts", "_header")

    def __init__(self, mav: Any, check: FrameChecker | None = None) -> None:
        d = dialect()
        self._mav = mav
        self._check = check if check is not None else FrameChecker()
        self._header = d.MAVLink_header
        #: message id -> (message class, unpacker, payload size, field layout)
        self._layouts: dict[int, tuple[Any, Any, int, tuple | None]] = {}
        for name in FAST_MESSAGES:
            cls = d.mavlink_map[getattr(d, f"MAVLINK_MSG_ID_{name}")]
            lengths, orders = list(cls.lengths), list(cls.orders)
            if sum(lengths) == len(lengths):
                layout = None if orders == list(range(len(orders))) else tuple(orders)
            else:  # arrays: (start, length) of each field in wire order, in declaration order
                starts = [sum(lengths[:o]) for o in orders]
                layout = tuple((start, lengths[o]) for start, o in zip(starts, orders))
            if any(t == "char" for t in cls.fieldtypes):  # pragma: no cover - none of FAST_MESSAGES
                raise ValueError(f"{name} has a char field: not a fixed layout")
            self._layouts[cls.id] = (cls, cls.unpacker, cls.unpacker.size, layout)

    def decode(self, frame: bytearray) -> Any:
        """The message of ``frame``; None if it fails the check; NotImplemented: use pymavlink."""
        if frame[0] != _STX_V2 or frame[2] or self._mav.signing.secret_key is not None:
            return NotImplemented
        msg_id = frame[7] | frame[8] << 8 | frame[9] << 16
        entry = self._layouts.get(msg_id)
        if entry is None:
            return NotImplemented
        if not self._check.valid(frame):
            return None
        cls, unpacker, size, layout = entry
        mlen = frame[1]
        payload = bytes(frame[10:10 + mlen])
        if mlen < size:  # MAVLink 2 drops the payload's trailing zeros
            payload += bytes(size - mlen)
        t = unpacker.unpack(payload)
        if layout is None:
            msg = cls(*t)
        elif isinstance(layout[0], int):
            msg = cls(*[t[o] for o in layout])
        else:
            msg = cls(*[t[s] if n == 1 else list(t[s:s + n]) for s, n in layout])
        msg._signed = False
        msg._msgbuf = frame
        msg._payload = frame[6:-2]  # (pymavlink's own slice, kept as it is)
        msg._crc = frame[-2] | frame[-1] << 8
        msg._header = self._header(msg_id, 0, frame[3], mlen, frame[4], frame[5], frame[6])
        return msg


class FrameParser:
    """Byte stream to MAVLink messages, resynchronising after bad bytes.

    Counters (cumulative): ``frames`` accepted, ``bad`` runs of rejected bytes
    between accepted frames (garbage, frames failing length/flags/CRC/signature
    checks; one run counts once however many bytes it holds), ``bad_bytes``.

    A candidate frame must carry a message id of the dialect with a payload no
    longer than that message's: ids outside the dialect cannot be CRC-checked
    (their CRC_EXTRA is unknown), so they are rejected like garbage rather than
    letting random bytes pass as ``MAVLink_unknown`` messages.

    While out of sync (after rejected bytes, or at the start), an incomplete
    candidate frame is abandoned as soon as a complete, valid frame is found
    further on in the buffer, so a lockstep peer is not stalled waiting for
    bytes that will never come. In sync, a partial frame with a plausible header
    is waited for; :meth:`resync` forces the search (use it when the stream has
    gone quiet).

    ``feed``, ``feed_datagram`` and ``resync`` take ``raw``: False returns decoded
    messages (``mav.decode``: CRC and, if ``mav`` has a key, signature); True returns the
    accepted frames as ``bytes``, checked by :class:`FrameChecker` only (header and CRC,
    no decoding, no signature check).

    Parameters
    ----------
    mav : MAVLink
        Dialect instance used to decode (and check signatures, if set up).
    """

    __slots__ = ("_mav", "_unknown_type", "_check", "_fast", "_buf", "_synced", "_in_bad", "frames", "bad",
                 "bad_bytes")

    def __init__(self, mav: Any) -> None:
        d = dialect()
        self._mav = mav
        self._unknown_type = d.MAVLink_unknown
        self._check = FrameChecker()
        self._fast = FastDecoder(mav, self._check).decode
        self._buf = bytearray()
        self._synced = False
        self._in_bad = False
        self.frames = 0
        self.bad = 0
        self.bad_bytes = 0

    @property
    def pending(self) -> int:
        """Bytes buffered that do not yet form a complete frame."""
        return len(self._buf)

    def reset(self) -> None:
        """Drop buffered bytes without counting them (new connection)."""
        self._buf.clear()
        self._synced = False
        self._in_bad = False

    def _reject(self, n: int) -> None:
        self.bad_bytes += n
        if not self._in_bad:
            self._in_bad = True
            self.bad += 1
        self._synced = False

    def _accept(self, frame: bytearray, raw: bool) -> Any:
        """The message (or, raw, the bytes) of a candidate frame whose header was accepted; None if bad."""
        if raw:
            return bytes(frame) if self._check.valid(frame) else None
        return self._try_decode(frame)

    def _try_decode(self, frame: bytearray) -> Any:
        msg = self._fast(frame)
        if msg is not NotImplemented:
            return msg
        try:
            msg = self._mav.decode(frame)
        except Exception:  # MAVError, struct errors, bad signatures: all are bad bytes
            return None
        if type(msg) is self._unknown_type:  # cannot happen after the id check; belt and braces
            return None
        return msg

    def _find_later_frame(self, buf: bytearray, start: int, n: int, raw: bool) -> int:
        """Index at or after ``start`` of the first complete, valid frame; -1 if none."""
        j = start
        while j < n:
            v2 = buf.find(_STX_V2, j)
            v1 = buf.find(_STX_V1, j)
            k = min(x for x in (v1, v2, n) if x >= 0)
            if k >= n:
                return -1
            length = self._check.length(buf, k, n)
            if length > 0 and k + length <= n and self._accept(buf[k : k + length], raw) is not None:
                return k
            j = k + 1
        return -1

    def feed(self, data: bytes | bytearray | memoryview, raw: bool = False) -> list[Any]:
        """Add bytes; return the messages (raw: frames) completed by them (possibly none).

        Never raises on bad input; rejected bytes are counted in ``bad``/``bad_bytes``.
        """
        buf = self._buf
        if data:
            buf += data
        out: list[Any] = []
        n = len(buf)
        i = 0
        header = self._check.length
        while i < n:
            b = buf[i]
            if b != _STX_V2 and b != _STX_V1:
                v2 = buf.find(_STX_V2, i)
                v1 = buf.find(_STX_V1, i)
                j = min(x for x in (v1, v2, n) if x >= 0)
                self._reject(j - i)
                i = j
                continue
            length = header(buf, i, n)
            if length < 0:
                self._reject(1)
                i += 1
                continue
            if length == 0 or i + length > n:
                # A partial frame in sync with a plausible header is most likely real: wait.
                # Otherwise give up on it as soon as a good frame shows up further on.
                if self._synced:
                    break
                k = self._find_later_frame(buf, i + 1, n, raw)
                if k < 0:
                    break
                self._reject(k - i)
                i = k
                continue
            msg = self._accept(buf[i : i + length], raw)
            if msg is None:
                self._reject(1)
                i += 1
                continue
            out.append(msg)
            self.frames += 1
            self._synced = True
            self._in_bad = False
            i += length
        if i:
            del buf[:i]
        return out

    def resync(self, raw: bool = False) -> list[Any]:
        """Treat the stream as out of sync and re-scan the buffer; return messages (raw: frames) found."""
        self._synced = False
        return self.feed(b"", raw)

    def feed_datagram(self, data: bytes | bytearray | memoryview, raw: bool = False) -> list[Any]:
        """Parse one datagram: it starts on a frame boundary and frames never span datagrams.

        Bytes left over at its end (a truncated frame) are rejected.
        """
        check = self._check
        if (raw and isinstance(data, (bytes, bytearray)) and data
                and check.length(data, 0, len(data)) == len(data) and check.valid(data)):
            # the usual datagram: exactly one good frame (what the general path returns for it,
            # without copying it through the buffer)
            self._buf.clear()
            self._synced = True
            self._in_bad = False
            self.frames += 1
            return [bytes(data)]
        self._buf.clear()
        self._synced = True
        self._in_bad = False
        out = self.feed(data, raw)
        if self._buf:
            self._reject(len(self._buf))
            self._buf.clear()
        return out
