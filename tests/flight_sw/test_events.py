"""Flight-software events: declarations, the catalogue the ground ships, and the radio sending them.

The radio tests use the real loopback UDP rig of test_radio (everything asserted crossed the wire).
"""

from __future__ import annotations

import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as hs

from flight_sw import estimator, health, mission, modes, params, persist, radio, tlm_plan
from flight_sw.__main__ import main as fsw_main
from flight_sw.app import all_events
from flight_sw.events import EventDef, EventLog, Severity, catalogue_entries, check_catalogue
from flight_sw.soaring import onboard
from protocols.events import ARGS_LEN, CATALOGUE_PATH, catalogue, decode_args, encode_args
from protocols.mavlink import dialect

from test_radio import Rig, of_type, texts

d = dialect()
#: the high byte of every module's ids (contract C3)
BLOCKS = {radio: 0x01, tlm_plan: 0x01, modes: 0x02, estimator: 0x03, health: 0x03, mission: 0x04, onboard: 0x05, params: 0x06, persist: 0x07}


def test_every_event_is_declared_once_in_its_modules_block():
    table = all_events()
    assert [e.id for e in table] == sorted(e.id for e in table)
    assert len({e.id for e in table}) == len({e.name for e in table}) == len(table)
    for module, block in BLOCKS.items():
        for e in getattr(module, "EVENTS", ()):
            assert e.id >> 8 == block, (module.__name__, e.name, hex(e.id))
            assert e in table
    assert [(e.id, e.name) for e in persist.EVENTS] == [(0x0701, "APP_RESUMED")]
    assert {e.name for e in table} >= {"MODE_CHANGED", "CMD_REFUSED", "MISSION_ITEM_REACHED", "SOAR_DECLINED",
                                        "PARAM_SET_REFUSED", "LINK_LOST"}


def test_a_repeated_id_or_name_is_refused():
    a = EventDef(0x0901, "TEST_A", Severity.INFO, "a")
    with pytest.raises(ValueError, match="0x0901 declared twice: TEST_A and TEST_B"):
        check_catalogue([a, EventDef(0x0901, "TEST_B", Severity.INFO, "b")])
    with pytest.raises(ValueError, match="TEST_A declared twice"):
        check_catalogue([a, EventDef(0x0902, "TEST_A", Severity.INFO, "b")])
    with pytest.raises(ValueError, match="bad event name"):
        EventDef(0x0903, "lower", Severity.INFO, "x")


def test_the_shipped_catalogue_equals_the_declarations(capsys):
    """protocols/dialect/events.json is generated: python -m flight_sw events --json > it."""
    shipped = json.loads(CATALOGUE_PATH.read_text())
    assert shipped == catalogue_entries(all_events()), \
        "regenerate: python -m flight_sw events --json > protocols/dialect/events.json"
    assert fsw_main(["events", "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == shipped
    ground = catalogue()
    for e in all_events():
        info = ground.by_name[e.name]
        assert (info.id, info.severity, info.format) == (e.id, int(e.severity), e.format)
    assert fsw_main(["events"]) == 0
    assert "| `0x0201` | `MODE_CHANGED` | INFO | `mode {mode}: {reason}` |" in capsys.readouterr().out


@settings(max_examples=150, deadline=None)
@given(args=hs.dictionaries(hs.text(min_size=1, max_size=12),
                            hs.text(max_size=60) | hs.integers() | hs.floats() | hs.booleans() | hs.none(),
                            max_size=8))
def test_args_always_fit_as_a_json_object(args):
    raw = encode_args(args)
    assert len(raw) <= ARGS_LEN
    back = json.loads(raw)
    assert isinstance(back, dict) and decode_args(raw) == back


def test_args_keep_what_fits_and_say_what_was_cut():
    assert decode_args(encode_args({"mode": "GLIDE", "seq": 3})) == {"mode": "GLIDE", "seq": 3}
    cut = decode_args(encode_args({"seq": 12, "reason": "x" * 80}))
    assert cut["seq"] == 12 and cut["reason"].endswith("~") and len(cut["reason"]) < 40
    assert decode_args(b"not json\0\0") == {"_raw": "not json"}


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


def test_an_emitted_event_goes_down_as_sailplane_event_and_its_statustext(rig):
    rig.step()
    rig.radio.events.emit(modes.MODE_CHANGED, 2_345_678, mode="LOITER", reason="commanded by ground")
    msgs = rig.step() + rig.drain()
    (ev,) = [m for m in of_type(msgs, "SAILPLANE_EVENT") if m.event_id == modes.MODE_CHANGED.id]
    assert (ev.time_boot_ms, ev.severity) == (2345, d.MAV_SEVERITY_INFO)
    # 40 bytes of args: the reason is cut to fit (marked ~); the STATUSTEXT has it whole
    assert decode_args(ev.args) == {"mode": "LOITER", "reason": "commanded ~"}
    assert "mode LOITER: commanded by ground" in texts(msgs)
    kinds = [m.get_type() for _, m in msgs]
    i = [m for _, m in msgs].index(ev)
    assert kinds[i + 1] == "STATUSTEXT"  # the event, then its text


def test_the_radios_own_reports_are_events_with_increasing_sequence(rig):
    msgs = rig.step()
    rig.ground.mav.command_long_send(1, 1, d.MAV_CMD_SAILPLANE_SET_MODE, 0, 99, 0, 0, 0, 0, 0, 0)  # DENIED
    rig.ground.mav.param_request_read_send(1, 1, b"NO_SUCH", -1)
    msgs += rig.run(0.1)
    events = of_type(msgs, "SAILPLANE_EVENT")
    assert [catalogue().by_id[m.event_id].name for m in events] == ["LINK_UP", "CMD_REFUSED", "PARAM_UNKNOWN"]
    assert [m.sequence for m in events] == [1, 2, 3]
    refused = events[1]
    # the text does not fit the 40 bytes beside the others: left out there, whole in the STATUSTEXT
    assert decode_args(refused.args) == {"command": d.MAV_CMD_SAILPLANE_SET_MODE, "result": "DENIED"}
    assert refused.severity == d.MAV_SEVERITY_WARNING and "mode 99 unknown" in texts(msgs)
    assert rig.radio.events.counts["CMD_REFUSED"] == 1
    assert rig.radio.stats.events_sent == 3 and rig.radio.stats.events_unsent == 0


def test_link_loss_and_return_are_events(rig):
    rig.step()
    loss_s = rig.params["RAD_LOSS_S"]
    msgs = rig.run(loss_s + 0.5)
    rig.heartbeat()
    msgs += rig.run(0.1)
    names = [catalogue().by_id[m.event_id].name for m in of_type(msgs, "SAILPLANE_EVENT")]
    assert names == ["LINK_UP", "LINK_LOST", "LINK_UP"] or names == ["LINK_LOST", "LINK_UP"]
    assert f"ground link lost: no heartbeat for {loss_s:g} s" in texts(msgs)


def test_recent_events_are_repeated_without_their_text():
    rig = Rig({"RAD_EVT_HZ": 10.0, "RAD_EVT_N": 2})
    try:
        msgs = rig.step()  # LINK_UP is sequence 1
        for seq in (1, 2, 3):
            rig.radio.events.emit(mission.MISSION_ITEM_REACHED, 1_000_000, seq=seq)
        msgs += rig.run(0.45)  # 4 repeats at 10 Hz of the 2 most recent, in turn
        events = [(m.sequence, decode_args(m.args).get("seq")) for m in of_type(msgs, "SAILPLANE_EVENT")]
        assert events[:4] == [(1, None), (2, 1), (3, 2), (4, 3)]
        assert events[4:] == [(3, 2), (4, 3), (3, 2), (4, 3)]
        assert rig.radio.stats.event_repeats == 4 and rig.radio.stats.events_sent == 4
        assert texts(msgs).count("mission item 2 reached") == 1
    finally:
        rig.close()


def test_an_undrained_log_drops_the_oldest_and_counts_them():
    log = EventLog(capacity=2)
    for i in range(5):
        log.emit(mission.MISSION_ITEM_REACHED, i, seq=i)
    assert [e.args["seq"] for e in log.drain()] == [3, 4]
    assert log.overflowed == 3 and log.counts["MISSION_ITEM_REACHED"] == 5 and len(log.recent) == 5


def test_the_declaration_modules_import_no_component():
    """params.py and events.py are what components import; the tables are assembled in app.py.
    (params.all_params importing every component once made 17 files one import circle.)"""
    import ast
    from pathlib import Path

    from flight_sw import events

    for module, allowed in ((params, {"flight_sw.events"}), (events, set())):
        tree = ast.parse(Path(module.__file__).read_text())
        imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
        imported |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        assert {m for m in imported if m.startswith("flight_sw")} <= allowed, module.__name__
