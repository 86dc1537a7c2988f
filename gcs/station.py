"""The ground station core: its own MAVLink connection to the bridge and a Zenoh session.

:class:`Station` is the station's own connection, separate from whatever QGroundControl or
MAVSDK use:

- **MAVLink**: a UDP port it listens on (:attr:`Station.port`); give it to the ground
  bridge as an endpoint (``--endpoint udp:127.0.0.1:PORT``). The bridge sends the downlink
  there and forwards whatever comes back to ``radio/up``. Replies go to the bridge socket
  the downlink came from; before any downlink has arrived (a long light time), call
  :meth:`Station.use_bridge_port` with the bridge's local port for this endpoint (the
  bridge's ``ready`` event lists it) so that commands can go up at once.
- **Zenoh** (loopback, connecting to the plant's endpoint): ``sim/clock`` (the station's
  time base: everything here runs on simulation time), ``link/stats``, and the test-harness
  channels, each request a record that follows the plant's answers:

  - ``link/set`` / ``link/ack``: :meth:`Station.set_link` returns a :class:`LinkRecord`
    (``sent`` → [``scheduled`` →] ``applied`` | ``rejected`` with the plant's reason);
  - ``fault/set`` / ``fault/ack``: :meth:`Station.set_fault` injects a device failure and
    returns a :class:`FaultRecord` (the same states);
  - ``sim/hold`` / ``sim/held``: :meth:`Station.hold` and :meth:`Station.resume` return a
    :class:`HoldRecord` (``sent`` → ``scheduled`` → ``held``; ``resumed``; or ``rejected``).
    While the plant is held no sim time passes; its repeated ``held`` answers tell the
    station's dead-stack guard that it is alive;

  and ``sim/truth`` — **ground truth, for oracles and plots only**; nothing the station
  decides uses it (:attr:`Station.truth`).

  An unanswered request is published again every ``resend_s`` of sim time (at most
  ``max_sends`` times; the plant answers a repeated id again and applies it once), and,
  while the plant is held (sim time stands still), every ``HELD_RESEND_WALL_S`` of wall time
  (a transport retry).

With ``signing_key`` every frame the station sends is MAVLink 2 signed
(:mod:`protocols.signing`); a vehicle started with the same key drops unsigned, wrong-key
and replayed frames. All the station's connections (its own socket, the bridge socket, the
ground-sync stream) share one signing state, and every frame is stamped at least at the
wall clock (:func:`protocols.signing.refresh_timestamp`), so the vehicle's per-stream
window accepts them in order whichever path they took, and so does it when another
station process signs on the same stream. Every repeat of a command is packed and signed
again (a new timestamp): the vehicle's replay check never drops a genuine repeat.

Deep-space commanding (:meth:`Station.send_command`): ``SAILPLANE_COMMAND`` with the
station's own increasing seq (a time-based base, nothing persisted), optionally time-tagged
(absolute ``at_s`` or ``after_s`` relative to receipt, sim seconds), repeated with the same
seq and content every ``resend_s`` of sim time until any ``SAILPLANE_COMMAND_STATUS`` for
it arrives (at most ``max_sends`` times); the vehicle executes a seq once. Seqs are per
sender on the vehicle (:mod:`flight_sw.command_queue`): only statuses addressed to this
station (``target_system`` / ``target_component`` = ``STATION_SYSTEM`` / ``STATION_COMPONENT``,
or 0 from an older vehicle) count, others are counted in :attr:`Station.status_for_others`.
A new station process needs no handshake: its time-based base is above the seqs of the
ones before it, and within the vehicle's ``CMDQ_SEQ_AHEAD`` of them (~2 years). Each
:class:`CommandRecord` moves queued → radiated → received → executed / refused / expired /
rejected_stale, with the station's sim time of each transition.

Flight-software events: each ``SAILPLANE_EVENT`` is decoded with the catalogue shipped in
:mod:`protocols.events` (id -> name, severity, format) into an :class:`EventRecord` in
:attr:`Station.events` (in arrival order); an id the catalogue does not know is kept as
``UNKNOWN_0x....`` and counted in :attr:`Station.events_unknown`. The vehicle repeats its
recent events (``RAD_EVT_N``/``RAD_EVT_HZ``): a copy already received is only counted
(:attr:`Station.events_repeated`); occurrences the link lost show as gaps in the vehicle's
sequence numbers, counted in :attr:`Station.events_lost` until a repeat brings them.
``state().events`` counts them by name (the sequences' ``event.<NAME>`` keys).

Request/response protocols (parameters, missions, COMMAND_LONG, MAVSDK) work only on a
short link: :attr:`Station.interactive` and :meth:`Station.require_interactive` say so
instead of hanging.

:meth:`Station.state` is one typed :class:`gcs.ground.GroundState`, every value with the
sim time it arrived. All accessors are thread-safe; a background thread receives MAVLink, Zenoh callbacks
update the rest. Waiting (:meth:`wait_sim`, :meth:`wait_until`) is in simulation time; wall
time only guards against a dead stack (:class:`StationError`).

gcs never imports sitl or flight_sw.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import secrets
import select
import struct
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

import zenoh

from protocols.events import SEVERITIES, catalogue, decode_args
from protocols.file_delivery import CfdpLimits
from protocols.ground_sync import FAULT_SET, HOLD, LINK_SET
from protocols.link import Link, open_link
from protocols.mavlink import FrameParser, dialect, new_mav
from protocols.signing import refresh_timestamp, sign_outgoing
from gcs.ground import GroundState, LinkState, Reading, TruthState
from gcs.ground_sync import PlantStream, TaggedUplink
from gcs.records import RecordReceiver
from protocols.zenoh_net import (Credentials, Keys, close_quietly, decode_clock, decode_fault_ack, decode_link_ack,
                                 decode_link_stats, decode_sim_held, decode_truth, encode_fault_set, encode_link_set,
                                 encode_sim_hold, fault_type, fault_unit, is_frame_batch, decode_frame_batch,
                                 session_config)

__all__ = ["CommandRecord", "EventRecord", "FaultRecord", "History", "HoldRecord", "LinkRecord", "ParamRecord",
           "Station", "StationError", "mode_name", "resolve_command"]

_d = dialect()


class _Payload:
    """A sample's payload as the Zenoh callbacks read it (``sample.payload``)."""

    __slots__ = ("payload",)

    def __init__(self, payload: bytes) -> None:
        self.payload = payload

#: The station's MAVLink ids (a GCS).
STATION_SYSTEM = 255
STATION_COMPONENT = 190
#: Vehicle ids (the flight software's radio).
VEHICLE_SYSTEM = 1
VEHICLE_COMPONENT = 1
#: One-way latency (s) below which request/response protocols can work.
INTERACTIVE_LATENCY_S = 1.0
#: Wall seconds without a sim/clock advance after which a wait gives up (dead stack).
STALL_WALL_S = 30.0
#: Wall seconds between repeats of an unanswered harness request while the plant is held.
HELD_RESEND_WALL_S = 1.0
MARS_G = 3.72
DEFAULT_MASS_KG = 5.5

_STATE_NAMES = {
    _d.SAILPLANE_COMMAND_STATE_RECEIVED: "received",
    _d.SAILPLANE_COMMAND_STATE_EXECUTED: "executed",
    _d.SAILPLANE_COMMAND_STATE_REFUSED: "refused",
    _d.SAILPLANE_COMMAND_STATE_EXPIRED: "expired",
    _d.SAILPLANE_COMMAND_STATE_REJECTED_STALE: "rejected_stale",
}
FINAL_STATES = ("executed", "refused", "expired", "rejected_stale")
_STATUSTEXT_CMD = re.compile(r"^cmd seq (\d+): (.*)$")


class StationError(RuntimeError):
    """A clear, actionable station failure (not interactive, dead stack, bad argument)."""


def _enum_name(enum: str, value: int, prefix: str = "") -> str:
    entry = _d.enums.get(enum, {}).get(value)
    if entry is None:
        return str(value)
    name = entry.name
    return name[len(prefix):] if prefix and name.startswith(prefix) else name


def mode_name(custom_mode: int) -> str:
    """``GLIDE`` for SAILPLANE_MODE_GLIDE, or the number if unknown."""
    return _enum_name("SAILPLANE_MODE", int(custom_mode), "SAILPLANE_MODE_")


def resolve_command(command: int | str) -> int:
    """A MAV_CMD id from an int or a name (``MAV_CMD_SAILPLANE_SET_MODE`` or ``SAILPLANE_SET_MODE``)."""
    if isinstance(command, bool):
        raise StationError(f"bad command {command!r}")
    if isinstance(command, int):
        if not 0 <= command <= 0xFFFF:
            raise StationError(f"bad command id {command}: MAV_CMD ids are 0..65535")
        return command
    if isinstance(command, str):
        name = command.strip().upper()
        for candidate in (name, "MAV_CMD_" + name):
            value = getattr(_d, candidate, None)
            if candidate.startswith("MAV_CMD_") and isinstance(value, int):
                return value
        raise StationError(f"unknown command {command!r}: use a MAV_CMD name (e.g. SAILPLANE_SET_MODE) or id")
    raise StationError(f"bad command {command!r}: an int MAV_CMD id or a name")


def _mode_value(value: Any) -> float:
    """Allow a mode name as the first parameter of a set-mode command."""
    if isinstance(value, str):
        v = getattr(_d, "SAILPLANE_MODE_" + value.strip().upper(), None)
        if v is None:
            raise StationError(f"unknown mode {value!r}")
        return float(v)
    return float(value)


@dataclass
class CommandRecord:
    """One deep-space command as the station tracks it (sim times in µs of the station's clock)."""

    seq: int
    command: int
    command_name: str
    params: tuple[float, ...]
    time_reference: int
    execute_at_usec: int
    state: str = "queued"
    #: state → station sim time (µs) the record entered it
    times: dict[str, int] = field(default_factory=dict)
    sends: int = 0
    last_send_us: int | None = None
    result: int | None = None
    result_name: str | None = None
    reason: int | None = None
    reason_name: str | None = None
    text: str = ""
    #: vehicle side: sim time the current vehicle state was entered, scheduled execution time
    vehicle_time_us: int | None = None
    vehicle_execute_at_us: int | None = None
    vehicle_received_us: int | None = None
    last_executed_seq: int | None = None
    pending: int | None = None
    statuses: int = 0
    #: count of EXECUTED statuses' distinct vehicle times (1 = executed once)
    executed_times: set = field(default_factory=set)
    gave_up: bool = False

    @property
    def done(self) -> bool:
        return self.state in FINAL_STATES and self.result != _d.MAV_RESULT_IN_PROGRESS

    def time_s(self, state: str) -> float | None:
        t = self.times.get(state)
        return None if t is None else t * 1e-6

    def as_dict(self) -> dict:
        return {"seq": self.seq, "command": self.command, "command_name": self.command_name,
                "params": list(self.params), "state": self.state,
                "times_s": {k: v * 1e-6 for k, v in self.times.items()}, "sends": self.sends,
                "result": self.result_name, "reason": self.reason_name, "text": self.text,
                "vehicle_execute_at_s": None if self.vehicle_execute_at_us is None else self.vehicle_execute_at_us * 1e-6}


@dataclass
class EventRecord:
    """One flight-software event as received: ``name`` from the catalogue (``UNKNOWN_0x....`` if
    it has no such id), ``time_us`` the vehicle's sim time of the occurrence (ms resolution),
    ``received_us`` the station's sim time of arrival, ``text`` the STATUSTEXT the vehicle sent
    right after it (chunks joined), or until that arrives the catalogue format rendered with
    ``args`` (arguments cut to fit the message read as sent)."""

    name: str
    id: int
    seq: int
    time_us: int
    severity: str
    args: dict
    text: str
    received_us: int
    known: bool = True

    def as_dict(self) -> dict:
        return {"name": self.name, "id": self.id, "id_hex": f"0x{self.id:04x}", "seq": self.seq,
                "time_s": self.time_us * 1e-6, "received_s": self.received_us * 1e-6, "severity": self.severity,
                "args": self.args, "text": self.text}


@dataclass
class ParamRecord:
    """One PARAM_SET and its echo: state ``sent`` → ``accepted`` | ``refused`` (echo differs)."""

    name: str
    value: float
    sent_us: int
    state: str = "sent"
    sends: int = 0
    echoed: float | None = None
    echo_us: int | None = None

    @property
    def done(self) -> bool:
        return self.state in ("accepted", "refused")


@dataclass
class _Request:
    """A test-harness request published on Zenoh until the plant answers it."""

    request_id: str
    sent_us: int
    state: str = "sent"
    reason: str | None = None
    sends: int = 0
    last_send_us: int | None = None
    last_send_wall: float | None = field(default=None, repr=False)
    payload: bytes = field(default=b"", repr=False)

    @property
    def answered(self) -> bool:
        """The plant has heard it (any answer): no more repeats."""
        return self.state != "sent"


@dataclass
class LinkRecord(_Request):
    """One ``link/set`` request and the plant's answers: ``sent`` → [``scheduled`` →] ``applied`` |
    ``rejected`` (with the reason)."""

    changes: dict = field(default_factory=dict)
    at_s: float | None = None
    #: plant sim time (µs) of the latest answer (applied / rejected: when it was handled)
    ack_time_us: int | None = None
    #: plant sim time (µs) at which it was scheduled (a request with a future ``at_s``)
    scheduled_time_us: int | None = None

    @property
    def done(self) -> bool:
        return self.state in ("applied", "rejected")


@dataclass
class FaultRecord(_Request):
    """One ``fault/set`` request and the plant's answers: ``sent`` → [``scheduled`` →] ``applied`` |
    ``rejected`` (with the reason). ``unit``/``type`` are the short names."""

    unit: str = ""
    type: str = ""
    at_s: float | None = None
    params: dict | None = None
    #: plant sim time (µs) of the latest answer: for ``applied``, the step whose sample first failed
    ack_time_us: int | None = None
    scheduled_time_us: int | None = None

    @property
    def done(self) -> bool:
        return self.state in ("applied", "rejected")

    def as_dict(self) -> dict:
        return {"id": self.request_id, "unit": self.unit, "type": self.type, "at_s": self.at_s,
                "params": self.params, "state": self.state, "reason": self.reason,
                "applied_s": None if self.state != "applied" or self.ack_time_us is None else self.ack_time_us / 1e6}


@dataclass
class HoldRecord(_Request):
    """One ``sim/hold`` request (``action`` hold or resume) and the plant's answers: a hold goes
    ``sent`` → ``scheduled`` → ``held`` (at ``ack_time_us``, the held step's sim time), a resume
    ``sent`` → ``resumed``; either may be ``rejected`` with the reason."""

    action: str = "hold"
    at_s: float | None = None
    ack_time_us: int | None = None

    @property
    def done(self) -> bool:
        return self.state in (("held", "rejected") if self.action == "hold" else ("resumed", "rejected"))


_HOLD_ORDER = {"sent": 0, "scheduled": 1, "held": 2, "resumed": 3, "rejected": 3}


class History:
    """Samples of (sim time, altitude, airspeed, energy, bank, in_contact) for plots.

    ``t_s`` is the station's sim time when the sample was taken (from the latest telemetry
    and link statistics); ``samples`` is a list of dicts; :meth:`columns` gives lists.
    """

    FIELDS = ("t_s", "altitude_m", "airspeed_m_s", "total_energy_j", "bank_rad", "in_contact")

    def __init__(self, period_s: float = 1.0, limit: int = 1_000_000) -> None:
        self.period_us = int(period_s * 1e6)
        self.limit = limit
        self._samples: list[dict] = []
        self._lock = threading.Lock()
        self._last_us: int | None = None

    def maybe_record(self, t_us: int, sample: dict) -> None:
        with self._lock:
            if self._last_us is not None and 0 <= t_us - self._last_us < self.period_us:
                return
            self._last_us = t_us
            if len(self._samples) < self.limit:
                self._samples.append({"t_s": t_us * 1e-6, **sample})

    @property
    def samples(self) -> list[dict]:
        with self._lock:
            return list(self._samples)

    def columns(self) -> dict[str, list]:
        s = self.samples
        return {k: [x.get(k) for x in s] for k in self.FIELDS}

    def __len__(self) -> int:
        with self._lock:
            return len(self._samples)


class Station:
    """The ground station's own connection; see the module docstring.

    Parameters
    ----------
    zenoh_endpoint : str
        The plant's loopback Zenoh endpoint, e.g. ``tcp/127.0.0.1:7447``.
    vehicle_id : str
        Vehicle whose ``sailplane/<id>/...`` keys are used.
    resend_s : float
        Sim seconds between repeats of an unacknowledged command / parameter set.
    max_sends : int
        Most times one command is radiated.
    heartbeat_s : float
        Sim seconds between the station's GCS HEARTBEATs (the vehicle's link-loss monitor).
    mass_kg : float
        For total energy when no SOARING_STATUS has arrived.
    ground_sync_s : float or None
        Ground sync (:mod:`protocols.ground_sync`, the plant's ``[hil] ground_sync``): the
        station's turnaround in sim seconds (> the plant's ``sim/clock`` period). The station then
        talks to the radio on Zenoh itself (no bridge socket), handles the plant's samples in
        the plant's order, tags everything it sends for its logical time plus the turnaround,
        and grants the plant its next steps; with :meth:`consumer` a sequence's waits pace it.
        None (the default): the bridge socket, on the wall timing of the ground's threads.
    zenoh_credentials : Credentials or None
        Zenoh user/password (:func:`protocols.zenoh_net.load_credentials`) when the plant
        requires authentication; None: none.
    """

    def __init__(self, zenoh_endpoint: str, vehicle_id: str = "sp1", *, resend_s: float = 5.0,
                 max_sends: int = 10, heartbeat_s: float = 1.0, history_period_s: float = 1.0,
                 mass_kg: float = DEFAULT_MASS_KG, signing_key: bytes | None = None,
                 ground_sync_s: float | None = None, zenoh_credentials: Credentials | None = None,
                 records_dir: str | os.PathLike | None = None, file_limits: CfdpLimits | None = None) -> None:
        self.keys = Keys(vehicle_id)
        self.vehicle_id = vehicle_id
        self.zenoh_endpoint = zenoh_endpoint
        self._zconfig = session_config(connect=[zenoh_endpoint], credentials=zenoh_credentials)
        self._zauth = zenoh_credentials is not None
        self.resend_us = int(resend_s * 1e6)
        self.max_sends = int(max_sends)
        self.heartbeat_us = int(heartbeat_s * 1e6)
        self.mass_kg = mass_kg
        self._lock = threading.RLock()
        self._cond = threading.Condition(self._lock)
        self.signing_key = signing_key  # every frame the station sends is signed with it
        self._link = open_link("udp:127.0.0.1:0", listen=True, source_system=STATION_SYSTEM,
                               source_component=STATION_COMPONENT)
        if signing_key is not None:
            sign_outgoing(self._link.mav, signing_key)
        self._signing = self._link.mav.signing  # shared by every connection's MAVLink (one timestamp sequence)
        self._uplink: Link | None = None  # a client link to the bridge's endpoint socket, if known
        self._link_lock = threading.Lock()
        self.port: int = int(self._link.local_port or 0)
        self._sim_us: int | None = None
        self._clock_wall = time.monotonic()
        self._latest: dict[str, tuple[Any, int]] = {}  # name -> (msg, station sim µs)
        self._counts: dict[str, int] = {}
        #: plant samples whose payload did not decode (ValueError), by handler: counted, then dropped
        self._bad_payloads: dict[str, int] = {}
        self._link_stats: dict | None = None
        self._link_stats_us: int | None = None
        self._truth: tuple[Any, int] | None = None  # (HIL_STATE_QUATERNION, station sim µs)
        self.commands: list[CommandRecord] = []
        self._by_seq: dict[int, CommandRecord] = {}
        self.params: list[ParamRecord] = []
        self.link_requests: list[LinkRecord] = []
        self._link_by_id: dict[str, LinkRecord] = {}
        self.fault_requests: list[FaultRecord] = []
        self._fault_by_id: dict[str, FaultRecord] = {}
        self.hold_requests: list[HoldRecord] = []
        self._hold_by_id: dict[str, HoldRecord] = {}
        self._held = False  # the plant said held, and not yet resumed
        self._link_token = f"{os.getpid():x}-{secrets.token_hex(4)}"  # request ids unique across stations
        #: the bridge endpoints (``udp:HOST:PORT``) that ground tools connect to, once known
        self.bridge_endpoints: list[str] = []
        self._param_types: dict[str, int] = {}
        self._param_values: dict[str, float] = {}
        self._next_seq = int(time.time()) & 0x7FFFFFFF or 1  # time-based base: increases across runs
        self.status_for_others = 0  # SAILPLANE_COMMAND_STATUS addressed to another sender: ignored
        self.history = History(history_period_s)
        self._next_hb_us: int | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._session: Any = None
        self._subs: list[Any] = []
        self._set_pub: Any = None
        self._fault_pub: Any = None
        self._hold_pub: Any = None
        self._started = self._closed = False
        self.rx_frames = 0
        self._first_rx_us: int | None = None
        #: flight-software events received (arrival order), and their counts by name
        self.events: list[EventRecord] = []
        self._event_counts: dict[str, int] = {}
        self._last_event_us: int | None = None
        self._last_event_seq: int | None = None
        self.events_unknown = 0  # SAILPLANE_EVENTs whose id the catalogue does not know
        self.events_lost = 0  # occurrences missing from the vehicle's sequence (lost on the link)
        self.events_repeated = 0  # copies of an occurrence already received (the vehicle's repetition)
        self._event_keys: dict[tuple[int, int, int], None] = {}  # (seq, id, time_boot_ms) seen, oldest first
        self._last_event_ms = 0
        self._event_awaiting_text: EventRecord | None = None  # the vehicle sends its STATUSTEXT next
        self._event_chunks: list[str] = []
        # the vehicle's record segments, by file delivery (gcs.records); a temporary folder without records_dir
        self._records_tmp: tempfile.TemporaryDirectory | None = None
        if records_dir is None:
            self._records_tmp = tempfile.TemporaryDirectory(prefix="sailplane-records-")
            records_dir = self._records_tmp.name
        self.records = RecordReceiver(Path(records_dir), file_limits, vehicle_entity=VEHICLE_SYSTEM,
                                      ground_entity=STATION_SYSTEM, target_system=VEHICLE_SYSTEM,
                                      target_component=VEHICLE_COMPONENT)
        # ground sync (None: off): the plant's stream, the tagged uplink, versions and the consumer
        if ground_sync_s is not None and not (math.isfinite(ground_sync_s) and ground_sync_s > 0):
            raise StationError(f"ground_sync_s must be > 0 sim seconds, got {ground_sync_s!r}")
        self._sync_us = None if ground_sync_s is None else int(round(ground_sync_s * 1e6))
        self._sync_stream: PlantStream | None = None
        self._sync_up: TaggedUplink | None = None
        self._sync_mav: Any = None
        self._sync_parser: Any = None
        self._version = 0  # sync: plant samples handled that a sequence's wait may react to
        self._consumer: int | None = None  # sync: the thread whose waits pace the station
        self._parked = -1  # sync: the version that thread last waited at

    # -- lifecycle ----------------------------------------------------------------------

    def start(self) -> Station:
        if self._started:
            return self
        if self._closed:
            raise StationError("station is closed")
        self._started = True
        try:
            self._session = zenoh.open(self._zconfig)
            if self._sync_us is not None:
                self._start_sync()
                return self
            self._subs = [
                self._session.declare_subscriber(self.keys.sim_clock, self._on_clock),
                self._session.declare_subscriber(self.keys.link_stats, self._on_stats),
                self._session.declare_subscriber(self.keys.sim_truth, self._on_truth),
                self._session.declare_subscriber(self.keys.link_ack, self._on_link_ack),
                self._session.declare_subscriber(self.keys.fault_ack, self._on_fault_ack),
                self._session.declare_subscriber(self.keys.sim_held, self._on_sim_held),
            ]
            self._set_pub = self._session.declare_publisher(self.keys.link_set)
            self._fault_pub = self._session.declare_publisher(self.keys.fault_set)
            self._hold_pub = self._session.declare_publisher(self.keys.sim_hold)
            self._thread = threading.Thread(target=self._run, name="station", daemon=True)
            self._thread.start()
        except BaseException:
            self.close()
            raise
        return self

    def _start_sync(self) -> None:
        """Ground sync: the plant's tagged keys into one ordered stream, radio/up tagged (in start())."""
        session, keys = self._session, self.keys
        self._sync_stream = stream = PlantStream()
        self._subs = [session.declare_subscriber(key, stream.callback(name)) for name, key in (
            ("clock", keys.sim_clock), ("down", keys.radio_down), ("stats", keys.link_stats),
            ("link_ack", keys.link_ack), ("fault_ack", keys.fault_ack), ("held", keys.sim_held))]
        self._subs.append(session.declare_subscriber(keys.sim_truth, self._on_truth))
        pub = session.declare_publisher(keys.radio_up, congestion_control=zenoh.CongestionControl.BLOCK)
        self._set_pub = self._fault_pub = self._hold_pub = pub  # requests go up the same stream
        assert self._sync_us is not None
        self._sync_up = TaggedUplink(pub, self._sync_us, lambda: self._sim_us or 0)
        self._sync_mav = new_mav(STATION_SYSTEM, STATION_COMPONENT)
        self._sync_mav.file = self._sync_up
        if self.signing_key is not None:
            self._sync_mav.signing = self._signing
        self._sync_parser = FrameParser(new_mav(STATION_SYSTEM, STATION_COMPONENT))
        self._thread = threading.Thread(target=self._run_synced, name="station-sync", daemon=True)
        self._thread.start()

    @property
    def ground_sync(self) -> bool:
        return self._sync_us is not None

    @contextlib.contextmanager
    def consumer(self) -> Any:
        """Ground sync: while in this context, the calling thread's waits pace the station.

        After each plant sample a wait may react to (``sim/clock``, an answer to a request), the
        station goes on only once this thread waits again (or leaves the context), so whatever
        it sends in between is tagged with that sample's time. Without ground sync: nothing.
        """
        me = threading.get_ident()
        with self._cond:
            if self._consumer not in (None, me):
                raise StationError("another thread already paces this station")
            previous, self._consumer = self._consumer, me
        try:
            yield self
        finally:
            with self._cond:
                self._consumer = previous
                self._cond.notify_all()

    def sync_counters(self) -> dict | None:
        """Ground sync's counters (None without it): the plant stream's, what went up by kind,
        the last grant (µs)."""
        stream, up = self._sync_stream, self._sync_up
        if stream is None or up is None:
            return None
        return {**stream.counters(), "sent": dict(up.sent), "last_grant_us": up.last_grant_us,
                "turnaround_s": (self._sync_us or 0) * 1e-6}

    def _park(self, version: int) -> None:
        """The consumer thread waits, having seen ``version`` (caller holds the lock)."""
        if self._consumer == threading.get_ident() and version > self._parked:
            self._parked = version
            self._cond.notify_all()

    def _run_synced(self) -> None:
        """Ground sync: handle the plant's samples in its order; grant after each clock sample."""
        stream, up = self._sync_stream, self._sync_up
        assert stream is not None and up is not None
        handlers: dict[str, Callable[[Any], None]] = {
            "clock": self._on_clock, "stats": self._on_stats, "link_ack": self._on_link_ack,
            "fault_ack": self._on_fault_ack, "held": self._on_sim_held, "down": self._on_down}
        last_clock_us = -1
        while not self._stop.is_set():
            item = stream.next(0.1)
            if item is None:
                continue
            name, payload, t_us = item
            with self._cond:
                if self._closed:
                    break
                if self._sim_us is None or t_us > self._sim_us:
                    self._sim_us = t_us
                if name == "clock" and t_us > last_clock_us:
                    # sim time advanced: the plant is alive (the dead-stack guard of the waits). Set
                    # here: _on_clock sees _sim_us already at t_us and would not count it.
                    self._clock_wall = time.monotonic()
                if name == "clock" and t_us <= last_clock_us:
                    # the plant repeating its latest clock sample while it waits at its gate (or
                    # is held): the grant again, in case it was lost (it may have gone out before
                    # Zenoh's route to the plant existed); nothing new for a wait
                    self._clock_wall = time.monotonic()
                    up.grant(last_clock_us, again=True)
                    continue
                handlers[name](_Payload(payload))
                if name in ("down", "stats"):
                    continue  # a wait reacts at the next clock sample
                if name == "clock":
                    last_clock_us = t_us
                    self._timers()
                self._version += 1
                self._cond.notify_all()
                while self._consumer is not None and self._parked < self._version and not self._closed:
                    self._cond.wait(0.5)
                if name == "clock":
                    up.grant(t_us)

    def _on_down(self, sample: Any) -> None:
        """Ground sync: one radio/down frame or frame batch (caller holds the lock, ``_sim_us`` its
        delivery time). A batch's container defect is counted (``bad_payloads["down"]``); its
        frames before the defect are kept."""
        payload = bytes(sample.payload)
        if is_frame_batch(payload):
            frames, defect = decode_frame_batch(payload)
            if defect is not None:
                self._bad_payload("down")
        else:
            frames = [payload]
        for frame in frames:
            for msg in self._sync_parser.feed_datagram(frame):
                self._handle(msg)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._sync_stream is not None:
            self._sync_stream.close()
        if self._thread is not None:
            self._thread.join(5.0)
        close_quietly(*self._subs, self._set_pub, self._fault_pub, self._hold_pub, self._session)
        self._subs.clear()
        with self._link_lock:
            self._link.close()
            if self._uplink is not None:
                self._uplink.close()
        with self._cond:
            self._cond.notify_all()
        if self._records_tmp is not None:
            self._records_tmp.cleanup()

    def __enter__(self) -> Station:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def use_bridge_port(self, port: int, host: str = "127.0.0.1") -> None:
        """Send the uplink to the bridge's socket for this endpoint now, before any downlink.

        The bridge accepts an endpoint's replies on the socket it sends that endpoint's
        downlink from (its ``ready`` event: ``endpoints[i]["local_port"]``). Without this,
        the station learns that socket from the first downlink datagram.
        """
        link = open_link(f"udp:{host}:{int(port)}", listen=False, source_system=STATION_SYSTEM,
                         source_component=STATION_COMPONENT)
        if self.signing_key is not None:
            link.mav.signing = self._signing
        with self._link_lock:
            old, self._uplink = self._uplink, link
        if old is not None:
            old.close()

    def use_bridge(self, stack: Any) -> None:
        """:meth:`use_bridge_port` from a :class:`gcs.up.Stack` whose bridge serves this station
        (with ground sync nothing: the station is on Zenoh itself)."""
        if self._sync_us is not None:
            return
        ready = stack.bridge.last_event("ready") if stack.bridge is not None else None
        self.bridge_endpoints = [ep["address"] for ep in (ready or {}).get("endpoints", [])
                                 if isinstance(ep, dict) and isinstance(ep.get("address"), str)]
        for ep in (ready or {}).get("endpoints", []):
            if ep.get("address") == f"udp:127.0.0.1:{self.port}":
                self.use_bridge_port(ep["local_port"])
                return
        raise StationError(f"the stack's bridge does not serve udp:127.0.0.1:{self.port}")

    # -- accessors ------------------------------------------------------------------------

    @property
    def sim_time_us(self) -> int:
        """Latest ``sim/clock`` (µs); 0 before the first sample."""
        with self._lock:
            return self._sim_us or 0

    @property
    def sim_time_s(self) -> float:
        return self.sim_time_us * 1e-6

    def latest(self, msg_name: str) -> Any:
        """The latest decoded message of that type (e.g. ``"HEARTBEAT"``), or None."""
        with self._lock:
            entry = self._latest.get(msg_name.upper())
            return entry[0] if entry else None

    def latest_time_us(self, msg_name: str) -> int | None:
        """Station sim time at which the latest message of that type arrived."""
        with self._lock:
            entry = self._latest.get(msg_name.upper())
            return entry[1] if entry else None

    def count(self, msg_name: str) -> int:
        with self._lock:
            return self._counts.get(msg_name.upper(), 0)

    def _bad_payload(self, what: str) -> None:
        with self._lock:
            self._bad_payloads[what] = self._bad_payloads.get(what, 0) + 1

    @property
    def bad_payloads(self) -> dict[str, int]:
        """Plant samples dropped because their payload did not decode, by kind (``clock``, ``stats``,
        ``truth``, ``link_ack``, ``fault_ack``, ``sim_held``; ``down``: a broken frame batch)."""
        with self._lock:
            return dict(self._bad_payloads)

    @property
    def link_stats(self) -> dict | None:
        with self._lock:
            return self._link_stats

    @property
    def truth(self) -> Any:
        """GROUND TRUTH (plant's HIL_STATE_QUATERNION from ``sim/truth``): for oracles and plots only."""
        with self._lock:
            return None if self._truth is None else self._truth[0]

    @property
    def one_way_latency_s(self) -> float | None:
        with self._lock:
            return _one_way_latency(self._link_stats)

    @property
    def in_contact(self) -> bool | None:
        with self._lock:
            s = self._link_stats
            return None if s is None else bool(s.get("in_contact"))

    @property
    def interactive(self) -> bool:
        """True if request/response protocols can work: in contact and one-way latency < 1 s."""
        with self._lock:
            s = self._link_stats
            if s is None:
                return False
            lat = _one_way_latency(s)
            return bool(s.get("in_contact")) and lat is not None and lat < INTERACTIVE_LATENCY_S

    def require_interactive(self, what: str, *, wait_stats_s: float = 5.0) -> None:
        """Raise :class:`StationError` unless :attr:`interactive` (waits briefly for the first link/stats)."""
        deadline = time.monotonic() + wait_stats_s
        with self._cond:
            while self._link_stats is None and not self._closed and time.monotonic() < deadline:
                self._park(self._version)
                self._cond.wait(0.1)
            s = self._link_stats
        if s is None:
            raise StationError(f"{what} needs the interactive link; no link/stats received yet "
                               f"(is the plant running with --radio?): use the deep-space path")
        lat = _one_way_latency(s)
        if lat is None or lat >= INTERACTIVE_LATENCY_S:
            raise StationError(f"{what} needs the interactive link; one-way latency is {lat:g} s: "
                               f"use the deep-space path")
        if not s.get("in_contact"):
            raise StationError(f"{what} needs the interactive link; the link is out of contact: "
                               f"use the deep-space path")

    def state(self) -> GroundState:
        """Everything the station knows now, each value with the sim time its message arrived
        (telemetry is as old as the downlink latency) and the message's name."""
        with self._lock:
            now_s = (self._sim_us or 0) * 1e-6
            out: dict[str, Any] = {}

            def newest(*names: str) -> tuple[str, Any, int] | None:
                best = None
                for n in names:
                    e = self._latest.get(n)
                    if e is not None and (best is None or e[1] >= best[2]):
                        best = (n, e[0], e[1])
                return best

            def put(key: str, value: Any, src: str, t_us: int) -> None:
                if value is not None:
                    out[key] = Reading(value, t_us * 1e-6, src)

            m = newest("HEARTBEAT", "HIGH_LATENCY2", "SOARING_STATUS")
            if m is not None:
                put("mode", mode_name(m[1].mode if m[0] == "SOARING_STATUS" else m[1].custom_mode), m[0], m[2])
            a = newest("GLOBAL_POSITION_INT", "HIGH_LATENCY2", "VFR_HUD")
            alt = None
            if a is not None:
                alt = {"GLOBAL_POSITION_INT": lambda x: x.alt * 1e-3, "HIGH_LATENCY2": lambda x: float(x.altitude),
                       "VFR_HUD": lambda x: float(x.alt)}[a[0]](a[1])
                put("altitude_m", alt, a[0], a[2])
            # HIGH_LATENCY2 carries airspeed in 0.2 m/s steps up to 51 m/s (uint8): it is the
            # source only without a VFR_HUD of the last 5 s, and a saturated 255 is no value
            vf = self._latest.get("VFR_HUD")
            v = None if vf is None else ("VFR_HUD", vf[0], vf[1])
            hl = self._latest.get("HIGH_LATENCY2")
            if hl is not None and hl[0].airspeed < 255 and (v is None or hl[1] - v[2] > 5_000_000):
                v = ("HIGH_LATENCY2", hl[0], hl[1])
            va = None
            if v is not None:
                va = float(v[1].airspeed) if v[0] == "VFR_HUD" else v[1].airspeed / 5.0
                put("airspeed_m_s", va, v[0], v[2])
            e = self._latest.get("SOARING_STATUS")
            if e is not None and (a is None or e[1] >= a[2] - 2_000_000):
                put("total_energy_j", float(e[0].total_energy), "SOARING_STATUS", e[1])
            elif alt is not None and va is not None and a is not None and v is not None:
                put("total_energy_j", self.mass_kg * (MARS_G * alt + 0.5 * va * va), "computed", max(a[2], v[2]))
            r = self._latest.get("ATTITUDE")
            if r is not None:
                put("bank_rad", float(r[0].roll), "ATTITUDE", r[1])
                put("bank_deg", math.degrees(r[0].roll), "ATTITUDE", r[1])
            stats, t = self._link_stats, self._link_stats_us or 0
            if stats is not None:
                link = LinkState.from_stats(stats)
                out["link"] = Reading(link, t * 1e-6, "link/stats")
                put("in_contact", link.in_contact, "link/stats", t)
                put("one_way_latency_s", link.one_way_latency_s, "link/stats", t)
                put("down_queue_frames", link.down_queue_frames, "link/stats", t)
                put("up_queue_frames", link.up_queue_frames, "link/stats", t)
                put("interactive", bool(link.in_contact) and link.one_way_latency_s is not None
                    and link.one_way_latency_s < INTERACTIVE_LATENCY_S, "link/stats", t)
            st = self._latest.get("SAILPLANE_COMMAND_STATUS")
            if st is not None and (hl is None or st[1] >= hl[1]):
                put("commands_pending", int(st[0].pending), "SAILPLANE_COMMAND_STATUS", st[1])
            elif hl is not None:
                put("commands_pending", int(hl[0].custom0), "HIGH_LATENCY2", hl[1])
            if st is not None and st[0].last_executed_seq != 0xFFFFFFFF:
                put("last_executed_seq", int(st[0].last_executed_seq), "SAILPLANE_COMMAND_STATUS", st[1])
            so = self._latest.get("SOARING_STATUS")
            if so is not None:
                for key, fld in (("wind_gradient_per_s", "wind_gradient"), ("planned_gain_j", "planned_gain"),
                                 ("measured_gain_j", "measured_gain"), ("cycle_index", "cycle_index"),
                                 ("cycle_phase", "cycle_phase")):
                    value = getattr(so[0], fld)
                    if isinstance(value, float) and not math.isfinite(value):
                        value = None
                    put(key, value, "SOARING_STATUS", so[1])
            mc = self._latest.get("MISSION_CURRENT")
            if mc is not None:
                put("mission_seq", int(mc[0].seq), "MISSION_CURRENT", mc[1])
                put("mission_total", int(mc[0].total), "MISSION_CURRENT", mc[1])
            if self._first_rx_us is not None:
                out["events"] = Reading(dict(self._event_counts), (self._last_event_us or self._first_rx_us) * 1e-6,
                                        "SAILPLANE_EVENT")
            summary = self.records.summary()
            if summary.status_time_s is not None:
                out["records"] = Reading(summary, summary.status_time_s, "SAILPLANE_RECORD_STATUS")
            if self._truth is not None:
                truth_msg, truth_us = self._truth
                try:
                    out["truth"] = Reading(TruthState.from_message(truth_msg), truth_us * 1e-6, "sim/truth")
                except (TypeError, ValueError):
                    pass
            return GroundState(sim_time_s=now_s, **out)

    # -- commands ---------------------------------------------------------------------------

    def send_command(self, command: int | str, params: Iterable[Any] = (), *, at_s: float | None = None,
                     after_s: float | None = None, resend_s: float | None = None,
                     max_sends: int | None = None) -> CommandRecord:
        """Queue a deep-space SAILPLANE_COMMAND; returns its record (updated in place).

        ``at_s``: absolute sim time to execute; ``after_s``: delay after the vehicle receives it;
        neither: on receipt. Repeated with the same seq every ``resend_s`` sim seconds until a
        status for it arrives, at most ``max_sends`` times.
        """
        if at_s is not None and after_s is not None:
            raise StationError("give at_s or after_s, not both")
        cmd = resolve_command(command)
        p = list(params)
        if len(p) > 7:
            raise StationError(f"a command has at most 7 parameters, got {len(p)}")
        if p and cmd in (getattr(_d, "MAV_CMD_SAILPLANE_SET_MODE", -1),):
            p[0] = _mode_value(p[0])
        try:
            values = tuple(float(x) for x in p) + (0.0,) * (7 - len(p))
        except (TypeError, ValueError) as exc:
            raise StationError(f"bad command parameters {params!r}: {exc}") from None
        if at_s is not None:
            if not math.isfinite(at_s) or at_s < 0:
                raise StationError(f"at_s must be a sim time >= 0, got {at_s!r}")
            ref, at_us = _d.SAILPLANE_TIME_REFERENCE_ABSOLUTE_SIM_TIME, max(1, int(round(at_s * 1e6)))
        elif after_s is not None:
            if not math.isfinite(after_s) or after_s < 0:
                raise StationError(f"after_s must be >= 0, got {after_s!r}")
            ref, at_us = _d.SAILPLANE_TIME_REFERENCE_RELATIVE_TO_RECEIPT, int(round(after_s * 1e6))
        else:
            ref, at_us = _d.SAILPLANE_TIME_REFERENCE_ABSOLUTE_SIM_TIME, 0
        name = _enum_name("MAV_CMD", cmd, "MAV_CMD_")
        with self._lock:
            seq = self._next_seq
            self._next_seq = (self._next_seq + 1) & 0xFFFFFFFF
            rec = CommandRecord(seq, cmd, name, values, ref, at_us)
            rec._resend_us = self.resend_us if resend_s is None else int(resend_s * 1e6)  # type: ignore[attr-defined]
            rec._max_sends = self.max_sends if max_sends is None else int(max_sends)  # type: ignore[attr-defined]
            rec.times["queued"] = self._sim_us or 0
            self.commands.append(rec)
            self._by_seq[seq] = rec
            self._radiate(rec)
            self._cond.notify_all()
        return rec

    def resend(self, rec: CommandRecord) -> None:
        """Radiate ``rec`` again now: same seq, same content (the vehicle executes it at most once)."""
        with self._lock:
            if rec.seq not in self._by_seq:
                raise StationError(f"seq {rec.seq} is not one of this station's commands")
            self._radiate(rec)

    def command(self, seq: int) -> CommandRecord | None:
        with self._lock:
            return self._by_seq.get(seq)

    def _radiate(self, rec: CommandRecord) -> None:
        """Hand the command to the uplink (caller holds the lock)."""
        msg = _d.MAVLink_sailplane_command_message(
            VEHICLE_SYSTEM, 0, rec.seq, rec.execute_at_usec, rec.time_reference, rec.command, *rec.params)
        if self._send(msg):
            now = self._sim_us or 0
            rec.sends += 1
            rec.last_send_us = now
            if rec.state == "queued":
                rec.state = "radiated"
                rec.times["radiated"] = now

    def _send(self, msg: Any) -> bool:
        """Send to the bridge (ground sync: to radio/up, tagged); False if there is nowhere to send yet."""
        with self._link_lock:
            if self._closed:
                return False
            if self._sync_mav is not None:
                if self._sim_us is None:
                    return False  # no plant time yet to tag it with
                if self.signing_key is not None:
                    refresh_timestamp(self._sync_mav)
                self._sync_mav.send(msg)
                return True
            link = self._uplink if self._uplink is not None else self._link
            if not link.connected():
                return False
            if self.signing_key is not None:
                refresh_timestamp(link.mav)
            before = link.stats.tx_dropped
            link.send(msg)
            return link.stats.tx_dropped == before

    # -- parameters --------------------------------------------------------------------------

    def set_param(self, name: str, value: float) -> ParamRecord:
        """PARAM_SET; the record becomes ``accepted`` or ``refused`` (echoed value differs) on the echo."""
        if not isinstance(name, str) or not 0 < len(name) <= 16:
            raise StationError(f"bad parameter name {name!r} (1..16 characters)")
        with self._lock:
            rec = ParamRecord(name, float(value), self._sim_us or 0)
            self.params.append(rec)
            self._send_param_set(rec)
        return rec

    def _send_param_set(self, rec: ParamRecord) -> None:
        ptype = self._param_types.get(rec.name, _d.MAV_PARAM_TYPE_REAL32)
        if ptype == _d.MAV_PARAM_TYPE_INT32:
            wire = struct.unpack("<f", struct.pack("<i", int(rec.value)))[0]
        else:
            ptype, wire = _d.MAV_PARAM_TYPE_REAL32, rec.value
        msg = _d.MAVLink_param_set_message(VEHICLE_SYSTEM, VEHICLE_COMPONENT, rec.name.encode("ascii"), wire, ptype)
        if self._send(msg):
            rec.sends += 1
            rec._last_us = self._sim_us or 0  # type: ignore[attr-defined]

    def param_value(self, name: str) -> float | None:
        """Last PARAM_VALUE seen for that name (decoded)."""
        with self._lock:
            return self._param_values.get(name)

    # -- link ---------------------------------------------------------------------------------

    def set_link(self, *, at_s: float | None = None, **changes: Any) -> LinkRecord:
        """Publish link parameter changes on ``link/set``, applied at the plant's sim time, or at
        sim time ``at_s`` [s]; the returned record becomes ``scheduled`` (a future ``at_s``), then
        ``applied`` or ``rejected`` (with the plant's reason) as the plant's ``link/ack`` arrive."""
        if not changes:
            raise StationError("set_link needs at least one field, e.g. light_time_s=600")
        with self._lock:
            rid = f"{self._link_token}-{len(self.link_requests) + 1}"
            try:
                payload = encode_link_set(changes, rid, at_s)
            except (TypeError, ValueError) as exc:
                raise StationError(f"bad link change {changes!r}: {exc}") from None
            if self._set_pub is None:
                raise StationError("station not started")
            rec = LinkRecord(rid, self._sim_us or 0, changes=dict(changes), at_s=at_s, payload=payload)
            self.link_requests.append(rec)
            self._link_by_id[rid] = rec
            self._publish_request(self._set_pub, rec)
        return rec

    def set_fault(self, unit: str, type: str, at_s: float | None = None,
                  params: dict | None = None) -> FaultRecord:
        """Inject a device failure (``fault/set``): ``unit`` gyro, accel, baro, airspeed or nav and
        ``type`` ok (clear), off, stuck, garbage, wrong, slow, delayed or intermittent (short or
        MAVLink FAILURE_UNIT_* / FAILURE_TYPE_* names), at the plant's sim time or at ``at_s`` [s],
        ``params`` overriding the type's defaults. The record becomes ``scheduled`` (a future
        ``at_s``), then ``applied`` or ``rejected`` (the plant's reason) as ``fault/ack`` arrive.
        StationError for a unit, type or time that cannot be sent."""
        with self._lock:
            if self._fault_pub is None:
                raise StationError("station not started")
            rid = f"{self._link_token}-f{len(self.fault_requests) + 1}"
            try:
                short_unit, short_type = fault_unit(unit), fault_type(type)
                payload = encode_fault_set(short_unit, short_type, rid, at_s=at_s, params=params)
            except (TypeError, ValueError) as exc:
                raise StationError(f"bad fault {unit!r} {type!r}: {exc}") from None
            rec = FaultRecord(rid, self._sim_us or 0, unit=short_unit, type=short_type, at_s=at_s,
                              params=None if params is None else dict(params), payload=payload)
            self.fault_requests.append(rec)
            self._fault_by_id[rid] = rec
            self._publish_request(self._fault_pub, rec)
        return rec

    def hold(self, at_s: float | None = None, *, wait: bool = False,
             wall_guard_s: float | None = None) -> HoldRecord:
        """Hold the plant's lockstep when its sim time reaches ``at_s`` [s] (None: now) on ``sim/hold``;
        the record becomes ``scheduled`` then ``held`` (``ack_time_us``: the held step) or ``rejected``.
        ``wait``: return once it is held or rejected (sim time runs up to ``at_s``)."""
        rec = self._hold_request("hold", at_s)
        if wait:
            self.wait_until(lambda s: rec.done, None, wall_guard_s=wall_guard_s, _what=f"hold({at_s})")
        return rec

    def resume(self, *, wait: bool = False, wall_guard_s: float | None = None) -> HoldRecord:
        """Resume a held plant (or cancel a scheduled hold) on ``sim/hold``; the record becomes
        ``resumed`` or ``rejected`` (not held). ``wait``: return once answered."""
        rec = self._hold_request("resume", None)
        if wait:
            self.wait_until(lambda s: rec.done, None, wall_guard_s=wall_guard_s, _what="resume()")
        return rec

    @property
    def held(self) -> bool:
        """True while the plant reports its lockstep held (no sim time passes)."""
        with self._lock:
            return self._held

    def _hold_request(self, action: str, at_s: float | None) -> HoldRecord:
        with self._lock:
            if self._hold_pub is None:
                raise StationError("station not started")
            rid = f"{self._link_token}-h{len(self.hold_requests) + 1}"
            try:
                payload = encode_sim_hold(rid, at_s=at_s, resume=action == "resume")
            except (TypeError, ValueError) as exc:
                raise StationError(f"bad hold time {at_s!r}: {exc}") from None
            rec = HoldRecord(rid, self._sim_us or 0, action=action, at_s=at_s, payload=payload)
            self.hold_requests.append(rec)
            self._hold_by_id[rid] = rec
            self._publish_request(self._hold_pub, rec)
        return rec

    def _publish_request(self, pub: Any, rec: _Request) -> None:
        """Publish (again) a harness request (caller holds the lock); the plant applies an id once and
        answers a repeat with its latest answer, so a request lost before the Zenoh route existed
        is simply sent again."""
        if pub is None or self._closed:
            return
        if self._sync_up is not None:
            kind = LINK_SET if isinstance(rec, LinkRecord) else FAULT_SET if isinstance(rec, FaultRecord) else HOLD
            self._sync_up.put(kind, rec.payload)
        else:
            pub.put(rec.payload)
        rec.sends += 1
        rec.last_send_us = self._sim_us or 0
        rec.last_send_wall = time.monotonic()

    def _resend_due(self, rec: _Request, now: int) -> bool:
        """An unanswered request is due again: ``resend_s`` of sim time, or (plant held) of wall time."""
        if rec.answered or rec.sends >= self.max_sends or rec.last_send_us is None or self._sync_up is not None:
            return False  # (ground sync: radio/up is one ordered, reliable stream)
        if now - rec.last_send_us >= self.resend_us or rec.last_send_us > now:
            return True
        return self._held and rec.last_send_wall is not None \
            and time.monotonic() - rec.last_send_wall >= HELD_RESEND_WALL_S

    # -- waiting --------------------------------------------------------------------------------

    def wait_sim(self, seconds: float, *, wall_guard_s: float | None = None) -> int:
        """Block until sim time advanced by ``seconds``; returns the sim time (µs)."""
        span_us = int(seconds * 1e6)
        target: list[int] = []  # from the first clock sample: before it, no sim time has passed

        def reached(s: Station) -> bool:
            now = s._sim_us
            if now is None:
                return False
            if not target:
                target.append(now + span_us)
            return now >= target[0]

        self.wait_until(reached, timeout_sim_s=None, wall_guard_s=wall_guard_s, _what=f"wait_sim({seconds:g})")
        return self.sim_time_us

    def _no_peer_hint(self) -> str:
        """Why a dead-looking stack may be unreachable: no Zenoh peer at all (a plant that
        requires credentials refuses a station without them, or with others)."""
        try:
            peers = len(list(self._session.info.peers_zid())) if self._session is not None else 0
        except Exception:  # noqa: BLE001 (a closed session: the caller reports what it knows)
            return ""
        if peers:
            return ""
        why = "it refused this station's credentials" if self._zauth else \
            "it requires credentials (--zenoh-auth) and this station has none"
        return f" (no Zenoh peer on {self.zenoh_endpoint}: nothing listens there, or {why})"

    def wait_until(self, predicate: Callable[[Station], Any], timeout_sim_s: float | None, *,
                   wall_guard_s: float | None = None, _what: str = "wait_until") -> bool:
        """Evaluate ``predicate(station)`` on every update until true (True) or ``timeout_sim_s`` of
        SIM time passed (False). Raises :class:`StationError` if the stack looks dead: sim time
        stalled for STALL_WALL_S wall seconds, or ``wall_guard_s`` wall seconds elapsed."""
        if not self._started or self._closed:
            raise StationError(f"{_what}: station not started")
        wall0 = time.monotonic()
        span_us = None if timeout_sim_s is None else int(timeout_sim_s * 1e6)
        end: int | None = None  # from the first clock sample: before it, no sim time has passed
        while True:
            version = self._version  # ground sync: the state the predicate sees (the station waits for us)
            if predicate(self):
                return True
            with self._cond:
                now = self._sim_us
                if end is None and span_us is not None and now is not None:
                    end = now + span_us
                if end is not None and now is not None and now >= end:
                    return False
                consumer = self._consumer == threading.get_ident()
                while True:
                    wall = time.monotonic()
                    if wall_guard_s is not None and wall - wall0 > wall_guard_s:
                        raise StationError(f"{_what}: wall guard of {wall_guard_s:g} s hit at sim time "
                                           f"{(now or 0) * 1e-6:.1f} s: is the stack alive?{self._no_peer_hint()}")
                    if wall - max(self._clock_wall, wall0) > STALL_WALL_S:
                        raise StationError(f"{_what}: sim/clock has not advanced for {STALL_WALL_S:g} s of "
                                           f"wall time (last {(now or 0) * 1e-6:.1f} s): the plant stopped or "
                                           f"is not reachable on {self.zenoh_endpoint}{self._no_peer_hint()}")
                    if self._closed:
                        raise StationError(f"{_what}: station closed")
                    if not consumer:
                        self._cond.wait(0.05)
                        break
                    # ground sync: look again only at the next version (the station then waits
                    # for us); between versions it is still handling the samples that lead to it
                    self._park(version)
                    if self._version != version:
                        break
                    self._cond.wait(0.05)

    # -- background -----------------------------------------------------------------------------

    def _run(self) -> None:
        fd = self._link.fileno()
        while not self._stop.is_set():
            try:
                select.select([fd], [], [], 0.02)
            except (OSError, ValueError):
                break
            with self._link_lock:
                if self._closed:
                    break
                msgs = self._link.recv(0.0)
            if msgs:
                with self._cond:
                    for msg in msgs:
                        self._handle(msg)
                    self._cond.notify_all()
            with self._cond:
                self._timers()

    def _timers(self) -> None:
        now = self._sim_us
        if now is None:
            return
        if self.heartbeat_us > 0 and (self._next_hb_us is None or now >= self._next_hb_us
                                      or self._next_hb_us - now > self.heartbeat_us):
            if self._send(_d.MAVLink_heartbeat_message(_d.MAV_TYPE_GCS, _d.MAV_AUTOPILOT_INVALID, 0, 0,
                                                       _d.MAV_STATE_ACTIVE, 3)):
                self._next_hb_us = now - now % self.heartbeat_us + self.heartbeat_us
        for rec in self.commands:
            if rec.state == "queued":
                self._radiate(rec)
            elif rec.state == "radiated" and rec.last_send_us is not None:
                if rec.sends >= rec._max_sends:  # type: ignore[attr-defined]
                    rec.gave_up = True
                elif now - rec.last_send_us >= rec._resend_us:  # type: ignore[attr-defined]
                    self._radiate(rec)
        for pub, records in ((self._set_pub, self.link_requests), (self._fault_pub, self.fault_requests),
                             (self._hold_pub, self.hold_requests)):
            for req in records:
                if self._resend_due(req, now):
                    self._publish_request(pub, req)
        for p in self.params:
            if p.done:
                continue
            last = getattr(p, "_last_us", None)
            if last is None or (p.sends < self.max_sends and now - last >= self.resend_us):
                self._send_param_set(p)
        for pdu_msg in self.records.poll(now):  # the file receiver's ACK, NAK and Finished PDUs
            self._send(pdu_msg)

    def _handle(self, msg: Any) -> None:
        name = msg.get_type()
        if name == "BAD_DATA":
            return
        self.rx_frames += 1
        now = self._sim_us or 0
        if self._first_rx_us is None:
            self._first_rx_us = now
        self._latest[name] = (msg, now)
        self._counts[name] = self._counts.get(name, 0) + 1
        if name == "SAILPLANE_EVENT":
            self._on_event(msg, now)
        elif name != "STATUSTEXT":
            self._event_awaiting_text = None  # the radio sends an event's text right after it, or it was lost
        if name == "SAILPLANE_COMMAND_STATUS":
            self._on_command_status(msg, now)
        elif name in ("SAILPLANE_CFDP_PDU", "SAILPLANE_RECORD_STATUS"):
            self.records.handle(msg, now)
        elif name == "PARAM_VALUE":
            self._on_param_value(msg, now)
        elif name == "STATUSTEXT":
            self._event_text(msg)
            m = _STATUSTEXT_CMD.match(msg.text.rstrip("\x00") if isinstance(msg.text, str) else "")
            if m:
                rec = self._by_seq.get(int(m[1]))
                if rec is not None:
                    rec.text = m[2]
        if name in ("VFR_HUD", "GLOBAL_POSITION_INT", "HIGH_LATENCY2", "ATTITUDE", "SOARING_STATUS"):
            self._sample(now)

    def _sample(self, now: int) -> None:
        st = self.state()
        self.history.maybe_record(now, {k: st.value(k) for k in History.FIELDS[1:]})

    def _on_event(self, msg: Any, now: int) -> None:
        seq, time_ms = int(msg.sequence), int(msg.time_boot_ms)
        key = (seq, int(msg.event_id), time_ms)
        if key in self._event_keys:
            self.events_repeated += 1
            self._event_awaiting_text = None
            return
        self._event_keys[key] = None
        if len(self._event_keys) > 4096:
            self._event_keys.pop(next(iter(self._event_keys)))
        last = self._last_event_seq
        ahead = None if last is None else (seq - last) & 0xFFFF
        recovered = ahead is not None and ahead >= 0x8000 and time_ms < self._last_event_ms
        if recovered:  # an older occurrence, lost before, brought by the repetition
            self.events_lost = max(0, self.events_lost - 1)
        else:
            if ahead is not None and 0 < ahead < 0x8000:
                self.events_lost += ahead - 1
            # otherwise the first, or the vehicle's log started again (a restart): nothing lost
            self._last_event_seq, self._last_event_ms = seq, max(time_ms, self._last_event_ms)
        info = catalogue().get(int(msg.event_id))
        raw = msg.args if isinstance(msg.args, (str, bytes)) else str(msg.args)
        args = decode_args(raw)
        sev = int(msg.severity)
        severity = SEVERITIES[sev] if 0 <= sev < len(SEVERITIES) else str(sev)
        if info is None:
            self.events_unknown += 1
            rec = EventRecord(f"UNKNOWN_0x{msg.event_id:04x}", int(msg.event_id), seq, int(msg.time_boot_ms) * 1000,
                              severity, args, f"unknown event 0x{msg.event_id:04x} {args}", now, known=False)
        else:
            rec = EventRecord(info.name, info.id, seq, int(msg.time_boot_ms) * 1000, severity, args,
                              info.render(args), now)
        self.events.append(rec)
        self._event_counts[rec.name] = self._event_counts.get(rec.name, 0) + 1
        self._last_event_us = now
        self._event_awaiting_text, self._event_chunks = (None if recovered else rec), []

    def _event_text(self, msg: Any) -> None:
        """The STATUSTEXT that follows a SAILPLANE_EVENT (same severity) is that event's whole text."""
        rec = self._event_awaiting_text
        if rec is None or msg.get_srcSystem() != VEHICLE_SYSTEM or SEVERITIES[msg.severity % 8] != rec.severity:
            self._event_awaiting_text = None
            return
        text = msg.text.rstrip("\x00") if isinstance(msg.text, str) else ""
        if msg.id == 0:
            rec.text, self._event_awaiting_text = text, None
            return
        self._event_chunks.append(text)
        if len(text) < 50:  # the last chunk (MAVLink: shorter than 50, or an empty terminator)
            rec.text, self._event_awaiting_text = "".join(self._event_chunks), None

    def event_counts(self) -> dict[str, int]:
        """Occurrences received by event name (unknown ids as ``UNKNOWN_0x....``)."""
        with self._lock:
            return dict(self._event_counts)

    def _on_command_status(self, msg: Any, now: int) -> None:
        target = (getattr(msg, "target_system", 0), getattr(msg, "target_component", 0))
        if target[0] != 0 and target != (STATION_SYSTEM, STATION_COMPONENT):
            self.status_for_others += 1  # seqs are per sender: another sender's seq may equal ours
            return
        rec = self._by_seq.get(msg.seq)
        if rec is None:
            return
        rec.statuses += 1
        state = _STATE_NAMES.get(msg.state)
        if state is None:
            return
        rec.last_executed_seq = None if msg.last_executed_seq == 0xFFFFFFFF else msg.last_executed_seq
        rec.pending = msg.pending
        if rec.state in ("queued", "radiated"):
            rec.times.setdefault("radiated", now)
            rec.times["received"] = now
            rec.state = "received"
        if msg.state == _d.SAILPLANE_COMMAND_STATE_RECEIVED:
            rec.vehicle_received_us = msg.time_usec
        if state == "executed":
            rec.executed_times.add(msg.time_usec)
        if state != "received" and (rec.state != state or msg.result != rec.result):
            if rec.state != state:
                rec.times[state] = now
            rec.state = state
        if state != "received" or rec.state == "received":
            rec.result = msg.result
            rec.result_name = _enum_name("MAV_RESULT", msg.result, "MAV_RESULT_")
            rec.reason = msg.reason
            rec.reason_name = _enum_name("SAILPLANE_COMMAND_REASON", msg.reason, "SAILPLANE_COMMAND_REASON_")
            rec.vehicle_time_us = msg.time_usec
            rec.vehicle_execute_at_us = msg.execute_at_usec

    def _on_param_value(self, msg: Any, now: int) -> None:
        pid = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id.decode().rstrip("\x00")
        self._param_types[pid] = msg.param_type
        if msg.param_type == _d.MAV_PARAM_TYPE_INT32:
            value = float(struct.unpack("<i", struct.pack("<f", msg.param_value))[0])
        else:
            value = float(msg.param_value)
        self._param_values[pid] = value
        for rec in self.params:
            if rec.name == pid and not rec.done and rec.sends > 0:
                rec.echoed, rec.echo_us = value, now
                want = struct.unpack("<f", struct.pack("<f", rec.value))[0] if math.isfinite(rec.value) else rec.value
                rec.state = "accepted" if value == want or math.isclose(value, want, rel_tol=1e-6) else "refused"

    # -- Zenoh callbacks (Zenoh's threads) ------------------------------------------------------

    def _on_clock(self, sample: Any) -> None:
        try:
            t = decode_clock(sample.payload)
        except ValueError:
            self._bad_payload("clock")
            return
        with self._cond:
            if self._sim_us is None or t != self._sim_us:
                self._clock_wall = time.monotonic()
            self._sim_us = t
            self._cond.notify_all()

    def _on_stats(self, sample: Any) -> None:
        try:
            s = decode_link_stats(sample.payload)
        except ValueError:
            self._bad_payload("stats")
            return
        with self._cond:
            self._link_stats = s
            self._link_stats_us = self._sim_us or 0
            self._cond.notify_all()

    def _on_truth(self, sample: Any) -> None:
        try:
            t = decode_truth(sample.payload)
        except ValueError:
            self._bad_payload("truth")
            return
        with self._lock:
            self._truth = (t, self._sim_us or 0)

    def _on_link_ack(self, sample: Any) -> None:
        try:
            ack = decode_link_ack(sample.payload)
        except ValueError:
            self._bad_payload("link_ack")
            return
        with self._cond:
            self._answered(self._link_by_id.get(ack.request_id or ""), ack.status, ack.reason, ack.sim_time_us)

    def _on_fault_ack(self, sample: Any) -> None:
        try:
            ack = decode_fault_ack(sample.payload)
        except ValueError:
            self._bad_payload("fault_ack")
            return
        with self._cond:
            self._answered(self._fault_by_id.get(ack.request_id or ""), ack.status, ack.reason, ack.sim_time_us)

    def _answered(self, rec: LinkRecord | FaultRecord | None, status: str, reason: str | None, t_us: int) -> None:
        """Apply a link/fault answer (caller holds the lock): scheduled, then applied or rejected."""
        if rec is None or rec.done or (status == "scheduled" and rec.state == "scheduled"):
            return
        rec.state, rec.reason, rec.ack_time_us = status, reason, t_us
        if status == "scheduled":
            rec.scheduled_time_us = t_us
        self._cond.notify_all()

    def _on_sim_held(self, sample: Any) -> None:
        try:
            held = decode_sim_held(sample.payload)
        except ValueError:
            self._bad_payload("sim_held")
            return
        with self._cond:
            self._clock_wall = time.monotonic()  # the plant is alive (held: its clock stands still)
            if held.status == "held":
                self._held = True
            elif held.status == "resumed":
                self._held = False
            rec = self._hold_by_id.get(held.request_id or "")
            if rec is not None and _HOLD_ORDER[held.status] > _HOLD_ORDER[rec.state]:
                rec.state, rec.reason, rec.ack_time_us = held.status, held.reason, held.sim_time_us
            self._cond.notify_all()


def _one_way_latency(stats: dict | None) -> float | None:
    """Configured one-way delay from link/stats: the longer direction (light time + store-and-forward)."""
    return None if not stats else LinkState.from_stats(stats).one_way_latency_s
