"""Flight-software restarts: the state file (round trip, atomic, refused when corrupt) and a
reboot in flight in one process (plant + flight software through real MAVLink bytes, the
radio over loopback UDP): commands, mode, mission and parameters survive, none runs twice."""

from __future__ import annotations

import json
import math
import os

import pytest

from flight_sw import app as app_mod
from flight_sw import persist as persist_mod
from flight_sw.app import FlightSoftware
from flight_sw.command_queue import CommandQueue, State
from flight_sw.app import all_params
from flight_sw.params import ParamStore
from flight_sw.persist import FORMAT, Persistence, StateDir, StateError, write_atomic
from flight_sw.types import Mode
from protocols.link import open_link
from protocols.mavlink import dialect
from tests.support.closed_loop import ClosedLoop

d = dialect()
ABS = d.SAILPLANE_TIME_REFERENCE_ABSOLUTE_SIM_TIME
REL = d.SAILPLANE_TIME_REFERENCE_RELATIVE_TO_RECEIPT
SET_MODE = d.MAV_CMD_SAILPLANE_SET_MODE


# -- the files ------------------------------------------------------------------------------

def test_write_atomic_replaces_whole_files_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "state.json"
    write_atomic(path, "old")
    write_atomic(path, "new")
    assert path.read_text() == "new" and sorted(os.listdir(tmp_path)) == ["state.json"]


def test_a_kill_before_the_rename_leaves_the_previous_state(tmp_path, monkeypatch):
    sd = StateDir(tmp_path)
    sd.save({"saved_us": 1})

    def killed(*_a):
        raise KeyboardInterrupt  # the process dies between the fsync and the rename

    monkeypatch.setattr(persist_mod.os, "replace", killed)
    with pytest.raises(KeyboardInterrupt):
        sd.save({"saved_us": 2})
    assert StateDir(tmp_path).load()["saved_us"] == 1


@pytest.mark.parametrize("text, match", [
    ("{not json", "not JSON"),
    ('{"format": "something-else", "version": 1}', "not a flight-software state file"),
    ('[1, 2]', "not a flight-software state file"),
    (json.dumps({"format": FORMAT, "version": 99}), "state version 99"),
])
def test_a_corrupt_or_foreign_state_file_is_refused_with_the_reason(tmp_path, text, match):
    (tmp_path / "state.json").write_text(text)
    with pytest.raises(StateError, match=match):
        StateDir(tmp_path).load()


def test_run_exits_2_naming_a_corrupt_state_file(tmp_path, capsys):
    from flight_sw.__main__ import main

    (tmp_path / "state.json").write_text("{torn")
    assert main(["run", "--state-dir", str(tmp_path), "--hil", "tcp:127.0.0.1:9"]) == 2
    err = capsys.readouterr().err
    assert "state.json" in err and "not JSON" in err and "boot afresh" in err


def test_command_queue_round_trip_keeps_history_waiting_commands_and_the_dedup_window():
    calls = []

    def execute(cmd, params, now):
        calls.append((cmd, now))
        return d.MAV_RESULT_ACCEPTED, ""

    params = {"CMDQ_HIST": 8}
    q = CommandQueue(params, execute)
    for seq in range(1, 12):  # 11 executed: 3 evicted from a history of 8
        q.receive(seq, SET_MODE, (1.0,), 0, ABS, seq * 1000)
        q.poll(seq * 1000)
    q.receive(20, SET_MODE, (2.0,), 50_000, ABS, 20_000)  # waiting
    data = json.loads(json.dumps(q.export_state()))
    q2 = CommandQueue(params, execute)
    q2.restore_state(data)
    calls.clear()
    assert q2.pending == 1 and q2.last_executed_seq == 11 and q2.stats.executed == 11
    assert q2.receive(5, SET_MODE, (1.0,), 0, ABS, 30_000)[0].state == State.EXECUTED  # from the history
    assert q2.receive(2, SET_MODE, (1.0,), 0, ABS, 30_000)[0].state == State.REJECTED_STALE  # evicted before
    assert q2.poll(49_000) == [] and calls == []
    assert [r.seq for r in q2.poll(50_000)] == [20] and calls == [(SET_MODE, 50_000)]
    with pytest.raises(ValueError, match="not a command-queue state"):
        q2.restore_state({"records": [[1, 2]]})


# -- a reboot in flight, in one process ----------------------------------------------------------

_DESIGNS: dict = {}
_DESIGN = app_mod.AttitudeController


def _designed_controller(params):
    """A controller with the gain schedule of these values, designed once per session (seconds
    each): a rebooted process designs the same schedule from the same values."""
    key = tuple(sorted((k, v) for k, v in params.snapshot().items() if k.startswith(("AF_", "CTL_", "ENV_"))))
    if key not in _DESIGNS:
        _DESIGNS[key] = _DESIGN(params).schedule
    return _DESIGN(params, schedule=_DESIGNS[key])


@pytest.fixture
def flight(tmp_path, monkeypatch):
    monkeypatch.setattr(app_mod, "AttitudeController", _designed_controller)
    flights = []

    def make(overrides=None, signing_key=None):
        flights.append(Flight(tmp_path, overrides, signing_key))
        return flights[-1]

    yield make
    for f in flights:
        f.close()


class Flight:
    """Plant + flight software (with a radio on loopback UDP and --state-dir) in one process."""

    def __init__(self, state_dir, overrides=None, signing_key=None) -> None:
        self.signing_key = signing_key
        self.loop = ClosedLoop("interactive", overrides)
        self.boot_params = self.loop.fsw.params.snapshot()
        self.state_dir = state_dir
        self.vlink = open_link("udp:127.0.0.1:0", listen=True, source_system=1, source_component=1)
        self.ground = open_link(f"udp:127.0.0.1:{self.vlink.local_port}", listen=False,
                                source_system=255, source_component=190)
        self.statuses: list = []
        self.resumed: list = []
        self.boot()

    def boot(self) -> None:
        """A new process: a new FlightSoftware on the same radio port, resuming if there is a state."""
        params = ParamStore(all_params(), {k: v for k, v in self.boot_params.items()})
        fsw = FlightSoftware(params, self.vlink, signing_key=self.signing_key)
        self.persist = Persistence(fsw, StateDir(self.state_dir))
        state = self.persist.dir.load()
        if state is not None:
            self.persist.resume(state)
        fsw.on_resumed = self.resumed.append
        self.loop.fsw = fsw

    @property
    def fsw(self) -> FlightSoftware:
        return self.loop.fsw

    def kill(self) -> None:
        """SIGKILL: the object is dropped without any last save."""
        self.persist.dir.close()

    def fly(self, until_s: float) -> None:
        def hook(loop) -> None:
            if loop.plant.time_us % 1_000_000 == 0:
                self.ground.mav.heartbeat_send(d.MAV_TYPE_GCS, d.MAV_AUTOPILOT_INVALID, 0, 0, d.MAV_STATE_ACTIVE)
            for m in self.ground.recv(0.0):
                if m.get_type() == "SAILPLANE_COMMAND_STATUS":
                    self.statuses.append(m)
        self.loop.run(until_s, hook, record_every=250)

    def send(self, seq, command, *params, at_us=0, ref=ABS) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.ground.mav.sailplane_command_send(1, 1, seq, at_us, ref, command, *p)

    def close(self) -> None:
        self.ground.close()
        self.vlink.close()


def _log(state_dir):
    return [json.loads(line) for line in (state_dir / "commands.jsonl").read_text().splitlines()]


def test_a_reboot_in_flight_keeps_commands_mode_mission_and_params_and_runs_nothing_twice(tmp_path, flight):
    f = flight()
    f.fly(8.0)
    assert f.fsw.modes.mode is Mode.GLIDE
    f.send(1, SET_MODE, d.SAILPLANE_MODE_LOITER)  # immediate
    f.send(2, SET_MODE, d.SAILPLANE_MODE_GLIDE, at_us=15_000_000)  # due after the kill
    f.fsw.params.set("GD_LOIT_RAD", 450.0)  # a parameter changed in flight
    f.fly(11.0)
    assert f.fsw.modes.mode is Mode.LOITER and f.fsw.radio.cmdq.pending == 1
    circle = f.fsw.modes._circle
    home = f.fsw.home()
    kill_us = f.loop.plant.time_us
    f.kill()
    f.boot()  # the plant held: the same step goes to the new process
    assert f.fsw.params["GD_LOIT_RAD"] == 450.0 and f.fsw.radio.cmdq.pending == 1
    f.send(1, SET_MODE, d.SAILPLANE_MODE_LOITER)  # the station repeats seq 1: answered from history
    f.fly(18.0)
    assert len(f.resumed) == 1 and f.resumed[0]["nav_valid"]
    assert f.resumed[0]["waited_s"] < 1.0  # neutral surfaces until the first nav fix
    assert f.fsw.home() == home
    assert f.fsw.modes.mode is Mode.GLIDE  # seq 2 ran after the restart, at its time
    status2 = f.fsw.radio.cmdq.status(2)
    assert status2.state == State.EXECUTED and status2.changed_us >= 15_000_000 > kill_us
    assert f.fsw.radio.cmdq.status(1).state == State.EXECUTED and f.fsw.radio.cmdq.stats.executed == 2
    executed = [(s.seq, s.time_usec) for s in f.statuses if s.state == State.EXECUTED]
    assert {seq for seq, _ in executed} == {1, 2}
    assert len({t for seq, t in executed if seq == 1}) == 1  # seq 1 executed once, reported again
    assert [(e["seq"], e["state"]) for e in _log(tmp_path)] == [(1, "executed"), (2, "executed")]
    times = f.fsw.mode_time_us()
    assert times[Mode.LOITER] == pytest.approx(status2.changed_us - f.fsw.radio.cmdq.status(1).changed_us,
                                               abs=10_000)
    assert sum(times.values()) == pytest.approx(f.loop.plant.time_us, abs=20_000)
    assert circle is not None and math.isfinite(circle.radius_m)


def test_the_resumed_loiter_circle_is_the_same_place_in_the_new_navigation_frame(tmp_path, flight):
    f = flight()
    f.fly(8.0)
    f.send(1, SET_MODE, d.SAILPLANE_MODE_LOITER)
    f.fly(11.0)
    circle = f.fsw.modes._circle
    old = f.fsw.estimator.origin()
    f.kill()
    f.boot()
    f.fly(12.0)
    new = f.fsw.estimator.origin()
    assert new != old  # the new estimator's frame starts at its own first fix
    r = 3_389_500.0
    moved = f.fsw.modes._circle.center_ne_m
    assert moved[0] == pytest.approx(circle.center_ne_m[0] + (old[0] - new[0]) * r, abs=1.0)
    assert moved[1] == pytest.approx(circle.center_ne_m[1] + (old[1] - new[1]) * r * math.cos(new[0]), abs=1.0)
    assert abs(moved[0] - circle.center_ne_m[0]) > 10.0  # it did move (the vehicle flew on)
    assert f.fsw.modes.mode is Mode.LOITER
    f.kill()  # a second reboot: the positions saved since are in the second frame
    f.boot()
    f.fly(13.0)
    newer = f.fsw.estimator.origin()
    again = f.fsw.modes._circle.center_ne_m
    assert again[0] == pytest.approx(circle.center_ne_m[0] + (old[0] - newer[0]) * r, abs=1.0)
    assert again[1] == pytest.approx(circle.center_ne_m[1] + (old[1] - newer[1]) * r * math.cos(newer[0]), abs=2.0)
    assert f.fsw.home() == old and f.fsw.telemetry().home_lat_rad == old[0]  # home: the flight's first fix


def test_a_kill_between_the_state_and_the_log_write_logs_the_command_once_on_resume(tmp_path, flight, monkeypatch):
    f = flight()
    f.fly(8.0)
    monkeypatch.setattr(StateDir, "log", lambda self, rec: None)  # killed before the log line
    f.send(1, SET_MODE, d.SAILPLANE_MODE_LOITER)
    f.fly(9.0)
    assert f.fsw.radio.cmdq.status(1).state == State.EXECUTED
    f.kill()
    monkeypatch.undo()
    with open(tmp_path / "commands.jsonl", "a") as torn:
        torn.write('{"seq": 1, "comm')  # and a torn line from an earlier kill
    f.boot()
    f.fly(10.0)
    assert [(e["seq"], e["state"]) for e in _log(tmp_path)] == [(1, "executed")]


def test_nothing_is_saved_in_steps_where_nothing_changed(tmp_path, flight):
    f = flight({"APP_CKPT_S": 0.0})
    f.fly(8.0)
    saves = f.persist.dir.saves
    f.fly(18.0)  # 2500 steps of gliding: no change
    assert f.persist.dir.saves == saves


def test_a_signed_frame_accepted_before_a_restart_is_a_replay_after_it(tmp_path, flight):
    """The replay window's floors are in state.json: the bytes of a PARAM_SET the vehicle took
    before a kill, sent again after it, are dropped (RAD_SIGN_ALL=0 lets the rig's unsigned
    heartbeats through; signed frames are checked either way)."""
    from protocols.framing import pack
    from protocols.mavlink import new_mav
    from protocols.signing import sign_outgoing

    key = bytes(range(32))
    f = flight({"RAD_SIGN_ALL": 0}, signing_key=key)
    station = new_mav(255, 190)
    sign_outgoing(station, key)
    first = pack(station, d.MAVLink_param_set_message(1, 1, b"GD_LOIT_RAD", 450.0, d.MAV_PARAM_TYPE_REAL32))
    second = pack(station, d.MAVLink_param_set_message(1, 1, b"GD_LOIT_RAD", 500.0, d.MAV_PARAM_TYPE_REAL32))
    f.fly(1.0)
    f.ground.send_bytes(first)
    f.ground.send_bytes(second)
    f.fly(2.0)  # a parameter change: saved after its step, with the window's floors
    assert f.fsw.params["GD_LOIT_RAD"] == 500.0 and f.fsw.radio.stats.param_sets_ok == 2
    f.kill()
    f.boot()
    assert f.fsw.params["GD_LOIT_RAD"] == 500.0
    f.ground.send_bytes(first)  # recorded before the restart, replayed after it
    f.fly(3.0)
    assert f.fsw.radio.stats.uplink_replayed == 1 and f.fsw.radio.stats.param_sets_ok == 0
    assert f.fsw.params["GD_LOIT_RAD"] == 500.0
