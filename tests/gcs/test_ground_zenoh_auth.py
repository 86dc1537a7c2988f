"""``--zenoh-auth``: the plant process requires the credentials, the bridge and the station present them.

The refusal itself (no telemetry, no uplink for a peer without valid credentials) is shown
with bare sessions in ``tests/protocols/test_proto_zenoh_auth.py``; here each process or
class that takes the option is checked to use it.
"""

import json
import os
import subprocess
import sys
import threading
import time

import pytest
import zenoh

from gcs.bridge import GroundBridge
from gcs.interactive import free_udp_port
from gcs.station import Station, StationError
from gcs.up import zenoh_credentials
from protocols.zenoh_net import (CredentialsError, Keys, close_quietly, decode_clock, encode_clock, free_tcp_endpoint,
                                 load_credentials, session_config)
from sitl.minimal_client import run_minimal_client

WALL_GUARD_S = 30.0  # I/O guard only


@pytest.fixture
def creds_file(tmp_path):
    path = tmp_path / "zenoh-credentials"
    path.write_text("ground:Zq3-secret\n")
    os.chmod(path, 0o600)
    return path


def test_the_plant_process_serves_only_authenticated_peers(creds_file, tmp_path):
    endpoint, keys, steps = free_tcp_endpoint(), Keys("auth-hil"), 250
    proc = subprocess.Popen([sys.executable, "-m", "sitl", "run", "--hil", "tcp:127.0.0.1:0", "--zenoh-listen",
                             endpoint, "--zenoh-auth", str(creds_file), "--steps", str(steps),
                             "--vehicle-id", keys.vehicle_id], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    sessions: list = []
    try:
        listening = json.loads(proc.stdout.readline() or "{}")
        assert listening.get("zenoh_auth") is True, proc.stderr.read() if proc.poll() is not None else listening
        clocks: dict[str, list[int]] = {"ground": [], "outsider": []}
        arrived = threading.Event()
        last_us = (steps - 5) * 4000  # the plant publishes sim/clock every 5th step

        def on_clock(name):
            def cb(sample):
                clocks[name].append(decode_clock(sample.payload))
                if clocks[name][-1] == last_us:
                    arrived.set()
            return cb

        for name, creds in (("outsider", None), ("ground", load_credentials(creds_file))):
            s = zenoh.open(session_config(connect=[endpoint], credentials=creds))
            sessions.append(s)
            s.declare_subscriber(keys.sim_clock, on_clock(name))
        # the plant waits in lockstep for this client: nothing is published before we subscribed
        assert run_minimal_client(listening["hil"], steps).steps == steps
        assert arrived.wait(WALL_GUARD_S), clocks["ground"][-3:]
        out, err = proc.communicate(timeout=WALL_GUARD_S)
        assert proc.returncode == 0, err
        assert clocks["ground"][-1] == last_us and len(clocks["ground"]) >= steps // 10
        assert clocks["outsider"] == []
    finally:
        close_quietly(*sessions)
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def test_the_plant_refuses_an_unusable_credentials_file(tmp_path, capsys):
    from sitl.__main__ import main

    bad = tmp_path / "creds"
    bad.write_text("ground:pw\n")
    os.chmod(bad, 0o644)
    assert main(["run", "--hil", "tcp:127.0.0.1:0", "--zenoh-listen", free_tcp_endpoint(),
                 "--zenoh-auth", str(bad)]) == 2
    assert "chmod 600" in capsys.readouterr().err


def _auth_listener(creds):
    endpoint = free_tcp_endpoint()
    return endpoint, zenoh.open(session_config(listen=[endpoint], credentials=creds))


def test_the_bridge_presents_its_credentials(creds_file):
    creds = load_credentials(creds_file)
    endpoint, plant = _auth_listener(creds)
    bridges = [GroundBridge(zenoh_connect=[endpoint], endpoints=[f"udp:127.0.0.1:{free_udp_port()}"], credentials=c)
               for c in (creds, None)]
    try:
        for b in bridges:
            b.start()  # zenoh.open tries the plant once before it returns
        assert [b.zenoh_peers() for b in bridges] == [1, 0]
    finally:
        for b in bridges:
            b.close()
        close_quietly(plant)


def test_the_station_presents_its_credentials(creds_file):
    creds = load_credentials(creds_file)
    keys = Keys("sp1")
    endpoint, plant = _auth_listener(creds)
    stations = [Station(endpoint, zenoh_credentials=creds), Station(endpoint)]
    try:
        for s in stations:
            s.start()
        deadline = time.monotonic() + WALL_GUARD_S
        while stations[0].sim_time_us == 0 and time.monotonic() < deadline:  # until its subscription is known
            plant.put(keys.sim_clock, encode_clock(1_000_000))
            time.sleep(0.02)
        assert stations[0].sim_time_us == 1_000_000
        plant.put(keys.sim_clock, encode_clock(2_000_000))
        assert stations[0].wait_until(lambda st: st.sim_time_us == 2_000_000, None, wall_guard_s=WALL_GUARD_S)
        assert stations[1].sim_time_us == 0  # refused: it never got a sample
        with pytest.raises(StationError, match="requires credentials"):  # and says why it may be
            stations[1].wait_until(lambda st: st.sim_time_us > 0, None, wall_guard_s=0.2)
    finally:
        for s in stations:
            s.close()
        close_quietly(plant)


def test_launchers_create_credentials_only_when_they_start_the_plant(tmp_path, creds_file):
    assert zenoh_credentials(None, create=True) is None
    assert zenoh_credentials(str(creds_file), create=False).user == "ground"
    with pytest.raises(CredentialsError, match="No such file"):
        zenoh_credentials(str(tmp_path / "new"), create=False)  # attaching: the stack's file is needed
    made = zenoh_credentials(str(tmp_path / "new"), create=True)
    assert made is not None and load_credentials(tmp_path / "new") == made
    assert zenoh_credentials(str(tmp_path / "new"), create=True) == made  # kept, never rewritten
