"""The plant's answer to ``link/set``: every request is acknowledged on ``link/ack``, applied or
rejected with the reason, matched to the sender by its request id."""

from __future__ import annotations

import pytest

from protocols.zenoh_net import (LinkAck, LinkSetError, decode_link_ack, decode_link_set, encode_link_ack,
                                 encode_link_set)

S = 1_000_000


def test_each_request_is_acknowledged_with_its_id_and_the_reason(bridge):
    ok = bridge.apply_changes({"light_time_s": 3.0}, 10 * S, request_id="gcs-1")
    assert ok == LinkAck("gcs-1", "applied", None, 10 * S)
    bad = bridge.apply_changes({"loss_good": 7}, 11 * S, request_id="gcs-2")
    assert bad == LinkAck("gcs-2", "rejected", "link/set: link.loss_good: must be <= 1, got 7", 11 * S)
    snap = bridge.snapshot(12 * S)["changes"]
    assert snap["applied"] == 1 and snap["rejected"] == 1 and snap["last"]["id"] == "gcs-1"
    assert bridge.last_ack == bad


@pytest.mark.parametrize("payload, request_id, reason", [
    (b"\xff", None, "link/set payload is not UTF-8 JSON"),
    (b'{"light_time_s": 3}', None, "link/set: field 'id': must be a non-empty string"),
    (b'{"id": "r7", "changes": {"light_time_s": 3}, "colour": 1}', "r7", "link/set: field 'colour': unknown"),
    (b'{"id": "r8", "changes": [1]}', "r8", "link/set: field 'changes': must be an object"),
])
def test_an_unreadable_request_is_rejected_and_counted(bridge, payload, request_id, reason):
    ack = bridge._apply_change(payload, 5 * S)
    assert ack.status == "rejected" and ack.request_id == request_id and ack.reason.startswith(reason)
    assert bridge.changes_rejected == 1 and bridge.changes_applied == 0


def test_link_set_and_ack_payloads_round_trip():
    req = decode_link_set(encode_link_set({"down": {"bit_error_rate": 1e-6}}, "abc"))
    assert req.request_id == "abc" and req.changes == {"down": {"bit_error_rate": 1e-6}}
    assert decode_link_set(encode_link_set({"light_time_s": 1.0})).request_id  # a random id if none is given
    ack = LinkAck("abc", "rejected", "why", 42)
    assert decode_link_ack(encode_link_ack(ack)) == ack
    with pytest.raises(ValueError, match="link/ack payload is not"):
        decode_link_ack(b'{"id": "abc", "status": "maybe", "reason": null, "sim_time_us": 1}')
    with pytest.raises(LinkSetError) as err:
        decode_link_set(b'{"id": "q", "changes": 3}')
    assert err.value.request_id == "q"


def test_a_repeated_request_is_answered_again_and_applied_once(bridge):
    first = bridge.apply_changes({"light_time_s": 3.0}, 10 * S, request_id="gcs-9")
    again = bridge.apply_changes({"light_time_s": 3.0}, 12 * S, request_id="gcs-9")
    assert again == first and first.sim_time_us == 10 * S
    assert bridge.changes_applied == 1
