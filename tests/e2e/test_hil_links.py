"""The flight software against the plant over a serial line and in the plant's real-time mode."""

import json
import subprocess
import sys

from support.null_modem import NullModem


def _run(plant_args: list[str], fsw_hil: str | None = None, stop_fsw: bool = False) -> tuple[dict, dict]:
    fsw = None
    plant = subprocess.Popen([sys.executable, "-m", "sitl", "run", "--no-zenoh", *plant_args],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        listening = json.loads(plant.stdout.readline())
        fsw = subprocess.Popen([sys.executable, "-m", "flight_sw", "run", "--hil", fsw_hil or listening["hil"]],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        out, err = plant.communicate(timeout=300)
        assert plant.returncode == 0, err
        if stop_fsw:
            fsw.terminate()  # a serial line does not hang up: the operator stops the flight computer
        fsw_out, fsw_err = fsw.communicate(timeout=60)
        assert fsw.returncode == (143 if stop_fsw else 0), fsw_err
    finally:
        for p in (plant, fsw):
            if p is not None and p.poll() is None:
                p.kill()
    return json.loads(out.strip().splitlines()[-1]), json.loads(fsw_out.strip().splitlines()[-1])


def test_flight_software_flies_the_plant_over_a_serial_pty_pair():
    cable = NullModem()
    try:
        plant, fsw = _run(["--hil", f"serial:{cable.a}:921600", "--duration", "20"], f"serial:{cable.b}:921600",
                          stop_fsw=True)
    finally:
        cable.close()
    assert plant["stats"]["steps"] == 5000
    assert plant["stats"]["controls_accepted"] == 5000 and plant["stats"]["wrong_stamp"] == 0
    assert fsw["steps"] == 5000 and fsw["hil_bad_frames"] == 0
    assert plant["ended"] is None


def test_flight_software_runs_against_the_plants_real_time_mode():
    plant, fsw = _run(["--hil", "tcp:127.0.0.1:0", "--realtime", "--duration", "8"])
    stats = plant["stats"]
    assert plant["wall_time_s"] >= 8.0 - 0.01
    # non-lockstep: the plant waits only for the first answer (the flight software's boot, its
    # control design, takes a moment), then never; it applies the latest answer and nearly every
    # step gets one
    first = stats["first_controls_step"]
    assert first == 0
    assert stats["controls_accepted"] >= 0.9 * (stats["steps"] - first)
    assert fsw["steps"] >= 0.9 * (stats["steps"] - first)
