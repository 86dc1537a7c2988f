"""Test-harness payloads: fault/set + fault/ack, sim/hold + sim/held, link/set's at_s."""

from __future__ import annotations

import pytest

from protocols.faults import FAULT_TYPES, FAULT_UNITS, fault_type, fault_unit
from protocols.mavlink import dialect
from protocols.zenoh_net import (FaultAck, FaultSet, FaultSetError, Keys, LinkAck, LinkSetError, SimHeld, SimHold,
                                 SimHoldError, decode_fault_ack, decode_fault_set, decode_link_ack, decode_link_set,
                                 decode_sim_held, decode_sim_hold, encode_fault_ack, encode_fault_set,
                                 encode_link_ack, encode_link_set, encode_sim_held, encode_sim_hold)


def test_keys_of_the_harness_channels():
    k = Keys("sp1")
    assert (k.fault_set, k.fault_ack, k.sim_hold, k.sim_held) == (
        "sailplane/sp1/fault/set", "sailplane/sp1/fault/ack", "sailplane/sp1/sim/hold", "sailplane/sp1/sim/held")


def test_unit_and_type_names_are_mavlinks_enum_entries():
    d = dialect()
    assert {getattr(d, full) for full in FAULT_UNITS.values()} == {
        d.FAILURE_UNIT_SENSOR_GYRO, d.FAILURE_UNIT_SENSOR_ACCEL, d.FAILURE_UNIT_SENSOR_BARO,
        d.FAILURE_UNIT_SENSOR_AIRSPEED, d.FAILURE_UNIT_SENSOR_GPS}
    assert [getattr(d, full) for full in FAULT_TYPES.values()] == list(range(8))  # FAILURE_TYPE_OK .. INTERMITTENT
    assert fault_unit("FAILURE_UNIT_SENSOR_GPS") == "nav" and fault_unit(" Baro ") == "baro"
    assert fault_type("failure_type_intermittent") == "intermittent"
    with pytest.raises(ValueError, match=r"must be one of gyro, accel, baro, airspeed, nav \(or FAILURE_UNIT_SENSOR_\*\)"):
        fault_unit("mag")


def test_fault_set_round_trips_with_full_names_at_s_and_params():
    payload = encode_fault_set("FAILURE_UNIT_SENSOR_AIRSPEED", "FAILURE_TYPE_WRONG", "r1", at_s=12,
                               params={"scale": 0.7, "bias": [1, 2, 3]})
    assert decode_fault_set(payload) == FaultSet("r1", "airspeed", "wrong", 0, 12.0, {"scale": 0.7, "bias": [1, 2, 3]})
    minimal = decode_fault_set(b'{"id": "r2", "unit": "nav", "type": "off"}')
    assert minimal == FaultSet("r2", "nav", "off", 0, None, None)
    assert decode_fault_set(encode_fault_set("gyro", "ok")).request_id  # a random id if none is given


@pytest.mark.parametrize("payload, request_id, reason", [
    (b"\xff", None, "fault/set payload is not UTF-8 JSON"),
    (b'{"unit": "gyro", "type": "off"}', None, "fault/set: field 'id': must be a non-empty string"),
    (b'{"id": "a", "unit": "mag", "type": "off"}', "a", "fault/set: field 'unit': must be one of gyro"),
    (b'{"id": "b", "unit": "gyro", "type": 3}', "b", "fault/set: field 'type': must be one of ok, off"),
    (b'{"id": "c", "unit": "gyro", "type": "off", "at_s": -1}', "c", "fault/set: field 'at_s': must be a sim time"),
    (b'{"id": "d", "unit": "gyro", "type": "off", "instance": -1}', "d", "fault/set: field 'instance'"),
    (b'{"id": "e", "unit": "gyro", "type": "off", "params": [1]}', "e", "fault/set: field 'params': must be an object"),
    (b'{"id": "f", "unit": "gyro", "type": "wrong", "params": {"bias": "x"}}', "f",
     "fault/set: field 'params.bias': must be a finite number"),
    (b'{"id": "g", "unit": "gyro", "type": "off", "when": 3}', "g", "fault/set: field 'when': unknown"),
])
def test_a_bad_fault_set_names_its_id_and_the_problem(payload, request_id, reason):
    with pytest.raises(FaultSetError) as err:
        decode_fault_set(payload)
    assert err.value.request_id == request_id and str(err.value).startswith(reason), str(err.value)


def test_fault_ack_round_trips_and_refuses_a_bad_status():
    for ack in (FaultAck("r1", "scheduled", None, 4000, "gyro", "off"), FaultAck(None, "rejected", "why", 0)):
        assert decode_fault_ack(encode_fault_ack(ack)) == ack
    with pytest.raises(ValueError, match="fault/ack payload is not"):
        decode_fault_ack(b'{"id": "r", "status": "done", "reason": null, "sim_time_us": 1, "unit": "gyro", "type": "off"}')
    with pytest.raises(ValueError, match="status must be one of"):
        encode_fault_ack(FaultAck("r", "maybe", None, 0))


def test_sim_hold_and_held_round_trip():
    assert decode_sim_hold(encode_sim_hold("h1", at_s=30)) == SimHold("h1", 30.0, False)
    assert decode_sim_hold(encode_sim_hold("h2", resume=True)) == SimHold("h2", None, True)
    assert decode_sim_hold(b'{"id": "h3"}') == SimHold("h3", None, False)  # hold now
    for held in (SimHeld("h1", "held", None, 30_000_000), SimHeld(None, "rejected", "why", 5)):
        assert decode_sim_held(encode_sim_held(held)) == held
    with pytest.raises(SimHoldError, match="a resume has no at_s") as err:
        decode_sim_hold(b'{"id": "h4", "resume": true, "at_s": 3}')
    assert err.value.request_id == "h4"
    with pytest.raises(SimHoldError, match="field 'resume': must be true or false"):
        decode_sim_hold(b'{"id": "h5", "resume": "yes"}')
    with pytest.raises(ValueError, match="sim/held payload is not"):
        decode_sim_held(b'{"id": "h", "status": "paused", "reason": null, "sim_time_us": 1}')


def test_link_set_carries_an_optional_at_s_and_link_ack_a_scheduled_status():
    req = decode_link_set(encode_link_set({"light_time_s": 3.0}, "l1", at_s=20))
    assert (req.request_id, req.changes, req.at_s) == ("l1", {"light_time_s": 3.0}, 20.0)
    assert decode_link_set(encode_link_set({"light_time_s": 3.0}, "l2")).at_s is None
    with pytest.raises(LinkSetError, match="field 'at_s': must be a sim time") as err:
        decode_link_set(b'{"id": "l3", "changes": {}, "at_s": "soon"}')
    assert err.value.request_id == "l3"
    ack = LinkAck("l1", "scheduled", None, 8000)
    assert decode_link_ack(encode_link_ack(ack)) == ack
