"""The station counts the plant samples it cannot decode (fuzz: NaN, Infinity, garbage) and
drops them; the next good sample on the same key is taken as usual."""

from __future__ import annotations

import time

import zenoh

from gcs.station import Station
from protocols.zenoh_net import Keys, encode_clock, encode_link_stats, free_tcp_endpoint, session_config

WALL_S = 30.0  # bound of the wait for Zenoh delivery (wall clock: only a broken session hits it)


def _until(cond) -> bool:
    deadline = time.monotonic() + WALL_S
    while not cond():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


def test_undecodable_plant_samples_are_counted_and_dropped():
    endpoint = free_tcp_endpoint()
    session = zenoh.open(session_config(listen=[endpoint]))
    station = Station(endpoint)
    try:
        station.start()
        keys = Keys("sp1")
        clock = session.declare_publisher(keys.sim_clock)
        stats = session.declare_publisher(keys.link_stats)
        # the subscription may take a moment to match: repeat a first good clock until seen
        assert _until(lambda: clock.put(encode_clock(4000)) or station.sim_time_s == 0.004)
        for bad in (b"\x00" * 3, b"not a clock", b""):
            clock.put(bad)
        clock.put(encode_clock(8000))  # same key, same publisher: after the bad ones
        for bad in (b'{"down": {"latency_s": NaN}}', b'{"x": Infinity}', b'{"x": 1e999}', b"\xff", b"[]"):
            stats.put(bad)
        stats.put(encode_link_stats({"profile": "interactive", "in_contact": True}))
        assert _until(lambda: station.sim_time_s == 0.008 and station.link_stats is not None)
        assert station.link_stats == {"profile": "interactive", "in_contact": True}
        assert station.bad_payloads == {"clock": 3, "stats": 5}
    finally:
        station.close()
        session.close()
