"""Lockstep HIL server: the plant's one I/O layer (PX4 simulator convention).

The plant listens (TCP 127.0.0.1:4560 by default; UDP or a serial device also work), and
for each step ``t_k``:

0. publishes ``sim/clock`` on Zenoh when due (its own sim-time rate); with ground sync,
   waits at the gate (below);
1. sends ``HIL_SENSOR`` stamped ``time_usec = t_k`` (and ``HIL_GPS`` when a navigation fix
   is due), publishes ``sim/truth`` on Zenoh at its own sim-time rate;
2. waits for ``HIL_ACTUATOR_CONTROLS`` carrying the same stamp. Frames with another stamp,
   frames of other types and bytes that do not parse are counted and ignored;
3. applies the controls and integrates to ``t_k+1``. A NaN or infinite control is applied
   as 0 (neutral) and counted (``controls_nonfinite``).

Simulation time advances only in step 3, so the run is as fast as both ends allow and is
deterministic for a seed. Nothing here times out on the model: while waiting, the server
polls its socket; if nothing has arrived for ``resend_idle_s`` of wall time (a client that
connected late, a lost UDP datagram) or a new client connects, it re-sends the *same*
stamped frame. That is a transport retry; the simulation does not move.

An optional ``radio`` object (the link emulator's I/O, :class:`sitl.radio.RadioBridge`)
is polled once per step with the simulation time, ``radio.poll(t_k)``, before the step's
sensor frame goes out, and woken (``radio.wake()``, with ``radio.next_poll_us = t_k+1``)
whenever its socket is readable while the server waits for the answer of step 2 (the frames
go on between steps; the link model sees them at ``t_k+1`` as it would at the next poll); so is the test-harness channel (:class:`sitl.harness.Harness`:
device failures on ``fault/set``, holds on ``sim/hold``; made from the Zenoh session when
there is one).

Hold: when a ``sim/hold`` falls due at ``t_k`` the server sends nothing of step ``t_k`` and
no sim time passes. It keeps polling the harness (for the resume and other requests, handled
at ``t_k``), the radio and the HIL link, so a new flight-software process can connect (TCP:
the newest client wins); each ``resend_idle_s`` of wall time it repeats the ``held`` answer.
On resume it samples and sends step ``t_k``'s frame: a client connected during the hold
picks up exactly that step. Messages received while held are counted (``held_messages``)
and dropped.

Ground sync (scenario ``[hil] ground_sync``; :mod:`protocols.ground_sync`): every sample the
plant publishes on ``sim/clock``, ``radio/down``, ``link/stats``, ``link/ack``, ``fault/ack``
and ``sim/held`` carries ``(seq, t_us)``, one sequence over the plant's run
(:class:`sitl.ground_sync.PlantStream`, always on). In sync mode step ``t_k`` runs only once the
ground has granted a time above ``t_k`` (``GRANT`` on ``radio/up``). While waiting at that gate
the server serves the HIL link (reconnections; messages are counted, ``gate_messages``, and
dropped) and every ``resend_idle_s`` of wall time publishes the ``sim/clock`` sample of ``t_k``
again (a new ``seq``: a ground that subscribed late still gets a first clock sample). The waits
and their wall time are counted (``gate_waits``, ``gate_wall_s``). The order within a step is:
clock, gate, ``radio.poll``, ``harness.poll``, hold check, sample, send, await controls.

Real-time mode paces each step to the wall clock and applies the latest controls received
without waiting (non-lockstep HIL, for real hardware).

The ``finished`` report's ``hil_sha256`` is the SHA-256 of the run's HIL streams: each step's
sensor frame bytes (``HIL_SENSOR``, and ``HIL_GPS`` when one went with it) as first sent, and
the controls applied to that step (three little-endian doubles), in step order; ``hil_steps``
counts them. Two lockstep runs of one scenario and seed with the same inputs give the same
digest: a run that differs anywhere in what the plant sent or was told gives another.
"""

from __future__ import annotations

import hashlib
import math
import struct
import time
from dataclasses import asdict, dataclass, field

import zenoh

from protocols.framing import Framer, pack
from protocols.link import Link
from protocols.mavlink import dialect, new_mav
from protocols.strict_json import finite_or_none
from protocols.zenoh_net import Keys, encode_clock
from sitl.config import ConfigError
from sitl.ground_sync import GroundSync, PlantStream
from sitl.harness import Harness
from sitl.plant import ALL_FIELDS_UPDATED, ControlInput, Plant, SensorFrame, Truth

__all__ = ["FIELDS_UPDATED", "HIL_COMPONENT_ID", "HIL_SYSTEM_ID", "HilServer", "HilStats",
           "encode_sensor_frame", "encode_truth_frame"]

HIL_SYSTEM_ID = 1
HIL_COMPONENT_ID = 51  # the simulator; the autopilot is component 1

#: HIL_SENSOR fields_updated with every device updated (:data:`sitl.plant.ALL_FIELDS_UPDATED`);
#: each frame sends its own :attr:`SensorFrame.fields_updated`. xmag..zmag are always 0.
FIELDS_UPDATED = ALL_FIELDS_UPDATED

#: Wall seconds one poll of the HIL link waits while held, and one wait for a grant at the
#: ground-sync gate lasts at most (transport polling, not a model timeout).
HOLD_POLL_S = 0.02
_MG_M_S2 = 9.80665e-3  # one milli-g (Earth g) in m/s^2, the unit of HIL_STATE_QUATERNION acc
#: the controls applied to a step, as ``hil_sha256`` digests them
_CONTROLS = struct.Struct("<3d")
_RHO_SEA_LEVEL_EARTH = 1.225  # equivalent airspeed reference density, kg/m^3


@dataclass
class HilStats:
    steps: int = 0
    controls_accepted: int = 0
    wrong_stamp: int = 0
    other_messages: int = 0
    bad_frames: int = 0
    #: answers whose roll/pitch/yaw controls were NaN or infinite: applied as neutral (0)
    controls_nonfinite: int = 0
    resends: int = 0
    client_connects: int = 0
    #: TCP: clients replaced by a newer connection (the newest client wins; protocols.link).
    client_takeovers: int = 0
    #: Gaps in the client's MAVLink sequence numbers (events, frames missing): loss on the line.
    seq_gaps: int = 0
    seq_lost: int = 0
    nav_fixes_sent: int = 0
    #: HIL_SENSOR frames sent with some device's fields_updated bits clear (a failed device)
    frames_degraded: int = 0
    #: lockstep holds (sim/hold), the wall time spent held, messages dropped while held
    holds: int = 0
    held_wall_s: float = 0.0
    held_messages: int = 0
    first_controls_step: int = -1  # the step at which the first valid answer arrived
    truth_published: int = 0
    #: sim/clock samples published, the gate's repeats included
    clock_published: int = 0
    #: ground sync: steps that waited at the gate for a grant, the wall time spent there,
    #: the sim/clock repeats made while waiting, the HIL messages dropped while waiting
    gate_waits: int = 0
    gate_wall_s: float = 0.0
    gate_clock_resends: int = 0
    gate_messages: int = 0
    #: real time: steps integrated without the answer to the previous step's frame (the
    #: client's deadline is one step), and the longest run of such steps
    realtime_missed_steps: int = 0
    realtime_longest_miss_steps: int = 0
    extra: dict = field(default_factory=dict)


class _Frames:
    """MAVLink 2 framing of the two messages the plant sends every step (:class:`Framer`).

    The bytes are exactly those of pymavlink's ``mav.xxx_encode(...).pack(mav)``
    (``test_frames_match_pymavlink``) at a fraction of the cost, and each frame advances
    ``mav.seq``. A ``mav`` that signs falls back to pymavlink (:func:`framing.pack`).
    """

    def __init__(self) -> None:
        d = dialect()
        self.sensor_payload = d.MAVLink_hil_sensor_message.unpacker
        self.gps_payload = d.MAVLink_hil_gps_message.unpacker
        self.sensor = Framer(d.MAVLink_hil_sensor_message)
        self.gps = Framer(d.MAVLink_hil_gps_message)


_frames: _Frames | None = None


def encode_sensor_frame(mav, plant: Plant, f: SensorFrame) -> bytes:
    """Frames for one sample: HIL_GPS when a navigation fix is due, then HIL_SENSOR.

    HIL_SENSOR comes last so that it closes the step: a client that has read it has
    everything stamped with that time.
    """
    global _frames
    frames = _frames or (_frames := _Frames())
    if not frames.sensor.usable(mav):
        return _encode_sensor_frame_pymavlink(mav, plant, f)
    ax, ay, az = f.accel_body_m_s2
    gx, gy, gz = f.gyro_body_rad_s
    data = b""
    if f.nav is not None:
        data = frames.gps.frame(mav, frames.gps_payload.pack(*_gps_fields(plant, f)))
    return data + frames.sensor.frame(mav, frames.sensor_payload.pack(
        f.time_us, ax, ay, az, gx, gy, gz, 0.0, 0.0, 0.0,
        f.abs_pressure_pa / 100.0, f.diff_pressure_pa / 100.0, f.pressure_alt_m,
        f.temperature_k - 273.15, f.fields_updated, 0))


def _gps_fields(plant: Plant, f: SensorFrame) -> tuple[int, ...]:
    """HIL_GPS fields of a sample's fix, in wire order (time_usec, lat, lon, alt, eph, epv,
    vel, vn, ve, vd, cog, fix_type, satellites_visible, id, yaw)."""
    nav = f.nav
    if nav is None:
        raise ValueError("HIL_GPS without a navigation fix in the sample")
    n, e, d = nav.pos_ned_m
    vn, ve, vd = nav.vel_ned_m_s
    lat, lon = plant.lat_lon_rad(n, e)
    ground = math.hypot(vn, ve)
    cog = (math.degrees(math.atan2(ve, vn)) % 360.0) * 100.0
    return (f.time_us, round(math.degrees(lat) * 1e7), round(math.degrees(lon) * 1e7),
            round(-d * 1000.0), 100, 100, min(65534, round(ground * 100.0)),
            _cm_s(vn), _cm_s(ve), _cm_s(vd), round(cog) % 36000, 3, 255, 0, 0)


def _encode_sensor_frame_pymavlink(mav, plant: Plant, f: SensorFrame) -> bytes:
    """:func:`encode_sensor_frame` through pymavlink's message objects (signing links)."""
    data = b""
    if f.nav is not None:
        (t, lat, lon, alt, eph, epv, vel, vn, ve, vd, cog, fix, sats, gps_id,
         yaw) = _gps_fields(plant, f)
        data = pack(mav, mav.hil_gps_encode(t, fix, lat, lon, alt, eph, epv, vel, vn, ve, vd, cog,
                                            sats, gps_id, yaw))
    ax, ay, az = f.accel_body_m_s2
    gx, gy, gz = f.gyro_body_rad_s
    return data + pack(mav, mav.hil_sensor_encode(
        f.time_us, ax, ay, az, gx, gy, gz, 0.0, 0.0, 0.0,
        f.abs_pressure_pa / 100.0, f.diff_pressure_pa / 100.0, f.pressure_alt_m,
        f.temperature_k - 273.15, f.fields_updated, 0))


def encode_truth_frame(mav, plant: Plant, truth: Truth) -> bytes:
    """HIL_STATE_QUATERNION frame of a truth sample (the ``sim/truth`` payload)."""
    out = truth.out
    n, e, d = truth.pos_ned_m
    lat, lon = plant.lat_lon_rad(n, e)
    p, q, r = truth.rates_body_rad_s
    vn, ve, vd = truth.vel_ned_m_s
    eas = out.airspeed_m_s * math.sqrt(out.density_kg_m3 / _RHO_SEA_LEVEL_EARTH)
    ax, ay, az = (max(-32767, min(32767, round(a / _MG_M_S2))) for a in out.specific_force_body_m_s2)
    return pack(mav, mav.hil_state_quaternion_encode(
        truth.time_us, list(truth.quat), p, q, r,
        round(math.degrees(lat) * 1e7), round(math.degrees(lon) * 1e7), round(-d * 1000.0),
        _cm_s(vn), _cm_s(ve), _cm_s(vd), min(65535, round(eas * 100.0)),
        min(65535, round(out.airspeed_m_s * 100.0)), ax, ay, az))


class HilServer:
    """Runs a :class:`Plant` against one HIL client over a :class:`protocols.link.Link`.

    The plant's :class:`PlantStream` and :class:`GroundSync` are the radio's (``radio.stream``,
    ``radio.sync``) when there is a radio, else new ones; a harness made here shares the stream,
    and the radio hands its tagged fault and hold requests to the harness.
    Raises ConfigError for ``[hil] ground_sync`` with ``realtime`` or without a radio.
    """

    def __init__(self, plant: Plant, link: Link, *, zenoh_session=None, vehicle_id: str = "sp1",
                 realtime: bool = False, resend_idle_s: float = 1.0, spin_s: float = 0.001,
                 radio=None, harness: Harness | None = None) -> None:
        self.plant = plant
        self.radio = radio
        self.ground_sync = plant.scenario.hil.ground_sync
        if self.ground_sync and realtime:
            raise ConfigError(plant.scenario.source, "hil.ground_sync",
                              "ground sync steps on the ground's grants: it cannot run in real-time mode")
        if self.ground_sync and radio is None:
            raise ConfigError(plant.scenario.source, "hil.ground_sync",
                              "ground sync needs the radio emulator (--radio): the grants arrive on radio/up")
        self.stream: PlantStream = radio.stream if radio is not None else (
            harness.stream if harness is not None else PlantStream())
        self.sync: GroundSync = radio.sync if radio is not None else GroundSync()
        if harness is None and zenoh_session is not None:
            harness = Harness(plant.faults, zenoh_session=zenoh_session, vehicle_id=vehicle_id, stream=self.stream)
        if harness is not None and harness.stream is not self.stream:
            raise ValueError("the harness and the radio must share one PlantStream (one seq per plant run)")
        self.harness = harness
        if radio is not None:
            radio.harness = harness
        self.link = link
        if not realtime:
            link.spin_s = spin_s  # lockstep: busy-poll briefly for the answer (see Link)
        #: the radio, if it takes its frames between steps (sitl.radio.RadioBridge.wake)
        self._waker = radio if radio is not None and hasattr(radio, "wake") and not realtime else None
        if self._waker is not None:
            # while the server waits for an answer, frames the flight software radiates go on at
            # once; publishing them early would make the ground-sync seq order depend on wall time
            link.watch(self._waker.link.fileno(), self._waker.wake)
            self._waker.publish_early = not self.ground_sync
        self.realtime = realtime
        self._answered_us = -1  # real time: the newest stamp answered, the last frame's, the misses in a row
        self._sent_us: int | None = None
        self._miss_run = 0
        self.resend_idle_s = resend_idle_s
        self.stats = HilStats()
        self._mod = dialect()
        self._truth_mav = new_mav(HIL_SYSTEM_ID, HIL_COMPONENT_ID)
        self._clock_pub = self._truth_pub = None
        if zenoh_session is not None:
            keys = Keys(vehicle_id)
            self._clock_pub = self.stream.declare(zenoh_session, keys.sim_clock)
            # sim/truth is not numbered, but the verdicts are computed from it: it blocks too
            self._truth_pub = zenoh_session.declare_publisher(
                keys.sim_truth, congestion_control=zenoh.CongestionControl.BLOCK)
        hil = plant.scenario.hil
        self._truth_every = _every(hil.truth_rate_hz, hil.rate_hz)
        self._clock_every = _every(hil.clock_rate_hz, hil.rate_hz)
        self._frame: bytes = b""
        self._digest = hashlib.sha256()  # the HIL streams (module docstring: hil_sha256)
        self._last_clock_us = 0  # the time of the latest sim/clock sample published

    # -- the loop -------------------------------------------------------------------------
    def _publish_clock(self, now_us: int) -> None:
        self._last_clock_us = now_us
        if self._clock_pub is not None:
            self.stream.put(self._clock_pub, encode_clock(now_us), now_us)
            self.stats.clock_published += 1

    def _publish_truth(self, step: int) -> None:
        plant = self.plant
        if self._truth_pub is not None and step % self._truth_every == 0:
            self._truth_pub.put(encode_truth_frame(self._truth_mav, plant, plant.truth()))
            self.stats.truth_published += 1

    def _await_controls(self, stamp: int) -> ControlInput:
        link, stats = self.link, self.stats
        connects = link.stats.connects
        id_controls = self._mod.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS
        last_activity = time.monotonic()
        while True:
            msgs = link.recv(self.resend_idle_s)
            now = time.monotonic()
            if link.stats.connects != connects or (not msgs and now - last_activity >= self.resend_idle_s):
                # A (new) client may not have seen this step's frame: send it again.
                connects = link.stats.connects
                link.send_bytes(self._frame)
                stats.resends += 1
                last_activity = now
            if msgs:
                last_activity = now
            # every message read is counted once: those read with a new connection, and those
            # behind the accepted answer in the same read (stale from here on), too
            for i, msg in enumerate(msgs):
                if msg.get_msgId() != id_controls:
                    stats.other_messages += 1
                    continue
                if msg.time_usec != stamp:
                    stats.wrong_stamp += 1
                    continue
                if stats.controls_accepted == 0:
                    stats.first_controls_step = stats.steps
                stats.controls_accepted += 1
                for late in msgs[i + 1:]:
                    if late.get_msgId() == id_controls:
                        stats.wrong_stamp += 1
                    else:
                        stats.other_messages += 1
                return self._controls(msg)

    def _controls(self, msg) -> ControlInput:
        """The answer's roll/pitch/yaw; a NaN or infinite value is 0 (neutral), counted."""
        roll, pitch, yaw = msg.controls[0], msg.controls[1], msg.controls[2]
        if not (math.isfinite(roll) and math.isfinite(pitch) and math.isfinite(yaw)):
            self.stats.controls_nonfinite += 1
            roll, pitch, yaw = (v if math.isfinite(v) else 0.0 for v in (roll, pitch, yaw))
        return ControlInput(roll=roll, pitch=pitch, yaw=yaw)

    def _latest_controls(self) -> ControlInput | None:
        latest = None
        id_controls = self._mod.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS
        for msg in self.link.recv(0.0):
            if msg.get_msgId() == id_controls:
                latest = self._controls(msg)
                self._answered_us = max(self._answered_us, msg.time_usec)
                if self.stats.controls_accepted == 0:
                    self.stats.first_controls_step = self.stats.steps
                self.stats.controls_accepted += 1
            else:
                self.stats.other_messages += 1
        return latest

    def _count_deadline(self, stamp_us: int) -> None:
        """Real time: a step whose previous frame had no answer yet is a miss (the first frame
        is waited for: there is none before it)."""
        prev, self._sent_us = self._sent_us, stamp_us
        stats = self.stats
        if prev is None:
            return
        if self._answered_us < prev:
            stats.realtime_missed_steps += 1
            self._miss_run += 1
            stats.realtime_longest_miss_steps = max(stats.realtime_longest_miss_steps, self._miss_run)
        else:
            self._miss_run = 0

    def run(self, duration_s: float | None = None, max_steps: int | None = None) -> dict:
        """Run until the duration (sim time), ``max_steps`` or the end of the flight.

        Returns :meth:`summary`; a run interrupted by an exception (SIGTERM raises
        SystemExit) can still be summarised by calling :meth:`summary`.
        """
        plant = self.plant
        end_us = round((duration_s if duration_s is not None else plant.scenario.duration_s) * 1e6)
        self._wall0 = self._wall_first = time.monotonic()
        self._sim_first = 0.0
        step = 0
        wall0 = self._wall0
        radio_poll = self.radio.poll if self.radio is not None else None
        harness = self.harness
        sync = self.sync if self.ground_sync else None
        digest, pack_controls = self._digest.update, _CONTROLS.pack
        while plant.ended is None and plant.time_us < end_us and (max_steps is None or step < max_steps):
            if step % self._clock_every == 0:
                self._publish_clock(plant.time_us)
            if sync is not None and not sync.granted(plant.time_us):
                self._gate(plant.time_us)
            if radio_poll is not None:
                radio_poll(plant.time_us)
            if harness is not None:
                harness.poll(plant.time_us)
                if harness.hold_due(plant.time_us):
                    held_s = self._hold(plant.time_us)
                    wall0 += held_s  # real time: the pacing resumes where it stood
            out = plant.current_outputs()
            frame = plant.sample_sensors(out)
            self._frame = encode_sensor_frame(self.link.mav, plant, frame)
            digest(self._frame)
            self.stats.nav_fixes_sent += frame.nav is not None
            if frame.fields_updated != ALL_FIELDS_UPDATED:
                self.stats.frames_degraded += 1
            self._publish_truth(step)
            if self.realtime:
                # real time starts with the client: the first frame waits for its answer (as in
                # lockstep), then the pacing starts from there. Paced from the plant's start, the
                # vehicle fell for the seconds the flight software took to boot, uncontrolled,
                # and it came up in a dive it never pulled out of (found by sailplane bench
                # realtime, 2026-12-25)
                first = self.stats.controls_accepted == 0
                delay = wall0 + plant.time_us * 1e-6 - time.monotonic()
                if delay > 0 and not first:
                    time.sleep(delay)
                self.link.send_bytes(self._frame)
                if first:
                    plant.set_controls(self._await_controls(frame.time_us))
                    self._answered_us = frame.time_us
                    wall0 = time.monotonic() - plant.time_us * 1e-6
                else:
                    command = self._latest_controls()
                    if command is not None:
                        plant.set_controls(command)
                self._count_deadline(frame.time_us)
                c = plant.command
                digest(pack_controls(c.roll, c.pitch, c.yaw))
            else:
                self.link.send_bytes(self._frame)
                waker = self._waker
                if waker is not None:
                    # the next poll's time, if there is one: frames read while waiting are offered then
                    t_next = plant.time_us + plant.dt_us
                    waker.next_poll_us = t_next if t_next < end_us and (
                        max_steps is None or step + 1 < max_steps) else None
                c = self._await_controls(frame.time_us)
                plant.set_controls(c)
                digest(pack_controls(c.roll, c.pitch, c.yaw))
                if waker is not None:
                    waker.next_poll_us = None
            plant.step()
            step += 1
            self.stats.steps = step
            if step == 1:
                # the speed is measured from the first answer: a client's start-up (its
                # connection, its control design) is not simulation speed
                self._wall_first, self._sim_first = time.monotonic(), plant.time_us * 1e-6
        return self.summary()

    def _gate(self, now_us: int) -> None:
        """Wait until the ground grants a time above ``now_us`` (ground sync), serving the HIL link.

        Waits on the grant (woken by it) at most :data:`HOLD_POLL_S` at a time; every
        ``resend_idle_s`` of wall time publishes the latest ``sim/clock`` sample again (its time,
        not ``now_us``: a repeat made on the wall clock must tell the ground nothing new, or what
        the ground does would depend on wall timing; it repeats its grant, which may have been lost).
        """
        link, stats, sync = self.link, self.stats, self.sync
        stats.gate_waits += 1
        wall0 = last_clock = time.monotonic()
        spin_s, link.spin_s = link.spin_s, 0.0  # nothing to answer while waiting: no busy-polling
        try:
            while not sync.wait_granted(now_us, HOLD_POLL_S):
                # reading the link serves its reconnections (TCP: the newest client wins)
                stats.gate_messages += len(link.recv(0.0))
                wall = time.monotonic()
                if wall - last_clock >= self.resend_idle_s:
                    self._publish_clock(self._last_clock_us)
                    stats.gate_clock_resends += 1
                    last_clock = wall
        finally:
            link.spin_s = spin_s
        stats.gate_wall_s += time.monotonic() - wall0

    def _hold(self, now_us: int) -> float:
        """Hold the lockstep at ``now_us`` until the harness resumes it; returns the wall seconds held.

        Sim time does not pass; the only wall-clock timing is the transport's: the poll
        interval and the ``held`` keepalive every ``resend_idle_s``.
        """
        harness, link, stats = self.harness, self.link, self.stats
        assert harness is not None
        stats.holds += 1
        self._publish_clock(now_us)  # the ground's clock shows the held step exactly
        radio_poll = self.radio.poll if self.radio is not None else None
        wall0 = last_keepalive = time.monotonic()
        spin_s, link.spin_s = link.spin_s, 0.0  # nothing to answer quickly while held: no busy-polling
        try:
            while not harness.poll_held(now_us):
                # reading the link serves its reconnections (TCP: the newest client wins)
                stats.held_messages += len(link.recv(HOLD_POLL_S))
                if radio_poll is not None:
                    radio_poll(now_us)
                wall = time.monotonic()
                if wall - last_keepalive >= self.resend_idle_s:
                    harness.keepalive()
                    last_keepalive = wall
        finally:
            link.spin_s = spin_s
        held_s = time.monotonic() - wall0
        stats.held_wall_s += held_s
        return held_s

    def close(self) -> None:
        """Release the harness channel's Zenoh subscribers (the links and session are the caller's)."""
        if self._waker is not None:
            self.link.watch(None)
            self._waker = None
        if self.harness is not None:
            self.harness.close()

    def summary(self) -> dict:
        """The ``finished`` report: times, speed, how the flight ended, counters (``stats``, ``radio``,
        ``faults``, ``ground_sync``: :meth:`ground_sync_snapshot`)."""
        plant = self.plant
        self.stats.bad_frames = self.link.stats.rx_bad
        self.stats.client_connects = self.link.stats.connects
        self.stats.client_takeovers = self.link.stats.takeovers
        self.stats.seq_gaps = self.link.stats.rx_seq_gaps
        self.stats.seq_lost = self.link.stats.rx_seq_lost
        now = time.monotonic()
        wall0 = getattr(self, "_wall0", now)
        wall_first = getattr(self, "_wall_first", now)
        timed = self.stats.steps > 1
        timed_wall = now - wall_first if timed else 0.0
        timed_sim = plant.time_us * 1e-6 - getattr(self, "_sim_first", 0.0) if timed else 0.0
        summary = {
            "event": "finished",
            "sim_time_s": plant.time_us * 1e-6,
            "wall_time_s": now - wall0,
            # null, not Infinity, when no step was timed: the event is strict JSON
            "real_time_factor": finite_or_none(timed_sim / timed_wall) if timed_wall > 0 else None,
            "ended": plant.ended,
            "max_load_factor": finite_or_none(plant.max_load_factor),
            "final_altitude_m": finite_or_none(-plant.state[2]),
            "stats": {k: v for k, v in asdict(self.stats).items() if k != "extra"},
            "hil_sha256": self._digest.hexdigest(),
            "hil_steps": self.stats.steps,
        }
        if self.radio is not None:
            summary["radio"] = self.radio.snapshot(plant.time_us)
        summary["faults"] = self.harness.snapshot() if self.harness is not None else plant.faults.snapshot()
        summary["ground_sync"] = self.ground_sync_snapshot()
        return summary

    def ground_sync_snapshot(self) -> dict:
        """Ground sync's counters: on/off, publications, grants, tagged items, the gate."""
        stats = self.stats
        return {"enabled": self.ground_sync, "published": self.stream.seq, **self.sync.snapshot(),
                "gate_waits": stats.gate_waits, "gate_wall_s": stats.gate_wall_s,
                "gate_clock_resends": stats.gate_clock_resends}


def _every(rate_hz: float, step_hz: float) -> int:
    """Publish every N steps for a rate (0 = never: a huge N)."""
    if rate_hz <= 0:
        return 1 << 62
    return max(1, round(step_hz / rate_hz))


def _cm_s(v_m_s: float) -> int:
    return max(-32767, min(32767, round(v_m_s * 100.0)))
