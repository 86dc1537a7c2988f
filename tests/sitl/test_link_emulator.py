"""The Mars radio link emulator: the pure core on simulation time, and the plant process with --radio."""

import dataclasses
import json
import math
import socket
import statistics
import subprocess
import sys
import threading
import time
from dataclasses import replace

import pytest
import zenoh

from protocols.mavlink import FrameParser, new_mav
from protocols.zenoh_net import (Keys, decode_link_stats, encode_link_set, free_tcp_endpoint,
                                 session_config)
from sitl.config import ConfigError, Section
from sitl.link_emulator import (SOL_S, DirectionParams, LinkEmulator, LinkParams, parse_link,
                                with_direction)
from sitl.minimal_client import run_minimal_client
from sitl.scenario import load_scenario

STEP_US = 4000
S = 1_000_000


def heartbeat(seq: int) -> bytes:
    mav = new_mav(1, 1)
    mav.seq = seq % 256
    return bytes(mav.heartbeat_encode(1, 3, 0, seq % 2**32, 4).pack(mav))


def params(profile="interactive", **direction) -> LinkParams:
    p = LinkParams.defaults(profile)
    return with_direction(p, **direction) if direction else p


def run_steps(direction, t0_us, t1_us, offers=()):
    """Poll ``direction`` on the 4 ms grid; ``offers`` = {step_time_us: frame}. Returns [(t_us, frame)]."""
    out = []
    offers = dict(offers)
    for t in range(t0_us, t1_us, STEP_US):
        if t in offers:
            direction.offer(offers[t], t)
        out += [(t, f) for f in direction.deliver(t)]
    return out


# -- latency ---------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["down", "up"])
def test_measured_one_way_latency_equals_configured_within_one_step(name):
    p = replace(params("interactive"), light_time_s=750.0)
    p = replace(p, down=replace(p.down, store_forward_s=1.0), up=replace(p.up, store_forward_s=1.0))
    emu = LinkEmulator(p, seed=1)
    d = getattr(emu, name)
    frames = {k * 1_000_000 + 4000 * k: heartbeat(k) for k in range(20)}  # on the step grid
    got = run_steps(d, 0, 800 * S, frames)
    assert len(got) == 20
    sent_at = {f: t for t, f in frames.items()}
    for t, f in got:
        latency = t - sent_at[f]
        assert 751 * S <= latency <= 751 * S + STEP_US
    assert d.snapshot(800 * S)["latency_s"] == 751.0


def test_interactive_profile_delivers_in_the_same_step_unchanged():
    emu = LinkEmulator(params("interactive"), seed=0)
    f = heartbeat(1)
    emu.down.offer(f, 4000)
    assert emu.down.deliver(4000) == [f]
    assert emu.in_contact(0) and emu.in_contact(10 * SOL_S * 1e6)


# -- rate and queue --------------------------------------------------------------------------

def test_rate_limiting_spaces_deliveries_by_frame_bits_over_rate():
    p = replace(params("interactive", rate_bps=2000.0, overhead_bytes=8), light_time_s=10.0)
    emu = LinkEmulator(p, seed=0)
    f = heartbeat(0)
    for k in range(10):
        emu.down.offer(f, 0)
    got = emu.down.pop_due(100 * S)
    assert len(got) == 10
    bits = (len(f) + 8) * 8
    spacing = bits / 2000.0 * 1e6
    assert got[0][0] == pytest.approx(10 * S + spacing)
    for (a, _), (b, _) in zip(got, got[1:]):
        assert b - a == pytest.approx(spacing)


@pytest.mark.parametrize("policy, kept", [("drop_newest", [0, 1, 2, 3]), ("drop_oldest", [0, 7, 8, 9])])
def test_full_queue_policy_is_applied_and_counted(policy, kept):
    p = params("interactive", rate_bps=1000.0, queue_bytes=100, queue_full=policy)
    emu = LinkEmulator(p, seed=0)
    frames = [bytes([k]) * 30 for k in range(10)]
    for f in frames:
        emu.down.offer(f, 0)  # frame 0 goes on the air at once, 3 fit in 100 bytes of queue
    st = emu.down.snapshot(0)
    assert st["dropped"]["queue_full"] == 6 and st["queue_bytes"] == 90 and st["queue_frames"] == 3
    got = emu.down.deliver(10 * S)
    assert [f[0] for f in got] == kept
    st = emu.down.snapshot(10 * S)
    assert st["offered_frames"] - st["delivered_frames"] == st["dropped_frames"] == 6
    assert st["dropped_bytes"] == 180


# -- loss and corruption ---------------------------------------------------------------------

def test_gilbert_elliott_loss_matches_its_stationary_value_and_is_bursty():
    d = DirectionParams(p_good_bad=0.05, p_bad_good=0.2, loss_good=0.01, loss_bad=0.5)
    p = replace(params("interactive"), down=d)
    assert d.stationary_loss == pytest.approx(0.8 * 0.01 + 0.2 * 0.5)
    emu = LinkEmulator(p, seed=3)
    n = 100_000
    lost = []
    for k in range(n):
        f = k.to_bytes(4, "little")
        emu.down.offer(f, k)
        lost.append(not emu.down.deliver(k))
    rate = sum(lost) / n
    assert rate == pytest.approx(d.stationary_loss, abs=0.01)
    assert emu.down.stats.dropped_loss == sum(lost)
    after_loss = [b for a, b in zip(lost, lost[1:]) if a]
    assert sum(after_loss) / len(after_loss) > 2 * rate  # losses come in bursts


def test_corrupted_frames_are_delivered_counted_and_fail_the_crc():
    emu = LinkEmulator(params("interactive", bit_error_rate=1e-3), seed=7)
    sent = [heartbeat(k) for k in range(3000)]
    got = []
    for k, f in enumerate(sent):
        emu.up.offer(f, k * STEP_US)
        got += emu.up.deliver(k * STEP_US)
    assert len(got) == len(sent)  # corruption does not drop
    changed = [g for g, s in zip(got, sent) if g != s]
    # P(corrupt) = 1 - (1 - 1e-3)^(21*8) = 15.5 %
    assert 0.12 < len(changed) / len(sent) < 0.19
    assert emu.up.stats.corrupted_frames == len(changed)
    parser = FrameParser(new_mav(0, 0))
    for g in changed:
        assert parser.feed_datagram(g) == []
    assert parser.bad == len(changed)
    assert len(parser.feed_datagram(b"".join(s for g, s in zip(got, sent) if g == s))) == len(sent) - len(changed)


def test_same_seed_same_output_other_seed_differs():
    p = LinkParams.defaults("relay")

    def run(seed):
        emu = LinkEmulator(p, seed=seed)
        out = []
        for k in range(0, 2000):
            t = 60 * S + k * 200_000
            emu.down.offer(heartbeat(k), t)
            emu.up.offer(heartbeat(k), t)
            out += emu.down.pop_due(t) + emu.up.pop_due(t)
        return out + emu.down.pop_due(10 * SOL_S * S) + emu.up.pop_due(10 * SOL_S * S)

    assert run(1) == run(1)
    assert run(1) != run(2)


# -- contacts --------------------------------------------------------------------------------

def test_relay_schedule_gives_two_passes_a_sol_of_eight_minutes():
    emu = LinkEmulator(LinkParams.defaults("relay"), seed=0)
    sol_us = round(SOL_S * S)
    in_contact = sum(emu.in_contact(t) for t in range(0, sol_us, S))  # every sim second of a sol
    passes = emu.schedule.passes(0, sol_us)
    assert len(passes) == 2
    assert all((b - a) == pytest.approx(480 * S) for a, b in passes)
    assert in_contact == pytest.approx(2 * 480, abs=2)
    # MRO near 03:00 and 15:00 local: start_local_time_h 12 -> 15:00 is 3 Mars hours in
    hour = SOL_S / 24
    centres = sorted(((a + b) / 2 / S) for a, b in passes)
    assert centres == pytest.approx([3 * hour, 15 * hour])


def test_relay_rate_rises_with_elevation_and_errors_are_worse_at_the_edges():
    emu = LinkEmulator(LinkParams.defaults("relay"), seed=0)
    a, b = emu.schedule.passes(0, round(SOL_S * S))[0]
    edge, mid = emu.down.rate_bps(a), emu.down.rate_bps((a + b) / 2)
    assert edge == pytest.approx(32_000) and mid == pytest.approx(2_000_000)
    assert emu.down.rate_bps(a + 60 * S) < emu.down.rate_bps(a + 120 * S) < mid
    assert emu.down._error_factor(a) == pytest.approx(10.0) and emu.down._error_factor((a + b) / 2) == pytest.approx(1.0)


def test_nothing_reaches_or_leaves_the_vehicle_outside_a_relay_pass():
    p = replace(LinkParams.defaults("relay"), start_local_time_h=0.0)
    emu = LinkEmulator(p, seed=4)
    horizon = round(2 * SOL_S * S)
    passes = emu.schedule.passes(0, horizon + round(SOL_S * S))
    # offers at irregular times over two sols; sim time jumps by up to ~15 min between calls
    up_got, down_got = [], []
    t = 0
    k = 0
    while t < horizon:
        emu.up.offer(heartbeat(k), t)
        emu.down.offer(heartbeat(k), t)
        up_got += emu.up.pop_due(t)
        down_got += emu.down.pop_due(t)
        k += 1
        t += (k * 7919) % (900 * S) + 1
    up_got += emu.up.pop_due(horizon + round(SOL_S * S))
    down_got += emu.down.pop_due(horizon + round(SOL_S * S))
    assert up_got and down_got

    def in_pass(x):
        return any(a <= x <= b for a, b in passes)

    assert all(in_pass(t) for t, _ in up_got)  # delivered to the vehicle only in a pass
    delay = emu.down.delay_us
    assert all(in_pass(t - delay) for t, _ in down_got)  # left the vehicle only in a pass
    for d in (emu.down, emu.up):
        st = d.snapshot(horizon)
        assert st["offered_frames"] - st["delivered_frames"] == st["dropped_frames"] + d.pending_frames
        assert d.pending_frames == 0  # drained: offered - delivered == counted drops
        assert st["dropped"]["loss"] > 0 and st["waited_for_contact"] > 0


def test_out_of_contact_drop_policy_counts():
    p = replace(LinkParams.defaults("dte"), start_local_time_h=0.0)  # window 09-17: out of contact
    p = with_direction(p, out_of_contact="drop", loss_good=0.0, bit_error_rate=0.0)
    emu = LinkEmulator(p, seed=0)
    for k in range(5):
        emu.down.offer(heartbeat(k), k * S)
    assert emu.down.stats.dropped_out_of_contact == 5
    assert emu.down.deliver(round(2 * SOL_S * S)) == []


def test_dte_window_delays_until_earth_rises():
    p = replace(LinkParams.defaults("dte"), start_local_time_h=8.0)
    p = with_direction(p, loss_good=0.0, bit_error_rate=0.0)
    emu = LinkEmulator(p, seed=0)
    emu.down.offer(heartbeat(0), 0)
    hour = SOL_S / 24
    (t, _), = emu.down.pop_due(round(SOL_S * S))
    assert t / S == pytest.approx(hour + 751 + (21 + 8) * 8 / 2000, abs=1e-3)


# -- scenarios and config --------------------------------------------------------------------

def test_link_scenarios_load_by_name():
    relay = load_scenario("relay")
    assert relay.link.profile == "relay" and relay.link.light_time_s == 750.0
    assert load_scenario("dte").link.profile == "dte"
    assert load_scenario("interactive").link.profile == "interactive"
    assert load_scenario("cruise").link is None
    # the cruise glide, started higher: a relay round trip needs ~1650 s aloft
    assert dataclasses.replace(relay.initial, altitude_m=1800.0) == load_scenario("cruise").initial
    assert relay.initial.altitude_m == 3300.0
    # the relay run opens its first pass about a minute in
    emu = LinkEmulator(relay.link, seed=relay.seed)
    a, b = emu.schedule.window(0)
    assert a / S == pytest.approx(60.0, abs=1.0) and (b - a) / S == pytest.approx(480.0)


@pytest.mark.parametrize("table, field", [
    ({"profile": "moon"}, "link.profile"),
    ({"light_time_s": -1}, "link.light_time_s"),
    ({"down": {"bit_error_rate": 2}}, "link.down.bit_error_rate"),
    ({"up": {"queue_full": "drop_random"}}, "link.up.queue_full"),
    ({"down": {"rate_min_bps": 5e6}}, "link.down.rate_max_bps"),
    ({"p_good_bad": 1.5}, "link.p_good_bad"),
    ({"windows_h": [[9, 9]]}, "link.windows_h[0]"),
    ({"lightime_s": 3}, "link.lightime_s"),
    ({"profile": "relay", "pass_centers_h": [3.0, 3.05]}, "link.pass_centers_h"),
])
def test_bad_link_fields_raise_config_error_naming_the_field(table, field):
    with pytest.raises(ConfigError) as exc:
        parse_link(Section(table, source="x.toml", prefix="link"))
    assert exc.value.field == field and str(exc.value).startswith(f"x.toml: {field}: ")


def test_bad_link_in_a_scenario_file_names_file_and_field(tmp_path):
    from sitl.scenario import SCENARIO_DIR
    text = (SCENARIO_DIR / "relay.toml").read_text().replace("loss_bad = 0.3", "loss_bad = 3")
    text = text.replace('"../airframes/', f'"{SCENARIO_DIR.parent / "airframes"}/')
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=r"bad.toml: link.loss_bad: must be <= 1"):
        load_scenario(path)


# -- the bridge (no Zenoh): parameter changes ----------------------------------------------

def test_link_changes_apply_at_the_current_sim_time_and_are_counted(bridge):
    emu = bridge.emulator
    bridge.poll(0)
    bridge.apply_changes({"light_time_s": 300.0, "down": {"rate_bps": 8000}}, 10 * S)
    assert emu.down.delay_us == 300 * S and emu.down.p.rate_bps == 8000 and emu.up.p.rate_bps == 0
    bridge.apply_changes({"down": {"bit_error_rate": 7}}, 11 * S)
    bridge.apply_changes({"profile": "relay"}, 12 * S)
    snap = bridge.snapshot(12 * S)
    assert snap["changes"]["applied"] == 2 and snap["changes"]["rejected"] == 1
    assert snap["profile"] == "relay" and snap["light_time_s"] == 300.0  # explicit fields stay
    assert emu.down.p.rate_bps == 8000 and emu.down.p.store_forward_s == 3600.0
    bridge.apply_changes({"down": "x"}, 13 * S)
    assert "link.down" in bridge.last_change_error


# -- the plant process -----------------------------------------------------------------------

def test_plant_with_radio_carries_frames_both_ways_and_publishes_stats():
    endpoint = free_tcp_endpoint()
    vid = f"lt{id(object()) % 100000}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "sitl", "run", "--scenario", "interactive", "--hil", "tcp:127.0.0.1:0",
         "--radio", "udp:127.0.0.1:0", "--zenoh-listen", endpoint, "--vehicle-id", vid,
         "--steps", "5000"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        listening = json.loads(proc.stdout.readline())
        host, port = listening["radio"].split(":")[1:]
        assert int(port) > 0 and listening["link_profile"] == "interactive"
        keys = Keys(vid)
        downs, stats = [], []
        change_sent, change_seen = threading.Event(), threading.Event()

        def on_stats(sample):
            st = decode_link_stats(sample.payload)
            stats.append(st)
            if st["changes"]["applied"] or st["changes"]["rejected"]:
                change_seen.set()  # the plant's acknowledgement of link/set

        def pace(_stamp_us):
            # lockstep: sim time advances only as this answers; once the change is sent, each
            # step waits (bounded) for its acknowledgement so the run cannot end before it
            if change_sent.is_set() and not change_seen.is_set():
                change_seen.wait(0.005)
            return 0.0, 0.0, 0.0

        radio = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        radio.bind(("127.0.0.1", 0))
        radio.settimeout(10.0)
        with zenoh.open(session_config(connect=[endpoint])) as session:
            session.declare_subscriber(keys.radio_down, lambda s: downs.append(s.payload.to_bytes()))
            session.declare_subscriber(keys.link_stats, on_stats)
            deadline = time.monotonic() + 10
            while not list(session.info.peers_zid()) and time.monotonic() < deadline:
                time.sleep(0.02)  # until connected to the plant's session
            time.sleep(0.2)  # and the subscriptions have propagated
            # the lockstep client runs in a thread; sim time moves only while it does
            client = threading.Thread(target=run_minimal_client, args=(listening["hil"], 5000),
                                      kwargs={"script": pace}, daemon=True)
            frame_down = heartbeat(42)
            radio.sendto(frame_down, (host, int(port)))
            client.start()
            deadline = time.monotonic() + 10
            while frame_down not in downs and time.monotonic() < deadline:
                time.sleep(0.01)
            assert frame_down in downs
            frame_up = heartbeat(7)
            session.put(keys.radio_up, frame_up)
            data, _ = radio.recvfrom(4096)
            assert data == frame_up
            session.put(keys.link_set, encode_link_set({"light_time_s": 1.0}))
            change_sent.set()
            client.join(60)
            out, err = proc.communicate(timeout=60)
        assert proc.returncode == 0, err
        summary = json.loads(out.strip().splitlines()[-1])
        assert summary["radio"]["down"]["delivered_frames"] >= 1
        assert summary["radio"]["up"]["delivered_frames"] == 1
        assert stats and stats[-1]["time_us"] > 0 and "down" in stats[-1] and "queue_bytes" in stats[-1]["up"]
        changes = summary["radio"]["changes"]
        assert change_seen.is_set(), "no link/stats acknowledged the link/set change"
        assert (changes["applied"], changes["rejected"], changes["last_error"]) == (1, 0, None)
        assert changes["last"]["changes"] == {"light_time_s": 1.0}
        assert summary["radio"]["light_time_s"] == 1.0 and summary["radio"]["down"]["latency_s"] == 1.0
        ack = next(st for st in stats if st["changes"]["applied"])
        assert ack["light_time_s"] == 1.0 and ack["up"]["latency_s"] == 1.0
        assert ack["changes"]["last"]["time_us"] == ack["time_us"]  # applied at the sim time it arrived
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def _jitter_run(reorder: bool, seed: int, jitter_s: float = 2.0, n: int = 500):
    """Extra delay over the light time (s) of ``n`` downlink frames, 10 ms apart, in delivery order."""
    p = replace(params("interactive", jitter_s=jitter_s, reorder=reorder), light_time_s=10.0)
    emu = LinkEmulator(p, seed=seed)
    sent = {}
    for k in range(n):
        f = k.to_bytes(4, "little")
        sent[f] = k * 10_000
        emu.down.offer(f, k * 10_000)
    got = emu.down.pop_due(100 * S)
    assert len(got) == n  # no loss, unlimited rate: only the delay differs
    return [(t - sent[f]) / S - 10.0 for t, f in got], [int.from_bytes(f, "little") for _, f in got]


def test_jitter_is_uniform_over_the_configured_span_when_reordering():
    """The model promises U(0, jitter_s) on top of the light time: support, mean and spread."""
    jitter_s = 2.0
    extra, order = _jitter_run(True, seed=5, jitter_s=jitter_s)
    assert min(extra) >= 0.0 and max(extra) <= jitter_s + 1e-9
    assert max(extra) > 0.98 * jitter_s and min(extra) < 0.02 * jitter_s  # 500 draws span it
    # U(0, J): mean J/2 (std of the mean J/sqrt(12 n) = 0.026 s), std J/sqrt(12) (rel. error ~2 %)
    assert statistics.fmean(extra) == pytest.approx(jitter_s / 2, abs=0.1)
    assert statistics.pstdev(extra) == pytest.approx(jitter_s / math.sqrt(12), rel=0.1)
    assert order != sorted(order)  # frames 10 ms apart with 2 s of jitter overtake each other


def test_jitter_without_reordering_keeps_order_and_stays_within_the_span():
    """In order, a frame waits for the one before it: never earlier, never later than the span."""
    jitter_s = 2.0
    extra, order = _jitter_run(False, seed=5, jitter_s=jitter_s)
    assert order == sorted(order)
    assert min(extra) >= 0.0 and max(extra) <= jitter_s + 1e-9
    assert max(extra) > 0.98 * jitter_s


def test_jitter_is_seeded():
    assert _jitter_run(True, seed=5) == _jitter_run(True, seed=5)
    assert _jitter_run(True, seed=5)[0] != _jitter_run(True, seed=6)[0]
