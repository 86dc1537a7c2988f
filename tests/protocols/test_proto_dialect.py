"""Sailplane MAVLink dialect: ids, round trips, generation cache and concurrency."""

import glob
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pymavlink
import pytest
from numpy.testing import assert_allclose

from protocols.mavlink import DIALECT_XML, FrameParser, dialect, dialect_hash, new_mav

REPO = Path(__file__).resolve().parents[2]


def _pymavlink_ids():
    """Message ids and MAV_CMD values of every dialect shipped with pymavlink (not ours, which
    ``make venv`` installs beside them)."""
    msgs, cmds = set(), set()
    for f in glob.glob(os.path.join(os.path.dirname(pymavlink.__file__), "dialects", "v20", "*.xml")):
        if os.path.basename(f) in ("all.xml", "sailplane.xml"):
            continue
        root = ET.parse(f).getroot()
        msgs |= {int(m.get("id")) for m in root.iter("message")}
        for e in root.iter("enum"):
            if e.get("name") == "MAV_CMD":
                cmds |= {int(x.get("value")) for x in e.iter("entry")}
    return msgs, cmds


def test_ids_do_not_collide_with_pymavlink_dialects():
    msgs, cmds = _pymavlink_ids()
    d = dialect()
    assert d.MAVLINK_MSG_ID_SOARING_STATUS == 42500
    assert d.MAVLINK_MSG_ID_SOARING_STATUS not in msgs
    for cmd in (d.MAV_CMD_SAILPLANE_DYNAMIC_SOARING, d.MAV_CMD_SAILPLANE_SET_MODE):
        assert cmd not in cmds


def test_modes_and_units():
    d = dialect()
    names = ["DEPLOY", "GLIDE", "LOITER", "MISSION", "SOAR", "SAFE"]
    assert [getattr(d, f"SAILPLANE_MODE_{n}") for n in names] == list(range(6))
    units = d.MAVLink_soaring_status_message.fieldunits_by_name
    assert units == {
        "time_usec": "us",
        "total_energy": "J",
        "energy_rate": "W",
        "wind_gradient": "1/s",
        "wind_gradient_sigma": "1/s",
        "planned_gain": "J",
        "measured_gain": "J",
    }


def _roundtrip(msg):
    frame = msg.pack(new_mav(7, 1))
    parser = FrameParser(new_mav(255, 190))
    out = parser.feed(frame)
    assert len(out) == 1 and parser.bad == 0
    assert out[0].get_srcSystem() == 7
    return out[0]


def test_soaring_status_roundtrip():
    d = dialect()
    fields = dict(
        time_usec=2**40 + 12345,
        mode=d.SAILPLANE_MODE_SOAR,
        total_energy=1.25e5,
        energy_rate=-3.5,
        wind_gradient=0.12,
        wind_gradient_sigma=0.01,
        cycle_index=4_000_000_000,
        cycle_phase=0.75,
        planned_gain=310.0,
        measured_gain=287.5,
    )
    got = _roundtrip(d.MAVLink_soaring_status_message(**fields))
    assert got.get_type() == "SOARING_STATUS"
    assert (got.time_usec, got.mode, got.cycle_index) == (fields["time_usec"], 4, fields["cycle_index"])
    for name in ("total_energy", "energy_rate", "wind_gradient", "wind_gradient_sigma", "cycle_phase", "planned_gain", "measured_gain"):
        assert_allclose(getattr(got, name), fields[name], rtol=1e-6)  # float32 on the wire


def test_dynamic_soaring_command_roundtrip():
    d = dialect()
    params = (1.0, 0.08, 100.0, 600.0, 270.0, 1.0, 0.0)
    msg = d.MAVLink_command_long_message(1, 1, d.MAV_CMD_SAILPLANE_DYNAMIC_SOARING, 0, *params)
    got = _roundtrip(msg)
    assert got.command == 31100
    assert_allclose([got.param1, got.param2, got.param3, got.param4, got.param5, got.param6, got.param7], params, rtol=1e-6)
    got = _roundtrip(d.MAVLink_command_long_message(1, 1, d.MAV_CMD_SAILPLANE_SET_MODE, 0, d.SAILPLANE_MODE_SAFE, 0, 0, 0, 0, 0, 0))
    assert (got.command, got.param1) == (31101, 5.0)


def _env(cache):
    env = dict(os.environ, SAILPLANE_CACHE_DIR=str(cache), PYTHONPATH=str(REPO))
    return env


_PRINT_PATH = "from protocols import mavlink as m; d = m.dialect(); print(d.__file__); assert d.MAVLINK_MSG_ID_SOARING_STATUS == 42500"


def test_generation_cached_by_hash(tmp_path):
    cache = tmp_path / "cache"
    run = lambda: subprocess.run([sys.executable, "-c", _PRINT_PATH], env=_env(cache), cwd=REPO, capture_output=True, text=True, check=True)
    first = Path(run().stdout.strip())
    assert first.parent == cache
    assert dialect_hash()[:24] in first.name
    mtime_ns = first.stat().st_mtime_ns
    assert Path(run().stdout.strip()) == first
    assert first.stat().st_mtime_ns == mtime_ns, "cached bindings were regenerated"
    first.unlink()
    assert Path(run().stdout.strip()) == first and first.is_file(), "deleted bindings not regenerated"
    assert not list(cache.glob(".build-*")), "temporary build folders left behind"


def test_hash_follows_xml_content(tmp_path):
    edited = tmp_path / "sailplane.xml"
    edited.write_text(DIALECT_XML.read_text().replace("Dynamic-soaring summary", "Dynamic soaring summary"))
    assert dialect_hash(edited) != dialect_hash(DIALECT_XML)
    assert dialect_hash(DIALECT_XML) == dialect_hash(DIALECT_XML)


def test_concurrent_generation_into_empty_cache(tmp_path):
    cache = tmp_path / "cache"
    procs = [
        subprocess.Popen([sys.executable, "-c", _PRINT_PATH], env=_env(cache), cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for _ in range(4)
    ]
    results = [p.communicate(timeout=120) + (p.returncode,) for p in procs]
    for out, err, rc in results:
        assert rc == 0, err
    assert len({out.strip() for out, _, _ in results}) == 1
    assert len(list(cache.glob("sailplane_*.py"))) == 1
    assert not list(cache.glob(".build-*"))


def test_cli(tmp_path):
    import json

    env = _env(tmp_path / "cache")
    out = subprocess.run([sys.executable, "-m", "protocols", "--json"], env=env, cwd=REPO, capture_output=True, text=True, check=True)
    info = json.loads(out.stdout)
    assert info["messages"] == {"SOARING_STATUS": 42500, "SAILPLANE_COMMAND": 42501, "SAILPLANE_COMMAND_STATUS": 42502,
                                "SAILPLANE_EVENT": 42503, "SAILPLANE_CFDP_PDU": 42504, "SAILPLANE_RECORD_STATUS": 42505}
    assert info["commands"] == {"MAV_CMD_SAILPLANE_DYNAMIC_SOARING": 31100, "MAV_CMD_SAILPLANE_SET_MODE": 31101,
                                "MAV_CMD_SAILPLANE_RECORD_CLOSE": 31102}
    assert info["sha256"] == dialect_hash()
    assert Path(info["bindings"]).is_file()
    out = subprocess.run([sys.executable, "-m", "protocols", "--help"], env=env, cwd=REPO, capture_output=True, text=True, check=True)
    assert "usage" in out.stdout


@pytest.mark.parametrize("ids", [(-1, 1), (1, 256), (1.0, 1)])
def test_new_mav_rejects_bad_ids(ids):
    with pytest.raises(ValueError, match="0..255"):
        new_mav(*ids)
