"""Zenoh ground network: session configuration, key expressions, payload formats.

Sessions are peers on loopback only: :func:`session_config` refuses any
non-loopback endpoint, turns multicast scouting and gossip off, and listens on
nothing unless told (a default Zenoh peer listens on every interface and
scouts the LAN: never use the defaults). One process listens, the others
connect to it.

Authentication (optional, off unless a credentials file is given): :func:`load_credentials`
reads a Zenoh user/password dictionary file (``USER:PASSWORD`` per line, nothing else;
:func:`create_credentials` writes one with a random password, mode 0600), and
``session_config(..., credentials=c)`` turns on Zenoh's ``transport/auth/usrpwd``: the
session presents the file's first line when it connects, and refuses any peer that
connects to it without one of the file's lines. A refused peer gets no session at all: it
can neither subscribe to nor publish on any key. Without a credentials file sessions are
unauthenticated, as before.

Key expressions (:class:`Keys`), ``<id>`` being the vehicle id:

==============================  ====================================================
``sailplane/<id>/radio/down``   what the emulated radio delivered to the ground at one
                                sim time: one MAVLink 2 frame's bytes, as delivered
                                (possibly corrupted by the emulated link: check its CRC),
                                or a *frame batch* (:func:`encode_frame_batch`) of the
                                frames delivered at that time; tell them apart with
                                :func:`is_frame_batch`
``sailplane/<id>/radio/up``     a frame the ground hands the radio for the vehicle:
                                exactly one packed MAVLink 2 frame per sample
``sailplane/<id>/sim/clock``    simulation time, :func:`encode_clock` (8-byte
                                little-endian uint64, microseconds)
``sailplane/<id>/sim/truth``    plant ground truth: exactly one packed MAVLink 2
                                ``HIL_STATE_QUATERNION`` frame (:func:`decode_truth`);
                                for oracles and plots, never for the flight software
``sailplane/<id>/link/stats``   radio link emulator statistics, UTF-8 JSON object
                                (:func:`encode_link_stats`, :func:`decode_link_stats`),
                                at a sim-time rate and after each ``link/set``
``sailplane/<id>/link/set``     a request to change link parameters, UTF-8 JSON object
                                (:func:`encode_link_set`), applied at the plant's
                                current sim time or at a given sim time ``at_s``
``sailplane/<id>/link/ack``     the plant's answer to each ``link/set``, UTF-8 JSON
                                object (:func:`encode_link_ack`): scheduled, applied or
                                rejected, with the reason
``sailplane/<id>/fault/set``    a device failure to inject (:func:`encode_fault_set`),
                                now or at sim time ``at_s``
``sailplane/<id>/fault/ack``    the plant's answer to each ``fault/set``
                                (:func:`encode_fault_ack`): scheduled, applied or
                                rejected, with the reason
``sailplane/<id>/sim/hold``     hold the lockstep at sim time ``at_s``, or resume it
                                (:func:`encode_sim_hold`)
``sailplane/<id>/sim/held``     the plant's answer to each ``sim/hold``
                                (:func:`encode_sim_held`): scheduled, held, resumed or
                                rejected; repeated while held (the plant is alive)
==============================  ====================================================

``link/stats`` object: ``time_us`` (sim time), ``profile``, ``in_contact``,
``light_time_s``, and per direction ``down`` / ``up``: ``offered_frames``,
``offered_bytes``, ``delivered_frames``, ``delivered_bytes``, ``dropped_frames``,
``dropped_bytes``, ``dropped`` (by cause: ``queue_full``, ``loss``,
``out_of_contact``), ``corrupted_frames`` (delivered corrupted, also counted as
delivered), ``waited_for_contact``, ``queue_frames``, ``queue_bytes``,
``in_flight_frames``, ``in_contact``, ``rate_bps`` (0 out of contact; 0 in contact =
unlimited), ``latency_s`` (configured one-way delay), ``last_latency_s`` (offer to
delivery of the last delivered frame), ``queue_full_policy``; ``changes``
(``applied``, ``rejected``, ``last``, ``last_error``: the acknowledgement of
``link/set``) and ``io`` counters.

``link/set`` object: ``{"id": REQUEST_ID, "changes": CHANGES, "at_s": AT}``, ``REQUEST_ID`` a
string chosen by the sender (unique across senders: the station uses a random prefix),
``CHANGES`` any ``[link]`` scenario fields, e.g. ``{"light_time_s": 600, "down":
{"bit_error_rate": 1e-6}}`` (``down``/``up`` tables are merged field by field) and ``AT``
(optional, null or absent: now) the absolute plant sim time [s] at which they take effect.

``link/ack`` object: ``{"id": REQUEST_ID, "status": "scheduled" | "applied" | "rejected",
"reason": TEXT or null, "sim_time_us": T}``, published at the plant sim time ``T`` the
request was handled (``id`` null when the request was not even readable). A request with
a future ``at_s`` is answered ``scheduled`` at once and ``applied`` (or ``rejected``, if the
link changed meanwhile so that it no longer validates) when it takes effect; a repeated
request id is answered again with its latest answer and never applied twice.

``fault/set`` object: ``{"id": REQUEST_ID, "unit": UNIT, "type": TYPE, "instance": 0,
"at_s": AT, "params": {...}}`` (``instance``, ``at_s`` and ``params`` optional). ``UNIT`` is
one of :data:`FAULT_UNITS` (``gyro``, ``accel``, ``baro``, ``airspeed``, ``nav``; MAVLink
``FAILURE_UNIT_SENSOR_GYRO``, ``_ACCEL``, ``_BARO``, ``_AIRSPEED``, ``_GPS``, whose full names
are accepted too), ``TYPE`` one of :data:`FAULT_TYPES` (``ok`` = clear, ``off``, ``stuck``,
``garbage``, ``wrong``, ``slow``, ``delayed``, ``intermittent``; ``FAILURE_TYPE_*``). ``params``
override the failure type's defaults (the plant documents and checks them,
:mod:`sitl.faults`). ``fault/ack`` object: ``{"id", "status": "scheduled" | "applied" |
"rejected", "reason", "sim_time_us", "unit", "type"}``, with the same timing rules as
``link/ack``; ``unit`` and ``type`` are the short names (null if unreadable).

``sim/hold`` object: ``{"id": REQUEST_ID, "at_s": AT}`` holds the lockstep when the plant's
sim time reaches ``AT`` (null or absent: now): no further step is sent and no sim time
passes, while the plant keeps serving Zenoh and accepting HIL and radio connections.
``{"id": REQUEST_ID, "resume": true}`` resumes (or cancels a hold not yet reached).
``sim/held`` object: ``{"id", "status": "scheduled" | "held" | "resumed" | "rejected",
"reason", "sim_time_us"}``.

These are test-harness channels: the flight software never sees them.

Frame batch (``radio/down``, version 1): :data:`FRAME_BATCH_MAGIC` (``b"SPB"``), one version
byte (:data:`FRAME_BATCH_VERSION`), then per frame its length (uint16 little-endian) and its
bytes, as delivered (a corrupted frame stays corrupted: the receiver checks each CRC). A
batch holds at most :data:`FRAME_BATCH_MAX_BYTES`. It exists because a Zenoh ``put`` costs
~10 µs of the plant's CPU whatever its size: the frames one step delivers go in one sample.
A sample is one publication of the plant's ground-sync stream: one ``(seq, t_us)`` for the
batch, every frame in it delivered at ``t_us``, in delivery order. The header never starts
with a MAVLink start byte (0xFD, 0xFE), so a bare frame is never taken for a batch unless
the link's bit errors rewrote its first three bytes into the magic. :func:`decode_frame_batch`
returns the whole frames read before the first defect (truncated length or frame, unknown
version) and that defect: a receiver keeps the frames and counts the defect.
"""

from __future__ import annotations

import ipaddress
import math
import os
import re
import socket
import struct
from dataclasses import dataclass, field
from typing import Any, Sequence, TypeGuard

import zenoh

from protocols.faults import FAULT_TYPES, FAULT_UNITS, fault_type, fault_unit
from protocols.mavlink import FrameParser, dialect, new_mav

__all__ = [
    "close_quietly",
    "create_credentials",
    "Credentials",
    "CredentialsError",
    "load_credentials",
    "DEFAULT_HIL_ADDRESS",
    "DEFAULT_RADIO_ADDRESS",
    "DEFAULT_VEHICLE_ID",
    "DEFAULT_ZENOH_ENDPOINT",
    "KEY_PREFIX",
    "Keys",
    "check_endpoint",
    "decode_clock",
    "decode_frame_batch",
    "encode_frame_batch",
    "FRAME_BATCH_MAGIC",
    "FRAME_BATCH_MAX_BYTES",
    "FRAME_BATCH_VERSION",
    "FrameBatchError",
    "is_frame_batch",
    "decode_fault_ack",
    "decode_fault_set",
    "decode_link_ack",
    "decode_link_set",
    "decode_link_stats",
    "decode_sim_held",
    "decode_sim_hold",
    "decode_truth",
    "encode_clock",
    "encode_fault_ack",
    "encode_fault_set",
    "encode_sim_held",
    "encode_sim_hold",
    "FAULT_ACK_STATUSES",
    "FAULT_TYPES",
    "FAULT_UNITS",
    "FaultAck",
    "FaultSet",
    "FaultSetError",
    "fault_type",
    "fault_unit",
    "HarnessRequestError",
    "SIM_HELD_STATUSES",
    "SimHeld",
    "SimHold",
    "SimHoldError",
    "encode_link_ack",
    "encode_link_set",
    "LinkAck",
    "LinkSet",
    "LinkSetError",
    "encode_link_stats",
    "encode_truth",
    "free_tcp_endpoint",
    "session_config",
]

#: Zenoh endpoint the plant listens on by default.
DEFAULT_ZENOH_ENDPOINT = "tcp/127.0.0.1:7447"
#: Lockstep HIL link: the plant listens, the flight software connects (PX4 convention).
DEFAULT_HIL_ADDRESS = "tcp:127.0.0.1:4560"
#: Radio port of the emulated IRIS radio: the plant listens, the flight software connects.
DEFAULT_RADIO_ADDRESS = "tcp:127.0.0.1:4561"
DEFAULT_VEHICLE_ID = "sp1"
KEY_PREFIX = "sailplane"

_VEHICLE_ID_RE = re.compile(r"^[a-z0-9_-]+$")
_ENDPOINT_RE = re.compile(r"^(?P<proto>tcp|udp|tls|quic)/(?:\[(?P<host6>[^\]]+)\]|(?P<host>[^:/\[\]]+)):(?P<port>\d{1,5})(?P<rest>[?#].*)?$")
_CLOCK = struct.Struct("<Q")


@dataclass(frozen=True, slots=True)
class Keys:
    """Zenoh key expressions of one vehicle.

    Parameters
    ----------
    vehicle_id : str
        Lowercase letters, digits, ``-`` and ``_`` only.

    Raises
    ------
    ValueError
        If ``vehicle_id`` is empty or has other characters.
    """

    vehicle_id: str
    radio_down: str = field(init=False)
    radio_up: str = field(init=False)
    sim_clock: str = field(init=False)
    sim_truth: str = field(init=False)
    link_stats: str = field(init=False)
    link_set: str = field(init=False)
    link_ack: str = field(init=False)
    fault_set: str = field(init=False)
    fault_ack: str = field(init=False)
    sim_hold: str = field(init=False)
    sim_held: str = field(init=False)

    def __post_init__(self) -> None:
        if not isinstance(self.vehicle_id, str) or not _VEHICLE_ID_RE.match(self.vehicle_id):
            raise ValueError(f"bad vehicle id {self.vehicle_id!r}: use lowercase letters, digits, '-' and '_'")
        base = f"{KEY_PREFIX}/{self.vehicle_id}"
        for name, suffix in (
            ("radio_down", "radio/down"),
            ("radio_up", "radio/up"),
            ("sim_clock", "sim/clock"),
            ("sim_truth", "sim/truth"),
            ("link_stats", "link/stats"),
            ("link_set", "link/set"),
            ("link_ack", "link/ack"),
            ("fault_set", "fault/set"),
            ("fault_ack", "fault/ack"),
            ("sim_hold", "sim/hold"),
            ("sim_held", "sim/held"),
        ):
            object.__setattr__(self, name, f"{base}/{suffix}")

    @property
    def all(self) -> str:
        """Key expression matching every key of this vehicle."""
        return f"{KEY_PREFIX}/{self.vehicle_id}/**"


def check_endpoint(endpoint: str) -> str:
    """Return ``endpoint`` if it is a loopback ``tcp|udp|tls|quic/HOST:PORT`` endpoint.

    Raises
    ------
    ValueError
        For any other endpoint (non-loopback host, unknown protocol, bad syntax).
    """
    m = _ENDPOINT_RE.match(endpoint) if isinstance(endpoint, str) else None
    if not m or int(m["port"]) > 65535:
        raise ValueError(f"bad Zenoh endpoint {endpoint!r}: expected PROTO/HOST:PORT with PROTO tcp, udp, tls or quic")
    host = m["host6"] or m["host"]
    if host != "localhost":
        try:
            loopback = ipaddress.ip_address(host).is_loopback
        except ValueError:
            loopback = False
        if not loopback:
            raise ValueError(f"refusing non-loopback Zenoh endpoint {endpoint!r}: only 127.0.0.0/8, ::1 or localhost")
    return endpoint


class CredentialsError(ValueError):
    """A Zenoh credentials file that cannot be used (missing, unreadable, badly formed, or
    readable by other users); the message names the file and what is wrong."""


#: Characters of a user name or password: no ``:`` (Zenoh's separator), no whitespace, no
#: comment character (Zenoh's reader has no comments: every line must be ``USER:PASSWORD``).
_CREDENTIAL_RE = re.compile(r"^[A-Za-z0-9._~+/=-]+$")


@dataclass(frozen=True, slots=True)
class Credentials:
    """The Zenoh user/password dictionary file of the ground network.

    ``path`` (absolute) is handed to Zenoh, which reads it itself when a session opens;
    ``user``/``password`` (the first line) are what this process presents when it connects;
    ``users`` are every user name the file admits when a peer connects to this process.
    """

    path: str
    user: str
    password: str = field(repr=False)
    users: tuple[str, ...] = ()


def load_credentials(path: str | os.PathLike[str]) -> Credentials:
    """Read and check a Zenoh credentials file (see the module docstring).

    The format is Zenoh's own user/password dictionary, one ``USER:PASSWORD`` per line
    (letters, digits and ``._~+/=-``; blank lines allowed, comments not: Zenoh rejects
    them). The file must not be readable or writable by group or others (like an ssh key).

    Raises
    ------
    CredentialsError
        Saying which file and what is wrong.
    """
    import stat

    p = os.path.abspath(os.fspath(path))
    try:
        st = os.stat(p)
        with open(p, "rb") as f:
            raw = f.read()
    except OSError as exc:
        raise CredentialsError(f"Zenoh credentials file {p}: {exc.strerror or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        raise CredentialsError(f"Zenoh credentials file {p}: not a regular file")
    if st.st_mode & 0o077:
        raise CredentialsError(f"Zenoh credentials file {p}: readable or writable by other users "
                               f"(mode {stat.S_IMODE(st.st_mode):04o}); run chmod 600 {p}")
    try:
        text = raw.decode("ascii")
    except UnicodeDecodeError:
        raise CredentialsError(f"Zenoh credentials file {p}: not ASCII text") from None
    entries: list[tuple[str, str]] = []
    for number, line in enumerate(text.split("\n"), 1):
        if not line:
            continue
        user, sep, password = line.partition(":")
        if not (sep and _CREDENTIAL_RE.match(user) and _CREDENTIAL_RE.match(password)):
            raise CredentialsError(
                f"Zenoh credentials file {p}, line {number}: expected USER:PASSWORD (letters, digits "
                f"and ._~+/=- only, no spaces or comments)")
        if any(user == u for u, _ in entries):
            raise CredentialsError(f"Zenoh credentials file {p}, line {number}: user {user!r} listed twice")
        entries.append((user, password))
    if not entries:
        raise CredentialsError(f"Zenoh credentials file {p}: no USER:PASSWORD line")
    return Credentials(p, entries[0][0], entries[0][1], tuple(u for u, _ in entries))


def create_credentials(path: str | os.PathLike[str], user: str = "ground") -> Credentials:
    """Write a new credentials file ``USER:RANDOM_PASSWORD`` (mode 0600, its folder created
    0700 if missing) and return it loaded.

    The password is 32 random bytes (``secrets.token_urlsafe``). Raises
    :class:`CredentialsError` if the file already exists (never overwritten) or cannot be
    written, or if ``user`` has characters the format does not allow.
    """
    import secrets

    p = os.path.abspath(os.fspath(path))
    if not _CREDENTIAL_RE.match(user):
        raise CredentialsError(f"bad Zenoh user name {user!r}: letters, digits and ._~+/=- only")
    try:
        os.makedirs(os.path.dirname(p), mode=0o700, exist_ok=True)
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise CredentialsError(f"Zenoh credentials file {p} already exists (not overwritten)") from None
    except OSError as exc:
        raise CredentialsError(f"Zenoh credentials file {p}: {exc.strerror or exc}") from None
    with os.fdopen(fd, "w") as f:
        f.write(f"{user}:{secrets.token_urlsafe(32)}\n")
    return load_credentials(p)


def session_config(listen: Sequence[str] = (), connect: Sequence[str] = (),
                   credentials: Credentials | None = None) -> zenoh.Config:
    """Zenoh peer configuration on loopback endpoints, with scouting off.

    Parameters
    ----------
    listen : sequence of str
        Endpoints to listen on, e.g. ``("tcp/127.0.0.1:7447",)``; none by default
        (explicitly: a default peer would listen on all interfaces).
    connect : sequence of str
        Endpoints to connect to (retried in the background until they answer).
    credentials : Credentials or None
        Require user/password authentication (:func:`load_credentials`): peers connecting
        to this session must present one of the file's users, and this session presents the
        file's first user when it connects. None (default): no authentication.

    Returns
    -------
    zenoh.Config
        Pass to ``zenoh.open``.

    Raises
    ------
    ValueError
        If an endpoint is not loopback (see :func:`check_endpoint`), or a bare
        string is passed instead of a sequence.
    """
    import json

    for name, value in (("listen", listen), ("connect", connect)):
        if isinstance(value, str):
            raise ValueError(f"{name} must be a sequence of endpoints, not the string {value!r}")
    listen = [check_endpoint(e) for e in listen]
    connect = [check_endpoint(e) for e in connect]
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("listen/endpoints", _json_list(listen))
    config.insert_json5("connect/endpoints", _json_list(connect))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    if credentials is not None:
        if not isinstance(credentials, Credentials):
            raise ValueError(f"credentials must be a Credentials (load_credentials), got {type(credentials).__name__}")
        # Zenoh reads the dictionary itself at open; it checks the peers that connect to us,
        # user/password is what we present to the peers we connect to (challenge-response:
        # the password is never sent).
        config.insert_json5("transport/auth/usrpwd/user", json.dumps(credentials.user))
        config.insert_json5("transport/auth/usrpwd/password", json.dumps(credentials.password))
        config.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(credentials.path))
    return config


def _json_list(items: Sequence[str]) -> str:
    import json

    return json.dumps(list(items))


def free_tcp_endpoint() -> str:
    """A ``tcp/127.0.0.1:PORT`` endpoint on a port the OS just reported free (for tests, launchers).

    Another process may take the port before it is used; listeners that can
    report their own port should bind port 0 instead.
    """
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return f"tcp/127.0.0.1:{port}"


def _as_bytes(payload: Any) -> bytes:
    if isinstance(payload, (bytes, bytearray, memoryview)):
        return bytes(payload)
    to_bytes = getattr(payload, "to_bytes", None)  # zenoh.ZBytes
    if to_bytes is not None:
        return to_bytes()
    raise ValueError(f"expected a bytes payload, got {type(payload).__name__}")


def encode_clock(time_usec: int) -> bytes:
    """``sim/clock`` payload: simulation time in microseconds as 8-byte little-endian uint64."""
    if not isinstance(time_usec, int) or isinstance(time_usec, bool) or not 0 <= time_usec < 2**64:
        raise ValueError(f"time_usec must be an int in [0, 2**64), got {time_usec!r}")
    return _CLOCK.pack(time_usec)


def decode_clock(payload: Any) -> int:
    """Simulation time in microseconds from a ``sim/clock`` payload (bytes or ``zenoh.ZBytes``).

    Raises
    ------
    ValueError
        If the payload is not exactly 8 bytes.
    """
    data = _as_bytes(payload)
    if len(data) != _CLOCK.size:
        raise ValueError(f"sim/clock payload must be {_CLOCK.size} bytes, got {len(data)}")
    return _CLOCK.unpack(data)[0]


#: radio/down frame batch (see the module docstring): magic, version, then (uint16 LE length, frame)...
FRAME_BATCH_MAGIC = b"SPB"
FRAME_BATCH_VERSION = 1
#: Largest batch the plant publishes (bytes, header included): one step's frames at 20,000
#: frames/s fit many times over; a larger delivery goes in several batches.
FRAME_BATCH_MAX_BYTES = 65_536
_BATCH_HEADER = FRAME_BATCH_MAGIC + bytes((FRAME_BATCH_VERSION,))
_U16 = struct.Struct("<H")


class FrameBatchError(ValueError):
    """A frame batch that cannot be read to its end (the frames before the defect are kept)."""


def is_frame_batch(payload: bytes) -> bool:
    """True if a ``radio/down`` payload is a frame batch (any version), not a bare frame."""
    return payload[:3] == FRAME_BATCH_MAGIC


def encode_frame_batch(frames: Sequence[bytes]) -> list[bytes]:
    """The frames as batches of at most :data:`FRAME_BATCH_MAX_BYTES` each, in order.

    Raises ValueError for an empty frame or one longer than 65,535 bytes.
    """
    out: list[bytes] = []
    parts: list[bytes] = [_BATCH_HEADER]
    size = len(_BATCH_HEADER)
    pack = _U16.pack
    for f in frames:
        n = len(f)
        if not 0 < n <= 0xFFFF:
            raise ValueError(f"a batched frame must be 1..65535 bytes, got {n}")
        if size + 2 + n > FRAME_BATCH_MAX_BYTES and len(parts) > 1:
            out.append(b"".join(parts))
            parts, size = [_BATCH_HEADER], len(_BATCH_HEADER)
        parts.append(pack(n))
        parts.append(f)
        size += 2 + n
    if len(parts) > 1:
        out.append(b"".join(parts))
    return out


def decode_frame_batch(payload: bytes) -> tuple[list[bytes], FrameBatchError | None]:
    """The frames of a batch, and None, or the frames before its first defect and that defect.

    The frames' own bytes are not checked (a corrupted frame is returned as delivered).
    """
    if payload[:3] != FRAME_BATCH_MAGIC or len(payload) < 4:
        return [], FrameBatchError("not a frame batch (no SPB header)")
    if payload[3] != FRAME_BATCH_VERSION:
        return [], FrameBatchError(f"frame batch version {payload[3]} unsupported (this reader: {FRAME_BATCH_VERSION})")
    frames: list[bytes] = []
    i, end = 4, len(payload)
    unpack = _U16.unpack_from
    while i < end:
        if i + 2 > end:
            return frames, FrameBatchError(f"truncated length at byte {i} of {end}")
        (n,) = unpack(payload, i)
        i += 2
        if n == 0 or i + n > end:
            return frames, FrameBatchError(f"frame of {n} bytes at byte {i} overruns the batch of {end}")
        frames.append(payload[i:i + n])
        i += n
    if not frames:
        return frames, FrameBatchError("empty frame batch")
    return frames, None


def encode_truth(msg: Any, mav: Any) -> bytes:
    """``sim/truth`` payload: ``msg`` (a HIL_STATE_QUATERNION) packed as one MAVLink 2 frame by ``mav``."""
    d = dialect()
    if not isinstance(msg, d.MAVLink_hil_state_quaternion_message):
        raise ValueError(f"sim/truth carries HIL_STATE_QUATERNION, got {type(msg).__name__}")
    return bytes(msg.pack(mav))


_truth_mav: Any = None


def decode_truth(payload: Any) -> Any:
    """The ``HIL_STATE_QUATERNION`` message in a ``sim/truth`` payload.

    Raises
    ------
    ValueError
        Unless the payload is exactly one valid (CRC-checked) HIL_STATE_QUATERNION frame.
    """
    global _truth_mav
    data = _as_bytes(payload)
    if _truth_mav is None:
        _truth_mav = new_mav(0, 0)
    parser = FrameParser(_truth_mav)
    msgs = parser.feed_datagram(data)
    d = dialect()
    if parser.bad or len(msgs) != 1 or msgs[0].get_msgId() != d.MAVLINK_MSG_ID_HIL_STATE_QUATERNION:
        names = [m.get_type() for m in msgs]
        raise ValueError(
            f"sim/truth payload must be exactly one valid HIL_STATE_QUATERNION frame; "
            f"got {len(data)} bytes: {names} and {parser.bad_bytes} bad bytes"
        )
    return msgs[0]


def _encode_json_object(obj: Any, what: str) -> bytes:
    import json

    if not isinstance(obj, dict):
        raise ValueError(f"{what} payload must be a JSON object (dict), got {type(obj).__name__}")
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not JSON (the encoders write strict JSON)")


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"{text} is out of a float's range")
    return value


def _decode_json_object(payload: Any, what: str) -> dict:
    """Strict JSON only: ``NaN``, ``Infinity`` and numbers beyond a float's range are refused
    (the encoders never write them; a receiver would turn them into NaN/inf fields)."""
    import json

    data = _as_bytes(payload)
    try:
        obj = json.loads(data.decode(), parse_constant=_no_constant, parse_float=_finite_float)
    except (UnicodeDecodeError, ValueError) as exc:  # JSONDecodeError is a ValueError
        raise ValueError(f"{what} payload is not UTF-8 JSON (strict: no NaN or Infinity): {exc}") from None
    if not isinstance(obj, dict):
        raise ValueError(f"{what} payload must be a JSON object, got {type(obj).__name__}")
    return obj


def encode_link_stats(stats: dict) -> bytes:
    """``link/stats`` payload: the statistics object as compact UTF-8 JSON."""
    return _encode_json_object(stats, "link/stats")


def decode_link_stats(payload: Any) -> dict:
    """The statistics object of a ``link/stats`` payload (bytes or ``zenoh.ZBytes``).

    Raises
    ------
    ValueError
        If the payload is not a UTF-8 JSON object.
    """
    return _decode_json_object(payload, "link/stats")


@dataclass(frozen=True, slots=True)
class LinkSet:
    """One ``link/set`` request: the sender's id, the ``[link]`` field changes and when
    (``at_s``: absolute plant sim time [s]; None: now)."""

    request_id: str
    changes: dict
    at_s: float | None = None


LINK_ACK_STATUSES = ("scheduled", "applied", "rejected")


@dataclass(frozen=True, slots=True)
class LinkAck:
    """The plant's answer to one ``link/set`` (``request_id`` None: the request was unreadable)."""

    request_id: str | None
    status: str  # scheduled | applied | rejected
    reason: str | None
    sim_time_us: int


class HarnessRequestError(ValueError):
    """A test-harness request payload that is not a request; ``request_id`` if it could be read
    (so that the rejection can be acknowledged to the sender)."""

    def __init__(self, request_id: str | None, message: str) -> None:
        super().__init__(message)
        self.request_id = request_id


class LinkSetError(HarnessRequestError):
    """A ``link/set`` payload that is not a request; ``request_id`` if it could be read."""


class FaultSetError(HarnessRequestError):
    """A ``fault/set`` payload that is not a request; ``request_id`` if it could be read."""


class SimHoldError(HarnessRequestError):
    """A ``sim/hold`` payload that is not a request; ``request_id`` if it could be read."""


def _request_id(request_id: str | None, what: str) -> str:
    if request_id is None:
        import uuid

        request_id = uuid.uuid4().hex
    if not isinstance(request_id, str) or not request_id:
        raise ValueError(f"{what} request id must be a non-empty string, got {request_id!r}")
    return request_id


def _check_at_s(at_s: Any, what: str, error: type[HarnessRequestError], rid: str | None) -> float | None:
    """``at_s`` of a request: None, or a finite sim time >= 0 [s] (as float)."""
    if at_s is None:
        return None
    if isinstance(at_s, bool) or not isinstance(at_s, (int, float)) or not math.isfinite(at_s) or at_s < 0:
        raise error(rid, f"{what}: field 'at_s': must be a sim time >= 0 s or null, got {at_s!r}")
    return float(at_s)


def _read_request(payload: Any, what: str, error: type[HarnessRequestError], fields: set[str],
                  shape: str) -> tuple[dict, str]:
    """The object and id of a request payload; ``error`` for a missing id or an unknown field."""
    try:
        obj = _decode_json_object(payload, what)
    except ValueError as exc:
        raise error(None, str(exc)) from None
    rid = obj.get("id")
    if not (isinstance(rid, str) and rid):
        raise error(None, f"{what}: field 'id': must be a non-empty string, got {obj.get('id')!r}")
    extra = sorted(set(obj) - fields)
    if extra:
        raise error(rid, f"{what}: field '{extra[0]}': unknown (a request is {shape})")
    return obj, rid


def encode_link_set(changes: dict, request_id: str | None = None, at_s: float | None = None) -> bytes:
    """``link/set`` payload: ``{"id": request_id, "changes": changes[, "at_s": at_s]}`` as compact
    UTF-8 JSON (a random id if none is given: the sender then cannot match the acknowledgement)."""
    request_id = _request_id(request_id, "link/set")
    if not isinstance(changes, dict):
        raise ValueError(f"link/set changes must be a JSON object (dict), got {type(changes).__name__}")
    obj: dict = {"id": request_id, "changes": changes}
    if at_s is not None:
        obj["at_s"] = _check_at_s(at_s, "link/set", LinkSetError, request_id)
    return _encode_json_object(obj, "link/set")


def decode_link_set(payload: Any) -> LinkSet:
    """The request in a ``link/set`` payload; :class:`LinkSetError` (a ValueError saying what is
    wrong, with the request id when it could be read) otherwise."""
    obj, rid = _read_request(payload, "link/set", LinkSetError, {"id", "changes", "at_s"}, "{id, changes, at_s}")
    changes = obj.get("changes")
    if not isinstance(changes, dict):
        raise LinkSetError(rid, f"link/set: field 'changes': must be an object of [link] fields, got {changes!r}")
    return LinkSet(rid, changes, _check_at_s(obj.get("at_s"), "link/set", LinkSetError, rid))


def encode_link_ack(ack: LinkAck) -> bytes:
    """``link/ack`` payload (compact UTF-8 JSON)."""
    if ack.status not in LINK_ACK_STATUSES:
        raise ValueError(f"link/ack status must be one of {LINK_ACK_STATUSES}, got {ack.status!r}")
    return _encode_json_object({"id": ack.request_id, "status": ack.status, "reason": ack.reason,
                                "sim_time_us": int(ack.sim_time_us)}, "link/ack")


def _is_sim_time_us(t: Any) -> TypeGuard[int]:
    return isinstance(t, int) and not isinstance(t, bool) and t >= 0


def decode_link_ack(payload: Any) -> LinkAck:
    """The acknowledgement in a ``link/ack`` payload; ValueError unless well formed."""
    obj = _decode_json_object(payload, "link/ack")
    rid, status, reason, t = obj.get("id"), obj.get("status"), obj.get("reason"), obj.get("sim_time_us")
    if not (rid is None or isinstance(rid, str)) or status not in LINK_ACK_STATUSES \
            or not (reason is None or isinstance(reason, str)) or not _is_sim_time_us(t):
        raise ValueError(f"link/ack payload is not {{id, status, reason, sim_time_us}}: {obj!r}")
    return LinkAck(rid, status, reason, t)


# -- device failures (fault/set, fault/ack) ------------------------------------------------------

FAULT_ACK_STATUSES = ("scheduled", "applied", "rejected")


@dataclass(frozen=True, slots=True)
class FaultSet:
    """One ``fault/set`` request (``unit``, ``type``: short names; ``at_s``: plant sim time [s]
    at which it takes effect, None: now; ``params``: overrides of the type's defaults)."""

    request_id: str
    unit: str
    type: str
    instance: int = 0
    at_s: float | None = None
    params: dict | None = None


@dataclass(frozen=True, slots=True)
class FaultAck:
    """The plant's answer to one ``fault/set`` (``request_id``/``unit``/``type`` None: unreadable)."""

    request_id: str | None
    status: str  # scheduled | applied | rejected
    reason: str | None
    sim_time_us: int
    unit: str | None = None
    type: str | None = None


def _check_params(params: Any, what: str, rid: str | None) -> dict | None:
    """``params``: None or an object whose values are numbers or lists of numbers (the plant
    checks names and ranges)."""
    if params is None:
        return None
    if not isinstance(params, dict):
        raise FaultSetError(rid, f"{what}: field 'params': must be an object of failure parameters, got {params!r}")
    for key, value in params.items():
        values = value if isinstance(value, list) else [value]
        if not values or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                                 for v in values):
            raise FaultSetError(rid, f"{what}: field 'params.{key}': must be a finite number or a list of them, "
                                     f"got {value!r}")
    return dict(params)


def encode_fault_set(unit: str, type: str, request_id: str | None = None, *, at_s: float | None = None,
                     params: dict | None = None, instance: int = 0) -> bytes:
    """``fault/set`` payload (compact UTF-8 JSON; unit and type as short names). ValueError for a
    unit, type, time or parameters the plant would refuse to read."""
    request_id = _request_id(request_id, "fault/set")
    try:
        unit, type = fault_unit(unit), fault_type(type)
    except ValueError as exc:
        raise ValueError(f"fault/set: {exc}") from None
    if isinstance(instance, bool) or not isinstance(instance, int) or instance < 0:
        raise ValueError(f"fault/set: instance must be an int >= 0, got {instance!r}")
    obj: dict = {"id": request_id, "unit": unit, "type": type, "instance": instance,
                 "at_s": _check_at_s(at_s, "fault/set", FaultSetError, request_id)}
    checked = _check_params(params, "fault/set", request_id)
    if checked is not None:
        obj["params"] = checked
    return _encode_json_object(obj, "fault/set")


def decode_fault_set(payload: Any) -> FaultSet:
    """The request in a ``fault/set`` payload; :class:`FaultSetError` (with the request id when it
    could be read) saying what is wrong otherwise."""
    obj, rid = _read_request(payload, "fault/set", FaultSetError,
                             {"id", "unit", "type", "instance", "at_s", "params"},
                             "{id, unit, type, instance, at_s, params}")
    names = []
    for key, convert in (("unit", fault_unit), ("type", fault_type)):
        try:
            names.append(convert(obj.get(key)))
        except ValueError as exc:
            raise FaultSetError(rid, f"fault/set: field '{key}': {exc}") from None
    instance = obj.get("instance", 0)
    if isinstance(instance, bool) or not isinstance(instance, int) or instance < 0:
        raise FaultSetError(rid, f"fault/set: field 'instance': must be an int >= 0, got {instance!r}")
    return FaultSet(rid, names[0], names[1], instance, _check_at_s(obj.get("at_s"), "fault/set", FaultSetError, rid),
                    _check_params(obj.get("params"), "fault/set", rid))


def encode_fault_ack(ack: FaultAck) -> bytes:
    """``fault/ack`` payload (compact UTF-8 JSON)."""
    if ack.status not in FAULT_ACK_STATUSES:
        raise ValueError(f"fault/ack status must be one of {FAULT_ACK_STATUSES}, got {ack.status!r}")
    return _encode_json_object({"id": ack.request_id, "status": ack.status, "reason": ack.reason,
                                "sim_time_us": int(ack.sim_time_us), "unit": ack.unit, "type": ack.type},
                               "fault/ack")


def decode_fault_ack(payload: Any) -> FaultAck:
    """The acknowledgement in a ``fault/ack`` payload; ValueError unless well formed."""
    obj = _decode_json_object(payload, "fault/ack")
    rid, status, reason, t = obj.get("id"), obj.get("status"), obj.get("reason"), obj.get("sim_time_us")
    unit, type_ = obj.get("unit"), obj.get("type")
    if not (rid is None or isinstance(rid, str)) or status not in FAULT_ACK_STATUSES \
            or not (reason is None or isinstance(reason, str)) or not _is_sim_time_us(t) \
            or not (unit is None or unit in FAULT_UNITS) or not (type_ is None or type_ in FAULT_TYPES):
        raise ValueError(f"fault/ack payload is not {{id, status, reason, sim_time_us, unit, type}}: {obj!r}")
    return FaultAck(rid, status, reason, t, unit, type_)


# -- lockstep hold (sim/hold, sim/held) ----------------------------------------------------------

SIM_HELD_STATUSES = ("scheduled", "held", "resumed", "rejected")


@dataclass(frozen=True, slots=True)
class SimHold:
    """One ``sim/hold`` request: hold at ``at_s`` (plant sim time [s]; None: now), or ``resume``."""

    request_id: str
    at_s: float | None = None
    resume: bool = False


@dataclass(frozen=True, slots=True)
class SimHeld:
    """The plant's answer to one ``sim/hold`` (``request_id`` None: the request was unreadable)."""

    request_id: str | None
    status: str  # scheduled | held | resumed | rejected
    reason: str | None
    sim_time_us: int


def encode_sim_hold(request_id: str | None = None, *, at_s: float | None = None, resume: bool = False) -> bytes:
    """``sim/hold`` payload: ``{"id", "at_s"}`` (hold) or ``{"id", "resume": true}`` (resume)."""
    request_id = _request_id(request_id, "sim/hold")
    if resume:
        if at_s is not None:
            raise ValueError("sim/hold: a resume has no at_s")
        return _encode_json_object({"id": request_id, "resume": True}, "sim/hold")
    return _encode_json_object({"id": request_id, "at_s": _check_at_s(at_s, "sim/hold", SimHoldError, request_id)},
                               "sim/hold")


def decode_sim_hold(payload: Any) -> SimHold:
    """The request in a ``sim/hold`` payload; :class:`SimHoldError` saying what is wrong otherwise."""
    obj, rid = _read_request(payload, "sim/hold", SimHoldError, {"id", "at_s", "resume"}, "{id, at_s} or {id, resume}")
    resume = obj.get("resume", False)
    if not isinstance(resume, bool):
        raise SimHoldError(rid, f"sim/hold: field 'resume': must be true or false, got {resume!r}")
    at_s = _check_at_s(obj.get("at_s"), "sim/hold", SimHoldError, rid)
    if resume and at_s is not None:
        raise SimHoldError(rid, "sim/hold: field 'at_s': a resume has no at_s")
    return SimHold(rid, at_s, resume)


def encode_sim_held(held: SimHeld) -> bytes:
    """``sim/held`` payload (compact UTF-8 JSON)."""
    if held.status not in SIM_HELD_STATUSES:
        raise ValueError(f"sim/held status must be one of {SIM_HELD_STATUSES}, got {held.status!r}")
    return _encode_json_object({"id": held.request_id, "status": held.status, "reason": held.reason,
                                "sim_time_us": int(held.sim_time_us)}, "sim/held")


def decode_sim_held(payload: Any) -> SimHeld:
    """The answer in a ``sim/held`` payload; ValueError unless well formed."""
    obj = _decode_json_object(payload, "sim/held")
    rid, status, reason, t = obj.get("id"), obj.get("status"), obj.get("reason"), obj.get("sim_time_us")
    if not (rid is None or isinstance(rid, str)) or status not in SIM_HELD_STATUSES \
            or not (reason is None or isinstance(reason, str)) or not _is_sim_time_us(t):
        raise ValueError(f"sim/held payload is not {{id, status, reason, sim_time_us}}: {obj!r}")
    return SimHeld(rid, status, reason, t)


def close_quietly(*entities: Any) -> None:
    """Undeclare Zenoh subscribers/publishers and close sessions, in the order given.

    Teardown must not fail halfway: an entity whose session is already gone raises, and
    the rest still have to be released. ``None`` entries are skipped.
    """
    for entity in entities:
        if entity is None:
            continue
        release = getattr(entity, "undeclare", None) or entity.close
        try:
            release()
        except Exception:  # noqa: BLE001 (the session may already be closed)
            pass
