"""Zenoh ground network: session configuration, key expressions, payload formats.

Sessions are peers on loopback only: :func:`session_config` refuses any
non-loopback endpoint, turns multicast scouting and gossip off, and listens on
nothing unless told (a default Zenoh peer listens on every interface and
scouts the LAN: never use the defaults). One process listens, the others
connect to it.

Key expressions (:class:`Keys`), ``<id>`` being the vehicle id:

==============================  ====================================================
``sailplane/<id>/radio/down``   a frame the emulated radio delivered to the ground:
                                exactly one MAVLink 2 frame's bytes per sample, as
                                delivered (possibly corrupted by the emulated link: check
                                its CRC)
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
                                current sim time
``sailplane/<id>/link/ack``     the plant's answer to each ``link/set``, UTF-8 JSON
                                object (:func:`encode_link_ack`): applied or rejected,
                                with the reason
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

``link/set`` object: ``{"id": REQUEST_ID, "changes": CHANGES}``, ``REQUEST_ID`` a string
chosen by the sender (unique across senders: the station uses a random prefix) and
``CHANGES`` any ``[link]`` scenario fields, e.g. ``{"light_time_s": 600, "down":
{"bit_error_rate": 1e-6}}``; ``down``/``up`` tables are merged field by field.

``link/ack`` object: ``{"id": REQUEST_ID, "status": "applied" | "rejected", "reason": TEXT
or null, "sim_time_us": T}``, one per ``link/set`` received (``id`` null when the request
was not even readable), published at the plant sim time ``T`` the request was handled.
These are test-harness channels: the flight software never sees them.
"""

from __future__ import annotations

import ipaddress
import re
import socket
import struct
from dataclasses import dataclass, field
from typing import Any, Sequence

import zenoh

from protocols.mavlink import FrameParser, dialect, new_mav

__all__ = [
    "close_quietly",
    "DEFAULT_HIL_ADDRESS",
    "DEFAULT_RADIO_ADDRESS",
    "DEFAULT_VEHICLE_ID",
    "DEFAULT_ZENOH_ENDPOINT",
    "KEY_PREFIX",
    "Keys",
    "check_endpoint",
    "decode_clock",
    "decode_link_ack",
    "decode_link_set",
    "decode_link_stats",
    "decode_truth",
    "encode_clock",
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


def session_config(listen: Sequence[str] = (), connect: Sequence[str] = ()) -> zenoh.Config:
    """Zenoh peer configuration on loopback endpoints, with scouting off.

    Parameters
    ----------
    listen : sequence of str
        Endpoints to listen on, e.g. ``("tcp/127.0.0.1:7447",)``; none by default
        (explicitly: a default peer would listen on all interfaces).
    connect : sequence of str
        Endpoints to connect to (retried in the background until they answer).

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


def _decode_json_object(payload: Any, what: str) -> dict:
    import json

    data = _as_bytes(payload)
    try:
        obj = json.loads(data.decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{what} payload is not UTF-8 JSON: {exc}") from None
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
    """One ``link/set`` request: the sender's id and the ``[link]`` field changes."""

    request_id: str
    changes: dict


LINK_ACK_STATUSES = ("applied", "rejected")


@dataclass(frozen=True, slots=True)
class LinkAck:
    """The plant's answer to one ``link/set`` (``request_id`` None: the request was unreadable)."""

    request_id: str | None
    status: str  # applied | rejected
    reason: str | None
    sim_time_us: int


def encode_link_set(changes: dict, request_id: str | None = None) -> bytes:
    """``link/set`` payload: ``{"id": request_id, "changes": changes}`` as compact UTF-8 JSON
    (a random id if none is given: the sender then cannot match the acknowledgement)."""
    if request_id is None:
        import uuid

        request_id = uuid.uuid4().hex
    if not isinstance(request_id, str) or not request_id:
        raise ValueError(f"link/set request id must be a non-empty string, got {request_id!r}")
    if not isinstance(changes, dict):
        raise ValueError(f"link/set changes must be a JSON object (dict), got {type(changes).__name__}")
    return _encode_json_object({"id": request_id, "changes": changes}, "link/set")


def decode_link_set(payload: Any) -> LinkSet:
    """The request in a ``link/set`` payload; ValueError (saying what is wrong) otherwise.

    The error of a readable request with a bad shape names its id (``LinkSetError.request_id``)
    so that the rejection can be acknowledged to the sender.
    """
    obj = _decode_json_object(payload, "link/set")
    rid = obj.get("id")
    rid = rid if isinstance(rid, str) and rid else None
    if rid is None:
        raise LinkSetError(None, f"link/set: field 'id': must be a non-empty string, got {obj.get('id')!r}")
    extra = sorted(set(obj) - {"id", "changes"})
    if extra:
        raise LinkSetError(rid, f"link/set: field '{extra[0]}': unknown (a request is {{id, changes}})")
    changes = obj.get("changes")
    if not isinstance(changes, dict):
        raise LinkSetError(rid, f"link/set: field 'changes': must be an object of [link] fields, got {changes!r}")
    return LinkSet(rid, changes)


class LinkSetError(ValueError):
    """A ``link/set`` payload that is not a request; ``request_id`` if it could be read."""

    def __init__(self, request_id: str | None, message: str) -> None:
        super().__init__(message)
        self.request_id = request_id


def encode_link_ack(ack: LinkAck) -> bytes:
    """``link/ack`` payload (compact UTF-8 JSON)."""
    if ack.status not in LINK_ACK_STATUSES:
        raise ValueError(f"link/ack status must be one of {LINK_ACK_STATUSES}, got {ack.status!r}")
    return _encode_json_object({"id": ack.request_id, "status": ack.status, "reason": ack.reason,
                                "sim_time_us": int(ack.sim_time_us)}, "link/ack")


def decode_link_ack(payload: Any) -> LinkAck:
    """The acknowledgement in a ``link/ack`` payload; ValueError unless well formed."""
    obj = _decode_json_object(payload, "link/ack")
    rid, status, reason, t = obj.get("id"), obj.get("status"), obj.get("reason"), obj.get("sim_time_us")
    if not (rid is None or isinstance(rid, str)) or status not in LINK_ACK_STATUSES \
            or not (reason is None or isinstance(reason, str)) \
            or not (isinstance(t, int) and not isinstance(t, bool) and t >= 0):
        raise ValueError(f"link/ack payload is not {{id, status, reason, sim_time_us}}: {obj!r}")
    return LinkAck(rid, status, reason, t)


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
