"""The plant's radio between lockstep steps (:meth:`sitl.radio.RadioBridge.wake`) and its
frame batches on ``radio/down``: the link model sees the same (frame, sim time) sequence with
or without the wake; only how soon a released frame is handed on changes."""

from __future__ import annotations

import threading
import time

import pytest

from protocols.ground_sync import decode_plant_tag
from protocols.link import open_link
from protocols.mavlink import new_mav
from protocols.zenoh_net import decode_frame_batch, is_frame_batch
from sitl.link_emulator import LinkParams, with_direction
from sitl.radio import RadioBridge


class _Pub:
    """Stands in for the radio/down publisher: records (payload, attachment)."""

    def __init__(self) -> None:
        self.puts: list[tuple[bytes, bytes]] = []

    def put(self, payload: bytes, attachment: bytes) -> None:
        self.puts.append((payload, attachment))

    def delivered(self) -> list[tuple[int, bytes]]:
        """(t_us, frame) of every frame published, in order."""
        out = []
        for payload, att in self.puts:
            _, t_us = decode_plant_tag(att)
            frames = decode_frame_batch(payload)[0] if is_frame_batch(payload) else [payload]
            out += [(t_us, f) for f in frames]
        return out


def _frames(n: int) -> list[bytes]:
    mav = new_mav(1, 1)
    return [bytes(mav.attitude_encode(i, 0.1, -0.2, 0.3, 0.01, 0.02, 0.03).pack(mav)) for i in range(n)]


def _radio(params: LinkParams):
    link = open_link("udp:127.0.0.1:0", listen=True, source_system=1, source_component=51)
    radio = RadioBridge(params, link, seed=3)
    radio._down_pub = pub = _Pub()  # no Zenoh: record what would be published
    fsw = open_link(f"udp:127.0.0.1:{link.local_port}", listen=False, source_system=1, source_component=1)
    return radio, link, pub, fsw


def _wait_readable(radio: RadioBridge) -> None:
    # a datagram sent on loopback is queued at the receiver when sendto returns; poll to be sure
    assert radio._epoll.poll(5.0)


def test_frames_delivered_at_one_step_go_in_one_batch_and_a_lone_frame_bare():
    radio, link, pub, fsw = _radio(LinkParams.defaults("interactive"))
    try:
        fs = _frames(6)
        for f in fs[:5]:
            fsw.send_bytes(f)
        _wait_readable(radio)
        radio.poll(1000)
        fsw.send_bytes(fs[5])
        _wait_readable(radio)
        radio.poll(2000)
        assert len(pub.puts) == 2
        assert is_frame_batch(pub.puts[0][0]) and pub.puts[1][0] == fs[5]
        assert [decode_plant_tag(a) for _, a in pub.puts] == [(0, 1000), (1, 2000)]  # one seq a sample
        assert pub.delivered() == [(1000, f) for f in fs[:5]] + [(2000, fs[5])]
        io = radio.snapshot(2000)["io"]
        assert io["down_published"] == 6 and io["down_samples"] == 2
    finally:
        radio.close(), link.close(), fsw.close()


@pytest.mark.parametrize("profile", ["interactive", "dte"])
def test_a_wake_between_steps_leaves_the_link_model_unchanged(profile):
    params = LinkParams.defaults(profile)
    if profile == "dte":  # lossy and rate-limited: the model's random draws follow the offers
        params = with_direction(params, rate_bps=200_000.0, loss_good=0.3, bit_error_rate=1e-3)
    fs = _frames(15)
    runs = []
    for woken in (False, True):
        radio, link, pub, fsw = _radio(params)
        radio.publish_early = True
        try:
            for step, chunk in enumerate((fs[0:5], fs[5:10], fs[10:15])):
                t_us = (step + 1) * 20_000
                unread = False
                for i, f in enumerate(chunk):
                    fsw.send_bytes(f)
                    unread = True
                    if woken and i % 2 == 1:  # the plant waits for an answer of the step before
                        _wait_readable(radio)
                        radio.next_poll_us = t_us
                        radio.wake()
                        radio.next_poll_us = None
                        unread = False
                if unread:
                    _wait_readable(radio)
                radio.poll(t_us)
            radio.poll(3_600_000_000)
            runs.append((pub.delivered(), radio.emulator.snapshot(3_600_000_000), radio.woken))
        finally:
            radio.close(), link.close(), fsw.close()
    (plain, plain_stats, _), (woken_run, woken_stats, wakes) = runs
    assert wakes == 6
    assert woken_run == plain and woken_stats == plain_stats
    if profile == "interactive":
        assert len(plain) == 15
    else:
        assert 0 < len(plain) < 15  # the loss drew the same frames both times


def test_frames_read_with_no_next_poll_known_are_offered_by_the_next_poll():
    radio, link, pub, fsw = _radio(LinkParams.defaults("interactive"))
    radio.publish_early = True
    try:
        fs = _frames(2)
        fsw.send_bytes(fs[0])
        _wait_readable(radio)
        radio.wake()  # e.g. while held: no next poll known
        assert pub.puts == [] and radio.emulator.down.stats.offered_frames == 0
        radio.next_poll_us = 5000
        fsw.send_bytes(fs[1])
        _wait_readable(radio)
        radio.wake()  # interactive, early publication allowed: out at once, at the next poll's time
        assert pub.delivered() == [(5000, fs[0]), (5000, fs[1])]
        radio.poll(5000)
        assert len(pub.delivered()) == 2
    finally:
        radio.close(), link.close(), fsw.close()


@pytest.mark.parametrize("spin_s", [0.0, 0.005])
def test_a_link_waiting_for_its_peer_serves_the_watched_socket(spin_s):
    hil = open_link("udp:127.0.0.1:0", listen=True, source_system=1, source_component=51)
    other = open_link("udp:127.0.0.1:0", listen=True, source_system=1, source_component=52)
    peer = open_link(f"udp:127.0.0.1:{hil.local_port}", listen=False, source_system=1, source_component=1)
    radio_tx = open_link(f"udp:127.0.0.1:{other.local_port}", listen=False, source_system=1, source_component=2)
    seen: list[bytes] = []

    def on_readable() -> None:
        got = other.recv_frames(0.0)
        seen.extend(got)
        if got:
            peer.send_bytes(_frames(1)[0])  # the answer the waiting link is waiting for

    try:
        hil.spin_s = spin_s
        hil.watch(other.fileno(), on_readable)
        sender = threading.Timer(0.05, lambda: radio_tx.send_bytes(_frames(1)[0]))
        sender.start()
        t0 = time.monotonic()
        msgs = hil.recv(10.0)
        sender.join()
        assert len(msgs) == 1 and len(seen) == 1 and time.monotonic() - t0 < 5.0
        hil.watch(None)
        radio_tx.send_bytes(_frames(1)[0])
        assert hil.recv(0.05) == [] and len(seen) == 1  # not watched any more
    finally:
        for x in (hil, other, peer, radio_tx):
            x.close()


def test_a_read_stops_at_max_frames_and_leaves_the_rest_for_the_next():
    rx = open_link("udp:127.0.0.1:0", listen=True, source_system=1, source_component=51)
    tx = open_link(f"udp:127.0.0.1:{rx.local_port}", listen=False, source_system=1, source_component=1)
    try:
        fs = _frames(10)
        for f in fs:
            tx.send_bytes(f)
        assert rx.recv_frames(5.0, max_frames=4) == fs[:4]
        assert rx.recv_frames(0.0, max_frames=4) == fs[4:8]
        assert rx.recv_frames(0.0) == fs[8:]
    finally:
        rx.close(), tx.close()


def test_released_at_once_a_poll_publishes_each_read_before_the_next_not_the_burst_at_its_end():
    from sitl.radio import READ_CHUNK_FRAMES

    radio, link, pub, fsw = _radio(LinkParams.defaults("interactive"))
    radio.publish_early = True
    try:
        fs = _frames(2 * READ_CHUNK_FRAMES + 5)
        for f in fs:
            fsw.send_bytes(f)
        _wait_readable(radio)
        radio.poll(1000)
        assert [len(decode_frame_batch(p)[0]) for p, _ in pub.puts] == [READ_CHUNK_FRAMES, READ_CHUNK_FRAMES, 5]
        assert pub.delivered() == [(1000, f) for f in fs]
        radio.publish_early = False  # ground sync: one delivery at the end of the poll
        for f in fs:
            fsw.send_bytes(f)
        _wait_readable(radio)
        radio.poll(2000)
        assert len(pub.puts) == 4 and pub.delivered()[len(fs):] == [(2000, f) for f in fs]
    finally:
        radio.close(), link.close(), fsw.close()
