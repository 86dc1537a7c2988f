"""The ground bridge: Zenoh radio keys ⇄ MAVLink UDP endpoints, with a tlog.

The bridge plays the vehicle's side of an ordinary MAVLink UDP link towards ground
tools (QGroundControl, MAVProxy, a MAVSDK client listening on ``udpin://127.0.0.1:14550``):

- **downlink**: every sample on ``sailplane/<id>/radio/down`` (what the emulated radio
  delivered to the ground: one packed MAVLink 2 frame, several back to back, or a frame batch,
  :func:`protocols.zenoh_net.decode_frame_batch`) is checked as a ground receiver checks what
  it demodulates, and its good frames are sent, unchanged, as one UDP datagram to each endpoint
  (several frames are packed into datagrams of at most :data:`DATAGRAM_MAX_BYTES`) (``--endpoint udp:HOST:PORT``, repeatable, default
  ``udp:127.0.0.1:14550``). Each endpoint gets its own socket bound to an ephemeral port
  (loopback when the endpoint is loopback), as a vehicle's ``udpout`` link does. The check
  is :class:`protocols.mavlink.FrameChecker` on every frame: a header of the dialect and
  the CRC with the message's CRC_EXTRA (the radio emulator's bit errors fail it; a
  signature is not verified, the bridge has no key). A frame that fails is dropped: not
  forwarded, not in the tlog, counted in ``down_corrupted``/``down_corrupted_bytes``. A
  sample whose bytes do not split into whole frames by their header lengths (a bit error
  in a length byte) is dropped whole and counted in ``down_malformed``/``down_malformed_bytes``.
  Of a sample with several frames, the good ones go on. A frame batch (``down_batches``) whose
  container is broken (truncated, unknown version) is counted in ``down_malformed`` with the
  bytes it could not read; the whole frames before the defect are checked and go on.
- **uplink**: whatever an endpoint sends back to its socket (from any port) is parsed with
  :class:`protocols.mavlink.FrameParser` (one datagram at a time, frames never span
  datagrams) and every complete, CRC-valid frame of the dialect is published on
  ``sailplane/<id>/radio/up``, one frame per sample, byte-identical to what was received
  (signature included). Garbage, truncated frames and frames failing their CRC are counted
  (``rx_bad``/``rx_bad_bytes`` per endpoint, ``up_bad``/``up_bad_bytes`` in total) and never
  forwarded.

Telemetry log (``--tlog PATH``)
-------------------------------
Every frame crossing the bridge, both directions, is appended in pymavlink's tlog format:
an 8-byte big-endian timestamp in microseconds followed by the frame's bytes
(``mavlogdump.py PATH`` and ``mavutil.mavlink_connection(PATH)`` read it). A downlink
sample holding several frames is split at frame boundaries (by the header lengths) so the
log stays one timestamp per frame. Only good frames are logged: the corrupted and malformed
ones the downlink drops never reach the log (a malformed sample would also desynchronise every
later timestamp of it).

Timestamps are **simulation time, monotonic from the first frame**: the bridge subscribes
to ``sailplane/<id>/sim/clock`` and stamps each frame with the latest simulation time it
has received (the plant owns time; a fault campaign runs a sol in minutes, and a
wall-clock log of it would be useless for correlating with the plant's truth and the
flight software's own sim-time stamps). The stamp is "the latest clock sample seen when
the bridge handled the frame": its resolution is the plant's clock publication period,
and it is not the time the radio emulator released the frame. Frames that arrive before
the first clock sample (the bridge's clock subscription is matched a moment after its
downlink one) are forwarded at once but **held** for the log, up to
:data:`TLOG_HOLD_MAX_FRAMES` (counted in ``tlog_held``; beyond it, in
``tlog_hold_dropped``), and written stamped with the first simulation time when it
arrives. A bridge stopped before any clock sample writes them stamped 0. Stamps never go
backwards: a clock that does (a restarted plant) is counted in ``clock_backwards`` and the
stamps stay at the latest time until it passes it. No stamp is ever wall time, so
``mavsummarize.py`` and ``mavflightmodes.py`` measure sim time from the first frame.
Following pymavlink's convention (its own writer clears them, its reader returns them as
the link number), the two low bits of the timestamp carry the direction: ``0`` downlink
(vehicle → ground), ``1`` uplink (ground → vehicle); timestamps therefore have a 4 µs
resolution (lockstep steps are multiples of 4 µs, so they are unchanged).

Speed
-----
The downlink path runs inside the Zenoh subscriber callback: no queue, no thread hop,
one CRC check (pymavlink's C CRC), one ``sendto`` per endpoint and one buffered ``write``
to the tlog per frame (buffered
writers are thread-safe, so the uplink thread may write the same file). The uplink, a
low-rate path, has one thread polling the endpoint sockets. ``gcs.bench_link`` measures
the result (frames/s and added latency).

Statistics: :attr:`GroundBridge.stats` (:class:`BridgeStats`, live counters), printed as one
JSON line ``{"event": "finished", "stats": {...}}`` when ``python -m gcs.bridge`` exits
(SIGTERM or Ctrl-C stop it cleanly: subscribers undeclared, Zenoh session closed, sockets
closed, tlog flushed and closed).
"""

from __future__ import annotations

import argparse
import os
import selectors
import signal
import socket
import struct
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Sequence

import zenoh

from protocols import strict_json
from protocols.framing import split_frames
from protocols.link import parse_address
from protocols.mavlink import FrameChecker, FrameParser, new_mav
from protocols.ground_sync import FRAME, SyncTagError, decode_up_tag
from protocols.zenoh_net import (DEFAULT_VEHICLE_ID, DEFAULT_ZENOH_ENDPOINT, FRAME_BATCH_MAGIC, Credentials, Keys,
                                 close_quietly, decode_clock, decode_frame_batch, load_credentials, session_config)

__all__ = [
    "DATAGRAM_MAX_BYTES",
    "DEFAULT_ENDPOINT",
    "TLOG_HOLD_MAX_FRAMES",
    "BridgeStats",
    "EndpointStats",
    "GroundBridge",
    "main",
    "split_frames",
]

#: Where ground tools listen by default (QGroundControl, MAVProxy, MAVSDK ``udpin://127.0.0.1:14550``).
DEFAULT_ENDPOINT = "udp:127.0.0.1:14550"
#: tlog timestamp low bits (pymavlink's link number): direction of the frame.
LINK_DOWN = 0
LINK_UP = 1
_STAMP = struct.Struct(">Q")
_MAX_DATAGRAM = 65535
_FLUSH_S = 0.5  # tlog flush period when the uplink thread is idle
_SOCKBUF = 4 * 1024 * 1024
#: Largest downlink datagram made of several frames: under an Ethernet MTU, and under the
#: 2 KiB some ground tools read a datagram into (a single frame is sent as it is).
DATAGRAM_MAX_BYTES = 1400
#: Frames held for the tlog until the first sim/clock sample gives them a stamp.
TLOG_HOLD_MAX_FRAMES = 10_000


@dataclass(slots=True)
class EndpointStats:
    """Counters of one MAVLink UDP endpoint."""

    address: str
    local_port: int = 0
    #: Downlink: datagrams, frames and bytes sent to the endpoint; failed sends (e.g. ICMP refused).
    tx_datagrams: int = 0
    tx_frames: int = 0
    tx_bytes: int = 0
    tx_errors: int = 0
    #: Uplink: datagrams and bytes received from it, frames forwarded, runs and bytes of bad input.
    rx_datagrams: int = 0
    rx_bytes: int = 0
    rx_frames: int = 0
    rx_bad: int = 0
    rx_bad_bytes: int = 0


@dataclass(slots=True)
class BridgeStats:
    """Counters of a :class:`GroundBridge` (cumulative since it started)."""

    #: radio/down samples received, frames in them, payload bytes.
    down_samples: int = 0
    down_frames: int = 0
    down_bytes: int = 0
    #: radio/down samples that are frame batches (protocols.zenoh_net.encode_frame_batch).
    down_batches: int = 0
    #: radio/down samples that do not split into whole MAVLink frames (dropped whole), and
    #: frame batches with a broken container (the frames before the defect kept).
    down_malformed: int = 0
    down_malformed_bytes: int = 0
    #: Frames of radio/down samples failing the dialect's header or CRC check (dropped).
    down_corrupted: int = 0
    down_corrupted_bytes: int = 0
    #: Frames (bytes) published on radio/up; runs (bytes) of bad uplink input, all endpoints.
    up_frames: int = 0
    up_bytes: int = 0
    up_bad: int = 0
    up_bad_bytes: int = 0
    up_publish_errors: int = 0
    #: Frames another ground peer put on radio/up tagged for ground sync (a synced station,
    #: protocols.ground_sync): logged as uplink, not forwarded (they reach the plant directly).
    up_synced_frames: int = 0
    #: sim/clock samples received, bad ones, latest simulation time (µs; None before the first).
    clock_samples: int = 0
    clock_bad: int = 0
    #: sim/clock samples older than the one before (a restarted plant); stamps do not follow them back.
    clock_backwards: int = 0
    sim_time_usec: int | None = None
    #: Frames written to the tlog; of which held until the first clock sample; held ones not
    #: logged because the hold was full.
    tlog_frames: int = 0
    tlog_held: int = 0
    tlog_hold_dropped: int = 0
    #: Exceptions caught in the downlink callback (should stay 0).
    callback_errors: int = 0
    endpoints: list[EndpointStats] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        """Plain dict (JSON-ready)."""
        return asdict(self)


class _Endpoint:
    __slots__ = ("address", "dest", "sock", "parser", "stats")

    def __init__(self, address: str) -> None:
        a = parse_address(address)
        if a.scheme != "udp":
            raise ValueError(f"bad endpoint {address!r}: the bridge serves MAVLink UDP endpoints (udp:HOST:PORT)")
        if a.port == 0:
            raise ValueError(f"bad endpoint {address!r}: port 0 is not a destination")
        self.address = address
        self.dest = (a.host, a.port)
        s = socket.socket(a.family, socket.SOCK_DGRAM)
        try:
            loop = _is_loopback(a.host)
            s.bind((("::1" if a.family == socket.AF_INET6 else "127.0.0.1") if loop else "", 0))
            for opt in (socket.SO_SNDBUF, socket.SO_RCVBUF):
                try:
                    s.setsockopt(socket.SOL_SOCKET, opt, _SOCKBUF)
                except OSError:  # pragma: no cover - capped by the kernel, not an error
                    pass
        except BaseException:
            s.close()
            raise
        self.sock = s
        self.parser = FrameParser(new_mav(0, 0))
        self.stats = EndpointStats(address, local_port=s.getsockname()[1])


def _is_loopback(host: str) -> bool:
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class GroundBridge:
    """Zenoh ``radio/down`` → UDP endpoints, endpoints → ``radio/up``, everything → tlog.

    Parameters
    ----------
    zenoh_connect : sequence of str
        Loopback Zenoh endpoints to connect to (the plant listens), default
        :data:`protocols.zenoh_net.DEFAULT_ZENOH_ENDPOINT`. Connection is retried in the
        background: the bridge may start before the plant.
    vehicle_id : str
        Vehicle whose ``sailplane/<id>/...`` keys are bridged.
    endpoints : sequence of str
        MAVLink UDP endpoints ``udp:HOST:PORT`` to serve, default :data:`DEFAULT_ENDPOINT`.
    tlog : str or path or None
        tlog file to write (truncated), or None for no log.
    zenoh_listen : sequence of str
        Loopback Zenoh endpoints to listen on as well (normally none).
    credentials : Credentials or None
        Zenoh user/password (:func:`protocols.zenoh_net.load_credentials`) when the plant
        requires authentication; None: none (a plant that requires it then refuses the bridge).

    Raises
    ------
    ValueError
        On a bad endpoint, vehicle id or non-loopback Zenoh endpoint.

    Use :meth:`start` / :meth:`close` or a ``with`` block; :attr:`stats` holds the counters,
    :attr:`endpoints` the local (reply) ports.
    """

    def __init__(
        self,
        zenoh_connect: Sequence[str] = (DEFAULT_ZENOH_ENDPOINT,),
        vehicle_id: str = DEFAULT_VEHICLE_ID,
        endpoints: Sequence[str] = (DEFAULT_ENDPOINT,),
        tlog: str | os.PathLike | None = None,
        zenoh_listen: Sequence[str] = (),
        credentials: Credentials | None = None,
    ) -> None:
        if isinstance(endpoints, str) or isinstance(zenoh_connect, str):
            raise ValueError("endpoints and zenoh_connect are sequences of strings")
        if not endpoints:
            raise ValueError("the bridge needs at least one endpoint")
        self.keys = Keys(vehicle_id)
        self._config = session_config(listen=list(zenoh_listen), connect=list(zenoh_connect), credentials=credentials)
        self.zenoh_connect = list(zenoh_connect)
        self._eps: list[_Endpoint] = []
        try:
            for address in endpoints:
                self._eps.append(_Endpoint(address))
        except BaseException:
            for ep in self._eps:
                ep.sock.close()
            raise
        self.stats = BridgeStats(endpoints=[ep.stats for ep in self._eps])
        self.tlog_path = os.fspath(tlog) if tlog is not None else None
        self._tlog: Any = None
        #: Serialises every tlog write (downlink callback, uplink thread, first clock) and
        #: the downlink callback against close().
        self._down_lock = threading.Lock()
        self._tlog_last_us = 0  # the latest stamp written: stamps never go back
        self._held: list[bytes] = []  # (stamp-less) frames with their link in the low bits, see _log
        self._session: Any = None
        self._subs: list[Any] = []
        self._pub: Any = None
        self._thread: threading.Thread | None = None
        self._wake_r, self._wake_w = socket.socketpair()
        self._stop = threading.Event()
        self._closed = False
        self._started = False

    # -- public -------------------------------------------------------------------

    @property
    def endpoints(self) -> list[dict[str, Any]]:
        """``[{"address": ..., "local_port": ...}]``: where each endpoint's replies must go."""
        return [{"address": ep.address, "local_port": ep.stats.local_port} for ep in self._eps]

    def start(self) -> GroundBridge:
        """Open the tlog and the Zenoh session, declare subscribers, start the uplink thread."""
        if self._started:
            return self
        self._started = True
        try:
            if self.tlog_path is not None:
                self._tlog = open(self.tlog_path, "wb", buffering=1 << 20)
            self._session = zenoh.open(self._config)
            self._pub = self._session.declare_publisher(
                self.keys.radio_up, congestion_control=zenoh.CongestionControl.BLOCK, express=True)
            self._subs.append(self._session.declare_subscriber(self.keys.sim_clock, self._on_clock))
            self._subs.append(self._session.declare_subscriber(self.keys.radio_down, self._make_downlink()))
            if self._tlog is not None:
                self._subs.append(self._session.declare_subscriber(self.keys.radio_up, self._on_synced_up))
            self._thread = threading.Thread(target=self._uplink_loop, name="bridge-uplink", daemon=True)
            self._thread.start()
        except BaseException:
            self.close()
            raise
        return self

    def zenoh_peers(self) -> int:
        """Number of Zenoh peers currently connected."""
        if self._session is None or self._closed:
            return 0
        return len(list(self._session.info.peers_zid()))

    def close(self) -> None:
        """Stop forwarding, close the Zenoh session, the sockets and the tlog; idempotent."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass
        close_quietly(*self._subs)
        self._subs.clear()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        close_quietly(self._pub, self._session)
        with self._down_lock:  # a downlink sample in flight finishes (logged and sent) first
            for ep in self._eps:
                ep.sock.close()
            if self._tlog is not None:
                try:
                    self._release_held(0)  # no clock ever came: sim time unknown, the start
                    self._tlog.close()
                except Exception:
                    pass
        self._wake_r.close()
        self._wake_w.close()

    def __enter__(self) -> GroundBridge:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- Zenoh callbacks ------------------------------------------------------------

    def _on_clock(self, sample: Any) -> None:
        st = self.stats
        try:
            t = decode_clock(sample.payload)
        except ValueError:
            st.clock_bad += 1
            return
        st.clock_samples += 1
        if st.sim_time_usec is not None:
            if t < st.sim_time_usec:
                st.clock_backwards += 1
            st.sim_time_usec = t
            return
        with self._down_lock:  # the first clock: the held frames get it as their stamp
            st.sim_time_usec = t
            if self._tlog is not None:
                try:
                    self._release_held(t)
                except ValueError:  # the tlog was closed: the bridge is stopping
                    pass

    def _release_held(self, t_us: int) -> None:
        """Write the frames held for want of a clock, stamped ``t_us`` (caller holds the lock)."""
        if self._held:
            t = max(t_us & ~3, self._tlog_last_us)
            self._tlog_last_us = t
            pack = _STAMP.pack
            self._tlog.write(b"".join(pack(t | f[0]) + f[1:] for f in self._held))
            self.stats.tlog_frames += len(self._held)
            self._held.clear()

    def _log(self, frames: Sequence[bytes], link: int) -> None:
        """Append frames to the tlog stamped with the sim time (caller holds ``_down_lock``).

        Before the first clock sample they are held (the link number prefixed as one byte)
        and written by :meth:`_release_held`.
        """
        st = self.stats
        t = st.sim_time_usec
        if t is None:
            room = TLOG_HOLD_MAX_FRAMES - len(self._held)
            kept = frames[:max(0, room)]
            self._held.extend(bytes((link,)) + f for f in kept)
            st.tlog_held += len(kept)
            st.tlog_hold_dropped += len(frames) - len(kept)
            return
        t &= ~3
        if t < self._tlog_last_us:
            t = self._tlog_last_us
        self._tlog_last_us = t
        stamp = _STAMP.pack(t | link)
        self._tlog.write(stamp + frames[0] if len(frames) == 1 else b"".join(stamp + f for f in frames))
        st.tlog_frames += len(frames)

    def _on_synced_up(self, sample: Any) -> None:
        """radio/up from a synced station (a FRAME attachment): into the tlog as uplink. Untagged
        samples (this bridge's own, any other peer's) and other kinds are not frames to log here."""
        att = sample.attachment
        if att is None:
            return
        try:
            kind, _t = decode_up_tag(att)
        except SyncTagError:
            return
        if kind != FRAME:
            return
        data = sample.payload.to_bytes()
        with self._down_lock:
            try:
                frames = split_frames(data) or []
                if frames:
                    self.stats.up_synced_frames += len(frames)
                    self._log(frames, LINK_UP)
            except ValueError:  # the tlog was closed: the bridge is stopping
                pass

    def _make_downlink(self) -> Any:
        """The radio/down callback, with everything it touches bound to locals."""
        st = self.stats
        targets = [(ep.sock.sendto, ep.dest, ep.stats) for ep in self._eps]
        log = self._log if self._tlog is not None else None
        lock = self._down_lock
        valid = FrameChecker().valid
        batch_magic, decode_batch = FRAME_BATCH_MAGIC, decode_frame_batch

        def on_down(sample: Any) -> None:
            # The tlog is written before the frame goes to the endpoints, and close() takes the
            # lock before it closes the tlog: whatever an endpoint received is in the log.
            with lock:
                try:
                    data = sample.payload.to_bytes()
                    n = len(data)
                    st.down_samples += 1
                    st.down_bytes += n
                    if valid(data):  # one good frame
                        good = [data]
                        st.down_frames += 1
                        datagrams = [(data, 1)]
                    else:
                        if data[:3] == batch_magic:  # the plant's frame batch
                            st.down_batches += 1
                            frames, defect = decode_batch(data)
                            if defect is not None:
                                st.down_malformed += 1
                                st.down_malformed_bytes += n - 4 - sum(len(f) + 2 for f in frames) if frames else n
                            framed = sum(map(len, frames))
                        else:
                            split = split_frames(data)
                            if split is None:
                                st.down_malformed += 1
                                st.down_malformed_bytes += n
                                return
                            frames, framed = split, n
                        st.down_frames += len(frames)
                        good = [f for f in frames if valid(f)]
                        if len(good) < len(frames):
                            st.down_corrupted += len(frames) - len(good)
                            st.down_corrupted_bytes += framed - sum(map(len, good))
                        if not good:
                            return
                        datagrams = _datagrams(good)
                    if log is not None:
                        log(good, LINK_DOWN)
                    for sendto, dest, es in targets:
                        for dgram, count in datagrams:
                            try:
                                sendto(dgram, dest)
                            except OSError:
                                es.tx_errors += 1
                                continue
                            es.tx_datagrams += 1
                            es.tx_frames += count
                            es.tx_bytes += len(dgram)
                except ValueError:  # the tlog was closed: the bridge is stopping
                    pass
                except Exception:
                    st.callback_errors += 1

        return on_down

    # -- uplink thread --------------------------------------------------------------

    def _uplink_loop(self) -> None:
        sel = selectors.DefaultSelector()
        for ep in self._eps:
            sel.register(ep.sock, selectors.EVENT_READ, ep)
        sel.register(self._wake_r, selectors.EVENT_READ, None)
        last_flush = time.monotonic()
        try:
            while not self._stop.is_set():
                events = sel.select(_FLUSH_S)
                for key, _ in events:
                    if key.data is not None:
                        self._drain(key.data)
                now = time.monotonic()
                if not events or now - last_flush >= _FLUSH_S:
                    last_flush = now
                    self._flush()
        finally:
            sel.close()
            self._flush()

    def _flush(self) -> None:
        if self._tlog is not None:
            try:
                self._tlog.flush()
            except (ValueError, OSError):
                pass

    def _drain(self, ep: _Endpoint) -> None:
        es, st, parser = ep.stats, self.stats, ep.parser
        while True:
            try:
                data, _ = ep.sock.recvfrom(_MAX_DATAGRAM, socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP error from an earlier send (nobody listening): not input
                continue
            es.rx_datagrams += 1
            es.rx_bytes += len(data)
            bad0, badb0 = parser.bad, parser.bad_bytes
            msgs = parser.feed_datagram(data)
            dbad, dbadb = parser.bad - bad0, parser.bad_bytes - badb0
            es.rx_bad += dbad
            es.rx_bad_bytes += dbadb
            st.up_bad += dbad
            st.up_bad_bytes += dbadb
            for msg in msgs:
                frame = bytes(msg.get_msgbuf())
                try:
                    self._pub.put(frame)
                except Exception:
                    st.up_publish_errors += 1
                    continue
                es.rx_frames += 1
                st.up_frames += 1
                st.up_bytes += len(frame)
                if self._tlog is not None:
                    with self._down_lock:
                        try:
                            self._log([frame], LINK_UP)
                        except ValueError:  # the tlog was closed: the bridge is stopping
                            pass


# -- program ------------------------------------------------------------------------


def _datagrams(frames: list[bytes]) -> list[tuple[bytes, int]]:
    """The frames packed in order into datagrams of at most DATAGRAM_MAX_BYTES (a longer frame alone)."""
    out: list[tuple[bytes, int]] = []
    part: list[bytes] = []
    size = 0
    for f in frames:
        if part and size + len(f) > DATAGRAM_MAX_BYTES:
            out.append((b"".join(part), len(part)))
            part, size = [], 0
        part.append(f)
        size += len(f)
    if part:
        out.append((b"".join(part), len(part)))
    return out


def _emit(obj: dict[str, Any]) -> None:
    sys.stdout.write(strict_json.dumps(obj) + "\n")
    sys.stdout.flush()


def main(argv: list[str] | None = None) -> int:
    """``python -m gcs.bridge``: run the bridge until SIGTERM or Ctrl-C."""
    p = argparse.ArgumentParser(
        prog="sailplane bridge",
        description="Ground bridge: Zenoh sailplane/<id>/radio/down -> MAVLink UDP endpoints, their replies -> "
                    "radio/up; every frame to a tlog stamped with sim time. Prints JSON lines: "
                    '{"event": "ready", ...} once serving, {"event": "finished", "stats": ...} on exit.')
    p.add_argument("--zenoh-connect", action="append", default=None, metavar="ENDPOINT",
                   help=f"Zenoh endpoint of the plant (repeatable; default {DEFAULT_ZENOH_ENDPOINT}, loopback only)")
    p.add_argument("--zenoh-auth", default=None, metavar="FILE",
                   help="Zenoh user/password credentials file (USER:PASSWORD lines), when the plant requires it")
    p.add_argument("--vehicle-id", default=DEFAULT_VEHICLE_ID, help=f"vehicle id (default {DEFAULT_VEHICLE_ID})")
    p.add_argument("--endpoint", action="append", default=None, metavar="udp:HOST:PORT",
                   help=f"MAVLink UDP endpoint where a ground tool listens (repeatable; default {DEFAULT_ENDPOINT})")
    p.add_argument("--tlog", default=None, metavar="PATH", help="write every bridged frame to this tlog")
    p.add_argument("--duration", type=float, default=None, metavar="WALL_S",
                   help="stop after this many wall seconds (default: run until SIGTERM/Ctrl-C)")
    args = p.parse_args(argv)
    if args.duration is not None and args.duration <= 0:
        p.error(f"--duration must be > 0, got {args.duration}")
    try:
        bridge = GroundBridge(
            zenoh_connect=args.zenoh_connect or [DEFAULT_ZENOH_ENDPOINT],
            vehicle_id=args.vehicle_id,
            endpoints=args.endpoint or [DEFAULT_ENDPOINT],
            tlog=args.tlog,
            credentials=load_credentials(args.zenoh_auth) if args.zenoh_auth else None,
        )
    except (ValueError, OSError) as exc:  # CredentialsError is a ValueError
        p.error(str(exc))
    stop = threading.Event()

    def _on_signal(signum: int, frame: Any) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    try:
        try:
            bridge.start()
        except OSError as exc:
            print(f"sailplane bridge: {exc}", file=sys.stderr)
            return 1
        _emit({"event": "ready", "vehicle_id": args.vehicle_id, "zenoh_connect": bridge.zenoh_connect,
               "endpoints": bridge.endpoints, "tlog": args.tlog, "pid": os.getpid()})
        deadline = None if args.duration is None else time.monotonic() + args.duration
        while not stop.is_set():
            wait = 0.5 if deadline is None else min(0.5, deadline - time.monotonic())
            if wait <= 0:
                break
            stop.wait(wait)
    finally:
        bridge.close()
    _emit({"event": "finished", "stats": bridge.stats.as_dict()})
    return 0


if __name__ == "__main__":
    sys.exit(main())
