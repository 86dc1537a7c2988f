"""Plant and flight software in one process, frames passing through real MAVLink bytes.

For fast closed-loop tests and tuning: the HIL frames are encoded by the plant's encoder
and parsed by the flight software's parser exactly as on the wire, but without sockets or
processes. The end-to-end tests (tests/e2e) run the real processes.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field

from flight_sw.app import FlightSoftware
from flight_sw.app import all_params
from flight_sw.offload import Worker
from flight_sw.params import ParamStore
from protocols.mavlink import FrameParser, new_mav
from sitl.faults import make_fault
from sitl.hil import encode_sensor_frame
from sitl.plant import ControlInput, Plant
from sitl.scenario import Scenario, load_scenario


@dataclass
class Record:
    time_s: list = field(default_factory=list)
    mode: list = field(default_factory=list)
    altitude_m: list = field(default_factory=list)
    airspeed_m_s: list = field(default_factory=list)
    load_factor: list = field(default_factory=list)
    roll_rad: list = field(default_factory=list)
    pitch_rad: list = field(default_factory=list)
    yaw_rad: list = field(default_factory=list)
    alpha_rad: list = field(default_factory=list)
    est_roll_rad: list = field(default_factory=list)
    est_pitch_rad: list = field(default_factory=list)
    est_yaw_rad: list = field(default_factory=list)
    north_m: list = field(default_factory=list)
    east_m: list = field(default_factory=list)


class ClosedLoop:
    def __init__(self, scenario: str | Scenario = "deploy", overrides: dict[str, float] | None = None,
                 worker: Worker | None = None) -> None:
        sc = load_scenario(scenario) if isinstance(scenario, str) else scenario
        self.plant = Plant(sc)
        # the scenario's [flight_software.params], as the launcher passes them, then overrides
        with open(sc.source, "rb") as f:
            boot = tomllib.load(f).get("flight_software", {}).get("params", {})
        # soaring plans inline, or in ``worker`` as the flight-software process runs them
        self.fsw = FlightSoftware(ParamStore(all_params(), {**boot, **(overrides or {})}), worker=worker)
        self._mav = new_mav(1, 51)
        self._parser = FrameParser(new_mav(1, 1))
        self.record = Record()
        self.max_load_factor = 0.0

    @property
    def time_s(self) -> float:
        return self.plant.time_us * 1e-6

    def inject(self, unit: str, type: str, at_s: float | None = None, params: dict | None = None) -> None:
        """A device failure (sitl.faults) from sim time ``at_s`` (None: now), as ``fault/set`` makes it."""
        at_us = self.plant.time_us if at_s is None else round(at_s * 1e6)
        self.plant.faults.schedule(make_fault(unit, type, params), at_us)

    def run(self, until_s: float, hook: Callable[["ClosedLoop"], bool | None] | None = None,
            record_every: int = 25) -> None:
        """Step until ``until_s`` of sim time, the plant's end, or ``hook`` returning True."""
        plant, fsw = self.plant, self.fsw
        k = 0
        while self.time_s < until_s - 1e-9 and plant.ended is None:
            out = plant.current_outputs()
            frame = plant.sample_sensors(out)
            answers = fsw.on_hil_messages(self._parser.feed(encode_sensor_frame(self._mav, plant, frame)))
            _, cmd = answers[-1]
            self.max_load_factor = max(self.max_load_factor, out.load_factor)
            if k % record_every == 0:
                r = self.record
                roll, pitch, yaw = plant.truth(out).euler_rad
                est = fsw.estimate
                r.time_s.append(self.time_s)
                r.mode.append(fsw.modes.mode.name)
                r.altitude_m.append(-plant.state[2])
                r.airspeed_m_s.append(out.airspeed_m_s)
                r.load_factor.append(out.load_factor)
                r.roll_rad.append(roll)
                r.pitch_rad.append(pitch)
                r.yaw_rad.append(yaw)
                r.alpha_rad.append(out.alpha_rad)
                r.est_roll_rad.append(est.euler_rad[0])
                r.est_pitch_rad.append(est.euler_rad[1])
                r.est_yaw_rad.append(est.euler_rad[2])
                r.north_m.append(plant.state[0])
                r.east_m.append(plant.state[1])
            if hook is not None and hook(self):
                break  # the hook says: done
            plant.set_controls(ControlInput(cmd.roll, cmd.pitch, cmd.yaw))
            plant.step()
            k += 1
