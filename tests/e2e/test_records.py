"""Every on-board record reaches the ground, over the whole stack: relay passes, an outage, 10 % bursty
loss, and a kill -9 of the flight software in the middle of a file transfer.

The shipped relay scenario with its pass plan compressed to fit the suite: two orbiter passes
(-20-100 s and 145-265 s of sim time, 2 s of light time, no store-and-forward) around a 45 s
outage, and Gilbert-Elliott loss of about 10 % on both directions (bursts of ~3 frames). The
vehicle records three telemetry messages every second plus every event and command status
(``REC_PERIOD_S`` = 1), closes a segment every 60 s and sends it by CFDP class 2 at up to
16 kbit/s (``REC_FD_BPS``; a pass carries 32 kbit/s to 2 Mbit/s). The
``restart: flight_sw`` step SIGKILLs the flight software at 60.5 s, half a second after a
segment closed (its transfer is in progress); at 205 s the ground commands
``MAV_CMD_SAILPLANE_RECORD_CLOSE`` and waits until every closed record is on the ground.
Checked from the run report's record count (from the record numbers in the files the station
received) and against the vehicle's own count.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from protocols.data import resolve_example
from protocols.mavlink import new_mav
from protocols.records import read_segment

HOUR_S = 88_775.0 / 24.0  # a Mars local hour
START_H = 2.0
PASS_S = 120.0
PASS_CENTRES_S = (40.0, 205.0)  # passes -20..100 s and 145..265 s of sim time
KILL_S = 60.5
CLOSE_AT_S = 205.0
SEQUENCE = f"""
name: records_across_passes
duration_s: 265
wall_guard_s: 600
steps:
  - name: telemetry
    wait_until: {{mode: GLIDE}}
    timeout_s: 55
  - name: kill -9 in a transfer
    restart: flight_sw
    at: {KILL_S}
    signal: KILL
  - name: out of contact
    wait_until: {{in_contact: false}}
    timeout_s: 120
  - name: the next pass
    wait_until: {{in_contact: true}}
    timeout_s: 150
  - name: close the open segment
    command: MAV_CMD_SAILPLANE_RECORD_CLOSE
    at: {CLOSE_AT_S}
    expect: executed
    timeout_s: 80
    id: close
  - name: every closed record on the ground
    wait_until: {{records.complete: true, sim_time_s: {{ge: {CLOSE_AT_S + 6:g}}}}}
    timeout_s: 55
"""


def _scenario(tmp_path: Path) -> Path:
    text = resolve_example("scenarios", "relay").read_text()
    airframes = resolve_example("scenarios", "relay").parent.parent / "airframes"
    centres = ", ".join(f"{START_H + c / HOUR_S:.7f}" for c in PASS_CENTRES_S)
    replace = {
        'airframe = "../airframes/': f'airframe = "{airframes}/',
        "start_local_time_h = 2.918896": f"start_local_time_h = {START_H}",
        "light_time_s = 750.0": "light_time_s = 2.0",
        "pass_centers_h = [3.0, 15.0]": f"pass_centers_h = [{centres}]",
        "pass_duration_s = 480.0": f"pass_duration_s = {PASS_S}",
        "store_forward_s = 60.0": "store_forward_s = 0.0",
        "p_good_bad = 0.01": "p_good_bad = 0.05",  # P(bad) = 0.05 / 0.35 = 1/7
        "loss_good = 0.001": "loss_good = 0.0",
        "loss_bad = 0.3": "loss_bad = 0.7",  # mean loss 0.7 / 7 = 10 %
        "bit_error_rate = 1e-7": "bit_error_rate = 0.0",
        "edge_error_factor = 10.0": "edge_error_factor = 1.0",
        "[flight_software.params]\n": "[flight_software.params]\nREC_PERIOD_S = 1.0\nREC_SEG_S = 60.0\nREC_FD_BPS = 16000.0\n",
    }
    for old, new in replace.items():
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / "relay_records.toml"
    path.write_text(text)
    return path


@pytest.mark.timeout(400)
def test_every_record_comes_down_across_passes_loss_and_a_restart(tmp_path):
    sequence = tmp_path / "records.yaml"
    sequence.write_text(SEQUENCE)
    out = subprocess.run([sys.executable, "-m", "gcs", "run", str(sequence), "--scenario", str(_scenario(tmp_path)),
                          "--report", str(tmp_path / "report"), "--runs-dir", str(tmp_path / "runs")],
                         cwd=tmp_path, capture_output=True, text=True, timeout=380)
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-3000:]
    report = json.loads((tmp_path / "report" / "report.json").read_text())
    assert report["passed"], out.stdout[-4000:]
    run_dir = next((tmp_path / "runs").iterdir())
    rec = report["records"]

    # the ground's count, from the record numbers: everything closed is down, nothing lost on board
    assert rec["complete"] and rec["missing"] == 0 and rec["lost_on_board"] == 0, rec
    assert rec["received"] >= rec["closed"] > 3 * CLOSE_AT_S  # three telemetry records a second, and events
    # the close: every record made before it is in a closed segment, so on the ground
    (close,) = [c for c in report["commands"] if c["command_name"] == "SAILPLANE_RECORD_CLOSE"]
    assert close["state"] == "executed" and close["executions"] == 1
    numbers, times = [], []
    for path in sorted((run_dir / "records").rglob("rec-*.seg")):
        records, torn = read_segment(path.read_bytes())
        assert torn == 0
        for number, t_us, frame in records:
            assert new_mav(0, 0).parse_buffer(frame)[0].get_srcSystem() == 1  # the vehicle's frame, whole
            numbers.append(number)
            times.append(t_us * 1e-6)
    assert sorted(set(numbers))[:rec["closed"]] == list(range(rec["closed"]))
    assert max(times) >= close["vehicle_execute_at_s"] - 1.5
    # records made in the outage came down in the next pass
    assert any(100.0 < t < 145.0 for t in times)

    # the link did lose frames, and the kill interrupted a transfer that then completed
    (restart,) = json.loads((run_dir / "summary.json").read_text())["restarts"]
    assert restart["signal"] == "SIGKILL" and restart["sim_time_s"] == pytest.approx(KILL_S, abs=0.01)
    assert rec["transfer_events"].get("superseded", 0) >= 1, rec
    down = json.loads((run_dir / "summary.json").read_text())
    lost = _link_lost(run_dir)
    assert lost > 0, down

    # the vehicle's own count agrees: what it closed, the ground has (cumulative over the restart)
    finished = [json.loads(line) for log in sorted(run_dir.glob("flight_sw*.log"))
                for line in log.read_text().splitlines() if line.startswith('{"event": "finished"')]
    assert finished and finished[-1]["records"]["generated"] >= rec["generated"]
    assert finished[-1]["records"]["lost_on_board"] == 0


def _link_lost(run_dir: Path) -> int:
    """Frames the link emulator lost on the downlink (the plant's finished record)."""
    for line in (run_dir / "sitl.log").read_text().splitlines():
        if line.startswith("{") and '"finished"' in line:
            radio = json.loads(line).get("radio") or {}
            down = radio.get("down") or {}
            return int(down.get("lost_frames", 0)) + int(down.get("dropped_frames", 0))
    return 0
