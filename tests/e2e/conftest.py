"""The whole vehicle side as real processes: plant + flight software, ground on loopback.

``stack(...)`` starts ``python -m sitl run`` (lockstep HIL on an ephemeral TCP port, a
Zenoh peer on an ephemeral loopback endpoint) and ``python -m flight_sw run`` against it,
with the flight software's radio port sending to a UDP socket the test owns. Ground truth
arrives on Zenoh ``sim/truth``; the radio's telemetry is what crossed the wire.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
from dataclasses import dataclass, field

import pytest
import zenoh

from protocols.attitude import euler_from_quat
from protocols.link import Link, open_link
from protocols.mavlink import dialect
from protocols.zenoh_net import Keys, decode_truth, free_tcp_endpoint, session_config

G_MARS = 3.72
MG = 9.80665e-3


@dataclass
class TruthSample:
    time_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    altitude_m: float
    airspeed_m_s: float
    load_factor: float
    north_m: float
    east_m: float


@dataclass
class Stack:
    plant: subprocess.Popen
    fsw: subprocess.Popen
    ground: Link | None
    session: zenoh.Session
    truth: list[TruthSample] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)
    origin: tuple[float, float] | None = None
    radio_port: int | None = None

    def on_truth(self, sample) -> None:
        msg = decode_truth(sample.payload.to_bytes())
        r, p, y = euler_from_quat(*msg.attitude_quaternion)
        lat, lon = math.radians(msg.lat * 1e-7), math.radians(msg.lon * 1e-7)
        if self.origin is None:
            self.origin = (lat, lon)
        radius = 3_389_500.0
        with self.lock:
            self.truth.append(TruthSample(
                msg.time_usec * 1e-6, r, p, y, msg.alt * 1e-3, msg.true_airspeed * 0.01,
                -msg.zacc * MG / G_MARS, (lat - self.origin[0]) * radius,
                (lon - self.origin[1]) * radius * math.cos(self.origin[0])))

    def truth_track(self) -> list[TruthSample]:
        with self.lock:
            return list(self.truth)

    def truth_at(self, time_s: float) -> TruthSample:
        with self.lock:
            return min(self.truth, key=lambda t: abs(t.time_s - time_s))

    def heartbeat(self) -> None:
        mod = dialect()
        self.ground.send(self.ground.mav.heartbeat_encode(mod.MAV_TYPE_GCS, mod.MAV_AUTOPILOT_INVALID, 0, 0,
                                                          mod.MAV_STATE_ACTIVE))

    def finish(self, timeout_s: float = 600.0) -> tuple[dict, dict]:
        out, err = self.plant.communicate(timeout=timeout_s)
        assert self.plant.returncode == 0, err
        fsw_out, fsw_err = self.fsw.communicate(timeout=60)
        assert self.fsw.returncode == 0, fsw_err
        return json.loads(out.strip().splitlines()[-1]), json.loads(fsw_out.strip().splitlines()[-1])


@pytest.fixture
def stack():
    started: list[Stack] = []

    def start(scenario: str = "deploy", duration_s: float = 120.0, fsw_params: tuple[str, ...] = (),
              plant_args: tuple[str, ...] = (), radio_listen: bool = False) -> Stack:
        endpoint = free_tcp_endpoint()
        plant = subprocess.Popen(
            [sys.executable, "-m", "sitl", "run", "--scenario", scenario, "--hil", "tcp:127.0.0.1:0",
             "--zenoh-listen", endpoint, "--duration", str(duration_s), "--vehicle-id", "e2e", *plant_args],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        listening = json.loads(plant.stdout.readline())
        session = zenoh.open(session_config(connect=[endpoint]))
        ground = None if radio_listen else open_link("udp:127.0.0.1:0", listen=True, source_system=255,
                                                     source_component=190)
        st = Stack(plant, None, ground, session)  # type: ignore[arg-type]
        started.append(st)
        session.declare_subscriber(Keys("e2e").sim_truth, st.on_truth)
        args = [sys.executable, "-m", "flight_sw", "run", "--hil", listening["hil"]]
        args += ["--radio-listen", "udp:127.0.0.1:0"] if radio_listen else [
            "--radio", f"udp:127.0.0.1:{ground.local_port}"]
        for p in fsw_params:
            args += ["--param", p]
        st.fsw = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        ready = json.loads(st.fsw.stdout.readline())
        if radio_listen:
            st.radio_port = ready["radio"]["local_port"]
        return st

    yield start
    for st in started:
        for proc in (st.plant, st.fsw):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.communicate()
        if st.ground is not None:
            st.ground.close()
        st.session.close()
