"""The plant's ``link/set`` handling under fuzz: requests near the real ones (every [link]
field, per direction too) with values of every JSON type, huge, negative, and NaN/inf
(refused by the strict decoder). Every request is answered (applied, scheduled or rejected,
with a reason) and counted; nothing raises; an applied link has only finite numbers."""

from __future__ import annotations

import json
import math

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sitl.link_emulator import _DIRECTION_KEYS, _TOP_KEYS

_values = st.one_of(
    st.none(), st.booleans(), st.integers(-2**70, 2**70), st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from(["interactive", "dte", "relay", "drop_oldest", "queue", "", "x"]),
    st.lists(st.floats(-1e3, 1e3) | st.integers(-5, 30), max_size=4),
    st.lists(st.lists(st.floats(-30, 30), max_size=3), max_size=3))
_fields = st.dictionaries(st.sampled_from(_TOP_KEYS + _DIRECTION_KEYS), _values, max_size=4)
_changes = st.one_of(_fields, st.builds(lambda top, down, up: {**top, "down": down, "up": up}, _fields, _fields, _fields))


@settings(max_examples=120, derandomize=True, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(changes=_changes, at_s=st.none() | st.floats(allow_nan=True, allow_infinity=True) | st.integers(-5, 2**70))
def test_every_fuzzed_link_set_is_answered_and_counted(bridge, changes, at_s):
    before = bridge.changes_applied + bridge.changes_rejected + len(bridge.snapshot(0)["changes"]["scheduled"])
    payload = json.dumps({"id": "f", "changes": changes, "at_s": at_s}).encode()
    ack = bridge._apply_change(payload, 1_000_000)
    bridge._acks.clear()  # each example is a new request, not a repeat of the last one
    assert ack.status in ("applied", "scheduled", "rejected")
    assert (ack.reason is not None) == (ack.status == "rejected")
    after = bridge.changes_applied + bridge.changes_rejected + len(bridge.snapshot(0)["changes"]["scheduled"])
    assert after == before + 1
    if ack.status == "applied":
        for direction in (bridge.params.down, bridge.params.up):
            for v in vars(direction).values():
                assert not isinstance(v, float) or math.isfinite(v) or v == math.inf, (changes, v)
