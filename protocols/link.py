"""The one MAVLink connection helper every process uses.

A :class:`Link` carries MAVLink frames on one address, encoded and decoded with
the sailplane dialect (:mod:`protocols.mavlink`). It is built for the lockstep
HIL loop (thousands of frames per second): raw sockets or a raw serial fd, one
``epoll`` per link, and :class:`protocols.mavlink.FrameParser` (no
``mavutil.recv_match``).

Addresses
---------
``tcp:HOST:PORT``
    ``listen=True``: bind and listen on HOST:PORT and serve one client: **the
    newest connection wins**. A client that connects while another is connected
    takes over at once (the old connection is closed, counted in
    ``stats.takeovers`` and ``stats.disconnects``), as plugging in a new serial
    cable replaces the old one; so a client that connects and never sends, or
    one that hung, cannot lock the next one out. When the client disconnects
    the next one to connect is served. ``listen=False``: connect, retrying until
    ``connect_timeout_s``; no reconnection after the server goes away (open a
    new link).
``udp:HOST:PORT``
    ``listen=True``: bind there and send to the last peer heard from.
    ``listen=False``: send to HOST:PORT from an ephemeral port, receive replies.
``serial:/dev/PATH:BAUD``
    A tty in raw mode at BAUD (a standard termios rate), non-blocking reads.
    Works on a pseudo-terminal from ``os.openpty()``.

HOST is used exactly as given (``127.0.0.1`` binds loopback only; never widened
to all interfaces); IPv6 literals go in brackets (``tcp:[::1]:4560``). PORT 0
lets the OS choose when listening; :attr:`Link.local_port` reports it.

Sequence numbers: every received frame's seq is checked against the previous
one from the same source (system, component) (:class:`protocols.framing.SequenceTracker`):
frames missing in between are counted in ``stats.rx_seq_gaps`` (events) and
``stats.rx_seq_lost`` (frames), a repeated seq in ``stats.rx_seq_duplicates``.
The reference restarts with each new connection or UDP peer.

Bad input never raises: garbage bytes and frames failing their CRC are counted
in ``stats.rx_bad`` (one count per run of rejected bytes) and the good frames
around them are delivered. :meth:`Link.recv` returns decoded messages;
:meth:`Link.recv_frames` the same frames as bytes, checked (header and CRC,
:class:`protocols.mavlink.FrameChecker`) but not decoded, for a process that only
forwards them (the plant's radio).

UDP receive buffer: a UDP socket asks for :data:`UDP_RCVBUF_BYTES` of kernel receive
buffer, with ``SO_RCVBUFFORCE`` where the process may (``CAP_NET_ADMIN``; root in a
container), else ``SO_RCVBUF``, which the kernel caps at ``net.core.rmem_max`` (raise it
with ``sysctl -w net.core.rmem_max=...`` on such a host). The kernel charges each datagram
its buffer size (~800 bytes for a small frame on loopback), so 32 MiB (the kernel doubles
the request) holds ~80,000 frames between two reads. ``stats.rx_buffer_bytes`` is what the
kernel granted. Whatever still does not fit is dropped by the kernel, and counted:
``stats.rx_socket_drops`` is the socket's own drop counter (``SO_MEMINFO``), refreshed at
each read and by :meth:`Link.refresh_socket_drops` (``None`` where the kernel does not
report it, and on TCP and serial links, which do not drop). :func:`size_rcvbuf` and
:func:`socket_drops` do the same for any UDP socket (the link benchmark's station). Sending with no peer (TCP server without a client,
UDP server before the first datagram, closed TCP client) drops the bytes and
counts them in ``stats.tx_dropped``.

Waiting on two sockets: :meth:`Link.watch` hands a second file descriptor to the link's
waits; while :meth:`Link.recv` waits (spinning or in ``epoll``), the callback is called
whenever that descriptor is readable (the plant's radio socket while it waits for the flight
software's answer: frames go on between lockstep steps). The callback must read what is
waiting, or the wait turns into a busy loop.

Timeouts here are wall clock: they bound I/O polling, they do not model the
world (that runs on simulation time).
"""

from __future__ import annotations

import os
import re
import select
import socket
import sys
import termios
import time
import tty
from dataclasses import dataclass
from collections.abc import Callable
from typing import Any

from protocols.framing import SequenceTracker
from protocols.mavlink import FrameParser, new_mav

__all__ = ["UDP_RCVBUF_BYTES", "Link", "LinkStats", "open_link", "parse_address", "size_rcvbuf", "socket_drops"]

_READ_CHUNK = 65536
#: Longest a send may wait for a peer that does not read before the peer is dropped.
SEND_TIMEOUT_S = 5.0
#: Quiet time after which a partial frame is re-scanned for a later good frame.
STALL_S = 0.2
#: Kernel receive buffer a UDP link asks for (see the module docstring: "UDP receive buffer").
UDP_RCVBUF_BYTES = 32 * 1024 * 1024
_SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)  # Linux
_SO_MEMINFO = 55  # Linux: u32 counters of the socket, SK_MEMINFO_DROPS at index 8
_SK_MEMINFO_DROPS = 8
_CONNECT_RETRY_S = 0.05
#: Pending TCP connections the kernel queues; the newest is served (see the module docstring).
_LISTEN_BACKLOG = 8

_ADDR_RE = re.compile(r"^(?P<scheme>tcp|udp):(?:\[(?P<host6>[^\]]+)\]|(?P<host>[^:\[\]]+)):(?P<port>\d{1,5})$")
_SERIAL_RE = re.compile(r"^serial:(?P<path>/[^:]+):(?P<baud>\d+)$")


@dataclass(slots=True)
class LinkStats:
    """Mutable counters of one link (since it was opened)."""

    rx_frames: int = 0
    #: Runs of rejected received bytes: garbage, CRC errors, truncated or unparseable frames.
    rx_bad: int = 0
    rx_bad_bytes: int = 0
    rx_bytes: int = 0
    tx_frames: int = 0
    tx_bytes: int = 0
    #: Bytes (or frames, for ``send``) dropped because no peer was there.
    tx_dropped: int = 0
    connects: int = 0
    disconnects: int = 0
    #: TCP server: connections closed because a newer client connected.
    takeovers: int = 0
    #: Received frames missing from a peer's sequence (gap events, frames), repeated seqs.
    rx_seq_gaps: int = 0
    rx_seq_lost: int = 0
    rx_seq_duplicates: int = 0
    #: UDP: the receive buffer the kernel granted (bytes; see the module docstring).
    rx_buffer_bytes: int = 0
    #: UDP: datagrams the kernel dropped because the receive buffer was full (``SO_MEMINFO``);
    #: None where not reported (and on TCP and serial links, which do not drop).
    rx_socket_drops: int | None = None


@dataclass(frozen=True, slots=True)
class _Address:
    scheme: str  # "tcp", "udp" or "serial"
    host: str = ""
    port: int = 0
    family: int = socket.AF_INET
    path: str = ""
    baud: int = 0


def parse_address(address: str) -> _Address:
    """Parse ``tcp:HOST:PORT``, ``udp:HOST:PORT`` or ``serial:/dev/PATH:BAUD``.

    Raises
    ------
    ValueError
        If the address is malformed; the message names it and the expected forms.
    """
    if not isinstance(address, str):
        raise ValueError(f"link address must be a string, got {address!r}")
    m = _ADDR_RE.match(address)
    if m:
        port = int(m["port"])
        if port > 65535:
            raise ValueError(f"bad link address {address!r}: port {port} > 65535")
        host = m["host6"] or m["host"]
        family = socket.AF_INET6 if m["host6"] else socket.AF_INET
        return _Address(m["scheme"], host=host, port=port, family=family)
    m = _SERIAL_RE.match(address)
    if m:
        baud = int(m["baud"])
        if not hasattr(termios, f"B{baud}"):
            raise ValueError(f"bad link address {address!r}: unsupported baud rate {baud}")
        return _Address("serial", path=m["path"], baud=baud)
    raise ValueError(
        f"bad link address {address!r}: expected tcp:HOST:PORT, udp:HOST:PORT "
        "or serial:/dev/PATH:BAUD (IPv6 hosts in brackets)"
    )


class _FrameWriter:
    """``file`` for the dialect ``MAVLink`` object: ``mav.xxx_send(...)`` goes out on the link."""

    __slots__ = ("_link",)

    def __init__(self, link: Link) -> None:
        self._link = link

    def write(self, data: bytes) -> None:
        self._link._write(data, frames=1)


class Link:
    """A MAVLink message link on one address; create with :func:`open_link`.

    Attributes
    ----------
    address : str
        The address it was opened on.
    mav : MAVLink
        Dialect encoder/decoder stamping our source ids; ``mav.heartbeat_send(...)``
        and friends write to this link.
    stats : LinkStats
        Counters.
    """

    def __init__(self, address: str, addr: _Address, listen: bool, source_system: int, source_component: int,
                 udp_rcvbuf_bytes: int = UDP_RCVBUF_BYTES) -> None:
        self.address = address
        self._udp_rcvbuf_bytes = udp_rcvbuf_bytes
        self.stats = LinkStats()
        self.mav = new_mav(source_system, source_component)
        self.mav.file = _FrameWriter(self)
        self._addr = addr
        self._listen = listen
        self._parser = FrameParser(self.mav)
        self._seq = SequenceTracker()
        self._epoll = select.epoll()
        self._listener: socket.socket | None = None  # TCP server
        self._sock: socket.socket | None = None  # TCP connection or UDP socket
        self._fd: int | None = None  # serial
        self._peer: Any = None  # UDP destination
        self._local_port: int | None = None
        self._closed = False
        self._last_rx = time.monotonic()
        #: Busy-poll this long (wall seconds) in :meth:`recv` before sleeping in epoll.
        #: Waking from epoll costs ~100 us on a virtual machine, which a lockstep pair
        #: pays twice per step; spinning briefly first makes it several times faster at
        #: the price of CPU while waiting. 0 (the default) never spins.
        self.spin_s = 0.0
        self._watch_fd: int | None = None
        self._on_watch: Callable[[], None] | None = None

    # -- public API ---------------------------------------------------------------

    def watch(self, fd: int | None, on_readable: Callable[[], None] | None = None) -> None:
        """While :meth:`recv` waits, call ``on_readable()`` whenever ``fd`` is readable (None: stop).

        ``on_readable`` runs in the waiting thread and must read ``fd`` (level-triggered).
        One descriptor at a time; a new one replaces the old.
        """
        if self._watch_fd is not None and not self._closed:
            try:
                self._epoll.unregister(self._watch_fd)
            except OSError:
                pass
        self._watch_fd, self._on_watch = None, None
        if fd is not None:
            if on_readable is None:
                raise ValueError("watch(fd) needs a callback")
            self._epoll.register(fd, select.EPOLLIN)
            self._watch_fd, self._on_watch = fd, on_readable

    def send(self, msg: Any) -> None:
        """Pack ``msg`` with :attr:`mav` (sequence number, signing) and write it."""
        self.mav.send(msg)

    def send_bytes(self, data: bytes) -> None:
        """Write already packed bytes (counted in ``tx_bytes``, not ``tx_frames``)."""
        self._write(data, frames=0)

    def recv_frames(self, timeout_s: float | None = 0.0, max_frames: int | None = None) -> list[bytes]:
        """As :meth:`recv`, but the frames' bytes, checked (header, CRC) and not decoded.

        The signature of a signed frame is not verified. A stream (TCP, serial) must be
        read with one of :meth:`recv` and :meth:`recv_frames` only: a frame split between
        reads is completed by the next read and returned in that read's form.
        ``max_frames``: stop reading once that many frames were read (the datagram or chunk
        being read is finished; the rest stays in the socket for the next call). Without it a
        read takes everything waiting, which, while a sender keeps up with the reader, is
        the whole burst.
        """
        return self._recv(timeout_s, True, max_frames)

    def recv(self, timeout_s: float | None = 0.0) -> list[Any]:
        """Messages parsed from what arrives within ``timeout_s``.

        Parameters
        ----------
        timeout_s : float or None
            Wall-clock wait for at least one message; ``0`` polls, ``None`` blocks
            until a message arrives (returns ``[]`` at once on a closed link or a
            TCP client whose server went away).

        Returns
        -------
        list
            Decoded messages in arrival order; ``[]`` on timeout.
        """
        return self._recv(timeout_s, False)

    def _recv(self, timeout_s: float | None, raw: bool, max_frames: int | None = None) -> list[Any]:
        if self._closed:
            return []
        deadline = None if timeout_s is None else time.monotonic() + max(0.0, timeout_s)
        if self.spin_s > 0.0:
            spin_end = time.monotonic() + self.spin_s
            if deadline is not None:
                spin_end = min(spin_end, deadline)
            on_watch = self._on_watch
            while time.monotonic() < spin_end:
                out = self._read_available(raw, max_frames)
                if out:
                    return out
                if on_watch is not None:
                    on_watch()  # reads its socket if anything waits (one syscall if not)
                # give the core away if anyone else is runnable (the peer we wait for, on a
                # machine with fewer cores than busy processes); returns at once otherwise
                os.sched_yield()
        while True:
            out = self._read_available(raw, max_frames)
            if out:
                return out
            now = time.monotonic()
            if self._parser.pending and now - self._last_rx > STALL_S:
                out = self._parser.resync(raw)
                self._sync_parser_stats()
                if out:
                    return out
            if self._dead_client():
                return []
            if deadline is None:
                wait_s = -1.0 if not self._parser.pending else STALL_S
            else:
                wait_s = deadline - now
                if wait_s <= 0:
                    return []
            events = self._epoll.poll(wait_s)
            if self._watch_fd is not None and self._on_watch is not None:
                for fd, _ in events:
                    if fd == self._watch_fd:
                        self._on_watch()

    def refresh_socket_drops(self) -> int | None:
        """Read the UDP socket's kernel drop counter now into ``stats.rx_socket_drops``; return it."""
        s = self._sock
        if self._addr.scheme == "udp" and s is not None and not self._closed:
            self.stats.rx_socket_drops = socket_drops(s)
        return self.stats.rx_socket_drops

    def connected(self) -> bool:
        """True if sending now reaches a peer (TCP connection up, UDP peer known, serial open)."""
        if self._closed:
            return False
        if self._addr.scheme == "udp":
            return self._peer is not None
        if self._addr.scheme == "serial":
            return self._fd is not None
        return self._sock is not None

    def fileno(self) -> int:
        """A stable fd (an epoll fd) that polls readable when the link has input to process."""
        return self._epoll.fileno()

    @property
    def local_port(self) -> int | None:
        """Bound local port (the real one when listening on port 0); None for serial."""
        return self._local_port

    def close(self) -> None:
        """Close every fd; idempotent."""
        if self._closed:
            return
        self._closed = True
        for s in (self._sock, self._listener):
            if s is not None:
                s.close()
        self._sock = self._listener = None
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
        self._epoll.close()

    def __enter__(self) -> Link:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Link({self.address!r}, listen={self._listen}, connected={self.connected()})"

    # -- opening ------------------------------------------------------------------

    def _open(self, connect_timeout_s: float) -> None:
        a = self._addr
        if a.scheme == "tcp" and self._listen:
            s = socket.socket(a.family, socket.SOCK_STREAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((a.host, a.port))
            s.listen(_LISTEN_BACKLOG)
            s.setblocking(False)
            self._listener = s
            self._local_port = s.getsockname()[1]
            self._epoll.register(s.fileno(), select.EPOLLIN)
        elif a.scheme == "tcp":
            self._set_conn(self._connect_tcp(connect_timeout_s))
        elif a.scheme == "udp":
            s = socket.socket(a.family, socket.SOCK_DGRAM)
            # room for bursts between reads (a lockstep loop reads once per step)
            self.stats.rx_buffer_bytes = size_rcvbuf(s, self._udp_rcvbuf_bytes)
            self.stats.rx_socket_drops = socket_drops(s)
            if self._listen:
                s.bind((a.host, a.port))
            else:
                s.bind(("::1" if a.family == socket.AF_INET6 else "127.0.0.1", 0) if _is_loopback(a.host) else ("", 0))
                self._peer = (a.host, a.port)
            s.setblocking(False)
            self._sock = s
            self._local_port = s.getsockname()[1]
            self._epoll.register(s.fileno(), select.EPOLLIN)
        else:
            fd = os.open(a.path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
            try:
                tty.setraw(fd)
                attrs = termios.tcgetattr(fd)
                speed = getattr(termios, f"B{a.baud}")
                attrs[4] = attrs[5] = speed
                attrs[2] |= termios.CLOCAL | termios.CREAD
                termios.tcsetattr(fd, termios.TCSANOW, attrs)
            except BaseException:
                os.close(fd)
                raise
            self._fd = fd
            self.stats.connects += 1
            self._epoll.register(fd, select.EPOLLIN)

    def _connect_tcp(self, connect_timeout_s: float) -> socket.socket:
        a = self._addr
        deadline = time.monotonic() + connect_timeout_s
        while True:
            s = socket.socket(a.family, socket.SOCK_STREAM)
            s.settimeout(max(0.05, min(1.0, deadline - time.monotonic())))
            try:
                s.connect((a.host, a.port))
                return s
            except OSError as exc:
                s.close()
                if time.monotonic() + _CONNECT_RETRY_S >= deadline:
                    raise ConnectionError(f"could not connect to {self.address} within {connect_timeout_s} s: {exc}") from exc
                time.sleep(_CONNECT_RETRY_S)

    def _set_conn(self, s: socket.socket) -> None:
        s.setblocking(False)
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # lockstep latency
        self._sock = s
        self._local_port = s.getsockname()[1]
        self._parser.reset()
        self._seq.reset()
        self.stats.connects += 1
        self._epoll.register(s.fileno(), select.EPOLLIN)

    # -- I/O ----------------------------------------------------------------------

    def _dead_client(self) -> bool:
        """True if nothing can ever arrive again (closed TCP client, vanished serial device)."""
        if self._addr.scheme == "serial":
            return self._fd is None
        return self._addr.scheme == "tcp" and not self._listen and self._sock is None

    def _drop_serial(self) -> None:
        if self._fd is not None:
            self._epoll.unregister(self._fd)
            os.close(self._fd)
            self._fd = None
            self.stats.disconnects += 1

    def _drop_conn(self) -> None:
        s = self._sock
        if s is None:
            return
        self._epoll.unregister(s.fileno())
        s.close()
        self._sock = None
        self._parser.reset()
        self.stats.disconnects += 1

    def _sync_parser_stats(self) -> None:
        p, st, seq = self._parser, self.stats, self._seq
        st.rx_bad = p.bad
        st.rx_bad_bytes = p.bad_bytes
        st.rx_seq_gaps, st.rx_seq_lost, st.rx_seq_duplicates = seq.gaps, seq.lost, seq.duplicates

    def _read_available(self, raw: bool, max_frames: int | None = None) -> list[Any]:
        """Read whatever is ready now (no waiting; up to about ``max_frames``) and parse it (raw: into checked frames)."""
        limit = max_frames if max_frames is not None else -1
        scheme = self._addr.scheme
        out: list[Any] = []
        if scheme == "tcp":
            if self._listen and self._sock is None:
                self._accept()
            s = self._sock
            while s is not None:
                try:
                    data = s.recv(_READ_CHUNK)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    data = b""
                if not data:
                    self._drop_conn()
                    if self._listen:
                        self._accept()
                        s = self._sock
                        continue
                    break
                self._got(len(data))
                out += self._parser.feed(data, raw)
                if len(data) < _READ_CHUNK or 0 < limit <= len(out):
                    break
            if not out and self._listen and self._sock is not None:
                self._accept()  # a newer client takes over (checked only while the current is quiet)
        elif scheme == "udp":
            s = self._sock
            assert s is not None
            feed = self._parser.feed_datagram
            got = 0
            while True:
                try:
                    data, peer = s.recvfrom(_READ_CHUNK)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:  # e.g. a pending ICMP error: report nothing, poll again later
                    break
                if self._listen and peer != self._peer:
                    self._peer = peer
                    self._seq.reset()
                    self.stats.connects += 1
                got += len(data)
                out += feed(data, raw)
                if 0 < limit <= len(out):
                    break
            if got:
                self._got(got)
                if self.stats.rx_socket_drops is not None:
                    self.stats.rx_socket_drops = socket_drops(s)
        else:
            fd = self._fd
            while fd is not None:
                try:
                    data = os.read(fd, _READ_CHUNK)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:  # EIO: device unplugged, or the pty's other side closed
                    data = b""
                if not data:
                    self._drop_serial()
                    break
                self._got(len(data))
                out += self._parser.feed(data, raw)
                if 0 < limit <= len(out):
                    break
        if out:
            if raw:
                self._seq.observe_frames(out)
            else:
                self._seq.observe_messages(out)
        self.stats.rx_frames = self._parser.frames
        self._sync_parser_stats()
        return out

    def _got(self, n: int) -> None:
        self.stats.rx_bytes += n
        self._last_rx = time.monotonic()

    def _accept(self) -> None:
        """Serve the newest pending connection, closing the current one (and older pending ones)."""
        assert self._listener is not None
        newest = None
        while True:
            try:
                conn, _ = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionAbortedError:  # the client gave up before we accepted it
                continue
            except OSError:  # out of fds and the like: try again on the next poll
                break
            if newest is not None:  # an older pending connection: superseded before it was served
                newest.close()
                self.stats.takeovers += 1
            newest = conn
        if newest is None:
            return
        if self._sock is not None:
            self._drop_conn()
            self.stats.takeovers += 1
        self._set_conn(newest)

    def _write(self, data: bytes, frames: int) -> None:
        if self._closed:
            self.stats.tx_dropped += len(data)
            return
        scheme = self._addr.scheme
        try:
            if scheme == "udp":
                if self._peer is None:
                    self.stats.tx_dropped += len(data)
                    return
                try:
                    self._sock.sendto(data, self._peer)  # type: ignore[union-attr]
                except OSError:  # refused (ICMP), buffer full, unreachable
                    self.stats.tx_dropped += len(data)
                    return
            elif scheme == "tcp":
                if self._sock is None and self._listen:
                    self._accept()
                if self._sock is None:
                    self.stats.tx_dropped += len(data)
                    return
                try:
                    _write_all(lambda b: self._sock.send(b), self._sock.fileno(), data)
                except OSError:  # reset, broken pipe, or a peer not reading for SEND_TIMEOUT_S
                    self._drop_conn()
                    self.stats.tx_dropped += len(data)
                    return
            else:
                fd = self._fd
                if fd is None:
                    self.stats.tx_dropped += len(data)
                    return
                _write_all(lambda b: os.write(fd, b), fd, data)
        except OSError:  # serial: not draining for SEND_TIMEOUT_S, or the device went away
            self.stats.tx_dropped += len(data)
            return
        self.stats.tx_bytes += len(data)
        self.stats.tx_frames += frames


def _write_all(write: Any, fd: int, data: bytes) -> None:
    """Write all of ``data`` to a non-blocking fd, waiting at most SEND_TIMEOUT_S for room."""
    view = memoryview(data)
    deadline = None
    while view:
        try:
            n = write(view)
        except (BlockingIOError, InterruptedError):
            n = 0
        view = view[n:]
        if view:
            now = time.monotonic()
            deadline = deadline or now + SEND_TIMEOUT_S
            if now >= deadline:
                raise TimeoutError("peer is not reading")
            select.select([], [fd], [], deadline - now)


def size_rcvbuf(s: socket.socket, size: int) -> int:
    """Ask for ``size`` bytes of receive buffer (forced where allowed); return what was granted."""
    try:
        s.setsockopt(socket.SOL_SOCKET, _SO_RCVBUFFORCE, size)  # beyond rmem_max: CAP_NET_ADMIN
    except OSError:
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)  # capped at net.core.rmem_max
        except OSError:  # pragma: no cover - the platform's default stays
            pass
    return int(s.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))


def socket_drops(s: socket.socket) -> int | None:
    """The kernel's count of datagrams dropped at ``s`` (receive buffer full); None if not reported."""
    try:
        info = s.getsockopt(socket.SOL_SOCKET, _SO_MEMINFO, 4 * (_SK_MEMINFO_DROPS + 1))
    except OSError:
        return None
    if len(info) < 4 * (_SK_MEMINFO_DROPS + 1):
        return None
    return int.from_bytes(info[4 * _SK_MEMINFO_DROPS : 4 * _SK_MEMINFO_DROPS + 4], sys.byteorder)


def _is_loopback(host: str) -> bool:
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def open_link(
    address: str,
    *,
    listen: bool,
    source_system: int,
    source_component: int,
    connect_timeout_s: float = 10.0,
    udp_rcvbuf_bytes: int = UDP_RCVBUF_BYTES,
) -> Link:
    """Open a MAVLink link on ``address`` (see the module docstring for the forms).

    Parameters
    ----------
    address : str
        ``tcp:HOST:PORT``, ``udp:HOST:PORT`` or ``serial:/dev/PATH:BAUD``.
    listen : bool
        Server side (bind/listen) or client side (connect/send to). Ignored for serial.
    source_system, source_component : int
        Our MAVLink ids (0..255), stamped on frames sent with :meth:`Link.send`.
    connect_timeout_s : float
        TCP client only: keep retrying the connection this long (wall clock).
    udp_rcvbuf_bytes : int
        UDP only: the kernel receive buffer to ask for (see the module docstring).

    Returns
    -------
    Link

    Raises
    ------
    ValueError
        Malformed address or ids.
    ConnectionError
        TCP client could not connect within ``connect_timeout_s``.
    OSError
        Bind failure (port in use), serial device missing, and the like.
    """
    addr = parse_address(address)
    link = Link(address, addr, listen, source_system, source_component, udp_rcvbuf_bytes)
    try:
        link._open(connect_timeout_s)
    except BaseException:
        link.close()
        raise
    return link
