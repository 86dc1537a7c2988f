"""``sailplane up``: three processes, a run folder, clean stops."""

import json
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink import mavutil

from protocols.link import open_link
from support.procs import children_of, wait_gone

ROOT = Path(__file__).resolve().parents[2]
SAILPLANE = shutil.which("sailplane", path=str(Path(sys.executable).parent)) or "sailplane"


def test_up_runs_the_stack_for_a_duration_and_leaves_a_run_folder(tmp_path):
    ground = open_link("udp:127.0.0.1:0", listen=True, source_system=255, source_component=190)
    try:
        run = subprocess.run([SAILPLANE, "up", "--scenario", "interactive", "--duration", "30", "--headless",
                              "--runs-dir", str(tmp_path), "--endpoint", f"udp:127.0.0.1:{ground.local_port}"],
                             capture_output=True, text=True, timeout=300)
        received = ground.recv(0.5)
    finally:
        ground.close()
    assert run.returncode == 0, run.stderr + run.stdout
    (run_dir,) = list(tmp_path.iterdir())
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["stopped_by"] == "end of run"
    assert summary["verdict"] == "completed" and summary["failure"] is None and summary["error"] is None
    assert summary["reason"] == "end of run at sim time 30.0 s"
    assert {p["exit_status"] for p in summary["processes"].values()} == {0}
    assert summary["plant"]["sim_time_s"] == 30.0
    assert summary["fsw"]["steps"] == 7500
    for name in ("sitl.log", "flight_sw.log", "bridge.log", "flight.tlog"):
        assert (run_dir / name).is_file(), name
    # the tlog holds what crossed the bridge: the vehicle's heartbeats among them
    log = mavutil.mavlink_connection(str(run_dir / "flight.tlog"))
    types = set()
    while (m := log.recv_match()) is not None:
        types.add(m.get_type())
    assert {"HEARTBEAT", "ATTITUDE"} <= types
    assert received, "the downlink reached the ground endpoint"
    # the headless console printed what the station knew, from telemetry
    console = [l for l in run.stdout.splitlines() if l.startswith("t=")]
    assert len(console) >= 2 and all(" alt " in l for l in console)
    assert " link up" in console[-1]
    # the scenario's [flight_software.params] (DEP_CTRL_S = 0: already deployed) reached it
    assert "GLIDE" in console[-1]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_an_operator_signal_stops_all_three_and_leaves_no_child(tmp_path, sig):
    proc = subprocess.Popen([SAILPLANE, "up", "--scenario", "interactive", "--headless", "--runs-dir", str(tmp_path),
                             "--endpoint", "udp:127.0.0.1:9"], stdout=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert line.startswith("run "), line
        kids = children_of(proc.pid)
        assert len(kids) == 3
        proc.send_signal(sig)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0
    assert wait_gone(list(kids), within_s=5) == []
    (run_dir,) = list(tmp_path.iterdir())
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["stopped_by"] == "signal" and summary["operator_signal"] == sig.name
    assert summary["verdict"] == "stopped" and summary["failure"] is None
    assert summary["reason"].startswith("stopped by the operator")


def test_a_scenario_that_fails_validation_prints_the_plants_error(tmp_path):
    scenario = tmp_path / "bad.toml"
    text = (ROOT / "examples" / "scenarios" / "interactive.toml").read_text()
    text = text.replace('airframe = "', f'airframe = "{ROOT / "examples" / "scenarios"}/', 1)
    scenario.write_text(re.sub(r"(?m)^duration_s = .*$", "duration_s = -5", text))
    run = subprocess.run([SAILPLANE, "up", "--scenario", str(scenario), "--headless", "--runs-dir", str(tmp_path / "runs"),
                          "--endpoint", "udp:127.0.0.1:9"], capture_output=True, text=True, timeout=120)
    assert run.returncode == 2, run.stderr
    # the plant's own one-line error, naming file and field, on the launcher's stderr
    assert f"sitl: error: {scenario}: duration_s: must be > 0" in run.stderr, run.stderr
    (run_dir,) = list((tmp_path / "runs").iterdir())
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["verdict"] == "failed"
    failure = summary["failure"]
    assert failure["process"] == "sitl" and failure["exit_status"] == 2 and failure["during"] == "start-up"
    assert failure["error"].startswith(f"sitl: error: {scenario}: duration_s:")


# -- signing: what the launcher derives from the scenario's link, and the key it provisions ------

def test_signing_boot_parameters_follow_the_scenario_link_profile(tmp_path):
    from gcs.up import ProcessError, scenario_fsw_params, scenario_link_profile

    assert scenario_link_profile("relay") == "relay" and scenario_link_profile("deploy") == "interactive"
    assert scenario_fsw_params("relay")[-1] == "RAD_SIGN_ALL=1"  # every uplink frame signed
    assert scenario_fsw_params("dte")[-1] == "RAD_SIGN_ALL=1"
    assert "RAD_SIGN_ALL=0" in scenario_fsw_params("interactive")  # the bench scenario says so explicitly
    assert not any(p.startswith("RAD_SIGN_ALL") for p in scenario_fsw_params("deploy"))  # the default: 1
    assert scenario_fsw_params("deploy", allow_unsigned=True)[-1] == "RAD_SIGN_ALL=0"
    with pytest.raises(ProcessError, match="only on an interactive link"):
        scenario_fsw_params("relay", allow_unsigned=True)
    bad = tmp_path / "bad.toml"
    bad.write_text('[link]\nprofile = "dte"\n[flight_software.params]\nRAD_SIGN_ALL = 0\n')
    with pytest.raises(ProcessError, match="not on 'dte'"):
        scenario_fsw_params(str(bad))


def test_the_launcher_provisions_the_vehicle_key_and_states_its_path(tmp_path, monkeypatch):
    from gcs.up import provision_signing
    from protocols.signing import SigningError, new_key_file

    monkeypatch.setenv("SAILPLANE_KEY_DIR", str(tmp_path / "keys"))
    path, key, text = provision_signing("sp1", None, False, "relay")
    assert path == str(tmp_path / "keys" / "sp1.key") and key is not None and f"key {path} (created)" in text
    assert provision_signing("sp1", None, False, "relay")[1:] == (key, f"signing: vehicle sp1 key {path} (provisioned)")
    given = new_key_file(tmp_path / "given.key")
    assert provision_signing("sp1", str(tmp_path / "given.key"), False, "relay")[1] == given  # explicit wins
    assert provision_signing("sp1", None, True, "interactive")[:2] == (None, None)
    assert provision_signing("sp1", None, True, None)[:2] == (None, None)  # attached: the station's choice
    with pytest.raises(SigningError, match="requires signing"):
        provision_signing("sp1", None, True, "relay")


# -- boot parameters derived from the scenario's link -------------------------------------------

def test_the_telemetry_budget_follows_the_scenarios_link_and_explicit_params_win(tmp_path):
    from gcs.up import scenario_fsw_params

    assert {"RAD_DL_BPS=2000.0", "RAD_DL_OVH_B=8"} <= set(scenario_fsw_params("dte"))
    assert {"RAD_DL_BPS=32000.0", "RAD_DL_OVH_B=16"} <= set(scenario_fsw_params("relay"))  # a pass's edge
    assert not any(p.startswith("RAD_DL_") for p in scenario_fsw_params("interactive"))  # 0: unlimited
    airframe = ROOT / "examples" / "airframes" / "mars_sailplane.toml"
    scenario = tmp_path / "slow.toml"
    scenario.write_text(f'airframe = "{airframe}"\n[link]\nprofile = "dte"\nrate_bps = 8000.0\n'
                        '[link.down]\nrate_bps = 500.0\n[flight_software.params]\nRAD_DL_OVH_B = 3\n')
    params = dict(p.split("=") for p in scenario_fsw_params(str(scenario)))
    assert (params["RAD_DL_BPS"], params["RAD_DL_OVH_B"]) == ("500.0", "3")  # [link.down] over [link]; explicit wins


def test_the_launchers_link_profile_numbers_are_the_plants():
    from gcs.up import LINK_PROFILE_DOWNLINK
    from sitl.link_emulator import PROFILES, LinkParams

    assert set(LINK_PROFILE_DOWNLINK) == set(PROFILES)
    for profile, (rate_bps, overhead) in LINK_PROFILE_DOWNLINK.items():
        down = LinkParams.defaults(profile).down
        assert rate_bps == (down.rate_min_bps if profile == "relay" else down.rate_bps), profile
        assert overhead == down.overhead_bytes, profile
